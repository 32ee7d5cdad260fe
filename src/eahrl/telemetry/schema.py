"""The one telemetry schema every data source is converted into.

A :class:`Flight` is one continuous recording: time in seconds, position in local metres
(east, north, up relative to the first sample), velocity in m/s, payload in kg, and one battery
signal, which is electrical power (W), battery voltage (V) or state of charge (fraction 0-1).
Adapters (``eahrl.telemetry.adapters``) validate while they read, so a ``Flight`` that exists is
known to be well-formed: strictly increasing time, finite values, consistent lengths, and every
value within the physical bounds of :data:`PLAUSIBLE` (one rule, :func:`check_physical`, that
every adapter applies). Anything that fails raises :class:`TelemetryError` with one line naming
the file, the row and the problem.

The physical bounds, in schema units. They are generous on purpose: they catch a corrupt value
or a unit that does not fit the numbers (km/h declared as m/s, mV as V, g as kg), not a
merely unusual flight, so every row of the shipped data sets passes them by a wide margin
(measured maxima in brackets: DJI M100 delivery flights, Crazyflie 2.0 flights, the simulator's
logs of ``eahrl battery simulate``):

=================  ====================  =================================================
quantity           bounds                shipped data
=================  ====================  =================================================
power              -200 .. 20 000 W      M100 -4.7 .. 894 W; simulator 120 .. 640 W
voltage            0 .. 100 V            Crazyflie 2.69 .. 4.13 V
state of charge    0 .. 1                (none shipped)
payload            0 .. 50 kg            M100 0 .. 0.5 kg; simulator 0 .. 0.175 kg
speed              0 .. 150 m/s          M100 12.7; Crazyflie 51.5 (differentiated position
                                         glitches); simulator 20.0 m/s
acceleration       0 .. 100 m/s^2        M100 4.8; Crazyflie 2.7; simulator 17.4 m/s^2
IMU acceleration   0 .. 100 m/s^2        M100 15.2 m/s^2 (includes gravity)
airflow speed      0 .. 60 m/s           M100 0.6 .. 14.7 m/s (optional)
airflow angle      -180 .. 360 deg       M100 0 .. 359 deg (optional)
=================  ====================  =================================================

Speed is the magnitude of the 3-D velocity of each row (measured, or differentiated from
position where the source logs none). Acceleration is the change of the mean velocity from one
second of the log to the next (the models' 1 s step; a per-row derivative of a differentiated
position would be dominated by sampling noise: up to 10^4 m/s^2 on the Crazyflie rows); the row
named is the first row of the later second. The IMU acceleration is the magnitude of a logged
accelerometer reading where a source has one (the M100's ``acceleration_x/y/z``). A battery
current (a CSV ``current`` column, a PX4 log's ``battery_status``) is read only to make power as
voltage x current, and that power is what is bounded.

Each whole flight is checked as well (:func:`check_flight_extent`), for the two symptoms of a
time or length unit that does not fit the numbers (milliseconds read as seconds make a 20-minute
flight last 333 hours; centimetres read as metres make it fly a hundred times as far):

=================  ====================  =================================================
quantity           bounds                shipped data
=================  ====================  =================================================
duration           at most 24 h          M100 99 .. 335 s; Crazyflie 17 .. 132 s
mean speed         at most 100 m/s       M100 6.3; Crazyflie 1.1 m/s
=================  ====================  =================================================

The mean speed is the length of the path (the sum of the distances between consecutive
positions) over the duration, so it checks the positions and the timestamps together even where
the velocity is measured; no battery-powered multirotor averages 100 m/s.

The airflow (optional: ``airflow_speed`` and ``airflow_angle`` of a :class:`Flight`, None where
a source has none) is what an on-board anemometer measures: the air flowing past the vehicle.
Its speed is the **airspeed** (m/s). Its angle is the compass direction the air comes **from**
(degrees clockwise from north), which is the direction of the airspeed vector: the vehicle's
velocity through the air is ``speed * (sin angle, cos angle)`` in (east, north). So the ambient
wind is the ground velocity less that vector (:mod:`eahrl.telemetry.airflow`). The M100's
``wind_speed`` and ``wind_angle`` are in this convention (``docs/battery_and_energy.md``, "The
airflow sensor", says how it was established). A source may give the speed alone (a pitot
tube): the airspeed is then known, the wind's direction is not. Angles are accepted in
[-180, 360] (both usual ranges); an angle without a speed is refused. The speed's bound is
about twice the top speed of a delivery multirotor in a strong wind.

Resampling to a fixed step (:func:`resample`) is bounded: a flight becomes at most
:data:`MAX_RESAMPLED_STEPS` steps. The count is known from the span and the step before anything
is allocated, so a span that a jump in the timestamps has made enormous (or a step far finer
than the data) is refused with one line that names the flight, the span, the step and the
likely cause, instead of exhausting memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Unit of the battery signal for each kind; evaluation reports errors in these units.
SIGNAL_UNITS: dict[str, str] = {"power": "W", "voltage": "V", "soc": "fraction"}

#: Physical bounds (in schema units) of every telemetry value (module docstring): a value
#: outside is corrupt or in a unit that does not fit, e.g. payload written in grams where
#: kilograms were declared, or voltage in millivolts.
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "power": (-200.0, 20000.0),
    "voltage": (0.0, 100.0),
    "soc": (0.0, 1.0),
    "payload": (0.0, 50.0),
    "speed": (0.0, 150.0),
    "acceleration": (0.0, 100.0),
    "airflow speed": (0.0, 60.0),
    "airflow angle": (-180.0, 360.0),
}
PHYSICAL_BOUNDS = PLAUSIBLE

#: Unit of each bounded quantity, for messages.
BOUND_UNITS: dict[str, str] = {
    **SIGNAL_UNITS,
    "payload": "kg",
    "speed": "m/s",
    "acceleration": "m/s^2",
    "airflow speed": "m/s",
    "airflow angle": "deg",
}

#: Time base (s) of the acceleration bound: the change of the mean velocity between seconds.
ACCELERATION_BASE_S = 1.0

#: Longest flight (s) a log may hold (module docstring): a battery lasts well under an hour, so a
#: longer span means timestamps in a finer unit than the one given.
MAX_FLIGHT_DURATION_S = 86_400.0
#: Highest mean speed (m/s) along a flight's path (module docstring).
MAX_MEAN_SPEED_MPS = 100.0

PHASES = ("unknown", "takeoff", "cruise", "landing")


#: Most steps :func:`resample` makes of one flight. A resampled step holds nine float64 channels
#: and a phase (76 bytes), and resampling peaks at about 115 bytes a step with its work arrays
#: (measured), so one flight stays under about 1.2 GB (the airflow, where a flight has one, adds
#: two channels and their work arrays: about 1.5 GB). Ten million steps are 116 days at the
#: models' 1 s step or 28 hours at the Crazyflie's 10 ms rows, far beyond any flight a battery
#: lasts: a larger count means the timestamps jump or the step is much finer than the data.
MAX_RESAMPLED_STEPS = 10_000_000


class TelemetryError(ValueError):
    """Bad telemetry input. The message is one line: ``file: row N: problem``."""


@dataclass(frozen=True)
class Rows:
    """Where each sample of a flight was read: line ``line[i]`` (the header is line 1) of file
    ``files[file[i]]``. Kept so that a problem found after loading (a jump in the timestamps)
    can still be named by its rows."""

    files: tuple[str, ...]
    file: np.ndarray  # (T,) int index into files
    line: np.ndarray  # (T,) int

    @classmethod
    def of_file(cls, name: str, lines: np.ndarray) -> Rows:
        lines = np.asarray(lines, dtype=np.int64)
        return cls((name,), np.zeros(lines.shape, dtype=np.int32), lines)

    def take(self, mask: np.ndarray) -> Rows:
        return Rows(self.files, self.file[mask], self.line[mask])

    def between(self, i: int, where: str) -> str:
        """``rows A and B`` of samples ``i`` and ``i + 1``, naming a file unless it is
        ``where`` (which the message already names)."""
        fa, fb = (self.files[int(self.file[k])] for k in (i, i + 1))
        la, lb = int(self.line[i]), int(self.line[i + 1])
        if fa == fb:
            return f"rows {la} and {lb}" + ("" if fa == where else f" of {fa}")
        return " and ".join(
            f"row {line}" + ("" if f == where else f" of {f}") for f, line in ((fa, la), (fb, lb))
        )


@dataclass(frozen=True)
class Flight:
    """One flight in schema units. Arrays share the length ``T`` of ``time``."""

    flight_id: str
    time: np.ndarray  # (T,) s, strictly increasing
    position: np.ndarray  # (T, 3) m, local east/north/up
    velocity: np.ndarray  # (T, 3) m/s
    payload_kg: np.ndarray  # (T,)
    signal: np.ndarray  # (T,) battery signal in SIGNAL_UNITS[signal_kind]
    signal_kind: str  # "power" | "voltage" | "soc"
    phase: np.ndarray = field(default=None)  # (T,) int index into PHASES, or None
    source: str = ""
    rows: Rows | None = None  # file lines of the samples, where they were read from files
    airflow_speed: np.ndarray | None = None  # (T,) m/s: the airspeed (module docstring)
    airflow_angle: np.ndarray | None = None  # (T,) deg: where the relative air comes from

    def __post_init__(self) -> None:
        t = np.asarray(self.time, dtype=np.float64)
        n = t.shape[0]
        where = self.source or self.flight_id
        if self.signal_kind not in SIGNAL_UNITS:
            raise TelemetryError(f"{where}: unknown battery signal kind {self.signal_kind!r}")
        if n < 2:
            raise TelemetryError(f"{where}: flight {self.flight_id} has fewer than 2 samples")
        shapes = {
            "position": (n, 3),
            "velocity": (n, 3),
            "payload_kg": (n,),
            "signal": (n,),
        }
        for name, shape in shapes.items():
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise TelemetryError(f"{where}: {name} has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise TelemetryError(f"{where}: {name} has non-finite values")
            object.__setattr__(self, name, arr)
        if self.airflow_angle is not None and self.airflow_speed is None:
            raise TelemetryError(
                f"{where}: flight {self.flight_id} has an airflow angle without an airflow speed"
            )
        for name in ("airflow_speed", "airflow_angle"):
            if getattr(self, name) is None:
                continue
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n,):
                raise TelemetryError(f"{where}: {name} has shape {arr.shape}, expected {(n,)}")
            if not np.all(np.isfinite(arr)):
                raise TelemetryError(f"{where}: {name} has non-finite values")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "time", t)
        if self.phase is None:
            object.__setattr__(self, "phase", np.zeros(n, dtype=np.int32))
        else:
            object.__setattr__(self, "phase", np.asarray(self.phase, dtype=np.int32))
        if self.rows is not None and (self.rows.file.shape, self.rows.line.shape) != ((n,), (n,)):
            raise TelemetryError(
                f"{where}: rows of flight {self.flight_id} do not match its {n} samples"
            )
        check_increasing(t, where)

    @property
    def unit(self) -> str:
        return SIGNAL_UNITS[self.signal_kind]

    @property
    def speed(self) -> np.ndarray:
        """Horizontal speed (m/s): the paper flies at constant altitude."""
        return np.hypot(self.velocity[:, 0], self.velocity[:, 1])

    @property
    def has_airflow(self) -> bool:
        """Whether the flight has an airspeed (the airflow's speed; its angle may be absent)."""
        return self.airflow_speed is not None

    @property
    def airspeed_vector(self) -> np.ndarray | None:
        """(T, 2) velocity through the air, (east, north) m/s, from the airflow's speed and
        angle (module docstring); None without an airflow angle."""
        if self.airflow_speed is None or self.airflow_angle is None:
            return None
        a = np.radians(self.airflow_angle)
        return self.airflow_speed[:, None] * np.stack([np.sin(a), np.cos(a)], axis=1)

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def select(self, mask: np.ndarray) -> Flight:
        """The samples where ``mask`` is true, as a new flight (same id and source)."""
        return Flight(
            flight_id=self.flight_id,
            time=self.time[mask],
            position=self.position[mask],
            velocity=self.velocity[mask],
            payload_kg=self.payload_kg[mask],
            signal=self.signal[mask],
            signal_kind=self.signal_kind,
            phase=self.phase[mask],
            source=self.source,
            rows=self.rows.take(mask) if self.rows is not None else None,
            airflow_speed=None if self.airflow_speed is None else self.airflow_speed[mask],
            airflow_angle=None if self.airflow_angle is None else self.airflow_angle[mask],
        )

    def largest_gap(self) -> tuple[float, str]:
        """The longest time between consecutive samples (s), and where it is: the rows (or the
        sample numbers, where the flight was not read from a file) and their times."""
        gaps = np.diff(self.time)
        i = int(np.argmax(gaps))
        where = self.source or self.flight_id
        if self.rows is not None:
            at = self.rows.between(i, where)
        else:
            at = f"samples {i + 1} and {i + 2}"
        return float(gaps[i]), f"{at} (t = {self.time[i]:g} s and {self.time[i + 1]:g} s)"


def check_increasing(time: np.ndarray, where: str, lines: np.ndarray | None = None) -> None:
    """Raise unless ``time`` is strictly increasing.

    ``lines`` gives the file line number of each sample; by default sample ``i`` is on line
    ``i + 2`` (a header on line 1).
    """
    bad = np.nonzero(np.diff(time) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        line = int(lines[i]) if lines is not None else i + 2
        raise TelemetryError(
            f"{where}: row {line}: time {time[i]:g} s does not increase "
            f"(previous {time[i - 1]:g} s)"
        )


def check_range(
    values: np.ndarray,
    quantity: str,
    where: str,
    rows: np.ndarray | None = None,
    label: str | None = None,
    note: str = "",
) -> None:
    """Raise if values leave the physical bounds of ``quantity`` (:data:`PLAUSIBLE`).

    ``rows`` gives the file line of each value (default: value ``i`` on line ``i + 2``);
    ``label`` names the value in the message (default: the quantity), ``note`` says after the
    value how it was obtained.
    """
    lo, hi = PLAUSIBLE[quantity]
    values = np.asarray(values, dtype=np.float64)
    bad = np.nonzero(~((values >= lo) & (values <= hi)))[0]
    if bad.size:
        i = int(bad[0])
        row = int(rows[i]) if rows is not None else i + 2
        unit = BOUND_UNITS[quantity]
        raise TelemetryError(
            f"{where}: row {row}: {label or quantity} value {values[i]:g}{note} is outside "
            f"[{lo:g}, {hi:g}] {unit}, its physical bounds; check the value and its unit"
        )


def second_accelerations(time: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Acceleration (m/s^2) between consecutive seconds of a log, and the index of the first
    sample of the later second of each.

    The log is cut into bins of :data:`ACCELERATION_BASE_S` from its first sample; each bin's
    velocity is the mean of its samples; the acceleration is the magnitude of the change of that
    mean between consecutive non-empty bins over the time between their nominal centres.
    ``time`` must be increasing.
    """
    time = np.asarray(time, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    if time.size < 2:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    k = np.floor((time - time[0]) / ACCELERATION_BASE_S).astype(np.int64)
    bins, first, inv, counts = np.unique(
        k, return_index=True, return_inverse=True, return_counts=True
    )
    if bins.size < 2:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    mean = np.stack(
        [np.bincount(inv, weights=velocity[:, d]) / counts for d in range(velocity.shape[1])], 1
    )
    accel = np.linalg.norm(np.diff(mean, axis=0), axis=1) / (
        np.diff(bins).astype(np.float64) * ACCELERATION_BASE_S
    )
    return accel, first[1:]


def check_physical(
    where: str,
    time: np.ndarray,
    velocity: np.ndarray,
    signal: np.ndarray,
    signal_kind: str,
    payload_kg: np.ndarray | None = None,
    rows: np.ndarray | None = None,
    imu_acceleration: np.ndarray | None = None,
    velocity_from_position: bool = False,
    airflow: dict[str, tuple[str, np.ndarray]] | None = None,
) -> None:
    """The one physical-bounds rule every adapter applies to each flight it reads (schema units,
    ``time`` already checked increasing). Raises a one-line :class:`TelemetryError` naming the
    file (``where``) and the line (``rows``, default: sample ``i`` on line ``i + 2``) of the
    first offending value: payload, battery signal, speed, IMU acceleration (if given), the
    airflow (if given), then the acceleration between seconds. Bounds: :data:`PLAUSIBLE`
    (module docstring).

    ``airflow`` maps ``"airflow speed"`` and/or ``"airflow angle"`` to ``(column, values)``:
    the column the values were read from, named in the message.
    """
    rows = np.arange(len(time)) + 2 if rows is None else np.asarray(rows)
    if payload_kg is not None:
        check_range(payload_kg, "payload", where, rows)
    check_range(signal, signal_kind, where, rows)
    derived = "velocity differentiated from position" if velocity_from_position else ""
    velocity = np.asarray(velocity, dtype=np.float64)
    speed_note = f" ({derived})" if derived else ""
    check_range(np.linalg.norm(velocity, axis=1), "speed", where, rows, note=speed_note)
    if imu_acceleration is not None:
        imu = np.linalg.norm(np.asarray(imu_acceleration, dtype=np.float64), axis=1)
        check_range(imu, "acceleration", where, rows, "IMU acceleration")
    for quantity, (column, values) in (airflow or {}).items():
        check_range(values, quantity, where, rows, f"{quantity} (column {column!r})")
    accel, at = second_accelerations(time, velocity)
    check_range(
        accel,
        "acceleration",
        where,
        rows[at],
        note=" (change of the mean velocity from the previous second"
        + (f"; {derived})" if derived else ")"),
    )


def check_flight_extent(flight: Flight, hint: str = "") -> None:
    """Refuse a whole flight that lasts more than :data:`MAX_FLIGHT_DURATION_S` or averages
    more than :data:`MAX_MEAN_SPEED_MPS` along its path (module docstring), in one line that
    names the file, the flight and the likely cause: a jump in the timestamps where one gap
    spans half the flight (:func:`jump`, naming its rows), else a unit that does not fit, with
    ``hint`` (appended) saying how to give the right unit in this source."""
    where = flight.source or flight.flight_id
    duration = float(flight.time[-1] - flight.time[0])
    if duration > MAX_FLIGHT_DURATION_S:
        cause = jump(flight)
        raise TelemetryError(
            f"{where}: flight {flight.flight_id} lasts {duration / 3600:.1f} h, more than "
            f"{MAX_FLIGHT_DURATION_S / 3600:g} h: "
            + (cause or "are the timestamps in a finer unit (ms, µs or ns) than the one given?"
               + hint)
        )
    length = float(np.sum(np.linalg.norm(np.diff(flight.position, axis=0), axis=1)))
    if length / duration > MAX_MEAN_SPEED_MPS:
        raise TelemetryError(
            f"{where}: flight {flight.flight_id} averages {length / duration:.3g} m/s along its "
            f"path ({length:.3g} m in {duration:.3g} s), more than {MAX_MEAN_SPEED_MPS:g} m/s: "
            "is the position in a finer unit (cm, mm) or the time in a coarser one (s for ms) "
            f"than the one given?{hint}"
        )


def _check_step(dt: float) -> None:
    if not (np.isfinite(dt) and dt > 0):
        raise TelemetryError(f"resampling step {dt:g} s: must be a finite number above 0")


def _on_grid(flight: Flight, dt: float) -> bool:
    return bool(np.allclose(np.diff(flight.time), dt, rtol=1e-6, atol=1e-9))


def round_up(x: float) -> float:
    """``x`` rounded up to three significant digits, so that a suggested step printed with
    ``:g`` is never below the smallest one that fits."""
    if not (math.isfinite(x) and x > 0):
        return x
    q = 10.0 ** (math.floor(math.log10(x)) - 2)
    # The tolerance keeps 3.9e-06 from becoming 3.91e-06 through the rounding of x / q.
    return math.ceil(x / q * (1 - 1e-12)) * q


def jump(flight: Flight) -> str | None:
    """``a time gap of G s between rows A and B (...)`` where the largest gap of ``flight``
    spans at least half of it: then its timestamps jump (a log part shifted in time), and no
    step would make a sensible grid of it. None otherwise."""
    gap, at = flight.largest_gap()
    if gap >= 0.5 * float(flight.time[-1] - flight.time[0]):
        return f"a time gap of {gap:g} s between {at}: the timestamps jump"
    return None


def jump_or_step(flight: Flight, limit: float, at_least: float = 0.0) -> str:
    """The likely cause of ``flight`` needing more than ``limit`` steps: a jump in its
    timestamps (:func:`jump`), else a step too small, with the smallest one that fits (and at
    least ``at_least``: what another limit on the same data needs)."""
    span = float(flight.time[-1] - flight.time[0])
    fits = max(round_up(span / limit), round_up(at_least))
    return jump(flight) or (
        f"the step is too small for a flight this long (a step of at least {fits:g} s fits)"
    )


def _span_steps(flight: Flight, dt: float) -> float:
    """Steps of resampling ``flight`` off its grid, as a float: inf where a denormal step
    overflows. Nothing the size of the count is allocated."""
    with np.errstate(over="ignore"):
        return float(np.floor((flight.time[-1] - flight.time[0]) / dt))


def _too_many(flight: Flight, dt: float, steps: float, at_least: float = 0.0) -> TelemetryError:
    span = flight.time[-1] - flight.time[0]
    cause = jump_or_step(flight, MAX_RESAMPLED_STEPS, at_least)
    return TelemetryError(
        f"{flight.source or flight.flight_id}: flight {flight.flight_id}: resampling its "
        f"{span:g} s at a {dt:g} s step needs {steps:.3g} steps, over the limit of "
        f"{MAX_RESAMPLED_STEPS:,} a flight: {cause}"
    )


def _bins(flight: Flight, dt: float) -> int:
    """Steps of a flight that is not on the ``dt`` grid; raises over the limit."""
    steps = _span_steps(flight, dt)
    if steps > MAX_RESAMPLED_STEPS:
        raise _too_many(flight, dt, steps)
    return int(steps)


def resampled_steps(flight: Flight, dt: float) -> int:
    """Steps :func:`resample` makes of ``flight``, counted without resampling.

    Raises a one-line :class:`TelemetryError` where the count is over
    :data:`MAX_RESAMPLED_STEPS`, naming the flight, its span, the step and the likely cause
    (:func:`jump_or_step`). A flight already on the ``dt`` grid is never refused: resampling
    returns it as it is.
    """
    _check_step(dt)
    return len(flight) if _on_grid(flight, dt) else _bins(flight, dt)


def check_resampling(flights: list[Flight], dt: float, at_least: float = 0.0) -> None:
    """Refuse, before any resampling, flights of which one would resample to more than
    :data:`MAX_RESAMPLED_STEPS` steps of ``dt`` (one line, as :func:`resampled_steps`).

    The flight named is the one that needs the most steps, so that the step the message
    suggests fits every flight; ``at_least`` raises that suggestion to what another limit on
    the same data needs (the windows of :func:`eahrl.battery.features.prepare`).
    """
    _check_step(dt)
    steps = [0.0 if _on_grid(f, dt) else _span_steps(f, dt) for f in flights]
    worst = int(np.argmax(steps)) if steps else 0
    if steps and steps[worst] > MAX_RESAMPLED_STEPS:
        raise _too_many(flights[worst], dt, steps[worst], at_least)


def resampled_phase_steps(flight: Flight, dt: float) -> np.ndarray:
    """Steps of each phase (index into :data:`PHASES`) that :func:`resample` makes of
    ``flight``, counted without resampling and without the limit (so that a caller can size
    what it would keep, however large): floats, inf where the step is denormal.

    A step takes the phase of the first sample at or after its centre; a count can differ from
    the resampled flight's by a step where a centre falls on a sample's time within rounding.
    """
    _check_step(dt)
    if _on_grid(flight, dt):
        return np.bincount(flight.phase, minlength=len(PHASES)).astype(np.float64)
    n_bins = _span_steps(flight, dt)
    if not math.isfinite(n_bins):
        return np.where(np.bincount(flight.phase, minlength=len(PHASES)) > 0, np.inf, 0.0)
    t = flight.time
    # Steps whose centre is at or before each sample; the differences are the steps that take
    # each sample's phase.
    upto = np.clip(np.floor((t - t[0]) / dt - 0.5) + 1, 0, n_bins)
    per_sample = np.diff(upto, prepend=0.0)
    return np.rint(np.bincount(flight.phase, weights=per_sample, minlength=len(PHASES)))


def resample(flight: Flight, dt: float) -> Flight:
    """Resample to a fixed step ``dt`` (s).

    Why bin means for the battery signal: power sampled irregularly (the M100 logs at about
    0.12 s with gaps) is best summarised per step by its mean, which keeps the step's energy
    (mean power x dt) right; a point sample would alias the large sample-to-sample noise.
    Velocity is bin-averaged for the same reason (velocity differentiated from 10 ms positions
    is noisy). The airflow is averaged as a vector: the bin means of its east and north
    components give the step's airspeed (their magnitude) and angle (their direction, in
    [0, 360)), so that 350 and 10 degrees average to 0, not 180; an airflow speed without an
    angle is averaged as a number. Position and payload are interpolated at the bin centres.
    Empty bins (logging gaps) take the interpolated signal. The phase is the one at the bin
    centre. A flight already sampled every ``dt`` is returned unchanged.

    At most :data:`MAX_RESAMPLED_STEPS` steps: the count is checked before any allocation
    (:func:`resampled_steps`), and a flight that needs more is refused with one line naming
    the largest time gap (where the timestamps jump) or the smallest step that fits.
    """
    _check_step(dt)
    if _on_grid(flight, dt):
        return flight  # already on the grid (e.g. simulator logs): keep the samples exactly
    n_bins = _bins(flight, dt)
    t0, t1 = flight.time[0], flight.time[-1]
    if n_bins < 2:
        raise TelemetryError(
            f"{flight.source or flight.flight_id}: flight {flight.flight_id} lasts "
            f"{t1 - t0:.2f} s, too short for a {dt:g} s step"
        )
    edges = t0 + dt * np.arange(n_bins + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    idx = np.clip(np.searchsorted(edges, flight.time, side="right") - 1, 0, n_bins - 1)
    inside = flight.time < edges[-1]
    counts = np.bincount(idx[inside], minlength=n_bins)

    def bin_mean(values: np.ndarray) -> np.ndarray:
        sums = np.bincount(idx[inside], weights=values[inside], minlength=n_bins)
        return np.where(
            counts > 0, sums / np.maximum(counts, 1), np.interp(centres, flight.time, values)
        )

    signal = bin_mean(flight.signal)
    velocity = np.stack([bin_mean(flight.velocity[:, k]) for k in range(3)], axis=1)

    def interp(a: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(centres, flight.time, a[:, k]) for k in range(a.shape[1])], 1)

    airflow_speed = airflow_angle = None
    vector = flight.airspeed_vector
    if vector is not None:
        east, north = bin_mean(vector[:, 0]), bin_mean(vector[:, 1])
        airflow_speed = np.hypot(east, north)
        airflow_angle = np.degrees(np.arctan2(east, north)) % 360.0
        airflow_angle[airflow_angle >= 360.0] = 0.0  # -1e-17 % 360 rounds to 360
    elif flight.airflow_speed is not None:
        airflow_speed = bin_mean(flight.airflow_speed)
    nearest = np.clip(np.searchsorted(flight.time, centres), 0, len(flight) - 1)
    return Flight(
        flight_id=flight.flight_id,
        time=centres,
        position=interp(flight.position),
        velocity=velocity,
        payload_kg=np.interp(centres, flight.time, flight.payload_kg),
        signal=signal,
        signal_kind=flight.signal_kind,
        phase=flight.phase[nearest],
        source=flight.source,
        airflow_speed=airflow_speed,
        airflow_angle=airflow_angle,
    )
