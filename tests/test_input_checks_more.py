"""Nothing lost, nothing silently wrong, the remaining cases: output folders and
figure names checked before the work, a one-row position log, bounded benchmark counts and
seeds, `battery simulate` leaving no empty folder, options the grid would ignore, an unknown
agent, one-line parser errors, orbax's log lines about a damaged checkpoint, and a
reproduction pointed at a training run.

Each refusal is checked as a user sees it: exit status 2 and one line `error: ...` naming the
option or file. The work a refusal must come before is replaced by a function that fails the
test when called, so nothing here trains beyond a few hundred steps.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY_TRAIN
from typer.testing import CliRunner

from eahrl.cli import app
from eahrl.telemetry import TelemetryError, load_csv

runner = CliRunner()


def cli(*args: str):
    return runner.invoke(app, list(args))


def one_line_error(result) -> str:
    """The single line of a refused command (exit status 2), which starts with `error: `."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1, result.output
    assert lines[0].startswith("error: "), result.output
    return lines[0]


def boom(*args, **kwargs):
    raise AssertionError("the work started before the input was refused")


def a_file(tmp_path: Path) -> Path:
    path = tmp_path / "afile"
    path.write_text("in the way\n")
    return path


@pytest.fixture
def no_work(monkeypatch):
    """The long computations of every command here fail the test when called."""
    from eahrl.battery import simulate as sim_mod
    from eahrl.battery import train as tr
    from eahrl.bench import env as env_bench
    from eahrl.bench import sac as sac_bench
    from eahrl.energy import calibration as cal
    from eahrl.viz import flight

    for module, name in ((tr, "grid_search"), (tr, "cross_validate"), (tr, "fit_final"),
                         (cal, "calibrate"), (cal, "evaluate"), (sim_mod, "simulate_flights"),
                         (env_bench, "run_env_benchmark"), (sac_bench, "run_sac_benchmark"),
                         (flight, "fly_and_draw")):
        monkeypatch.setattr(module, name, boom)


# --- 1. demo --out, 2. export-agent --agents-dir ---------------------------------------------


def test_demo_refuses_a_file_as_out_before_flying(tmp_path: Path, no_work) -> None:
    afile = a_file(tmp_path)
    line = one_line_error(cli("demo", "--out", str(afile)))
    assert line == f"error: --out {afile}: is a file; give a folder"
    line = one_line_error(cli("demo", "--out", str(afile / "demo")))
    assert line == (f"error: --out {afile / 'demo'}: cannot create the folder {afile / 'demo'} "
                    f"({afile} is a file, not a folder)")


def test_export_agent_refuses_a_file_as_agents_dir_before_reading_the_run(
        tmp_path: Path, monkeypatch) -> None:
    afile = a_file(tmp_path)
    missing_run = tmp_path / "no_run"  # read after the check: its error would come second
    line = one_line_error(cli("export-agent", "--checkpoint", str(missing_run), "--name", "x",
                              "--agents-dir", str(afile)))
    assert line == f"error: --agents-dir {afile}: is a file; give a folder"
    monkeypatch.setenv("EAHRL_AGENTS_DIR", str(afile))
    line = one_line_error(cli("export-agent", "--checkpoint", str(missing_run), "--name", "x"))
    assert line == f"error: $EAHRL_AGENTS_DIR {afile}: is a file; give a folder"


# --- 3. figure names -------------------------------------------------------------------------


@pytest.mark.parametrize("command", [
    ["energy", "calibrate", "--out", "{tmp}/p.json", "--plot", "{tmp}/fig.txt"],
    ["energy", "evaluate", "--plot", "{tmp}/fig.txt"],
    ["battery", "fit", "--out", "{tmp}/m.msgpack", "--plot", "{tmp}/fig.txt"],
    ["battery", "fit", "--out", "{tmp}/m.msgpack", "--cv-plot", "{tmp}/fig.txt"],
    ["battery", "evaluate", "--plot", "{tmp}/fig.txt"],
    ["render", "--out", "{tmp}/fig.txt"],
])
def test_every_figure_path_needs_a_format_matplotlib_saves(
        tmp_path: Path, sim_logs: Path, no_work, command) -> None:
    args = [a.format(tmp=tmp_path) for a in command]
    if args[0] != "render":
        args += ["--data", str(sim_logs), "--format", "sim"]
    option = command[command.index("{tmp}/fig.txt") - 1]
    line = one_line_error(cli(*args))
    assert line.startswith(f"error: {option} {tmp_path / 'fig.txt'}: cannot save a figure as "
                           ".txt; give one of .png, .pdf, .svg")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs"]  # nothing written


