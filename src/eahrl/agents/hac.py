"""``hac``: Hierarchical Actor-Critic with SAC at both levels (Levy et al., ICLR 2019), two levels.

    trainer = HACTrainer(HACConfig(), load_scenario("train"), LoopConfig(n_envs=4))

- **Upper level**: every window it proposes a subgoal, an offset of at most
  ``subgoal_range_m`` per axis from the drone *in world coordinates*, toward the mission's
  current target (the simulator's nearest unserved survivor). It sees the lower level's
  goal-free view (position, heading, velocity, lidar, battery, payload) with the target in the
  same world frame as its action: the target's position and its offset from the drone
  (:func:`high_compose`), so "which way" is readable at speed 0.
- **Its reward** is Levy et al.'s sparse one with its lower bound: 0 for the window that
  reaches the target, else -1, and -H (H = the most windows a pursuit can take, mission steps
  over the horizon) for a crash, a depletion or leaving the area, which end the pursuit. TD
  targets are clipped to [-H, 0] (Levy et al. 4.3).
- **Lower level**: goal-conditioned SAC toward the subgoal on the goal task
  (:mod:`eahrl.sim.goal_task`: dense progress reward, reach bonus, time, safety-zone,
  low-battery and crash costs), the same task and view SAC + HER learns, with HER ``future``
  within each window.
- A window ends when the subgoal or the target is reached (HAC stops a level when a higher
  level's goal is achieved), on a crash, after H steps, or when the mission ends.
- **Hindsight action transitions**: the upper transition stores the subgoal the lower level
  achieved (the offset to where the window ended), not the one proposed.
  **Hindsight goal transitions**: HER ``future`` on the upper buffer, whose episodes are the
  pursuits of one target. **Subgoal testing**: with probability ``test_prob`` a window is
  flown by the deterministic lower policy; if it misses the subgoal (and did not reach the
  target or crash, which the hindsight transition already scores), a transition with the
  *proposed* subgoal, reward -H and no bootstrap goes to a penalty buffer, sampled into the
  upper batches at its natural rate (as if it shared the upper buffer).

Any number of environments per seed: the upper buffer keeps a write count per lane
(``lane_heads``), since windows end at different steps in different lanes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.agents.algorithm import Option, UpdateLevel
from eahrl.agents.goal_conditioned import (
    goal_task_reward_fn,
    goal_transition,
    sample_llc,
)
from eahrl.agents.settings import check_ranges
from eahrl.agents.two_level import (
    MissionCounts,
    TwoLevelTrainer,
    hierarchy_algorithm,
    where_done,
)
from eahrl.policies import Policy, learned_policy
from eahrl.rl import buffer as replay
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import Update, after_warm_up
from eahrl.rl.sac import SAC, Batch, SACConfig, SACState
from eahrl.sim.core import step
from eahrl.sim.goal_task import (
    GoalReward,
    check_goal_reward,
    crashed,
    goal_free_reward,
    goal_reached,
    reached_scaled,
)
from eahrl.sim.observations import LLC_CORE, LLC_INPUT, current_goal, llc_compose, llc_core
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import EnvParams, EnvState

LOSS_KEYS = ("losses/llc_qf_loss", "losses/llc_actor_loss", "losses/hlc_qf_loss",
             "losses/hlc_actor_loss")
HIGH_INPUT = LLC_CORE + 4  # core, target (/ area), target - position (/ area)


@dataclass(frozen=True)
class HACConfig:
    """HAC hyperparameters; SAC defaults are the paper's Table 2 (as for the flat agents)."""

    low: SACConfig = field(default_factory=SACConfig)
    """Lower-level SAC."""
    high: SACConfig = field(default_factory=lambda: SACConfig(learning_starts=0))
    """Upper-level SAC (its own warm-up is ``high_learning_starts`` windows)."""
    rewards: GoalReward = field(default_factory=GoalReward)
    """The lower level's goal-task reward constants (those SAC + HER learns with)."""
    horizon: int = 20
    """H: lower-level steps per subgoal at most (the proposed method's T_c)."""
    subgoal_range_m: float = 100.0
    """Largest subgoal offset from the drone, per axis, in world coordinates."""
    test_prob: float = 0.3
    """Probability that a window tests its subgoal (Levy et al.: 0.3)."""
    n_sampled_goal: int = 4
    """HER relabeled samples per real one, both levels."""
    high_buffer_size: int = 100_000
    """Upper replay capacity (windows, all lanes), and that of the penalty buffer."""
    high_learning_starts: int = 100
    """Windows (all lanes) with uniformly random subgoals before the upper level acts on its
    policy."""
    high_updates_every: int = 1
    """Vector steps between two upper-level updates (1: each level gets as many updates per
    environment step as a flat agent)."""

    def __post_init__(self):
        check_ranges(self, positive=("subgoal_range_m",),
                     at_least_one=("horizon", "high_updates_every", "high_buffer_size"),
                     non_negative=("n_sampled_goal", "high_learning_starts"),
                     fractions=("test_prob",))
        check_goal_reward(self.rewards)


