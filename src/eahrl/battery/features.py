"""From schema flights to the predictor's input windows.

The paper's input (section 4.1, Table 1) is the battery history, velocity, distance, time step,
position and payload, in windows of 20 steps. Here every row of a window describes one step
``k`` of flight: the battery reading of the step before it, and the motion of step ``k``
itself (speed, distance flown, duration, position at its end, payload carried). The target is
the battery reading of the last step. Why pair each step's motion with the *previous* reading:
the last row then holds the motion the agent is about to command and the battery as it is now,
so the same network answers "what will this action cost" (the LLC actor loss) without a second
model, and the next-step error measured on logs is exactly the error the agent sees.

All flights are resampled to a fixed step first (:func:`eahrl.telemetry.resample`); 1 s is the
simulator's control step and keeps the M100 grid within the CPU budget (see docs). What the
windows will take is counted from the flights' spans before any of that work, and refused over
:data:`MAX_WINDOW_BYTES` (a step far finer than the data, or timestamps that jump).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eahrl.telemetry import PHASES, Flight, resample
from eahrl.telemetry.schema import check_resampling, jump, resampled_phase_steps, round_up

FEATURES = ("battery_prev", "speed", "distance", "dt", "x", "y", "payload")
N_FEATURES = len(FEATURES)
#: Most bytes the windows of one :func:`prepare` may take (``float32``, windows x window x
#: features): 1 GiB is 1.9 million windows of 20 steps, some 1500 times the shipped data sets at
#: 1 s (695 M100 and 1216 Crazyflie windows), and training holds a few more arrays of that size.
MAX_WINDOW_BYTES = 2**30
SIGNAL = 0  # index of the battery channel
#: Flight-state channels the network may see beside the rows, derived from the rows themselves
#: (so a window, the agents' :class:`~eahrl.battery.agent.History` and every model file keep the
#: seven raw columns above): the step's acceleration (change of speed from the row before, per
#: second) and turn rate (angle between this step's displacement and the one before, per second;
#: 0 where either step stands still). Payload is already a raw column.
DERIVED = ("acceleration", "turn_rate")
#: Every input channel a model with derived channels sees, in order.
INPUTS = FEATURES + DERIVED

#: The input configurations ``eahrl battery fit`` chooses among by grouped cross-validation
#: (``--inputs auto``, the default). ``relative``: the battery history of every row but the last
#: enters as its difference from the last reading (the level stays in the last row; see
#: :class:`eahrl.battery.model.Norm`); ``drop``: channels zeroed at the input.
#:
#: * ``paper``: the paper's inputs as they are (plain standardised history, positions kept).
#: * ``relative``: relative history, positions dropped (they identify a flight; random-waypoint
#:   paths let the network memorise them).
#: * ``relative+state``: ``relative`` plus the derived flight state (acceleration, turn rate).
INPUT_CONFIGS: dict[str, dict] = {
    "paper": {"relative": False, "drop": DERIVED},
    "relative": {"relative": True, "drop": ("x", "y", *DERIVED)},
    "relative+state": {"relative": True, "drop": ("x", "y")},
}
#: What ``--inputs`` uses without cross-validation to choose (``--no-cv``): the configuration
#: that beat both baselines in grouped CV on both shipped data sets (docs/battery_and_energy.md).
DEFAULT_INPUTS = "relative+state"


def derived_channels(x_raw):
    """Acceleration (m/s^2) and turn rate (rad/s) of every row of raw windows (..., W, F).

    Pure ``jax.numpy``, differentiable everywhere (the agents take gradients through the
    predictor with respect to an action): the turn of a step that stands still is 0, with the
    ``where`` guarded so that its gradient is 0 and not NaN.
    """
    import jax.numpy as jnp

    x_raw = jnp.asarray(x_raw)
    i = {f: k for k, f in enumerate(FEATURES)}
    dt = jnp.maximum(x_raw[..., i["dt"]], 1e-3)
    speed = x_raw[..., i["speed"]]
    pad = jnp.zeros_like(speed[..., :1])
    accel = jnp.concatenate([pad, jnp.diff(speed, axis=-1)], axis=-1) / dt
    pos = x_raw[..., [i["x"], i["y"]]]
    d = jnp.diff(pos, axis=-2)  # displacement of rows 1.. (row 0's is unknown)
    a, b = d[..., :-1, :], d[..., 1:, :]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    still = (jnp.abs(cross) + jnp.abs(dot)) < 1e-6
    safe = jnp.arctan2(jnp.where(still, 0.0, cross), jnp.where(still, 1.0, dot))
    ang = jnp.where(still, 0.0, safe)
    turn = jnp.concatenate([pad, pad, ang], axis=-1)[..., : speed.shape[-1]] / dt
    return jnp.stack([accel, turn], axis=-1)


def flight_rows(flight: Flight) -> tuple[np.ndarray, np.ndarray]:
    """Rows (T-1, F) and targets (T-1,) of one fixed-step flight (row k <-> step k+1)."""
    t = flight.time
    dt = np.diff(t)
    step = np.diff(flight.position[:, :2], axis=0)
    rows = np.column_stack(
        [
            flight.signal[:-1],
            flight.speed[1:],
            np.hypot(step[:, 0], step[:, 1]),
            dt,
            flight.position[1:, 0] - flight.position[0, 0],
            flight.position[1:, 1] - flight.position[0, 1],
            flight.payload_kg[1:],
        ]
    ).astype(np.float32)
    return rows, flight.signal[1:].astype(np.float32)


@dataclass(frozen=True)
class Windows:
    """All windows of a data set, with the flight (group) each comes from."""

    x: np.ndarray  # (N, W, F) raw (unnormalised) rows
    y: np.ndarray  # (N,) battery reading of the window's last step
    group: np.ndarray  # (N,) int index into flight_ids
    start: np.ndarray  # (N,) index of the window's last row within its flight's rows
    flight_ids: tuple[str, ...]
    unit: str
    signal_kind: str
    dt: float
    rows: tuple[np.ndarray, ...]  # per flight, for rollouts and plots
    targets: tuple[np.ndarray, ...]

    def __len__(self) -> int:
        return int(self.y.shape[0])


def prepare(
    flights: list[Flight], dt: float = 1.0, window: int = 20, phase: str | None = "auto"
) -> Windows:
    """Resample, select the phase, cut windows (stride 1).

    ``phase="auto"`` keeps only cruise when the logs mark phases (the paper's predictor covers
    cruise only), and everything otherwise; ``None`` keeps everything.

    Bounded memory: before any resampling, every flight is checked against
    :data:`eahrl.telemetry.schema.MAX_RESAMPLED_STEPS` and the windows of all of them against
    :data:`MAX_WINDOW_BYTES` (:func:`check_window_bytes`); either raises a one-line ValueError
    naming the flight, the span, the step and the likely cause.
    """
    if not flights:
        raise ValueError("no flights")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"step dt {dt:g} s: must be a finite number above 0")
    if int(window) != window or window < 1:
        raise ValueError(f"window {window}: must be a whole number of at least 1 step")
    kinds = {f.signal_kind for f in flights}
    if len(kinds) != 1:
        raise ValueError(f"flights mix battery signals: {sorted(kinds)}")
    kind = kinds.pop()
    check_window_bytes(flights, dt, window, phase)
    xs, ys, gs, ss, ids, all_rows, all_targets = [], [], [], [], [], [], []
    for f in flights:
        r = resample(f, dt)
        if phase == "auto" and np.any(r.phase == PHASES.index("cruise")):
            r = r.select(r.phase == PHASES.index("cruise"))
        elif phase not in (None, "auto"):
            r = r.select(r.phase == PHASES.index(phase))
        if len(r) < window + 1:
            continue
        rows, targets = flight_rows(r)
        g = len(ids)
        ids.append(f.flight_id)
        all_rows.append(rows)
        all_targets.append(targets)
        idx = np.arange(window - 1, len(rows))
        xs.append(np.stack([rows[i - window + 1 : i + 1] for i in idx]))
        ys.append(targets[idx])
        gs.append(np.full(len(idx), g))
        ss.append(idx)
    if not xs:
        raise ValueError(f"no flight is longer than the {window}-step window at dt={dt:g} s")
    return Windows(
        x=np.concatenate(xs),
        y=np.concatenate(ys),
        group=np.concatenate(gs),
        start=np.concatenate(ss),
        flight_ids=tuple(ids),
        unit=flights[0].unit,
        signal_kind=kind,
        dt=dt,
        rows=tuple(all_rows),
        targets=tuple(all_targets),
    )


def _kept_steps(flight: Flight, dt: float, phase: str | None) -> float:
    """Steps of ``flight`` that :func:`prepare` keeps, counted without resampling."""
    counts = resampled_phase_steps(flight, dt)
    cruise = PHASES.index("cruise")
    if phase == "auto" and counts[cruise] > 0:
        return float(counts[cruise])
    if phase not in (None, "auto"):
        return float(counts[PHASES.index(phase)])
    return float(counts.sum())


def check_window_bytes(
    flights: list[Flight], dt: float, window: int, phase: str | None = "auto"
) -> int:
    """Bytes the windows :func:`prepare` would cut take, counted from the flights' spans
    without resampling. Refuses with one line, before any work, a flight that would resample to
    more steps than :data:`eahrl.telemetry.schema.MAX_RESAMPLED_STEPS` (TelemetryError) and
    windows over :data:`MAX_WINDOW_BYTES` (ValueError); where the step is the cause, the step
    the message suggests meets both limits.
    """
    kept = [_kept_steps(f, dt, phase) for f in flights]
    per_flight = [k - window if k >= window + 1 else 0.0 for k in kept]
    n_windows = sum(per_flight)
    size = n_windows * window * N_FEATURES * np.dtype(np.float32).itemsize
    # The windows scale as 1/dt, so this step brings them within their limit.
    fits = dt * size / MAX_WINDOW_BYTES if size > MAX_WINDOW_BYTES else 0.0
    check_resampling(flights, dt, at_least=fits if np.isfinite(fits) else 0.0)
    if size <= MAX_WINDOW_BYTES:
        return int(size)
    f = flights[int(np.argmax(per_flight))]
    gap = jump(f)
    if gap is not None:
        cause = f"flight {f.flight_id}{f' of {f.source}' if f.source else ''} has {gap}"
    else:
        cause = (
            f"the step is too small for these flights (a step of at least {round_up(fits):g} s "
            "fits)"
        )
    raise ValueError(
        f"{n_windows:,.0f} windows of {window} steps at step dt {dt:g} s would take "
        f"{_size(size)}, over the limit of {_size(MAX_WINDOW_BYTES)}: {cause}"
    )


def _size(n: float) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**30 else f"{n / 2**20:.3g} MiB"


def grouped_folds(groups: np.ndarray, n_folds: int = 5, seed: int = 0) -> list[np.ndarray]:
    """Split flights into folds, no flight in two folds, balancing the number of windows.

    Greedy: flights in random order, largest first, each into the fold with fewest windows so
    far (sklearn's GroupKFold does the same without the shuffle). Returns, per fold, the
    sorted group ids it holds out.
    """
    ids, counts = np.unique(groups, return_counts=True)
    if len(ids) < n_folds:
        raise ValueError(f"{len(ids)} flights cannot make {n_folds} grouped folds")
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(ids))
    order = order[np.argsort(-counts[order], kind="stable")]
    load = np.zeros(n_folds)
    members: list[list[int]] = [[] for _ in range(n_folds)]
    for i in order:
        k = int(np.argmin(load))
        members[k].append(int(ids[i]))
        load[k] += counts[i]
    return [np.array(sorted(m)) for m in members]
