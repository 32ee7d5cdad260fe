"""Adapters from each data source to the :class:`~eahrl.telemetry.schema.Flight` schema.

Every adapter reads all its files completely and validates them before returning anything, so a
caller gets either every flight or one :class:`TelemetryError` line (file, row, problem); nothing
is half-loaded. Row numbers are file line numbers (the header is line 1).

Sources:

* ``m100``: the CMU DJI Matrice 100 delivery flights (Rodrigues et al., Sci. Data 8, 155, 2021),
  laid out as ``telemetry_{takeoff,cruise,landing}.csv``; the phase files are joined per flight
  in time order and longitude/latitude become local metres. A single file of that layout is
  read on its own (its phase from its name, ``unknown`` when the name does not say).
* ``crazyflie``: the Crazyflie 2.0 battery data (Craciun, CC BY-SA 4.0), one
  ``flight_NNN_real.csv`` per flight, 10 ms rows, voltage only (a folder, one such file, or a
  ``flights.tar.xz`` archive of them, which is how ``data/crazyflie`` ships: it is read in
  memory, never unpacked to disk).
* ``csv``: any CSV (one file per flight, or a ``flight`` column) with a column mapping and units.
  Where the mapping gives a ``voltage`` and a ``current`` column (and no ``power``), the battery
  signal is their product, power = V x I (W), row by row.
* ``ulog``: PX4 flight logs (``.ulg``; one file is one flight, a folder of them many), read with
  pyulog (:mod:`eahrl.telemetry.ulog`): the local position and velocity, and power as the
  battery's voltage x current.
* ``sim``: the simulator's telemetry logs, which are CSVs in the schema's own column names
  (written by :func:`write_csv`).

Where a source logs the airflow past the vehicle (the M100's ``wind_speed`` and ``wind_angle``;
the ``csv`` fields ``airflow_speed`` and ``airflow_angle``; the same names in the schema's own
CSV), the flight carries it (``Flight.airflow_speed``, ``Flight.airflow_angle``; convention in
:mod:`eahrl.telemetry.schema`); otherwise both are None.

Every adapter checks every flight it reads against the same physical bounds
(:func:`eahrl.telemetry.schema.check_physical`; the bounds are in that module's docstring), so
a corrupt value (a velocity of 1e6 m/s, a power in mW) is refused with its file and row before
any model sees it; and each whole flight against the same extent
(:func:`eahrl.telemetry.schema.check_flight_extent`: at most a day, at most 100 m/s on average
along its path), so that timestamps in ms or µs read as seconds, or positions in cm read as
metres, are refused in one line that names the likely unit error.
"""

from __future__ import annotations

import csv
import io
import tarfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from eahrl.io import atomic_path
from eahrl.telemetry.schema import (
    PHASES,
    PLAUSIBLE,
    SIGNAL_UNITS,
    Flight,
    Rows,
    TelemetryError,
    check_flight_extent,
    check_increasing,
    check_physical,
)
from eahrl.telemetry.ulog import ULOG_SUFFIX, load_ulog

EARTH_RADIUS_M = 6_371_008.8  # IUGG mean Earth radius; local tangent-plane approximation

#: Unit name -> factor to schema units, per quantity.
UNITS: dict[str, dict[str, float]] = {
    # "µs" is the micro sign; the Greek mu that some keyboards type is read as the same unit.
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9},
    "length": {"m": 1.0, "km": 1e3, "cm": 1e-2},
    "speed": {"m/s": 1.0, "km/h": 1 / 3.6},
    "payload": {"kg": 1.0, "g": 1e-3},
    "power": {"W": 1.0, "kW": 1e3},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "current": {"A": 1.0, "mA": 1e-3},
    "soc": {"fraction": 1.0, "%": 1e-2},
}

#: Schema field -> quantity (for units). ``lat``/``lon`` are degrees, converted to metres.
CSV_FIELDS: dict[str, str] = {
    "time": "time",
    "x": "length",
    "y": "length",
    "z": "length",
    "lat": "deg",
    "lon": "deg",
    "vx": "speed",
    "vy": "speed",
    "vz": "speed",
    "payload": "payload",
    "power": "power",
    "voltage": "voltage",
    "current": "current",
    "soc": "soc",
    "flight": "id",
    "phase": "id",
    "airflow_speed": "speed",
    "airflow_angle": "deg",
}

