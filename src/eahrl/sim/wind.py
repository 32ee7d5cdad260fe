"""Wind: a seeded field per mission, a steady part and gusts, as pure JAX functions.

The model, and why:

* **Uniform in space.** Over a 400 m area at 20-100 m of height the wind a drone meets varies
  far more in time than across the area, so the wind is one vector for the whole mission.
* **Steady part.** Drawn once per mission: speed uniform in ``[speed_low, speed_high]`` and the
  direction it blows *toward* uniform in ``[toward_low, toward_high]`` (radians in the
  simulator's frame: 0 = +x, counter-clockwise, the convention of the drone's heading). It is
  what a forecast or the anemometer at take-off tells the planner and B_est.
* **Gusts.** Each horizontal component is an Ornstein-Uhlenbeck process with stationary standard
  deviation ``gust_std`` and time constant ``gust_time_constant``: the first-order
  (exponential) correlation that the Dryden model gives the along-wind component,
  ``exp(-|t| V / L)``, with ``L / V`` taken as one time constant. The process starts in its
  stationary law and is advanced with its exact discretisation, so the statistics do not
  depend on the control step. The default 5 s is about ``L / V`` for a length scale of
  ~50 m at ~10 m/s, the scales of the low-altitude Dryden model.
* **How the drone meets it.** The drone's autopilot holds the commanded ground velocity (the
  position and velocity modes of PX4 and DJI autopilots do this), so the wind does not push it
  off its path; it changes what holding that velocity costs (the power model is given the
  airspeed, ``|v_ground - wind|``) and how fast the motors can fly along a heading (the
  motor-limited airspeed, not the ground speed, is what the motors cap). See
  :func:`eahrl.sim.core.commanded_motion`.

The randomness of the gusts is carried in the state (``EnvState.wind_key``), so a step stays a
deterministic function of (state, action, params) and every caller's key handling is unchanged.
With ``enabled`` False (still air, the default) nothing here runs: a still-air scenario runs
the same program as before wind existed, bit for bit.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

WIND_STREAM = 2000  # fold_in tag of the per-mission wind's random stream (reset key)
DEFAULT_GUST_TIME_CONSTANT_S = 5.0


@struct.dataclass
class WindParams:
    """The wind of a family of missions (SI units; angles in radians, the heading's frame)."""

    speed_low_mps: float = 0.0
    speed_high_mps: float = 0.0
    toward_low_rad: float = 0.0
    toward_high_rad: float = 2.0 * math.pi
    gust_std_mps: float = 0.0  # stationary standard deviation of each horizontal component
    gust_time_constant_s: float = DEFAULT_GUST_TIME_CONSTANT_S
    # Static: a still-air scenario compiles the program without any wind arithmetic.
    enabled: bool = struct.field(pytree_node=False, default=False)


def still_air_state() -> tuple[jax.Array, jax.Array, jax.Array]:
    """(steady, gust, key) of a mission without wind."""
    return jnp.zeros(2, jnp.float32), jnp.zeros(2, jnp.float32), jnp.zeros(2, jnp.uint32)


def draw(reset_key: jax.Array, wind: WindParams):
    """(steady [2], gust [2], key) of one mission, from the mission's reset key.

    The wind's stream is folded off the reset key, so the layout, start and charge a seed
    draws are the same with and without wind.
    """
    k_speed, k_toward, k_gust, k_next = jax.random.split(
        jax.random.fold_in(reset_key, WIND_STREAM), 4)
    speed = jax.random.uniform(k_speed, minval=wind.speed_low_mps, maxval=wind.speed_high_mps)
    toward = jax.random.uniform(k_toward, minval=wind.toward_low_rad,
                                maxval=wind.toward_high_rad)
    steady = speed * jnp.stack([jnp.cos(toward), jnp.sin(toward)])
    gust = wind.gust_std_mps * jax.random.normal(k_gust, (2,))
    return steady.astype(jnp.float32), gust.astype(jnp.float32), k_next


def advance_gust(key: jax.Array, gust: jax.Array, wind: WindParams, dt_s):
    """(gust after ``dt_s`` seconds, next key): the exact Ornstein-Uhlenbeck transition."""
    k_noise, k_next = jax.random.split(key)
    decay = jnp.exp(-dt_s / wind.gust_time_constant_s)
    noise = wind.gust_std_mps * jnp.sqrt(1.0 - decay**2) * jax.random.normal(k_noise, (2,))
    return (decay * gust + noise).astype(jnp.float32), k_next


def ground_speed_cap(airspeed_cap, direction, wind_vec):
    """The fastest ground speed along the unit ``direction`` whose airspeed
    ``|v direction - wind|`` stays within ``airspeed_cap`` (0 if even holding still needs
    more): the larger root of ``v^2 - 2 v (d . w) + |w|^2 = cap^2``."""
    along = jnp.dot(direction, wind_vec)
    room = airspeed_cap**2 - jnp.dot(wind_vec, wind_vec) + along**2
    return jnp.maximum(along + jnp.sqrt(jnp.maximum(room, 0.0)), 0.0) * (room >= 0.0)


def airspeed(ground_speed, direction, wind_vec):
    """|v direction - wind|: the speed of the air past the drone."""
    return jnp.linalg.norm(ground_speed * direction - wind_vec, axis=-1)
