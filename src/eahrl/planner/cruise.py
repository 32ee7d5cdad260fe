"""Cruise speed and energy per metre as functions of the drone's total mass.

The planner flies every leg at the speed that minimises energy per metre at that leg's mass
(the best-range speed, ~10-11.4 m/s for the default airframe and 0-400 g of payload), and
prices a leg as ``length * P(v*, m) / v*``. Evaluating the JAX power model per mission would
cost a dispatch per call, so a table over a fine mass grid is built once per power model and
interpolated with NumPy on the host.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.energy.power_model import PowerParams, electrical_power, max_feasible_speed
from eahrl.sim.types import EnvParams

MASS_SPAN_KG = 1.0  # payload range the table covers above the airframe mass
MASS_STEP_KG = 0.001  # 1 g: payloads are given in grams
MIN_CRUISE_MPS = 2.0  # below this, energy per metre is dominated by hovering anyway
SPEED_STEP_MPS = 0.05


@dataclass(frozen=True)
class CruiseTable:
    """Best-range speed (m/s) and its energy per metre (J/m) over a grid of total masses."""

    masses_kg: np.ndarray  # [M]
    speed_mps: np.ndarray  # [M] best-range speed
    joule_per_m: np.ndarray  # [M] energy per metre at that speed
    grid_speeds_mps: np.ndarray  # [V]
    power_w: np.ndarray  # [M, V] level, steady flight power (W)
    airspeed_cap_mps: np.ndarray  # [M] fastest steady airspeed the motors hold (<= max speed)

    def power(self, mass_kg, speed_mps) -> np.ndarray:
        """Steady level-flight power (W), bilinear in the table (speeds clipped to it)."""
        m = np.clip((np.asarray(mass_kg) - self.masses_kg[0]) / MASS_STEP_KG, 0,
                    len(self.masses_kg) - 1.000001)
        v = np.clip((np.asarray(speed_mps) - self.grid_speeds_mps[0]) / SPEED_STEP_MPS, 0,
                    len(self.grid_speeds_mps) - 1.000001)
        mi, vi = np.floor(m).astype(int), np.floor(v).astype(int)
        fm, fv = m - mi, v - vi
        p = self.power_w
        low = p[mi, vi] * (1 - fv) + p[mi, vi + 1] * fv
        high = p[mi + 1, vi] * (1 - fv) + p[mi + 1, vi + 1] * fv
        return low * (1 - fm) + high * fm

    def airspeed_cap(self, mass_kg) -> np.ndarray:
        return np.interp(mass_kg, self.masses_kg, self.airspeed_cap_mps)

    def speed(self, mass_kg) -> np.ndarray:
        return np.interp(mass_kg, self.masses_kg, self.speed_mps)

    def energy_per_m(self, mass_kg) -> np.ndarray:
        return np.interp(mass_kg, self.masses_kg, self.joule_per_m)


def _key(power: PowerParams, max_speed: float) -> tuple:
    # PowerParams leaves may be jax scalars; a tuple of floats makes the cache key hashable.
    return tuple(float(getattr(power, f.name)) for f in fields(power)) + (float(max_speed),)


def cruise_table(params: EnvParams) -> CruiseTable:
    """The table for this scenario's power model and speed limit (built once, then cached)."""
    return _cached_table(_key(params.power, float(params.max_speed_mps)))


@lru_cache(maxsize=16)
def _cached_table(key: tuple) -> CruiseTable:
    names = [f.name for f in fields(PowerParams)]
    values = dict(zip(names, key[:-1], strict=True))
    values["n_rotors"] = int(values["n_rotors"])
    power = PowerParams(**values)
    max_speed = key[-1]
    masses = power.airframe_mass_kg + np.arange(0.0, MASS_SPAN_KG + 1e-9, MASS_STEP_KG)
    speeds = np.arange(0.0, max_speed + 1e-9, SPEED_STEP_MPS)

    @jax.jit
    def table(m, v):
        p = electrical_power(power, v[None, :], m[:, None])  # [M, V] watts
        cap = jax.vmap(lambda mm: max_feasible_speed(power, mm, jnp.float32(max_speed)))(m)
        usable = (v[None, :] <= cap[:, None]) & (v[None, :] >= MIN_CRUISE_MPS)
        j_per_m = jnp.where(usable, p / jnp.maximum(v[None, :], 1e-6), jnp.inf)
        best = jnp.argmin(j_per_m, axis=1)
        return v[best], jnp.take_along_axis(j_per_m, best[:, None], axis=1)[:, 0], p, cap

    v_best, e_best, p, cap = table(jnp.asarray(masses, jnp.float32),
                                   jnp.asarray(speeds, jnp.float32))
    return CruiseTable(masses, np.asarray(v_best, np.float64), np.asarray(e_best, np.float64),
                       speeds, np.asarray(p, np.float64), np.asarray(cap, np.float64))
