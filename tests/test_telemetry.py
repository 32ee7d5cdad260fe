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


# --- the airflow (an anemometer's speed and angle) --------------------------------------------

AIRFLOW_HEADER = M100_HEADER.replace("time,wind_speed,", "time,wind_speed,wind_angle,")


def _with_angle(rows: list[str], angle: str = "350") -> list[str]:
    """The rows with a wind_angle cell after their wind_speed cell."""
    return [",".join([*r.split(",")[:2], angle, *r.split(",")[2:]]) for r in rows]


def _airflow_dir(root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for name, rows in (("takeoff", _m100_rows(1, 0.0, 5)), ("cruise", _m100_rows(1, 1.0, 30))):
        _write(root / f"telemetry_{name}.csv", AIRFLOW_HEADER, _with_angle(rows))
    return root


def test_m100_airflow_is_carried_when_present(m100_dir: Path, tmp_path: Path) -> None:
    # the fixture has wind_speed but no wind_angle: the airspeed without a direction
    f = load_m100(m100_dir)[0]
    assert f.has_airflow and f.airflow_angle is None and f.airspeed_vector is None
    np.testing.assert_allclose(f.airflow_speed, 3.0)
    g = load_m100(_airflow_dir(tmp_path / "air"))[0]
    np.testing.assert_allclose(g.airflow_angle, 350.0)
    # the air comes from 350 deg: the airspeed vector points there (slightly west of north)
    a = np.radians(350.0)
    np.testing.assert_allclose(g.airspeed_vector[0], [3.0 * np.sin(a), 3.0 * np.cos(a)])
    assert g.select(np.arange(len(g)) < 4).airflow_angle.shape == (4,)
    real = load_m100(Path(__file__).resolve().parents[1] / "data" / "m100")
    assert all(f.airflow_speed is not None and f.airflow_angle is not None for f in real)
    # no airflow columns at all: no airflow
    path = tmp_path / "plain" / "telemetry_cruise.csv"
    path.parent.mkdir()
    _write(path, M100_HEADER.replace("wind_speed,", ""),
           [",".join(r.split(",")[:1] + r.split(",")[2:]) for r in _m100_rows(1, 0.0, 10)])
    assert load_m100(path.parent)[0].airflow_speed is None


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("wind_speed", "75", "row 4: airflow speed (column 'wind_speed') value 75 is outside "
         "[0, 60] m/s"),
        ("wind_speed", "-1", "row 4: airflow speed (column 'wind_speed') value -1 is outside"),
        ("wind_angle", "400", "row 4: airflow angle (column 'wind_angle') value 400 is outside "
         "[-180, 360] deg"),
        ("wind_angle", "x", "row 4: column 'wind_angle' has non-numeric value 'x'"),
    ],
)
def test_m100_airflow_bounds(tmp_path: Path, column: str, value: str, message: str) -> None:
    root = _airflow_dir(tmp_path)
    path = root / "telemetry_cruise.csv"
    lines = path.read_text().splitlines()
    j = lines[0].split(",").index(column)
    _write(path, lines[0], _set_cell(lines[1:], 2, j, value))
    with pytest.raises(TelemetryError) as err:
        load_m100(root)
    text = str(err.value)
    assert "\n" not in text and text.startswith(str(path)) and message in text, text


def test_m100_airflow_must_be_whole(tmp_path: Path) -> None:
    root = _airflow_dir(tmp_path)
    takeoff = root / "telemetry_takeoff.csv"
    lines = takeoff.read_text().splitlines()
    header = lines[0].split(",")
    drop = header.index("wind_angle")
    _write(takeoff, ",".join(header[:drop] + header[drop + 1:]),
           [",".join(c for k, c in enumerate(r.split(",")) if k != drop) for r in lines[1:]])
    with pytest.raises(TelemetryError, match=r"telemetry_takeoff.csv: flight 1 has no "
                       r"'wind_angle' column, which its samples in telemetry_cruise.csv have"):
        load_m100(root)
    speed_col = header.index("wind_speed")
    cruise = root / "telemetry_cruise.csv"
    lines = cruise.read_text().splitlines()
    _write(cruise, ",".join(h for k, h in enumerate(header) if k != speed_col),
           [",".join(c for k, c in enumerate(r.split(",")) if k != speed_col) for r in lines[1:]])
    with pytest.raises(TelemetryError, match=r"column 'wind_angle' \(airflow angle\) needs "
                       r"column 'wind_speed'"):
        load_m100(cruise)


