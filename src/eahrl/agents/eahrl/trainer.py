"""The proposed method's training loop: options of T_c steps, two replay buffers, fused in jit.

    trainer = HierarchicalTrainer(EAHRLConfig(), load_scenario("train"), LoopConfig(n_envs=4))
    rs = trainer.init(key)
    rs = trainer.run_chunk(rs)                # jax.jit(jax.vmap(...)) for several seeds
    summary = run_training(trainer, RunSpec(episodes=2000), out)   # eahrl.rl.driver

Each environment step of each lane:

1. the LLC acts toward the current option's goal on the eq. 19 view (uniform random actions
   before ``llc.learning_starts``) and the simulator steps;
2. the LLC's step goes to the LLC buffer, whose "episodes" are options, so HER's ``future``
   strategy stays within an option and ``failure`` relabels a crashed, depleted or timed-out
   option with the point it reached (paper 4.4). The stored reward's goal-free part (time,
   battery, safety, collision terms) sits in ``extras`` so relabeled rewards are recomputed
   exactly;
3. the option's end is decided by :func:`eahrl.agents.eahrl.options.option_end` (goal reached,
   collision, depletion, budget spent, T_c steps, mission over). Its HLC transition carries
   the discounted sum of the mission reward over the option (less its delivery bonus:
   deliveries count once, through R_H3) plus the decision's eq. 17-18 terms at its last step
   (eq. 8), the HLC view at the state the option ended in, and the
   bootstrap discount gamma^k; it is written to the HLC buffer only when the option ends;
4. the HLC decides the next option at that state (for the transition's next budget input
   and as the lane's next option), or, when the mission ended, at the fresh mission.

Before the switch (paper 4.2.3) the LLC's budget is the predicted leg energy plus the
feasibility margin; after it, the HLC's own ΔB. The margin adapts to the prediction error
seen on options that reached their goal; the switch compares, on those same legs, the HLC's
own ΔB and the predictor's B_est with the energy flown (both in Wh) once
``switch_min_episodes`` passed. With ``governor`` the LLC's action passes the lidar speed
governor before the simulator (:mod:`~eahrl.agents.eahrl.governor`); replay keeps the LLC's
own action.

The parts: settings (:mod:`~eahrl.agents.eahrl.config`), networks
(:mod:`~eahrl.agents.eahrl.networks`), the HLC's view and decisions
(:mod:`~eahrl.agents.eahrl.decisions`), options, switch and margin (``options``,
``switching``, ``feasibility``), the deployed policy (:mod:`~eahrl.agents.eahrl.policy`); the
low level's view, reach test, reward and replay sampling are shared with HAC
(:mod:`eahrl.agents.goal_conditioned`). This module ends with the registry record.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.agents.algorithm import Option, UpdateLevel
from eahrl.agents.eahrl import feasibility, switching
from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.decisions import STATION, Decision, decide, fresh_option
from eahrl.agents.eahrl.networks import budget_obs, hlc_obs_dim, make_agents
from eahrl.agents.eahrl.options import OptionEnd, OptionState, flown_action, option_end
from eahrl.agents.eahrl.policy import hierarchical_policy, option_core
from eahrl.agents.goal_conditioned import (
    goal_transition,
    llc_reward_fn,
    sample_llc,
)
from eahrl.agents.rewards import hlc_reward, llc_reward
from eahrl.agents.two_level import MissionCounts, TwoLevelTrainer, hierarchy_algorithm, where_done
from eahrl.policies import Policy
from eahrl.rl.buffer import (
    HERConfig,
    ReplayBuffer,
    Ring,
    Transition,
    buffer_add,
    buffer_init,
    ring_add,
    ring_init,
    ring_sample,
)
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import Update, after_warm_up
from eahrl.rl.sac import Batch, SACState
from eahrl.rl.seed_axis import seed_cond
from eahrl.sim.core import step
from eahrl.sim.goal_task import goal_reached
from eahrl.sim.mission_reward import less_delivery
from eahrl.sim.observations import N_CANDIDATES, llc_compose
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import EnvState

LOSS_KEYS = ("losses/llc_qf_loss", "losses/llc_actor_loss", "losses/llc_alpha",
             "losses/hlc_qf_loss", "losses/hlc_actor_loss", "losses/hlc_alpha",
             "losses/budget_qf_loss")
COLUMNS = ("charts/hlc_decisions", "charts/hlc_infeasible_picks", "charts/switched",
           "charts/switch_episode", "charts/switch_hlc_error", "charts/switch_predictor_error",
           "charts/margin")


# ---------------------------------------------------------------------------------------------
# Replay of option-level transitions


@struct.dataclass
class HLCTransition:
    obs: jax.Array
    k: jax.Array
    budget_action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    next_k: jax.Array
    next_mask: jax.Array
    mask: jax.Array
    done: jax.Array  # 1 - gamma^n (1 - terminated): see make_agents


# ---------------------------------------------------------------------------------------------
# State


@struct.dataclass
class Lane:
    env: EnvState
    option: OptionState
    decision: Decision
    start_battery: jax.Array
    start_distance: jax.Array
    start_path: jax.Array
    start_delivered: jax.Array
    option_return: jax.Array  # discounted HLC reward so far
    discount: jax.Array  # gamma^(steps so far)
    ep_return: jax.Array
    ep_length: jax.Array
    ep_pred_error: jax.Array  # sum of |predicted - flown| (Wh) over scored legs
    ep_budget_error: jax.Array  # sum of |HLC's own ΔB - flown| (Wh) over the same legs
    ep_pred_count: jax.Array
    ep_infeasible: jax.Array


@struct.dataclass
class Chunk:
    missions: MissionCounts
    decisions: jax.Array
    infeasible: jax.Array
    llc_updates: jax.Array
    hlc_updates: jax.Array
    losses: dict


@struct.dataclass
class HRLState:
    llc: SACState
    hlc: SACState
    budget: SACState
    llc_buffer: ReplayBuffer
    hlc_buffer: Ring
    lanes: Lane
    switch: switching.SwitchState
    margin: feasibility.MarginState
    key: jax.Array
    steps: jax.Array
    episodes: jax.Array
    successes: jax.Array
    chunk: Chunk


class HierarchicalTrainer(TwoLevelTrainer):
    algo = "eahrl"
    policy_parts = ("llc.actor_params", "hlc.actor_params", "budget.actor_params",
                    "switch.switched", "margin")
    chunk_type = Chunk
    chunk_counters = ("decisions", "infeasible", "llc_updates", "hlc_updates")
    loss_keys = LOSS_KEYS
    level_columns = COLUMNS

    def __init__(self, config: EAHRLConfig, scenario: Scenario, loop: LoopConfig | None = None):
        super().__init__(config, scenario, loop)
        self.agents = make_agents(config, self.params)
        self.her = (HERConfig(config.her_strategies, config.n_sampled_goal)
                    if config.use_her else None)
        self.reward_fn = llc_reward_fn(self.params, config.rewards)
        self.schedule = (
            Update("llc", ("llc",), self._llc_update, LOSS_KEYS[:3], "llc_updates",
                   after_warm_up(config.llc.learning_starts, self.n_envs)),
            # the HLC's buffer holds a batch: it only grows
            Update("hlc", ("hlc", "budget"), self._hlc_update, LOSS_KEYS[3:], "hlc_updates",
                   lambda rs: rs.hlc_buffer.head >= config.hlc.batch_size,
                   every=config.hlc_updates_every))

    # -- lanes ----------------------------------------------------------------------------

    def _start_lane(self, key, env: EnvState, rs_parts, explore) -> Lane:
        decision = self._decide(key, env, *rs_parts, explore=explore)
        return self._lane_after_decision(env, decision, ep_reset=True)

    def _lane_after_decision(self, env: EnvState, decision: Decision, ep_reset: bool,
                             lane: Lane | None = None) -> Lane:
        zero = jnp.float32(0.0)
        keep = (lambda name: zero) if ep_reset else (lambda name: getattr(lane, name))
        return Lane(env=env, option=fresh_option(decision, env), decision=decision,
                    start_battery=env.battery_wh,
                    start_distance=jnp.linalg.norm(decision.goal_xy - env.position),
                    start_path=env.path_length_m,
                    start_delivered=jnp.sum(env.served & env.target_mask).astype(jnp.int32),
                    option_return=zero, discount=jnp.float32(1.0),
                    ep_return=keep("ep_return"), ep_length=keep("ep_length"),
                    ep_pred_error=keep("ep_pred_error"), ep_budget_error=keep("ep_budget_error"),
                    ep_pred_count=keep("ep_pred_count"),
                    ep_infeasible=keep("ep_infeasible"))

    def _decide(self, key, env, hlc_actor, budget_actor, switched, margin_frac, explore,
                deterministic=False):
        return decide(self.agents, hlc_actor, budget_actor, key, env, self.params, self.config,
                      switched, margin_frac, explore, deterministic)

    def init(self, key) -> HRLState:
        cfg, n = self.config, self.n_envs
        k_llc, k_hlc, k_b, k_env, k_dec, k_run = jax.random.split(key, 6)
        agents = self.agents
        llc, hlc, budget = agents.llc.init(k_llc), agents.hlc.init(k_hlc), agents.budget.init(k_b)
        envs = self._fresh_envs(jax.random.split(k_env, n))
        switch = switching.init_switch(cfg.effective_switch_mode)
        margin = feasibility.init_margin()
        frac = self._margin_frac(margin)
        parts = (hlc.actor_params, budget.actor_params, switch.switched, frac)
        lanes = jax.vmap(lambda k, e: self._start_lane(k, e, parts, jnp.array(True)))(
            jax.random.split(k_dec, n), envs)
        one = jax.tree_util.tree_map(lambda x: x[0], lanes)
        llc_example = self._llc_transition(one, one, jnp.zeros(2), jnp.float32(0.0),
                                           jnp.array(False), jnp.array(False), jnp.array(False))
        obs_dim = hlc_obs_dim(cfg)
        hlc_example = HLCTransition(
            obs=jnp.zeros(obs_dim), k=jnp.int32(0), budget_action=jnp.zeros(1),
            reward=jnp.float32(0.0), next_obs=jnp.zeros(obs_dim), next_k=jnp.int32(0),
            next_mask=jnp.zeros(N_CANDIDATES, bool), mask=jnp.zeros(N_CANDIDATES, bool),
            done=jnp.float32(0.0))
        return HRLState(
            llc=llc, hlc=hlc, budget=budget,
            llc_buffer=buffer_init(cfg.llc.buffer_size, n, llc_example),
            hlc_buffer=ring_init(cfg.hlc_buffer_size, hlc_example), lanes=lanes,
            switch=switch, margin=margin, key=k_run, **self._fresh_counters())

    def _margin_frac(self, margin):
        return feasibility.margin_fraction(margin, floor=self.config.margin_floor,
                                           adaptive=self.config.adaptive_margin)

    def _llc_transition(self, before: Lane, after: Lane, action, other, crash, reached,
                        ended) -> Transition:
        p = self.params
        return goal_transition(p, option_core(before.env, p, before.option), action,
                               option_core(after.env, p, after.option), before.env.position,
                               after.env.position, before.option.goal_xy, other, crash,
                               reached, ended)

    def _lane_advance(self, lane: Lane, key, llc_actor, explore_llc):
        """One lane: LLC act + sim step + rewards + option end. Returns the advanced lane (its
        option not yet renewed: :meth:`_renew` does that with the next decision) and what the
        seed-level step stores, less what needs the next decision (:meth:`_with_next`)."""
        cfg, p, rcfg = self.config, self.params, self.config.rewards
        k_act, k_rand, k_step, k_dec = jax.random.split(key, 4)
        env, option, d = lane.env, lane.option, lane.decision
        goal = option.goal_xy / p.area_m
        inp = llc_compose(option_core(env, p, option), goal)
        action = jnp.where(explore_llc,
                           jax.random.uniform(k_rand, (2,), minval=-1.0, maxval=1.0),
                           self.agents.llc.act(llc_actor, inp, k_act))
        flown = flown_action(action, env, p, option, cfg.governor,
                             cfg.turn_cap, cfg.stall_guard,
                             cfg.pad_approach)
        _, env1, r_mission, terminated, truncated, info = step(k_step, env, flown, p)
        reached = goal_reached(option.goal_xy, env.position, env1.position, p.reach_radius_m)
        crash = info["collision"] | info["depleted"]
        # Eq. 21: B_est is the charge the predictor expects at this point of the leg.
        progress = jnp.clip(1.0 - jnp.linalg.norm(option.goal_xy - env1.position)
                            / jnp.maximum(lane.start_distance, 1e-6), 0.0, 1.0)
        other = llc_reward(rcfg, distance_before_m=0.0, distance_after_m=0.0, reached=False,
                           battery_wh=env1.battery_wh,
                           battery_at_goal_wh=lane.start_battery - option.budget_wh,
                           predicted_battery_wh=lane.start_battery - d.leg_wh * progress,
                           capacity_wh=p.battery_wh, in_safety_zone=info["in_safety_zone"],
                           collision=crash)
        mission_done = terminated | truncated
        end = option_end(option, reached_goal=reached, collision=info["collision"],
                         depleted=info["depleted"], energy_wh=env1.energy_wh,
                         mission_done=mission_done, horizon=cfg.horizon)
        ended = end != OptionEnd.RUNNING
        stepped = lane.replace(env=env1, option=option.replace(steps=option.steps + 1))
        llc_t = self._llc_transition(lane, stepped, action, other, crash, reached, ended)

        # The HLC's option return (eq. 8): the shared mission reward each step, less its
        # delivery bonus (deliveries count once, through R_H3 of eq. 18), and the decision's
        # eq. 17-18 terms at the option's last step.
        gamma = cfg.hlc.gamma
        delivered = jnp.sum(env1.served & env1.target_mask).astype(jnp.int32)
        r_extrinsic = less_delivery(p.reward, r_mission, info["newly_delivered"])
        r_decision = hlc_reward(
            rcfg, chose_station=d.k == STATION, feasible=d.feasible, distance_m=d.distance_m,
            predicted_frac=d.need_frac, travelled_m=env1.path_length_m - lane.start_path,
            deliveries=delivered - lane.start_delivered, mission_success=info["is_success"],
            recharges_so_far=env1.recharge_count, battery_frac=lane.start_battery / p.battery_wh)
        option_return = lane.option_return + lane.discount * (
            r_extrinsic + jnp.where(ended, r_decision, 0.0))
        discount = lane.discount * gamma

        hlc_t = HLCTransition(
            obs=d.obs, k=d.k, budget_action=d.budget_action, reward=option_return,
            next_obs=None, next_k=None, next_mask=None, mask=d.mask,
            done=1.0 - discount * (1.0 - terminated.astype(jnp.float32)))

        spent = env1.energy_wh - option.start_energy_wh
        # Legs that reached their goal score the predictor; legs shorter than a few reach
        # radii (the station picked while standing on it) say nothing about it.
        scored = (end == OptionEnd.GOAL_REACHED) & (
            lane.start_distance > 4.0 * p.reach_radius_m)
        lane = stepped.replace(
            option_return=option_return, discount=discount,
            ep_return=lane.ep_return + r_mission, ep_length=lane.ep_length + 1,
            ep_pred_error=lane.ep_pred_error + jnp.where(scored, jnp.abs(d.leg_wh - spent), 0.0),
            ep_budget_error=lane.ep_budget_error + jnp.where(
                scored, jnp.abs(d.hlc_budget_wh - spent), 0.0),
            ep_pred_count=lane.ep_pred_count + scored)
        out = {"llc": llc_t, "hlc": hlc_t, "ended": ended, "mission_done": mission_done,
               "success": info["is_success"], "collision": info["collision"],
               "depleted": info["depleted"], "scored": scored, "predicted": d.leg_wh,
               "flown": spent, "k_dec": k_dec}
        return lane, out

    @staticmethod
    def _with_next(out: dict, next_d: Decision) -> dict:
        hlc_t = out["hlc"].replace(next_obs=next_d.obs, next_k=next_d.k, next_mask=next_d.mask)
        return {**out, "hlc": hlc_t, "infeasible_pick": out["ended"] & ~next_d.feasible}

    def _renew(self, lane: Lane, next_d: Decision, ended) -> Lane:
        """The lane's next option where its option ended (if its mission ended too, the seed
        step then resets the lane)."""
        renewed = self._lane_after_decision(lane.env, next_d, ep_reset=False, lane=lane)
        renewed = renewed.replace(ep_infeasible=lane.ep_infeasible + ~next_d.feasible)
        return jax.tree_util.tree_map(lambda n, o: jnp.where(ended, n, o), renewed, lane)

    def _next_decisions(self, keys, envs: EnvState, ended, parts, explore) -> Decision:
        """Every lane's next decision, computed only on the steps where some lane's option
        ended (a lane whose option runs on ignores it). Inside the lane ``vmap`` the HLC's
        forward over nine candidates, B_est's detours and the budget actor would run every
        step for every lane; here the whole batch is skipped on the other steps (several seeds
        vmapped: where no lane of any seed ended, :func:`~eahrl.rl.seed_axis.seed_cond`)."""

        def decide_all(_):
            return jax.vmap(lambda k, e: self._decide(k, e, *parts, explore=explore))(
                keys, envs)

        def none(_):
            return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                          jax.eval_shape(decide_all, None))

        return seed_cond(jnp.any(ended), decide_all, none, None)

    # -- updates --------------------------------------------------------------------------

    def _llc_update(self, parts, rs: HRLState, key):
        batch = sample_llc(rs.llc_buffer, key, self.config.llc.batch_size, self.her,
                           self.reward_fn, self.params)
        agent, info = self.agents.llc.update(parts[0], batch, jax.random.fold_in(key, 1))
        return (agent,), (info["losses/qf_loss"], info["losses/actor_loss"],
                          info["losses/alpha"])

    def _hlc_update(self, parts, rs: HRLState, key):
        """The choice and the budget head, each on its own batch view of one HLC sample."""
        (hlc, budget), ring = parts, rs.hlc_buffer
        k_s, k_h, k_b = jax.random.split(key, 3)
        t = ring_sample(ring, k_s, self.config.hlc.batch_size)
        batch = Batch(obs=t.obs, action=t.k, reward=t.reward, next_obs=t.next_obs,
                      terminated=t.done, mask=t.mask, next_mask=t.next_mask)
        hlc, info_h = self.agents.hlc.update(hlc, batch, k_h)
        b_batch = Batch(obs=budget_obs(t.obs, t.k), action=t.budget_action, reward=t.reward,
                        next_obs=budget_obs(t.next_obs, t.next_k), terminated=t.done)
        budget, info_b = self.agents.budget.update(budget, b_batch, k_b)
        return (hlc, budget), (info_h["losses/qf_loss"], info_h["losses/actor_loss"],
                               info_h["losses/alpha"], info_b["losses/qf_loss"])

    # -- one seed-level step --------------------------------------------------------------

    def _fold_legs(self, rs: HRLState, done, out: dict, lanes: Lane):
        """The margin and the switch with the step's finished legs and episodes folded in,
        lane by lane."""
        cfg = self.config

        def fold(carry, x):
            margin, switch, episodes = carry
            lane_done, scored, predicted, flown, pred_err, budget_err, count = x
            margin = jax.tree_util.tree_map(
                lambda a, b: jnp.where(scored, a, b),
                feasibility.update_margin(margin, predicted, flown), margin)
            folded = switching.update_switch(
                switch, mode=cfg.effective_switch_mode, episode=episodes,
                hlc_abs=budget_err / jnp.maximum(count, 1),
                predictor_abs=pred_err / jnp.maximum(count, 1),
                capacity_wh=self.params.battery_wh, min_episodes=cfg.switch_min_episodes)
            use = lane_done & (count > 0)
            switch = jax.tree_util.tree_map(lambda a, b: jnp.where(use, a, b), folded, switch)
            return (margin, switch, episodes + lane_done), None

        (margin, switch, _), _ = jax.lax.scan(
            fold, (rs.margin, rs.switch, rs.episodes),
            (done, out["scored"], out["predicted"], out["flown"], lanes.ep_pred_error,
             lanes.ep_budget_error, lanes.ep_pred_count))
        return margin, switch

    def _env_step(self, rs: HRLState):
        """One vector step, no update; the keys of the step's LLC and HLC updates."""
        cfg, n = self.config, self.n_envs
        key, k_lanes, k_reset, k_dec, k_llc, k_hlc = jax.random.split(rs.key, 6)
        # The warm-up counts environment steps (all lanes), as for every algorithm.
        explore_llc = rs.steps * self.n_envs < cfg.llc.learning_starts
        explore_hlc = rs.hlc_buffer.head < cfg.hlc_learning_starts
        frac = self._margin_frac(rs.margin)
        switched = rs.switch.switched
        lanes, out = jax.vmap(self._lane_advance, in_axes=(0, 0, None, None))(
            rs.lanes, jax.random.split(k_lanes, n), rs.llc.actor_params, explore_llc)
        next_d = self._next_decisions(
            out["k_dec"], lanes.env, out["ended"],
            (rs.hlc.actor_params, rs.budget.actor_params, switched, frac), explore_hlc)
        lanes = jax.vmap(self._renew)(lanes, next_d, out["ended"])
        out = self._with_next(out, next_d)
        llc_t = out["llc"]
        llc_t = llc_t.replace(reward=self.reward_fn(llc_t.achieved_goal, llc_t.goal,
                                                    llc_t.extras))
        done = out["mission_done"]
        margin, switch = self._fold_legs(rs, done, out, lanes)
        c = rs.chunk
        counted = self._count_missions(
            rs.replace(chunk=c.replace(
                decisions=c.decisions + jnp.sum(out["ended"]),
                infeasible=c.infeasible + jnp.sum(out["infeasible_pick"] & ~done))),
            done, done & out["success"], out["collision"], out["depleted"], lanes.ep_return,
            lanes.ep_length)

        # Fresh missions (and their first decisions) in the lanes that finished.
        parts = (rs.hlc.actor_params, rs.budget.actor_params, switch.switched,
                 self._margin_frac(margin))

        def fresh(lanes):
            envs = self._fresh_envs(jax.random.split(k_reset, n))
            # A fresh mission's first decision is uniformly random, as in the paper's code
            # path: deciding it by the policy after the warm-up lowers the easy-scenario
            # learning check (tests/test_eahrl_agent_learning.py) from 0.98 to 0.58 success.
            return jax.vmap(lambda k, e: self._start_lane(k, e, parts, jnp.array(True)))(
                jax.random.split(k_dec, n), envs)

        rs = counted.replace(
            llc_buffer=buffer_add(rs.llc_buffer, llc_t, cfg.horizon, track_episodes=True),
            hlc_buffer=ring_add(rs.hlc_buffer, out["hlc"], out["ended"]),
            lanes=where_done(done, fresh, lanes), switch=switch, margin=margin, key=key,
            steps=rs.steps + 1)
        return rs, (k_llc, k_hlc)

    # -- the host side (rl/driver.py's Trainer protocol) ----------------------------------

    def level_row(self, state: HRLState, i: int, chunk: Chunk) -> dict:
        switch = jax.tree_util.tree_map(lambda x: x[i], state.switch)
        margin = jax.tree_util.tree_map(lambda x: x[i], state.margin)
        return {"charts/hlc_decisions": int(chunk.decisions),
                "charts/hlc_infeasible_picks": int(chunk.infeasible),
                "charts/switched": bool(switch.switched),
                "charts/switch_episode": int(switch.switch_episode),
                "charts/switch_hlc_error": float(switch.hlc_error),
                "charts/switch_predictor_error": float(switch.predictor_error),
                "charts/margin": float(self._margin_frac(margin))}

    def final_extras(self, state: HRLState, i: int) -> dict:
        return {"switch_episode": int(state.switch.switch_episode[i])}

    def policy(self, parts, name: str = "eahrl") -> Policy:
        """The agent of one (unbatched) seed as a Policy, deterministic at both levels."""
        return hierarchical_policy(self.agents, self.config, parts.llc.actor_params,
                                   parts.hlc.actor_params, parts.budget.actor_params,
                                   parts.switch.switched, self._margin_frac(parts.margin), name)


