"""``hac``: Hierarchical Actor-Critic with SAC at both levels (Levy et al., ICLR 2019), two levels.

    trainer = HACTrainer(HACConfig(), load_scenario("train"), LoopConfig(chunk_steps=1000))

- The **upper level** sees the goal-free view (the LLC's core: position, heading, velocity,
  lidar, battery, payload) composed with the mission's current target (the simulator's
  nearest unserved survivor) and proposes a subgoal position: an offset of at most
  ``subgoal_range_m`` from the drone, every H steps or sooner (below). Its reward is HAC's
  sparse one: 0 when the target is reached, else -1.
- The **lower level** is goal-conditioned SAC toward the subgoal on the same eq. 19 view and
  the same step reward as the proposed method's LLC (eq. 20-21 without the budget term,
  which HAC has no budget for), with HER ``future`` within each subgoal window.
- A window ends when the subgoal or the target is reached (HAC stops a level when any higher
  level's goal is achieved), on a crash, after H steps, or when the mission ends.
- **Hindsight action transitions**: the upper transition stores the subgoal the lower level
  actually achieved (the offset to where the window ended), not the one proposed.
  **Hindsight goal transitions**: HER ``future`` on the upper buffer, whose episodes are the
  pursuits of one target. **Subgoal testing**: with probability ``test_prob`` a window is
  flown by the deterministic lower policy; if it misses the subgoal, a transition with the
  *proposed* subgoal and reward ``-H``, without bootstrap, goes to a penalty buffer mixed
  into every upper batch.

One lane (environment) per seed: the upper level writes only at window ends, and the
episode-tracking replay buffer writes all lanes at once.

The lower level's view, reach test, reward and replay sampling are the proposed method's
(:mod:`eahrl.agents.goal_conditioned`); nothing else is shared with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.agents.algorithm import Option
from eahrl.agents.goal_conditioned import (
    HierarchyHost,
    goal_transition,
    hierarchy_algorithm,
    llc_reward_fn,
    reached_batch,
    reached_goal,
    sample_llc,
)
from eahrl.agents.rewards import HRLRewardConfig, check_rewards, llc_reward
from eahrl.agents.settings import check_ranges
from eahrl.policies import Policy
from eahrl.rl import buffer as replay
from eahrl.rl.driver import LoopConfig, loss_means
from eahrl.rl.loop import ChunkedLoop, MissionCounts, mission_row, zero_sums
from eahrl.rl.sac import SAC, Batch, SACConfig, SACState
from eahrl.sim.core import reset, step
from eahrl.sim.observations import LLC_INPUT, current_goal, llc_compose, llc_core
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import EnvParams, EnvState

LOSS_KEYS = ("losses/low_qf_loss", "losses/low_actor_loss", "losses/high_qf_loss",
             "losses/high_actor_loss")


@dataclass(frozen=True)
class HACConfig:
    """HAC hyperparameters; SAC defaults are the paper's Table 2 (as for the flat agents)."""

    low: SACConfig = field(default_factory=SACConfig)
    """Lower-level SAC."""
    high: SACConfig = field(default_factory=lambda: SACConfig(learning_starts=0))
    """Upper-level SAC (its own warm-up is ``high_learning_starts`` windows)."""
    rewards: HRLRewardConfig = field(default_factory=HRLRewardConfig)
    """The lower level's step reward constants (shared with the proposed LLC)."""
    horizon: int = 20
    """H: lower-level steps per subgoal at most (the proposed method's T_c)."""
    subgoal_range_m: float = 100.0
    """Largest subgoal offset from the drone, per axis."""
    test_prob: float = 0.3
    """Probability that a window tests its subgoal (Levy et al.: 0.3)."""
    n_sampled_goal: int = 4
    """HER relabeled samples per real one, both levels."""
    penalty_fraction: float = 0.25
    """Share of each upper batch drawn from the subgoal-testing penalty buffer."""
    high_buffer_size: int = 100_000
    """Upper replay capacity (windows), and that of the penalty buffer."""
    high_learning_starts: int = 100
    """Windows with uniformly random subgoals before the upper level acts on its policy."""
    high_updates_every: int = 4
    """Environment steps between two upper-level updates."""

    def __post_init__(self):
        check_ranges(self, positive=("subgoal_range_m",),
                     at_least_one=("horizon", "high_updates_every", "high_buffer_size"),
                     non_negative=("n_sampled_goal", "high_learning_starts"),
                     fractions=("test_prob", "penalty_fraction"))
        check_rewards(self.rewards)


