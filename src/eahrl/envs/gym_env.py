"""Gymnasium faces of the JAX core: one mission (:class:`SarDeliveryEnv`) and N missions
stepped in one jitted call (:class:`SarDeliveryVectorEnv`).

Observations are a ``Dict`` with ``observation`` (the flat view), ``achieved_goal`` (the
drone's position / area) and ``desired_goal`` (the current goal survivor's position / area:
the nearest unserved survivor, re-chosen each time the current one is served), so
Stable-Baselines3's HER buffer works unchanged. ``reward_mode="mission"`` (default) returns the
mission reward of :class:`eahrl.sim.MissionReward`; ``reward_mode="goal"`` returns
:meth:`compute_reward`, the sparse goal-reaching reward HER relabels with.

Actions are checked before anything flies: an action of the wrong shape, or with a NaN or
infinite entry, is refused with a one-line ``ValueError`` (the mission is left as it was). A
finite command outside [-1, 1] is clipped, as the core does.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import logger, spaces
from gymnasium.vector import AutoresetMode

from eahrl import sim
from eahrl.sim.observations import current_goal
from eahrl.sim.scenarios import Scenario, load_scenario

GOAL_REACHED_REWARD = 0.0
GOAL_STEP_REWARD = -1.0


def _spaces(params):
    # Every feature is scaled to O(1) (see sim/observations.py); 4 is a loose, honest bound.
    obs = spaces.Box(-4.0, 4.0, (sim.FLAT_FEATURES,), np.float32)
    goal = spaces.Box(-0.5, 1.5, (2,), np.float32)
    return spaces.Dict({"observation": obs, "achieved_goal": goal, "desired_goal": goal})


def goal_dict(obs, state, params):
    """The goal-conditioned observation of one (or, under vmap, many) states."""
    return {
        "observation": obs,
        "achieved_goal": (state.position / params.area_m).astype(jnp.float32),
        "desired_goal": (current_goal(state) / params.area_m).astype(jnp.float32),
    }


def _as_scenario(scenario: str | Scenario) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def _reset_goal(key, params):
    obs, state = sim.reset(key, params)
    return goal_dict(obs, state, params), state


def _step_goal(key, state, action, params):
    obs, state, reward, terminated, truncated, info = sim.step(key, state, action, params)
    return goal_dict(obs, state, params), state, reward, terminated, truncated, info


def _to_numpy(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


def checked_actions(action, shape: tuple[int, ...], name: str = "action") -> jax.Array:
    """``action`` as the float32 array the core takes, or a one-line ValueError.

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
    bad = ~np.isfinite(values)
    if bad.any():
        if len(shape) == 1:
            raise ValueError(f"{name}: every entry must be finite, got {values.tolist()}")
        lanes = sorted({int(i) for i in np.argwhere(bad)[:, 0]})
        raise ValueError(f"{name}: every entry must be finite; lane(s) {lanes} hold "
                         f"{values[lanes[0]].tolist()}" + (" ..." if len(lanes) > 1 else ""))
    return jnp.asarray(np.clip(values, -1.0, 1.0).astype(np.float32))


_STEP_AFTER_END = (
    "You are calling 'step()' even though this environment has already returned {flag} = True. "
    "You should always call 'reset()' once you receive '{flag} = True'; until then every step "
    "leaves the finished mission as it is and returns reward 0 with {flag} = True."
)


class GoalRewardMixin:
    """The goal-reaching reward, shared by the single and the vector env."""

    params: Any

    def compute_reward(self, achieved_goal, desired_goal, info):
        """0 when within the reach radius of the goal, else -1; works on batches (HER)."""
        gap = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        reached = gap * float(self.params.area_m) <= float(self.params.reach_radius_m)
        return np.where(reached, GOAL_REACHED_REWARD, GOAL_STEP_REWARD).astype(np.float32)


