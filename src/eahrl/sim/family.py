"""Families of missions: ranges that a seeded generator draws whole scenarios from.

A :class:`Scenario` fixes a mission's kind (its obstacle radius, payloads, start); a
:class:`Family` spans many kinds at once, so that an agent can be judged on the missions a
user will actually give it rather than on a preset. Mission ``seed`` of a family is

1. the scenario :meth:`Family.draw` gives for ``seed`` (its obstacle count, obstacle radius,
   survivor count, payloads, initial charge and station, drawn with NumPy from
   ``SeedSequence([FAMILY_STREAM, seed])``), and
2. that scenario's mission of ``seed`` (the simulator's ``reset(mission_key(seed)[1])``),

so ``eahrl evaluate --family F --seed S`` flies mission S, S + 1, ... and ``eahrl render
--family F --seed S`` draws mission S again.

A family file is a TOML table of ranges (``[low, high]``, both included) and of the settings
every mission shares::

    name = "family"
    obstacles = [10, 64]          # obstacle count
    obstacle_radius_m = [5.0, 8.0]
    targets = [1, 8]              # survivor count
    payload_g = [25.0, 75.0]      # each survivor's payload, drawn on its own
    initial_charge = [0.4, 1.0]   # fraction of the pack
    station = "corner"            # corner | edge | anywhere: where the drone starts and recharges
    # shared by every mission (Scenario's keys and defaults): area_m, battery_wh,
    # reach_radius_m, safety_margin, max_steps, recharge_steps, and the wind: wind_mps,
    # wind_toward_deg, gust_mps, gust_time_constant_s (each mission draws its own wind
    # from these ranges, in the simulator)

It is validated like a scenario: the two extreme missions (fewest and most of everything)
are built as scenarios, so a family whose densest, heaviest mission does not fit the area or
the motors is refused with the scenario's own one-line reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from eahrl.sim.scenarios import (
    CORNER_INSET_M,
    Scenario,
    ScenarioError,
    load_preset_or_file,
    refuse_unknown_keys,
)
from eahrl.sim.wind import DEFAULT_GUST_TIME_CONSTANT_S

FAMILY_STREAM = 0x5EED_FA  # first word of a family draw's SeedSequence: apart from other draws
STATIONS = ("corner", "edge", "anywhere")
RANGE_KEYS = ("obstacles", "obstacle_radius_m", "targets", "payload_g", "initial_charge")
INTEGER_RANGES = ("obstacles", "targets")
SHARED_KEYS = ("area_m", "battery_wh", "reach_radius_m", "safety_margin", "max_steps",
               "recharge_steps", "wind_mps", "wind_toward_deg", "gust_mps",
               "gust_time_constant_s")
"""Scenario settings a family keeps the same for every mission it draws."""


@dataclass(frozen=True)
class Family:
    """Ranges of mission kinds (see the module docstring); each range is ``(low, high)``."""

    name: str = "family"
    obstacles: tuple[int, int] = (10, 64)
    obstacle_radius_m: tuple[float, float] = (5.0, 8.0)
    targets: tuple[int, int] = (1, 8)
    payload_g: tuple[float, float] = (25.0, 75.0)
    initial_charge: tuple[float, float] = (0.4, 1.0)
    station: str = "corner"
    area_m: float = 400.0
    battery_wh: float = 8.0
    reach_radius_m: float = 5.0
    safety_margin: float = 0.5
    max_steps: int = 500
    recharge_steps: int = 30
    wind_mps: float | tuple[float, float] = 0.0
    wind_toward_deg: float | tuple[float, float] = (0.0, 360.0)
    gust_mps: float = 0.0
    gust_time_constant_s: float = DEFAULT_GUST_TIME_CONSTANT_S
    description: str = field(default="", compare=False)

    def __post_init__(self):
        validate_family(self)

    def draw(self, seed: int) -> Scenario:
        """The scenario of mission ``seed`` (a fixed start, counts, radius, payloads and
        charge; the layout is the simulator's, from the same seed)."""
        rng = np.random.default_rng(np.random.SeedSequence([FAMILY_STREAM, int(seed)]))
        n_obstacles = int(rng.integers(self.obstacles[0], self.obstacles[1] + 1))
        radius = round(float(rng.uniform(*self.obstacle_radius_m)), 2)
        n_targets = int(rng.integers(self.targets[0], self.targets[1] + 1))
        payloads = tuple(round(float(p)) * 1.0 for p in rng.uniform(*self.payload_g, n_targets))
        charge = round(float(rng.uniform(*self.initial_charge)), 3)
        start = station_point(rng, self.station, self.area_m)
        return Scenario(name=f"{self.name}#{seed}", n_obstacles=n_obstacles,
                        obstacle_radius_m=radius, n_targets=n_targets, payloads_g=payloads,
                        start=start, initial_charge=charge, **self.shared())

    def shared(self) -> dict:
        return {k: getattr(self, k) for k in SHARED_KEYS}

    def extremes(self) -> tuple[Scenario, Scenario]:
        """The sparsest, lightest mission and the densest, heaviest one (corner start)."""
        low = Scenario(name=f"{self.name} (fewest)", n_obstacles=self.obstacles[0],
                       obstacle_radius_m=self.obstacle_radius_m[0], n_targets=self.targets[0],
                       payloads_g=(self.payload_g[0],) * self.targets[0],
                       initial_charge=self.initial_charge[0], **self.shared())
        high = Scenario(name=f"{self.name} (most)", n_obstacles=self.obstacles[1],
                        obstacle_radius_m=self.obstacle_radius_m[1], n_targets=self.targets[1],
                        payloads_g=(self.payload_g[1],) * self.targets[1],
                        initial_charge=self.initial_charge[1], **self.shared())
        return low, high

    def to_dict(self) -> dict:
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: list(v) if isinstance(v, tuple) else v for k, v in data.items()}


