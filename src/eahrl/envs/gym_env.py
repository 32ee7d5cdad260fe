"""Gymnasium faces of the JAX core, two tasks, each honest about its reward.

- ``eahrl/SarDelivery-v0`` (:class:`SarDeliveryEnv`, and N missions stepped in one jitted
  call, :class:`SarDeliveryVectorEnv`): one whole mission per episode; the reward is the
  mission reward (:class:`eahrl.sim.MissionReward`), the one every algorithm is scored with.
  The observation is a ``Dict`` with ``observation`` (the flat view), ``achieved_goal`` (the
  drone's position / area) and ``desired_goal`` (the current goal survivor / area: the
  nearest unserved survivor, re-chosen each time the current one is served). It is *not* a
  goal environment: it has no ``compute_reward``, because the mission reward is not a
  function of the goals (Stable-Baselines3 detects goal environments by that method; its
  ``check_env`` passes here as on a plain ``Dict`` environment).
- ``eahrl/SarDeliveryGoal-v0`` (:class:`SarDeliveryGoalEnv`, and
  :class:`SarDeliveryGoalVectorEnv`): the goal task of :mod:`eahrl.sim.goal_task`, one *leg*
  per episode. ``reset(seed=s)`` starts mission ``s`` (the same mission as ``SarDelivery-v0``
  and ``eahrl evaluate --seed s``); ``desired_goal`` is its current goal survivor / area, fixed
  for the episode; ``achieved_goal`` the position / area; ``observation`` the goal-free
  low-level core (:func:`eahrl.sim.observations.llc_core`, budget = battery): nothing in it
  depends on where the goal or the other survivors are. The reward is
  :func:`eahrl.sim.goal_task.goal_reward` (progress toward the goal, a bonus on reaching it,
  and the goal-free costs: :func:`eahrl.sim.goal_task.goal_free_reward`) and the step's
  reward *is* ``compute_reward(achieved_goal, desired_goal, info)``, bit for bit: ``info``
  carries ``p0`` (the position / area before the step) and ``goal_free_reward``, so a
  relabelled goal gets its exact reward (Stable-Baselines3's ``HerReplayBuffer`` needs
  ``replay_buffer_kwargs={"copy_info_dict": True}`` to hand ``info`` over). Both compute the
  goal-dependent part with one float32 NumPy function (:func:`goal_reward_np`, goal_task's
  formulas; within 1e-5 of its JAX version). The episode terminates when the goal is
  reached, on a crash, or when the mission ends otherwise, and is truncated at the
  scenario's step limit.

Actions are checked before anything flies: an action of the wrong shape, or with a NaN or
infinite entry, is refused with a one-line ``ValueError`` (the mission is left as it was). A
finite command outside [-1, 1] is clipped, as the core does.
"""

from __future__ import annotations

import copy
import functools
import inspect
import os
import pickle

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import logger, spaces
from gymnasium.vector import AutoresetMode

from eahrl import sim
from eahrl.sim import goal_task
from eahrl.sim.batch import where_lanes
from eahrl.sim.core import SEED_LIMIT
from eahrl.sim.goal_task import HUNDRED_M, REACH_TOLERANCE_M, GoalReward
from eahrl.sim.observations import LLC_CORE, current_goal, llc_core
from eahrl.sim.onboard import ONBOARD_SIZE, onboard_vector
from eahrl.sim.scenarios import Scenario, load_scenario

# The ids eahrl.envs registers these under (spelt out here: that package must not import this
# module, which imports JAX, when it registers them; tests/test_gym_goal_env.py keeps them in
# step).
ENV_ID = "eahrl/SarDelivery-v0"
GOAL_ENV_ID = "eahrl/SarDeliveryGoal-v0"


def _spaces(onboard: bool = False):
    # Every feature is scaled to O(1) (see sim/observations.py); 4 is a loose, honest bound.
    obs = spaces.Box(-4.0, 4.0, (sim.FLAT_FEATURES,), np.float32)
    goal = spaces.Box(-0.5, 1.5, (2,), np.float32)
    entries = {"observation": obs, "achieved_goal": goal, "desired_goal": goal}
    if onboard:  # raw units (m, Wh, rad, ...): for trained agents, not for learning from
        entries["onboard"] = spaces.Box(-ONBOARD_BOUND, ONBOARD_BOUND, (ONBOARD_SIZE,),
                                        np.float32)
    return spaces.Dict(entries)