ALGORITHM = hierarchy_algorithm(
    HierarchicalTrainer,
    name="eahrl", label="Proposed HRL",
    summary="the proposed energy-aware hierarchy (HLC + LLC, predictor, HER)",
    config_type=EAHRLConfig,
    options={"hidden": Option(("llc.hidden", "hlc.hidden")),
             "buffer_size": Option(("llc.buffer_size",)),
             "batch_size": Option(("llc.batch_size", "hlc.batch_size")),
             "learning_rate": Option(("llc.learning_rate",)),
             "learning_starts": Option(("llc.learning_starts",)),
             "her_strategy": Option(("her_strategies",)),
             "n_sampled_goal": Option(("n_sampled_goal",)),
             "no_predictor": Option(("use_predictor",), lambda given: not given),
             "no_her": Option(("use_her",), lambda given: not given),
             "switch": Option(("switch_mode",)),
             "switch_min_episodes": Option(("switch_min_episodes",))},
    updates=lambda c: {"LLC": 1.0, "HLC": 1.0 / c.hlc_updates_every},
    # an HLC update trains the choice and the budget head on one sample
    update_levels=lambda t: (
        UpdateLevel("LLC", ((t.agents.llc, t.config.llc.batch_size),), "llc_updates"),
        UpdateLevel("HLC", ((t.agents.hlc, t.config.hlc.batch_size),
                            (t.agents.budget, t.config.hlc.batch_size)), "hlc_updates")))
