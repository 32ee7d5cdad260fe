"""Electrical power of a multirotor in level flight, as a differentiable JAX function.

The form follows the physically grounded decomposition used by Liu et al. (2017), "A power
consumption model for multi-rotor small unmanned aircraft systems" (ICUAS), and the
rotary-wing model of Zeng, Xu & Zhang (2019), "Energy minimization for wireless communication
with rotary-wing UAV" (IEEE TWC):

    P_elec = P_avionics + (P_induced + P_profile + P_parasitic) / eta

with, for total mass m, airspeed v, longitudinal acceleration a and turn rate r:

    D           = 1/2 rho f v^2                              (parasitic drag, flat-plate area f)
    T           = sqrt((m g)^2 + (D + m a)^2 + (m v r)^2)    (rotor thrust, all rotors)
    v_h         = sqrt(T / (2 rho A))                        (hover induced velocity, disk area A)
    v_i         = sqrt(sqrt(v^4/4 + v_h^4) - v^2/2)          (forward-flight induced velocity)
    P_induced   = kappa T v_i
    P_profile   = c_profile T^(3/2) (1 + 3 v^2 / U_tip^2)
    P_parasitic = D v

All coefficients live in :class:`PowerParams`, a pytree, so a fitted file (see
``eahrl energy calibrate``) can replace the literature defaults without touching code.

Default coefficients are literature values scaled to the paper's airframe (Table 3: 1.2726 kg,
four 0.254 m propellers): kappa = 1.15 and U_tip ~ 80 m/s are the typical values of Zeng et al.;
the profile coefficient puts profile power at ~30% of induced power in hover (Liu et al.'s fit
of the 3DR Solo gives a similar share); the flat-plate area scales a ~0.06 m^2 frontal area
with Cd ~ 0.33; eta = 0.7 is a usual motor-plus-ESC efficiency; avionics 10 W.
Resulting figures at 1.2726 kg: hover ~ 143 W, minimum power ~ 110 W near 10 m/s,
best range (J/m) near 14 m/s, ~220 W at 20 m/s.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import struct

GRAVITY = 9.81


@struct.dataclass
class PowerParams:
    """Coefficients of the multirotor power model (SI units)."""

    airframe_mass_kg: float = 1.2726  # paper Table 3, without payload
    rotor_radius_m: float = 0.127  # 0.254 m propeller diameter
    n_rotors: int = struct.field(pytree_node=False, default=4)
    air_density: float = 1.225  # kg/m^3, sea level
    kappa_induced: float = 1.15  # induced-power correction factor
    c_profile: float = 0.49  # W / N^1.5
    tip_speed_mps: float = 80.0  # blade tip speed U_tip
    flat_plate_area_m2: float = 0.02  # C_d * frontal area
    efficiency: float = 0.7  # mechanical -> electrical (motor and ESC)
    avionics_w: float = 10.0  # constant draw of flight controller, radios, sensors
    thrust_coefficient: float = 0.008  # C_T, used only for the motor torque limit
    motor_max_power_w: float = 160.0  # paper Table 3, per motor (electrical)
    motor_max_torque_nm: float = 0.8  # paper Table 3, per motor

    @property
    def disk_area_m2(self) -> float:
        return self.n_rotors * jnp.pi * self.rotor_radius_m**2

    def to_dict(self) -> dict:
        return {k: float(v) if not isinstance(v, int) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> PowerParams:
        """Coefficients from a mapping (a coefficient file's), each checked against its physical
        range (:data:`COEFFICIENT_RANGES`); a bad one is a one-line ValueError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown power-model coefficient(s): {', '.join(unknown)}")
        for key, value in data.items():
            check_coefficient(key, value)
        return cls(**data)

    @classmethod
    def load(cls, path: str | Path) -> PowerParams:
        """Read coefficients from a JSON file: either flat, or under a ``"coefficients"`` key.
        Every coefficient must be there: one left out would be the literature default, which
        belongs to another airframe than the file's (the files have had every coefficient
        from the first)."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: cannot read power-model coefficients ({exc})") from None
        if isinstance(data, dict) and "coefficients" in data:
            data = data["coefficients"]
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a JSON object of coefficients")
        missing = [f.name for f in fields(cls) if f.name not in data]
        if missing:
            raise ValueError(f"{path}: lacks power-model coefficient(s) {', '.join(missing)}")
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None


#: Physical range of each coefficient: (lowest, highest, whether the lowest is allowed).
#: Masses, lengths, density, speeds and limits are positive; the loss coefficients and the
#: avionics draw may be zero; the efficiency is a fraction in (0, 1].
COEFFICIENT_RANGES: dict[str, tuple[float, float, bool]] = {
    "airframe_mass_kg": (0.0, math.inf, False),
    "rotor_radius_m": (0.0, math.inf, False),
    "n_rotors": (1.0, math.inf, True),
    "air_density": (0.0, math.inf, False),
    "kappa_induced": (0.0, math.inf, True),
    "c_profile": (0.0, math.inf, True),
    "tip_speed_mps": (0.0, math.inf, False),
    "flat_plate_area_m2": (0.0, math.inf, True),
    "efficiency": (0.0, 1.0, False),
    "avionics_w": (0.0, math.inf, True),
    "thrust_coefficient": (0.0, math.inf, False),
    "motor_max_power_w": (0.0, math.inf, False),
    "motor_max_torque_nm": (0.0, math.inf, False),
}


def check_coefficient(key: str, value) -> None:
    """Raise a one-line ValueError unless ``value`` is a finite number in the physical range of
    coefficient ``key`` (``n_rotors``: a whole number of at least 1)."""
    lo, hi, closed = COEFFICIENT_RANGES[key]
    try:
        if isinstance(value, bool | str | bytes) or value is None:
            raise TypeError
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(
            f"power-model coefficient {key}: expected a number, got {value!r}"
        ) from None
    if key == "n_rotors" and not value.is_integer():
        raise ValueError(f"power-model coefficient {key}: expected a whole number, got {value!r}")
    ok = math.isfinite(value) and (value >= lo if closed else value > lo) and value <= hi
    if not ok:
        low = f"at least {lo:g}" if closed else f"above {lo:g}"
        high = f" and at most {hi:g}" if math.isfinite(hi) else ""
        raise ValueError(
            f"power-model coefficient {key}: {value:g} is not physical "
            f"(must be finite, {low}{high})"
        )


# ``xp``: the array module, jnp by default. Scenario validation passes NumPy: it runs on the
# host when a scenario is made, and must not start JAX's backend (a process whose backend runs
# cannot fork workers safely, as Gymnasium's async vector env does).


def _thrust(params: PowerParams, speed, mass, accel, turn_rate, xp=jnp):
    drag = 0.5 * params.air_density * params.flat_plate_area_m2 * speed**2
    weight = mass * GRAVITY
    thrust = xp.sqrt(weight**2 + (drag + mass * accel) ** 2 + (mass * speed * turn_rate) ** 2)
    return thrust, drag


def mechanical_power(params: PowerParams, speed, mass, accel=0.0, turn_rate=0.0, xp=jnp):
    """Shaft power of all rotors together (W)."""
    thrust, drag = _thrust(params, speed, mass, accel, turn_rate, xp)
    v_h2 = thrust / (2.0 * params.air_density * params.disk_area_m2)
    v2 = speed**2
    # sqrt(v^4/4 + v_h^4) - v^2/2 written to stay accurate when v >> v_h.
    v_i2 = v_h2**2 / (xp.sqrt(v2**2 / 4.0 + v_h2**2) + v2 / 2.0)
    induced = params.kappa_induced * thrust * xp.sqrt(v_i2)
    profile = params.c_profile * thrust**1.5 * (1.0 + 3.0 * v2 / params.tip_speed_mps**2)
    parasitic = drag * speed
    return induced + profile + parasitic


def electrical_power(params: PowerParams, speed, mass, accel=0.0, turn_rate=0.0):
    """Power drawn from the battery (W). Differentiable in every argument."""
    mech = mechanical_power(params, speed, mass, accel, turn_rate)
    return params.avionics_w + mech / params.efficiency


def motor_load(params: PowerParams, speed, mass, accel=0.0, turn_rate=0.0, xp=jnp):
    """Per-motor electrical power (W) and shaft torque (N m) needed for this flight condition."""
    mech = mechanical_power(params, speed, mass, accel, turn_rate, xp)
    thrust, _ = _thrust(params, speed, mass, accel, turn_rate, xp)
    per_rotor_thrust = thrust / params.n_rotors
    rotor_area = xp.pi * params.rotor_radius_m**2
    omega = xp.sqrt(
        per_rotor_thrust
        / (params.thrust_coefficient * params.air_density * rotor_area * params.rotor_radius_m**2)
    )
    per_motor_mech = mech / params.n_rotors
    return per_motor_mech / params.efficiency, per_motor_mech / omega


def within_motor_limits(params: PowerParams, speed, mass, accel=0.0, turn_rate=0.0, xp=jnp):
    power, torque = motor_load(params, speed, mass, accel, turn_rate, xp)
    return (power <= params.motor_max_power_w) & (torque <= params.motor_max_torque_nm)


def max_feasible_speed(params: PowerParams, mass, speed_cap, iterations: int = 24, xp=jnp):
    """Largest steady level-flight speed in [0, speed_cap] the motors can deliver at this mass.

    Power grows monotonically with speed past the minimum-power speed, so bisection on the
    feasibility predicate finds the limit. Returns 0 when even hover is beyond the motors
    (scenario validation refuses such missions before they reach the simulator).
    """

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        ok = within_motor_limits(params, mid, mass, xp=xp)
        return xp.where(ok, mid, lo), xp.where(ok, hi, mid)

    cap_ok = within_motor_limits(params, speed_cap, mass, xp=xp)
    cap = speed_cap * 1.0
    bounds = (xp.zeros_like(cap), cap)
    if xp is jnp:
        lo, _ = jax.lax.fori_loop(0, iterations, body, bounds)
    else:
        for i in range(iterations):
            bounds = body(i, bounds)
        lo = bounds[0]
    return xp.where(cap_ok, speed_cap, lo)
