"""The high level's decisions: what it sees (paper eq. 15), and how it picks a goal and a budget.

A decision scores every candidate (each target slot, then the station) with the shared
candidate network, masks the served and, with the predictor, the infeasible ones, and draws
the budget ΔB for the chosen one. Before the switch (paper 4.2.3) the budget handed to the
LLC is the predictor's leg energy plus the feasibility margin; after it, the HLC's own ΔB.
Both the training loop and the deployed policy decide through :func:`decide`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.agents.eahrl import feasibility
from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.networks import (
    Agents,
    action_from_budget_wh,
    budget_obs,
    budget_wh_from_action,
)
from eahrl.agents.eahrl.options import STATION_GOAL, OptionState
from eahrl.agents.eahrl.tour import energy_to_go_wh
from eahrl.battery.cruise_power import CruisePower, cruise_power
from eahrl.sim.geometry import disc_detour_length, on_station
from eahrl.sim.observations import N_CANDIDATES, hlc_observation
from eahrl.sim.types import EnvParams, EnvState

STATION = STATION_GOAL  # candidate index of the station (after the MAX_TARGETS slots)


@struct.dataclass
class HLCView:
    obs: jax.Array  # [HLC_OBS]
    mask: jax.Array  # [K] bool: choosable
    leg_wh: jax.Array  # [K] predicted energy to reach each candidate
    need_wh: jax.Array  # [K] ... and then the station (feasibility)
    feasible: jax.Array  # [K] bool


def hlc_view(state: EnvState, params: EnvParams, cfg: EAHRLConfig, margin_frac,
             energy: CruisePower | None = None) -> HLCView:
    """Paper eq. 15: the simulator's candidate rows plus B_est and the feasibility flag.
    ``energy`` is the agents' cruise-power table (built from ``cfg`` when not given)."""
    energy = cruise_power(cfg.energy_source, params) if energy is None else energy
    obs = hlc_observation(state, params)
    points = jnp.concatenate([state.targets, state.station[None]], axis=0)
    payload_now = jnp.sum(jnp.where(state.served, 0.0, state.payloads_kg))
    after = jnp.concatenate([payload_now - state.payloads_kg, payload_now[None]])
    wind = _known_wind(state, params)
    leg = energy.leg_energy_wh(state.position, points, payload_now, cfg.cruise_speed_mps,
                               _length_fn(state, params, cfg), **wind)
    back = energy.leg_energy_wh(points, state.station, after, cfg.cruise_speed_mps,
                                _length_fn(state, params, cfg), **wind)
    is_station = jnp.arange(N_CANDIDATES) == STATION
    returns = ~is_station
    if cfg.last_resort:  # the final delivery ends the mission: no leg back is needed after it
        returns &= jnp.sum(state.target_mask & ~state.served) > 1
    need = leg + jnp.where(returns, back, 0.0)
    to_go = (energy_to_go_wh(state, energy, cfg.cruise_speed_mps, **wind)
             if cfg.tour_lookahead or cfg.tour_prune > 0 or cfg.tour_finish else None)
    finishes = jnp.zeros_like(is_station)  # the mission can end from these, with the margin
    if cfg.tour_finish:  # the rest of the mission from a survivor, instead of the way home
        straight = energy.leg_energy_wh(state.position, points, payload_now,
                                        cfg.cruise_speed_mps, None, **wind)
        finish = leg + jnp.maximum(to_go - straight, 0.0)
        finishes = (returns & obs.valid & (finish < need)
                    & (finish * (1.0 + margin_frac) <= state.battery_wh))
        need = jnp.where(finishes, finish, need)
    feasible = feasibility.feasible_candidates(need, state.battery_wh, obs.valid, margin_frac,
                                               is_station)
    extra = jnp.stack([need / params.battery_wh, feasible.astype(jnp.float32)], axis=-1)
    extra = jnp.where(obs.valid[:, None] & cfg.use_predictor, extra, 0.0)
    if cfg.tour_lookahead:
        excess = to_go - jnp.min(jnp.where(obs.valid, to_go, jnp.inf))
        tour = jnp.stack([to_go, excess], axis=-1) / params.battery_wh
        extra = jnp.concatenate([extra, jnp.where(obs.valid[:, None], tour, 0.0)], axis=-1)
    rows = jnp.concatenate([obs.candidates, extra], axis=-1)
    flat = jnp.concatenate([rows.reshape(-1), obs.globals]).astype(jnp.float32)
    mask = obs.valid
    if cfg.use_predictor and cfg.mask_infeasible:
        mask = mask & feasible
    if cfg.tour_prune > 0:
        mask = mask & ~_off_tour(to_go, mask & ~is_station, cfg.tour_prune)
    # The station is no choice while the drone stands on it with a charge it would not top
    # up (below recharge_below_frac, stopping on it is a landing and recharges): an option
    # toward it ends at once, so picking it costs almost nothing, and an HLC whose LLC still
    # crashes learns to pick it on every step until the battery runs out. If every target
    # then looks infeasible (the margin is conservative), the targets are tried anyway: the
    # station cannot add charge, and offering it makes the drone hover on the pad until a
    # landing recharges it, again and again. Kept only when no target is left.
    on_pad = on_station(state.position, state.station, params.reach_radius_m)
    topped_up = state.battery_wh >= params.recharge_below_frac * params.battery_wh
    on_pad_full = is_station & on_pad & topped_up
    without = mask & ~on_pad_full
    targets_anyway = obs.valid & ~is_station & on_pad & topped_up
    mask = jnp.where(jnp.any(without), without,
                     jnp.where(jnp.any(targets_anyway), targets_anyway, mask))
    if cfg.last_resort:
        # The mission can end from here: the last survivor, or (tour_finish) a survivor from
        # which the rest of the mission fits the charge.
        final_in_reach = (~jnp.any(returns) & jnp.any(feasible & ~is_station)) | jnp.any(finishes)
        mask = jnp.where(must_return(state, params, cfg, margin_frac, leg[STATION])
                         & ~final_in_reach, is_station, mask)
    return HLCView(obs=flat, mask=mask, leg_wh=leg, need_wh=need, feasible=feasible)


