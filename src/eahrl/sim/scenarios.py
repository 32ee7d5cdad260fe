"""Scenarios: the paper's presets and TOML files, validated before they reach the simulator.

A scenario is what a user writes; :meth:`Scenario.to_params` turns it into the simulator's
:class:`EnvParams`. Every check raises :class:`ScenarioError` with one line that names the
field (and, for a file, the file), so a bad file is refused before anything is compiled or
written: a value of the wrong type names the type expected, and every count and step limit
must fit the 32-bit integers the simulator keeps them in.

Presets (paper 5.3 and 5.4): ``train`` (20 obstacles; 4 targets of 25, 25, 50, 75 g; random
corner start; initial charge drawn from [0.5, 1]) and the test environments ``E1`` (50
obstacles, 3 targets), ``E2`` (30, 3), ``E3`` (30, 5), ``E4`` (30, 7), all 25 g per target,
fixed start in the south-west corner and a full battery, as the paper's tests need no recharge.
"""

from __future__ import annotations

import math
import os
import stat
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from eahrl.energy.power_model import PowerParams, within_motor_limits
from eahrl.sim.mission import cell_capacity
from eahrl.sim.mission_reward import MissionReward
from eahrl.sim.types import MAX_OBSTACLES, MAX_TARGETS, EnvParams
from eahrl.sim.wind import DEFAULT_GUST_TIME_CONSTANT_S, WindParams

DEFAULT_BATTERY_WH = 8.0

# What every scenario shares (no scenario key sets these): the control step, the airframe's
# flight envelope and sensing, the station, and the generator's gaps (see sim/mission.py).
DT_S = 1.0
MAX_SPEED_MPS = 20.0
MAX_ACCEL_MPS2 = 2.0  # |speed change| per second at action +-1
MAX_YAW_RATE_RPS = float(jnp.pi / 6)  # |heading change| per second at action +-1
LIDAR_RANGE_M = 50.0
LIDAR_SEES_BOUNDARY = True  # the area's edge shows on the lidar like a wall
CORNER_INSET_M = 10.0  # a corner start's distance from both edges
RECHARGE_BELOW_FRAC = 0.95  # arriving at the station below this charge recharges
OBSTACLE_GAP_M = 8.0  # minimum free gap between obstacle surfaces and to the edge
TARGET_CLEARANCE_M = 12.0  # minimum gap from a target or the start to any obstacle

# Physical ranges (see the Scenario docstring for why each bound is where it is).
BATTERY_WH_RANGE = (0.1, 100.0)
REACH_RADIUS_MIN_M = 0.5
REACH_RADIUS_MAX_M = 50.0
REACH_RADIUS_MAX_AREA_FRACTION = 0.1
SAFETY_MARGIN_MAX = 1.0
INT32_MAX = 2**31 - 1
"""The simulator holds its counts and its step counter as 32-bit integers on the device: a
larger value overflows when the scenario is turned into arrays, long after it was loaded."""


class ScenarioError(ValueError):
    """A scenario that cannot be generated; the message names the offending field."""