def _core(env: EnvState, params: EnvParams) -> jax.Array:
    # HAC has no battery budget: the budget feature is the charge itself.
    return llc_core(env, params, env.battery_wh - (env.energy_wh - env.energy_wh))


def subgoal_from_action(action, position, params: EnvParams, range_m: float):
    return jnp.clip(position + action * range_m, 1.0, params.area_m - 1.0)


def high_reward_fn(params: EnvParams):
    """0 when the step that ended the window reached the goal, else -1; the penalty of a failed
    subgoal test is -H (such transitions are never relabeled: they live in their own buffer)."""
    def reward(achieved_goal, goal, extras):
        hit = reached_batch(params, achieved_goal, goal, extras["p0"])
        return jnp.where(hit, 0.0, -1.0).astype(jnp.float32)

    return reward


@struct.dataclass
class HACLane:
    """The one environment of a seed and its current subgoal window."""

    env: EnvState
    subgoal: jax.Array
    """[2] m: where the lower level is sent."""
    action: jax.Array
    """[2] the proposed subgoal, in [-1, 1] (what a failed test penalises)."""
    start_core: jax.Array
    """The upper level's view when the subgoal was proposed."""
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
    """Upper-level windows, one "episode" per target pursuit."""
    penalties: replay.Ring
    """Failed subgoal tests (-H, no bootstrap), mixed into every upper batch."""
    lane: HACLane
    key: jax.Array
    steps: jax.Array
    """Environment steps taken (one lane: vector steps are environment steps)."""
    episodes: jax.Array
    """Missions finished."""
    successes: jax.Array
    chunk: HACChunk


def _zero_chunk() -> HACChunk:
    return zero_sums(HACChunk, LOSS_KEYS, "windows", "tests_failed", "low_updates",
                     "high_updates")


def _lanes(tree):
    return jax.tree_util.tree_map(lambda x: x[None], tree)


COLUMNS = ("charts/episodes_in_chunk", "charts/episodic_return", "charts/episodic_length",
           "charts/success_rate", "charts/collision_rate", "charts/depletion_rate",
           "charts/hac_windows", "charts/hac_failed_tests", "charts/llc_updates",
           "charts/hlc_updates", *LOSS_KEYS)


