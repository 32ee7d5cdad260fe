"""`eahrl reproduce` without training: its plan, its refusals, and its tables and figures
made from made-up evaluation files (means over seeds, intervals, the ablation table). The
reproduction end to end is in test_reproduce_smoke.py (``make test-learning``)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from eahrl.cli import app
from eahrl.experiments.protocol import TEST_ENVS
from eahrl.experiments.reproduce import VARIANTS, protocol_algos

ROWS = protocol_algos() + tuple(VARIANTS)  # the four and the governor row

runner = CliRunner()
SMOKE_SEEDS = ("--seeds", "1")
FIGURES = ("fig5_reward.png", "fig6_success.png", "fig7_energy.png", "energy_vs_planner.png",
           "fig8_mission_E1.png", "fig9_mission_E2.png", "fig10_mission_E3.png",
           "fig11_mission_E4.png", "failure_causes.png")


def _csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _md_rows(path: Path) -> list[list[str]]:
    return _md_rows_text(path.read_text())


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
    assert {unit.args[-1] for unit in plan.eval_units(Path("out"))} == {200}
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

    pending = make_plan("paper", 2, False, only=("eahrl", "sac")).units(Path("out"))
    done = set()
    order = []
    while (unit := _take_ready(pending, done)) is not None:
        order.append(unit.name)
        if unit.name.startswith("train"):  # one worker: each unit ends before the next
            done.add(unit.name)
    # the bare updates of the update-bound limit first, beside the first trainings
    assert order[:4] == ["bare updates", "eval planner", "train eahrl seed 0",
                         "eval eahrl seed 0"]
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


def test_the_report_takes_any_number_of_test_environments(tmp_path):
    """The whole report of a smoke plan with a fifth test environment, from made-up files:
    its Table 6 rows, ablation columns, energy bars and mission figures follow the plan's
    environments; the paper's numbers stay with E1-E4."""
    from dataclasses import replace

    from eahrl import io
    from eahrl.experiments import report
    from eahrl.experiments.reproduce import eval_dir, make_plan, run_dir

    plan = make_plan("smoke", 1, False, only=("eahrl", "sac", "eahrl_no_her"))
    plan = replace(plan, test_envs=(*TEST_ENVS, "E5"))
    assert plan.eval_envs == ("E1", "E2", "E3", "E4", "E5", "recharge", "family", "windy", "gale")
    metrics = {"episodes": 10, "success_rate": 0.5, "collision_rate": 0.5,
               "depletion_rate": 0.0, "avg_reward": 1.0, "energy_per_delivery_wh": 1.0}
    for algo in plan.algos:
        points = report.algo_points(plan, algo)
        io.write_json(run_dir(tmp_path, algo, 0) / "summary.json", {
            "episodes": points[-1], "per_seed": {"0": {
                "evaluations": [{"at_episodes": p, "metrics": metrics} for p in points[:-1]],
                "final": metrics}}})
        io.write_text(run_dir(tmp_path, algo, 0) / "metrics.csv",
                      "episodes,charts/episodes_in_chunk,charts/episodic_return,"
                      "charts/success_rate\n1,1,-3.0,0.0\n2,1,-2.0,0.5\n")
    for algo, seed in [(a, 0) for a in plan.algos] + [("planner", None)]:
        for env in plan.eval_envs:
            io.write_json(eval_dir(tmp_path, algo, seed) / f"{env}.json", metrics)
    for number, env in enumerate(plan.test_envs, start=8):  # kept, not flown
        (tmp_path / f"fig{number}_mission_{env}.png").write_bytes(b"png")
        (tmp_path / f"fig{number}_mission_{env}.json").write_text("{}")

    written = report.write_all(tmp_path, plan, [], command="eahrl reproduce (test)",
                               backend="local", jobs=1, wall_s=1.0, log=lambda line: None)
    assert "fig12_mission_E5.png" in written and "energy_vs_planner.png" in written
    table6 = _csv(tmp_path / "table6.csv")
    assert {r["env"] for r in table6} == set(plan.test_envs)
    e5 = [r for r in table6 if r["env"] == "E5"]
    assert e5 and all(r["paper"] == "n/a" for r in e5)  # the paper has no fifth environment
    assert {r["paper"] for r in table6 if (r["env"], r["algo"], r["metric"])
            == ("E4", "eahrl", "success_rate")} == {"89.4"}
    ablations = (tmp_path / "ablations.md").read_text()
    assert "| row | E1 | E2 | E3 | E4 | E5 | mean E1-E5 | against the full method |" in ablations
    text = (tmp_path / "report.md").read_text()
    assert "test environments: E1, E2, E3, E4, E5;" in text
    assert "- Fig. 12, a mission of E5 flown by the proposed agent (seed 0): " \
           "![](fig12_mission_E5.png)" in text
    assert {row[1] for row in _md_rows(tmp_path / "table6.md")[2:]} == set(plan.test_envs)


