"""The planner's prices in a known steady wind: cruise speed and energy per metre by direction.

In wind the energy of a metre depends on where the leg points: the drone holds a ground speed
``v`` along a unit direction ``d`` and its motors fly the airspeed ``|v d - w|``. Over a
leg the planner picks the ground speed that minimises ``P(m, |v d - w|) / v`` (the best-range
speed over the ground), within the motors' airspeed limit and the speed limit. That depends
on the leg's angle to the wind only, so it is tabulated once per plan on an angle grid
(every 5 degrees of [0, 180]) and interpolated per segment. Only the steady wind is known at
planning time, and the gusts' strength (not their timing): power is convex in airspeed, so
gusts raise the mean power of a leg, and the planner prices each airspeed ``a`` at the RMS
airspeed the gusts give it, ``sqrt(a^2 + 2 sigma^2)`` (two horizontal components of standard
deviation sigma each).

A leg between two key points is priced along its waypoint polyline, segment by segment, so a
path that turns round obstacles pays headwind and tailwind where it flies them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eahrl.planner.cruise import MIN_CRUISE_MPS, CruiseTable

ANGLE_STEP_DEG = 5.0
GROUND_SPEED_STEP_MPS = 0.1


@dataclass(frozen=True)
class WindPricing:
    """Best ground speed and its energy per metre over (mass, angle to the wind)."""

    table: CruiseTable
    wind: np.ndarray  # [2] m/s, the steady wind the plan knows
    gust_std_mps: float
    masses_kg: np.ndarray  # [M] the masses priced (every subset's, in the planner)
    angles_rad: np.ndarray  # [A] angle between the leg and the direction the wind blows to
    speed_grid: np.ndarray  # [M, A] best ground speed, m/s (nan where none is flyable)
    joule_grid: np.ndarray  # [M, A] its energy per metre, J/m (inf where none is flyable)

    @classmethod
    def build(cls, table: CruiseTable, wind, gust_std_mps: float, masses_kg,
              max_speed_mps: float) -> WindPricing:
        wind = np.asarray(wind, np.float64)
        masses = np.atleast_1d(np.asarray(masses_kg, np.float64))
        angles = np.radians(np.arange(0.0, 180.0 + 1e-9, ANGLE_STEP_DEG))
        ground = np.arange(MIN_CRUISE_MPS, max_speed_mps + 1e-9, GROUND_SPEED_STEP_MPS)
        w = float(np.linalg.norm(wind))
        air = np.sqrt(np.maximum(ground[None, :] ** 2 - 2 * ground[None, :] * w
                                 * np.cos(angles)[:, None] + w**2, 0.0))  # [A, G]
        power = table.power(masses[:, None, None], rms_airspeed(air, gust_std_mps)[None])
        cap = np.minimum(table.airspeed_cap(masses), table.grid_speeds_mps[-1])
        usable = air[None] <= cap[:, None, None]  # [M, A, G]
        per_metre = np.where(usable, power / ground[None, None, :], np.inf)
        best = np.argmin(per_metre, axis=-1)
        joule = np.take_along_axis(per_metre, best[..., None], axis=-1)[..., 0]
        speed = np.where(np.isfinite(joule), ground[best], np.nan)
        return cls(table, wind, float(gust_std_mps), masses, angles, speed, joule)

    def _angle(self, directions) -> np.ndarray:
        """Angle (rad, [0, pi]) between each unit direction [..., 2] and the wind."""
        w = float(np.linalg.norm(self.wind))
        toward = self.wind / w if w > 1e-9 else np.array([1.0, 0.0])
        return np.arccos(np.clip(np.asarray(directions) @ toward, -1.0, 1.0))

    def _along(self, grid: np.ndarray, directions) -> np.ndarray:
        """``grid`` [M, A] at each direction: [M, ...] (linear in the angle)."""
        t = self._angle(directions) / np.radians(ANGLE_STEP_DEG)
        i = np.clip(np.floor(t).astype(int), 0, len(self.angles_rad) - 2)
        f = t - i
        return grid[:, i] * (1 - f) + grid[:, i + 1] * f

    def joule_per_m(self, directions) -> np.ndarray:
        return self._along(self.joule_grid, directions)

    def speed(self, directions) -> np.ndarray:
        return self._along(self.speed_grid, directions)

    def mean_joule_per_m(self) -> np.ndarray:
        """[M]: a metre averaged over every direction (for a hop whose way is not known)."""
        return np.mean(self.joule_grid, axis=1)

    def leg_energy_wh(self, polyline: np.ndarray) -> np.ndarray:
        """[M] Wh of flying the polyline [P, 2] at each priced mass."""
        seg = np.diff(np.asarray(polyline, np.float64), axis=0)
        length = np.linalg.norm(seg, axis=-1)
        keep = length > 1e-9
        if not keep.any():
            return np.zeros(len(self.masses_kg))
        directions = seg[keep] / length[keep, None]
        return self.joule_per_m(directions) @ length[keep] / 3600.0


def rms_airspeed(airspeed, gust_std_mps: float):
    """The RMS airspeed a steady airspeed has under gusts of this standard deviation."""
    return np.sqrt(np.asarray(airspeed) ** 2 + 2.0 * gust_std_mps**2)


def directions_of(points: np.ndarray) -> np.ndarray:
    """[P - 1, 2] unit direction of each segment of a polyline ([1, 0] for a zero one)."""
    seg = np.diff(np.asarray(points, np.float64), axis=0)
    length = np.linalg.norm(seg, axis=-1, keepdims=True)
    return np.where(length > 1e-9, seg / np.maximum(length, 1e-12), np.array([1.0, 0.0]))


@dataclass(frozen=True)
class PowerAlong:
    """The cruise table's ``power(mass, speed)`` with each ground speed turned into the
    airspeed of its segment, so the flown-energy estimate (planner.estimate) prices wind."""

    table: CruiseTable
    directions: np.ndarray  # [S, 2] one per segment
    wind: np.ndarray  # [2]
    gust_std_mps: float

    def power(self, mass_kg, ground_speed_mps) -> np.ndarray:
        v = np.asarray(ground_speed_mps, np.float64)[..., None]
        air = np.linalg.norm(v * self.directions - self.wind, axis=-1)
        return self.table.power(mass_kg, rms_airspeed(air, self.gust_std_mps))
