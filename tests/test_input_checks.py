"""Nothing lost, nothing silently wrong: telemetry within physical bounds (file and row named, one
rule for every adapter), physical and numeric options of `eahrl energy|battery` in range, output
paths checked before the work starts, and a single M100 file recognised as M100.

Every refusal is checked the way a user sees it: exit status 2 and one line `error: ...` naming
the file or option. The work a refusal must come before (calibration, training, simulation) is
replaced by a function that fails the test if it is called, so no test trains anything.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from eahrl.telemetry import (
    PHASES,
    Flight,
    TelemetryError,
    detect_format,
    load,
    load_crazyflie,
    load_csv,
    load_m100,
    load_sim,
    parse_mapping,
    write_csv,
)
from eahrl.telemetry.schema import PLAUSIBLE

DATA = Path(__file__).resolve().parents[1] / "data"  # the real flights that ship
M100_PARAMS = (
    Path(__file__).resolve().parents[1] / "src" / "eahrl" / "data" / "power_params_m100.json"
)

runner = CliRunner()

# ---------------------------------------------------------------------------------------------
# Small inputs
# ---------------------------------------------------------------------------------------------

M100_HEADER = (
    "time,position_x,position_y,position_z,twist_linear_x,twist_linear_y,twist_linear_z,"
    "acceleration_x,acceleration_y,acceleration_z,y,payload,flight"
)
COL = {name: j for j, name in enumerate(M100_HEADER.split(","))}


def m100_rows(flight: int, t0: float, n: int, speed: float = 5.0) -> list[str]:
    """``n`` rows 0.1 s apart of a flight flying east at ``speed`` (M100 layout and units)."""
    rows = []
    for i in range(n):
        lon = -79.78 + speed * 0.1 * i / 84_700.0  # about 84.7 km per degree of longitude here
        rows.append(
            f"{t0 + 0.1 * i:.2f},{lon:.8f},40.45,30.0,{speed},0.0,0.0,0.1,0.0,-9.8,"
            f"{480 + (i % 7)},250,{flight}"
        )
    return rows


def set_cell(rows: list[str], i: int, column: str, value: str) -> list[str]:
    cells = rows[i].split(",")
    cells[COL[column]] = value
    return [*rows[:i], ",".join(cells), *rows[i + 1 :]]


def write(path: Path, header: str, rows: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def m100_dir(root: Path, cruise: list[str] | None = None) -> Path:
    """Two flights: take-off, cruise (lines 2-101 flight 1, 102-201 flight 2), landing."""
    write(root / "telemetry_takeoff.csv", M100_HEADER, m100_rows(1, 0.0, 5) + m100_rows(2, 0.0, 5))
    cruise = cruise if cruise is not None else m100_rows(1, 1.0, 100) + m100_rows(2, 1.0, 100)
    write(root / "telemetry_cruise.csv", M100_HEADER, cruise)
    write(
        root / "telemetry_landing.csv", M100_HEADER, m100_rows(1, 11.0, 5) + m100_rows(2, 11.0, 5)
    )
    return root


def one_line_error(result) -> str:
    """The single `error: ...` line of a refused command (exit status 2)."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    return lines[0]


