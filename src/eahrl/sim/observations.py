"""What each consumer sees: pure functions of the state, one per controller.

- :func:`lidar` — the 7-ray range sensor (paper 4.3.2).
- :func:`hlc_observation` — per candidate (every target slot, then the station): distance,
  bearing, payload, served flag (paper eq. 15 without the predictor's column, which the
  battery predictor adds), plus battery, total payload and velocity.
- :func:`llc_core` and :func:`llc_compose` — the low level's view (paper eq. 19 plus the
  payload) in two halves: the goal-free part a replay buffer stores, and the goal-relative
  features composed in for any goal (so a relabeled goal gets a consistent view). Every
  goal-conditioned low level (the proposed method's LLC, HAC's lower level) sees this view.
- :func:`llc_observation` — that view toward one goal without the payload (eq. 19 as the
  paper writes it): the head of the flat agents' view.
- :func:`flat_observation` — one vector for the flat baselines: the LLC view toward the
  current goal followed by the flattened HLC view.

Scales: distances / area, speeds / max speed, battery / capacity, payload in kg, lidar / range,
bearings as (sin, cos) relative to the heading, so every feature is O(1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from eahrl.sim import geometry
from eahrl.sim.types import LIDAR_FOV_RAD, MAX_TARGETS, N_LIDAR_RAYS, EnvParams, EnvState

CANDIDATE_FEATURES = 7  # distance, sin, cos, payload, served, is_station, valid
HLC_GLOBAL_FEATURES = 5  # battery, total payload, vx, vy, vz
LLC_FEATURES = 3 + 3 + N_LIDAR_RAYS + 2
# The low level's view: goal-free core (position / area, heading (sin, cos), v, lidar, budget
# left, battery, payload kg) and the eq. 19 input it composes with a goal.
LLC_CORE = 2 + 2 + 3 + N_LIDAR_RAYS + 3
LLC_INPUT = 3 + 3 + N_LIDAR_RAYS + 3
N_CANDIDATES = MAX_TARGETS + 1
FLAT_FEATURES = LLC_FEATURES + N_CANDIDATES * CANDIDATE_FEATURES + HLC_GLOBAL_FEATURES


# Each lidar ray's angle to the heading (rad): jnp.linspace(-pi/2, pi/2, 7) in float32, bit
# for bit (its last bits are not symmetric: -0.5235987 against 0.52359885, which every result
# so far was flown with). Written out in NumPy because importing the simulator must not start
# JAX's backend: a worker forked from a process whose backend runs deadlocks (see
# eahrl.envs.gym_env), and a NumPy linspace rounds two of the rays otherwise.
_RAY_OFFSETS = np.array([-1.5707964, -1.0471976, -0.5235987, 0.0, 0.52359885, 1.0471976,
                         1.5707964], dtype=np.float32)
assert _RAY_OFFSETS.shape == (N_LIDAR_RAYS,) and abs(_RAY_OFFSETS[-1] - LIDAR_FOV_RAD / 2) < 1e-6


def ray_offsets() -> jax.Array:
    """[N_LIDAR_RAYS] rad: each lidar ray's angle to the heading, as a JAX array (a constant
    under jit, which a traced index can read)."""
    return jnp.asarray(_RAY_OFFSETS)


def lidar(state: EnvState, params: EnvParams) -> jax.Array:
    """Range (m) along each ray to the nearest obstacle (and the area edge), capped at range."""
    angles = state.heading + ray_offsets()
    directions = jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)  # [R, 2]
    d = geometry.ray_circle_distance(
        state.position[None, None, :], directions[:, None, :],
        state.obstacles[None, :, :], params.obstacle_radius_m)  # [R, O]
    d = jnp.min(jnp.where(state.obstacle_mask[None, :], d, jnp.inf), axis=-1)
    edge = geometry.ray_box_distance(state.position[None, :], directions, params.area_m)
    d = jnp.where(params.lidar_sees_boundary, jnp.minimum(d, edge), d)
    return jnp.minimum(d, params.lidar_range_m)


def _relative_bearing(state: EnvState, points):
    delta = points - state.position
    bearing = jnp.arctan2(delta[..., 1], delta[..., 0]) - state.heading
    return jnp.sin(bearing), jnp.cos(bearing), jnp.linalg.norm(delta, axis=-1)


@struct.dataclass
class HLCObservation:
    candidates: jax.Array  # [N_CANDIDATES, CANDIDATE_FEATURES]; last row is the station
    valid: jax.Array  # [N_CANDIDATES] bool: an unserved real target, or the station
    globals: jax.Array  # [HLC_GLOBAL_FEATURES]


def hlc_observation(state: EnvState, params: EnvParams) -> HLCObservation:
    points = jnp.concatenate([state.targets, state.station[None]], axis=0)
    sin_b, cos_b, dist = _relative_bearing(state, points)
    payload = jnp.concatenate([state.payloads_kg, jnp.zeros(1)])
    served = jnp.concatenate([state.served, jnp.zeros(1, bool)])
    is_station = jnp.arange(N_CANDIDATES) == MAX_TARGETS
    valid = jnp.concatenate([state.target_mask & ~state.served, jnp.ones(1, bool)])
    candidates = jnp.stack([dist / params.area_m, sin_b, cos_b, payload,
                            served.astype(jnp.float32), is_station.astype(jnp.float32),
                            valid.astype(jnp.float32)], axis=-1)
    candidates = jnp.where(valid[:, None] | served[:, None], candidates, 0.0)
    velocity = state.velocity() / params.max_speed_mps
    remaining_payload = jnp.sum(jnp.where(state.served, 0.0, state.payloads_kg))
    globals_ = jnp.stack([state.battery_wh / params.battery_wh, remaining_payload,
                          velocity[0], velocity[1], jnp.float32(0.0)])
    return HLCObservation(candidates=candidates, valid=valid, globals=globals_)


def llc_core(state: EnvState, params: EnvParams, budget_left_wh) -> jax.Array:
    """The goal-free part of the low level's view (what its replay buffer stores)."""
    velocity = state.velocity() / params.max_speed_mps
    payload = jnp.sum(jnp.where(state.served, 0.0, state.payloads_kg))
    return jnp.concatenate([
        state.position / params.area_m,
        jnp.stack([jnp.sin(state.heading), jnp.cos(state.heading)]),
        jnp.stack([velocity[0], velocity[1], 0.0]),
        lidar(state, params) / params.lidar_range_m,
        jnp.stack([budget_left_wh / params.battery_wh,
                   state.battery_wh / params.battery_wh, payload]),
    ]).astype(jnp.float32)