def high_bound(params: EnvParams, horizon: int) -> float:
    """H of the upper level: the most windows one pursuit can take."""
    return float(math.ceil(int(params.max_steps) / horizon))


def _core(env: EnvState, params: EnvParams) -> jax.Array:
    # HAC has no battery budget: the budget feature is the charge itself.
    return llc_core(env, params, env.battery_wh)


def high_compose(core: jax.Array, goal: jax.Array) -> jax.Array:
    """The upper level's input: the goal-free core, the target and its offset from the drone,
    all in world coordinates / area (the frame of the subgoal action)."""
    return jnp.concatenate([core, goal, goal - core[..., 0:2]], axis=-1)


def subgoal_from_action(action, position, params: EnvParams, range_m: float):
    return jnp.clip(position + action * range_m, 1.0, params.area_m - 1.0)


def high_reward_fn(params: EnvParams, bound: float):
    """0 when the window's last step reaches the goal, -``bound`` when it crashed, else -1
    (recomputed for relabeled goals; a failed test's -H lives in its own buffer)."""
    def reward(achieved_goal, goal, extras):
        hit = reached_scaled(params, achieved_goal, goal, extras["p0"])
        return jnp.where(hit, 0.0, jnp.where(extras["crash"], -bound, -1.0)).astype(
            jnp.float32)

    return reward


@struct.dataclass
class HACLane:
    """One environment and its current subgoal window."""

    env: EnvState
    subgoal: jax.Array
    """[2] m: where the lower level is sent."""
    action: jax.Array
    """[2] the proposed subgoal, in [-1, 1] (what a failed test penalises)."""
    start_core: jax.Array
    """The goal-free view when the subgoal was proposed."""
    target: jax.Array
    """[2] m: the mission goal the subgoal was proposed toward."""
    steps: jax.Array
    """Steps flown in the window."""
    testing: jax.Array
    """The window tests its subgoal (deterministic lower level)."""
    ep_return: jax.Array
    ep_length: jax.Array


@struct.dataclass
class HACChunk:
    """The chunk's sums."""

    missions: MissionCounts
    windows: jax.Array
    """Subgoal windows that ended."""
    tests_failed: jax.Array
    """Subgoal tests whose subgoal was missed."""
    low_updates: jax.Array
    high_updates: jax.Array
    losses: dict


@struct.dataclass
class HACState:
    """Everything a HAC run is made of (one seed)."""

    low: SACState
    high: SACState
    low_buffer: replay.ReplayBuffer
    """Lower-level steps, one "episode" per window (HER future within it)."""
    high_buffer: replay.ReplayBuffer
    """Upper-level windows, one "episode" per target pursuit; a write count per lane."""
    penalties: replay.Ring
    """Failed subgoal tests (-H, no bootstrap), mixed into every upper batch."""
    lane: HACLane
    """[L] lanes."""
    key: jax.Array
    steps: jax.Array
    """Vector steps taken (environment steps / L)."""
    episodes: jax.Array
    """Missions finished."""
    successes: jax.Array
    chunk: HACChunk


