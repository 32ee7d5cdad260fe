"""Two small JAX problems with known answers, to check that the SAC core learns.

- :class:`Pendulum`: Gymnasium's ``Pendulum-v1`` swing-up, same dynamics, reward, limits and
  200-step time limit (a time-out: it never terminates). A good policy scores about -150
  per episode; random play about -1200.
- :class:`PointGoal`: a point in [-1, 1]^2 must reach a random goal within ``reach``; the
  reward is sparse (0 within reach, else -1), episodes last 50 steps and never terminate.
  Without hindsight relabeling the agent almost never sees a 0; with it, it learns fast.

Both follow the simulator's signatures (``reset(key) -> state``, ``step(key, state, action)
-> (state, reward, terminated, truncated, info)``), actions in [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PendulumState:
    theta: jax.Array
    theta_dot: jax.Array
    t: jax.Array


def angle_normalize(x):
    return ((x + jnp.pi) % (2 * jnp.pi)) - jnp.pi


@dataclass(frozen=True)
class Pendulum:
    """Gymnasium Pendulum-v1 (g = 10): obs (cos, sin, theta_dot), torque = 2 * action."""

    max_speed: float = 8.0
    max_torque: float = 2.0
    dt: float = 0.05
    g: float = 10.0
    m: float = 1.0
    length: float = 1.0
    max_episode_steps: int = 200

    obs_dim = 3
    action_dim = 1

    def reset(self, key: jax.Array) -> PendulumState:
        k1, k2 = jax.random.split(key)
        theta = jax.random.uniform(k1, minval=-jnp.pi, maxval=jnp.pi)
        theta_dot = jax.random.uniform(k2, minval=-1.0, maxval=1.0)
        return PendulumState(theta=theta, theta_dot=theta_dot, t=jnp.int32(0))

    def observe(self, state: PendulumState) -> jax.Array:
        return jnp.stack([jnp.cos(state.theta), jnp.sin(state.theta), state.theta_dot])

    def step(self, key, state: PendulumState, action):
        del key
        u = jnp.clip(action[0] * self.max_torque, -self.max_torque, self.max_torque)
        th, thdot = state.theta, state.theta_dot
        cost = angle_normalize(th) ** 2 + 0.1 * thdot ** 2 + 0.001 * u ** 2
        new_thdot = thdot + (3 * self.g / (2 * self.length) * jnp.sin(th)
                             + 3.0 / (self.m * self.length ** 2) * u) * self.dt
        new_thdot = jnp.clip(new_thdot, -self.max_speed, self.max_speed)
        new_th = th + new_thdot * self.dt
        t = state.t + 1
        new_state = PendulumState(theta=new_th, theta_dot=new_thdot, t=t)
        truncated = t >= self.max_episode_steps
        info = {"is_success": jnp.array(False)}
        return new_state, -cost.astype(jnp.float32), jnp.array(False), truncated, info


@struct.dataclass
class PointGoalState:
    position: jax.Array
    goal: jax.Array
    t: jax.Array


@dataclass(frozen=True)
class PointGoal:
    """Reach a random goal with a point mass; sparse reward, fixed 50-step episodes."""

    step_size: float = 0.1
    reach: float = 0.05
    max_episode_steps: int = 50

    obs_dim = 2  # goal-free observation: the position
    goal_dim = 2
    action_dim = 2

    def reset(self, key: jax.Array) -> PointGoalState:
        k1, k2 = jax.random.split(key)
        return PointGoalState(position=jax.random.uniform(k1, (2,), minval=-1.0, maxval=1.0),
                              goal=jax.random.uniform(k2, (2,), minval=-1.0, maxval=1.0),
                              t=jnp.int32(0))

    def reward(self, achieved_goal, goal, extras=None):
        """0 within reach of the goal, else -1 (batched): the function HER recomputes with."""
        gap = jnp.linalg.norm(achieved_goal - goal, axis=-1)
        return jnp.where(gap <= self.reach, 0.0, -1.0).astype(jnp.float32)

    def step(self, key, state: PointGoalState, action):
        del key
        position = jnp.clip(state.position + self.step_size * jnp.clip(action, -1.0, 1.0),
                            -1.0, 1.0)
        t = state.t + 1
        reward = self.reward(position, state.goal)
        truncated = t >= self.max_episode_steps
        info = {"is_success": truncated & (reward == 0.0)}
        return (PointGoalState(position=position, goal=state.goal, t=t), reward,
                jnp.array(False), truncated, info)