@dataclass(frozen=True)
class Scenario:
    """A family of missions. Units are in the field names; see the README's simulator section.

    Physical ranges (:func:`validate` refuses a value outside, with one line naming the key):

    - ``battery_wh``: from 0.1 Wh to 100 Wh. 0.1 Wh (360 J) is under 3 s of hover for this
      airframe (about 131 W), a tenth of the smallest pack a flying drone carries (Crazyflie:
      250 mAh at 3.7 V, about 0.9 Wh); below it a mission ends before the drone has moved a few
      metres. 100 Wh is over twelve times the paper's 8 Wh and what drones of several kg carry
      (the M100's TB47D: 99.9 Wh); the model keeps the airframe's mass fixed, so a bigger pack
      would fly weightless energy (and the float32 charge's rounding grows with the pack: about
      2e-4 of a step's ~0.04 Wh at 100 Wh).
    - ``reach_radius_m``: from 0.5 m to the smaller of 50 m and 10 % of ``area_m``. 0.5 m is
      about the airframe's own size (four 0.254 m propellers); a smaller radius than the drone
      is no delivery criterion. 50 m is the lidar's range: beyond it the drone would "deliver"
      to survivors it cannot sense. 10 % of the side keeps each reach disc under about 3 % of
      the area, so a mission is still a flight to each survivor (1000 m in a 400 m area
      serves every survivor on the first step, at 0 Wh).
    - ``safety_margin``: from 0 to 1, the safety zone's width as a fraction of the obstacle's
      radius (0.5: 3.5 m for 7 m obstacles), and the zone (``safety_margin`` ×
      ``obstacle_radius_m``) at most the 12 m that the generator keeps between every
      survivor or start and any obstacle surface, so no survivor and no start lies inside
      a safety zone.
    """

    name: str = "custom"
    area_m: float = 400.0
    n_obstacles: int = 20
    obstacle_radius_m: float = 7.0
    n_targets: int = 4
    payloads_g: tuple[float, ...] = (25.0, 25.0, 50.0, 75.0)
    start: str | tuple[float, float] = "corner"
    battery_wh: float = DEFAULT_BATTERY_WH
    initial_charge: float | tuple[float, float] = (0.5, 1.0)
    safety_margin: float = 0.5
    reach_radius_m: float = 5.0
    max_steps: int = 500
    recharge_steps: int = 30
    min_targets: int | None = None
    min_obstacles: int | None = None
    # Wind (sim/wind.py): the steady speed (m/s) and the direction it blows toward (degrees,
    # 0 = +x, counter-clockwise), each a value or a [low, high] range drawn per mission, and
    # the gusts' standard deviation (m/s, per horizontal component) and time constant (s).
    wind_mps: float | tuple[float, float] = 0.0
    wind_toward_deg: float | tuple[float, float] = (0.0, 360.0)
    gust_mps: float = 0.0
    gust_time_constant_s: float = DEFAULT_GUST_TIME_CONSTANT_S
    description: str = field(default="", compare=False)

    def __post_init__(self):
        validate(self)

    @property
    def windy(self) -> bool:
        return _as_range(self.wind_mps)[1] > 0 or self.gust_mps > 0

    def wind_params(self) -> WindParams:
        low, high = _as_range(self.wind_mps)
        toward_low, toward_high = _as_range(self.wind_toward_deg)
        return WindParams(speed_low_mps=float(low), speed_high_mps=float(high),
                          toward_low_rad=math.radians(toward_low),
                          toward_high_rad=math.radians(toward_high),
                          gust_std_mps=float(self.gust_mps),
                          gust_time_constant_s=float(self.gust_time_constant_s),
                          enabled=self.windy)

    @property
    def charge_range(self) -> tuple[float, float]:
        if isinstance(self.initial_charge, tuple | list):
            low, high = self.initial_charge
            return (low, high)
        return (float(self.initial_charge), float(self.initial_charge))

    def to_params(self, power: PowerParams | None = None) -> EnvParams:
        from eahrl.energy.defaults import default_power_params

        payloads = jnp.zeros(MAX_TARGETS).at[: self.n_targets].set(
            jnp.asarray(self.payloads_g, jnp.float32) / 1000.0)
        corner = self.start == "corner"
        start_xy = jnp.zeros(2) if corner else jnp.asarray(self.start, jnp.float32)
        low, high = self.charge_range
        power = power if power is not None else default_power_params()
        return EnvParams(
            area_m=float(self.area_m), n_obstacles=int(self.n_obstacles),
            obstacle_radius_m=float(self.obstacle_radius_m), n_targets=int(self.n_targets),
            payloads_kg=payloads, start_in_corner=corner, start_xy=start_xy,
            corner_inset_m=CORNER_INSET_M,
            battery_wh=float(self.battery_wh), initial_charge_low=low, initial_charge_high=high,
            dt_s=DT_S, max_speed_mps=MAX_SPEED_MPS, max_accel_mps2=MAX_ACCEL_MPS2,
            max_yaw_rate_rps=MAX_YAW_RATE_RPS, lidar_range_m=LIDAR_RANGE_M,
            lidar_sees_boundary=LIDAR_SEES_BOUNDARY,
            safety_margin=float(self.safety_margin), reach_radius_m=float(self.reach_radius_m),
            max_steps=int(self.max_steps),
            min_targets=int(self.n_targets if self.min_targets is None else self.min_targets),
            min_obstacles=int(self.n_obstacles if self.min_obstacles is None
                              else self.min_obstacles),
            recharge_steps=int(self.recharge_steps), recharge_below_frac=RECHARGE_BELOW_FRAC,
            obstacle_gap_m=OBSTACLE_GAP_M, target_clearance_m=TARGET_CLEARANCE_M,
            power=power, reward=MissionReward(), wind=self.wind_params(),
        )

    def to_dict(self) -> dict:
        data = asdict(self)
        data["payloads_g"] = list(self.payloads_g)
        for key in ("start", "initial_charge", "wind_mps", "wind_toward_deg"):
            if isinstance(data[key], tuple):
                data[key] = list(data[key])
        return data


