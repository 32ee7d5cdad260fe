"""Faults met as one line: SIGINT and SIGTERM stop a run with the command that continues it;
scenario files with values out of the simulator's integer range or of the wrong type, and paths
that are not regular files, are refused naming the field and the file; `--resume` of a run that
has no checkpoint yet says how to start it again.

Each refusal is checked as a user sees it (exit status 2, one line `error: ...`) and before
anything is written: the work it must come before fails the test when called, and the --out
folder is absent or unchanged. Only the signal checks train, each in a process of its own.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import TINY_TRAIN_PENDULUM
from test_input_checks_more import boom, cli, one_line_error
from typer.testing import CliRunner

from eahrl.rl.run_dir import write_marker

runner = CliRunner()
TINY = TINY_TRAIN_PENDULUM
# TINY's options in the order the command declares them: how the interrupt hint rebuilds them
TINY_REBUILT = ["eahrl", "train", "--algo", "sac", "--scenario", "pendulum", "--steps", "200",
                "--eval-episodes", "2", "--checkpoint-every", "0", "--chunk-steps", "100",
                "--hidden", "8", "--buffer-size", "500", "--learning-starts", "50", "--quiet"]
SCENARIO_TRAIN = ["train", "--algo", "sac", "--steps", "200", "--quiet"]


@pytest.fixture
def no_work(monkeypatch):
    """Training and evaluation fail the test when called."""
    from eahrl import evaluation
    from eahrl.rl import driver

    monkeypatch.setattr(driver, "run_training", boom)
    monkeypatch.setattr(evaluation, "evaluate", boom)


def snapshot(folder: Path) -> dict:
    return {p: p.read_bytes() if p.is_file() else None for p in folder.rglob("*")}


def _cli(*args):
    return [sys.executable, "-c", "from eahrl.cli import main; main()", *args]


# --- SIGINT and SIGTERM ------------------------------------------------------------------------


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_train_with_the_hint_how_to_resume(tmp_path, signum, status):
    out = tmp_path / "x"
    args = list(TINY) + ["--out", str(out)]
    args[args.index("--steps") + 1] = "100000"
    args[args.index("--checkpoint-every") + 1] = "1"
    # the child gets SIGINT's default action: a pytest-xdist worker may ignore SIGINT, a child
    # inherits that, and Python then never raises KeyboardInterrupt (the run ran to its end)
    proc = subprocess.Popen(_cli(*args), stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 240
    while time.time() < deadline and not any(
            p.name.isdigit() for p in (out / "checkpoints").glob("*")):
        time.sleep(0.05)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith(f"interrupted: {out} keeps its last checkpoint; continue with: "
                                "eahrl train --algo sac") and lines[-1].endswith(f"--resume {out}")
    assert "Traceback" not in err
    assert not (out / "run.lock").exists()
    # a write caught by the signal is finished first: no checkpoint is left half-written
    assert all(p.name.isdigit() for p in (out / "checkpoints").iterdir()
               if p.is_dir()), sorted(p.name for p in (out / "checkpoints").iterdir())


def test_sigterm_in_process_gives_the_hint_of_ctrl_c_and_restores_the_handler(
        tmp_path, monkeypatch):
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers are set in the main thread only")
    from eahrl.rl import driver

    def terminated_run(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(30)  # the handler raises here
        raise AssertionError("SIGTERM did not stop the run")

    monkeypatch.setattr(driver, "run_training", terminated_run)
    before = signal.getsignal(signal.SIGTERM)
    out = tmp_path / "x"
    result = cli(*TINY, "--out", str(out))
    assert result.exit_code == 143, result.output
    assert signal.getsignal(signal.SIGTERM) is before
    # the options this call was given, not the test runner's sys.argv
    assert result.stderr.strip().splitlines()[-1] == (
        "interrupted before the first checkpoint; start again with: "
        + shlex.join([*TINY_REBUILT, "--out", str(out), "--overwrite"]))


def test_ctrl_c_hint_rebuilds_the_command_without_overwrite(tmp_path, monkeypatch):
    from eahrl.rl import checkpoint, driver

    def interrupted_run(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(driver, "run_training", interrupted_run)
    monkeypatch.setattr(checkpoint, "latest_step", lambda directory: 3)
    out = tmp_path / "my run"
    args = [("-s" if a == "--scenario" else a) for a in TINY]
    result = cli(*args, "--overwrite", f"--out={out}", "--set", "sac.gamma=0.9",
                 "--no-tensorboard")
    assert result.exit_code == 130, result.output
    assert result.stderr.strip().splitlines()[-1] == (
        f"interrupted: {out} keeps its last checkpoint; continue with: "
        + shlex.join([*TINY_REBUILT[:-1], "--set", "sac.gamma=0.9", "--no-tensorboard",
                      "--quiet", "--resume", str(out)]))
    assert not out.exists()  # the stand-in run wrote nothing, and nor did the command


# --- scenario files: integer ranges and types --------------------------------------------------

INT32 = "2,147,483,647"
BAD_FIELDS = [
    ("max_steps = 3000000000\n",
     f"max_steps: must be between 1 and {INT32} (the simulator's 32-bit step counter), "
     "got 3000000000"),
    ("max_steps = 99999999999999999999\n", f"max_steps: must be between 1 and {INT32}"),
    ("max_steps = 0\n", f"max_steps: must be between 1 and {INT32}"),
    ("max_steps = 2147483647\n", "recharge_steps: must be between 0 and 0 (a recharge adds its "
                                 "steps to the 32-bit step counter, which runs to max_steps = "
                                 "2147483647), got 30"),
    ("recharge_steps = -1\n", "recharge_steps: must be between 0 and 2,147,483,147"),
    ("max_steps = 5.5\n", "max_steps: expected an integer, got 5.5"),
    ("n_targets = \"4\"\n", "n_targets: expected an integer, got '4'"),
    ("n_obstacles = true\n", "n_obstacles: expected an integer, got True"),
    ("initial_charge = [1.0]\n",
     "initial_charge: expected a fraction or a [low, high] list of two fractions, got [1.0]"),
    ("initial_charge = \"full\"\n",
     "initial_charge: expected a fraction or a [low, high] list of two fractions, got 'full'"),
    ("initial_charge = [0.5, \"x\"]\n", "initial_charge: expected a number, got 'x'"),
    ("name = 5\n", "name: expected a string, got 5"),
    ("description = [1]\n", "description: expected a string, got [1]"),
    ("start = 5\n", 'start: expected "corner" or [x, y] (two numbers in metres), got 5'),
    ("start = {x = 1.0}\n", 'start: expected "corner" or [x, y]'),
    ("start = [10, \"y\"]\n", "start: expected a number, got 'y'"),
    ("payloads_g = 25\n", "payloads_g: expected a list of grams (one number per target), got 25"),
    ("area_m = 1e400\n", "area_m: must be finite, got inf"),
]


@pytest.mark.parametrize("text, message", BAD_FIELDS)
def test_evaluate_names_the_field_and_the_file(tmp_path, no_work, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    line = one_line_error(cli("evaluate", "--scenario", str(path), "--episodes", "1"))
    assert line.startswith(f"error: {path}: {message}"), line


@pytest.mark.parametrize("text, message", [BAD_FIELDS[0], BAD_FIELDS[8], BAD_FIELDS[11]])
def test_train_names_the_field_and_the_file_and_writes_nothing(tmp_path, no_work, text,
                                                                message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "run"
    line = one_line_error(cli(*SCENARIO_TRAIN, "--scenario", str(path), "--out", str(out)))
    assert line.startswith(f"error: {path}: {message}"), line
    assert not out.exists()  # no config.json, nor an empty folder


def test_python_callers_may_give_lists_and_the_shipped_files_still_load():
    from eahrl.sim.scenarios import Scenario, load_scenario

    assert Scenario(initial_charge=[0.4, 1.0]).charge_range == (0.4, 1.0)
    shipped = sorted((Path(__file__).parents[1] / "docs" / "scenarios").glob("*.toml"))
    assert shipped
    for path in shipped:
        assert load_scenario(path).name == path.stem


# --- scenario paths that are not regular files -------------------------------------------------


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no named pipes here")
def test_a_named_pipe_as_scenario_is_refused_without_reading_it(tmp_path, no_work):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)

    def unblock():  # a reader left waiting gets an empty file: the test fails, it does not hang
        try:
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:  # no reader: nothing to unblock
            pass

    timer = threading.Timer(20, unblock)
    timer.start()
    try:
        expected = f"error: {fifo}: is a named pipe, not a regular file; give a TOML scenario file"
        assert one_line_error(cli("evaluate", "--scenario", str(fifo))) == expected
        out = tmp_path / "run"
        assert one_line_error(cli(*SCENARIO_TRAIN, "--scenario", str(fifo), "--out",
                                  str(out))) == expected
        assert not out.exists()
    finally:
        timer.cancel()


def test_a_folder_as_scenario_is_refused_in_one_line(tmp_path, no_work):
    folder = tmp_path / "scen.toml"
    folder.mkdir()
    assert one_line_error(cli("evaluate", "--scenario", str(folder))) == (
        f"error: {folder}: is a folder, not a regular file; give a TOML scenario file")


# --- --resume of a run without a checkpoint ----------------------------------------------------


def test_resume_before_the_first_checkpoint_says_to_start_again_with_overwrite(
        tmp_path, no_work):
    out = tmp_path / "x"
    out.mkdir()
    # what a run that died after its first chunks, before its first checkpoint, leaves
    write_marker(out)
    (out / "config.json").write_text("{}")
    (out / "metrics.csv").write_text("chunk,seed,global_step,episodes\n1,0,100,0\n")
    before = snapshot(out)
    line = one_line_error(cli(*TINY, "--resume", str(out)))
    assert line == (f"error: --resume {out}: the run stopped before its first checkpoint, so "
                    f"there is nothing to continue; start it again with --out {out} "
                    "--overwrite in place of --resume (clears metrics.csv)")
    assert snapshot(out) == before


def test_resume_of_a_folder_without_a_run_says_to_start_without_resume(tmp_path, no_work):
    out = tmp_path / "x"
    out.mkdir()
    write_marker(out)  # a start that died while compiling
    (out / "config.json").write_text("{}")
    before = snapshot(out)
    line = one_line_error(cli(*TINY, "--out", str(out), "--resume", str(out)))
    assert line == (f"error: --resume {out}: holds no run to continue (no checkpoint); start "
                    f"it with --out {out}, without --resume")
    assert snapshot(out) == before


def test_resume_of_files_no_run_wrote_does_not_advise_overwrite(tmp_path, no_work):
    out = tmp_path / "theirs"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "model.pt").write_bytes(b"weights")
    (out / "metrics.csv").write_text("epoch,loss\n99,0.01\n")
    before = snapshot(out)
    line = one_line_error(cli(*TINY, "--resume", str(out)))
    assert line.startswith(f"error: --out {out}: the folder holds files that are not an eahrl "
                           "run (checkpoints, metrics.csv)")
    assert snapshot(out) == before
