"""PX4 ULog flight logs: the ``ulog`` adapter, and the commands that read telemetry on them.

The logs here are synthetic. pyulog ships no ``.ulg`` file in its wheel or its sdist (its
sdist excludes ``test/*.ulg``), so each test writes one with pyulog's own writer
(``ULog.write_ulog``), from topics built in memory with PX4's field names and types; the
adapter then reads them back through pyulog's parser, as it reads a real log. The flights fly
the power model of :mod:`eahrl.energy` with known coefficients, so calibration on them has a
known answer.
"""

from __future__ import annotations

import json
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from test_calibration import TRUE  # the coefficients the synthetic flights fly
from typer.testing import CliRunner

from eahrl.energy import PowerParams, electrical_power
from eahrl.telemetry import PHASES, TelemetryError, detect_format, load, load_ulog

runner = CliRunner()
BOOT_S = 20.0  # the log starts this long after boot, as a real one does

POSITION_FIELDS = [
    ("uint64_t", "timestamp"),
    ("bool", "xy_valid"),
    ("bool", "z_valid"),
    ("bool", "v_xy_valid"),
    ("bool", "v_z_valid"),
    ("float", "x"),
    ("float", "y"),
    ("float", "z"),
    ("float", "vx"),
    ("float", "vy"),
    ("float", "vz"),
]
BATTERY_FIELDS = [
    ("uint64_t", "timestamp"),
    ("float", "voltage_v"),
    ("float", "current_a"),
    ("bool", "connected"),
]
OLD_BATTERY_FIELDS = [
    ("uint64_t", "timestamp"),
    ("float", "voltage_filtered_v"),
    ("float", "current_filtered_a"),
]


def write_ulog(path: Path, topics: list[tuple[str, list[tuple[str, str]], dict]]) -> Path:
    """A ULog file of ``(topic, [(type, field)], {field: values})`` topics, instance 0 each,
    written by pyulog's ``ULog.write_ulog`` (the test skips without pyulog)."""
    ULog = pytest.importorskip("pyulog").ULog

    log = ULog(None)
    for name, fields, _ in topics:
        spec = name + ":" + "".join(f"{kind} {field};" for kind, field in fields)
        log._message_formats[name] = ULog.MessageFormat(spec.encode(), None)
    for msg_id, (name, _, columns) in enumerate(topics):
        added = ULog._MessageAddLogged(
            struct.pack("<BH", 0, msg_id) + name.encode(), None, log._message_formats
        )
        rows = np.zeros(len(columns["timestamp"]), dtype=added.dtype)
        for field, values in columns.items():
            rows[field] = values
        added.buffer = bytearray(rows.tobytes())
        log._data_list.append(ULog.Data(added))
    path.parent.mkdir(parents=True, exist_ok=True)
    log.write_ulog(str(path))
    return path


def micros(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s) * 1e6).astype(np.uint64)