def _shown(value) -> str:
    """A value as the TOML file wrote it (its lists became tuples on the way in)."""
    return repr(list(value) if isinstance(value, tuple) else value)


def _number(name: str, value, *, integer: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "an integer" if integer else "a number"
        raise ScenarioError(f"{name}: expected {kind}, got {_shown(value)}")
    if isinstance(value, int):  # exact at any size: float() of a huge one would overflow
        if not integer:
            try:
                float(value)
            except OverflowError:
                raise ScenarioError(f"{name}: too large, got {value}") from None
        return value
    if not math.isfinite(value):
        raise ScenarioError(f"{name}: must be finite, got {value!r}")
    if integer and not value.is_integer():
        raise ScenarioError(f"{name}: expected an integer, got {value!r}")
    return value


def _numbers(name: str, values) -> None:
    for v in values:
        _number(name, v)


def _check_types(s: Scenario) -> None:
    """The fields that are not plain numbers: a wrong type is refused here, naming the type
    expected, before a later check trips over it with a message that names nothing."""
    for name in ("name", "description"):
        value = getattr(s, name)
        if not isinstance(value, str):
            raise ScenarioError(f"{name}: expected a string, got {_shown(value)}")
    if not isinstance(s.payloads_g, tuple | list):
        raise ScenarioError(f"payloads_g: expected a list of grams (one number per target), "
                            f"got {_shown(s.payloads_g)}")
    if not isinstance(s.start, str) and not isinstance(s.start, tuple | list):
        raise ScenarioError(f'start: expected "corner" or [x, y] (two numbers in metres), got '
                            f"{_shown(s.start)}")
    charge = s.initial_charge
    if isinstance(charge, tuple | list):
        if len(charge) != 2:
            raise ScenarioError(f"initial_charge: expected a fraction or a [low, high] list of "
                                f"two fractions, got {_shown(charge)}")
        _numbers("initial_charge", charge)
    elif isinstance(charge, bool) or not isinstance(charge, int | float):
        raise ScenarioError(f"initial_charge: expected a fraction or a [low, high] list of two "
                            f"fractions, got {_shown(charge)}")


def validate(s: Scenario) -> None:
    """Refuse a scenario that the generator or the drone cannot honour."""
    _check_types(s)
    _number("area_m", s.area_m)
    if s.area_m < 50:
        raise ScenarioError(f"area_m: must be at least 50 m, got {s.area_m}")
    _number("n_obstacles", s.n_obstacles, integer=True)
    if not 0 <= s.n_obstacles <= MAX_OBSTACLES:
        raise ScenarioError(
            f"n_obstacles: must be between 0 and {MAX_OBSTACLES}, got {s.n_obstacles}")
    _number("obstacle_radius_m", s.obstacle_radius_m)
    if s.obstacle_radius_m <= 0:
        raise ScenarioError(f"obstacle_radius_m: must be positive, got {s.obstacle_radius_m}")
    _number("n_targets", s.n_targets, integer=True)
    if not 1 <= s.n_targets <= MAX_TARGETS:
        raise ScenarioError(f"n_targets: must be between 1 and {MAX_TARGETS}, got {s.n_targets}")
    if len(s.payloads_g) != s.n_targets:
        raise ScenarioError(
            f"payloads_g: needs one payload per target ({s.n_targets}), got {len(s.payloads_g)}")
    for p in s.payloads_g:
        if _number("payloads_g", p) < 0:
            raise ScenarioError(f"payloads_g: payloads must be non-negative, got {p}")
    if isinstance(s.start, str):
        if s.start != "corner":
            raise ScenarioError(f'start: expected "corner" or [x, y], got {s.start!r}')
    else:
        if len(s.start) != 2:
            raise ScenarioError(f"start: expected [x, y], got {list(s.start)!r}")
        _numbers("start", s.start)
        for c in s.start:
            if not 0 < c < s.area_m:
                raise ScenarioError(f"start: {list(s.start)} lies outside the {s.area_m} m area")
    _number("battery_wh", s.battery_wh)
    low_wh, high_wh = BATTERY_WH_RANGE
    if not low_wh <= s.battery_wh <= high_wh:
        raise ScenarioError(f"battery_wh: must be between {low_wh:g} and {high_wh:g} Wh "
                            f"(a physical pack for this airframe), got {s.battery_wh}")
    low, high = s.charge_range
    for c in (low, high):
        if not 0 < _number("initial_charge", c) <= 1:
            raise ScenarioError(f"initial_charge: fractions must be in (0, 1], got {c}")
    if low > high:
        raise ScenarioError(f"initial_charge: range [{low}, {high}] has low above high")
    _check_safety_margin(s)
    _check_reach_radius(s)
    if not 1 <= _number("max_steps", s.max_steps, integer=True) <= INT32_MAX:
        raise ScenarioError(f"max_steps: must be between 1 and {INT32_MAX:,} (the simulator's "
                            f"32-bit step counter), got {s.max_steps}")
    # the step that recharges adds them to a counter that can stand at max_steps - 1, so
    # the two together must fit
    room = INT32_MAX - int(s.max_steps)
    if not 0 <= _number("recharge_steps", s.recharge_steps, integer=True) <= room:
        raise ScenarioError(f"recharge_steps: must be between 0 and {room:,} (a recharge adds "
                            f"its steps to the 32-bit step counter, which runs to max_steps = "
                            f"{s.max_steps}), got {s.recharge_steps}")
    _check_counts(s)
    _check_room(s)
    _check_lift(s)
    _check_wind(s)


def _check_counts(s: Scenario) -> None:
    """``min_targets`` / ``min_obstacles``: each mission draws its count between these and
    ``n_targets`` / ``n_obstacles`` (None: always the maximum)."""
    for name, top, floor in (("min_targets", s.n_targets, 1),
                             ("min_obstacles", s.n_obstacles, 0)):
        value = getattr(s, name)
        if value is None:
            continue
        _number(name, value, integer=True)
        if not floor <= value <= top:
            raise ScenarioError(f"{name}: must be between {floor} and "
                                f"{name.replace('min', 'n')} ({top}), got {value}")


def _check_safety_margin(s: Scenario) -> None:
    if not 0 <= _number("safety_margin", s.safety_margin) <= SAFETY_MARGIN_MAX:
        raise ScenarioError(f"safety_margin: must be between 0 and {SAFETY_MARGIN_MAX:g} (a "
                            f"fraction of the obstacle radius), got {s.safety_margin}")
    clearance = TARGET_CLEARANCE_M
    zone = s.safety_margin * s.obstacle_radius_m
    if zone > clearance:
        raise ScenarioError(
            f"safety_margin: a zone of {s.safety_margin:g} x {s.obstacle_radius_m:g} m = "
            f"{zone:g} m is wider than the {clearance:g} m kept clear around every survivor "
            f"and the start (at most {clearance / s.obstacle_radius_m:.3g} here)")


def _check_reach_radius(s: Scenario) -> None:
    _number("reach_radius_m", s.reach_radius_m)
    high = min(REACH_RADIUS_MAX_M, REACH_RADIUS_MAX_AREA_FRACTION * s.area_m)
    if not REACH_RADIUS_MIN_M <= s.reach_radius_m <= high:
        raise ScenarioError(
            f"reach_radius_m: must be between {REACH_RADIUS_MIN_M:g} m and {high:g} m (the "
            f"smaller of {REACH_RADIUS_MAX_M:g} m and 10 % of area_m), got {s.reach_radius_m}")


def _check_room(s: Scenario) -> None:
    cells = cell_capacity(s.area_m, s.obstacle_radius_m, OBSTACLE_GAP_M)
    usable = cells - 9  # the start's cell and its neighbours stay free
    if s.n_obstacles + s.n_targets > usable:
        raise ScenarioError(
            f"n_obstacles: {s.n_obstacles} obstacles of radius {s.obstacle_radius_m} m and "
            f"{s.n_targets} targets do not fit in a {s.area_m} m area with the required gaps "
            f"(at most {max(usable - s.n_targets, 0)} obstacles)")


def _check_lift(s: Scenario) -> None:
    from eahrl.energy.defaults import default_power_params

    power = default_power_params()
    mass = power.airframe_mass_kg + sum(s.payloads_g) / 1000.0
    if not bool(within_motor_limits(power, 0.0, mass, xp=np)):
        raise ScenarioError(
            f"payloads_g: a total of {sum(s.payloads_g):g} g is more than the motors can lift "
            f"(160 W, 0.8 N m per motor)")


def _as_range(value) -> tuple[float, float]:
    return (value[0], value[1]) if isinstance(value, tuple | list) else (value, value)


def _wind_range(name: str, value, unit: str, low: float, high: float) -> tuple[float, float]:
    if isinstance(value, tuple | list):
        if len(value) != 2:
            raise ScenarioError(f"{name}: expected a value or a [low, high] list of two "
                                f"numbers ({unit}), got {_shown(value)}")
    elif isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{name}: expected a value or a [low, high] list of two numbers "
                            f"({unit}), got {_shown(value)}")
    lo, hi = _as_range(value)
    for v in (lo, hi):
        if not low <= _number(name, v) <= high:
            raise ScenarioError(f"{name}: must be between {low:g} and {high:g} {unit}, "
                                f"got {v}")
    if lo > hi:
        raise ScenarioError(f"{name}: range [{lo}, {hi}] has low above high")
    return lo, hi


