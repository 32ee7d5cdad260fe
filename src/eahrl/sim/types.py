"""The simulator's pytrees: mission parameters (fixed per scenario) and mission state.

Sizes are fixed maxima (MAX_TARGETS, MAX_OBSTACLES) with masks, so missions of 3-8 targets and
0-80 obstacles run through one compiled program and can be vmapped together. The mission
reward's constants (``MissionReward``, a field of ``EnvParams``) live in
:mod:`eahrl.sim.mission_reward`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.energy.power_model import PowerParams
from eahrl.sim.mission_reward import MissionReward
from eahrl.sim.wind import WindParams

MAX_TARGETS = 8
MAX_OBSTACLES = 80
N_LIDAR_RAYS = 7  # paper 4.3.2: seven rays over pi radians, pi/6 apart
LIDAR_FOV_RAD = float(jnp.pi)


@struct.dataclass
class EnvParams:
    """Everything that defines a family of missions. Leaves are arrays, so params can be vmapped.

    Built only by :meth:`eahrl.sim.scenarios.Scenario.to_params`, which validates them and
    holds every default (tests build one from ``Scenario(...)`` or ``load_scenario``).
    """

    area_m: float
    n_obstacles: int
    obstacle_radius_m: float
    n_targets: int
    payloads_kg: jax.Array  # [MAX_TARGETS] kg, 0 past n_targets
    start_in_corner: bool
    start_xy: jax.Array  # [2] m, the fixed start when not in a corner
    corner_inset_m: float
    battery_wh: float
    initial_charge_low: float
    initial_charge_high: float
    # Flight and sensing.
    dt_s: float
    max_speed_mps: float
    max_accel_mps2: float  # |speed change| per second at action +-1
    max_yaw_rate_rps: float  # |heading change| per second at action +-1
    lidar_range_m: float
    lidar_sees_boundary: bool  # the area's edge shows on the lidar like a wall
    safety_margin: float  # safety zone width as a fraction of the obstacle radius
    reach_radius_m: float  # a survivor (or the station) within this distance is reached
    max_steps: int
    # Each mission draws its number of targets (obstacles) uniformly from
    # [min_targets, n_targets] ([min_obstacles, n_obstacles]); equal bounds fix it.
    min_targets: int
    min_obstacles: int
    recharge_steps: int  # control steps a recharge takes (counted against max_steps)
    recharge_below_frac: float  # arriving at the station below this charge recharges
    # Mission generation (see sim/mission.py): gaps that keep every target reachable.
    obstacle_gap_m: float  # minimum free gap between obstacle surfaces and to the edge
    target_clearance_m: float  # minimum gap from a target or the start to any obstacle
    power: PowerParams
    reward: MissionReward
    wind: WindParams = WindParams()  # still air unless the scenario sets a wind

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
    # The wind (sim/wind.py): zeros in still air. The steady part is what a forecast knows;
    # the gust is its Ornstein-Uhlenbeck part, advanced with the key carried here.
    wind_steady: jax.Array  # [2] m/s, the direction it blows toward
    wind_gust: jax.Array  # [2] m/s
    wind_key: jax.Array  # [2] uint32

    def wind(self):
        """The wind at the drone now (m/s, [2])."""
        return self.wind_steady + self.wind_gust

    def total_mass_kg(self, params: EnvParams):
        remaining = jnp.sum(jnp.where(self.served, 0.0, self.payloads_kg))
        return params.power.airframe_mass_kg + remaining

    def velocity(self):
        return self.speed * jnp.stack([jnp.cos(self.heading), jnp.sin(self.heading)])