def power_flight(fid: str, n: int, seed: int) -> Flight:
    """A 1 s power log the battery commands accept (cruise phase)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    speed = np.clip(6 + 3 * np.sin(t / 10 + seed), 0, 20)
    vel = np.stack([speed, np.zeros(n), np.zeros(n)], 1)
    return Flight(
        fid,
        t,
        np.cumsum(vel, 0),
        vel,
        np.full(n, 0.1),
        150 + speed**2 + rng.normal(0, 1, n),
        "power",
        phase=np.full(n, PHASES.index("cruise")),
    )


@pytest.fixture
def no_work(monkeypatch):
    """Replace the long computations with functions that fail the test when called."""
    from eahrl.battery import simulate as sim_mod
    from eahrl.battery import train as tr
    from eahrl.energy import calibration as cal

    def boom(*args, **kwargs):
        raise AssertionError("the work started before the input was refused")

    for module, name in (
        (tr, "train_many"),
        (tr, "grid_search"),
        (tr, "cross_validate"),
        (tr, "fit_final"),
        (cal, "calibrate"),
        (cal, "evaluate"),
        (sim_mod, "simulate_flights"),
    ):
        monkeypatch.setattr(module, name, boom)


def energy(*args: str):
    from eahrl.cli import app

    return runner.invoke(app, ["energy", *args])


def battery(*args: str):
    from eahrl.cli import app

    return runner.invoke(app, ["battery", *args])


# ---------------------------------------------------------------------------------------------
# 1. Telemetry within physical bounds, one rule for every adapter
# ---------------------------------------------------------------------------------------------


def test_m100_velocity_of_1e6_is_refused_with_file_and_row(tmp_path: Path) -> None:
    cruise = set_cell(m100_rows(1, 1.0, 100) + m100_rows(2, 1.0, 100), 7, "twist_linear_x", "1e6")
    root = m100_dir(tmp_path, cruise)
    with pytest.raises(TelemetryError) as err:
        load_m100(root)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"{root / 'telemetry_cruise.csv'}: row 9: speed value 1e+06")
    assert "[0, 150] m/s" in text


@pytest.mark.parametrize(
    ("column", "value", "row", "what"),
    [
        ("twist_linear_z", "-400", 40, "speed value 400"),  # vertical speed counts too
        ("acceleration_z", "-2000", 60, "IMU acceleration value 2000"),
        ("y", "-5000", 80, "power value -5000"),
        ("payload", "90000", 20, "payload value 90"),
    ],
)
def test_m100_other_values_beyond_bounds(tmp_path: Path, column, value, row, what) -> None:
    cruise = set_cell(m100_rows(1, 1.0, 100) + m100_rows(2, 1.0, 100), row - 2, column, value)
    root = m100_dir(tmp_path, cruise)
    with pytest.raises(TelemetryError, match=f"telemetry_cruise.csv: row {row}: {what}"):
        load_m100(root)


def test_m100_acceleration_between_seconds(tmp_path: Path) -> None:
    # 5 m/s for the first second, then 140 m/s (a fast but legal speed): 135 m/s^2.
    rows = m100_rows(1, 1.0, 100)
    rows = rows[:10] + [r.replace(",5.0,0.0,0.0,", ",140.0,0.0,0.0,") for r in rows[10:]]
    root = m100_dir(tmp_path, rows + m100_rows(2, 1.0, 100))
    with pytest.raises(TelemetryError, match=r"telemetry_cruise.csv: row 12: acceleration") as err:
        load_m100(root)
    assert "value 135" in str(err.value) and "100] m/s^2" in str(err.value)


def test_crazyflie_single_file_and_position_jump(tmp_path: Path) -> None:
    rows = [f"{0.001 * i},0.0,0.5,{4.05 - 1e-4 * i}" for i in range(300)]
    header = "x_estimate,y_estimate,z_estimate,battery_voltage"
    path = write(tmp_path / "flights" / "flight_007_real.csv", header, rows)
    assert detect_format(path) == "crazyflie"
    (flight,) = load(path, detect_format(path))
    assert flight.flight_id == "007" and flight.signal_kind == "voltage"
    jumped = [f"{0.001 * i + (10.0 if i >= 50 else 0.0)},0.0,0.5,4.0" for i in range(300)]
    write(path, header, jumped)
    # central differences: the 10 m step shows first at sample 49 (line 51), at 500 m/s
    with pytest.raises(
        TelemetryError,
        match=r"flight_007_real.csv: row 51: speed value 500.1 \(velocity differentiated",
    ):
        load_crazyflie(tmp_path)


def test_csv_vertical_speed_and_acceleration(tmp_path: Path) -> None:
    header = "t,px,py,vx,vy,vz,watts"
    rows = [f"{0.5 * i},{2.0 * i},0,4.0,0,0,{300 + i}" for i in range(40)]
    mapping = parse_mapping("time=t,x=px,y=py,vx=vx,vy=vy,vz=vz,power=watts")
    path = write(tmp_path / "log.csv", header, rows)
    assert len(load_csv(path, mapping)) == 1
    write(path, header, rows[:5] + ["2.5,10,0,4.0,0,1e6,305"] + rows[6:])
    with pytest.raises(TelemetryError, match=r"log.csv: row 7: speed value 1e\+06"):
        load_csv(path, mapping)
    # vx 4 m/s, then 120 m/s from t = 10 s on: 116 m/s^2 between seconds 9 and 10
    fast = [r if i < 20 else r.replace(",4.0,", ",120.0,") for i, r in enumerate(rows)]
    write(path, header, fast)
    with pytest.raises(TelemetryError, match=r"log.csv: row 22: acceleration value 116"):
        load_csv(path, mapping)


def test_simulator_logs_follow_the_same_rule(tmp_path: Path) -> None:
    f = power_flight("sim-0", 30, 0)
    velocity = f.velocity.copy()
    velocity[15:, 0] = 130.0  # within the speed bound, but a jump of >100 m/s in one second
    bad = Flight("sim-1", f.time, f.position, velocity, f.payload_kg, f.signal, "power", f.phase)
    path = tmp_path / "sim.csv"
    write_csv([f, bad], path)
    # sim-0 on lines 2-31, sim-1 on lines 32-61: its sample 15 is line 47
    with pytest.raises(TelemetryError, match=r"sim.csv: row 47: acceleration value 121\.0"):
        load_sim(path)
    write_csv([f], path)
    assert len(load_sim(path)) == 1


def test_the_rule_itself() -> None:
    from eahrl.telemetry.schema import check_physical

    t = np.arange(5.0)
    v = np.zeros((5, 3))
    check_physical("x.csv", t, v, np.full(5, 100.0), "power")
    with pytest.raises(TelemetryError, match=r"x.csv: row 4: voltage value 120"):
        check_physical("x.csv", t, v, np.array([4.0, 4.0, 120.0, 4.0, 4.0]), "voltage")
    with pytest.raises(TelemetryError, match=r"x.csv: row 11: soc value 2"):
        check_physical("x.csv", t, v, np.array([1, 1, 1, 2, 1.0]), "soc", rows=np.arange(8, 13))
    assert PLAUSIBLE["speed"] == (0.0, 150.0) and PLAUSIBLE["acceleration"] == (0.0, 100.0)


def test_every_row_of_the_shipped_data_is_within_bounds() -> None:
    # Both loaders apply the bounds to every row: loading them is the check. The Crazyflie
    # flights are read straight from their archive.
    assert len(load_m100(DATA / "m100")) == 6
    assert len(load_crazyflie(DATA / "crazyflie")) == 110


def test_calibrate_refuses_a_corrupt_m100_log(tmp_path: Path, no_work) -> None:
    cruise = set_cell(m100_rows(1, 1.0, 100) + m100_rows(2, 1.0, 100), 7, "twist_linear_x", "1e6")
    root = m100_dir(tmp_path / "m100", cruise)
    out = tmp_path / "p.json"
    line = one_line_error(energy("calibrate", "--data", str(root), "--out", str(out)))
    assert f"{root / 'telemetry_cruise.csv'}: row 9: speed value 1e+06" in line
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# 2. Physical options of the energy commands
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("command", "option", "value"),
    [
        ("calibrate", "--vehicle-mass", "-1"),
        ("calibrate", "--vehicle-mass", "0"),
        ("calibrate", "--vehicle-mass", "nan"),
        ("calibrate", "--vehicle-mass", "inf"),
        ("calibrate", "--rotor-radius", "0"),
        ("calibrate", "--rotor-radius", "-0.175"),
        ("evaluate", "--vehicle-mass", "-1"),
        ("evaluate", "--rotor-radius", "inf"),
    ],
)
def test_energy_physical_options_are_positive_and_finite(
    tmp_path: Path, sim_logs: Path, no_work, command, option, value
) -> None:
    extra = ["--out", str(tmp_path / "p.json")] if command == "calibrate" else []
    line = one_line_error(
        energy(command, "--data", str(sim_logs), "--format", "sim", *extra, option, value)
    )
    assert line.startswith(f"error: {option} {value}: must be a finite number above 0")


def test_energy_evaluate_with_fixed_params_refuses_a_negative_mass(tmp_path: Path) -> None:
    # No fit at all on this path: today it printed a table computed with -1 kg.
    root = m100_dir(tmp_path / "m100")
    args = ["evaluate", "--data", str(root), "--params", str(M100_PARAMS), "--json"]
    assert energy(*args).exit_code == 0
    line = one_line_error(energy(*args, "--vehicle-mass", "-1"))
    assert line.startswith("error: --vehicle-mass -1:")


def test_coefficient_files_are_checked(tmp_path: Path) -> None:
    from eahrl.energy import PowerParams

    doc = json.loads(M100_PARAMS.read_text())
    doc["coefficients"]["rotor_radius_m"] = -0.175
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"bad.json: power-model coefficient rotor_radius_m"):
        PowerParams.load(bad)
    for key, value in (("efficiency", 1.5), ("airframe_mass_kg", float("nan")), ("n_rotors", 2.5)):
        with pytest.raises(ValueError, match=f"coefficient {key}"):
            PowerParams.from_dict({key: value})
    root = m100_dir(tmp_path / "m100")
    line = one_line_error(energy("evaluate", "--data", str(root), "--params", str(bad)))
    assert "rotor_radius_m: -0.175 is not physical" in line


# ---------------------------------------------------------------------------------------------
# 3. Numeric options of `battery fit | simulate`
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("option", "value", "problem"),
    [
        ("--dt", "0", "above 0"),
        ("--dt", "-1", "above 0"),
        ("--dt", "nan", "above 0"),
        ("--dt", "inf", "above 0"),
        ("--epochs", "0", "at least 1"),
        ("--folds", "1", "at least 2"),
        ("--stride", "0", "at least 1"),
        ("--dropout", "1", "at most 0.95"),
        ("--dropout", "-0.1", "at least 0"),
        ("--learning-rate", "0", "above 0"),
        ("--learning-rate", "nan", "above 0"),
        ("--learning-rate", "5", "at most 1"),
        ("--hidden", "0", "at least 1"),
        ("--seed", "-1", "at least 0"),
    ],
)
def test_battery_fit_numeric_options(
    tmp_path: Path, sim_logs: Path, no_work, option, value, problem
) -> None:
    out = tmp_path / "m.msgpack"
    line = one_line_error(
        battery(
            "fit",
            "--data",
            str(sim_logs),
            "--format",
            "sim",
            "--out",
            str(out),
            "--no-grid",
            option,
            value,
        )
    )
    assert line.startswith(f"error: {option} {value}: must be") and problem in line
    assert not out.exists()


def test_battery_fit_folds_and_stride_that_the_data_cannot_give(
    tmp_path: Path, sim_logs: Path, no_work
) -> None:
    args = ["fit", "--data", str(sim_logs), "--format", "sim", "--out", str(tmp_path / "m.msgpack")]
    line = one_line_error(battery(*args, "--folds", "6"))
    assert line.startswith("error: --folds 6:") and "5 flight(s)" in line
    line = one_line_error(battery(*args, "--stride", "1000"))
    assert line.startswith("error: --stride 1000: keeps no training window")


@pytest.mark.parametrize(
    ("option", "value"),
    [("--missions", "0"), ("--per-file", "0"), ("--seed", str(2**63))],
)
def test_battery_simulate_numeric_options(tmp_path: Path, no_work, option, value) -> None:
    line = one_line_error(battery("simulate", "--out", str(tmp_path / "sim"), option, value))
    assert line.startswith(f"error: {option} {value}: must be a whole number")


def test_resampling_and_windows_refuse_a_zero_step() -> None:
    from eahrl.battery import prepare
    from eahrl.telemetry import resample

    f = power_flight("0", 40, 0)
    with pytest.raises(TelemetryError, match="resampling step 0 s"):
        resample(f, 0.0)
    with pytest.raises(ValueError, match="step dt nan s"):
        prepare([f], dt=float("nan"))


# ---------------------------------------------------------------------------------------------
# 4. Output paths checked before the work starts
# ---------------------------------------------------------------------------------------------


def blocked(tmp_path: Path, name: str) -> Path:
    """A path whose folder is a regular file: unwritable even for root."""
    afile = tmp_path / "afile"
    afile.write_text("in the way\n")
    return afile / name


def a_folder(tmp_path: Path) -> Path:
    d = tmp_path / "adir"
    d.mkdir(exist_ok=True)
    return d


@pytest.mark.parametrize("bad", ["blocked", "folder"])
@pytest.mark.parametrize("option", ["--out", "--report", "--plot", "--cv-plot"])
def test_battery_fit_outputs_checked_before_training(
    tmp_path: Path, sim_logs: Path, no_work, option, bad
) -> None:
    path = blocked(tmp_path, "x.out") if bad == "blocked" else a_folder(tmp_path)
    given = {"--out": str(tmp_path / "ok" / "m.msgpack"), option: str(path)}
    args = [a for kv in given.items() for a in kv]
    line = one_line_error(
        battery(
            "fit",
            "--data",
            str(sim_logs),
            "--format",
            "sim",
            "--no-grid",
            "--epochs",
            "1",
            "--folds",
            "2",
            "--hidden",
            "4",
            *args,
        )
    )
    assert line.startswith(f"error: {option} {path}:")
    assert ("afile is a file" in line) if bad == "blocked" else ("is a folder" in line)


def test_battery_fit_refuses_a_report_that_would_overwrite_the_model(
    tmp_path: Path, sim_logs: Path, no_work
) -> None:
    # the report defaults to OUT with .json: --out m.json would write both to one file
    out = tmp_path / "m.json"
    line = one_line_error(
        battery("fit", "--data", str(sim_logs), "--format", "sim", "--out", str(out), "--no-grid")
    )
    assert line.startswith(f"error: --report {out}: the same file as --out")


def test_battery_fit_refusal_is_quick(tmp_path: Path, sim_logs: Path) -> None:
    # The real training functions: the refusal must come before any of them (seconds, not 10 min)
    import time

    t0 = time.perf_counter()
    res = battery(
        "fit",
        "--data",
        str(sim_logs),
        "--format",
        "sim",
        "--out",
        str(blocked(tmp_path, "m.msgpack")),
    )
    assert time.perf_counter() - t0 < 5.0
    assert one_line_error(res).startswith("error: --out")


@pytest.mark.parametrize("bad", ["blocked", "folder"])
@pytest.mark.parametrize("option", ["--out", "--scaled-out", "--plot"])
def test_energy_calibrate_outputs_checked_before_fitting(
    tmp_path: Path, sim_logs: Path, no_work, option, bad
) -> None:
    path = blocked(tmp_path, "x.json") if bad == "blocked" else a_folder(tmp_path)
    given = {"--out": str(tmp_path / "p.json"), option: str(path)}
    args = [a for kv in given.items() for a in kv]
    line = one_line_error(energy("calibrate", "--data", str(sim_logs), "--format", "sim", *args))
    assert line.startswith(f"error: {option} {path}:")


def test_energy_calibrate_refuses_one_file_for_two_outputs(
    tmp_path: Path, sim_logs: Path, no_work
) -> None:
    p = tmp_path / "p.json"
    line = one_line_error(
        energy(
            "calibrate",
            "--data",
            str(sim_logs),
            "--format",
            "sim",
            "--out",
            str(p),
            "--scaled-out",
            str(p),
        )
    )
    assert line.startswith(f"error: --scaled-out {p}: the same file as --out")


@pytest.mark.parametrize("bad", ["blocked", "folder"])
def test_energy_and_battery_evaluate_plot_checked_first(
    tmp_path: Path, sim_logs: Path, no_work, bad
) -> None:
    path = blocked(tmp_path, "fig.png") if bad == "blocked" else a_folder(tmp_path)
    line = one_line_error(
        energy("evaluate", "--data", str(sim_logs), "--format", "sim", "--plot", str(path))
    )
    assert line.startswith(f"error: --plot {path}:")
    line = one_line_error(
        battery("evaluate", "--data", str(sim_logs), "--format", "sim", "--plot", str(path))
    )
    assert line.startswith(f"error: --plot {path}:")


def test_battery_simulate_out_checked_before_flying(tmp_path: Path, no_work) -> None:
    path = blocked(tmp_path, "sim")
    line = one_line_error(battery("simulate", "--out", str(path), "--missions", "2"))
    assert line.startswith(f"error: --out {path}: cannot create the folder")
    afile = tmp_path / "afile"
    line = one_line_error(battery("simulate", "--out", str(afile), "--missions", "2"))
    assert line.startswith(f"error: --out {afile}: is a file")


def test_check_writable_creates_the_folder_and_leaves_nothing(tmp_path: Path) -> None:
    from eahrl.cli.common import UserError
    from eahrl.cli.paths import check_distinct, check_writable, check_writable_dir

    target = tmp_path / "a" / "b" / "out.json"
    assert check_writable(target, "--out") == target
    assert target.parent.is_dir() and list(target.parent.iterdir()) == []
    assert check_writable_dir(tmp_path / "c" / "d", "--out").is_dir()
    with pytest.raises(UserError, match="is a folder"):
        check_writable(tmp_path / "a", "--out")
    with pytest.raises(UserError, match=r"--plot .*afile is a file, not a folder"):
        check_writable(blocked(tmp_path, "deeper") / "fig.png", "--plot")
    with pytest.raises(UserError, match="the same file as --out"):
        check_distinct({"--out": tmp_path / "x", "--report": tmp_path / "." / "x"})
    check_distinct({"--out": tmp_path / "x", "--report": None, "--plot": tmp_path / "y"})


# ---------------------------------------------------------------------------------------------
# 5. A single M100 file is M100
# ---------------------------------------------------------------------------------------------


def test_single_m100_file_is_detected_and_loaded(tmp_path: Path) -> None:
    root = m100_dir(tmp_path / "m100")
    cruise = root / "telemetry_cruise.csv"
    assert detect_format(cruise) == "m100"
    flights = load(cruise, detect_format(cruise))
    assert sorted(f.flight_id for f in flights) == ["1", "2"]
    assert all(np.all(f.phase == PHASES.index("cruise")) for f in flights)
    # another name: recognised by its columns, phase unknown
    renamed = tmp_path / "flight268.csv"
    renamed.write_text(cruise.read_text())
    assert detect_format(renamed) == "m100"
    assert all(np.all(f.phase == 0) for f in load(renamed, "m100"))
    assert detect_format(root) == "m100"
    write_csv([power_flight("0", 10, 0)], tmp_path / "sim.csv")
    assert detect_format(tmp_path / "sim.csv") == "sim"


def test_cli_reads_a_single_m100_file_without_format(tmp_path: Path) -> None:
    cruise = m100_dir(tmp_path / "m100") / "telemetry_cruise.csv"
    res = energy("evaluate", "--data", str(cruise), "--params", str(M100_PARAMS), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert sorted(r["flight"] for r in doc["flights"]) == ["1", "2"]
    assert all(r["payload_kg"] == pytest.approx(0.25) for r in doc["flights"])
