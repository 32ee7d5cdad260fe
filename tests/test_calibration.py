"""Calibration recovers known coefficients from data generated with them; scaling rule; CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from eahrl.energy import PowerParams, electrical_power
from eahrl.energy import calibration as cal
from eahrl.telemetry import PHASES, Flight

TRUE = PowerParams(
    airframe_mass_kg=3.71,
    rotor_radius_m=0.175,
    kappa_induced=1.05,
    c_profile=0.30,
    flat_plate_area_m2=0.10,
    avionics_w=12.0,
)


def synthetic_flight(
    fid: str, cruise_speed: float, payload: float, noise: float, seed: int
) -> Flight:
    """Take-off with a hover, straight cruise at constant speed, landing and motors off."""
    rng = np.random.default_rng(seed)
    dt = 1.0  # one sample per 1 s calibration bin, so the bins see exactly these inputs
    segs = [  # (phase, duration s, speed m/s, altitude m)
        ("takeoff", 20.0, 0.0, 10.0),
        ("cruise", 120.0, cruise_speed, 10.0),
        ("landing", 10.0, 0.0, 5.0),
        ("landing", 30.0, 0.0, 0.0),  # on the ground, motors stopped
    ]
    t0, x0, rows = 0.0, 0.0, []
    for name, dur, v, z in segs:
        for t in np.arange(0, dur, dt):
            rows.append((t0 + t, x0 + v * t, z, v, PHASES.index(name), z == 0.0))
        t0 += dur
        x0 += v * dur
    time, x, z, v, phase, ground = (np.array(c) for c in zip(*rows, strict=True))
    mass = TRUE.airframe_mass_kg + payload
    accel = np.gradient(v, time)  # the calibration's own definition of acceleration
    power = np.asarray(electrical_power(TRUE, v, mass, accel), np.float64)
    power = np.where(ground, TRUE.avionics_w, power) + noise * rng.standard_normal(len(time))
    n = len(time)
    return Flight(
        flight_id=fid,
        time=time,
        position=np.stack([x, np.zeros(n), z], 1),
        velocity=np.stack([v, np.zeros(n), np.zeros(n)], 1),
        payload_kg=np.full(n, payload),
        signal=power,
        signal_kind="power",
        phase=phase,
    )


def flights(noise: float = 0.0) -> list[Flight]:
    cases = [(2.0, 0.0), (5.0, 0.25), (8.0, 0.5), (11.0, 0.0), (14.0, 0.25), (4.0, 0.5)]
    return [synthetic_flight(str(i), v, p, noise, i) for i, (v, p) in enumerate(cases)]


def test_recovers_known_coefficients() -> None:
    result = cal.calibrate(flights(noise=5.0))
    c = result["coefficients"]
    assert c["kappa_induced"] == pytest.approx(TRUE.kappa_induced, rel=0.03)
    assert c["c_profile"] == pytest.approx(TRUE.c_profile, rel=0.08)
    assert c["flat_plate_area_m2"] == pytest.approx(TRUE.flat_plate_area_m2, rel=0.03)
    assert c["avionics_w"] == pytest.approx(TRUE.avionics_w, abs=1.0)
    unc = result["uncertainty"]
    assert unc["n_flights"] == 6
    assert unc["fit_rmse_w"] == pytest.approx(5.0, rel=0.2)
    assert all(v >= 0 for v in unc["jackknife_std"].values())


def test_evaluate_leave_one_out_is_accurate_on_model_data() -> None:
    result = cal.evaluate(flights(noise=5.0))
    assert result["mode"] == "leave-one-flight-out"
    assert len(result["flights"]) == 6
    assert result["mean_abs_rel_error"] < 0.01
    fixed = cal.evaluate(flights(), params=TRUE.replace(avionics_w=12.0))
    assert fixed["mean_abs_rel_error"] < 1e-3


def test_scaling_rule() -> None:
    same = cal.scale_to_airframe(TRUE, TRUE.airframe_mass_kg, TRUE.rotor_radius_m)
    for key in ("kappa_induced", "c_profile", "flat_plate_area_m2", "avionics_w", "efficiency"):
        assert getattr(same, key) == pytest.approx(getattr(TRUE, key))
    sim = cal.scale_to_airframe(TRUE)
    assert sim.airframe_mass_kg == pytest.approx(1.2726)
    assert sim.rotor_radius_m == pytest.approx(0.127)
    assert sim.c_profile == pytest.approx(TRUE.c_profile * 0.175 / 0.127)
    assert sim.flat_plate_area_m2 == pytest.approx(TRUE.flat_plate_area_m2 * (0.127 / 0.175) ** 2)
    assert sim.avionics_w == pytest.approx(12.0 * 1.2726 / 3.71)

    # Profile-to-induced power ratio in hover is kept (the figure of merit of the rotor).
    def hover_ratio(p: PowerParams, m: float) -> float:
        t = m * 9.81
        induced = p.kappa_induced * t**1.5 / np.sqrt(2 * p.air_density * float(p.disk_area_m2))
        return p.c_profile * t**1.5 / induced

    real_m = 3.71
    sim_m = real_m * (0.127 / 0.175) ** 2  # same disk loading
    assert hover_ratio(sim, sim_m) == pytest.approx(hover_ratio(TRUE, real_m), rel=1e-6)


def test_shipped_default_loads_and_is_sane() -> None:
    path = Path(cal.__file__).resolve().parents[1] / "data" / "power_params.json"
    doc = json.loads(path.read_text())
    assert "command" in doc and "uncertainty" in doc
    p = PowerParams.load(path)
    assert p.airframe_mass_kg == pytest.approx(1.2726)
    hover = float(electrical_power(p, 0.0, p.airframe_mass_kg))
    cruise = float(electrical_power(p, 10.0, p.airframe_mass_kg))
    assert 60 < hover < 400 and cruise < hover * 1.1


def test_cli_calibrate_and_evaluate(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from eahrl.cli.energy import app
    from eahrl.telemetry import write_csv

    write_csv(flights(noise=2.0), tmp_path / "logs" / "flights.csv")
    runner = CliRunner()
    out = tmp_path / "p.json"
    scaled = tmp_path / "scaled.json"
    res = runner.invoke(
        app,
        [
            "calibrate",
            "--data",
            str(tmp_path / "logs"),
            "--format",
            "sim",
            "--out",
            str(out),
            "--scaled-out",
            str(scaled),
            "--plot",
            str(tmp_path / "fig.png"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert PowerParams.load(out).kappa_induced == pytest.approx(1.05, rel=0.03)
    assert PowerParams.load(scaled).rotor_radius_m == pytest.approx(0.127)
    assert (tmp_path / "fig.png").stat().st_size > 1000
    res = runner.invoke(
        app, ["evaluate", "--data", str(tmp_path / "logs"), "--format", "sim", "--json"]
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["mean_abs_rel_error"] < 0.01 and len(doc["flights"]) == 6
    res = runner.invoke(app, ["evaluate", "--data", str(tmp_path / "missing"), "--format", "m100"])
    assert res.exit_code == 2
    assert "not a directory" in res.output


# --- airspeed: the fit on the measured airflow ------------------------------------------------

WIND = np.array([-4.0, 1.0])  # east, north (m/s): a wind from east-north-east, 4.1 m/s


def windy_flight(
    fid: str, heading_deg: float, ground_speed: float, payload: float, noise: float, seed: int
) -> Flight:
    """Take-off hover, one straight cruise leg on a compass heading, landing, motors off, in
    the constant wind WIND; the power is the model's at the airspeed (the calibration's own
    inputs: acceleration from the ground speed), and the airflow is what an anemometer reads:
    the airspeed and the compass direction the relative air comes from."""
    rng = np.random.default_rng(seed)
    h = np.radians(heading_deg)
    unit = np.array([np.sin(h), np.cos(h)])
    segs = [("takeoff", 20, 0.0, 10.0), ("cruise", 100, ground_speed, 10.0),
            ("landing", 10, 0.0, 5.0), ("landing", 20, 0.0, 0.0)]
    t0, pos, rows = 0.0, np.zeros(2), []
    for name, dur, v, z in segs:
        for t in np.arange(0.0, dur):
            rows.append((t0 + t, *(pos + unit * v * t), z, *(unit * v), PHASES.index(name)))
        t0, pos = t0 + dur, pos + unit * v * dur
    time, x, y, z, ve, vn, phase = (np.array(c) for c in zip(*rows, strict=True))
    n = len(time)
    air = np.stack([ve, vn], 1) - WIND  # airspeed vector
    airspeed = np.hypot(air[:, 0], air[:, 1])
    mass = TRUE.airframe_mass_kg + payload
    # the calibration's own inputs: acceleration of the ground speed, the ground track's turn
    # rate (nonzero where the leg starts from a standstill) carried over to the airspeed
    ground = np.hypot(ve, vn)
    accel = np.gradient(ground, time)
    turn = np.where(ground > 1.0, np.gradient(np.unwrap(np.arctan2(vn, ve)), time), 0.0)
    turn = turn * ground / np.maximum(airspeed, 0.5)
    power = np.asarray(electrical_power(TRUE, airspeed, mass, accel, turn), np.float64)
    power = np.where(z == 0.0, TRUE.avionics_w, power) + noise * rng.standard_normal(n)
    return Flight(
        flight_id=fid,
        time=time,
        position=np.stack([x, y, z], 1),
        velocity=np.stack([ve, vn, np.zeros(n)], 1),
        payload_kg=np.full(n, payload),
        signal=power,
        signal_kind="power",
        phase=phase,
        airflow_speed=airspeed,
        airflow_angle=np.degrees(np.arctan2(air[:, 0], air[:, 1])) % 360.0,
    )


def windy_flights(noise: float = 3.0) -> list[Flight]:
    cases = [(90, 6.0, 0.0), (270, 6.0, 0.25), (0, 9.0, 0.5), (180, 3.0, 0.0),
             (45, 12.0, 0.25), (225, 8.0, 0.5)]
    return [windy_flight(str(i), *case, noise, i) for i, case in enumerate(cases)]


def test_airspeed_fit_recovers_the_coefficients_that_ground_speed_misses() -> None:
    fl = windy_flights()
    air = cal.calibrate(fl, speed="air")
    ground = cal.calibrate(fl, speed="ground")
    assert cal.resolve_speed(fl, "auto") == "air"  # every flight has the airflow
    assert (air["speed_source"], ground["speed_source"]) == ("airspeed", "ground speed")
    c = air["coefficients"]
    assert c["kappa_induced"] == pytest.approx(TRUE.kappa_induced, rel=0.03)
    assert c["c_profile"] == pytest.approx(TRUE.c_profile, rel=0.08)
    assert c["flat_plate_area_m2"] == pytest.approx(TRUE.flat_plate_area_m2, rel=0.03)
    assert air["uncertainty"]["fit_rmse_w"] == pytest.approx(3.0, rel=0.2)
    assert ground["uncertainty"]["fit_rmse_w"] > 3 * air["uncertainty"]["fit_rmse_w"]

    def error(fitted: dict) -> float:
        return max(
            abs(fitted["coefficients"][k] / getattr(TRUE, k) - 1) for k in cal.FREE
        )

    assert error(ground) > 3 * error(air)
    both = cal.compare(fl)
    s = both["summary"]
    assert s["airspeed"]["cruise_power_rmse_w"] < 0.5 * s["ground speed"]["cruise_power_rmse_w"]
    assert s["airspeed"]["mean_abs_rel_error"] < s["ground speed"]["mean_abs_rel_error"]
    row = both["flights"][0]
    assert set(row["power_rmse_w"]) == set(row["energy_rel_error"]) == {"airspeed", "ground speed"}
    assert row["mean_airspeed_mps"] == pytest.approx(np.hypot(6.0 + 4.0, 1.0), rel=1e-6)


def test_airspeed_needs_the_airflow_in_every_flight() -> None:
    fl = windy_flights()[:2] + flights()[:1]
    assert cal.resolve_speed(fl, "auto") == "ground"
    with pytest.raises(ValueError, match=r"^the airspeed needs the airflow in every flight; "
                       r"flight\(s\) 0 have none"):
        cal.calibrate(fl, speed="air")
    with pytest.raises(ValueError, match="speed 'wind': expected one of auto, air, ground"):
        cal.resolve_speed(fl, "wind")


def test_turn_thrust_is_kept_on_the_ground_track_with_airspeed() -> None:
    f = windy_flights()[0]
    # a gentle turn in the cruise: the heading changes 0.05 rad/s
    k = np.arange(len(f))
    cruise = f.phase == PHASES.index("cruise")
    heading = np.where(cruise, 0.05 * (k - k[cruise][0]), 0.0)
    speed = np.hypot(f.velocity[:, 0], f.velocity[:, 1])
    vel = np.stack([speed * np.cos(heading), speed * np.sin(heading), np.zeros(len(f))], 1)
    turning = Flight(f.flight_id, f.time, f.position, vel, f.payload_kg, f.signal, "power",
                     f.phase, airflow_speed=f.airflow_speed, airflow_angle=f.airflow_angle)
    g = cal.flight_bins(turning, 3.71, speed="ground")
    a = cal.flight_bins(turning, 3.71, speed="air")
    mid = np.nonzero(g.cruise)[0][10:-10]
    np.testing.assert_allclose(
        a.speed[mid] * a.turn_rate[mid], g.speed[mid] * g.turn_rate[mid], rtol=1e-9
    )
    np.testing.assert_allclose(g.speed[mid] * g.turn_rate[mid], 6.0 * 0.05, rtol=1e-6)
    np.testing.assert_array_equal(a.accel, g.accel)
    np.testing.assert_array_equal(a.ground_speed, g.speed)


def test_wind_report_recovers_the_wind() -> None:
    from eahrl.telemetry.airflow import wind_report

    report = wind_report(windy_flights(noise=0.0))
    for row in report["flights"]:
        cruise, hover = row["cruise"], row["hover"]
        assert cruise["mean_vector_speed_mps"] == pytest.approx(np.hypot(*WIND), rel=0.02)
        # the wind blows towards west-north-west: it comes from east-south-east (104 deg)
        assert cruise["from_deg"] == pytest.approx(104.04, abs=1.0)
        assert cruise["p95_speed_mps"] == pytest.approx(np.hypot(*WIND), rel=0.2)
        assert hover["mean_speed_mps"] == pytest.approx(np.hypot(*WIND), rel=1e-6)
        assert hover["from_deg"] == pytest.approx(104.04, abs=0.01)
    plain = wind_report(flights()[:1])["flights"][0]
    assert plain["cruise"] is None and plain["note"] == "no airflow"


def test_shipped_files_record_their_speed_and_keep_their_coefficients() -> None:
    data = Path(cal.__file__).resolve().parents[1] / "data"
    for name, source in (
        ("power_params.json", "ground speed"),
        ("power_params_m100.json", "ground speed"),
        ("power_params_airspeed.json", "airspeed"),
        ("power_params_m100_airspeed.json", "airspeed"),
    ):
        doc = json.loads((data / name).read_text())
        assert doc["speed_source"] == source, name
        assert f"--speed {'ground' if source == 'ground speed' else 'air'}" in doc["command"]
        assert PowerParams.load(data / name) == PowerParams.from_dict(doc["coefficients"])
    # the simulator's coefficients, as fitted on the ground speed (these values must not move)
    p = PowerParams.load(data / "power_params.json")
    assert (p.kappa_induced, p.c_profile, p.flat_plate_area_m2, p.avionics_w) == (
        1.0995806575722107, 0.5183927517985718, 0.061934247964832385, 0.0
    )


def test_cli_speed_option_records_and_compares(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from eahrl.cli.energy import app
    from eahrl.telemetry import write_csv

    logs = tmp_path / "logs"
    write_csv(windy_flights(), logs / "flights.csv")
    runner = CliRunner()
    base = ["--data", str(logs), "--format", "sim"]
    for speed, source in (("air", "airspeed"), ("ground", "ground speed")):
        out, scaled = tmp_path / f"{speed}.json", tmp_path / f"{speed}_scaled.json"
        res = runner.invoke(app, ["calibrate", *base, "--speed", speed, "--out", str(out),
                                  "--scaled-out", str(scaled), "--json"])
        assert res.exit_code == 0, res.output
        assert json.loads(out.read_text())["speed_source"] == source
        assert json.loads(scaled.read_text())["speed_source"] == source
    assert PowerParams.load(tmp_path / "air.json").kappa_induced == pytest.approx(1.05, rel=0.03)
    # evaluate: both fits side by side, each held out flight by flight
    report = tmp_path / "evaluate.json"
    res = runner.invoke(app, ["evaluate", *base, "--json", "--out", str(report)])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc == json.loads(report.read_text())
    assert doc["mode"] == "leave-one-flight-out, both fits"
    assert set(doc["fits"]) == set(doc["summary"]) == {"airspeed", "ground speed"}
    s = doc["summary"]
    assert s["airspeed"]["cruise_power_rmse_w"] < s["ground speed"]["cruise_power_rmse_w"]
    assert len(doc["flights"]) == 6 and "energy_rel_error" in doc["flights"][0]
    # a file fitted on the airspeed is given the airspeed
    res = runner.invoke(app, ["evaluate", *base, "--params", str(tmp_path / "air.json"),
                              "--json"])
    assert res.exit_code == 0, res.output
    fixed = json.loads(res.output)
    assert fixed["speed_source"] == "airspeed" and fixed["mean_abs_rel_error"] < 0.01
    res = runner.invoke(app, ["evaluate", *base, "--speed", "ground", "--json"])
    assert json.loads(res.output)["speed_source"] == "ground speed"
    res = runner.invoke(app, ["wind", *base, "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["flights"][0]["cruise"]["from_deg"] == pytest.approx(104, abs=1)
    # one-line errors: an unknown choice; an airspeed fit of flights without the airflow
    res = runner.invoke(app, ["evaluate", *base, "--speed", "wind"])
    assert res.exit_code == 2 and "--speed 'wind': must be one of auto, air, ground" in res.output
    write_csv(flights(), tmp_path / "still" / "flights.csv")
    res = runner.invoke(app, ["calibrate", "--data", str(tmp_path / "still"), "--format", "sim",
                              "--speed", "air", "--out", str(tmp_path / "x.json")])
    assert res.exit_code == 2
    assert res.output.strip().startswith("error: the airspeed needs the airflow")
    assert len(res.output.strip().splitlines()) == 1
    for args in (["evaluate", "--params", str(tmp_path / "air.json")], ["wind"]):
        res = runner.invoke(app, [*args, "--data", str(tmp_path / "still"), "--format", "sim"])
        assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output
    assert "no flight has the airflow" in res.output