def goal_relative(position: jax.Array, sin_h: jax.Array, cos_h: jax.Array,
                  goal: jax.Array) -> jax.Array:
    """[..., 3]: distance from ``position`` to ``goal`` (same units) and the goal's bearing
    (sin, cos) relative to the heading; works on batches (leading axes)."""
    delta = goal - position
    dist = jnp.linalg.norm(delta, axis=-1)
    safe = jnp.maximum(dist, 1e-6)
    sin_b = (delta[..., 1] * cos_h - delta[..., 0] * sin_h) / safe
    cos_b = (delta[..., 0] * cos_h + delta[..., 1] * sin_h) / safe
    return jnp.stack([dist, sin_b, cos_b], axis=-1)


def llc_compose(core: jax.Array, goal: jax.Array) -> jax.Array:
    """Paper eq. 19 (plus the payload) toward ``goal`` (/ area): [D, sin, cos, v, lidar,
    budget left, battery, kg]; works on batches (leading axes)."""
    head = goal_relative(core[..., 0:2], core[..., 2], core[..., 3], goal)
    return jnp.concatenate([head, core[..., 4:]], axis=-1)


def llc_observation(state: EnvState, params: EnvParams, goal_xy, budget_wh) -> jax.Array:
    """The low level's view toward ``goal_xy`` (m) with ``budget_wh`` left, without the
    payload: paper eq. 19 as written, [D, sin, cos, vx, vy, vz, 7 lidar, budget, battery]."""
    return llc_compose(llc_core(state, params, budget_wh), goal_xy / params.area_m)[..., :-1]


def current_goal(state: EnvState) -> jax.Array:
    return state.targets[state.goal_index]


def flat_observation(state: EnvState, params: EnvParams) -> jax.Array:
    """The flat agents' view: LLC view toward the current goal (budget = whole battery)."""
    hlc = hlc_observation(state, params)
    llc = llc_observation(state, params, current_goal(state), state.battery_wh)
    return jnp.concatenate([llc, hlc.candidates.reshape(-1), hlc.globals]).astype(jnp.float32)