def station_leg_wh(state: EnvState, params: EnvParams, cfg: EAHRLConfig,
                   energy: CruisePower) -> jax.Array:
    """B_est of flying from here to the station with the payload still on board."""
    payload_now = jnp.sum(jnp.where(state.served, 0.0, state.payloads_kg))
    return energy.leg_energy_wh(state.position, state.station[None], payload_now,
                                cfg.cruise_speed_mps, _length_fn(state, params, cfg),
                                **_known_wind(state, params))[0]


LAST_RESORT_MARGIN = 0.3
"""The least margin on B_est of the way back: a leg flown home from mid-option starts with a
turn, often from cruise through a stop, which B_est's straight cruise does not price."""


def must_return(state: EnvState, params: EnvParams, cfg: EAHRLConfig, margin_frac,
                station_wh) -> jax.Array:
    """The last-resort rule (``cfg.last_resort``, beyond the paper): the charge left is just
    enough to reach the station, by B_est ``station_wh`` with a margin (the feasibility
    margin, at least :data:`LAST_RESORT_MARGIN`) and a reserve of ``cfg.last_resort_reserve``
    of the pack, so the station is the only choice (and the deployed policy turns there at
    once, mid-option), unless the last survivor is within reach. Never on the pad itself,
    where the drone lands and recharges."""
    on_pad = on_station(state.position, state.station, params.reach_radius_m)
    margin = jnp.maximum(margin_frac, LAST_RESORT_MARGIN)
    limit = station_wh * (1.0 + margin) + cfg.last_resort_reserve * params.battery_wh
    return (state.battery_wh <= limit) & ~on_pad


def _off_tour(to_go_wh, targets, tolerance):
    """[K] bool: the targets whose tour energy to go exceeds the best target's by more than
    ``tolerance`` of it; the best one is never off, so a choosable target stays choosable."""
    best = jnp.min(jnp.where(targets, to_go_wh, jnp.inf))
    return targets & (to_go_wh > best * (1.0 + tolerance))


def _known_wind(state: EnvState, params: EnvParams) -> dict:
    """What B_est knows of the wind: the steady part and the gusts' strength, as a forecast
    or the anemometer at take-off gives them (nothing in still air). The networks observe
    no wind."""
    if not params.wind.enabled:
        return {}
    return {"wind": state.wind_steady, "gust_std_mps": params.wind.gust_std_mps}


