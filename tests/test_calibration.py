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
