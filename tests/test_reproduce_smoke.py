"""`eahrl reproduce --budget smoke` end to end, once for the module: tables, figures, a second
call that keeps everything, the export to the shipped format, and the Ray backend
(``make test-learning``).

The smoke reproduction trains every algorithm for two short episodes, on one seed (the
tables' means over several seeds are checked on made-up evaluations in test_reproduce.py),
so nothing is learned; what is checked is that every table and figure is there with content
for every algorithm and environment, that a second call keeps everything, that an agent
survives the export to the shipped format unchanged, and that the Ray backend computes the
same rows.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_reproduce import FIGURES, ROWS, SMOKE_SEEDS, _csv, _md_rows, runner

from eahrl.cli import app
from eahrl.experiments.protocol import BEYOND_PAPER_ENVS, TEST_ENVS
from eahrl.experiments.reproduce import protocol_algos, run_dir

pytestmark = pytest.mark.learning

def _eahrl(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """The installed `eahrl` command in a fresh process (its own JAX, its own compile cache)."""
    script = Path(sys.executable).with_name("eahrl")
    command = [str(script)] if script.exists() else [sys.executable, "-c",
                                                     "from eahrl.cli import main; main()"]
    result = subprocess.run(command + list(args), capture_output=True, text=True,
                            env=dict(os.environ, **(env or {})), timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    return result


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("repro") / "smoke"
    _eahrl("reproduce", "--budget", "smoke", "--out", str(out), *SMOKE_SEEDS, "--jobs", "2")
    return out


def test_tables_cover_every_algorithm_and_environment(smoke):
    t5, t6 = _csv(smoke / "table5.csv"), _csv(smoke / "table6.csv")
    assert {r["algo"] for r in t5} == set(ROWS)
    assert {r["metric"] for r in t5} == {"success_rate", "collision_rate"}
    assert {int(r["episodes"]) for r in t5} == {1, 2}  # smoke: eval at 1, final at 2
    assert {r["algo"] for r in t6} == set(ROWS) | {"planner"}
    assert {r["env"] for r in t6} == set(TEST_ENVS)
    for rows in (t5, t6):
        assert all(v.strip() for r in rows for v in r.values()), "an empty csv cell"
        # rates are defined for every seed; energy per delivery only where one delivered
        assert all(int(r["n_seeds"]) == 1 for r in rows if r["algo"] != "planner"
                   and r["metric"].endswith("_rate"))
    # rates are rates, and the planner flies the test missions it was built for
    planner = {(r["metric"], r["env"]): float(r["mean"]) for r in t6 if r["algo"] == "planner"}
    assert all(planner[("success_rate", env)] > 0.5 for env in TEST_ENVS)
    assert all(0 <= float(r["mean"]) <= 1 for r in t6 + t5
               if r["metric"].endswith("_rate") and r["mean"] != "nan")
    # the recharge and family columns: every algorithm and the planner flew them
    for algo in ROWS:
        for env in BEYOND_PAPER_ENVS:
            assert (smoke / "eval" / algo / "seed0" / f"{env}.json").exists(), (algo, env)
    report = (smoke / "report.md").read_text()
    section = report.split("## Beyond the paper's tests", 1)[1].split("\n## ", 1)[0]
    assert "| recharge | Planner |" in section and "Proposed HRL" in section
    assert "| family | Planner |" in section
    for name in ("table5.md", "table6.md"):
        rows = _md_rows(smoke / name)
        header, body = rows[0], rows[2:]
        assert len(body) == (4 if name == "table5.md" else 6 * 4)
        assert all(len(r) == len(header) and all(r) for r in body), name
        text = (smoke / name).read_text()
        assert all(label in text for label in ("Proposed HRL", "HAC+SAC", "SAC+HER",
                                                "Proposed HRL + governor"))
    assert "| 92.4 |" in (smoke / "table5.md").read_text()  # the paper's numbers beside ours
    assert "90.1" in (smoke / "table6.md").read_text()


def test_figures_are_real_pictures(smoke):
    import matplotlib.image as mpimg

    for name in FIGURES:
        path = smoke / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        image = mpimg.imread(path)
        assert image.shape[0] > 300 and image.shape[1] > 500, name
        assert float(np.std(image[..., :3])) > 0.05, f"{name} is nearly blank"


def test_report_names_the_command_and_the_machine(smoke):
    report = (smoke / "report.md").read_text()
    assert f"eahrl reproduce --budget smoke --out {smoke} --seeds 1 --jobs 2" in report
    for needle in ("cpu_count", "jax", "Wall time", "Table 5",
                   "fig8_mission_E1.png", "eahrl train --algo eahrl --scenario train"):
        assert needle in report, needle
    unit = json.loads((run_dir(smoke, "sac", 0) / "unit.json").read_text())
    assert unit["command"][:2] == ["eahrl", "train"] and "--seed" in unit["command"]


def test_second_call_keeps_everything(smoke):
    kept = sorted(p for p in [*smoke.glob("runs/*/*/summary.json"), *smoke.glob("eval/**/*.json"),
                              *smoke.glob("table*"), *smoke.glob("fig*_mission_*")])
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in kept}
    started = time.perf_counter()
    result = _eahrl("reproduce", "--budget", "smoke", "--out", str(smoke), *SMOKE_SEEDS)
    wall = time.perf_counter() - started
    assert "trained" not in result.stderr and "evaluated" not in result.stderr
    assert result.stderr.count(": kept") == len(ROWS) * 2 + 1  # trained and evaluated, planner
    for p in kept:
        if p.name.startswith("table"):  # rewritten, identical
            assert p.read_bytes() == before[p][1], p
        else:
            assert (p.stat().st_mtime_ns, p.read_bytes()) == before[p], p
    assert wall < 120, f"a call with nothing to do took {wall:.0f} s"


@pytest.mark.parametrize("algo", protocol_algos())
def test_export_round_trip_same_actions(smoke, tmp_path, algo):
    """The shipped format (actor parameters only) flies exactly as the training checkpoint."""
    import jax

    from eahrl.agents.loading import export_agent, load_pretrained, load_run_policy
    from eahrl.evaluation import mission_keys
    from eahrl.rollout import rollout
    from eahrl.sim.scenarios import load_scenario

    source = run_dir(smoke, algo, 0)
    folder = export_agent(source, f"t_{algo}", agents_dir=tmp_path)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "params.msgpack"]
    assert (folder / "params.msgpack").stat().st_size < 5_000_000  # no replay buffer
    before, _ = load_run_policy(source)
    after, config = load_pretrained(folder)
    assert config["algo"] == algo and config["source"]["seed"] == 0
    params = load_scenario("E2").to_params()
    keys = mission_keys(0, 3)
    a = jax.device_get(rollout(before, params, keys, max_steps=40)[1]["action"])
    b = jax.device_get(rollout(after, params, keys, max_steps=40)[1]["action"])
    np.testing.assert_array_equal(a, b)
    assert np.ptp(a) > 0  # the agent does act


def test_cli_pretrained_evaluate_and_demo(smoke, tmp_path):
    # the flat agent: the cheapest to compile (the eahrl agent flies in the mission figures)
    folder = tmp_path / "agents" / "sac"
    result = runner.invoke(app, ["export-agent", "--checkpoint", str(run_dir(smoke, "sac", 0)),
                                 "--name", "sac", "--agents-dir", str(folder.parent)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["evaluate", "--pretrained", str(folder), "--scenario", "E1",
                                 "--episodes", "10", "--json"])
    assert result.exit_code == 0, result.output
    mine = json.loads(result.output)
    stored = json.loads((smoke / "eval" / "sac" / "seed0" / "E1.json").read_text())
    for key in ("success_rate", "collision_rate", "depletion_rate", "avg_reward"):
        assert mine[key] == stored[key], key  # the same 10 missions as the reproduction's
    result = runner.invoke(app, ["demo", "--pretrained", str(folder), "--out",
                                 str(tmp_path / "demo"), "--seed", "5"])
    assert result.exit_code == 0, result.output
    metrics = json.loads((tmp_path / "demo" / "metrics.json").read_text())
    assert metrics["policy"] == "sac" and metrics["seed"] == 5
    assert (tmp_path / "demo" / "mission.png").stat().st_size > 10_000


def test_ray_backend_gives_the_same_rows(smoke, tmp_path):
    """A row through a local Ray instance: its numbers, and the planner's, are the local
    run's to the last digit (the units are the same commands whichever backend starts them)."""
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    only = ("sac",)
    # The suite's compile cache (inherited) holds the local run's programs: the same
    # computation, without paying compilation again.
    _eahrl("reproduce", "--budget", "smoke", "--out", str(out), "--backend", "ray",
           "--only", ",".join(only), *SMOKE_SEEDS, "--jobs", "2")
    for name in ("table5.csv", "table6.csv"):
        ray_rows = _csv(out / name)
        assert {r["algo"] for r in ray_rows} - {"planner"} == set(only), name
        local = [r for r in _csv(smoke / name) if r["algo"] in only + ("planner",)]
        assert ray_rows == local, name