#: The optional airflow fields (schema convention: :mod:`eahrl.telemetry.schema`) and the
#: quantity each is bounded as.
AIRFLOW_FIELDS = {"airflow_speed": "airflow speed", "airflow_angle": "airflow angle"}

#: Column names of the schema's own CSV (the simulator's log format).
SCHEMA_COLUMNS = {
    "time": "time",
    "x": "x",
    "y": "y",
    "z": "z",
    "vx": "vx",
    "vy": "vy",
    "vz": "vz",
    "payload": "payload_kg",
    "flight": "flight",
    "phase": "phase",
}


# --------------------------------------------------------------------------------------------
# CSV reading with row-level errors
# --------------------------------------------------------------------------------------------


def read_table(
    path: Path | str, numeric: Iterable[str], text: Iterable[str] = (),
    optional: Iterable[str] = (), content: bytes | None = None,
) -> dict[str, np.ndarray]:
    """Read the named columns of a CSV; numeric ones as float64, text ones as str arrays.

    ``optional`` numeric columns are read (and checked) when the header has them, and left out
    of the result otherwise. ``content`` is the file's bytes when they come from an archive
    (``path`` then only names them in errors). Raises a one-line :class:`TelemetryError` for an
    unreadable or empty file, a missing column, a short row, or a cell that is not a finite
    number (naming its line and column).
    """
    numeric, text = list(numeric), list(text)
    try:
        if content is not None:
            rows = list(csv.reader(io.StringIO(content.decode("utf-8"), newline="")))
        else:
            with open(path, newline="") as fh:
                rows = list(csv.reader(fh))
    except OSError as exc:
        raise TelemetryError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise TelemetryError(f"{path}: not a readable CSV ({exc})") from exc
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise TelemetryError(f"{path}: empty file")
    header = [h.strip() for h in rows[0]]
    data = rows[1:]
    if not data:
        raise TelemetryError(f"{path}: no data rows after the header")
    numeric += [name for name in optional if name in header and name not in numeric]
    index = {}
    for name in numeric + text:
        if name not in header:
            raise TelemetryError(f"{path}: missing column {name!r} (columns: {', '.join(header)})")
        index[name] = header.index(name)
    width = max(index.values()) + 1
    for i, r in enumerate(data):
        if len(r) < width:
            raise TelemetryError(f"{path}: row {i + 2}: has {len(r)} cells, expected {len(header)}")
    out: dict[str, np.ndarray] = {}
    for name in numeric:
        j = index[name]
        cells = [r[j] for r in data]
        try:
            values = np.array(cells, dtype=np.float64)
        except ValueError:
            values = None
        if values is None or not np.all(np.isfinite(values)):
            for i, cell in enumerate(cells):
                try:
                    ok = np.isfinite(float(cell))
                except ValueError:
                    ok = False
                if not ok:
                    raise TelemetryError(
                        f"{path}: row {i + 2}: column {name!r} has non-numeric value {cell!r}"
                    ) from None
        out[name] = values
    for name in text:
        j = index[name]
        out[name] = np.array([r[j].strip() for r in data])
    return out


