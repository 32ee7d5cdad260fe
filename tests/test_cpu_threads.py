"""One core per unit: `eahrl.rl.cpu_threads` and the pinned workers of `eahrl reproduce`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import TINY_TRAIN_PENDULUM

from eahrl.experiments.reproduce import Unit, _run_local
from eahrl.rl.cpu_threads import available_cores, limit_cpu_threads

needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"),
                                    reason="no CPU affinity on this system")


def report_cores(name: str) -> dict:
    """A unit that says where it ran (module level: the spawned workers import it by name)."""
    from jax._src import xla_bridge

    return {"unit": name, "status": "ran", "cores": available_cores(),
            "jax_started": bool(xla_bridge.backends_are_initialized())}


@needs_affinity
def test_pinned_workers_get_one_core_each_and_run_in_order():
    lines = []
    units = [Unit("b", report_cores, ("b",), after="a"), Unit("a", report_cores, ("a",)),
             Unit("c", report_cores, ("c",))]
    results = _run_local(units, 2, lines.append, cpu_threads=1)
    order = [r["unit"] for r in results]
    assert sorted(order) == ["a", "b", "c"] and order.index("a") < order.index("b")
    assert len(lines) == 3 and all(": ran" in line for line in lines)
    assert all(len(r["cores"]) == 1 for r in results)
    assert {c for r in results for c in r["cores"]} <= set(available_cores())
    if len(available_cores()) >= 2:  # two workers, two different cores
        assert len({r["cores"][0] for r in results}) == 2
    # this process keeps all its cores
    assert len(available_cores()) == (len(os.sched_getaffinity(0)))


@needs_affinity
def test_one_job_with_a_core_count_still_runs_in_a_pinned_worker():
    results = _run_local([Unit("a", report_cores, ("a",))], 1, lambda line: None,
                         cpu_threads=1)
    assert len(results[0]["cores"]) == 1


def test_a_unit_waiting_on_a_unit_that_never_runs_is_an_error():
    with pytest.raises(RuntimeError, match="never run"):
        _run_local([Unit("b", report_cores, ("b",), after="missing")], 2, lambda line: None)


def test_limit_refuses_impossible_counts_and_a_started_jax():
    import jax

    jax.numpy.zeros(1).block_until_ready()  # JAX has started in this process
    with pytest.raises(ValueError, match="at least 1"):
        limit_cpu_threads(0)
    with pytest.raises(ValueError, match="may use"):
        limit_cpu_threads(len(available_cores()) + 1)
    if len(available_cores()) > 1:
        with pytest.raises(ValueError, match="before JAX starts"):
            limit_cpu_threads(1)
    assert limit_cpu_threads(len(available_cores())) == available_cores()  # nothing to change


def _eahrl(*args: str) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name("eahrl")
    command = [str(script)] if script.exists() else [sys.executable, "-c",
                                                     "from eahrl.cli import main; main()"]
    return subprocess.run(command + list(args), capture_output=True, text=True, timeout=600)


@needs_affinity
def test_train_on_one_core_records_it(tmp_path):
    # its own process: the count must be set before JAX starts, which it has in this one;
    # the smallest run, as what is checked is the count, not the run
    out = tmp_path / "run"
    result = _eahrl(*TINY_TRAIN_PENDULUM, "--cpu-threads", "1", "--out", str(out))
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((out / "timing.json").read_text())["cpu_threads"] == 1


def test_an_impossible_core_count_is_refused_before_any_work(tmp_path):
    # refused before JAX is looked at, so this process (JAX started) shows it as well
    from typer.testing import CliRunner

    from eahrl.cli import app

    bad = CliRunner().invoke(app, ["train", "--algo", "sac", "--steps", "10", "--cpu-threads",
                                   "0", "--out", str(tmp_path / "bad")])
    assert bad.exit_code == 2 and bad.stderr.strip().splitlines()[-1].startswith("error: ")
    assert "--cpu-threads" in bad.stderr and not (tmp_path / "bad").exists()


def test_the_paper_budget_runs_each_unit_on_one_core():
    from eahrl.experiments.protocol import get_budget, train_command

    command = train_command("eahrl", 0, get_budget("paper"), Path("out"))
    assert command[command.index("--cpu-threads") + 1] == "1"
    assert "--cpu-threads" not in train_command("eahrl", 0, get_budget("smoke"), Path("out"))
