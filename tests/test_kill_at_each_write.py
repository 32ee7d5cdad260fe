"""A run stopped at any of its writes ends, once resumed (or started again where it had no
checkpoint yet), exactly as the run that was never stopped (``make test-learning``).

The stop is an exception raised in this process where the run is about to write a file (its
marker, ``config.json``, each chunk's metrics rows, each checkpoint, ``summary.json``,
``timing.json``): what the folder holds at that moment is what
a SIGKILL there leaves, less the lock, whose takeover ``test_run_lock.py`` checks. The
subprocess SIGKILL of a whole hierarchical run is ``test_sigkill_resume.py``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from eahrl import io
from eahrl.agents.registry import get_algorithm
from eahrl.rl import driver, run_dir
from eahrl.rl.checkpoint import latest_step
from eahrl.rl.driver import LoopConfig, RunSpec, run_training

pytestmark = pytest.mark.learning

# four chunks of 100 steps, a pendulum episode every 200: checkpoints after chunks 2 and 4
SPEC = RunSpec(total_steps=400, seeds=(0,), eval_at=(), checkpoint_every=1)
WRITERS = ((run_dir, "write_marker"), (io, "write_json"), (driver, "_append_rows"),
           (driver, "save_checkpoint"))
"""Every write of a run goes through one of these (``summary.json``, ``timing.json`` and
``config.json`` through :func:`eahrl.io.write_json`)."""


class Stopped(BaseException):
    """The run's process ends here (a BaseException: nothing in the run may catch it)."""


@pytest.fixture(scope="module")
def trainer():
    algorithm = get_algorithm("sac")
    config = algorithm.build_config({"hidden": "8", "buffer_size": 500, "learning_starts": 50})
    return algorithm.make_trainer(config, "pendulum", LoopConfig(chunk_steps=100,
                                                                 eval_episodes=2))


@pytest.fixture(scope="module")
def programs_once(trainer):
    """The trainer's compiled programs, built once for all the runs here: each run would
    otherwise trace and load them again, which is most of a run this small."""
    built = {}
    real = driver.compile_seed_programs

    def once(trainer_, keys, programs=None, *layout):
        assert trainer_ is trainer
        if "programs" not in built:
            built["programs"] = real(trainer_, keys, programs, *layout)
        return built["programs"]

    return once


def _stop_at(monkeypatch, at: int) -> list[str]:
    """Make the ``at``-th write (from 1) stop the run before it writes; the names of the
    writes seen are returned (in a list the run fills)."""
    seen: list[str] = []
    for module, name in WRITERS:
        real = getattr(module, name)

        def counted(*args, _real=real, _name=name, **kwargs):
            seen.append(_name)
            if len(seen) == at:
                raise Stopped
            return _real(*args, **kwargs)

        monkeypatch.setattr(module, name, counted)
    return seen


def _rows(path: Path) -> list[dict]:
    with path.open() as f:  # the wall-clock throughput is the one column that may differ
        return [{k: v for k, v in r.items() if k != "charts/steps_per_s"}
                for r in csv.DictReader(f)]


def _ending(out: Path) -> tuple[dict, list[dict]]:
    return json.loads((out / "summary.json").read_text()), _rows(out / "metrics.csv")


@pytest.fixture(scope="module")
def uninterrupted(trainer, programs_once, tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(driver, "compile_seed_programs", programs_once)
        seen = _stop_at(mp, at=0)  # counts, never stops
        out = tmp_path_factory.mktemp("uninterrupted") / "run"
        run_training(trainer, SPEC, out)
    return _ending(out), list(seen)


def test_the_run_writes_what_this_file_stops_at(uninterrupted):
    _, seen = uninterrupted
    assert seen == ["write_marker", "write_json",  # the marker, then config.json
                    "_append_rows", "_append_rows", "save_checkpoint",
                    "_append_rows", "_append_rows", "save_checkpoint",
                    "write_json", "write_json"]  # summary.json, timing.json


@pytest.mark.parametrize("at", range(1, 11))  # before each of the ten writes
def test_a_run_stopped_at_any_write_ends_as_the_uninterrupted_one(
        trainer, programs_once, uninterrupted, tmp_path, monkeypatch, at):
    monkeypatch.setattr(driver, "compile_seed_programs", programs_once)
    out = tmp_path / "run"
    with monkeypatch.context() as stopping:
        _stop_at(stopping, at)
        with pytest.raises(Stopped):
            run_training(trainer, SPEC, out)
    if latest_step(out / "checkpoints") is not None:
        run_training(trainer, SPEC, out, resume=True)
    else:  # stopped before its first checkpoint: start again, as the command then advises
        run_training(trainer, SPEC, out, overwrite=True)
    assert _ending(out) == uninterrupted[0]
