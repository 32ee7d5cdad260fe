"""Gymnasium faces of the JAX core: one mission (:class:`SarDeliveryEnv`) and N missions
stepped in one jitted call (:class:`SarDeliveryVectorEnv`).

Observations are a ``Dict`` with ``observation`` (the flat view), ``achieved_goal`` (the
drone's position / area) and ``desired_goal`` (the current goal survivor's position / area:
the nearest unserved survivor, re-chosen each time the current one is served), so
Stable-Baselines3's HER buffer works unchanged. ``reward_mode="mission"`` (default) returns the
mission reward of :class:`eahrl.sim.MissionReward`; ``reward_mode="goal"`` returns
:meth:`compute_reward`, the sparse goal-reaching reward HER relabels with.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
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


class GoalRewardMixin:
    """The goal-reaching reward, shared by the single and the vector env."""

    params: Any

    def compute_reward(self, achieved_goal, desired_goal, info):
        """0 when within the reach radius of the goal, else -1; works on batches (HER)."""
        gap = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        reached = gap * float(self.params.area_m) <= float(self.params.reach_radius_m)
        return np.where(reached, GOAL_REACHED_REWARD, GOAL_STEP_REWARD).astype(np.float32)


class SarDeliveryEnv(GoalRewardMixin, gym.Env):
    """One search-and-rescue delivery mission per episode."""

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

    @property
    def state(self) -> sim.EnvState:
        return self._state

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        # Seed s is mission s everywhere (evaluate, render, this env): see sim.core.mission_key.
        key_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._key, reset_key = sim.mission_key(key_seed)
        obs, self._state = self._reset(reset_key, self.params)
        return _to_numpy(obs), {"battery_wh": float(self._state.battery_wh)}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        self._key, step_key = jax.random.split(self._key)
        action = jnp.asarray(np.asarray(action, np.float32).reshape(2))
        obs, self._state, reward, terminated, truncated, info = self._step(
            step_key, self._state, action, self.params)
        obs = _to_numpy(obs)
        info = {k: (v.item() if v.ndim == 0 else v) for k, v in _to_numpy(info).items()}
        if self.reward_mode == "goal":
            reward = self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        return obs, float(reward), bool(terminated), bool(truncated), info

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
    return next_obs, next_states, reward, terminated, truncated, info, obs


class SarDeliveryVectorEnv(GoalRewardMixin, gym.vector.VectorEnv):
    """N missions through the JAX core in one jitted, vmapped call, with same-step autoreset.

    When a mission ends, the returned observation is already the next mission's first one;
    the last observation of the finished mission is in ``infos["final_obs"]``.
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

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        key_seed = seed if seed is not None else int(np.random.SeedSequence().entropy % 2**31)
        self._key, sub = jax.random.split(jax.random.PRNGKey(key_seed))
        obs, self._states = self._reset(jax.random.split(sub, self.num_envs), self.params)
        return _to_numpy(obs), {}

    def step(self, actions):
        if self._states is None:
            raise RuntimeError("call reset() before step()")
        self._key, k_step, k_reset = jax.random.split(self._key, 3)
        actions = jnp.asarray(np.asarray(actions, np.float32).reshape(self.num_envs, 2))
        obs, self._states, reward, terminated, truncated, info, final_obs = _vector_step(
            jax.random.split(k_step, self.num_envs), self._states, actions,
            jax.random.split(k_reset, self.num_envs), self.params)
        infos = _to_numpy(info)
        infos["final_obs"] = _to_numpy(final_obs)
        return (_to_numpy(obs), np.asarray(reward), np.asarray(terminated),
                np.asarray(truncated), infos)
