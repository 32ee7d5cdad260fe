"""Adding an algorithm is one module and one registry line: a toy registered here, and nowhere
else, trains, benches, evaluates, is listed by `eahrl train --help` and is a row of the
reproduction's plan.

The toy is flat SAC's loop under a record of its own: nothing of the algorithm is new, so
what is tested is the registration alone. Its programs are those of ``TINY_TRAIN``'s flat SAC
run and of ``test_bench_train.py``'s flat SAC benchmark, so they come from the compilation
cache.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import TINY_TRAIN
from typer.testing import CliRunner

from eahrl.agents import registry, sac
from eahrl.agents.algorithm import Algorithm
from eahrl.agents.two_level import run_from_description
from eahrl.cli import app
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelTrainer, make_train
from eahrl.rl.sac import SACConfig
from eahrl.sim.scenarios import load_scenario

runner = CliRunner()


# --- the toy algorithm's module ----------------------------------------------------------------


@dataclass(frozen=True)
class ToyConfig:
    """Flat SAC's settings under another algorithm's name."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyperparameters."""


def make_trainer(config: ToyConfig, scenario: str, loop: LoopConfig) -> SingleLevelTrainer:
    task = sac.flat_task(load_scenario(scenario), loop.eval_episodes, loop.eval_seed)
    return make_train(config, task, loop, algo="toy")


def from_description(build: dict) -> SingleLevelTrainer:
    scenario, loop = run_from_description(build)
    task = sac.flat_task(scenario, loop.eval_episodes, loop.eval_seed)
    return make_train(TOY.config_from_dict(build["config"], "config."), task, loop, algo="toy")


TOY = Algorithm(
    name="toy", label="Toy", summary="a toy: flat SAC's loop under a record of its own",
    config_type=ToyConfig, make_trainer=make_trainer, from_description=from_description,
    options=sac.SAC_OPTIONS, in_protocol=True)


# --- its one registry line, for this file only --------------------------------------------------


@pytest.fixture(scope="module", autouse=True)
def toy_registered():
    """The registry with the toy as its last line while this file runs, as it was after."""
    before = dict(registry.ALGORITHMS)
    registry.ALGORITHMS["toy"] = TOY
    try:
        yield TOY
    finally:
        registry.ALGORITHMS.clear()
        registry.ALGORITHMS.update(before)


TOY_TRAIN = [a if a != "sac" else "toy" for a in TINY_TRAIN]
BENCH = ["bench", "train", "--algo", "toy", "--scenario", "E1", "--chunks", "1",
         "--chunk-steps", "100", "--n-envs", "1", "--buffer-size", "500", "--eval-missions", "0",
         "--set", "sac.hidden=8", "--set", "sac.learning_starts=50", "--quiet"]
"""The programs of `test_bench_train.py`'s flat SAC benchmark, one chunk of them, for the toy."""


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("toy") / "run"
    result = runner.invoke(app, [*TOY_TRAIN, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_the_toy_trains_through_the_cli(toy_run):
    config = json.loads((toy_run / "config.json").read_text())
    assert config["algo"] == "toy"
    summary = json.loads((toy_run / "summary.json").read_text())
    assert summary["algo"] == "toy" and summary["total_steps"] == 200
    assert summary["train_config"]["sac"]["hidden"] == [8]
    with (toy_run / "metrics.csv").open() as f:
        rows = f.read().splitlines()
    assert len(rows) == 3  # the header and one row per chunk


def test_the_toy_evaluates_from_its_run(toy_run):
    result = runner.invoke(app, ["evaluate", "--checkpoint", str(toy_run), "--scenario", "E1",
                                 "--episodes", "2", "--json"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.stdout)
    assert figures["episodes"] == 2 and 0.0 <= figures["success_rate"] <= 1.0


def test_the_toy_benches_its_one_level():
    from eahrl.bench.train import summary_table

    result = runner.invoke(app, [*BENCH, "--json"])
    assert result.exit_code == 0, result.output
    figures = json.loads(result.stdout)
    # the record names no levels: the default, a single-level loop's one SAC
    assert figures["algo"] == "toy" and list(figures["levels"]) == ["SAC"]
    assert figures["env_steps"] == 100 and figures["levels"]["SAC"]["loop_updates"] == 51
    assert figures["eval_missions"] == 0
    table = summary_table(figures)  # what `bench train` prints without --json
    assert table.startswith("toy on E1: 1 chunks x 100 steps x 1 env(s)")


def _help_text(*args: str) -> str:
    """A command's help as one line of words (the boxes and the wrapping taken out)."""
    result = runner.invoke(app, [*args, "--help"])
    assert result.exit_code == 0, result.output
    return " ".join(re.sub("[│╭╮╰╯─]", " ", result.output).split())


def test_train_help_and_bench_help_name_the_toy():
    listed = _help_text("train")
    assert "registry (listed below): eahrl, hac, sac, sac_her, toy." in listed
    assert "toy: a toy: flat SAC's loop under a record of its own." in listed
    assert "registry: eahrl, hac, sac, sac_her, toy." in _help_text("bench", "train")


def test_the_toy_is_a_row_of_the_smoke_reproductions_plan(tmp_path):
    from eahrl.experiments.protocol import data_protocol, train_command
    from eahrl.experiments.reproduce import make_plan

    plan = make_plan("smoke", 1, False)
    assert plan.algos[:5] == ("eahrl", "hac", "sac", "sac_her", "toy")
    names = [unit.name for unit in plan.units(tmp_path)]
    assert "train toy seed 0" in names and "eval toy seed 0" in names
    command = train_command("toy", 0, plan.budget, tmp_path)
    assert command[:4] == ["eahrl", "train", "--algo", "toy"]
    (row,) = [r for r in data_protocol(plan.budget) if r["algo"] == "toy"]
    assert set(row["updates_per_env_step"]) == {"SAC"}
    # the dry run projects its units from bench figures (the toy's would be measured as above)
    bench = tmp_path / "bench"
    bench.mkdir()
    for algo in plan.algos[:5]:
        (bench / f"{algo}.json").write_text(json.dumps({
            "algo": algo, "scenario": "train", "n_envs": 1, "env_steps_per_s": 1000.0,
            "compile_s": 20.0, "checkpoint_s": 2.0, "eval_missions": 10, "evaluation_s": 6.0}))
    result = runner.invoke(app, ["reproduce", "--budget", "smoke", "--seeds", "1", "--dry-run",
                                 "--bench", str(bench), "--out", str(tmp_path / "out"),
                                 "--json"])
    assert result.exit_code == 0, result.output
    units = {u["unit"] for u in json.loads(result.stdout)["units"]}
    assert {"train toy seed 0", "eval toy seed 0"} <= units