def station_point(rng: np.random.Generator, where: str, area_m: float) -> tuple[float, float]:
    """Where the station (and the start) lies: a corner, a point on an edge or anywhere, always
    ``CORNER_INSET_M`` inside the area."""
    low, high = CORNER_INSET_M, area_m - CORNER_INSET_M
    if where == "corner":
        x, y = rng.choice([low, high]), rng.choice([low, high])
    elif where == "edge":
        along = float(rng.uniform(low, high))
        x, y = [(along, low), (along, high), (low, along), (high, along)][int(rng.integers(4))]
    else:
        x, y = rng.uniform(low, high, 2)
    return (round(float(x), 2), round(float(y), 2))


def _range(family: Family, key: str) -> tuple[float, float]:
    value = getattr(family, key)
    integer = key in INTEGER_RANGES
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise ScenarioError(f"{key}: expected a [low, high] range, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ScenarioError(f"{key}: expected two numbers, got {list(value)!r}")
        if integer and not float(v).is_integer():
            raise ScenarioError(f"{key}: expected two integers, got {list(value)!r}")
    low, high = value
    if low > high:
        raise ScenarioError(f"{key}: range [{low}, {high}] has low above high")
    return low, high


def validate_family(family: Family) -> None:
    """Refuse a family whose ranges are malformed or whose extreme missions cannot be flown."""
    if not isinstance(family.name, str) or not isinstance(family.description, str):
        raise ScenarioError("name: expected a string")
    for key in RANGE_KEYS:
        _range(family, key)
    if family.station not in STATIONS:
        raise ScenarioError(f"station: expected one of {', '.join(STATIONS)}, "
                            f"got {family.station!r}")
    try:  # building them runs Scenario's checks, which name the field and why
        family.extremes()
    except ScenarioError as exc:
        raise ScenarioError(
            f"the family's extreme missions ({family.obstacles[0]}-{family.obstacles[1]} "
            f"obstacles of {family.obstacle_radius_m[0]:g}-{family.obstacle_radius_m[1]:g} m, "
            f"{family.targets[0]}-{family.targets[1]} survivors of "
            f"{family.payload_g[0]:g}-{family.payload_g[1]:g} g) are no scenario: {exc}"
        ) from None


FAMILY_KEYS = {f.name for f in fields(Family)}


def family_from_dict(data: dict, *, source: str = "family") -> Family:
    refuse_unknown_keys(data, FAMILY_KEYS, source)
    data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    try:
        return Family(**data)
    except (ScenarioError, TypeError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None


FAMILIES: dict[str, Family] = {
    # Wider than `train` on every axis: fewer and more obstacles than any preset (10-64, the
    # most that fit beside 8 survivors at 8 m), smaller and larger ones, 1-8 survivors of
    # 25-75 g each (up to 600 g), a charge from 40 %, and the station in any corner.
    "family": Family(description="10-64 obstacles of 5-8 m, 1-8 survivors of 25-75 g, "
                                 "40-100 % charge, station in any corner"),
}


def load_family(name_or_path: str) -> Family:
    """A family preset by name (``family``) or a TOML family file."""
    return load_preset_or_file(name_or_path, FAMILIES, family_from_dict, what="family")

