"""What flying a planned path will really cost: time and energy under the speed profile.

The order is chosen on ideal cruise energy (length times energy per metre), but the drone also
accelerates, brakes for corners and crawls round sharp ones; at the calibrated power model's
near-flat power curve that costs in proportion to time. To decide whether a trip fits the
battery, the planner replays the profile segment by segment: speed rises at the simulator's
acceleration, falls at the profile's braking rate, is capped by the segment's cruise speed and
the waypoint limits, and each phase is priced at the steady power of its mean speed. A corner
sharper than one step's yaw adds the steps spent turning at its corner speed.
"""

from __future__ import annotations

import numpy as np

from eahrl.planner.cruise import CruiseTable
from eahrl.planner.profile import PLAN_DECEL_MPS2, turn_angles
from eahrl.planner.wind_pricing import PowerAlong


def segment_costs(points: np.ndarray, speed_limit: np.ndarray, cruise: np.ndarray,
                  mass_kg: np.ndarray, start_speed: float, accel_mps2: float,
                  yaw_per_step_rad: float, dt_s: float,
                  table: CruiseTable | PowerAlong) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and energy (J) of each segment (waypoint i -> i + 1): two [P - 1] arrays.

    ``table`` prices power at a mass and a ground speed: the cruise table in still air, or
    :class:`~eahrl.planner.wind_pricing.PowerAlong` in a known wind.

    mass_kg: [P - 1] total mass on each segment; cruise, speed_limit: [P] as in the plan.
    """
    length = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    n = len(length)
    up, down = accel_mps2, PLAN_DECEL_MPS2
    # Speed reached at each waypoint: the limit, or what acceleration allows from before.
    v = np.empty(n + 1)
    v[0] = min(start_speed, speed_limit[0])
    for i in range(n):
        v[i + 1] = min(speed_limit[i + 1], np.sqrt(v[i] ** 2 + 2 * up * length[i]))
    v0, v1, cap = v[:-1], v[1:], np.maximum(cruise[1:], v[1:])
    cap = np.maximum(cap, v0)
    # Highest speed within the segment: accelerate, then brake to the exit speed.
    peak = np.sqrt((2 * up * down * length + down * v0**2 + up * v1**2) / (up + down))
    peak = np.clip(peak, np.maximum(v0, v1), cap)
    d_up = (peak**2 - v0**2) / (2 * up)
    d_down = (peak**2 - v1**2) / (2 * down)
    d_cruise = np.maximum(length - d_up - d_down, 0.0)
    t_up = (peak - v0) / up
    t_down = (peak - v1) / down
    t_cruise = d_cruise / np.maximum(peak, 1e-6)
    energy = (table.power(mass_kg, 0.5 * (v0 + peak)) * t_up
              + table.power(mass_kg, peak) * t_cruise
              + table.power(mass_kg, 0.5 * (peak + v1)) * t_down)
    # Turning beyond one step's yaw at a corner: charged to the segment leaving it.
    extra_steps = np.maximum(turn_angles(points)[:-1] / yaw_per_step_rad - 1.0, 0.0)
    t_turn = extra_steps * dt_s
    energy = energy + table.power(mass_kg, v0) * t_turn
    return t_up + t_cruise + t_down + t_turn, energy