def test_one_program_layout_trains_each_rows_seeds_as_one_run():
    from eahrl.experiments.protocol import device_layout, seeds_run_dir
    from eahrl.experiments.reproduce import make_plan

    assert device_layout("cpu") == "processes"
    assert device_layout("gpu") == device_layout("tpu") == "one_program"
    plan = make_plan("paper", 3, False, only=("eahrl", "sac"), layout="one_program")
    out = Path("out")
    units = plan.units(out)
    assert [u.name for u in plan.train_units(out)] == ["train eahrl seeds 0-2",
                                                       "train sac seeds 0-2"]
    assert units[0].name == "bare updates"
    evals = {u.name: u.after for u in plan.eval_units(out)}
    assert evals["eval sac seed 1"] == "train sac seeds 0-2"
    assert plan.training_dirs(out) == [seeds_run_dir(out, "eahrl", (0, 1, 2)),
                                       seeds_run_dir(out, "sac", (0, 1, 2))]
    command = plan.train_command("sac", 1, out)
    assert command[command.index("--seeds") + 1] == "3" and "--cpu-threads" not in command
    assert command[command.index("--seed-layout") + 1] == "vmapped"
    assert command[command.index("--out") + 1] == str(out / "runs" / "sac" / "seeds0-2")
    with pytest.raises(ValueError, match="layout: unknown"):
        make_plan("paper", 3, False, layout="sideways")


def test_the_report_reads_each_seed_of_a_run_of_several_and_its_update_bound(tmp_path):
    """A run of two seeds as one program: the report reads each seed's part of it as a run of
    that seed alone, and the update-bound limit from the bare rates measured beside it."""
    from eahrl import io
    from eahrl.experiments import report
    from eahrl.experiments.protocol import bare_updates_path, seed_run, seeds_run_dir
    from eahrl.experiments.reproduce import make_plan

    plan = make_plan("small", 2, False, only=("sac",), layout="one_program")
    run = seeds_run_dir(tmp_path, "sac", (0, 1))
    io.write_json(run / "unit.json", {"algo": "sac", "seeds": [0, 1]})
    metrics = {"success_rate": 0.5}
    io.write_json(run / "summary.json", {"episodes": 1500, "seeds": [0, 1], "per_seed": {
        str(s): {"steps": steps, "final": metrics, "evaluations": []}
        for s, steps in ((0, 11_000), (1, 21_000))}})
    io.write_text(run / "metrics.csv", "chunk,seed,global_step,episodes\n"
                                       "1,0,4000,10\n1,1,4000,12\n2,0,8000,20\n")
    assert seed_run(tmp_path, "sac", 1) == (run, 1)
    runs = report.load_runs(tmp_path, plan)
    assert [r["episodes"] for r in runs["sac"][0]["metrics"]] == ["10", "20"]
    assert [r["episodes"] for r in runs["sac"][1]["metrics"]] == ["12"]
    assert list(runs["sac"][1]["summary"]["per_seed"]) == ["1"]
    assert "not measured" in report.update_bound_text(tmp_path, plan, runs, 150.0, True, 1)
    io.write_json(bare_updates_path(tmp_path), {"rates": {"sac": {"SAC": 100.0}},
                                                "updates": 1000, "cpu_threads": 1,
                                                "backend": "cpu"})
    # after 1,000 steps of warm-up, one update per vector step of 4 lanes: 2,500 + 5,000
    text = report.update_bound_text(tmp_path, plan, runs, 150.0, True, 1)
    assert "take 75 s at one core" in text and "measured efficiency 0.50" in text
    assert "kept from an earlier" in report.update_bound_text(tmp_path, plan, runs, 150.0,
                                                             False, 1)
