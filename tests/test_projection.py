"""`eahrl reproduce --dry-run`: the expected wall time of a plan from bench figures, on fake
bench files and a fake reference run (no benchmark runs, no training)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from eahrl.cli import app
from eahrl.experiments.projection import (
    BenchFigures,
    core_share,
    expected_steps,
    load_bench,
    project,
    schedule,
    steps_for_episodes,
)
from eahrl.experiments.protocol import (
    BEYOND_PAPER_ENVS,
    TEST_ENVS,
    VARIANTS,
    Budget,
    protocol_algos,
    run_dir,
)
from eahrl.experiments.reproduce import make_plan

ALGOS = protocol_algos()
EVAL_ENVS = TEST_ENVS + BEYOND_PAPER_ENVS  # what every plan's evaluation units fly

runner = CliRunner()
ROWS = [(10, 1000), (20, 2000), (30, 4000), (40, 6000), (50, 8000)]  # (episodes, global_step)


def _bench_json(algo: str, n_envs: int = 4, **changes) -> dict:
    return {"algo": algo, "scenario": "train", "n_envs": n_envs, "env_steps_per_s": 1000.0,
            "compile_s": 20.0, "checkpoint_s": 2.0, "eval_missions": 500, "evaluation_s": 60.0,
            "evaluation_compile_s_jax": 10.0, "load_average_start_end": [0.5, 0.7], **changes}


def _bench_dir(folder: Path, n_envs: int = 4) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for algo in ALGOS:
        (folder / f"{algo}.json").write_text(json.dumps(_bench_json(algo, n_envs)))
    return folder


def _reference(folder: Path, algos=ALGOS, runs=(ROWS, [(e, 2 * g) for e, g in ROWS])) -> Path:
    for algo in algos:
        for seed, rows in enumerate(runs):
            path = folder / algo / f"seed{seed}" / "metrics.csv"
            path.parent.mkdir(parents=True)
            path.write_text("chunk,seed,global_step,episodes,charts/x\n" + "".join(
                f"{i},{seed},{g},{e},0\n" for i, (e, g) in enumerate(rows, 1)))
    return folder


def _figures(n_envs: int = 4) -> dict[str, BenchFigures]:
    return {a: BenchFigures.from_json(_bench_json(a, n_envs), "fake") for a in ALGOS}


def test_steps_within_and_beyond_the_reference():
    assert steps_for_episodes(ROWS, 5) == (500, 200)  # linear from the origin
    assert steps_for_episodes(ROWS, 25) == (3000, 200)
    assert steps_for_episodes(ROWS, 50) == (8000, 200)
    # beyond it: the last 20 % of chunks (one of five here) give 200 steps per episode
    assert steps_for_episodes(ROWS, 70) == (12_000, 200)
    ten = [(10 * i, 100 * i * i) for i in range(1, 11)]  # longer episodes as it learns
    steps, tail = steps_for_episodes(ten, 150)
    assert tail == (10_000 - 6400) / 20  # the last two chunks
    assert steps == 10_000 + 50 * tail


def test_expected_steps_mean_over_seeds_rounded_to_chunks(tmp_path):
    reference = _reference(tmp_path / "ref", algos=("eahrl",))
    budget = Budget(episodes=70, eval_at=(), train_eval_missions=1, test_missions=1, seeds=1,
                    chunk_steps=250, n_envs=4)
    # seed 0: 12,000 steps, seed 1 (twice as long): 24,000; chunks of 1,000 environment steps
    estimate = expected_steps("eahrl", budget, reference, max_steps=500)
    assert (estimate.steps, estimate.steps_per_episode) == (18_000, 300)
    assert "reference eahrl (2 seeds)" == estimate.source
    odd = Budget(episodes=71, eval_at=(), train_eval_missions=1, test_missions=1, seeds=1,
                 chunk_steps=250, n_envs=4)
    assert expected_steps("eahrl", odd, reference, 500).steps == 19_000  # 18,300 rounded up
    # an ablation takes its base algorithm's reference; no reference: the max_steps bound
    assert expected_steps("eahrl_no_her", budget, reference, 500).steps == 18_000
    bound = expected_steps("sac", budget, reference, max_steps=500)
    assert (bound.steps, bound.source) == (35_000, "upper bound")
    assert expected_steps("sac", budget, None, 500).steps == 35_000


def test_schedule_longest_first_and_core_share():
    assert schedule([3, 3, 5, 3, 4], 2) == 10  # 5+3 | 4+3+3: longest first, not optimal (9)
    assert schedule([3, 3, 5, 3, 4], 1) == 18
    assert schedule([3, 3, 5], 8) == 5
    assert schedule([3, 3, 5, 3, 4], 2, in_order=True) == 10  # 3+5 | 3+3+4
    assert schedule([3, 3, 4, 5], 2, in_order=True) == 8  # 3+4 | 3+5
    assert core_share(1, 2) == core_share(2, 2) == 1.0
    assert core_share(4, 2) == 0.5


def test_project_arithmetic(tmp_path):
    reference = _reference(tmp_path / "ref")
    plan = make_plan("small", seeds=2, ablations=False)
    p = project(plan, _figures(), reference, jobs=2, cpus=2, max_steps=500)
    budget = plan.budget
    train = [u for u in p["units"] if u["kind"] == "train"]
    evals = [u for u in p["units"] if u["kind"] == "eval"]
    rows = len(ALGOS) + len(VARIANTS)  # the four and the governor row
    assert len(plan.algos) == rows and len(train) == rows * 2 and len(evals) == rows * 2 + 1
    per_chunk = budget.chunk_steps * budget.n_envs
    steps = math.ceil((8000 + 16_000 + 3 * (budget.episodes - 50) * 200) / 2 / per_chunk) \
        * per_chunk
    eval_s = 10 + budget.train_eval_missions * 50 / 500  # compile once per evaluation
    for u in train:
        assert u["steps"] == steps
        assert u["evaluations"] == len(budget.eval_at) + 1
        assert u["checkpoints"] == math.ceil(budget.episodes / budget.checkpoint_every)
        assert u["seconds"] == pytest.approx(20 + steps / 1000 + u["evaluations"] * eval_s
                                             + u["checkpoints"] * 2)
    mission_s = 50 / 500
    for u in evals[:-1]:
        assert u["seconds"] == pytest.approx(10 + len(EVAL_ENVS) * budget.test_missions
                                             * mission_s)
    assert evals[-1]["algo"] == "planner" and evals[-1]["seconds"] is None
    seconds = [u["seconds"] for u in train], [u["seconds"] for u in evals[:-1]]
    assert p["total_cpu_s"] == pytest.approx(sum(seconds[0]) + sum(seconds[1]))
    # the trainings longest first, then the evaluations onto whichever worker frees up first
    in_turn = sorted(seconds[0], reverse=True) + sorted(seconds[1], reverse=True)
    assert p["wall_s"] == pytest.approx(schedule(in_turn, 2, in_order=True))
    assert p["train_wall_s"] == pytest.approx(schedule(seconds[0], 2))
    assert p["train_wall_s"] + p["eval_wall_s"] == pytest.approx(p["wall_s"])
    assert p["wall_s"] < schedule(seconds[0], 2) + schedule(seconds[1], 2) + 1e-9
    # four workers on two cores: each at half a core
    four = project(plan, _figures(), reference, jobs=4, cpus=2, max_steps=500)
    assert four["wall_s"] == pytest.approx(2 * schedule(in_turn, 4, in_order=True))
    assert four["total_cpu_s"] == pytest.approx(p["total_cpu_s"])
    assert not any("env(s) per seed" in n for n in p["notes"])  # bench at the budget's lanes
    one_lane = dataclasses.replace(plan, budget=dataclasses.replace(budget, n_envs=1))
    flagged = project(one_lane, _figures(), reference, 1, 2, max_steps=500)
    assert sum("env(s) per seed" in n for n in flagged["notes"]) == len(ALGOS)


def test_kept_units_count_nothing(tmp_path):
    out = tmp_path / "out"
    (run_dir(out, "sac", 0)).mkdir(parents=True)
    (run_dir(out, "sac", 0) / "summary.json").write_text("{}")
    folder = out / "eval" / "hac" / "seed0"  # one environment short: only it is flown
    folder.mkdir(parents=True)
    for env in EVAL_ENVS[:-1]:
        (folder / f"{env}.json").write_text("{}")
    plan = make_plan("small", seeds=1, ablations=False)
    p = project(plan, _figures(), None, jobs=1, cpus=2, out=out, max_steps=500)
    kept = [u["unit"] for u in p["units"] if u["status"] == "kept"]
    assert kept == ["train sac seed 0"]
    hac = next(u for u in p["units"] if u["unit"] == "eval hac seed 0")
    assert hac["envs"] == [EVAL_ENVS[-1]]
    assert hac["seconds"] == pytest.approx(10 + plan.budget.test_missions * 50 / 500)
    assert p["total_cpu_s"] == pytest.approx(sum(u["seconds"] or 0 for u in p["units"]))


def test_cli_dry_run_writes_nothing(tmp_path):
    bench, reference = _bench_dir(tmp_path / "bench"), _reference(tmp_path / "ref")
    out = tmp_path / "not" / "there"
    args = ["reproduce", "--budget", "small", "--dry-run", "--bench", str(bench),
            "--reference", str(reference), "--out", str(out), "--jobs", "2"]
    result = runner.invoke(app, args + ["--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["jobs"] == 2 and data["reference"] == str(reference)
    assert len(data["units"]) == 2 * 3 * (len(ALGOS) + len(VARIANTS)) + 1
    assert data["wall_s"] > 0 and data["total_cpu_s"] > 0
    text = runner.invoke(app, args)
    assert text.exit_code == 0, text.output
    assert "expected wall time with --jobs 2" in text.stdout
    assert "train eahrl seed 2" in text.stdout and "eval planner" in text.stdout
    assert not (tmp_path / "not").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    bound = runner.invoke(app, args[:6] + ["--reference", str(empty), "--json"])
    assert bound.exit_code == 0, bound.output
    assert any("upper bound" in n for n in json.loads(bound.stdout)["notes"])


@pytest.mark.parametrize("case", ["missing", "not_json", "no_key", "wrong_algo", "no_folder",
                                  "not_a_number"])
def test_bad_bench_one_line_exit_2(tmp_path, case):
    bench = _bench_dir(tmp_path / "bench")
    path = bench / "hac.json"
    if case == "missing":
        path.unlink()
    elif case == "not_json":
        path.write_text("{ not json")
    elif case == "no_key":
        path.write_text(json.dumps({k: v for k, v in _bench_json("hac").items()
                                    if k != "env_steps_per_s"}))
    elif case == "wrong_algo":
        path.write_text(json.dumps(_bench_json("sac")))
    elif case == "not_a_number":
        path.write_text(json.dumps(_bench_json("hac", compile_s="fast")))
    folder = tmp_path / "nowhere" if case == "no_folder" else bench
    result = runner.invoke(app, ["reproduce", "--budget", "small", "--dry-run", "--bench",
                                 str(folder), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    assert ("hac.json" in lines[0]) != (case == "no_folder"), lines[0]
    assert not (tmp_path / "out").exists()
    with pytest.raises((ValueError, FileNotFoundError)):
        load_bench(folder, make_plan("small", 1, False))


def test_dry_run_options_refused_without_it(tmp_path):
    for extra in (["--bench", str(tmp_path)], ["--reference", str(tmp_path)], ["--json"]):
        result = runner.invoke(app, ["reproduce", "--out", str(tmp_path / "o"), *extra])
        assert result.exit_code == 2, (extra, result.output)
        assert "is for --dry-run" in result.output
    result = runner.invoke(app, ["reproduce", "--dry-run", "--bench", str(tmp_path),
                                 "--reference", str(tmp_path / "none"), "--out",
                                 str(tmp_path / "o")])
    assert result.exit_code == 2 and "--reference" in result.output
    assert not (tmp_path / "o").exists()


def _levels(algo: str) -> dict:
    """A bench file's ``levels``: each level of ``algo`` at 500 bare updates per second."""
    from eahrl.agents.registry import get_algorithm

    config = get_algorithm(algo).build_config()
    return {name: {"bare_updates_per_s": 500.0}
            for name in get_algorithm(algo).updates_per_vector_step(config)}


