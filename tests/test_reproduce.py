"""`eahrl reproduce --budget smoke` end to end (once for the module), resume, shipped agents, Ray.

The smoke reproduction trains every algorithm for two short episodes, on one seed (the
tables' means over several seeds are checked on made-up evaluations below: a second seed
here cost the suite a unit process per row and nothing it checks), so nothing is learned;
what is checked is that every table and figure is there with content for every algorithm and
environment, that a second call keeps everything, and that an agent survives the export to
the shipped format unchanged.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from eahrl.cli import app
from eahrl.experiments.protocol import RECHARGE_ENVS, TEST_ENVS
from eahrl.experiments.reproduce import ALGOS, VARIANTS, run_dir

ROWS = ALGOS + tuple(VARIANTS)  # the four and the governor row

runner = CliRunner()
SMOKE_SEEDS = ("--seeds", "1")
FIGURES = ("fig5_reward.png", "fig6_success.png", "fig7_energy.png", "energy_vs_planner.png",
           "fig8_mission_E1.png", "fig9_mission_E2.png", "fig10_mission_E3.png",
           "fig11_mission_E4.png", "failure_causes.png")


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


def _csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _md_rows(path: Path) -> list[list[str]]:
    return _md_rows_text(path.read_text())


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
    # the recharge column: every algorithm and the planner flew it
    for algo in ROWS:
        assert (smoke / "eval" / algo / "seed0" / f"{RECHARGE_ENVS[0]}.json").exists()
    report = (smoke / "report.md").read_text()
    section = report.split("## Missions that need a recharge", 1)[1].split("\n## ", 1)[0]
    assert "| recharge | Planner |" in section and "Proposed HRL" in section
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


def test_bad_input_one_line(tmp_path):
    for args in (["reproduce", "--budget", "huge", "--out", str(tmp_path)],
                 ["reproduce", "--backend", "slurm", "--out", str(tmp_path)],
                 ["reproduce", "--jobs", "0", "--out", str(tmp_path)],
                 ["reproduce", "--address", "x:1", "--out", str(tmp_path)],
                 ["evaluate", "--pretrained", "no_such_agent"],
                 ["export-agent", "--checkpoint", str(tmp_path / "none"), "--name", "x"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert len(lines) == 1, (args, result.output)
    assert "smoke, small, paper" in runner.invoke(app, ["reproduce", "--budget", "huge"]).output


@pytest.mark.parametrize("algo", ALGOS)
def test_export_round_trip_same_actions(smoke, tmp_path, algo):
    """The shipped format (actor parameters only) flies exactly as the training checkpoint."""
    import jax

    from eahrl.agents.loading import export_agent, load_agent, load_pretrained
    from eahrl.evaluation import mission_keys
    from eahrl.rollout import rollout
    from eahrl.sim.scenarios import load_scenario

    source = run_dir(smoke, algo, 0)
    folder = export_agent(source, f"t_{algo}", agents_dir=tmp_path)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "params.msgpack"]
    assert (folder / "params.msgpack").stat().st_size < 5_000_000  # no replay buffer
    before, _ = load_agent(source)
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


def test_ray_backend_gives_the_same_tables(smoke, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray"
    # The suite's compile cache (inherited) holds the local run's programs: the same
    # computation, without paying compilation again.
    _eahrl("reproduce", "--budget", "smoke", "--out", str(out), "--backend", "ray",
           *SMOKE_SEEDS, "--jobs", "2")
    for name in ("table5.csv", "table6.csv"):
        assert (out / name).read_text() == (smoke / name).read_text(), name


def test_only_picks_rows_in_the_protocols_order():
    from eahrl.experiments.reproduce import ABLATIONS, make_plan

    plan = make_plan("small", 3, False, only=("eahrl_no_margin", "eahrl", "eahrl_no_her"))
    assert plan.algos == ("eahrl", "eahrl_no_her", "eahrl_no_margin")  # the full method leads
    assert make_plan("small", 1, True).algos == ROWS + tuple(ABLATIONS)
    for bad in (("eahrl", "no_such_row"), ()):
        with pytest.raises(ValueError, match="--only"):
            make_plan("small", 1, False, only=bad)
    result = runner.invoke(app, ["reproduce", "--only", "eahrl,nope", "--dry-run"])
    assert result.exit_code == 2 and "nope" in result.output
    # the evaluation units fly the plan's missions, not the named budget's
    plan = make_plan("small", 1, False, only=("eahrl",), test_missions=200)
    assert plan.budget.test_missions == 200 and plan.budget.episodes == 1500
    assert {task.args[-1] for task in plan.eval_tasks(Path("out"))} == {200}
    with pytest.raises(ValueError, match="--test-missions"):
        make_plan("small", 1, False, test_missions=0)


def test_every_row_has_a_colour_of_its_own():
    """The figures tell rows apart by colour only; the planner alone is gray."""
    from eahrl.experiments.report import color
    from eahrl.experiments.reproduce import ABLATIONS

    rows = ROWS + tuple(ABLATIONS)
    colours = [color(row) for row in rows]
    assert len(set(colours)) == len(rows), dict(zip(rows, colours, strict=True))
    assert "tab:gray" not in colours and color("planner") == "tab:gray"


def test_each_agent_is_evaluated_as_soon_as_it_is_trained():
    from eahrl.experiments.reproduce import _take_ready, make_plan

    pending = make_plan("paper", 2, False, only=("eahrl", "sac")).tasks(Path("out"))
    done = set()
    order = []
    while (task := _take_ready(pending, done)) is not None:
        order.append(task.name)
        if task.name.startswith("train"):  # one worker: each unit ends before the next
            done.add(task.name)
    assert order[:3] == ["eval planner", "train eahrl seed 0", "eval eahrl seed 0"]
    for name in order:
        if name.startswith("train"):
            evaluation = "eval" + name[len("train"):]
            assert order[order.index(name) + 1] == evaluation, order
    assert not pending


def _made_up_evals(out: Path, rows, seeds, success) -> None:
    """Evaluation files as the reproduction writes them: ``success[algo] + 0.02 * seed`` on
    every test environment, the planner at 1.0, every agent at 1.5 x the planner's energy."""
    from eahrl.experiments.reproduce import eval_dir

    for algo, seed in [(a, s) for a in rows for s in seeds] + [("planner", None)]:
        for j, env in enumerate(TEST_ENVS):
            rate = 1.0 if algo == "planner" else success[algo] + 0.02 * (seed or 0)
            energy = 1.0 + 0.1 * j
            result = {"episodes": 10, "success_rate": rate, "collision_rate": 1.0 - rate,
                      "depletion_rate": 0.0,
                      "energy_per_delivery_wh": energy * (1.0 if algo == "planner" else 1.5)}
            eval_dir(out, algo, seed).mkdir(parents=True, exist_ok=True)
            (eval_dir(out, algo, seed) / f"{env}.json").write_text(json.dumps(result))