def _length_fn(state: EnvState, params: EnvParams, cfg: EAHRLConfig):
    """How B_est measures a leg: around the obstacles in the way (inflated by the safety
    zone, each on its own), or straight."""
    if cfg.path_estimate == "straight":
        return None
    radius = params.obstacle_radius_m + params.safety_distance_m
    return lambda a, b: disc_detour_length(a, b, state.obstacles, state.obstacle_mask, radius)


@struct.dataclass
class Decision:
    """What the HLC chose and what its transition and rewards need later."""

    obs: jax.Array
    mask: jax.Array
    k: jax.Array  # candidate index
    budget_action: jax.Array  # [1] ΔB in [-1, 1] actually used (the predictor's, pre-switch)
    budget_wh: jax.Array
    leg_wh: jax.Array  # predicted energy of reaching the goal
    hlc_budget_wh: jax.Array  # the HLC's own ΔB for this choice, used or not (the switch)
    need_frac: jax.Array  # B_est of the choice / capacity (eq. 17)
    feasible: jax.Array
    goal_xy: jax.Array
    distance_m: jax.Array


def decide(agents: Agents, hlc_actor, budget_actor, key, state: EnvState, params: EnvParams,
           cfg: EAHRLConfig, switched, margin_frac, explore, deterministic: bool) -> Decision:
    """One HLC decision (uniform over the choosable candidates and ΔB when ``explore``).

    ``explore`` may be the Python ``False`` with ``deterministic``: then nothing random is
    drawn (the key is not used), so the decision traces without a random primitive, as an
    ONNX export needs (:mod:`eahrl.agents.onnx_export`); its values are the same."""
    view = hlc_view(state, params, cfg, margin_frac, agents.energy)
    if explore is False and deterministic:
        k = agents.hlc.act(hlc_actor, view.obs, key, True, view.mask).astype(jnp.int32)
        b_action = agents.budget.act(budget_actor, budget_obs(view.obs, k), key, True)
        b_policy = b_action
    else:
        k_k, k_b, k_rk, k_rb = jax.random.split(key, 4)
        k_policy = agents.hlc.act(hlc_actor, view.obs, k_k, deterministic, view.mask)
        k_random = jax.random.categorical(k_rk, jnp.where(view.mask, 0.0, -1e9))
        k = jnp.where(explore, k_random, k_policy).astype(jnp.int32)
        b_policy = agents.budget.act(budget_actor, budget_obs(view.obs, k), k_b, deterministic)
        b_random = jax.random.uniform(k_rb, (1,), minval=-1.0, maxval=1.0)
        b_action = jnp.where(explore, b_random, b_policy)
    battery = state.battery_wh
    # The predictor's budget: the leg with the margin, and never less than a full option of
    # efficient cruise (else a short leg, or the last metres of one, ends the option at once).
    cruise_step_wh = agents.energy.leg_energy_wh(jnp.zeros(2), jnp.array(
        [cfg.cruise_speed_mps * params.dt_s, 0.0]), 0.0, cfg.cruise_speed_mps)
    predicted = jnp.minimum(jnp.maximum(view.leg_wh[k] * (1.0 + margin_frac),
                                        cfg.horizon * cruise_step_wh), battery)
    budget = jnp.where(switched, budget_wh_from_action(b_action[0], battery), predicted)
    stored = jnp.where(switched, b_action, action_from_budget_wh(predicted, battery)[None])
    goal = jnp.concatenate([state.targets, state.station[None]], axis=0)[k]
    return Decision(obs=view.obs, mask=view.mask, k=k, budget_action=stored, budget_wh=budget,
                    leg_wh=view.leg_wh[k],
                    hlc_budget_wh=budget_wh_from_action(b_policy[0], battery),
                    need_frac=view.need_wh[k] / params.battery_wh,
                    feasible=view.feasible[k], goal_xy=goal,
                    distance_m=jnp.linalg.norm(goal - state.position))


def fresh_option(decision: Decision, state: EnvState) -> OptionState:
    return OptionState(goal_xy=decision.goal_xy, goal_index=decision.k,
                       budget_wh=decision.budget_wh, start_energy_wh=state.energy_wh,
                       steps=jnp.int32(0))

