"""The one telemetry schema every data source is converted into.

A :class:`Flight` is one continuous recording: time in seconds, position in local metres
(east, north, up relative to the first sample), velocity in m/s, payload in kg, and one battery
signal, which is electrical power (W), battery voltage (V) or state of charge (fraction 0-1).
Adapters (``eahrl.telemetry.adapters``) validate while they read, so a ``Flight`` that exists is
known to be well-formed: strictly increasing time, finite values, consistent lengths. Anything
that fails raises :class:`TelemetryError` with one line naming the file, the row and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Unit of the battery signal for each kind; evaluation reports errors in these units.
SIGNAL_UNITS: dict[str, str] = {"power": "W", "voltage": "V", "soc": "fraction"}

#: Plausible ranges (in schema units) used to catch a unit that does not fit the numbers, e.g.
#: payload written in grams where kilograms were declared, or voltage in millivolts.
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "power": (-200.0, 20000.0),
    "voltage": (0.0, 100.0),
    "soc": (0.0, 1.0),
    "payload": (0.0, 50.0),
    "speed": (0.0, 150.0),
}

PHASES = ("unknown", "takeoff", "cruise", "landing")


class TelemetryError(ValueError):
    """Bad telemetry input. The message is one line: ``file: row N: problem``."""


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
        object.__setattr__(self, "time", t)
        if self.phase is None:
            object.__setattr__(self, "phase", np.zeros(n, dtype=np.int32))
        else:
            object.__setattr__(self, "phase", np.asarray(self.phase, dtype=np.int32))
        check_increasing(t, where)

    @property
    def unit(self) -> str:
        return SIGNAL_UNITS[self.signal_kind]

    @property
    def speed(self) -> np.ndarray:
        """Horizontal speed (m/s): the paper flies at constant altitude."""
        return np.hypot(self.velocity[:, 0], self.velocity[:, 1])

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
        )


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


def check_range(values: np.ndarray, quantity: str, where: str, rows: np.ndarray | None = None):
    """Raise if values leave the plausible range of ``quantity`` (a unit that does not fit)."""
    lo, hi = PLAUSIBLE[quantity]
    bad = np.nonzero((values < lo) | (values > hi))[0]
    if bad.size:
        i = int(bad[0])
        row = int(rows[i]) if rows is not None else i + 2
        raise TelemetryError(
            f"{where}: row {row}: {quantity} value {values[i]:g} is outside [{lo:g}, {hi:g}] "
            f"{SIGNAL_UNITS.get(quantity, 'kg' if quantity == 'payload' else 'm/s')}; "
            "check the declared unit"
        )


def resample(flight: Flight, dt: float) -> Flight:
    """Resample to a fixed step ``dt`` (s).

    Why bin means for the battery signal: power sampled irregularly (the M100 logs at about
    0.12 s with gaps) is best summarised per step by its mean, which keeps the step's energy
    (mean power x dt) right; a point sample would alias the large sample-to-sample noise.
    Velocity is bin-averaged for the same reason (velocity differentiated from 10 ms positions
    is noisy). Position and payload are interpolated at the bin centres. Empty bins (logging
    gaps) take the interpolated signal. The phase is the one at the bin centre. A flight already
    sampled every ``dt`` is returned unchanged.
    """
    steps = np.diff(flight.time)
    if np.allclose(steps, dt, rtol=1e-6, atol=1e-9):
        return flight  # already on the grid (e.g. simulator logs): keep the samples exactly
    t0, t1 = flight.time[0], flight.time[-1]
    n_bins = int(np.floor((t1 - t0) / dt))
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
    )
