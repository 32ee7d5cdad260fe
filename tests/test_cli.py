"""The command line: figures and JSON come out, bad input gets one line and exit status 2."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from eahrl.cli import app

runner = CliRunner()


def test_help_lists_the_commands():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("demo", "render", "evaluate", "bench"):
        assert command in result.output


def test_evaluate_json_has_the_metrics():
    result = runner.invoke(app, ["evaluate", "--policy", "random", "--scenario", "E2",
                                 "--episodes", "6", "--seed", "3", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    for key in ("success_rate", "collision_rate", "depletion_rate", "avg_reward",
                "energy_per_delivery_wh", "mean_path_length_m", "mean_mission_time_s"):
        assert key in data
    assert data["episodes"] == 6
    rates = data["success_rate"] + data["collision_rate"] + data["depletion_rate"]
    assert rates + data["timeout_rate"] == 1.0  # every mission ends one way


def test_render_writes_a_png(tmp_path):
    out = tmp_path / "m.png"
    result = runner.invoke(app, ["render", "--scenario", "E1", "--seed", "3", "--policy",
                                 "planner", "--out", str(out), "--json"])
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(result.output)["outcome"] == "success"


def test_bad_input_gets_one_line_and_status_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("n_targets = 3\npayloads_g = [25]\n")
    for args in (["evaluate", "--scenario", "E9"],
                 ["evaluate", "--scenario", str(bad)],
                 ["evaluate", "--policy", "pilot"],
                 ["evaluate", "--episodes", "0"],
                 ["bench", "env", "--batch-sizes", "a,b"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        lines = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert len(lines) == 1, (args, result.output)


def test_bench_env_json_fields():
    # one batch size: each size is a program of its own to compile
    result = runner.invoke(app, ["bench", "env", "--batch-sizes", "8", "--scan-steps", "10",
                                 "--gym-steps", "20", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert {"batched_steps_per_s", "gym_steps_per_s", "batch_size", "sweep"} <= set(data)
    assert data["batch_size"] == 8 and data["batched_steps_per_s"] > 0


def test_bootstrap_interval_brackets_the_mean_and_is_reproducible():
    import numpy as np

    from eahrl.evaluation import bootstrap_ci95

    values = np.random.default_rng(1).random(300) < 0.3
    low, high = bootstrap_ci95(values)
    assert low < values.mean() < high and high - low < 0.15
    assert bootstrap_ci95(values) == [low, high]
    assert bootstrap_ci95(np.ones(10)) == [1.0, 1.0]


def _no_agents(tmp_path, monkeypatch):
    """No shipped and no exported agent: what a demo without --pretrained meets then."""
    from eahrl.agents import loading

    monkeypatch.setattr(loading, "AGENTS_DIR", tmp_path / "no_shipped_agents")
    monkeypatch.setenv("EAHRL_AGENTS_DIR", str(tmp_path / "no_user_agents"))


def test_demo_without_a_shipped_agent_says_so_and_flies_the_planner(tmp_path, monkeypatch):
    _no_agents(tmp_path, monkeypatch)
    result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--scenario", "E2",
                                 "--seed", "4"])
    assert result.exit_code == 0, result.output
    notices = [line for line in result.output.splitlines() if "planner flies instead" in line]
    assert len(notices) == 1, result.output
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["policy"] == "planner" and metrics["seed"] == 4 and metrics["scenario"] == "E2"
    assert metrics["pretrained"] is None
    assert (tmp_path / "mission.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_draws_a_fresh_mission_each_time(tmp_path, monkeypatch):
    _no_agents(tmp_path, monkeypatch)
    seeds = set()
    for i in range(2):
        result = runner.invoke(app, ["demo", "--out", str(tmp_path / str(i))])
        assert result.exit_code == 0, result.output
        seeds.add(json.loads((tmp_path / str(i) / "metrics.json").read_text())["seed"])
    assert len(seeds) == 2


def test_json_output_is_strict_json_even_when_a_figure_is_undefined():
    # the random policy delivers nothing: energy per delivery is undefined (null, not NaN);
    # as many missions as test_evaluate_json_has_the_metrics flies, so its programs serve
    result = runner.invoke(app, ["evaluate", "--policy", "random", "--scenario", "E1",
                                 "--episodes", "6", "--seed", "0", "--json"])
    assert result.exit_code == 0, result.output

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    data = json.loads(result.output, parse_constant=refuse)
    assert data["success_rate"] == 0.0 and data["energy_per_delivery_wh"] is None


def test_evaluation_sizes_and_seeds_are_bounded_before_any_flight():
    for args, message in ((["--episodes", "99999999999999999999"],
                           "error: --episodes: must be between 1 and 1,000,000"),
                          (["--episodes", "10", "--seed", "-3"], "error: --seed: missions -3"),
                          (["--episodes", "10", "--seed", str(2**32 - 5)],
                           f"error: --seed: missions {2**32 - 5} .. {2**32 + 4} must lie")):
        result = runner.invoke(app, ["evaluate", "--policy", "random", *args])
        assert result.exit_code == 2 and result.output.startswith(message), result.output
    result = runner.invoke(app, ["render", "--policy", "random", "--seed", str(2**32)])
    assert result.exit_code == 2 and "error: --seed: missions" in result.output


def test_version_prints_the_packages_version():
    import tomllib
    from pathlib import Path

    import eahrl

    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"eahrl {eahrl.__version__}"
    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert project["project"]["version"] == eahrl.__version__
    assert (Path(eahrl.__file__).parent / "py.typed").exists()