@dataclass(frozen=True, eq=False)
class HACTrainer(HierarchyHost, ChunkedLoop):
    config: HACConfig
    scenario: Scenario
    loop: LoopConfig = LoopConfig()

    algo = "hac"
    columns = COLUMNS
    policy_parts = ("low.actor_params", "high.actor_params")

    def __post_init__(self):
        if self.loop.n_envs != 1:
            raise ValueError("--n-envs: hac trains one environment per seed (use --seeds "
                             "for more)")
        object.__setattr__(self, "params", self.scenario.to_params())
        object.__setattr__(self, "n_envs", 1)
        object.__setattr__(self, "chunk_steps", self.loop.chunk_steps)
        cfg = self.config
        object.__setattr__(self, "low", SAC(cfg.low, obs_dim=LLC_INPUT, action_dim=2))
        object.__setattr__(self, "high", SAC(cfg.high, obs_dim=LLC_INPUT, action_dim=2))
        object.__setattr__(self, "her", replay.HERConfig(("future",), cfg.n_sampled_goal))
        object.__setattr__(self, "low_reward", llc_reward_fn(self.params, cfg.rewards))
        object.__setattr__(self, "high_reward", high_reward_fn(self.params))

    # -- proposing a subgoal --------------------------------------------------------------

    def _propose(self, high_actor, key, env: EnvState, explore, deterministic=False):
        p, cfg = self.params, self.config
        k_a, k_r, k_t = jax.random.split(key, 3)
        core = _core(env, p)
        target = current_goal(env)
        policy = self.high.act(high_actor, llc_compose(core, target / p.area_m), k_a,
                               deterministic)
        action = jnp.where(explore, jax.random.uniform(k_r, (2,), minval=-1.0, maxval=1.0),
                           policy)
        testing = ~explore & (jax.random.uniform(k_t) < cfg.test_prob)
        return action, core, target, testing

    def _lane(self, env, high_actor, key, explore, ep_return, ep_length) -> HACLane:
        action, core, target, testing = self._propose(high_actor, key, env, explore)
        return HACLane(env=env, action=action, start_core=core, target=target,
                       subgoal=subgoal_from_action(action, env.position, self.params,
                                                   self.config.subgoal_range_m),
                       steps=jnp.int32(0), testing=testing, ep_return=ep_return,
                       ep_length=ep_length)

    def init(self, key) -> HACState:
        cfg, p = self.config, self.params
        k_low, k_high, k_env, k_lane, k_run = jax.random.split(key, 5)
        low, high = self.low.init(k_low), self.high.init(k_high)
        env = reset(k_env, p)[1]
        lane = self._lane(env, high.actor_params, k_lane, jnp.array(True), jnp.float32(0.0),
                          jnp.float32(0.0))
        example = self._transition(_core(env, p), jnp.zeros(2), _core(env, p), env.position,
                                   env.position, env.position, jnp.float32(0.0),
                                   jnp.array(False), jnp.array(False), jnp.array(False))
        penalty = Batch(obs=jnp.zeros(LLC_INPUT), action=jnp.zeros(2), reward=jnp.float32(0.0),
                        next_obs=jnp.zeros(LLC_INPUT), terminated=jnp.float32(0.0))
        return HACState(
            low=low, high=high, low_buffer=replay.buffer_init(cfg.low.buffer_size, 1, example),
            high_buffer=replay.buffer_init(cfg.high_buffer_size, 1, example),
            penalties=replay.ring_init(cfg.high_buffer_size, penalty), lane=lane, key=k_run,
            steps=jnp.int32(0), episodes=jnp.int32(0), successes=jnp.int32(0),
            chunk=_zero_chunk())

    def _transition(self, core0, action, core1, p0, p1, goal_xy, other, crash, reached,
                    ended) -> replay.Transition:
        return goal_transition(self.params, core0, action, core1, p0, p1, goal_xy, other,
                               crash, reached, ended)

    # -- one step -------------------------------------------------------------------------

    def _step(self, rs: HACState, _):
        cfg, p = self.config, self.params
        key, k_act, k_rand, k_step, k_reset, k_prop, k_low, k_high = jax.random.split(rs.key, 8)
        lane, env = rs.lane, rs.lane.env
        explore_low = rs.steps < cfg.low.learning_starts
        explore_high = rs.high_buffer.head < cfg.high_learning_starts
        core0 = _core(env, p)
        policy_action = self.low.act(rs.low.actor_params,
                                     llc_compose(core0, lane.subgoal / p.area_m), k_act,
                                     deterministic=False)
        tested_action = self.low.act(rs.low.actor_params,
                                     llc_compose(core0, lane.subgoal / p.area_m), k_act,
                                     deterministic=True)
        action = jnp.where(lane.testing, tested_action, policy_action)
        action = jnp.where(explore_low, jax.random.uniform(k_rand, (2,), minval=-1.0,
                                                           maxval=1.0), action)
        _, env1, r_mission, terminated, truncated, info = step(k_step, env, action, p)
        core1 = _core(env1, p)
        p0, p1 = env.position, env1.position
        reached_sub = reached_goal(lane.subgoal, p0, p1, p.reach_radius_m)
        hit_target = reached_goal(lane.target, p0, p1, p.reach_radius_m)
        crash = info["collision"] | info["depleted"]
        mission_done = terminated | truncated
        ended = (reached_sub | hit_target | crash | mission_done
                 | (lane.steps + 1 >= cfg.horizon))
        other = llc_reward(cfg.rewards, distance_before_m=0.0, distance_after_m=0.0,
                           reached=False, battery_wh=env1.battery_wh,
                           battery_at_goal_wh=env1.battery_wh,
                           predicted_battery_wh=env1.battery_wh, capacity_wh=p.battery_wh,
                           in_safety_zone=info["in_safety_zone"], collision=crash)
        low_t = self._transition(core0, action, core1, p0, p1, lane.subgoal, other, crash,
                                 reached_sub, ended)
        low_t = _lanes(low_t)
        low_t = low_t.replace(reward=self.low_reward(low_t.achieved_goal, low_t.goal,
                                                     low_t.extras))
        low_buffer = replay.buffer_add(rs.low_buffer, low_t, cfg.horizon, track_episodes=True)

        # Upper level at the window's end: the hindsight action transition, and the penalty
        # of a failed test (with the proposed subgoal).
        hindsight = jnp.clip((p1 - lane.start_core[0:2] * p.area_m) / cfg.subgoal_range_m,
                             -1.0, 1.0)
        high_t = self._transition(lane.start_core, hindsight, core1, p0, p1, lane.target,
                                  0.0, crash, hit_target, mission_done)
        high_t = _lanes(high_t)
        high_t = high_t.replace(reward=self.high_reward(high_t.achieved_goal, high_t.goal,
                                                        high_t.extras))
        high_buffer = jax.lax.cond(
            ended, lambda b: replay.buffer_add(b, high_t, int(p.max_steps), track_episodes=True),
            lambda b: b, rs.high_buffer)
        failed_test = ended & lane.testing & ~reached_sub
        goal = lane.target / p.area_m
        penalty = Batch(obs=llc_compose(lane.start_core, goal)[None], action=lane.action[None],
                        reward=jnp.full((1,), -float(cfg.horizon)),
                        next_obs=llc_compose(core1, goal)[None], terminated=jnp.ones(1))
        penalties = replay.ring_add(rs.penalties, penalty, failed_test[None])

        ep_return = lane.ep_return + r_mission
        ep_length = lane.ep_length + 1
        env_next = jax.lax.cond(mission_done, lambda _: reset(k_reset, p)[1], lambda _: env1,
                                None)
        renewed = self._lane(env_next, rs.high.actor_params, k_prop, explore_high,
                             jnp.where(mission_done, 0.0, ep_return),
                             jnp.where(mission_done, 0.0, ep_length))
        continued = lane.replace(env=env1, steps=lane.steps + 1, ep_return=ep_return,
                                 ep_length=ep_length)
        lane = jax.tree_util.tree_map(lambda a, b: jnp.where(ended, a, b), renewed, continued)

        steps = rs.steps + 1
        losses = dict(rs.chunk.losses)
        low_on = steps >= cfg.low.learning_starts

        def low_update(agent):
            batch = sample_llc(low_buffer, k_low, cfg.low.batch_size, self.her,
                               self.low_reward, p)
            agent, info = self.low.update(agent, batch, jax.random.fold_in(k_low, 1))
            return agent, (info["losses/qf_loss"], info["losses/actor_loss"])

        zero2 = (jnp.float32(0.0),) * 2
        low, l_info = jax.lax.cond(low_on, low_update, lambda a: (a, zero2), rs.low)
        high_on = ((high_buffer.head >= cfg.high.batch_size)
                   & (steps % cfg.high_updates_every == 0))

        def high_update(agent):
            batch = sample_llc(high_buffer, k_high, cfg.high.batch_size, self.her,
                               self.high_reward, p)
            n_pen = max(1, int(cfg.high.batch_size * cfg.penalty_fraction))
            pen = replay.ring_sample(penalties, jax.random.fold_in(k_high, 2), n_pen)
            have = penalties.head > 0
            batch = jax.tree_util.tree_map(
                lambda b, q: b.at[:n_pen].set(jnp.where(
                    have.reshape((1,) * b.ndim), q.astype(b.dtype), b[:n_pen])), batch, pen)
            agent, info = self.high.update(agent, batch, jax.random.fold_in(k_high, 1))
            return agent, (info["losses/qf_loss"], info["losses/actor_loss"])

        high, h_info = jax.lax.cond(high_on, high_update, lambda a: (a, zero2), rs.high)
        for name, v in zip(LOSS_KEYS, (*l_info, *h_info), strict=True):
            losses[name] = losses[name] + v
        c = rs.chunk
        chunk = c.replace(
            missions=c.missions.add(mission_done, info["is_success"], info["collision"],
                                    info["depleted"], jnp.where(mission_done, ep_return, 0.0),
                                    jnp.where(mission_done, ep_length, 0.0)),
            windows=c.windows + ended, tests_failed=c.tests_failed + failed_test,
            low_updates=c.low_updates + low_on, high_updates=c.high_updates + high_on,
            losses=losses)
        rs = HACState(low=low, high=high, low_buffer=low_buffer, high_buffer=high_buffer,
                      penalties=penalties, lane=lane, key=key, steps=steps,
                      episodes=rs.episodes + mission_done,
                      successes=rs.successes + info["is_success"], chunk=chunk)
        return rs, None

    @staticmethod
    def _zero_chunk() -> HACChunk:
        return _zero_chunk()

    # -- the host side (rl/driver.py's Trainer protocol) ----------------------------------

    def metrics_row(self, state: HACState, i: int, chunk: HACChunk) -> dict:
        """Seed ``i``'s metrics.csv row for a chunk (host values)."""
        low, high = int(chunk.low_updates), int(chunk.high_updates)
        row = mission_row(chunk.missions)
        row.update({"charts/hac_windows": int(chunk.windows),
                    "charts/hac_failed_tests": int(chunk.tests_failed),
                    "charts/llc_updates": low, "charts/hlc_updates": high})
        row.update(loss_means(chunk.losses, LOSS_KEYS, "low", low, high))
        return row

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
    cfg = trainer.config

    def init(key, state, params):
        return HACPolicyState(subgoal=jnp.asarray(state.position),
                              target=jnp.asarray(state.position),
                              prev_position=jnp.asarray(state.position), steps=jnp.int32(0),
                              started=jnp.array(False))

    def act(key, ps: HACPolicyState, state, params):
        p0, p1 = ps.prev_position, state.position
        ended = (~ps.started | (ps.steps >= cfg.horizon)
                 | reached_goal(ps.subgoal, p0, p1, params.reach_radius_m)
                 | reached_goal(ps.target, p0, p1, params.reach_radius_m))
        core = _core(state, params)
        target = current_goal(state)
        proposal = trainer.high.act(high_actor, llc_compose(core, target / params.area_m), key,
                                    deterministic=True)
        subgoal = jnp.where(ended, subgoal_from_action(proposal, state.position, params,
                                                       cfg.subgoal_range_m), ps.subgoal)
        target = jnp.where(ended, target, ps.target)
        action = trainer.low.act(low_actor, llc_compose(core, subgoal / params.area_m), key,
                                 deterministic=True)
        steps = jnp.where(ended, 1, ps.steps + 1)
        return action, HACPolicyState(subgoal=subgoal, target=target, prev_position=p1,
                                      steps=steps, started=jnp.array(True))

    return Policy(name, init, act, upper_goal=lambda ps: ps.subgoal)


ALGORITHM = hierarchy_algorithm(
    HACTrainer,
    name="hac", label="HAC+SAC",
    summary="HAC with SAC at both levels (Levy et al. 2019), two levels",
    config_type=HACConfig,
    options={"hidden": Option(("low.hidden", "high.hidden")),
             "buffer_size": Option(("low.buffer_size", "high.buffer_size")),
             "batch_size": Option(("low.batch_size", "high.batch_size")),
             "learning_rate": Option(("low.learning_rate", "high.learning_rate")),
             "learning_starts": Option(("low.learning_starts",)),
             "n_sampled_goal": Option(("n_sampled_goal",))},
    max_envs=1)

