"""A flat run killed with SIGKILL and resumed ends exactly where an uninterrupted run ends;
a checkpoint of another run, or a damaged one, is refused in one line (``make test-learning``).

Two trainings side by side in their own processes, one of them killed after its second
checkpoint and resumed: every byte of the summary and every chunk's metrics row match.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from test_train import TRAIN_ARGS, _cli

pytestmark = pytest.mark.learning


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
    """A flat run uninterrupted and SIGKILLed, side by side; then the killed one resumed."""
    root = tmp_path_factory.mktemp("runs")
    return root, _kill_and_resume(root, TRAIN_ARGS)


def test_sigkill_then_resume_gives_the_same_summary(runs):
    root, _ = runs
    full = (root / "full" / "summary.json").read_text()
    assert (root / "killed" / "summary.json").read_text() == full
    summary = json.loads(full)
    evals = summary["per_seed"]["0"]["evaluations"]
    assert [e["at_episodes"] for e in evals] == [5, 10]
    assert summary["per_seed"]["0"]["steps"] == 3000
    assert list((root / "full" / "tensorboard" / "seed_0").glob("events.out.tfevents.*"))
    # metrics were cut back to the checkpoint and continued: one row per chunk
    for name in ("full", "killed"):
        rows = (root / name / "metrics.csv").read_text().splitlines()
        assert len(rows) == 1 + 3000 // 250
    assert ((root / "full" / "metrics.csv").read_text().splitlines()[1].split(",")[:5]
            == (root / "killed" / "metrics.csv").read_text().splitlines()[1].split(",")[:5])


def _latest(ckpts: Path) -> Path:
    return max((p for p in ckpts.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))


def test_mismatched_checkpoint_is_refused_with_one_line(runs):
    root, env = runs
    args = list(TRAIN_ARGS)
    args[args.index("--hidden") + 1] = "32,32"
    result = subprocess.run(_cli(*args, "--resume", str(root / "full"), env=env), env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: checkpoint")
    assert "different run" in lines[0] and "train_config" in lines[0]


def test_corrupt_checkpoint_is_refused_with_one_line(runs):
    root, env = runs
    latest = _latest(root / "killed" / "checkpoints")
    blobs = sorted((p for p in (latest / "state").rglob("*") if p.is_file()
                    and p.stat().st_size > 1000), key=lambda p: -p.stat().st_size)
    data = bytearray(blobs[0].read_bytes())
    data[len(data) // 2] ^= 0xFF
    blobs[0].write_bytes(bytes(data))
    result = subprocess.run(_cli(*TRAIN_ARGS, "--resume", str(root / "killed"), env=env),
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: checkpoint") and "damaged" in lines[0]




# The proposed hierarchy on a short mission with no obstacles: two levels, two replay buffers,
# the HLC's option in flight at the kill, the predictor and the adaptive switch in the state.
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


def _rows(path: Path) -> list[dict]:
    """metrics.csv without the wall-clock throughput, the one column that may differ."""
    with path.open() as f:
        return [{k: v for k, v in r.items() if k != "charts/steps_per_s"}
                for r in csv.DictReader(f)]


def test_a_hierarchical_run_killed_and_resumed_ends_as_an_uninterrupted_one(tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT_MISSION)
    _kill_and_resume(tmp_path, HIERARCHY_ARGS + ("--scenario", str(scenario)))
    full = (tmp_path / "full" / "summary.json").read_text()
    assert (tmp_path / "killed" / "summary.json").read_text() == full
    summary = json.loads(full)
    assert summary["algo"] == "eahrl" and summary["per_seed"]["0"]["steps"] == 400
    assert summary["per_seed"]["0"]["final"]["hlc_decisions"] >= 3
    full_rows = _rows(tmp_path / "full" / "metrics.csv")
    assert len(full_rows) == 400 // 50
    assert _rows(tmp_path / "killed" / "metrics.csv") == full_rows