def test_update_bound_limit_and_projected_efficiency(tmp_path):
    """The training units' updates (after the warm-up, at each level's rate per environment
    step) at the bench's bare rates, over the CPUs, and the expected wall time against it."""
    from eahrl.experiments.protocol import data_protocol

    reference = _reference(tmp_path / "ref")
    plan = make_plan("paper", seeds=1, ablations=False)
    figures = {a: BenchFigures.from_json(_bench_json(a, levels=_levels(a)), "fake")
               for a in ALGOS}
    p = project(plan, figures, reference, jobs=2, cpus=2, max_steps=500)
    rates = {r["algo"]: r for r in data_protocol(plan.budget, plan.algos)}
    expected = 0.0
    for u in (u for u in p["units"] if u["kind"] == "train"):
        row = rates[u["algo"]]
        learning = u["steps"] - row["warmup_env_steps"]
        assert u["updates"] == pytest.approx({k: learning * v for k, v in
                                              row["updates_per_env_step"].items()})
        expected += sum(u["updates"].values()) / 500.0
    assert p["update_cpu_s"] == pytest.approx(expected)
    assert p["update_bound_s"] == pytest.approx(expected / 2)
    assert p["efficiency"] == pytest.approx(expected / 2 / p["wall_s"])
    without = project(plan, _figures(), reference, jobs=2, cpus=2, max_steps=500)
    assert without["update_bound_s"] is None
    assert any("update-bound limit: not computed" in n for n in without["notes"])


def test_paper_dry_run_prints_the_update_bound_limit(tmp_path):
    bench = tmp_path / "bench"
    bench.mkdir()
    for algo in ALGOS:
        (bench / f"{algo}.json").write_text(json.dumps(_bench_json(algo, levels=_levels(algo))))
    args = ["reproduce", "--budget", "paper", "--dry-run", "--bench", str(bench), "--reference",
            str(_reference(tmp_path / "ref")), "--jobs", "2", "--out", str(tmp_path / "none")]
    text = runner.invoke(app, args)
    assert text.exit_code == 0, text.output
    line = next(x for x in text.stdout.splitlines() if x.startswith("update-bound limit"))
    assert "at the bare update rates" in line and "projected efficiency" in line
    data = json.loads(runner.invoke(app, args + ["--json"]).stdout)
    assert data["update_bound_s"] > 0 and 0 < data["efficiency"] < 10
    assert data["update_bound_s"] == pytest.approx(data["update_cpu_s"] / data["cpus"])