ONBOARD_BOUND = 1e6
"""The onboard entry's loose bound: metres, watt-hours and counts of any mission stay below."""


def goal_dict(obs, state, params, onboard: bool = False):
    """The goal-conditioned observation of one (or, under vmap, many) states; with
    ``onboard``, also what the onboard computer knows (:mod:`eahrl.sim.onboard`)."""
    out = {
        "observation": obs,
        "achieved_goal": (state.position / params.area_m).astype(jnp.float32),
        "desired_goal": (current_goal(state) / params.area_m).astype(jnp.float32),
    }
    if onboard:
        out["onboard"] = onboard_vector(state)
    return out


def _as_scenario(scenario: str | Scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def _reset_goal(key, params, onboard: bool = False):
    obs, state = sim.reset(key, params)
    return goal_dict(obs, state, params, onboard), state


def _step_goal(key, state, action, params, onboard: bool = False):
    obs, state, reward, terminated, truncated, info = sim.step(key, state, action, params)
    return goal_dict(obs, state, params, onboard), state, reward, terminated, truncated, info


def _to_numpy(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def checked_actions(action, shape: tuple[int, ...], name: str = "action") -> jax.Array:
    """``action`` as the float32 array the core takes, or a one-line ValueError.

    Refused and clipped as :func:`checked_actions_np` says; this one returns a JAX array.
    """
    return jnp.asarray(checked_actions_np(action, shape, name))


def checked_actions_np(action, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """``action`` as a float32 NumPy array (a jitted call takes it as it is), or a one-line
    ValueError.

    Refused: anything that is not numbers, a shape other than ``shape``, a NaN or infinite
    entry (the core would fly it: a NaN makes position, battery and reward NaN for the rest of
    the mission). A finite value outside [-1, 1] is clipped here, exactly as the core clips it
    (so a huge float64 does not overflow to infinity in the float32 cast).
    """
    try:
        values = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected numbers of shape {shape}, got {action!r}") from None
    if values.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got shape {values.shape}")
    if not np.isfinite(values).all():
        bad = ~np.isfinite(values)
        if len(shape) == 1:
            raise ValueError(f"{name}: every entry must be finite, got {values.tolist()}")
        lanes = sorted({int(i) for i in np.argwhere(bad)[:, 0]})
        raise ValueError(f"{name}: every entry must be finite; lane(s) {lanes} hold "
                         f"{values[lanes[0]].tolist()}" + (" ..." if len(lanes) > 1 else ""))
    return np.clip(values, -1.0, 1.0).astype(np.float32)


_STEP_AFTER_END = (
    "You are calling 'step()' even though this environment has already returned {flag} = True. "
    "You should always call 'reset()' once you receive '{flag} = True'; until then every step "
    "leaves the finished mission as it is and returns reward 0 with {flag} = True."
)


def check_seed(seed: int | None) -> None:
    """Refuse a ``reset`` seed outside [0, 2^32) (ValueError naming it), as the CLI does:
    seed 2^32 would fly the mission of seed 0."""
    if seed is not None and not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"seed {seed}: seeds must be in [0, 2^32) (mission seeds are 32-bit)")


class _Picklable:
    """Pickles as what its constructor needs and the mission in flight. The compiled programs
    do not pickle; unpickling runs the constructor again, which rebuilds them (they compile on
    first use), and then restores every other attribute: the state, the keys, the random
    generator, the end flags."""

    def __getstate__(self) -> dict:
        kept = {}
        for name, value in self.__dict__.items():
            try:
                pickle.dumps(value)
            except Exception:  # a jitted program, or an object holding one: rebuilt
                continue
            kept[name] = value
        return kept

    def __setstate__(self, kept: dict) -> None:
        wanted = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        type(self).__init__(self, **{name: kept[name] for name in wanted if name in kept})
        self.__dict__.update(kept)


def _backend_started() -> bool:
    from jax._src import xla_bridge  # no public API tells it; without it, assume not

    return bool(getattr(xla_bridge, "backends_are_initialized", lambda: False)())


_FORKED_AFTER_JAX = False  # set in a child forked from a process whose JAX backend ran


def _note_fork() -> None:
    global _FORKED_AFTER_JAX
    _FORKED_AFTER_JAX = _backend_started()


os.register_at_fork(after_in_child=_note_fork)

FORKED_AFTER_JAX = (
    "this process was forked from one whose JAX backend had started, and JAX deadlocks "
    "there; make the async vector env with "
    "vector_kwargs={'context': 'forkserver'} (or 'spawn')")


class _LazyJax:
    """Builds nothing with JAX until first used: the scenario's parameters and the compiled
    programs are made at the first reset. Gymnasium's async vector env makes one env in the
    parent process to read its spaces and then forks its workers; a process whose JAX backend
    has started cannot fork safely (the child deadlocks), so that env must not start it."""

    def __new__(cls, *args, **kwargs):
        # Refused at once rather than left to hang at the first reset.
        if _FORKED_AFTER_JAX:
            raise RuntimeError(FORKED_AFTER_JAX)
        return super().__new__(cls)

    @functools.cached_property
    def params(self) -> sim.EnvParams:
        """The scenario's parameters (made on first use)."""
        return self.scenario.to_params()


class _LazyGoalPrograms(_LazyJax):
    """:class:`_LazyJax` for the goal envs, whose programs hold the parameters."""

    @functools.cached_property
    def _programs(self):
        return _goal_programs(self.scenario, self.reward)

    @functools.cached_property
    def params(self) -> sim.EnvParams:
        """The scenario's parameters (made on first use)."""
        return self._programs.params

    @functools.cached_property
    def _c(self):
        return GoalReward32(self.params, self.reward)


class SarDeliveryEnv(_LazyJax, _Picklable, gym.Env):
    """One search-and-rescue delivery mission per episode; the reward is the mission reward.

    Not a goal environment: the ``Dict`` observation names the current goal
    (``desired_goal``) and the position (``achieved_goal``), but the reward is not a function
    of them, so there is no ``compute_reward`` (the goal task is ``eahrl/SarDeliveryGoal-v0``,
    :class:`SarDeliveryGoalEnv`).

    ``step(action)`` takes an array of shape (2,) (speed and heading commands in [-1, 1]); a
    wrong shape or a NaN or infinite entry is refused with a one-line ``ValueError``.

    ``onboard=True`` adds the entry ``onboard``: what the drone's onboard computer knows, in
    raw units (:mod:`eahrl.sim.onboard`), which a trained agent acts on
    (:func:`eahrl.load_agent`).

    Stepping after the end, as Gymnasium's own environments do it (CartPole): once a step has
    returned ``terminated = True`` (or ``truncated = True``), further steps until ``reset()``
    warn once through ``gymnasium.logger.warn``, fly nothing (the finished mission stays frozen,
    see :func:`eahrl.sim.core.step`), and return the final observation, reward 0 and the
    same ``terminated`` / ``truncated`` flags; their ``info`` reports no event
    and no energy. Call ``reset()`` to start the next mission.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str | Scenario = "train", render_mode: str | None = None,
                 onboard: bool = False):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.scenario = _as_scenario(scenario)
        self.render_mode = render_mode
        self.onboard = bool(onboard)
        self.observation_space = _spaces(self.onboard)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._reset = jax.jit(functools.partial(_reset_goal, onboard=self.onboard))
        self._step = jax.jit(functools.partial(_step_goal, onboard=self.onboard))
        self._state = None
        self._key = None
        self._ended: tuple[bool, bool] | None = None  # (terminated, truncated) once it ended
        self._steps_beyond_end = 0

    @property
    def state(self) -> sim.EnvState:
        return self._state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_seed(seed)
        super().reset(seed=seed)
        # Seed s is mission s everywhere (evaluate, render, this env): see sim.core.mission_key.
        key_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._key, reset_key = sim.mission_key(key_seed)
        obs, self._state = self._reset(reset_key, self.params)
        self._ended = None
        self._steps_beyond_end = 0
        return _to_numpy(obs), {"battery_wh": float(self._state.battery_wh)}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = checked_actions(action, (2,))
        self._key, step_key = jax.random.split(self._key)
        obs, self._state, reward, terminated, truncated, info = self._step(
            step_key, self._state, action, self.params)
        obs = _to_numpy(obs)
        info = {k: (v.item() if v.ndim == 0 else v) for k, v in _to_numpy(info).items()}
        if self._ended is not None:
            # The core froze the finished mission (its step changed nothing); keep its flags.
            terminated, truncated = self._ended
            if self._steps_beyond_end == 0:
                logger.warn(_STEP_AFTER_END.format(
                    flag="terminated" if terminated else "truncated"))
            self._steps_beyond_end += 1
            return obs, 0.0, terminated, truncated, info
        terminated, truncated = bool(terminated), bool(truncated)
        if terminated or truncated:
            self._ended = (terminated, truncated)
        return obs, float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from eahrl.viz.mission_plot import state_image

        return state_image(self._state, self.params)


@functools.partial(jax.jit, static_argnames="onboard")
def _vector_step(keys, states, actions, reset_keys, params, onboard=False):
    obs, states, reward, terminated, truncated, info = jax.vmap(
        functools.partial(_step_goal, onboard=onboard), in_axes=(0, 0, 0, None))(
        keys, states, actions, params)
    done = terminated | truncated
    fresh_obs, fresh_states = jax.vmap(functools.partial(_reset_goal, onboard=onboard),
                                       in_axes=(0, None))(reset_keys, params)
    next_states = where_lanes(done, fresh_states, states)
    next_obs = where_lanes(done, fresh_obs, obs)
    return next_obs, next_states, reward, terminated, truncated, info, obs, done


class SarDeliveryVectorEnv(_LazyJax, _Picklable, gym.vector.VectorEnv):
    """N missions through the JAX core in one jitted, vmapped call, with same-step autoreset.

    ``step(actions)`` takes an array of shape (num_envs, 2); a wrong shape or a NaN or
    infinite entry is refused with a one-line ``ValueError`` naming the lane(s).

    When a mission ends, the returned observation is already the next mission's first one;
    the last observation of the finished mission, the one :class:`SarDeliveryEnv` returns on
    that terminal step, is lane i of ``infos["final_obs"]`` (a batched Dict like the
    observation; lanes that did not finish hold the step's observation) where
    ``infos["_final_obs"][i]`` is true. With this same-step autoreset a lane never steps a
    finished mission: there is no "step after the end" here.

    ``reset(seed=s)`` gives the same missions for the same seed (and different ones for
    another); they are not the single env's missions of seeds s, s + 1, ...
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, scenario: str | Scenario = "train",
                 onboard: bool = False):
        if num_envs < 1:
            raise ValueError(f"num_envs: must be at least 1, got {num_envs}")
        self.num_envs = num_envs
        self.scenario = _as_scenario(scenario)
        self.onboard = bool(onboard)
        self.single_observation_space = _spaces(self.onboard)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(jax.vmap(functools.partial(_reset_goal, onboard=self.onboard),
                                       in_axes=(0, None)))
        self._states = None
        self._key = None

    @property
    def states(self) -> sim.EnvState:
        """The lanes' missions in flight (batched :class:`eahrl.sim.EnvState`)."""
        return self._states

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_seed(seed)
        key_seed = seed if seed is not None else int(np.random.SeedSequence().entropy % 2**31)
        self._key, sub = jax.random.split(jax.random.PRNGKey(key_seed))
        obs, self._states = self._reset(jax.random.split(sub, self.num_envs), self.params)
        return _to_numpy(obs), {}

    def step(self, actions):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        actions = checked_actions(actions, (self.num_envs, 2), name="actions")
        self._key, k_step, k_reset = jax.random.split(self._key, 3)
        obs, self._states, reward, terminated, truncated, info, final_obs, done = _vector_step(
            jax.random.split(k_step, self.num_envs), self._states, actions,
            jax.random.split(k_reset, self.num_envs), self.params, onboard=self.onboard)
        infos = _to_numpy(info)
        infos["final_obs"] = _to_numpy(final_obs)
        infos["_final_obs"] = np.asarray(done)
        return (_to_numpy(obs), np.asarray(reward), np.asarray(terminated),
                np.asarray(truncated), infos)


# ---------------------------------------------------------------------------------------------
# The goal task, one leg per episode: eahrl/SarDeliveryGoal-v0.
# ---------------------------------------------------------------------------------------------

INFO_NEEDED = (
    "compute_reward needs info['p0'] (the position / area before the step) and "
    "info['goal_free_reward'] of each transition, as step() returns them; with "
    "Stable-Baselines3's HerReplayBuffer pass replay_buffer_kwargs={'copy_info_dict': True}")


def _goal_spaces():
    # llc_core: position / area, heading (sin, cos), velocity / max, lidar / range, battery
    # fractions and the payload (kg): all O(1); 4 is a loose, honest bound (as for v0).
    obs = spaces.Box(-4.0, 4.0, (LLC_CORE,), np.float32)
    goal = spaces.Box(-0.5, 1.5, (2,), np.float32)
    return spaces.Dict({"observation": obs, "achieved_goal": goal, "desired_goal": goal})


def goal_observation(state, params):
    """The goal environment's observation of one (or, under vmap, many) states: the goal-free
    low-level core (budget = battery), the position / area and the current goal / area."""
    return {
        "observation": llc_core(state, params, state.battery_wh),
        "achieved_goal": (state.position / params.area_m).astype(jnp.float32),
        "desired_goal": (current_goal(state) / params.area_m).astype(jnp.float32),
    }


# What one goal step brings back to the host, packed into one float32 vector (one
# device-to-host transfer): the core (LLC_CORE), the achieved goal (2), the goal-free reward,
# the battery (Wh), the survivors delivered and the flags below as 0 / 1 (all exact in float32).
_F_ACHIEVED = slice(LLC_CORE, LLC_CORE + 2)
_F_OTHER, _F_BATTERY, _F_DELIVERED = LLC_CORE + 2, LLC_CORE + 3, LLC_CORE + 4
_FLAGS = ("terminated", "truncated", "crashed", "collision", "out_of_bounds", "depleted",
          "mission_success", "in_safety_zone", "recharged")
_F_FLAGS = slice(LLC_CORE + 5, LLC_CORE + 5 + len(_FLAGS))
_TERMINATED, _TRUNCATED = 0, 1


def _goal_reset(reset_key, params):
    _, state = sim.reset(reset_key, params)
    return state, goal_observation(state, params)


def _goal_step(key, state, action, params, cfg: GoalReward):
    _, state, _, terminated, truncated, info = sim.step(key, state, action, params)
    crash = goal_task.crashed(info)
    other = goal_task.goal_free_reward(cfg, params, info)
    obs = goal_observation(state, params)
    flags = jnp.stack([terminated, truncated, crash, info["collision"], info["out_of_bounds"],
                       info["depleted"], info["is_success"], info["in_safety_zone"],
                       info["recharged"]])
    packed = jnp.concatenate([
        obs["observation"], obs["achieved_goal"],
        jnp.stack([other, info["battery_wh"], info["delivered"].astype(jnp.float32)]),
        flags.astype(jnp.float32)]).astype(jnp.float32)
    return state, packed


class _GoalPrograms:
    """The goal env's jitted programs for one scenario and reward, with the parameters baked
    in as constants: a step then takes the key, the state and the action only (no parameter
    pytree to flatten and pass on every call), which took a third off its time on CPU."""

    def __init__(self, scenario: Scenario, cfg: GoalReward):
        self.params = params = scenario.to_params()

        def step(key, state, action):
            key, step_key = jax.random.split(key)
            return (key, *_goal_step(step_key, state, action, params, cfg))

        def step_vector(key, states, actions):
            key, k_step = jax.random.split(key)
            keys = jax.random.split(k_step, actions.shape[0])
            out = jax.vmap(_goal_step, in_axes=(0, 0, 0, None, None))(
                keys, states, actions, params, cfg)
            return (key, *out)

        def reset_lanes(key, states, done):
            """Fresh missions in the lanes where ``done``; the others keep theirs."""
            key, k_reset = jax.random.split(key)
            fresh, obs = jax.vmap(_goal_reset, in_axes=(0, None))(
                jax.random.split(k_reset, done.shape[0]), params)
            return key, where_lanes(done, fresh, states), obs

        self.step = jax.jit(step)
        self.reset = jax.jit(lambda reset_key: _goal_reset(reset_key, params))
        self.step_vector = jax.jit(step_vector)
        self.reset_vector = jax.jit(jax.vmap(lambda k: _goal_reset(k, params)))
        self.reset_lanes = jax.jit(reset_lanes)


@functools.lru_cache(maxsize=16)
def _goal_programs(scenario: Scenario, cfg: GoalReward) -> _GoalPrograms:
    """One set of programs per (scenario, reward): envs of the same scenario share them (and
    their compilation)."""
    return _GoalPrograms(scenario, cfg)


class GoalReward32:
    """The goal task's constants as the float32 numbers the host-side reward uses."""

    def __init__(self, params, cfg: GoalReward):
        self.area = np.float32(params.area_m)
        # As goal_task.goal_reached adds them: float32 reach radius + the round-off slack.
        self.reach_limit = np.float32(params.reach_radius_m) + np.float32(REACH_TOLERANCE_M)
        self.progress = np.float32(cfg.progress_per_100m)
        self.reached = np.float32(cfg.reached)
        self.hundred = np.float32(HUNDRED_M)


def _norm2(v):
    return np.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1])