GUST_TIME_CONSTANT_RANGE_S = (0.5, 600.0)
WIND_HEADWAY_MPS = 2.0  # the least ground speed the drone must keep into the strongest wind
GUST_PEAK_STDS = 3.0  # a gust this many standard deviations strong counts as the strongest


def _check_wind(s: Scenario) -> None:
    """Wind speeds are non-negative, directions within two turns, and the strongest wind
    (the steady maximum plus a 3-sigma gust) leaves the fully loaded drone 2 m/s of headway
    within its motors' airspeed limit."""
    from eahrl.energy.defaults import default_power_params
    from eahrl.energy.power_model import max_feasible_speed

    _, high = _wind_range("wind_mps", s.wind_mps, "m/s", 0.0, 60.0)
    _wind_range("wind_toward_deg", s.wind_toward_deg, "degrees", -360.0, 720.0)
    if not 0 <= _number("gust_mps", s.gust_mps) <= 30.0:
        raise ScenarioError(f"gust_mps: must be between 0 and 30 m/s, got {s.gust_mps}")
    tau_low, tau_high = GUST_TIME_CONSTANT_RANGE_S
    if not tau_low <= _number("gust_time_constant_s", s.gust_time_constant_s) <= tau_high:
        raise ScenarioError(f"gust_time_constant_s: must be between {tau_low:g} and "
                            f"{tau_high:g} s, got {s.gust_time_constant_s}")
    if not s.windy:
        return
    power = default_power_params()
    mass = power.airframe_mass_kg + sum(s.payloads_g) / 1000.0
    cap = float(max_feasible_speed(power, mass, np.float32(60.0), xp=np))
    strongest = high + GUST_PEAK_STDS * s.gust_mps
    if strongest + WIND_HEADWAY_MPS > cap:
        raise ScenarioError(
            f"wind_mps: a steady {high:g} m/s plus a {GUST_PEAK_STDS:g}-sigma gust "
            f"({GUST_PEAK_STDS:g} x gust_mps {s.gust_mps:g}) is {strongest:.3g} m/s; the "
            f"loaded drone flies at most {cap:.3g} m/s of airspeed and needs "
            f"{WIND_HEADWAY_MPS:g} m/s of headway (keep it at most "
            f"{cap - WIND_HEADWAY_MPS:.3g} m/s)")