def test_csv_airflow_fields_units_and_errors(tmp_path: Path) -> None:
    rows = [f"{i},{2.0 * i},0,{36.0 + i},{-90 + i},{200 + i}" for i in range(20)]
    path = _write(tmp_path / "log.csv", "t,px,py,air_kmh,air_deg,watts", rows)
    spec = "time=t,x=px,y=py,power=watts,airflow_speed=air_kmh:km/h,airflow_angle=air_deg"
    f = load_csv(path, parse_mapping(spec))[0]
    np.testing.assert_allclose(f.airflow_speed[:2], [10.0, 37.0 / 3.6])
    np.testing.assert_allclose(f.airflow_angle[:2], [-90.0, -89.0])
    with pytest.raises(TelemetryError, match="field 'airflow_angle' needs 'airflow_speed'"):
        load_csv(path, parse_mapping("time=t,x=px,y=py,power=watts,airflow_angle=air_deg"))
    with pytest.raises(TelemetryError, match="takes no unit"):
        load_csv(path, parse_mapping(spec.replace("air_deg", "air_deg:rad")))
    # 36 km/h declared as m/s: 36-55 m/s passes, and 75 m/s does not
    _write(path, "t,px,py,air_kmh,air_deg,watts", _set_cell(rows, 5, 3, "75"))
    with pytest.raises(TelemetryError, match=r"log.csv: row 7: airflow speed \(column "
                       r"'air_kmh'\) value 75 is outside \[0, 60\] m/s"):
        load_csv(path, parse_mapping(spec.replace(":km/h", "")))


def _airflow_flight(speed: np.ndarray, angle: np.ndarray | None, dt: float = 0.1) -> Flight:
    n = len(speed)
    t = dt * np.arange(n)
    return Flight("a", t, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.full(n, 300.0),
                  "power", airflow_speed=speed, airflow_angle=angle)


def test_resample_averages_the_airflow_as_a_vector() -> None:
    n = 40  # 4 s of 0.1 s rows
    angle = np.where(np.arange(n) % 2 == 0, 350.0, 10.0)
    r = resample(_airflow_flight(np.full(n, 5.0), angle), 1.0)
    # 350 and 10 degrees average to 0 (north), not 180; the magnitude is the vector mean's
    np.testing.assert_allclose(np.minimum(r.airflow_angle, 360 - r.airflow_angle), 0, atol=1e-9)
    np.testing.assert_allclose(r.airflow_speed, 5.0 * np.cos(np.radians(10.0)), rtol=1e-12)
    # opposite halves of a bin: 4 m/s east, then 2 m/s west -> 1 m/s east
    speed = np.where(np.arange(n) % 10 < 5, 4.0, 2.0)
    angle = np.where(np.arange(n) % 10 < 5, 90.0, -90.0)
    r = resample(_airflow_flight(speed, angle), 1.0)
    np.testing.assert_allclose(r.airflow_speed, 1.0, rtol=1e-9)
    np.testing.assert_allclose(r.airflow_angle, 90.0, rtol=1e-9)
    assert np.all((r.airflow_angle >= 0) & (r.airflow_angle < 360))
    # a speed without an angle is averaged as a number
    r = resample(_airflow_flight(speed, None), 1.0)
    np.testing.assert_allclose(r.airflow_speed, 3.0)
    assert r.airflow_angle is None
    # no airflow: none after resampling either
    plain = replace(_airflow_flight(speed, None), airflow_speed=None)
    assert resample(plain, 1.0).airflow_speed is None


def test_airflow_round_trips_the_schema_csv_and_is_checked(tmp_path: Path) -> None:
    n = 30
    f = _airflow_flight(np.linspace(1, 8, n), np.linspace(0, 359, n))
    path = tmp_path / "sim.csv"
    write_csv([f, replace(f, flight_id="b")], path)
    back = load_sim(path)[1]
    np.testing.assert_allclose(back.airflow_speed, f.airflow_speed, rtol=1e-5)
    np.testing.assert_allclose(back.airflow_angle, f.airflow_angle, rtol=1e-5)
    plain = replace(f, flight_id="c", airflow_speed=None, airflow_angle=None)
    with pytest.raises(TelemetryError, match="some flights have airflow_speed and some do not"):
        write_csv([f, plain], path)
    write_csv([plain], path)
    assert load_sim(path)[0].airflow_speed is None
    with pytest.raises(TelemetryError, match="airflow angle without an airflow speed"):
        replace(f, airflow_speed=None)
    with pytest.raises(TelemetryError, match=r"airflow_speed has shape \(3,\), expected \(30,\)"):
        replace(f, airflow_speed=np.ones(3))
    with pytest.raises(TelemetryError, match="airflow_angle has non-finite values"):
        replace(f, airflow_angle=np.full(n, np.nan))


