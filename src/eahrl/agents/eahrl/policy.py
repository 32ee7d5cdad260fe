"""The trained hierarchy as one :class:`~eahrl.policies.Policy`, deterministic at both levels.

The HLC re-decides when the option ends, for the same causes as in training
(:func:`~eahrl.agents.eahrl.options.option_end`), checked on the state the step left; the LLC
flies toward the option's goal on the shared low-level view, through the lidar speed governor
when the config has it. The policy exposes the HLC's
current goal (``upper_goal``, drawn by ``eahrl render``) and its pick statistics
(``diagnostics``: how often an infeasible target was chosen).
"""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.decisions import (
    STATION,
    Decision,
    decide,
    fresh_option,
    must_return,
    station_leg_wh,
)
from eahrl.agents.eahrl.networks import Agents
from eahrl.agents.eahrl.options import OptionEnd, OptionState, flown_action, option_end
from eahrl.policies import Policy, learned_policy
from eahrl.sim.batch import where_lanes
from eahrl.sim.core import reset, step
from eahrl.sim.goal_task import goal_reached
from eahrl.sim.observations import llc_compose, llc_core
from eahrl.sim.types import EnvParams, EnvState


def option_core(state: EnvState, params: EnvParams, option: OptionState) -> jax.Array:
    """The LLC's stored view during ``option``: its budget is what is left of the option's."""
    return llc_core(state, params, option.budget_wh - (state.energy_wh - option.start_energy_wh))


@struct.dataclass
class PolicyState:
    option: OptionState  # steps: steps flown in the option
    decision: Decision
    prev_position: jax.Array
    started: jax.Array
    decisions: jax.Array
    infeasible: jax.Array


def hierarchical_policy(agents: Agents, cfg: EAHRLConfig, llc_actor, hlc_actor, budget_actor,
                        switched, margin_frac, name: str = "eahrl") -> Policy:
    """Both levels as one :class:`Policy`: the HLC re-decides when the option ends (same
    :func:`option_end` causes as in training, checked on the state the step left)."""
    init, act, trace = _policy_fns(agents, cfg)
    weights = (llc_actor, hlc_actor, budget_actor, switched, margin_frac)
    policy = learned_policy(name, init, act, weights, trace=trace,
                            upper_goal=lambda ps: ps.decision.goal_xy,
                            diagnostics=lambda params, keys: hlc_pick_stats(policy, params, keys))
    return policy


@lru_cache(maxsize=32)
def _policy_fns(agents: Agents, cfg: EAHRLConfig):
    # One pair per agent: rollouts keep their compiled programs per pair (policies.py).

    @jax.jit
    def init(weights, key, state, params):
        _, hlc_actor, budget_actor, switched, margin_frac = weights
        d = decide(agents, hlc_actor, budget_actor, key, state, params, cfg, switched,
                   margin_frac, False, True)
        return PolicyState(option=fresh_option(d, state), decision=d,
                           prev_position=state.position, started=jnp.array(False),
                           decisions=jnp.int32(0), infeasible=jnp.int32(0))

    def act(weights, key, ps: PolicyState, state, params):
        llc_actor, hlc_actor, budget_actor, switched, margin_frac = weights
        reached = goal_reached(ps.option.goal_xy, ps.prev_position, state.position,
                               params.reach_radius_m)
        # option_end tests ``steps + 1 >= horizon`` on the count before the step.
        end = option_end(ps.option.replace(steps=ps.option.steps - 1), reached_goal=reached,
                         collision=False, depleted=False, energy_wh=state.energy_wh,
                         mission_done=False, horizon=cfg.horizon)
        renew = ~ps.started | (end != OptionEnd.RUNNING)
        d_new = decide(agents, hlc_actor, budget_actor, key, state, params, cfg, switched,
                       margin_frac, False, True)
        if cfg.last_resort:  # turn for the station now, not when the option ends
            station_wh = station_leg_wh(state, params, cfg, agents.energy)
            renew |= (must_return(state, params, cfg, margin_frac, station_wh)
                      & (ps.option.goal_index != STATION) & (d_new.k == STATION))
        d = jax.tree_util.tree_map(lambda a, b: jnp.where(renew, a, b), d_new, ps.decision)
        option = jax.tree_util.tree_map(lambda a, b: jnp.where(renew, a, b),
                                        fresh_option(d_new, state), ps.option)
        inp = llc_compose(option_core(state, params, option), option.goal_xy / params.area_m)
        action = agents.llc.act(llc_actor, inp, key, deterministic=True)
        action = flown_action(action, state, params, option, cfg.governor,
                             cfg.turn_cap, cfg.stall_guard,
                             cfg.pad_approach)
        ps = PolicyState(option=option.replace(steps=option.steps + 1), decision=d,
                         prev_position=state.position, started=jnp.array(True),
                         decisions=ps.decisions + renew,
                         infeasible=ps.infeasible + (renew & ~d_new.feasible))
        return action, ps

    def trace(ps: PolicyState, state, params):
        """The HLC's standing choice at a step, and what B_est says the way home costs."""
        return {"goal": ps.option.goal_index, "feasible": ps.decision.feasible,
                "decisions": ps.decisions, "battery_wh": state.battery_wh,
                "recharges": state.recharge_count,
                "station_wh": station_leg_wh(state, params, cfg, agents.energy)}

    return init, act, trace


def hlc_pick_stats(policy: Policy, params, keys) -> dict:
    """How often the HLC of an ``eahrl`` policy picked an infeasible target, over the missions
    of ``keys`` (steps after a mission's end are not counted)."""
    # Flown again, by a program of its own: counting on the evaluation's own rollout gave
    # other counts (2228 against 2226 decisions for the shipped governor agent on 300
    # missions), as the two programs round the flights apart; kept as it was.
    states = jax.vmap(lambda k: reset(k, params)[1])(keys)
    ps = jax.vmap(policy.init, in_axes=(0, 0, None))(keys, states, params)

    @jax.jit
    def fly(ps, states):
        def body(carry, t):
            ps, s = carry
            key = jax.random.PRNGKey(t)
            action, new = jax.vmap(policy.act, in_axes=(None, 0, 0, None))(key, ps, s, params)
            new = where_lanes(s.done, ps, new)
            s = jax.vmap(step, in_axes=(None, 0, 0, None))(key, s, action, params)[1]
            return (new, s), None

        (ps, _), _ = jax.lax.scan(body, (ps, states), jnp.arange(int(params.max_steps)))
        return ps

    ps = jax.device_get(fly(ps, states))
    decisions, infeasible = int(np.sum(ps.decisions)), int(np.sum(ps.infeasible))
    return {"hlc_decisions": decisions, "hlc_infeasible_picks": infeasible,
            "hlc_infeasible_pick_rate": infeasible / decisions if decisions else float("nan")}
