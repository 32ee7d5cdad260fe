"""The lidar speed governor (beyond the paper): never faster than the lidar can stop.

A filter between the LLC's action and the simulator, on in training and in test when
``EAHRLConfig.governor`` is set. It lowers the speed command (never raises it, never touches the
turn) to the largest speed ``v1`` at which the drone can still stop short of the nearest return
on the rays that cover the step's path, safety zone included:

    (v0 + v1) / 2 · dt  +  v1² / (2 a)  +  safety distance + 1 m  <=  free range along the path

(the step's own travel at its mean speed, then a full brake at ``a = max_accel_mps2``), and
caps it at the power model's best-range speed for the current mass (the speed of least energy
per metre, where the planner cruises). Rays that cover the path: the two bracketing the new
heading (or the one aligned with it), plus any ray within two ray spacings whose return lies
within an obstacle radius plus the safety distance of the path's line, each return projected
onto the path. A ray that sees nothing says the path is free up to the lidar's range; stopping
within it allows ~11.6 m/s (50 m range, 2 m/s² braking, 3.5 m zone), so in the open the
best-range cap (9.9-11.4 m/s) binds first.

The LLC's own action is what its replay stores: the governor is part of the world it learns
in, as the motor limits are.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.energy.power_model import electrical_power
from eahrl.sim.observations import lidar, ray_offsets
from eahrl.sim.types import LIDAR_FOV_RAD, N_LIDAR_RAYS, EnvParams, EnvState

RAY_SPACING_RAD = LIDAR_FOV_RAD / (N_LIDAR_RAYS - 1)
SPEED_SAMPLES = 256  # grid of the best-range search (0.07 m/s steps at 20 m/s)
MIN_RANGE_SPEED_MPS = 2.0  # below, energy per metre is hover over a crawl: never the best
STOP_SLACK_M = 1.0  # kept beyond the zone: a brake's last step of a few cm/s still moves


def best_range_speed(params: EnvParams, mass_kg) -> jax.Array:
    """Speed (m/s) of least level-flight energy per metre at this mass, from the power model."""
    v = jnp.linspace(MIN_RANGE_SPEED_MPS, params.max_speed_mps, SPEED_SAMPLES)
    per_metre = electrical_power(params.power, v, mass_kg) / v
    return v[jnp.argmin(per_metre)]


def free_range_along(ranges, turn_rad, params: EnvParams) -> jax.Array:
    """Free distance (m) along a path ``turn_rad`` off the heading, from the lidar's ranges."""
    theta = ray_offsets() - turn_rad  # each ray's angle to the path
    hit = ranges < params.lidar_range_m - 1e-3
    lateral = jnp.abs(ranges * jnp.sin(theta))
    corridor = params.obstacle_radius_m + params.safety_distance_m
    cover = (jnp.abs(theta) < RAY_SPACING_RAD - 1e-6) | (
        (jnp.abs(theta) < 2 * RAY_SPACING_RAD) & hit & (lateral < corridor))
    along = jnp.where(hit, ranges * jnp.cos(theta), params.lidar_range_m)
    return jnp.min(jnp.where(cover, along, jnp.inf))


def stopping_speed(v0, free_m, params: EnvParams) -> jax.Array:
    """The largest end-of-step speed that still stops the safety zone (plus ``STOP_SLACK_M``)
    short of ``free_m``: the root of v1²/(2a) + v1·dt/2 + (v0·dt/2 + zone + slack - free) = 0
    (0 if none)."""
    a, dt = params.max_accel_mps2, params.dt_s
    c = v0 * dt / 2 + params.safety_distance_m + STOP_SLACK_M - free_m
    disc = (dt / 2) ** 2 - 2.0 * c / a
    return jnp.where(disc >= 0, a * (-dt / 2 + jnp.sqrt(jnp.maximum(disc, 0.0))), 0.0)


def turn_speed(state: EnvState, goal_xy, params: EnvParams) -> jax.Array:
    """The largest speed whose tightest turn still passes within half the reach radius of
    ``goal_xy`` (inf when any speed does).

    At speed v the tightest turn is a circle of radius rho = v / max_yaw_rate tangent to the
    heading; a goal inside it by more than the reach radius is orbited for ever (at 10.3 m/s
    and π/6 rad/s the circle's radius is 19.7 m, and a drone circles a survivor 18 m off
    until its battery runs out). With the goal at distance d and bearing b off the heading, and
    r half the reach radius (the 1 s steps cut the circle's corners), the turn passes within
    r when rho <= (d² - r²) / (2 (d |sin b| - r)), which holds at any speed when
    d |sin b| <= r."""
    r = 0.5 * params.reach_radius_m
    offset = goal_xy - state.position
    d = jnp.linalg.norm(offset)
    lateral = jnp.abs(jnp.cos(state.heading) * offset[1] - jnp.sin(state.heading) * offset[0])
    gap = lateral - r
    rho = (d**2 - r**2) / (2.0 * jnp.maximum(gap, 1e-6))
    return jnp.where(gap > 0, params.max_yaw_rate_rps * rho, jnp.inf)


def govern(state: EnvState, action: jax.Array, params: EnvParams,
           goal_xy: jax.Array | None = None) -> jax.Array:
    """``action`` with its speed command lowered to what the lidar and the best range allow
    (and, given the option's ``goal_xy``, the turn onto it: :func:`turn_speed`)."""
    action = jnp.clip(action, -1.0, 1.0)
    a, dt = params.max_accel_mps2, params.dt_s
    turn = action[1] * params.max_yaw_rate_rps * dt
    free = free_range_along(lidar(state, params), turn, params)
    cap = jnp.minimum(stopping_speed(state.speed, free, params),
                      best_range_speed(params, state.total_mass_kg(params)))
    if goal_xy is not None:
        cap = jnp.minimum(cap, turn_speed(state, goal_xy, params))
    wanted = jnp.clip(state.speed + action[0] * a * dt, 0.0, params.max_speed_mps)
    braked = jnp.clip((cap - state.speed) / (a * dt), -1.0, 1.0)
    return action.at[0].set(jnp.where(wanted > cap, jnp.minimum(braked, action[0]), action[0]))
