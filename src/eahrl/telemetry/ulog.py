"""PX4 flight logs (ULog, ``.ulg``) into the telemetry schema (:mod:`eahrl.telemetry.schema`).

One ``.ulg`` file is one flight (its id is the file's stem); a folder is every ``*.ulg`` in it,
in name order. The logs are parsed with pyulog, an optional dependency imported only here and
only when a log is read (``pip install "eahrl[ulog]"``).

What is read, and how it becomes the schema:

* ``vehicle_local_position`` (instance 0): ``x, y, z`` (m) and ``vx, vy, vz`` (m/s) in PX4's
  local NED frame (x north, y east, z down). They become east/north/up: east = y, north = x,
  up = -z (and the same for the velocity), the position relative to the first sample kept.
  Samples whose ``xy_valid``, ``z_valid``, ``v_xy_valid`` or ``v_z_valid`` flag is false (the
  estimator has not converged, or has lost its reference) or that hold a non-finite value are
  left out.
* ``battery_status`` (instance 0, the first battery): ``voltage_v`` (V) and ``current_a`` (A),
  or, in logs of firmware that had no such fields, ``voltage_filtered_v`` and
  ``current_filtered_a``. The battery signal is power = voltage x current (W), multiplied per
  battery message (the two are measured together). Samples without a measurement are left out:
  ``connected`` false, a voltage not above 0, or PX4's ``current_a`` of -1 (no current sensor).
* The payload is not in a PX4 log: it is a constant given by the caller (``payload_kg``; the CLI
  reads it from ``--columns payload=MASS[:kg|g]``), 0 kg by default.

One time base: PX4 stamps every message in microseconds since boot; the flight's time is that
stamp in seconds (so it matches PX4's own tools). The position topic sets the samples: the
power is interpolated linearly onto its timestamps, over the span where both topics have data
only (no extrapolation: position samples before the first or after the last battery sample are
dropped). Rows named in error messages are message numbers within a topic, counted from 1:
of ``vehicle_local_position`` unless the message names ``battery_status``.

Every flight is then checked like every other source's (:func:`check_physical`,
:func:`check_flight_extent`). A flight carries no phase (``unknown``) and no airflow.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import numpy as np

from eahrl.telemetry.schema import (
    Flight,
    Rows,
    TelemetryError,
    check_flight_extent,
    check_increasing,
    check_physical,
)

ULOG_SUFFIX = ".ulg"
POSITION_TOPIC = "vehicle_local_position"
BATTERY_TOPIC = "battery_status"
#: Flags of ``vehicle_local_position`` that must all be set for a sample to be kept.
POSITION_VALID_FLAGS = ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid")
#: ``battery_status`` (voltage V, current A) field pairs, in order of preference: current
#: firmware logs the first, older firmware only the filtered pair.
BATTERY_FIELDS = (("voltage_v", "current_a"), ("voltage_filtered_v", "current_filtered_a"))
#: PX4's ``current_a`` where the battery has no current measurement.
UNKNOWN_CURRENT_A = -1.0
INSTALL_HINT = 'pip install "eahrl[ulog]"'
#: Why a flight is refused by the extent check: PX4's units are fixed, so it is the log itself.
EXTENT_HINT = " PX4 stamps µs since boot and logs metres, so the log itself is inconsistent."


def _ulog_class(path: Path):
    """pyulog's ``ULog``, or one line telling how to install it."""
    try:
        from pyulog import ULog
    except ImportError:
        raise TelemetryError(
            f"{path}: reading PX4 ULog files needs pyulog: {INSTALL_HINT}"
        ) from None
    return ULog