@pytest.mark.parametrize(("unit", "scale"), [("us", 1e6), ("µs", 1e6), ("μs", 1e6), ("ns", 1e9)])
def test_csv_time_in_microseconds_and_nanoseconds(tmp_path: Path, unit: str, scale: float) -> None:
    # Timestamps since the epoch, as loggers write them: large, and still exact enough.
    rows = [f"{(1.7e9 + 0.1 * i) * scale:.0f},{2.0 * i},0,{300 + i}" for i in range(30)]
    path = _write(tmp_path / "log.csv", "stamp,px,py,watts", rows)
    [flight] = load_csv(path, parse_mapping(f"time=stamp:{unit},x=px,y=py,power=watts"))
    np.testing.assert_allclose(np.diff(flight.time), 0.1, rtol=1e-5)
    np.testing.assert_allclose(flight.velocity[5, 0], 20.0, rtol=1e-5)


def test_csv_power_is_voltage_times_current(tmp_path: Path) -> None:
    rows = [f"{i},{2.0 * i},0,{16.0 - 0.01 * i},{20000 + 100 * i}" for i in range(30)]
    path = _write(tmp_path / "log.csv", "t,px,py,volts,milliamps", rows)
    [flight] = load_csv(path, parse_mapping("time=t,x=px,y=py,voltage=volts,current=milliamps:mA"))
    assert flight.signal_kind == "power"
    i = np.arange(30)
    np.testing.assert_allclose(flight.signal, (16.0 - 0.01 * i) * (20.0 + 0.1 * i))
    with pytest.raises(TelemetryError, match="'current' needs 'voltage'"):
        load_csv(path, parse_mapping("time=t,x=px,y=py,current=milliamps:mA"))
    with pytest.raises(TelemetryError, match="give power, or voltage and current"):
        load_csv(path, parse_mapping("time=t,x=px,y=py,power=volts,voltage=volts,current=volts"))
    # Current in mA declared as A makes a power a thousand times too large: refused.
    with pytest.raises(TelemetryError, match=r"row 2: power value 320000 is outside"):
        load_csv(path, parse_mapping("time=t,x=px,y=py,voltage=volts,current=milliamps"))


@pytest.mark.parametrize(
    ("mapping", "message"),
    [
        # milliseconds declared as seconds: 20 rows over 95 000 s
        ("time=t_ms:s,x=px,y=py,vx=vx,vy=vy,power=watts",
         r"log.csv: flight log lasts 26\.4 h, more than 24 h: are the timestamps in a finer "
         r"unit \(ms, µs or ns\) than the one given\? Set the units in the column mapping, e\.g\. "
         r"time=t_ms:ms, x=px:cm$"),
        # centimetres declared as metres with a measured velocity: only the path shows it
        ("time=t_ms:ms,x=px,y=py,vx=vx,vy=vy,power=watts",
         r"log.csv: flight log averages 200 m/s along its path \(1\.9e\+04 m in 95 s\), more than "
         r"100 m/s: is the position in a finer unit \(cm, mm\)"),
    ],
)
def test_flights_too_long_or_too_fast_name_the_unit(
    tmp_path: Path, mapping: str, message: str
) -> None:
    rows = [f"{5000 * i},{1000.0 * i},0,5.0,0,300" for i in range(20)]
    path = _write(tmp_path / "log.csv", "t_ms,px,py,vx,vy,watts", rows)
    with pytest.raises(TelemetryError, match=message):
        load_csv(path, parse_mapping(mapping))


def test_shipped_m100_flights_are_far_inside_the_extent_bounds() -> None:
    # (The Crazyflie flights load through the same check in test_input_checks.py.)
    from eahrl.telemetry.schema import MAX_FLIGHT_DURATION_S, MAX_MEAN_SPEED_MPS

    for f in load_m100(Path(__file__).resolve().parents[1] / "data" / "m100"):
        duration = f.time[-1] - f.time[0]
        path = np.sum(np.linalg.norm(np.diff(f.position, axis=0), axis=1))
        assert duration < MAX_FLIGHT_DURATION_S / 100
        assert path / duration < MAX_MEAN_SPEED_MPS / 10
