"""Adapters on good and broken input: one-line errors naming file and row, nothing half-loaded."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from eahrl.telemetry import (
    Flight,
    TelemetryError,
    load,
    load_crazyflie,
    load_csv,
    load_m100,
    load_sim,
    parse_mapping,
    resample,
    write_csv,
)
from eahrl.telemetry.adapters import detect_format

M100_HEADER = (
    "time,wind_speed,position_x,position_y,position_z,twist_linear_x,twist_linear_y,"
    "twist_linear_z,y,payload,flight"
)


def _m100_rows(flight: int, t0: float, n: int, payload: float = 250.0) -> list[str]:
    rows = []
    for i in range(n):
        t = t0 + 0.1 * i
        lon = -79.78 + 1e-5 * i
        lat = 40.45 + 2e-5 * i
        rows.append(f"{t:.2f},3.0,{lon},{lat},20.0,5.0,1.0,0.0,{500 + i},{payload},{flight}")
    return rows


def _set_cell(rows: list[str], i: int, j: int, value: str) -> list[str]:
    cells = rows[i].split(",")
    cells[j] = value
    return rows[:i] + [",".join(cells)] + rows[i + 1 :]


def _write(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


@pytest.fixture
def m100_dir(tmp_path: Path) -> Path:
    _write(
        tmp_path / "telemetry_takeoff.csv",
        M100_HEADER,
        _m100_rows(1, 0.0, 5) + _m100_rows(2, 0.0, 5),
    )
    _write(
        tmp_path / "telemetry_cruise.csv",
        M100_HEADER,
        _m100_rows(1, 1.0, 30) + _m100_rows(2, 1.0, 20),
    )
    _write(tmp_path / "telemetry_landing.csv", M100_HEADER, _m100_rows(1, 5.0, 5))
    return tmp_path


def test_m100_joins_phases_in_time_order(m100_dir: Path) -> None:
    flights = {f.flight_id: f for f in load_m100(m100_dir)}
    assert set(flights) == {"1", "2"}
    f1 = flights["1"]
    assert len(f1) == 40
    assert np.all(np.diff(f1.time) > 0)
    assert list(np.unique(f1.phase)) == [1, 2, 3]
    assert f1.signal_kind == "power" and f1.unit == "W"
    np.testing.assert_allclose(f1.payload_kg, 0.25)
    # 1e-5 deg of longitude at 40.45 N is about 0.847 m east; 2e-5 deg latitude is 2.22 m north.
    np.testing.assert_allclose(f1.position[1, :2], [0.847, 2.224], atol=0.01)
    np.testing.assert_allclose(f1.position[0, :2], 0.0)


def test_m100_real_data_loads() -> None:
    real = Path(__file__).resolve().parents[1] / "data" / "m100"
    flights = load_m100(real)
    assert sorted(f.flight_id for f in flights) == ["268", "269", "271", "272", "273", "276"]
    for f in flights:
        assert 300 < f.signal[f.phase == 2].mean() < 600
        assert np.ptp(f.position[:, 0]) < 2000


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (
            lambda rows: _set_cell(rows, 3, 8, "abc"),
            "row 5: column 'y' has non-numeric value 'abc'",
        ),
        (
            lambda rows: _set_cell(rows, 7, 5, ""),
            "row 9: column 'twist_linear_x' has non-numeric value ''",
        ),
        (lambda rows: rows[:4] + [rows[2]] + rows[5:], "row 6: time"),
        (lambda rows: [r.replace(",250.0,", ",250000.0,") for r in rows], "payload value 250"),
    ],
)
def test_m100_broken_cells(m100_dir: Path, mutate, message: str) -> None:
    path = m100_dir / "telemetry_cruise.csv"
    lines = path.read_text().splitlines()
    _write(path, lines[0], mutate(lines[1:]))
    with pytest.raises(TelemetryError) as err:
        load_m100(m100_dir)
    text = str(err.value)
    assert "\n" not in text
    assert str(path) in text
    assert message in text


def test_m100_missing_column_and_empty_file(m100_dir: Path) -> None:
    path = m100_dir / "telemetry_landing.csv"
    lines = path.read_text().splitlines()
    _write(path, lines[0].replace(",flight", ",flt"), lines[1:])
    with pytest.raises(TelemetryError, match="missing column 'flight'"):
        load_m100(m100_dir)
    path.write_text("")
    with pytest.raises(TelemetryError, match="telemetry_landing.csv: empty file"):
        load_m100(m100_dir)
    path.write_text(lines[0] + "\n")
    with pytest.raises(TelemetryError, match="no data rows"):
        load_m100(m100_dir)


def test_m100_overlapping_phases_rejected(m100_dir: Path) -> None:
    path = m100_dir / "telemetry_landing.csv"
    _write(path, M100_HEADER, _m100_rows(1, 2.0, 5))  # starts inside the cruise phase
    with pytest.raises(TelemetryError, match="overlapping"):
        load_m100(m100_dir)


def test_m100_positions_in_metres_are_a_bad_unit(m100_dir: Path) -> None:
    path = m100_dir / "telemetry_cruise.csv"
    lines = path.read_text().splitlines()
    _write(path, lines[0], [r.replace("-79.78", "-979.78", 1) for r in lines[1:]])
    with pytest.raises(TelemetryError, match="longitude .* is not in degrees"):
        load_m100(m100_dir)


def test_m100_missing_dir(tmp_path: Path) -> None:
    with pytest.raises(TelemetryError, match="no telemetry_takeoff.csv"):
        load_m100(tmp_path)


def _crazyflie(tmp_path: Path, n: int = 300) -> Path:
    flights = tmp_path / "flights"
    flights.mkdir()
    for k in (1, 3):
        rows = [f"{0.001 * i},{0.002 * i},0.5,{4.05 - 1e-4 * i}" for i in range(n)]
        _write(
            flights / f"flight_{k:03d}_real.csv",
            "x_estimate,y_estimate,z_estimate,battery_voltage",
            rows,
        )
        _write(flights / f"flight_{k:03d}_planned.csv", "x,y,z", ["0,0,0"])
    return tmp_path


def test_crazyflie_good_and_bad(tmp_path: Path) -> None:
    root = _crazyflie(tmp_path)
    flights = load_crazyflie(root)
    assert [f.flight_id for f in flights] == ["001", "003"]
    f = flights[0]
    assert f.signal_kind == "voltage" and f.unit == "V"
    np.testing.assert_allclose(np.diff(f.time), 0.01)
    np.testing.assert_allclose(f.velocity[5, :2], [0.1, 0.2], rtol=1e-6)
    r = resample(f, 1.0)
    assert len(r) == 2
    np.testing.assert_allclose(r.signal[0], np.mean(f.signal[:100]), rtol=1e-9)
    # voltage in millivolts does not fit the declared volts
    path = root / "flights" / "flight_003_real.csv"
    lines = path.read_text().splitlines()
    _write(path, lines[0], [lines[1]] + [r.replace(",4.0", ",4000.0") for r in lines[2:]])
    with pytest.raises(TelemetryError, match=r"flight_003_real.csv: row 3: voltage value 4000"):
        load_crazyflie(root)


def test_crazyflie_archive_reads_as_the_folder_and_names_its_member(tmp_path: Path) -> None:
    import tarfile

    (tmp_path / "plain").mkdir()
    root = _crazyflie(tmp_path / "plain")
    packed = tmp_path / "packed"
    packed.mkdir()
    with tarfile.open(packed / "flights.tar.xz", "w:xz") as tar:
        tar.add(root / "flights", arcname="flights")
    assert detect_format(packed) == "crazyflie"
    from_folder, from_archive = load_crazyflie(root), load_crazyflie(packed)
    assert [f.flight_id for f in from_archive] == ["001", "003"]
    for a, b in zip(from_folder, from_archive, strict=True):
        np.testing.assert_array_equal(a.signal, b.signal)
        np.testing.assert_array_equal(a.velocity, b.velocity)
    assert from_archive[0].source.endswith("flights.tar.xz:flights/flight_001_real.csv")
    # A bad cell inside the archive is reported with the archive and the member's name.
    path = root / "flights" / "flight_003_real.csv"
    lines = path.read_text().splitlines()
    _write(path, lines[0], [lines[1], "0,0,0.5,abc"] + lines[3:])
    with tarfile.open(packed / "flights.tar.xz", "w:xz") as tar:
        tar.add(root / "flights", arcname="flights")
    with pytest.raises(TelemetryError, match=r"flights.tar.xz:flights/flight_003_real.csv: row 3"):
        load_crazyflie(packed)
    (packed / "flights.tar.xz").write_bytes(b"not an archive")
    with pytest.raises(TelemetryError, match=r"flights.tar.xz: not a readable tar archive"):
        load_crazyflie(packed)


def test_csv_mapping_units_and_errors(tmp_path: Path) -> None:
    rows = [
        f"{100 * i},{2.0 * i},{1.0 * i},{50 + i},{200 + i},{'A' if i < 10 else 'B'}"
        for i in range(20)
    ]
    path = _write(tmp_path / "log.csv", "t_ms,px,py,pl_g,watts,id", rows)
    mapping = parse_mapping("time=t_ms:ms,x=px,y=py,payload=pl_g:g,power=watts,flight=id")
    flights = load_csv(path, mapping)
    assert [f.flight_id for f in flights] == ["A", "B"]
    a = flights[0]
    np.testing.assert_allclose(a.time[:2], [0.0, 0.1])
    np.testing.assert_allclose(a.payload_kg[0], 0.05)
    np.testing.assert_allclose(a.velocity[3, :2], [20.0, 10.0])
    with pytest.raises(TelemetryError, match="bad unit 'lb' for payload"):
        load_csv(path, parse_mapping("time=t_ms:ms,x=px,y=py,payload=pl_g:lb,power=watts"))
    with pytest.raises(TelemetryError, match="missing column 'nope'"):
        load_csv(path, parse_mapping("time=nope,x=px,y=py,power=watts"))
    with pytest.raises(TelemetryError, match="exactly one battery signal"):
        load_csv(path, parse_mapping("time=t_ms,x=px,y=py"))
    with pytest.raises(TelemetryError, match="unknown field 'speed'"):
        parse_mapping("speed=v")
    # without a flight column, time runs 0..1.9 s then restarts: not increasing
    _write(path, "t_ms,px,py,pl_g,watts,id", rows + rows[:1])
    with pytest.raises(TelemetryError, match=r"log.csv: row 22: time 0 s does not increase"):
        load_csv(path, parse_mapping("time=t_ms:ms,x=px,y=py,power=watts"))
    with pytest.raises(TelemetryError, match="needs --columns"):
        load(path, "csv", None)


def test_schema_csv_round_trip(tmp_path: Path) -> None:
    n = 50
    t = np.arange(n) * 0.5
    f = Flight(
        flight_id="sim-0",
        time=t,
        position=np.stack([3 * t, np.sin(t), np.full(n, 10.0)], 1),
        velocity=np.stack([np.full(n, 3.0), np.cos(t), np.zeros(n)], 1),
        payload_kg=np.where(t < 10, 0.05, 0.025),
        signal=150 + np.cos(t),
        signal_kind="power",
        phase=np.full(n, 2),
    )
    path = tmp_path / "out" / "sim.csv"
    write_csv([f, replace(f.select(np.arange(n) < 20), flight_id="sim-1")], path)
    back = load_sim(path)
    assert [b.flight_id for b in back] == ["sim-0", "sim-1"]
    assert len(back[1]) == 20
    g = back[0]
    np.testing.assert_allclose(g.signal[:n], f.signal, rtol=1e-5)
    np.testing.assert_allclose(g.payload_kg[:n], f.payload_kg, rtol=1e-5)
    assert list(g.phase[:3]) == [2, 2, 2]


def test_flight_rejects_bad_shapes() -> None:
    with pytest.raises(TelemetryError, match="position has shape"):
        Flight(
            "x",
            np.arange(3.0),
            np.zeros((3, 2)),
            np.zeros((3, 3)),
            np.zeros(3),
            np.zeros(3),
            "power",
        )
    with pytest.raises(TelemetryError, match="unknown battery signal"):
        Flight(
            "x",
            np.arange(3.0),
            np.zeros((3, 3)),
            np.zeros((3, 3)),
            np.zeros(3),
            np.zeros(3),
            "amps",
        )