def test_check_figure_takes_matplotlib_formats_in_any_case(tmp_path: Path) -> None:
    from eahrl.cli.common import UserError
    from eahrl.cli.paths import check_figure

    for name in ("a.png", "a.PDF", "a.svg", "a"):  # no extension: png
        assert check_figure(tmp_path / name, "--plot") == tmp_path / name
    for name in ("a.txt", "a.pgf", "a.json"):
        with pytest.raises(UserError, match=r"cannot save a figure as \.(txt|pgf|json)"):
            check_figure(tmp_path / name, "--plot")


# --- 4. a position log of one row --------------------------------------------------------------


def test_a_position_only_csv_of_one_row_is_refused_with_its_file(tmp_path: Path) -> None:
    one = tmp_path / "one.csv"
    one.write_text("time,x,y,P\n0,0,0,100\n")
    with pytest.raises(TelemetryError, match="at least 2 are needed"):
        load_csv(one, {"time": "time", "x": "x", "y": "y", "power": "P"})
    line = one_line_error(cli("energy", "evaluate", "--data", str(one), "--format", "csv",
                              "--columns", "time=time,x=x,y=y,power=P"))
    assert line == (f"error: {one}: flight one has 1 data row(s); at least 2 are needed to "
                    "differentiate velocity from position")


# --- 5. benchmark counts and seeds -----------------------------------------------------------


@pytest.mark.parametrize(("args", "message"), [
    (["env", "--gym-steps", "0"], "--gym-steps: must be between 1 and 10,000,000, got 0"),
    (["env", "--scan-steps", "0"], "--scan-steps: must be between 1 and 1,000,000, got 0"),
    (["env", "--batch-sizes", "64,99999999999"],
     "--batch-sizes: must be between 1 and 65,536 (the largest --n-envs of eahrl train), "
     "got 99999999999"),
    (["sac", "--chunk-steps", "0"], "--chunk-steps: must be between 1 and 1,000,000, got 0"),
    (["sac", "--seed", "-3"], "--seed: seeds -3 .. -3 must lie in [0, 2^32)"),
    (["sac", "--seeds", "2", "--seed", str(2**32 - 1)],
     f"--seed: seeds {2**32 - 1} .. {2**32} must lie in [0, 2^32)"),
    (["sac", "--steps", "0"], "--steps: must be between 1 and 2,147,483,647"),
    (["sac", "--seeds", "1000"], "--seeds: must be between 1 and 256, got 1000"),
])
def test_bench_counts_and_seeds_are_bounded(no_work, args, message) -> None:
    assert one_line_error(cli("bench", *args)).startswith(f"error: {message}")


# --- 6. battery simulate -----------------------------------------------------------------------


def test_battery_simulate_missions_have_an_upper_bound(tmp_path: Path, no_work) -> None:
    line = one_line_error(cli("battery", "simulate", "--out", str(tmp_path / "sim"),
                              "--missions", "100001"))
    assert line == "error: --missions 100001: must be a whole number at least 1 and at most 100000"
    assert not (tmp_path / "sim").exists()