SCENARIO_KEYS = {f.name for f in fields(Scenario)}


def refuse_unknown_keys(data: dict, known: set[str], source: str) -> None:
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(f"{source}: unknown key {unknown[0]!r} (known: "
                            f"{', '.join(sorted(known))})")


def from_dict(data: dict, *, source: str = "scenario") -> Scenario:
    refuse_unknown_keys(data, SCENARIO_KEYS, source)
    data = dict(data)
    for key in ("payloads_g", "start", "initial_charge", "wind_mps", "wind_toward_deg"):
        if isinstance(data.get(key), list):
            data[key] = tuple(data[key])
    try:
        return Scenario(**data)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    except TypeError as exc:  # a wrongly typed value slipped past the field checks
        raise ScenarioError(f"{source}: {exc}") from None


PRESETS: dict[str, Scenario] = {
    "train": Scenario(name="train", description="paper 5.3: training environment"),
    "E1": Scenario(name="E1", n_obstacles=50, n_targets=3, payloads_g=(25.0,) * 3,
                   start=(10.0, 10.0), initial_charge=1.0, description="paper 5.4: environment 1"),
    "E2": Scenario(name="E2", n_obstacles=30, n_targets=3, payloads_g=(25.0,) * 3,
                   start=(10.0, 10.0), initial_charge=1.0, description="paper 5.4: environment 2"),
    "E3": Scenario(name="E3", n_obstacles=30, n_targets=5, payloads_g=(25.0,) * 5,
                   start=(10.0, 10.0), initial_charge=1.0, description="paper 5.4: environment 3"),
    "E4": Scenario(name="E4", n_obstacles=30, n_targets=7, payloads_g=(25.0,) * 7,
                   start=(10.0, 10.0), initial_charge=1.0, description="paper 5.4: environment 4"),
    # Missions that need a recharge: heavy payloads and a half-charged battery.
    "recharge": Scenario(name="recharge", n_obstacles=30, n_targets=5,
                         payloads_g=(75.0,) * 5, start=(10.0, 10.0), initial_charge=0.5,
                         description="missions that need a recharge: 5 x 75 g, half charge"),
    # The family the shipped agents train on: every test preset's counts and more
    # (up to 8 targets, the most a mission holds, and 60 obstacles, denser than E1), payloads
    # up to the recharge preset's, and charges low enough to need the station.
    "train-wide": Scenario(name="train-wide", n_obstacles=60, min_obstacles=20, n_targets=8,
                           min_targets=3,
                           payloads_g=(50.0, 75.0, 25.0, 75.0, 50.0, 25.0, 75.0, 50.0),
                           initial_charge=(0.4, 1.0),
                           description="training family: 3-8 targets of 25-75 g, 20-60 "
                                       "obstacles, 40-100 % charge"),
    # What the shipped agents train on for the `family` of missions (sim/family.py): its
    # counts and charges; one obstacle radius, one payload per slot, stations in the corners.
    "train-family": Scenario(name="train-family", n_obstacles=64, min_obstacles=10,
                             n_targets=8, min_targets=1,
                             payloads_g=(50.0, 75.0, 25.0, 75.0, 50.0, 25.0, 75.0, 50.0),
                             initial_charge=(0.4, 1.0),
                             description="training for the family: 1-8 targets of 25-75 g, "
                                         "10-64 obstacles, 40-100 % charge"),
    # E3's missions in wind from any direction (sim/wind.py): a fresh breeze to a near gale
    # (Beaufort 4-5), and a near gale to a gale (Beaufort 7-8), each with 5 s gusts.
    "windy": Scenario(name="windy", n_obstacles=30, n_targets=5, payloads_g=(25.0,) * 5,
                      start=(10.0, 10.0), initial_charge=1.0, wind_mps=(4.0, 8.0),
                      gust_mps=1.5, description="E3's missions in a steady 4-8 m/s wind "
                                                "with 1.5 m/s gusts"),
    # A survivor 400 m upwind in a 12 m/s gale costs more than the 8 Wh pack holds (about
    # 60 J per metre at the best ground speed), so the gale preset carries twice the pack.
    "gale": Scenario(name="gale", n_obstacles=30, n_targets=5, payloads_g=(25.0,) * 5,
                     start=(10.0, 10.0), initial_charge=1.0, battery_wh=16.0,
                     wind_mps=(8.0, 12.0), gust_mps=2.0,
                     description="E3's missions in a steady 8-12 m/s wind with 2 m/s gusts, "
                                 "on a 16 Wh pack"),
}
TEST_ENVIRONMENTS = ("E1", "E2", "E3", "E4")


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A preset by name (``train``, ``E1``..``E4``) or a TOML scenario file."""
    return load_preset_or_file(name_or_path, PRESETS, from_dict, what="scenario")


def load_preset_or_file(name_or_path, presets: dict, parse, *, what: str):
    """``presets[name]``, or the TOML ``what`` file (a scenario, a family) read by
    ``parse(table, source=path)``, named after the file unless it names itself."""
    key = str(name_or_path)
    if key in presets:
        return presets[key]
    data, path = read_toml_table(key, what=what, presets=tuple(presets))
    data.setdefault("name", path.stem)
    return parse(data, source=str(path))


def read_toml_table(key: str, *, what: str, presets: tuple[str, ...]) -> tuple[dict, Path]:
    """The table of a TOML ``what`` file (a scenario, a family), or one line saying why not."""
    path = Path(key)
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError, ValueError):  # ValueError: a NUL in it
        raise ScenarioError(
            f"{what} {key!r}: neither a preset ({', '.join(presets)}) nor an existing file"
        ) from None
    except OSError as exc:
        raise ScenarioError(f"{path}: not a readable TOML file "
                            f"({exc.strerror or type(exc).__name__})") from None
    if not stat.S_ISREG(mode):  # reading a named pipe or a device would wait for its writer
        raise ScenarioError(f"{path}: is {_file_kind(mode)}, not a regular file; give a TOML "
                            f"{what} file")
    try:
        return tomllib.loads(path.read_text()), path
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{path}: not a readable TOML file ({exc})") from None


def _file_kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a device"),
                       (stat.S_ISBLK, "a device")):
        if test(mode):
            return kind
    return "a special file"


def with_overrides(scenario: Scenario, **overrides) -> Scenario:
    return replace(scenario, **overrides)