def px4_flight(
    path: Path, cruise_mps: float, payload_kg: float = 0.0, old_fields: bool = False
) -> Path:
    """A PX4 log of a hover at 10 m, then a cruise north-east: position at 10 Hz (NED), battery
    at 5 Hz whose voltage x current is the power model's power (the battery starts 1 s late
    and stops 1 s early, as topics do)."""
    t = np.arange(0.0, 80.0, 0.1)
    v = np.clip((t - 10.0) / 4.0, 0.0, 1.0) * cruise_mps  # hover 10 s, then speed up
    heading = np.radians(30.0)  # from north toward east
    north_v, east_v = v * np.cos(heading), v * np.sin(heading)
    north, east = np.cumsum(north_v) * 0.1, np.cumsum(east_v) * 0.1
    position = {
        "timestamp": micros(BOOT_S + t),
        "x": north,
        "y": east,
        "z": np.full(t.size, -10.0),  # 10 m up is -10 m down
        "vx": north_v,
        "vy": east_v,
        "vz": np.zeros(t.size),
        **{flag: 1 for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid")},
    }
    tb = np.arange(1.0, 79.0, 0.2)
    vb = np.interp(tb, t, v)
    power = np.asarray(
        electrical_power(TRUE, vb, TRUE.airframe_mass_kg + payload_kg, np.gradient(vb, tb)),
        np.float64,
    )
    voltage = np.linspace(16.8, 15.2, tb.size)
    if old_fields:
        battery = {"timestamp": micros(BOOT_S + tb), "voltage_filtered_v": voltage,
                   "current_filtered_a": power / voltage}
        fields = OLD_BATTERY_FIELDS
    else:
        battery = {"timestamp": micros(BOOT_S + tb), "voltage_v": voltage,
                   "current_a": power / voltage, "connected": 1}
        fields = BATTERY_FIELDS
    topics = [("vehicle_local_position", POSITION_FIELDS, position),
              ("battery_status", fields, battery)]
    return write_ulog(path, topics)


def small_log(path: Path, position: dict | None = None, battery: dict | None = None) -> Path:
    """Five position samples 1 s apart and a battery that covers them (unless replaced)."""
    t = BOOT_S + np.arange(5.0)
    pos = {
        "timestamp": micros(t),
        "x": [0.0, 1.0, 2.0, 3.0, 4.0],  # north
        "y": [0.0, 2.0, 4.0, 6.0, 8.0],  # east
        "z": [-5.0, -6.0, -7.0, -8.0, -9.0],  # climbing
        "vx": 1.0,
        "vy": 2.0,
        "vz": -1.0,
        **{flag: 1 for flag in ("xy_valid", "z_valid", "v_xy_valid", "v_z_valid")},
    }
    bat = {"timestamp": micros([t[0], t[-1]]), "voltage_v": [16.0, 15.0],
           "current_a": [20.0, 30.0], "connected": 1}
    pos.update(position or {})
    bat.update(battery or {})
    return write_ulog(
        path,
        [("vehicle_local_position", POSITION_FIELDS, pos), ("battery_status", BATTERY_FIELDS, bat)],
    )


def test_reads_a_px4_log_into_the_schema(tmp_path: Path) -> None:
    path = small_log(tmp_path / "log_7.ulg")
    assert detect_format(path) == "ulog" and detect_format(tmp_path) == "ulog"
    [flight] = load(path, "ulog", "payload=250:g")
    assert flight.flight_id == "log_7" and flight.signal_kind == "power"
    # Seconds since boot, as PX4 stamps them (in µs).
    np.testing.assert_allclose(flight.time, BOOT_S + np.arange(5.0))
    # NED -> east, north, up, relative to the first sample.
    np.testing.assert_allclose(flight.position[1], [2.0, 1.0, 1.0])
    np.testing.assert_allclose(flight.position[-1], [8.0, 4.0, 4.0])
    np.testing.assert_allclose(flight.velocity, np.tile([2.0, 1.0, 1.0], (5, 1)))
    # Power = V x I at each battery message (16 x 20, 15 x 30), linear in between.
    np.testing.assert_allclose(flight.signal, np.linspace(320.0, 450.0, 5))
    np.testing.assert_allclose(flight.payload_kg, 0.25)
    assert set(flight.phase) == {PHASES.index("unknown")} and not flight.has_airflow


def test_only_valid_samples_within_both_topics_are_kept(tmp_path: Path) -> None:
    t = BOOT_S + np.arange(5.0)
    path = small_log(
        tmp_path / "a.ulg",
        position={"xy_valid": [0, 1, 1, 1, 1]},  # the estimator not converged at first
        # The battery starts at the second sample and lacks a current at first (-1).
        battery={"timestamp": micros([t[1], t[2], t[4]]), "voltage_v": [16.0, 16.0, 15.0],
                 "current_a": [-1.0, 20.0, 30.0], "connected": 1},
    )
    [flight] = load_ulog(path)
    np.testing.assert_allclose(flight.time, t[2:])  # overlap with the measured battery only
    np.testing.assert_allclose(flight.position[0], 0.0)  # relative to the first sample kept
    np.testing.assert_allclose(flight.signal, [320.0, 385.0, 450.0])
    np.testing.assert_array_equal(flight.rows.line, [3, 4, 5])  # message numbers, from 1


def test_older_logs_with_filtered_battery_fields(tmp_path: Path) -> None:
    [flight] = load_ulog(px4_flight(tmp_path / "old.ulg", 6.0, old_fields=True))
    [new] = load_ulog(px4_flight(tmp_path / "new.ulg", 6.0))
    np.testing.assert_allclose(flight.signal, new.signal, rtol=1e-5)
    assert 150 < flight.signal.min() < flight.signal.max() < 800


def test_a_folder_is_many_flights(tmp_path: Path) -> None:
    for name in ("b", "a"):
        small_log(tmp_path / "logs" / f"{name}.ulg")
    (tmp_path / "logs" / "notes.txt").write_text("not a log")
    assert [f.flight_id for f in load(tmp_path / "logs", "ulog")] == ["a", "b"]


@pytest.mark.parametrize(
    ("topics", "message"),
    [
        ("no battery", "has no battery_status topic"),
        ("no current", "no sample with a measured voltage and current"),
        ("not a log", "not a readable ULog file"),
        ("too long", "lasts 48.0 h, more than 24 h: are the timestamps in a finer unit .* the "
                     "log itself is inconsistent"),
        ("a jump", r"lasts 48.0 h, more than 24 h: a time gap of 172797 s between rows 4 and 5 "
                   r"\(t = 23 s and 172820 s\): the timestamps jump"),
        ("too fast", "averages 500 m/s along its path"),
    ],
)
def test_bad_logs_are_refused_in_one_line(tmp_path: Path, topics: str, message: str) -> None:
    path = tmp_path / "bad.ulg"
    if topics == "no battery":
        write_ulog(path, [("vehicle_local_position", POSITION_FIELDS,
                           {"timestamp": micros([1.0, 2.0])})])
    elif topics == "no current":
        small_log(path, battery={"current_a": [-1.0, -1.0]})
    elif topics == "not a log":
        path.write_bytes(b"time,x,y\n0,0,0\n")
    elif topics in ("too long", "a jump"):
        seconds = [0.0, 1.0, 2.0, 3.0, 172_800.0] if topics == "a jump" else 43_200.0 * np.arange(5)
        stamps = micros(BOOT_S + np.asarray(seconds))
        small_log(path, position={"timestamp": stamps}, battery={"timestamp": stamps[[0, -1]]})
    else:  # 2 km a second along the north axis, with a plausible velocity logged
        small_log(path, position={"x": 500.0 * np.arange(5.0)})
    with pytest.raises(TelemetryError, match=message) as info:
        load_ulog(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_payload_option(tmp_path: Path) -> None:
    path = small_log(tmp_path / "a.ulg")
    assert load(path, "ulog", "payload=0.4")[0].payload_kg[0] == pytest.approx(0.4)
    for spec, message in (
        ("payload=heavy", "the payload is a mass"),
        ("payload=90:kg", "from 0 to 50 kg"),
        ("x=px", "takes only payload"),
        ("payload=1:lb", "bad unit"),
    ):
        with pytest.raises(TelemetryError, match=message):
            load(path, "ulog", spec)


def test_missing_pyulog_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from eahrl.cli.energy import app

    monkeypatch.setitem(sys.modules, "pyulog", None)  # `import pyulog` now raises ImportError
    path = tmp_path / "a.ulg"
    path.write_bytes(b"ULog")
    with pytest.raises(TelemetryError, match=r'needs pyulog: pip install "eahrl\[ulog\]"'):
        load_ulog(path)
    res = runner.invoke(app, ["calibrate", "--data", str(path), "--out", str(tmp_path / "p.json")])
    assert res.exit_code == 2
    assert res.output.strip().splitlines() == [
        f'error: {path}: reading PX4 ULog files needs pyulog: pip install "eahrl[ulog]"'
    ]


def test_energy_calibrate_on_px4_logs(tmp_path: Path) -> None:
    from eahrl.cli.energy import app

    for i, speed in enumerate((4.0, 7.0, 10.0)):
        px4_flight(tmp_path / "logs" / f"flight_{i}.ulg", speed, payload_kg=0.5)
    out = tmp_path / "p.json"
    # The format is guessed from the .ulg names; the payload is a constant of the logs.
    res = runner.invoke(
        app, ["calibrate", "--data", str(tmp_path / "logs"), "--columns", "payload=500:g",
              "--out", str(out), "--json"],
    )
    assert res.exit_code == 0, res.output
    fitted = PowerParams.load(out)
    assert fitted.kappa_induced == pytest.approx(TRUE.kappa_induced, rel=0.05)
    assert fitted.flat_plate_area_m2 == pytest.approx(TRUE.flat_plate_area_m2, rel=0.1)
    assert json.loads(out.read_text())["uncertainty"]["n_flights"] == 3


def test_battery_fit_on_a_px4_log(tmp_path: Path) -> None:
    from eahrl.battery import load as load_model
    from eahrl.cli.battery import app

    for i, speed in enumerate((5.0, 8.0)):
        px4_flight(tmp_path / "logs" / f"f{i}.ulg", speed)
    out = tmp_path / "m.msgpack"
    res = runner.invoke(
        app,
        ["fit", "--data", str(tmp_path / "logs"), "--format", "ulog", "--out", str(out),
         "--no-cv", "--patience", "0", "--epochs", "1", "--hidden", "8", "--quiet", "--json"],
    )
    assert res.exit_code == 0, res.output
    assert load_model(out).config.signal_kind == "power" and load_model(out).config.unit == "W"