COLUMNS = ("charts/hac_windows", "charts/hac_failed_tests")


class HACTrainer(TwoLevelTrainer):
    algo = "hac"
    policy_parts = ("low.actor_params", "high.actor_params")
    chunk_type = HACChunk
    chunk_counters = ("windows", "tests_failed", "low_updates", "high_updates")
    loss_keys = LOSS_KEYS
    level_columns = COLUMNS
    scan_whole_block = True  # tests/test_fast_blocks.py: high_updates_every > 1

    def __init__(self, config: HACConfig, scenario: Scenario, loop: LoopConfig | None = None):
        super().__init__(config, scenario, loop)
        cfg, n = config, self.n_envs
        self.bound = bound = high_bound(self.params, cfg.horizon)
        self.low = SAC(cfg.low, obs_dim=LLC_INPUT, action_dim=2)
        self.high = SAC(cfg.high, obs_dim=HIGH_INPUT, action_dim=2, target_bounds=(-bound, 0.0))
        self.her = replay.HERConfig(("future",), cfg.n_sampled_goal)
        self.low_reward = goal_task_reward_fn(self.params, cfg.rewards)
        self.high_reward = high_reward_fn(self.params, bound)

        def high_ready(rs):
            # every lane has a window in the upper buffer, and all lanes a batch's worth
            return ((jnp.min(rs.high_buffer.head) >= 1)
                    & (jnp.sum(rs.high_buffer.head) >= cfg.high.batch_size))

        self.schedule = (
            Update("llc", ("low",), self._low_update, LOSS_KEYS[:2], "low_updates",
                   after_warm_up(cfg.low.learning_starts, n)),
            Update("hlc", ("high",), self._high_update, LOSS_KEYS[2:], "high_updates",
                   high_ready, every=cfg.high_updates_every))

    # -- proposing a subgoal --------------------------------------------------------------

    def _lane(self, env, high_actor, key, explore, ep_return, ep_length) -> HACLane:
        """A fresh window in one lane: the upper level's proposal toward the current target."""
        p, cfg = self.params, self.config
        k_a, k_r, k_t = jax.random.split(key, 3)
        core = _core(env, p)
        target = current_goal(env)
        policy = self.high.act(high_actor, high_compose(core, target / p.area_m), k_a)
        action = jnp.where(explore, jax.random.uniform(k_r, (2,), minval=-1.0, maxval=1.0),
                           policy)
        testing = ~explore & (jax.random.uniform(k_t) < cfg.test_prob)
        return HACLane(env=env, action=action, start_core=core, target=target,
                       subgoal=subgoal_from_action(action, env.position, p,
                                                   cfg.subgoal_range_m),
                       steps=jnp.int32(0), testing=testing, ep_return=ep_return,
                       ep_length=ep_length)

    def init(self, key) -> HACState:
        cfg, p, n = self.config, self.params, self.n_envs
        k_low, k_high, k_env, k_lane, k_run = jax.random.split(key, 5)
        low, high = self.low.init(k_low), self.high.init(k_high)
        envs = self._fresh_envs(jax.random.split(k_env, n))
        lanes = jax.vmap(lambda e, k: self._lane(e, high.actor_params, k, jnp.array(True),
                                                 jnp.float32(0.0), jnp.float32(0.0)))(
            envs, jax.random.split(k_lane, n))
        env = jax.tree_util.tree_map(lambda x: x[0], envs)
        core = _core(env, p)
        example = goal_transition(p, core, jnp.zeros(2), core, env.position, env.position,
                                  env.position, jnp.float32(0.0), jnp.array(False),
                                  jnp.array(False), jnp.array(False))
        penalty = Batch(obs=jnp.zeros(HIGH_INPUT), action=jnp.zeros(2),
                        reward=jnp.float32(0.0), next_obs=jnp.zeros(HIGH_INPUT),
                        terminated=jnp.float32(0.0))
        return HACState(
            low=low, high=high, low_buffer=replay.buffer_init(cfg.low.buffer_size, n, example),
            high_buffer=replay.buffer_init(cfg.high_buffer_size, n, example, lane_heads=True),
            penalties=replay.ring_init(cfg.high_buffer_size, penalty), lane=lanes, key=k_run,
            **self._fresh_counters())

    # -- one step -------------------------------------------------------------------------

    def _lane_step(self, lane: HACLane, low_actor, key, explore_low):
        """One environment step of one lane: the lower level's action, the transitions of
        both levels and the penalty of a failed test. The lane comes back continued; where
        its window ended, :meth:`_renew_lanes` replaces it with the next window."""
        cfg, p = self.config, self.params
        k_act, k_rand, k_step, k_reset, k_prop = jax.random.split(key, 5)
        env = lane.env
        core0 = _core(env, p)
        low_in = llc_compose(core0, lane.subgoal / p.area_m)
        action = jnp.where(lane.testing, self.low.act(low_actor, low_in, k_act, True),
                           self.low.act(low_actor, low_in, k_act, False))
        action = jnp.where(explore_low, jax.random.uniform(k_rand, (2,), minval=-1.0,
                                                           maxval=1.0), action)
        _, env1, r_mission, terminated, truncated, info = step(k_step, env, action, p)
        core1 = _core(env1, p)
        p0, p1 = env.position, env1.position
        reached_sub = goal_reached(lane.subgoal, p0, p1, p.reach_radius_m)
        hit_target = goal_reached(lane.target, p0, p1, p.reach_radius_m)
        crash = crashed(info)
        mission_done = terminated | truncated
        ended = (reached_sub | hit_target | crash | mission_done
                 | (lane.steps + 1 >= cfg.horizon))
        other = goal_free_reward(cfg.rewards, p, info)
        low_t = goal_transition(p, core0, action, core1, p0, p1, lane.subgoal, other, crash,
                                reached_sub, ended)
        low_t = low_t.replace(reward=self.low_reward(low_t.achieved_goal, low_t.goal,
                                                     low_t.extras))

        # The upper level at the window's end: the hindsight action transition, and the
        # penalty of a failed test (with the proposed subgoal).
        hindsight = jnp.clip((p1 - lane.start_core[0:2] * p.area_m) / cfg.subgoal_range_m,
                             -1.0, 1.0)
        high_t = goal_transition(p, lane.start_core, hindsight, core1, p0, p1, lane.target,
                                 0.0, crash, hit_target, mission_done)
        high_t = high_t.replace(reward=self.high_reward(high_t.achieved_goal, high_t.goal,
                                                        high_t.extras))
        failed_test = ended & lane.testing & ~reached_sub & ~hit_target & ~crash
        goal = lane.target / p.area_m
        penalty = Batch(obs=high_compose(lane.start_core, goal), action=lane.action,
                        reward=jnp.float32(-self.bound), next_obs=high_compose(core1, goal),
                        terminated=jnp.float32(1.0))

        ep_return = lane.ep_return + r_mission
        ep_length = lane.ep_length + 1
        continued = lane.replace(env=env1, steps=lane.steps + 1, ep_return=ep_return,
                                 ep_length=ep_length)
        events = {"ended": ended, "failed_test": failed_test, "mission_done": mission_done,
                  "success": info["is_success"], "collision": info["collision"],
                  "depleted": info["depleted"], "return": ep_return, "length": ep_length,
                  "k_reset": k_reset, "k_prop": k_prop}
        return continued, low_t, high_t, penalty, events

    def _renew_lanes(self, lanes: HACLane, ev, high_actor, explore_high) -> HACLane:
        """The next window in the lanes whose window ended (a fresh mission first where the
        mission ended)."""
        done = ev["mission_done"]

        def renew(lanes):
            envs = where_done(done, lambda envs: self._fresh_envs(ev["k_reset"]), lanes.env)
            return jax.vmap(lambda e, k, r, n: self._lane(e, high_actor, k, explore_high, r, n))(
                envs, ev["k_prop"], jnp.where(done, 0.0, ev["return"]),
                jnp.where(done, 0.0, ev["length"]))

        return where_done(ev["ended"], renew, lanes)

    def _env_step(self, rs: HACState):
        """One vector step, no update; the keys of the step's two updates."""
        cfg, p, n = self.config, self.params, self.n_envs
        key, k_lanes, k_low, k_high = jax.random.split(rs.key, 4)
        # Warm-ups count environment steps (low) and windows (high), all lanes together.
        explore_low = rs.steps * n < cfg.low.learning_starts
        explore_high = jnp.sum(rs.high_buffer.head) < cfg.high_learning_starts
        lane, low_t, high_t, penalty, ev = jax.vmap(
            self._lane_step, in_axes=(0, None, 0, None))(
            rs.lane, rs.low.actor_params, jax.random.split(k_lanes, n), explore_low)
        lane = self._renew_lanes(lane, ev, rs.high.actor_params, explore_high)
        c = rs.chunk
        rs = rs.replace(
            low_buffer=replay.buffer_add(rs.low_buffer, low_t, cfg.horizon, track_episodes=True),
            high_buffer=replay.buffer_add(rs.high_buffer, high_t, int(p.max_steps),
                                          track_episodes=True, write=ev["ended"]),
            penalties=replay.ring_add(rs.penalties, penalty, ev["failed_test"]), lane=lane,
            key=key, steps=rs.steps + 1,
            chunk=c.replace(windows=c.windows + jnp.sum(ev["ended"]),
                            tests_failed=c.tests_failed + jnp.sum(ev["failed_test"])))
        rs = self._count_missions(rs, ev["mission_done"], ev["success"], ev["collision"],
                                  ev["depleted"], ev["return"], ev["length"])
        return rs, (k_low, k_high)

    # -- updates --------------------------------------------------------------------------

    def _low_update(self, parts, rs: HACState, key):
        cfg = self.config
        batch = sample_llc(rs.low_buffer, key, cfg.low.batch_size, self.her, self.low_reward,
                           self.params)
        agent, info = self.low.update(parts[0], batch, jax.random.fold_in(key, 1))
        return (agent,), (info["losses/qf_loss"], info["losses/actor_loss"])

    def _high_update(self, parts, rs: HACState, key):
        """An upper batch: windows with HER ``future``, failed tests mixed in."""
        cfg, size = self.config, self.config.high.batch_size
        high_buffer, penalties = rs.high_buffer, rs.penalties
        batch = sample_llc(high_buffer, key, size, self.her, self.high_reward, self.params,
                           compose=high_compose)
        # Penalties at their natural rate, as if they shared the upper buffer (Levy et al.
        # store them with the other transitions): a row is one with probability
        # penalties / (penalties + windows).
        pen = replay.ring_sample(penalties, jax.random.fold_in(key, 2), size)
        n_pen = jnp.minimum(penalties.head, cfg.high_buffer_size).astype(jnp.float32)
        n_win = jnp.sum(jnp.minimum(high_buffer.head, replay.capacity_per_lane(
            high_buffer))).astype(jnp.float32)
        take = (jax.random.uniform(jax.random.fold_in(key, 3), (size,))
                < n_pen / (n_pen + n_win))
        batch = jax.tree_util.tree_map(
            lambda b, q: jnp.where(take.reshape((size,) + (1,) * (b.ndim - 1)),
                                   q.astype(b.dtype), b), batch, pen)
        agent, info = self.high.update(parts[0], batch, jax.random.fold_in(key, 1))
        return (agent,), (info["losses/qf_loss"], info["losses/actor_loss"])

    # -- the host side (rl/driver.py's Trainer protocol) ----------------------------------

    def level_row(self, state: HACState, i: int, chunk: HACChunk) -> dict:
        return {"charts/hac_windows": int(chunk.windows),
                "charts/hac_failed_tests": int(chunk.tests_failed)}

    def final_extras(self, state: HACState, i: int) -> dict:
        return {"switch_episode": None}  # no switch; the key every hierarchy's summary has

    def policy(self, parts, name: str = "hac") -> Policy:
        return hac_policy(self, parts.low.actor_params, parts.high.actor_params, name)