class SarDeliveryEnv(GoalRewardMixin, gym.Env):
    """One search-and-rescue delivery mission per episode.

    ``step(action)`` takes an array of shape (2,) (speed and heading commands in [-1, 1]); a
    wrong shape or a NaN or infinite entry is refused with a one-line ``ValueError``.

    Stepping after the end, as Gymnasium's own environments do it (CartPole): once a step has
    returned ``terminated = True`` (or ``truncated = True``), further steps until ``reset()``
    warn once through ``gymnasium.logger.warn``, fly nothing (the finished mission stays frozen,
    see :func:`eahrl.sim.core.step`), and return the final observation, reward 0 (in both reward
    modes) and the same ``terminated`` / ``truncated`` flags; their ``info`` reports no event
    and no energy. Call ``reset()`` to start the next mission.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: str | Scenario = "train", render_mode: str | None = None,
                 reward_mode: str = "mission"):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        if reward_mode not in ("mission", "goal"):
            raise ValueError(f"reward_mode: expected 'mission' or 'goal', got {reward_mode!r}")
        self.scenario = _as_scenario(scenario)
        self.params = self.scenario.to_params()
        self.render_mode = render_mode
        self.reward_mode = reward_mode
        self.observation_space = _spaces(self.params)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._reset = jax.jit(_reset_goal)
        self._step = jax.jit(_step_goal)
        self._state = None
        self._key = None
        self._ended: tuple[bool, bool] | None = None  # (terminated, truncated) once it ended
        self._steps_beyond_end = 0

    @property
    def state(self) -> sim.EnvState:
        return self._state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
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
        if self.reward_mode == "goal":
            reward = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        terminated, truncated = bool(terminated), bool(truncated)
        if terminated or truncated:
            self._ended = (terminated, truncated)
        return obs, float(reward), terminated, truncated, info

    def render(self):
        if self.render_mode != "rgb_array" or self._state is None:
            return None
        from eahrl.viz.mission_plot import state_image

        return state_image(self._state, self.params)


@jax.jit
def _vector_step(keys, states, actions, reset_keys, params):
    obs, states, reward, terminated, truncated, info = jax.vmap(
        _step_goal, in_axes=(0, 0, 0, None))(keys, states, actions, params)
    done = terminated | truncated
    fresh_obs, fresh_states = jax.vmap(_reset_goal, in_axes=(0, None))(reset_keys, params)
    pick = lambda new, old: jnp.where(  # noqa: E731
        done.reshape(done.shape + (1,) * (new.ndim - 1)), new, old)
    next_states = jax.tree_util.tree_map(pick, fresh_states, states)
    next_obs = jax.tree_util.tree_map(pick, fresh_obs, obs)
    return next_obs, next_states, reward, terminated, truncated, info, obs, done


class SarDeliveryVectorEnv(GoalRewardMixin, gym.vector.VectorEnv):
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

    def __init__(self, num_envs: int, scenario: str | Scenario = "train"):
        if num_envs < 1:
            raise ValueError(f"num_envs: must be at least 1, got {num_envs}")
        self.num_envs = num_envs
        self.scenario = _as_scenario(scenario)
        self.params = self.scenario.to_params()
        self.single_observation_space = _spaces(self.params)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._reset = jax.jit(jax.vmap(_reset_goal, in_axes=(0, None)))
        self._states = None
        self._key = None

    @property
    def states(self) -> sim.EnvState:
        """The lanes' missions in flight (batched :class:`eahrl.sim.EnvState`)."""
        return self._states

    def reset(self, *, seed: int | None = None, options: dict | None = None):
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
            jax.random.split(k_reset, self.num_envs), self.params)
        infos = _to_numpy(info)
        infos["final_obs"] = _to_numpy(final_obs)
        infos["_final_obs"] = np.asarray(done)
        return (_to_numpy(obs), np.asarray(reward), np.asarray(terminated),
                np.asarray(truncated), infos)