def goal_reward_np(c: GoalReward32, achieved_goal, goal, p0, other):
    """:func:`eahrl.sim.goal_task.goal_reward` in float32 NumPy, any leading axes: (reward,
    reached). Element by element the same operations whatever the batch shape, so a batch
    gives bit for bit the rewards of its steps one by one."""
    g, q0, q1 = goal * c.area, p0 * c.area, achieved_goal * c.area
    e0, e1, seg = g - q0, g - q1, q1 - q0
    d0, d1 = _norm2(e0), _norm2(e1)
    # geometry.point_segment_distance(g, q0, q1)
    seg_sq = seg[..., 0] * seg[..., 0] + seg[..., 1] * seg[..., 1]
    s = (e0[..., 0] * seg[..., 0] + e0[..., 1] * seg[..., 1]) / np.where(
        seg_sq > 0, seg_sq, np.float32(1.0))
    s = np.clip(s, np.float32(0.0), np.float32(1.0))
    gap = _norm2(g - (q0 + s[..., None] * seg))
    hit = gap <= c.reach_limit
    reward = (c.progress * (d0 - d1) / c.hundred + np.where(hit, c.reached, np.float32(0.0))
              + other)
    return reward.astype(np.float32), hit


def _info_fields(info):
    """(p0, goal-free reward) as float32 arrays from one info dict (possibly of batched
    arrays) or a sequence of per-step info dicts (an object array from a replay buffer)."""
    try:
        if isinstance(info, dict):
            p0, other = info["p0"], info["goal_free_reward"]
        else:
            p0 = [i["p0"] for i in info]
            other = [i["goal_free_reward"] for i in info]
    except (KeyError, TypeError):
        raise ValueError(INFO_NEEDED) from None
    return np.asarray(p0, np.float32), np.asarray(other, np.float32)