def ulog_files(path: str | Path) -> list[Path]:
    """The ``.ulg`` files of ``path``: itself, or every one in a folder, in name order."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() == ULOG_SUFFIX)
        if not files:
            raise TelemetryError(f"{path}: no *{ULOG_SUFFIX} files found")
        return files
    if not path.exists():
        raise TelemetryError(f"{path}: no such file or directory")
    return [path]


def _parse(path: Path):
    ULog = _ulog_class(path)
    try:
        # pyulog prints its warnings about corrupt messages (which it skips) on stdout; they go
        # to stderr so that a command's --json output stays parseable.
        with contextlib.redirect_stdout(sys.stderr):
            return ULog(str(path), message_name_filter_list=[POSITION_TOPIC, BATTERY_TOPIC])
    except OSError as exc:
        raise TelemetryError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except Exception as exc:  # pyulog raises several kinds on a file it cannot parse
        raise TelemetryError(f"{path}: not a readable ULog file ({exc})") from exc


def _topic(log, name: str, path: Path) -> dict[str, np.ndarray]:
    """The fields of the first instance of topic ``name``; one line if the log has none."""
    instances = [d for d in log.data_list if d.name == name]
    if not instances:
        raise TelemetryError(f"{path}: the log has no {name} topic")
    return min(instances, key=lambda d: d.multi_id).data


def _require(data: dict[str, np.ndarray], fields, topic: str, path: Path) -> None:
    missing = [f for f in fields if f not in data]
    if missing:
        raise TelemetryError(f"{path}: topic {topic} has no field {', '.join(missing)}")


def _battery_power(path: Path, data: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(time s, power W)`` of the battery messages that hold a measurement."""
    pair = next((p for p in BATTERY_FIELDS if all(f in data for f in p)), None)
    if pair is None:
        wanted = " or ".join(" and ".join(p) for p in BATTERY_FIELDS)
        raise TelemetryError(f"{path}: topic {BATTERY_TOPIC} has no fields {wanted}")
    _require(data, ("timestamp",), BATTERY_TOPIC, path)
    voltage = data[pair[0]].astype(np.float64)
    current = data[pair[1]].astype(np.float64)
    keep = np.isfinite(voltage) & np.isfinite(current) & (voltage > 0)
    keep &= current != UNKNOWN_CURRENT_A
    if "connected" in data:
        keep &= data["connected"] != 0
    if not np.any(keep):
        raise TelemetryError(
            f"{path}: topic {BATTERY_TOPIC} has no sample with a measured voltage and current "
            f"({pair[1]} is {UNKNOWN_CURRENT_A:g} where the battery has no current sensor): "
            "power = voltage x current cannot be formed"
        )
    time = data["timestamp"][keep].astype(np.float64) * 1e-6
    check_increasing(
        time, f"{path} ({BATTERY_TOPIC})", lines=np.nonzero(keep)[0] + 1
    )
    return time, voltage[keep] * current[keep]


def read_ulog(path: str | Path, payload_kg: float = 0.0) -> Flight:
    """One flight from one PX4 log (module docstring: topics, frames, resampling)."""
    path = Path(path)
    log = _parse(path)
    where = str(path)
    pos = _topic(log, POSITION_TOPIC, path)
    _require(pos, ("timestamp", "x", "y", "z", "vx", "vy", "vz"), POSITION_TOPIC, path)
    bat_time, bat_power = _battery_power(path, _topic(log, BATTERY_TOPIC, path))

    ned = np.stack([pos[f].astype(np.float64) for f in ("x", "y", "z")], axis=1)
    ned_velocity = np.stack([pos[f].astype(np.float64) for f in ("vx", "vy", "vz")], axis=1)
    time = pos["timestamp"].astype(np.float64) * 1e-6
    keep = np.all(np.isfinite(ned), axis=1) & np.all(np.isfinite(ned_velocity), axis=1)
    for flag in POSITION_VALID_FLAGS:
        if flag in pos:
            keep &= pos[flag] != 0
    lines = np.nonzero(keep)[0] + 1
    check_increasing(time[keep], f"{where} ({POSITION_TOPIC})", lines=lines)
    # Over the overlap of the two topics only: np.interp would hold the end values outside it.
    keep &= (time >= bat_time[0]) & (time <= bat_time[-1])
    if np.count_nonzero(keep) < 2:
        raise TelemetryError(
            f"{path}: fewer than 2 valid {POSITION_TOPIC} samples fall within the "
            f"{bat_time[0]:g} .. {bat_time[-1]:g} s that {BATTERY_TOPIC} covers"
        )
    lines = np.nonzero(keep)[0] + 1
    time, ned, ned_velocity = time[keep], ned[keep], ned_velocity[keep]
    # NED (north, east, down) -> the schema's east, north, up.
    enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    position = (ned - ned[0]) @ enu.T
    velocity = ned_velocity @ enu.T
    power = np.interp(time, bat_time, bat_power)
    payload = np.full(len(time), float(payload_kg))
    flight = Flight(
        flight_id=path.stem,
        time=time,
        position=position,
        velocity=velocity,
        payload_kg=payload,
        signal=power,
        signal_kind="power",
        source=where,
        rows=Rows.of_file(where, lines),
    )
    check_flight_extent(flight, hint=EXTENT_HINT)
    check_physical(where, time, velocity, power, "power", payload_kg=payload, rows=lines)
    return flight


def load_ulog(path: str | Path, payload_kg: float = 0.0) -> list[Flight]:
    """Flights from a PX4 log or a folder of them (module docstring); every file is read and
    checked before any flight is returned. ``payload_kg`` is the payload of every flight."""
    return [read_ulog(file, payload_kg) for file in ulog_files(path)]
