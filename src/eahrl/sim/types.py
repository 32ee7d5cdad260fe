"""The simulator's pytrees: mission parameters (fixed per scenario) and mission state.

Sizes are fixed maxima (MAX_TARGETS, MAX_OBSTACLES) with masks, so missions of 3-8 targets and
0-80 obstacles run through one compiled program and can be vmapped together.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.energy.power_model import PowerParams

MAX_TARGETS = 8
MAX_OBSTACLES = 80
N_LIDAR_RAYS = 7  # paper 4.3.2: seven rays over pi radians, pi/6 apart
LIDAR_FOV_RAD = float(jnp.pi)


@struct.dataclass
class MissionReward:
    """The extrinsic, mission-level reward: one function for every algorithm (brief, "Choices").

    The paper gives no constants; these are ours, documented here and kept fixed across
    algorithms. Units: per event, per step, per Wh, per metre.
    """

    delivery: float = 10.0  # each survivor served
    success: float = 20.0  # all survivors served
    collision: float = -20.0  # obstacle hit or area left
    depletion: float = -20.0  # battery ran out
    step: float = -0.01  # each control step (time efficiency)
    energy_per_wh: float = -1.0  # battery energy spent
    progress_per_m: float = 0.02  # metres gained toward the nearest unserved survivor


@struct.dataclass
class EnvParams:
    """Everything that defines a family of missions. Leaves are arrays, so params can be vmapped.

    Built from a :class:`eahrl.sim.scenarios.Scenario`, which validates them; construct it
    directly only in tests.
    """

    area_m: float = 400.0
    n_obstacles: int = 20
    obstacle_radius_m: float = 7.0
    n_targets: int = 4
    payloads_kg: jax.Array = struct.field(
        default_factory=lambda: jnp.array([0.025, 0.025, 0.05, 0.075, 0, 0, 0, 0], jnp.float32)
    )
    start_in_corner: bool = True
    start_xy: jax.Array = struct.field(default_factory=lambda: jnp.array([10.0, 10.0]))
    corner_inset_m: float = 10.0
    battery_wh: float = 8.0  # a scenario keeps it in [0.1, 100] Wh (see Scenario)
    initial_charge_low: float = 0.5
    initial_charge_high: float = 1.0
    # Flight and sensing.
    dt_s: float = 1.0
    max_speed_mps: float = 20.0
    max_accel_mps2: float = 2.0  # |speed change| per second at action +-1
    max_yaw_rate_rps: float = float(jnp.pi / 6)  # |heading change| per second at action +-1
    lidar_range_m: float = 50.0
    lidar_sees_boundary: bool = True  # the area's edge shows on the lidar like a wall
    # Safety zone width as a fraction of the obstacle radius; a scenario keeps it in [0, 1]
    # and the zone within target_clearance_m (see Scenario).
    safety_margin: float = 0.5
    # A survivor (or the station) within this distance is reached; a scenario keeps it in
    # [0.5 m, min(50 m, 10 % of area_m)] (see Scenario).
    reach_radius_m: float = 5.0
    max_steps: int = 500
    # Each mission draws its number of targets (obstacles) uniformly from
    # [min_targets, n_targets] ([min_obstacles, n_obstacles]); equal bounds fix it. Negative:
    # the maximum (what EnvParams built directly in tests get).
    min_targets: int = -1
    min_obstacles: int = -1
    recharge_steps: int = 30  # control steps a recharge takes (counted against max_steps)
    recharge_below_frac: float = 0.95  # arriving at the station below this charge recharges
    # Mission generation (see sim/mission.py): gaps that keep every target reachable.
    obstacle_gap_m: float = 8.0  # minimum free gap between obstacle surfaces and to the edge
    target_clearance_m: float = 12.0  # minimum gap from a target or the start to any obstacle
    power: PowerParams = struct.field(default_factory=PowerParams)
    reward: MissionReward = struct.field(default_factory=MissionReward)

    @property
    def safety_distance_m(self):
        """Distance from an obstacle's surface inside which the safety zone lies."""
        return self.safety_margin * self.obstacle_radius_m


@struct.dataclass
class EnvState:
    """One mission in flight. Layout arrays are padded to the maxima; masks say what is real."""

    position: jax.Array  # [2] m
    speed: jax.Array  # m/s, along the heading
    heading: jax.Array  # rad, 0 = +x, counter-clockwise
    battery_wh: jax.Array
    energy_wh: jax.Array  # spent since reset (recharges do not reset it)
    time_s: jax.Array
    step: jax.Array  # control steps used, recharge time included
    path_length_m: jax.Array
    served: jax.Array  # [MAX_TARGETS] bool
    goal_index: jax.Array  # the survivor the flat view and the goal-conditioned API point at
    at_station: jax.Array  # bool: inside the station's reach radius
    recharge_count: jax.Array
    done: jax.Array  # bool: the mission ended; further steps are no-ops
    targets: jax.Array  # [MAX_TARGETS, 2]
    target_mask: jax.Array  # [MAX_TARGETS] bool
    payloads_kg: jax.Array  # [MAX_TARGETS]
    obstacles: jax.Array  # [MAX_OBSTACLES, 2]
    obstacle_mask: jax.Array  # [MAX_OBSTACLES] bool
    station: jax.Array  # [2]
    layout_ok: jax.Array  # bool: the generator placed every requested obstacle

    def total_mass_kg(self, params: EnvParams):
        remaining = jnp.sum(jnp.where(self.served, 0.0, self.payloads_kg))
        return params.power.airframe_mass_kg + remaining

    def velocity(self):
        return self.speed * jnp.stack([jnp.cos(self.heading), jnp.sin(self.heading)])
