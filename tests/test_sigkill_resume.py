"""A hierarchical run killed with SIGKILL and resumed ends exactly where an uninterrupted run
ends; a checkpoint of another run, or a damaged one, is refused in one line and leaves the run
as it was (``make test-learning``).

The proposed hierarchy on a short mission with no obstacles: two levels, two replay buffers,
the HLC's option in flight at the kill, the predictor and the adaptive switch in the state.
One run goes uninterrupted; a second is killed after its second checkpoint and resumed: every
byte of the summary and every chunk's metrics row match. The flat agents share the driver that
does this (``eahrl.rl.driver``); the refusals are checked on this run's checkpoints.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_train import _cli

pytestmark = pytest.mark.learning

SHORT_MISSION = """
n_obstacles = 0
n_targets = 2
payloads_g = [25.0, 25.0]
initial_charge = 1.0
max_steps = 40
"""
HIERARCHY_ARGS = ("train", "--algo", "eahrl", "--steps", "400", "--hidden", "16,16",
                  "--buffer-size", "2000", "--batch-size", "8", "--learning-starts", "20",
                  "--chunk-steps", "50", "--checkpoint-every", "2", "--eval-episodes", "3",
                  "--set", "hlc_buffer_size=200",
                  "--set", "hlc_learning_starts=5", "--quiet")


def _kill_and_resume(root: Path, args: tuple[str, ...]) -> dict:
    """Runs ``args`` into ROOT/full, then again into ROOT/killed, SIGKILLs that one after its
    second checkpoint and resumes it. Returns the environment the processes used.

    One after the other: the second and third processes load the first one's programs from
    its compile cache instead of compiling them again, and the kill still lands mid-run."""
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(root / "jax-cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    full = subprocess.run(_cli(*args, "--out", str(root / "full"), "--tensorboard", env=env),
                          env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          timeout=600)
    assert full.returncode == 0, full.stderr
    killed = subprocess.Popen(_cli(*args, "--out", str(root / "killed"), env=env),
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpts = root / "killed" / "checkpoints"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and killed.poll() is None:
        if ckpts.is_dir() and any(p.name.isdigit() and int(p.name) >= 2 for p in ckpts.iterdir()):
            break
        time.sleep(0.05)
    assert killed.poll() is None, "the run ended before it could be killed"
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert not (root / "killed" / "summary.json").exists()
    resumed = subprocess.run(_cli(*args, "--out", str(root / "killed"), "--resume",
                                  str(root / "killed"), env=env), env=env,
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    return env


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The hierarchy uninterrupted and SIGKILLed; then the killed one resumed."""
    root = tmp_path_factory.mktemp("runs")
    scenario = root / "short.toml"
    scenario.write_text(SHORT_MISSION)
    args = HIERARCHY_ARGS + ("--scenario", str(scenario))
    return root, args, _kill_and_resume(root, args)


def _rows(path: Path) -> list[dict]:
    """metrics.csv without the wall-clock throughput, the one column that may differ."""
    with path.open() as f:
        return [{k: v for k, v in r.items() if k != "charts/steps_per_s"}
                for r in csv.DictReader(f)]


def test_a_hierarchical_run_killed_and_resumed_ends_as_an_uninterrupted_one(runs):
    root, _, _ = runs
    full = (root / "full" / "summary.json").read_text()
    assert (root / "killed" / "summary.json").read_text() == full
    summary = json.loads(full)
    assert summary["algo"] == "eahrl" and summary["per_seed"]["0"]["steps"] == 400
    assert summary["per_seed"]["0"]["final"]["hlc_decisions"] >= 3
    assert list((root / "full" / "tensorboard" / "seed_0").glob("events.out.tfevents.*"))
    # metrics were cut back to the checkpoint and continued: one row per chunk
    full_rows = _rows(root / "full" / "metrics.csv")
    assert len(full_rows) == 400 // 50
    assert _rows(root / "killed" / "metrics.csv") == full_rows


def _files(run: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}


def _refused(args, run: Path, env: dict) -> str:
    """The one stderr line of a ``--resume`` of ``run`` that must be refused (status 2), which
    leaves every file of the run as it was."""
    before = _files(run)
    result = subprocess.run(_cli(*args, "--out", str(run), "--resume", str(run), env=env),
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert _files(run) == before
    return lines[0]


def test_mismatched_checkpoint_is_refused_with_one_line(runs, tmp_path):
    root, args, env = runs
    run = Path(shutil.copytree(root / "full", tmp_path / "run"))
    other = list(args)
    other[other.index("--hidden") + 1] = "32,32"
    line = _refused(other, run, env)
    assert line.startswith("error: checkpoint")
    assert "different run" in line


def test_corrupt_checkpoint_is_refused_with_one_line(runs, tmp_path):
    root, args, env = runs
    run = Path(shutil.copytree(root / "full", tmp_path / "run"))
    latest = max((p for p in (run / "checkpoints").iterdir() if p.name.isdigit()),
                 key=lambda p: int(p.name))
    blobs = sorted((p for p in (latest / "state").rglob("*") if p.is_file()
                    and p.stat().st_size > 1000), key=lambda p: -p.stat().st_size)
    data = bytearray(blobs[0].read_bytes())
    data[len(data) // 2] ^= 0xFF
    blobs[0].write_bytes(bytes(data))
    line = _refused(args, run, env)
    assert line.startswith("error: checkpoint") and "damaged" in line