def test_battery_simulate_leaves_no_folder_when_it_fails(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "sim" / "deeper"
    line = one_line_error(cli("battery", "simulate", "--out", str(out), "--missions", "2",
                              "--scenario", "nosuch"))
    assert line.startswith("error: scenario 'nosuch'")
    from eahrl.battery import simulate as sim_mod

    monkeypatch.setattr(sim_mod, "simulate_flights", lambda *a, **k: [])
    line = one_line_error(cli("battery", "simulate", "--out", str(out), "--missions", "2"))
    assert line == "error: no mission flew long enough to log"
    assert not (tmp_path / "sim").exists()


# --- 7. battery fit: what the grid sets --------------------------------------------------------


@pytest.mark.parametrize(("option", "message"), [
    (["--learning-rate", "0.01"],
     "--learning-rate: the grid (--grid) sets it, trying 0.01, 0.001, 0.0001; "
     "leave out --grid to train one setting"),
    (["--dropout", "0.2"], "--dropout: the grid (--grid) sets it, trying 0.5, 0.2"),
    (["--no-cv"], "--no-cv: the grid (--grid) cross-validates every setting"),
])
def test_battery_fit_grid_refuses_the_options_it_would_ignore(
        tmp_path: Path, sim_logs: Path, no_work, option, message) -> None:
    line = one_line_error(cli("battery", "fit", "--data", str(sim_logs), "--format", "sim",
                              "--out", str(tmp_path / "m.msgpack"), "--grid", *option))
    assert line.startswith(f"error: {message}")


def test_battery_fit_no_grid_applies_the_learning_rate(
        tmp_path: Path, sim_logs: Path, monkeypatch) -> None:
    from eahrl.battery import train as tr

    seen = {}

    def stop(w, dropout, learning_rate, *args, **kwargs):
        seen.update(dropout=dropout, learning_rate=learning_rate)
        raise ValueError("stopped by the test")

    monkeypatch.setattr(tr, "cross_validate", stop)
    line = one_line_error(cli("battery", "fit", "--data", str(sim_logs), "--format", "sim",
                              "--out", str(tmp_path / "m.msgpack"), "--no-grid", "--folds", "2",
                              "--learning-rate", "0.01"))
    assert line.endswith("stopped by the test")
    assert seen == {"dropout": 0.5, "learning_rate": 0.01}  # the paper's dropout by default


# --- 8. demo --pretrained ----------------------------------------------------------------------


def test_demo_refuses_an_unknown_agent_listing_the_known_ones(
        tmp_path: Path, monkeypatch, no_work) -> None:
    monkeypatch.setenv("EAHRL_AGENTS_DIR", str(tmp_path / "none"))
    line = one_line_error(cli("demo", "--pretrained", "nosuch", "--out", str(tmp_path / "d")))
    assert line == "error: --pretrained: no agent 'nosuch' (known: eahrl, eahrl-governor)"
    assert not (tmp_path / "d").exists()


# --- 9. parser errors in one line --------------------------------------------------------------


@pytest.mark.parametrize(("args", "line"), [
    (["train", "--steps", "nan"], "error: --steps 'nan': Input should be a valid integer, "
     "unable to parse string as an integer (see `eahrl train --help`)"),
    (["train", "--steps=abc"], "error: --steps 'abc': Input should be a valid integer, unable "
     "to parse string as an integer (see `eahrl train --help`)"),
    (["battery", "simulate", "--out", "x", "--missions", "1.5"], "error: --missions '1.5': "
     "Input should be a valid integer, unable to parse string as an integer (see `eahrl "
     "battery simulate --help`)"),
    (["nosuchcmd"], "error: No such command 'nosuchcmd' (see `eahrl --help`)"),
    (["energy", "calibrate"], "error: Missing option '--data' (see `eahrl energy calibrate "
     "--help`)"),
])
def test_parser_errors_are_one_line_with_status_2(args, line) -> None:
    assert one_line_error(cli(*args)) == line


def test_parser_errors_from_the_installed_command_and_help_still_work() -> None:
    main = [sys.executable, "-c", "from eahrl.cli import main; main()"]
    done = subprocess.run([*main, "train", "--nosuch"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.splitlines() == [
        "error: No such option: --nosuch (Possible options: --no-her, --out, --switch) "
        "(see `eahrl train --help`)"]
    result = cli("--help")
    assert result.exit_code == 0 and "Usage: eahrl" in result.output
    result = cli()  # a bare group shows its help, as before
    assert result.exit_code == 2 and "Usage: eahrl" in result.output


# --- 10. orbax's log lines about a damaged checkpoint ------------------------------------------

def test_a_damaged_orbax_metadata_file_shows_only_our_line(tmp_path: Path,
                                                           finished_tiny_run: Path) -> None:
    out = Path(shutil.copytree(finished_tiny_run, tmp_path / "x"))
    latest = max((p for p in (out / "checkpoints").iterdir() if p.name.isdigit()),
                 key=lambda p: int(p.name))
    (latest / "_CHECKPOINT_METADATA").write_text("garbage{{")  # orbax logs an ERROR per read
    (latest / "meta" / "metadata").write_text('{"format": "\x01')
    done = subprocess.run([sys.executable, "-c", "from eahrl.cli import main; main()", *TINY_TRAIN,
                           "--out", str(out), "--resume", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith(f"error: checkpoint {latest}: unreadable metadata")


# --- 11. reproduce --out holding a training run ----------------------------------------------


def test_reproduce_refuses_an_out_that_holds_a_train_run(tmp_path: Path, monkeypatch) -> None:
    from eahrl.experiments import reproduce as rep
    from eahrl.rl.run_dir import write_marker

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    write_marker(run)
    (run / "config.json").write_text(json.dumps({"algo": "sac"}))
    (run / "summary.json").write_text("{}")
    before = sorted(p.name for p in run.iterdir())
    monkeypatch.setattr(rep, "run_reproduce", boom)
    line = one_line_error(cli("reproduce", "--out", str(run)))
    assert line == (f"error: --out {run}: holds an `eahrl train` run (eahrl-run.json, "
                    "config.json, summary.json, checkpoints), not a reproduction; give a folder "
                    "of its own (the reproduction's runs go in OUT/runs)")
    assert sorted(p.name for p in run.iterdir()) == before
    monkeypatch.undo()
    with pytest.raises(ValueError, match="holds an `eahrl train` run"):
        rep.run_reproduce("smoke", run)  # the library call is refused the same way


def test_reproduce_reads_the_run_marker_as_train_does(tmp_path: Path) -> None:
    from eahrl.experiments import reproduce as rep
    from eahrl.rl.run_dir import LEGACY_KEYS, write_marker

    started = tmp_path / "started"  # a run killed after its marker, before any other file
    started.mkdir()
    write_marker(started)
    with pytest.raises(ValueError, match=r"holds an `eahrl train` run \(eahrl-run.json\)"):
        rep.check_out_dir(started)
    legacy = tmp_path / "legacy"  # a run from before the marker, known by its config.json
    legacy.mkdir()
    (legacy / "config.json").write_text(json.dumps({k: 1 for k in LEGACY_KEYS}))
    with pytest.raises(ValueError, match=r"holds an `eahrl train` run \(config.json\)"):
        rep.check_out_dir(legacy)
    mine = tmp_path / "mine"  # the user's own config.json is no run: the folder is free
    mine.mkdir()
    (mine / "config.json").write_text("{}")
    rep.check_out_dir(mine)


def test_reproduce_refuses_a_unit_folder_with_foreign_files_before_any_work(
        tmp_path: Path, monkeypatch) -> None:
    from eahrl.experiments import reproduce as rep
    from eahrl.experiments.protocol import run_dir
    from eahrl.rl.run_dir import write_marker

    plan = rep.make_plan("smoke", 1, False, ("sac",))
    unit = run_dir(tmp_path, "sac", 0)
    unit.mkdir(parents=True)
    write_marker(unit)
    (unit / "unit.json").write_text("{}")  # the reproduction's own, beside the run
    (unit / "metrics.csv").write_text("")
    rep.check_out_dir(tmp_path, plan)  # the run's files and the unit's description: ours
    (unit / "notes.txt").write_text("mine")
    monkeypatch.setattr(rep, "_run_local", boom)
    refusal = re.escape(f"--out {tmp_path}: {unit} holds files that are not its run's "
                        "(notes.txt); move them out, or give another --out")
    with pytest.raises(ValueError, match=f"^{refusal}$"):
        rep.run_reproduce("smoke", tmp_path, seeds=1, only=("sac",))
    (unit / "summary.json").write_text("{}")  # finished: kept as it is, never cleared
    rep.check_out_dir(tmp_path, plan)