@struct.dataclass
class HACPolicyState:
    subgoal: jax.Array
    target: jax.Array
    prev_position: jax.Array
    steps: jax.Array
    started: jax.Array


def hac_policy(trainer: HACTrainer, low_actor, high_actor, name: str = "hac") -> Policy:
    """Both levels, deterministic, with the training loop's window rule."""
    init, act = _hac_policy_fns(trainer)
    return learned_policy(name, init, act, (low_actor, high_actor),
                          upper_goal=lambda ps: ps.subgoal)


@lru_cache(maxsize=32)
def _hac_policy_fns(trainer: HACTrainer):
    # One pair per trainer: rollouts keep their compiled programs per pair (policies.py).
    cfg = trainer.config

    def init(weights, key, state, params):
        return HACPolicyState(subgoal=jnp.asarray(state.position),
                              target=jnp.asarray(state.position),
                              prev_position=jnp.asarray(state.position), steps=jnp.int32(0),
                              started=jnp.array(False))

    def act(weights, key, ps: HACPolicyState, state, params):
        low_actor, high_actor = weights
        p0, p1 = ps.prev_position, state.position
        ended = (~ps.started | (ps.steps >= cfg.horizon)
                 | goal_reached(ps.subgoal, p0, p1, params.reach_radius_m)
                 | goal_reached(ps.target, p0, p1, params.reach_radius_m))
        core = _core(state, params)
        target = current_goal(state)
        proposal = trainer.high.act(high_actor, high_compose(core, target / params.area_m),
                                    key, deterministic=True)
        subgoal = jnp.where(ended, subgoal_from_action(proposal, state.position, params,
                                                       cfg.subgoal_range_m), ps.subgoal)
        target = jnp.where(ended, target, ps.target)
        action = trainer.low.act(low_actor, llc_compose(core, subgoal / params.area_m), key,
                                 deterministic=True)
        steps = jnp.where(ended, 1, ps.steps + 1)
        return action, HACPolicyState(subgoal=subgoal, target=target, prev_position=p1,
                                      steps=steps, started=jnp.array(True))

    return init, act