def test_one_program_layout_trains_each_rows_seeds_as_one_vmapped_run(tmp_path):
    """The accelerator's layout, forced on the CPU: one run of both seeds, each seed's agent
    evaluated from it, the tables over both seeds, the layout in the report."""
    from eahrl.experiments.reproduce import run_reproduce

    out = tmp_path / "one_program"
    result = run_reproduce("smoke", out, seeds=2, only=("sac",), test_missions=2,
                           layout="one_program", log=lambda line: None)
    assert result["layout"] == "one_program"
    run = out / "runs" / "sac" / "seeds0-1"
    assert json.loads((run / "timing.json").read_text())["seed_layout"] == "vmapped"
    assert json.loads((run / "unit.json").read_text())["seeds"] == [0, 1]
    assert not (out / "runs" / "sac" / "seed0").exists()
    for seed in (0, 1):
        evaluation = json.loads((out / "eval" / "sac" / f"seed{seed}" / "E1.json").read_text())
        assert evaluation["run_dir"] == "runs/sac/seeds0-1"
    assert {int(r["n_seeds"]) for r in _csv(out / "table6.csv")
            if r["algo"] == "sac" and r["metric"] == "success_rate"} == {2}
    assert "Layout: each algorithm's seeds as one vmapped" in (out / "report.md").read_text()