_SHARED_ON_COPY = frozenset({bool, int, float, str, type(None), np.float32, np.bool_})


def _immutable(v) -> bool:
    return type(v) in _SHARED_ON_COPY or (type(v) is np.ndarray and not v.flags.writeable)


class StepInfo(dict):
    """A goal step's ``info``: a plain ``dict`` whose deep copy is cheap.

    Replay buffers deep-copy the info of every transition they sample for relabelling
    (Stable-Baselines3's ``HerReplayBuffer`` with ``copy_info_dict=True``: 205 of a batch of
    256, every update), and Python's generic ``copy.deepcopy`` of a dict of a dozen scalars
    costs several times the reward itself. The step's values are immutable (Python scalars,
    and ``p0`` is a read-only array), so a deep copy of them is the dict itself, as for a tuple
    of numbers; once something mutable is in it (what a wrapper adds, e.g. SB3's
    ``terminal_observation``), it is copied: scalars shared, writable arrays copied, the rest
    deep-copied as usual.
    """

    __slots__ = ()

    def __deepcopy__(self, memo):
        for v in self.values():  # a plain loop: this runs ~200 times per SB3 update
            t = type(v)
            if t not in _SHARED_ON_COPY and (t is not np.ndarray or v.flags.writeable):
                break
        else:
            return self
        return StepInfo({k: v if _immutable(v)
                         else v.copy() if type(v) is np.ndarray else copy.deepcopy(v, memo)
                         for k, v in self.items()})