def _lonlat_to_local(lon: np.ndarray, lat: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Longitude/latitude (deg) to east/north metres about the first point (equirectangular).

    Over the few kilometres of a flight the tangent-plane error is well below GPS noise.
    """
    for name, arr, lim in (("longitude", lon, 180.0), ("latitude", lat, 90.0)):
        bad = np.nonzero(np.abs(arr) > lim)[0]
        if bad.size:
            raise TelemetryError(
                f"{where}: row {int(bad[0]) + 2}: {name} {arr[bad[0]]:g} is not in degrees"
            )
    lat0, lon0 = np.radians(lat[0]), np.radians(lon[0])
    east = EARTH_RADIUS_M * np.cos(lat0) * (np.radians(lon) - lon0)
    north = EARTH_RADIUS_M * (np.radians(lat) - lat0)
    return east, north


def _velocity_from_position(time: np.ndarray, position: np.ndarray, where: str,
                            flight: str) -> np.ndarray:
    """Central-difference velocity, for sources that log only position: needs two rows."""
    if len(time) < 2:
        raise TelemetryError(f"{where}: flight {flight} has {len(time)} data row(s); at least 2 "
                             "are needed to differentiate velocity from position")
    return np.stack([np.gradient(position[:, k], time) for k in range(3)], axis=1)


# --------------------------------------------------------------------------------------------
# M100
# --------------------------------------------------------------------------------------------

M100_PHASE_FILES = (("takeoff", 1), ("cruise", 2), ("landing", 3))
#: The M100's accelerometer (m/s^2, z includes gravity): checked against the bounds when present.
M100_IMU_COLUMNS = ("acceleration_x", "acceleration_y", "acceleration_z")
#: The M100's ultrasonic anemometer (FT205, 10 Hz): the airflow past the vehicle, speed (m/s)
#: and the compass direction it comes from (deg), the schema's convention as they are; read
#: when present.
M100_AIRFLOW_COLUMNS = {"airflow_speed": "wind_speed", "airflow_angle": "wind_angle"}
M100_COLUMNS = (
    "time",
    "position_x",
    "position_y",
    "position_z",
    "twist_linear_x",
    "twist_linear_y",
    "twist_linear_z",
    "y",
    "payload",
    "flight",
)


def m100_phase_of(path: Path) -> int:
    """Phase code of an M100 file from its name (``telemetry_cruise.csv``: cruise), else 0."""
    for name, code in M100_PHASE_FILES:
        if path.name == f"telemetry_{name}.csv":
            return code
    return PHASES.index("unknown")


def load_m100(directory: str | Path) -> list[Flight]:
    """Flights from a directory laid out like the CMU M100 release (see module docstring), or
    from one file of that layout (its phase from its name)."""
    directory = Path(directory)
    if directory.is_file():
        present = [(directory, m100_phase_of(directory))]
    elif not directory.is_dir():
        raise TelemetryError(f"{directory}: not a directory")
    else:
        present = [
            (directory / f"telemetry_{name}.csv", code)
            for name, code in M100_PHASE_FILES
            if (directory / f"telemetry_{name}.csv").exists()
        ]
    if not present:
        raise TelemetryError(
            f"{directory}: no telemetry_takeoff.csv, telemetry_cruise.csv or "
            "telemetry_landing.csv found"
        )
    pieces: dict[str, list[tuple[dict[str, np.ndarray], int, Path, np.ndarray]]] = {}
    for path, code in present:
        table = read_table(
            path, M100_COLUMNS, optional=(*M100_IMU_COLUMNS, *M100_AIRFLOW_COLUMNS.values())
        )
        has_imu = all(c in table for c in M100_IMU_COLUMNS)
        airflow = _airflow_columns(table, M100_AIRFLOW_COLUMNS, path)
        flights = table["flight"]
        for fid in dict.fromkeys(flights.tolist()):
            rows = np.nonzero(flights == fid)[0]
            part = {k: v[rows] for k, v in table.items()}
            check_increasing(part["time"], str(path), lines=rows + 2)
            check_physical(
                str(path),
                part["time"],
                np.stack([part[f"twist_linear_{a}"] for a in "xyz"], axis=1),
                part["y"],
                "power",
                payload_kg=part["payload"] * 1e-3,
                rows=rows + 2,
                imu_acceleration=(
                    np.stack([part[c] for c in M100_IMU_COLUMNS], axis=1) if has_imu else None
                ),
                airflow={AIRFLOW_FIELDS[k]: (c, part[c]) for k, c in airflow.items()},
            )
            pieces.setdefault(f"{fid:g}", []).append((part, code, path, rows + 2))
    out = []
    for fid, parts in pieces.items():
        parts.sort(key=lambda p: p[0]["time"][0])
        for (prev, _, ppath, _), (cur, _, cpath, crows) in zip(parts, parts[1:], strict=False):
            if cur["time"][0] <= prev["time"][-1]:
                raise TelemetryError(
                    f"{cpath}: row {int(crows[0])}: flight {fid} starts at {cur['time'][0]:g} s, "
                    f"overlapping its samples in {ppath.name} (up to {prev['time'][-1]:g} s)"
                )
        flows = [
            tuple(c for c in M100_AIRFLOW_COLUMNS.values() if c in p[0]) for p in parts
        ]
        if len(set(flows)) > 1:
            with_most = max(range(len(parts)), key=lambda k: len(flows[k]))
            short = next(k for k in range(len(parts)) if flows[k] != flows[with_most])
            lacks = sorted(set(flows[with_most]) - set(flows[short]))
            raise TelemetryError(
                f"{parts[short][2]}: flight {fid} has no {' or '.join(map(repr, lacks))} column, "
                f"which its samples in {parts[with_most][2].name} have: the airflow must be in "
                "every phase file of a flight or in none"
            )
        columns = (*M100_COLUMNS, *flows[0])
        cat = {k: np.concatenate([p[0][k] for p in parts]) for k in columns}
        phase = np.concatenate([np.full(len(p[0]["time"]), p[1]) for p in parts])
        # A flight joins several files: each sample keeps its file for messages about rows.
        names = tuple(str(p[2]) if p[2] == directory else p[2].name for p in parts)
        origin = Rows(
            names,
            np.concatenate([np.full(len(p[3]), k, dtype=np.int32) for k, p in enumerate(parts)]),
            np.concatenate([p[3] for p in parts]).astype(np.int64),
        )
        east, north = _lonlat_to_local(cat["position_x"], cat["position_y"], str(parts[0][2]))
        flight = Flight(
            flight_id=fid,
            time=cat["time"],
            position=np.stack([east, north, cat["position_z"]], axis=1),
            velocity=np.stack(
                [cat["twist_linear_x"], cat["twist_linear_y"], cat["twist_linear_z"]], axis=1
            ),
            payload_kg=cat["payload"] * 1e-3,
            signal=cat["y"],
            signal_kind="power",
            phase=phase,
            source=str(directory),
            rows=origin,
            airflow_speed=cat.get(M100_AIRFLOW_COLUMNS["airflow_speed"]),
            airflow_angle=cat.get(M100_AIRFLOW_COLUMNS["airflow_angle"]),
        )
        # On the joined phases: a jump between two phase files is named by its rows.
        check_flight_extent(flight)
        out.append(flight)
    return out


def _airflow_columns(
    table: dict[str, np.ndarray], columns: dict[str, str], path: Path | str
) -> dict[str, str]:
    """The airflow fields present in ``table`` (field -> column); an angle without a speed is
    refused in one line (the angle alone gives neither the airspeed nor the wind)."""
    present = {k: c for k, c in columns.items() if c in table}
    if "airflow_angle" in present and "airflow_speed" not in present:
        raise TelemetryError(
            f"{path}: column {present['airflow_angle']!r} (airflow angle) needs column "
            f"{columns['airflow_speed']!r} (airflow speed) beside it"
        )
    return present


# --------------------------------------------------------------------------------------------
# Crazyflie
# --------------------------------------------------------------------------------------------

CRAZYFLIE_DT_S = 0.01  # one row every 10 ms (dataset README)
CRAZYFLIE_COLUMNS = ("x_estimate", "y_estimate", "z_estimate", "battery_voltage")


CRAZYFLIE_ARCHIVE = "flights.tar.xz"


def _crazyflie_archive(archive: Path) -> list[tuple[str, bytes]]:
    """``(name, bytes)`` of every ``flight_*_real.csv`` in a tar archive, in name order."""
    try:
        with tarfile.open(archive) as tar:
            # in the archive's order, each member read as its header is reached: a compressed
            # archive is then decompressed once (read in name order, every backward seek
            # decompresses it again from the start)
            found = [(m.name, tar.extractfile(m).read()) for m in tar if m.isfile()
                     and Path(m.name).name.startswith("flight_")
                     and m.name.endswith("_real.csv")]
        return [(f"{archive}:{name}", data) for name, data in sorted(found)]
    except (OSError, tarfile.TarError, EOFError) as exc:
        raise TelemetryError(f"{archive}: not a readable tar archive ({exc})") from exc


def crazyflie_sources(directory: Path) -> list[tuple[str, bytes | None]]:
    """Where the flights are: ``(name, bytes or None to read the file)``, in name order; a
    name from an archive reads ``ARCHIVE:MEMBER``."""
    if directory.is_file():
        if directory.name.endswith((".tar.xz", ".tar.gz", ".tar")):
            return _crazyflie_archive(directory)
        return [(str(directory), None)]
    if not directory.is_dir():
        raise TelemetryError(f"{directory}: not a directory")
    base = directory / "flights" if (directory / "flights").is_dir() else directory
    paths = sorted(base.glob("flight_*_real.csv"))
    if not paths and (directory / CRAZYFLIE_ARCHIVE).is_file():
        return _crazyflie_archive(directory / CRAZYFLIE_ARCHIVE)
    return [(str(path), None) for path in paths]


def load_crazyflie(directory: str | Path) -> list[Flight]:
    """Flights from ``flight_NNN_real.csv`` files in ``directory`` or ``directory/flights``, from
    ``directory/flights.tar.xz``, from such an archive, or from one such file."""
    directory = Path(directory)
    sources = crazyflie_sources(directory)
    if not sources:
        raise TelemetryError(f"{directory}: no flight_*_real.csv files found")
    out = []
    for name, content in sources:
        path = Path(name.rsplit(":", 1)[-1]) if content is not None else Path(name)
        table = read_table(name, CRAZYFLIE_COLUMNS, content=content)
        n = len(table["battery_voltage"])
        if n < 2:
            raise TelemetryError(f"{name}: fewer than 2 data rows")
        time = CRAZYFLIE_DT_S * np.arange(n)
        pos = np.stack([table["x_estimate"], table["y_estimate"], table["z_estimate"]], axis=1)
        pos = pos - pos[0]
        velocity = _velocity_from_position(time, pos, name, path.stem)
        flight = Flight(
            flight_id=path.stem.removeprefix("flight_").removesuffix("_real"),
            time=time,
            position=pos,
            velocity=velocity,
            payload_kg=np.zeros(n),
            signal=table["battery_voltage"],
            signal_kind="voltage",
            source=name,
        )
        check_flight_extent(flight)
        check_physical(
            name,
            time,
            velocity,
            table["battery_voltage"],
            "voltage",
            velocity_from_position=True,
        )
        out.append(flight)
    return out


# --------------------------------------------------------------------------------------------
# Generic CSV (and the simulator's logs)
# --------------------------------------------------------------------------------------------


def parse_mapping(spec: str | None) -> dict[str, str]:
    """Parse ``field=column[:unit],...`` into ``{field: "column[:unit]"}``, checking fields."""
    out: dict[str, str] = {}
    if not spec:
        return out
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise TelemetryError(f"column mapping {item!r}: expected field=column[:unit]")
        key, value = (s.strip() for s in item.split("=", 1))
        if key not in CSV_FIELDS:
            raise TelemetryError(
                f"column mapping: unknown field {key!r} (fields: {', '.join(CSV_FIELDS)})"
            )
        out[key] = value
    return out


def _split_unit(field: str, value: str) -> tuple[str, float]:
    column, _, unit = value.partition(":")
    unit = unit.replace("\u03bc", "\u00b5")  # Greek mu -> micro sign (UNITS["time"])
    quantity = CSV_FIELDS[field]
    if quantity in ("id", "deg"):
        if unit and not (quantity == "deg" and unit == "deg"):
            raise TelemetryError(f"column mapping: field {field!r} takes no unit (got {unit!r})")
        return column, 1.0
    table = UNITS[quantity]
    if not unit:
        unit = next(iter(table))
    if unit not in table:
        raise TelemetryError(
            f"column mapping: bad unit {unit!r} for {field} (allowed: {', '.join(table)})"
        )
    return column, table[unit]


def load_csv(
    path: str | Path, mapping: dict[str, str], optional: dict[str, str] | None = None
) -> list[Flight]:
    """Flights from a CSV file, or from every ``*.csv`` in a directory (one flight per file
    unless a ``flight`` column is mapped).

    ``mapping`` sends schema fields to ``column[:unit]``. Required: ``time``, either ``x``/``y``
    or ``lat``/``lon``, and exactly one battery signal: ``power``, ``voltage``, ``soc``, or
    ``voltage`` with ``current`` (A or mA), which makes the signal power = voltage x current,
    row by row (a log with both measures the power that way; a power column beside them is
    refused as ambiguous). Optional: ``z``, ``vx``/``vy``/``vz`` (otherwise differentiated
    from position), ``payload`` (otherwise 0), ``flight``, ``phase`` (names in ``PHASES`` or
    their indices), ``airflow_speed`` (the airspeed, in a speed unit) and ``airflow_angle``
    (degrees, the compass direction the relative air comes from: :mod:`eahrl.telemetry.schema`).
    Time units: s, ms, us (or µs), ns.

    ``optional`` maps fields to columns read only when a file's header has them (the schema
    CSV's airflow columns); a mapped field's column must be there.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.csv"))
        if not files:
            raise TelemetryError(f"{path}: no *.csv files found")
    elif path.exists():
        files = [path]
    else:
        raise TelemetryError(f"{path}: no such file or directory")
    signals = [k for k in SIGNAL_UNITS if k in mapping]
    power_from_current = "current" in mapping
    if power_from_current:
        if "voltage" not in mapping:
            raise TelemetryError(
                "column mapping: field 'current' needs 'voltage' beside it (power = voltage x "
                "current)"
            )
        if "power" in mapping:
            raise TelemetryError(
                "column mapping: give power, or voltage and current (power = voltage x current), "
                "not both"
            )
        signals = ["power" if k == "voltage" else k for k in signals]
    if len(signals) != 1:
        raise TelemetryError(
            "column mapping: give exactly one battery signal among power, voltage, soc, "
            f"voltage with current (got {', '.join(signals) or 'none'})"
        )
    if "time" not in mapping:
        raise TelemetryError("column mapping: the time field is required")
    if "airflow_angle" in mapping and "airflow_speed" not in mapping:
        raise TelemetryError(
            "column mapping: field 'airflow_angle' needs 'airflow_speed' (the airflow's speed)"
        )
    geo = "lat" in mapping or "lon" in mapping
    need_pos = ("lat", "lon") if geo else ("x", "y")
    for key in need_pos:
        if key not in mapping:
            raise TelemetryError(f"column mapping: field {key!r} is required")
    parsed = {k: _split_unit(k, v) for k, v in mapping.items()}
    numeric_fields = [k for k in parsed if CSV_FIELDS[k] not in ("id",)]
    text_fields = [k for k in parsed if CSV_FIELDS[k] == "id"]
    signal_kind = signals[0]
    extra = {k: _split_unit(k, v) for k, v in (optional or {}).items() if k not in parsed}
    # How to fix a unit error that check_flight_extent finds, in this mapping's own columns.
    extent_hint = f" Set the units in the column mapping, e.g. time={parsed['time'][0]}:ms" + (
        "" if geo else f", x={parsed['x'][0]}:cm"
    )
    out: list[Flight] = []
    for file in files:
        table = read_table(
            file,
            dict.fromkeys(parsed[k][0] for k in numeric_fields),
            dict.fromkeys(parsed[k][0] for k in text_fields),
            optional=[c for c, _ in extra.values()],
        )
        here = {**parsed, **{k: v for k, v in extra.items() if v[0] in table}}
        _airflow_columns(
            {here[k][0]: None for k in AIRFLOW_FIELDS if k in here},
            {k: v[0] for k, v in {**parsed, **extra}.items() if k in AIRFLOW_FIELDS},
            file,
        )
        cols = {
            k: table[here[k][0]] * here[k][1] for k in here if CSV_FIELDS[k] not in ("id",)
        }
        cols.update({k: table[parsed[k][0]] for k in text_fields})
        n = len(cols["time"])
        groups = (
            {fid: np.nonzero(cols["flight"] == fid)[0] for fid in dict.fromkeys(cols["flight"])}
            if "flight" in cols
            else {file.stem: np.arange(n)}
        )
        for fid, rows in groups.items():
            part = {k: v[rows] for k, v in cols.items()}
            if power_from_current:
                part["power"] = part["voltage"] * part["current"]
            where = str(file)
            check_increasing(part["time"], where, lines=rows + 2)
            if geo:
                east, north = _lonlat_to_local(part["lon"], part["lat"], where)
            else:
                east, north = part["x"] - part["x"][0], part["y"] - part["y"][0]
            up = part["z"] if "z" in part else np.zeros(len(rows))
            pos = np.stack([east, north, up], axis=1)
            measured = all(k in part for k in ("vx", "vy"))
            if measured:
                vel = np.stack([part["vx"], part["vy"], part.get("vz", np.zeros(len(rows)))], 1)
            else:
                vel = _velocity_from_position(part["time"], pos, where, str(fid))
            phase = None
            if "phase" in part:
                phase = _parse_phase(part["phase"], where, rows)
            flight = Flight(
                flight_id=str(fid),
                time=part["time"],
                position=pos,
                velocity=vel,
                payload_kg=part.get("payload", np.zeros(len(rows))),
                signal=part[signal_kind],
                signal_kind=signal_kind,
                phase=phase,
                source=where,
                rows=Rows.of_file(where, rows + 2),
                airflow_speed=part.get("airflow_speed"),
                airflow_angle=part.get("airflow_angle"),
            )
            # Before the row bounds: a unit error in the time or the position shows first in
            # the flight's extent, whose message names it.
            check_flight_extent(flight, hint=extent_hint)
            check_physical(
                where,
                part["time"],
                vel,
                part[signal_kind],
                signal_kind,
                payload_kg=part.get("payload"),
                rows=rows + 2,
                velocity_from_position=not measured,
                airflow={
                    quantity: (here[k][0], part[k])
                    for k, quantity in AIRFLOW_FIELDS.items()
                    if k in part
                },
            )
            out.append(flight)
    return out


def _parse_phase(values: np.ndarray, where: str, rows: np.ndarray) -> np.ndarray:
    out = np.empty(len(values), dtype=np.int32)
    for i, v in enumerate(values):
        if v in PHASES:
            out[i] = PHASES.index(v)
        elif v.isdigit() and int(v) < len(PHASES):
            out[i] = int(v)
        else:
            raise TelemetryError(
                f"{where}: row {int(rows[i]) + 2}: phase {v!r} is not one of {', '.join(PHASES)}"
            )
    return out


def sim_mapping(signal_kind: str = "power") -> dict[str, str]:
    """Column mapping of the schema's own CSV (as written by :func:`write_csv`)."""
    column = {"power": "power_w", "voltage": "voltage_v", "soc": "soc"}[signal_kind]
    return {**SCHEMA_COLUMNS, signal_kind: column}


def load_sim(path: str | Path) -> list[Flight]:
    """Flights from the simulator's telemetry logs (schema CSVs, power signal), with the airflow
    where a file has its columns."""
    return load_csv(path, sim_mapping("power"), optional={k: k for k in AIRFLOW_FIELDS})


def write_csv(flights: list[Flight], path: str | Path) -> None:
    """Write flights to one schema CSV, atomically (:func:`eahrl.io.atomic_path`); the airflow
    columns are written where every flight has them (flights that mix are refused: a CSV cell
    cannot be left empty)."""
    path = Path(path)
    if not flights:
        raise TelemetryError(f"{path}: no flights to write")
    kinds = {f.signal_kind for f in flights}
    if len(kinds) != 1:
        raise TelemetryError(f"{path}: flights mix battery signals {sorted(kinds)}")
    column = sim_mapping(kinds.pop())
    names = [
        column[k]
        for k in ("time", "x", "y", "z", "vx", "vy", "vz", "payload", flights[0].signal_kind)
    ]
    airflow = []
    for field in AIRFLOW_FIELDS:
        has = {getattr(f, field) is not None for f in flights}
        if len(has) != 1:
            raise TelemetryError(f"{path}: some flights have {field} and some do not")
        if has.pop():
            airflow.append(field)
    names += [*airflow, "phase", "flight"]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        for f in flights:
            block = np.column_stack(
                [f.time, f.position, f.velocity, f.payload_kg, f.signal]
                + [getattr(f, field) for field in airflow]
            )
            for row, ph in zip(block, f.phase, strict=True):
                writer.writerow([f"{v:.6g}" for v in row] + [PHASES[int(ph)], f.flight_id])


FORMATS = ("m100", "crazyflie", "csv", "sim", "ulog")


def ulog_payload(mapping: str | None) -> float:
    """The payload (kg) of ``--format ulog`` flights from its mapping, ``payload=MASS[:unit]``
    (a constant: a PX4 log does not record what the vehicle carries; unit kg or g, default kg);
    0 without one."""
    parsed = parse_mapping(mapping)
    other = sorted(set(parsed) - {"payload"})
    if other:
        raise TelemetryError(
            f"--format ulog takes only payload=MASS[:kg|g] in --columns (got {', '.join(other)}):"
            " the other fields come from the log's topics"
        )
    if "payload" not in parsed:
        return 0.0
    mass, factor = _split_unit("payload", parsed["payload"])
    try:
        value = float(mass) * factor
    except ValueError:
        value = float("nan")
    lo, hi = PLAUSIBLE["payload"]
    if not lo <= value <= hi:  # also refuses nan
        raise TelemetryError(
            f"--columns payload={parsed['payload']}: for --format ulog the payload is a mass "
            f"(e.g. payload=0.5:kg or payload=500:g), from {lo:g} to {hi:g} kg"
        )
    return value


def load(path: str | Path, fmt: str, mapping: str | None = None) -> list[Flight]:
    """Dispatch on ``fmt`` (one of :data:`FORMATS`); ``mapping`` is for ``csv`` (the column
    mapping) and ``ulog`` (the payload, :func:`ulog_payload`) only."""
    if fmt == "ulog":
        return load_ulog(path, payload_kg=ulog_payload(mapping))
    if fmt == "m100":
        return load_m100(path)
    if fmt == "crazyflie":
        return load_crazyflie(path)
    if fmt == "sim":
        return load_sim(path)
    if fmt == "csv":
        parsed = parse_mapping(mapping)
        if not parsed:
            raise TelemetryError("--format csv needs --columns field=column[:unit],...")
        return load_csv(path, parsed)
    raise TelemetryError(f"unknown format {fmt!r} (formats: {', '.join(FORMATS)})")


def _header(path: Path) -> set[str]:
    """Column names of a CSV's first line (empty if it cannot be read)."""
    try:
        with open(path, newline="") as fh:
            first = next(csv.reader(fh), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return set()
    return {cell.strip() for cell in first}


def detect_format(path: str | Path) -> str:
    """Guess the format (for commands without --format): of a directory from its file names, of
    a single file from its name (``.ulg``: ``ulog``) or, failing that, its header. Anything else
    is ``sim``."""
    path = Path(path)
    if path.is_dir():
        if any((path / f"telemetry_{n}.csv").exists() for n, _ in M100_PHASE_FILES):
            return "m100"
        if (list(path.glob("flight_*_real.csv")) or list(path.glob("flights/flight_*_real.csv"))
                or (path / CRAZYFLIE_ARCHIVE).is_file()):
            return "crazyflie"
        if any(path.glob(f"*{ULOG_SUFFIX}")):
            return "ulog"
    elif path.is_file():
        if path.suffix.lower() == ULOG_SUFFIX:
            return "ulog"
        if path.name.endswith((".tar.xz", ".tar.gz", ".tar")):
            return "crazyflie"
        if m100_phase_of(path):
            return "m100"
        if path.name.startswith("flight_") and path.name.endswith("_real.csv"):
            return "crazyflie"
        header = _header(path)
        if set(M100_COLUMNS) <= header:
            return "m100"
        if set(CRAZYFLIE_COLUMNS) <= header:
            return "crazyflie"
    return "sim"
