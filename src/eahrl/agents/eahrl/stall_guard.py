"""The stall guard (beyond the paper): a drone at rest while its mission goes on moves again.

A low level can learn a fixed point at rest: in front of an obstacle it brakes, turns a
little one way, then the other, and never accelerates again, hovering until the battery is
empty. Hover costs about 131 W, so a stall of 2 minutes spends over half of the paper's
8 Wh pack without delivering anything. The guard sits between the low level's action and the
drone (after the speed governor) and fires only on that fixed point: the drone is at rest
(below :data:`REST_SPEED_MPS`) and its command would keep it there. It then turns toward the
lidar ray that is free for :data:`FREE_AHEAD_M` and lies closest to the goal's bearing (a
full turn toward the goal's side when no ray is free), and accelerates once the heading is on
a free ray. Landing on the station is no stall: the guard leaves the landing command alone.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.sim.geometry import bearing_to
from eahrl.sim.observations import lidar, ray_offsets
from eahrl.sim.types import EnvParams, EnvState

REST_SPEED_MPS = 0.5
"""Below this speed, and commanded to stay below it, the drone is at rest."""
FREE_AHEAD_M = 20.0
"""A ray is free when its return is this far or further (or it sees nothing): at the
guard's 2 m/s the drone can stop within a metre, so this leaves the safety zone of an
obstacle at the lidar's edge of that ray well ahead."""
ALIGNED_RAD = 0.05
"""A free ray this close to the heading counts as straight ahead: the guard accelerates."""


def at_rest(state: EnvState, action: jax.Array, params: EnvParams) -> jax.Array:
    """The drone stands still and the command would keep it so."""
    wanted = state.speed + jnp.clip(action[0], -1.0, 1.0) * params.max_accel_mps2 * params.dt_s
    return (state.speed < REST_SPEED_MPS) & (wanted < REST_SPEED_MPS)


def unstall(state: EnvState, params: EnvParams, goal_xy: jax.Array) -> jax.Array:
    """The guard's command for a drone at rest: turn to the free ray nearest the goal's
    bearing, accelerate when already on it."""
    bearing = bearing_to(state.position, state.heading, goal_xy)
    free = lidar(state, params) >= jnp.minimum(FREE_AHEAD_M, params.lidar_range_m - 1e-3)
    score = jnp.where(free, jnp.abs(ray_offsets() - bearing), jnp.inf)
    best = jnp.argmin(score)
    turn_to = jnp.where(jnp.any(free), ray_offsets()[best], jnp.sign(bearing) * jnp.pi)
    max_turn = params.max_yaw_rate_rps * params.dt_s
    turn = jnp.clip(turn_to / max_turn, -1.0, 1.0)
    go = jnp.any(free) & (jnp.abs(ray_offsets()[best]) < ALIGNED_RAD)
    return jnp.stack([jnp.where(go, 1.0, 0.0), turn]).astype(jnp.float32)


def guard(action: jax.Array, state: EnvState, params: EnvParams,
          goal_xy: jax.Array) -> jax.Array:
    """``action``, or the guard's command when the drone would stay at rest."""
    return jnp.where(at_rest(state, action, params), unstall(state, params, goal_xy),
                     action).astype(action.dtype)