class GoalRewardMixin:
    """``compute_reward`` of the goal task, shared by the single and the vector goal env."""

    _c: GoalReward32

    def compute_reward(self, achieved_goal, desired_goal, info):
        """The step's reward for any goal: :func:`eahrl.sim.goal_task.goal_reward` from the
        step's end (``achieved_goal``), its start (``info["p0"]``) and its goal-free part
        (``info["goal_free_reward"]``). Vectorised: goals of shape [B, 2] with ``info`` a dict
        of batched arrays or a sequence of B info dicts give float32 [B]; goals of shape [2]
        with one info dict give a float32 scalar. Equal, bit for bit, to the reward ``step``
        returned for the same transition and goal."""
        p0, other = _info_fields(info)
        achieved = np.asarray(achieved_goal, np.float32)
        desired = np.asarray(desired_goal, np.float32)
        reward, _ = goal_reward_np(self._c, achieved, desired, p0, other)
        return reward[()] if reward.ndim == 0 else reward


class SarDeliveryGoalEnv(_LazyGoalPrograms, _Picklable, GoalRewardMixin, gym.Env):
    """The goal task, one leg of a mission per episode (``eahrl/SarDeliveryGoal-v0``).

    ``reset(seed=s)`` starts mission ``s`` (:func:`eahrl.sim.mission_key`, as
    :class:`SarDeliveryEnv` does); the episode's goal is the mission's current goal survivor
    then (the nearest one), fixed until the episode ends. Observation: ``observation`` is
    :func:`eahrl.sim.observations.llc_core` with the whole battery as budget (position / area,
    heading, velocity, lidar, battery, payload: no goal information), ``achieved_goal`` the
    position / area, ``desired_goal`` the goal / area.

    Reward: :func:`eahrl.sim.goal_task.goal_reward` with :class:`GoalReward` constants (the
    ``reward`` argument), and it is ``compute_reward(achieved_goal, desired_goal, info)``:
    ``info["p0"]`` (float32 [2]) is the position / area before the step,
    ``info["goal_free_reward"]`` the goal-free part (time, energy, safety zone, low battery,
    crash).
    Ends: ``terminated`` when the step reaches the goal (``info["is_success"]``,
    :func:`eahrl.sim.goal_task.goal_reached`), on a crash (obstacle, area edge, empty battery:
    ``info["crashed"]``) or when the mission ends otherwise; ``truncated`` at the scenario's
    step limit. ``info`` also reports ``mission_success``, ``collision``, ``out_of_bounds``,
    ``depleted``, ``in_safety_zone``, ``recharged``, ``battery_wh`` and ``delivered``.

    Actions as for :class:`SarDeliveryEnv` (shape (2,), NaN and infinity refused). Stepping
    after the end warns once, flies nothing and returns the last observation, reward 0, the
    same flags and an empty ``info`` (no transition happened, so there is nothing for
    ``compute_reward``). Call ``reset()`` to start the next leg.

    The scenario's parameters and the reward constants are compiled into the env's programs
    (shared by every env of the same scenario and reward): ``params`` is fixed once built.
    With Stable-Baselines3: ``SAC("MultiInputPolicy", env, replay_buffer_class=
    HerReplayBuffer, replay_buffer_kwargs={"copy_info_dict": True})`` (without
    ``copy_info_dict`` SB3 hands ``compute_reward`` empty infos, refused with a ValueError
    saying so); run SB3's ``check_env`` on the env itself (``gym.make(...).unwrapped``):
    Gymnasium's wrappers do not forward ``compute_reward``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str | Scenario = "train", render_mode: str | None = None,
                 reward: GoalReward | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.scenario = _as_scenario(scenario)
        self.reward = reward if reward is not None else GoalReward()
        goal_task.check_goal_reward(self.reward)
        self.render_mode = render_mode
        self.observation_space = _goal_spaces()
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._state = None
        self._key = None
        self._obs = None
        self._ended: tuple[bool, bool] | None = None
        self._steps_beyond_end = 0

    @property
    def state(self) -> sim.EnvState:
        return self._state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_seed(seed)
        super().reset(seed=seed)
        key_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._key, reset_key = sim.mission_key(key_seed)
        self._state, obs = self._programs.reset(reset_key)
        self._obs = {k: np.array(v) for k, v in jax.device_get(obs).items()}
        self._obs["achieved_goal"].flags.writeable = False  # the first step's info["p0"]
        self._ended = None
        self._steps_beyond_end = 0
        return self._copy_obs(), {"battery_wh": float(self._state.battery_wh),
                                  "goal_index": int(self._state.goal_index)}

    def _copy_obs(self):
        return {k: v.copy() for k, v in self._obs.items()}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = checked_actions_np(action, (2,))
        if self._ended is not None:
            terminated, truncated = self._ended
            if self._steps_beyond_end == 0:
                logger.warn(_STEP_AFTER_END.format(
                    flag="terminated" if terminated else "truncated"))
            self._steps_beyond_end += 1
            return self._copy_obs(), 0.0, terminated, truncated, {}
        self._key, self._state, packed = self._programs.step(self._key, self._state, action)
        packed = np.array(packed)  # the one device-to-host transfer of the step
        p0, desired = self._obs["achieved_goal"], self._obs["desired_goal"]
        achieved = packed[_F_ACHIEVED]
        achieved.flags.writeable = False  # next step's info["p0"]: see StepInfo
        other = packed[_F_OTHER]
        reward, hit = goal_reward_np(self._c, achieved, desired, p0, other)
        flags = (packed[_F_FLAGS] > 0).tolist()
        reached = bool(hit)
        terminated = reached or flags[_TERMINATED]
        truncated = flags[_TRUNCATED] and not terminated
        info = StepInfo(p0=p0, goal_free_reward=float(other), is_success=reached)
        info.update(zip(_FLAGS[_TRUNCATED + 1:], flags[_TRUNCATED + 1:], strict=True))
        info["battery_wh"] = float(packed[_F_BATTERY])
        info["delivered"] = int(packed[_F_DELIVERED])
        self._obs = {"observation": packed[:LLC_CORE], "achieved_goal": achieved,
                     "desired_goal": desired}
        if terminated or truncated:
            self._ended = (terminated, truncated)
        return self._copy_obs(), float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from eahrl.viz.mission_plot import state_image

        return state_image(self._state, self.params)


class SarDeliveryGoalVectorEnv(_LazyGoalPrograms, _Picklable, GoalRewardMixin,
                                gym.vector.VectorEnv):
    """N legs of the goal task (:class:`SarDeliveryGoalEnv`) in one jitted, vmapped call, with
    same-step autoreset.

    ``step(actions)`` takes an array of shape (num_envs, 2). ``infos`` holds the per-lane
    arrays of the single env's ``info`` (``p0`` [N, 2], ``goal_free_reward`` [N], ...), so
    ``compute_reward(achieved, desired, infos)`` gives the step's rewards. When a leg ends, the
    returned observation is already the next mission's first one; the finished leg's last
    observation is lane i of ``infos["final_obs"]`` where ``infos["_final_obs"][i]``.
    ``reset(seed=s)`` gives the same missions for the same seed (not the single env's missions
    of seeds s, s + 1, ...).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int, scenario: str | Scenario = "train",
                 reward: GoalReward | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs: must be at least 1, got {num_envs}")
        self.num_envs = num_envs
        self.scenario = _as_scenario(scenario)
        self.reward = reward if reward is not None else GoalReward()
        goal_task.check_goal_reward(self.reward)
        self.single_observation_space = _goal_spaces()
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._states = None
        self._key = None
        self._obs = None

    @property
    def states(self) -> sim.EnvState:
        """The lanes' missions in flight (batched :class:`eahrl.sim.EnvState`)."""
        return self._states

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_seed(seed)
        key_seed = seed if seed is not None else int(np.random.SeedSequence().entropy % 2**31)
        self._key, sub = jax.random.split(jax.random.PRNGKey(key_seed))
        self._states, obs = self._programs.reset_vector(jax.random.split(sub, self.num_envs))
        self._obs = {k: np.array(v) for k, v in jax.device_get(obs).items()}
        return {k: v.copy() for k, v in self._obs.items()}, {}

    def step(self, actions):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        actions = checked_actions_np(actions, (self.num_envs, 2), name="actions")
        self._key, self._states, packed = self._programs.step_vector(
            self._key, self._states, actions)
        packed = np.array(packed)
        p0, desired = self._obs["achieved_goal"], self._obs["desired_goal"]
        achieved = packed[:, _F_ACHIEVED].copy()
        other = packed[:, _F_OTHER].copy()
        reward, reached = goal_reward_np(self._c, achieved, desired, p0, other)
        flags = packed[:, _F_FLAGS] > 0
        terminated = reached | flags[:, _TERMINATED]
        truncated = flags[:, _TRUNCATED] & ~terminated
        done = terminated | truncated
        infos = {"p0": p0, "goal_free_reward": other, "is_success": reached}
        infos.update({name: flags[:, i].copy() for i, name in enumerate(_FLAGS)
                      if i > _TRUNCATED})
        infos["battery_wh"] = packed[:, _F_BATTERY].copy()
        infos["delivered"] = packed[:, _F_DELIVERED].astype(np.int32)
        obs = {"observation": packed[:, :LLC_CORE].copy(), "achieved_goal": achieved,
               "desired_goal": desired.copy()}
        infos["final_obs"] = {k: v.copy() for k, v in obs.items()}
        infos["_final_obs"] = done
        if done.any():
            self._key, self._states, fresh = self._programs.reset_lanes(
                self._key, self._states, done)
            for k, v in jax.device_get(fresh).items():
                obs[k][done] = v[done]
        self._obs = obs
        return ({k: v.copy() for k, v in obs.items()}, reward, terminated, truncated, infos)