def check_description(build: dict) -> None:
    """Refuse a run saved before the upper level's world-frame view (it saw another view,
    and was trained on another reward)."""
    rewards = build.get("config", {}).get("rewards", {})
    if "r_l1" in rewards:
        raise ValueError("a hac run from before the world-frame upper view (heading-relative "
                         "upper view, another reward); retrain it")


BOTH_LEVELS = ("hidden", "buffer_size", "batch_size", "learning_rate")
OPTIONS = {**{name: Option((f"low.{name}", f"high.{name}")) for name in BOTH_LEVELS},
           "learning_starts": Option(("low.learning_starts",)),
           "n_sampled_goal": Option(("n_sampled_goal",))}
"""The shared options HAC takes: most set both levels alike."""

ALGORITHM = hierarchy_algorithm(
    HACTrainer, name="hac", label="HAC+SAC",
    summary="HAC with SAC at both levels (Levy et al. 2019), two levels",
    config_type=HACConfig, options=OPTIONS, check=check_description,
    updates=lambda c: {"low": 1.0, "high": 1.0 / c.high_updates_every},
    update_levels=lambda t: (
        UpdateLevel("low", ((t.low, t.config.low.batch_size),), "low_updates"),
        UpdateLevel("high", ((t.high, t.config.high.batch_size),), "high_updates")))