def test_table6_means_over_seeds(tmp_path):
    """Table 6 on made-up evaluations of two seeds: the mean over seeds, their count, an
    interval around the mean, and the planner as it is."""
    from eahrl.experiments import report
    from eahrl.experiments.reproduce import make_plan

    plan = make_plan("smoke", 2, False, only=("sac", "hac"))
    _made_up_evals(tmp_path, plan.algos, plan.seeds, {"sac": 0.6, "hac": 0.3})
    report.table6(tmp_path, plan, report.load_evals(tmp_path, plan))
    rows = {(r["algo"], r["metric"], r["env"]): r for r in _csv(tmp_path / "table6.csv")}
    for env in TEST_ENVS:
        for algo, mean in (("sac", 0.61), ("hac", 0.31)):
            row = rows[(algo, "success_rate", env)]
            assert int(row["n_seeds"]) == 2 and float(row["mean"]) == pytest.approx(mean)
            assert float(row["ci95_low"]) <= mean <= float(row["ci95_high"])
            energy = rows[(algo, "energy_vs_planner", env)]
            assert float(energy["mean"]) == pytest.approx(1.5)
        assert float(rows[("planner", "success_rate", env)]["mean"]) == 1.0
    assert "mean over 2 seeds" in (tmp_path / "table6.md").read_text()


def test_ablation_table_reads_each_rows_evaluations(tmp_path):
    """The ablation study's table on made-up evaluation files: its rows, means over seeds and
    environments, energy over the planner's, and differences from the full method."""
    from eahrl.experiments import report
    from eahrl.experiments.reproduce import make_plan

    rows = ("eahrl", "eahrl_no_margin", "eahrl_plus_governor")
    plan = make_plan("smoke", 2, False, only=rows)
    _made_up_evals(tmp_path, rows, plan.seeds,
                   {"eahrl": 0.9, "eahrl_no_margin": 0.5, "eahrl_plus_governor": 0.9})
    evals = report.load_evals(tmp_path, plan)
    text = report.ablation_table(tmp_path, plan, evals)
    section = text.split("### success (%)", 1)[1].split("###", 1)[0]
    body = _md_rows_text(section)[2:]
    assert [r[0] for r in body] == ["Proposed HRL", "HRL w/o safety margin",
                                    "HRL + governor alone"]
    assert body[0][1:6] == ["91.0"] * 5 and body[1][1:6] == ["51.0"] * 5  # seeds 0.9, 0.92
    assert body[1][6] == "-40.0" and body[2][6] in ("+0.0", "-0.0")
    energy = _md_rows_text(text.split("### energy / planner's", 1)[1])[2:]
    assert all(r[1:6] == ["1.5"] * 5 for r in energy)
    assert "margin_floor=0" in text and (tmp_path / "ablations.md").exists()
    assert {r["algo"] for r in _csv(tmp_path / "ablations.csv")} == set(rows)
    assert report.ablation_table(tmp_path, make_plan("smoke", 2, False, only=("eahrl",)),
                                 evals) is None  # no ablation rows: no table


def _md_rows_text(text: str) -> list[list[str]]:
    lines = [line for line in text.splitlines() if line.startswith("|")]
    return [[c.strip() for c in line.strip("|").split("|")] for line in lines]
