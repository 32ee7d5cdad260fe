"""Why each mission ended: one cause per mission, its leg and end speed, in
every evaluation, on the command line and in the reproduction's report."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import constructed_state
from typer.testing import CliRunner

from eahrl import io, sim
from eahrl.evaluation import END_CAUSES, END_KEYS, FAILURE_CAUSES, evaluate
from eahrl.policies import PLANNER, Policy
from eahrl.rollout import rollout
from eahrl.sim.scenarios import Scenario


def _init(key, state, params):
    return jnp.zeros(())


# full throttle along the heading the mission starts with (towards the middle of the area)
STRAIGHT = Policy("straight", _init, lambda k, s, st, p: (jnp.array([1.0, 0.0]), s))
HOVER = Policy("hover", _init, lambda k, s, st, p: (jnp.array([-1.0, 0.0]), s))


# One batch size and, per policy, one length for the flights below: each rollout program and
# the outcome checks' operations compile once
N = 6


def scenario(**changes) -> Scenario:
    base = dict(name="ends", area_m=200.0, n_obstacles=0, n_targets=3, payloads_g=(25.0,) * 3,
                start=(10.0, 10.0), initial_charge=1.0, max_steps=60)
    return Scenario(**(base | changes))


def check_consistent(result: dict) -> None:
    """Counts add up, rates sum to 1, the old rates agree, and the result is strict JSON."""
    n = result["episodes"]
    counts, rates = result["end_counts"], result["end_causes"]
    assert set(counts) == set(rates) == set(END_CAUSES) == set(result["end_speed_mps"])
    assert sum(counts.values()) == n
    assert sum(rates.values()) == pytest.approx(1.0)
    assert rates["success"] == pytest.approx(result["success_rate"])
    assert rates["obstacle"] + rates["boundary"] == pytest.approx(result["collision_rate"])
    assert rates["depletion"] == pytest.approx(result["depletion_rate"])
    assert rates["timeout"] == pytest.approx(result["timeout_rate"])
    assert set(result["failures_by_leg"]) == set(FAILURE_CAUSES)
    for cause, per_leg in result["failures_by_leg"].items():
        assert sum(per_leg) == counts[cause]
    missions = result["missions"]
    assert len(missions["end"]) == len(missions["leg"]) == len(missions["end_speed_mps"]) == n
    assert {c: missions["end"].count(c) for c in END_CAUSES} == counts
    json.dumps(io.json_safe(result), allow_nan=False)


def ends(result: dict) -> list[str]:
    return result["missions"]["end"]


def test_flying_straight_out_of_the_area_is_a_boundary_exit():
    result = evaluate(STRAIGHT, scenario(), episodes=N, seed=0)
    check_consistent(result)
    assert ends(result) == ["boundary"] * N
    # full speed by the edge (20 m/s after 10 s and 100 m; the diagonal is 269 m)
    assert min(result["missions"]["end_speed_mps"]) > 15.0
    assert result["collision_rate"] == 1.0


def test_flying_straight_through_a_forest_hits_an_obstacle():
    result = evaluate(STRAIGHT, scenario(area_m=400.0, n_obstacles=60), episodes=N, seed=0)
    check_consistent(result)
    assert set(ends(result)) <= {"obstacle", "boundary"}
    assert result["end_counts"]["obstacle"] >= 5, ends(result)  # seeds 0-5: all six
    speeds = [v for e, v in zip(ends(result), result["missions"]["end_speed_mps"],
                                strict=True) if e == "obstacle"]
    assert min(speeds) > 0.0  # the impact speed, not the state's zeroed speed


def test_a_tiny_battery_runs_empty():
    result = evaluate(STRAIGHT, scenario(battery_wh=0.1), episodes=N, seed=0)
    check_consistent(result)
    assert ends(result) == ["depletion"] * N
    assert result["missions"]["leg"] == [0] * N
    assert result["failures_by_leg"]["depletion"] == [N, 0, 0]
    assert 0.0 < result["end_speed_mps"]["depletion"] < 10.0  # within the first few seconds


def test_hovering_until_the_step_limit_is_a_timeout_at_speed_zero():
    # the step limit of the next test's rollout: one hovering program for both
    result = evaluate(HOVER, scenario(max_steps=5), episodes=N, seed=0)
    check_consistent(result)
    assert ends(result) == ["timeout"] * N
    assert result["missions"]["end_speed_mps"] == [0.0] * N
    assert result["failures_by_leg"]["timeout"] == [N, 0, 0]
    assert result["end_speed_mps"]["success"] is None or np.isnan(
        result["end_speed_mps"]["success"])


def test_the_planner_on_an_open_area_succeeds_on_its_last_leg():
    result = evaluate(PLANNER, scenario(n_targets=2, payloads_g=(25.0, 25.0), max_steps=200),
                      episodes=3, seed=0)
    check_consistent(result)
    assert ends(result) == ["success"] * 3
    assert result["missions"]["leg"] == [1, 1, 1]  # the last of the 2 deliveries
    assert result["failures_by_leg"] == {c: [0, 0] for c in FAILURE_CAUSES}


def test_a_rollout_shorter_than_the_step_limit_ends_in_timeout_at_its_last_step():
    from eahrl.evaluation import mission_keys, mission_outcomes

    params = scenario().to_params()
    final, infos = rollout(HOVER, params, mission_keys(0, N), max_steps=5)
    outcomes = mission_outcomes(final, infos)
    assert [END_CAUSES[i] for i in outcomes["end"]] == ["timeout"] * N
    assert not outcomes["timeout"].any()  # not truncated by the simulator


def test_speed_mps_is_the_speed_flown_on_the_step_and_zero_once_frozen(params, jit_step):
    state = constructed_state(params, speed=10.0)
    action = jnp.array([1.0, 0.0])
    _, after, *_, info = jit_step(jax.random.PRNGKey(0), state, action, params)
    assert float(info["speed_mps"]) == pytest.approx(0.5 * (10.0 + float(after.speed)))
    _, _, *_, frozen = jit_step(jax.random.PRNGKey(0), after.replace(done=jnp.array(True)),
                                action, params)
    assert float(frozen["speed_mps"]) == 0.0


def test_an_obstacle_impact_keeps_its_speed_while_the_state_drops_to_zero(params, jit_step):
    state = constructed_state(params, speed=10.0, obstacles=((60.0, 50.0),))
    _, after, _, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                                jnp.array([0.0, 0.0]), params)
    assert bool(terminated) and bool(info["collision"]) and not bool(info["out_of_bounds"])
    assert float(after.speed) == 0.0
    assert float(info["speed_mps"]) == pytest.approx(10.0)


def test_cli_evaluate_prints_the_end_causes():
    from eahrl.cli import app

    runner = CliRunner()
    result = runner.invoke(app, ["evaluate", "--policy", "random", "--scenario", "E2",
                                 "--episodes", "4", "--seed", "3", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert sum(data["end_counts"].values()) == 4 and len(data["missions"]["end"]) == 4
    text = runner.invoke(app, ["evaluate", "--policy", "random", "--scenario", "E2",
                               "--episodes", "4", "--seed", "3"])
    assert text.exit_code == 0, text.output
    assert "ends (share, missions, mean end speed): success" in text.output
    assert "failures by leg" in text.output
    assert "'end'" not in text.output  # the per-mission lists stay out of the table


# --- the report --------------------------------------------------------------------------


def synthetic_eval(ends_of_missions: list[str], old: bool = False) -> dict:
    n = len(ends_of_missions)
    counts = {c: ends_of_missions.count(c) for c in END_CAUSES}
    result = {"episodes": n, "success_rate": counts["success"] / n,
              "collision_rate": (counts["obstacle"] + counts["boundary"]) / n,
              "depletion_rate": counts["depletion"] / n, "timeout_rate": counts["timeout"] / n}
    if not old:
        result.update(end_causes={c: counts[c] / n for c in END_CAUSES}, end_counts=counts,
                      failures_by_leg={c: [counts[c], 0, 0] for c in FAILURE_CAUSES},
                      end_speed_mps={c: 12.0 if counts[c] else None for c in END_CAUSES},
                      missions={"end": ends_of_missions, "leg": [0] * n,
                                "end_speed_mps": [12.0] * n})
    return result


def test_report_draws_the_failure_causes_from_eval_files(tmp_path):
    from eahrl.experiments import report
    from eahrl.experiments.protocol import TEST_ENVS, eval_dir
    from eahrl.experiments.reproduce import make_plan

    plan = make_plan("smoke", 2, False, only=("eahrl", "sac"))
    for algo, seed in [("eahrl", 0), ("eahrl", 1), ("sac", 0), ("sac", 1), ("planner", None)]:
        for env in TEST_ENVS:
            missions = {"eahrl": ["success", "success", "obstacle", "timeout"],
                        "sac": ["boundary", "depletion", "obstacle", "success"],
                        "planner": ["success"] * 4}[algo]
            old = algo == "sac" and seed == 1 and env == "E2"  # written before end causes
            io.write_json(eval_dir(tmp_path, algo, seed) / f"{env}.json",
                          synthetic_eval(missions, old=old))
    evals = report.load_evals(tmp_path, plan)
    shares, notes = report.end_cause_shares(plan, evals)
    assert list(shares) == list(TEST_ENVS)
    assert list(shares["E1"]) == ["eahrl", "sac", "planner"]
    assert shares["E1"]["eahrl"]["success"] == pytest.approx(0.5)
    assert shares["E1"]["sac"]["_seeds"] == 2 and shares["E2"]["sac"]["_seeds"] == 1
    assert notes == ["eval/sac/seed1/E2.json has no end causes (written before they were "
                     "recorded): left out"]
    for env in TEST_ENVS:
        assert sum(v for k, v in shares[env]["sac"].items()
                   if not k.startswith("_")) == pytest.approx(1.0)
    table = report.end_cause_table(shares, notes)
    assert "| E1 | " in table and "obstacle (%)" in table and "Note: eval/sac/seed1" in table
    assert report.failure_causes_figure(tmp_path, shares) == "failure_causes.png"
    assert (tmp_path / "failure_causes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_copes_with_only_old_eval_files(tmp_path):
    from eahrl.experiments import report
    from eahrl.experiments.protocol import TEST_ENVS, eval_dir
    from eahrl.experiments.reproduce import make_plan

    plan = make_plan("smoke", 1, False, only=("sac",))
    for algo, seed in [("sac", 0), ("planner", None)]:
        for env in TEST_ENVS:
            io.write_json(eval_dir(tmp_path, algo, seed) / f"{env}.json",
                          synthetic_eval(["success", "obstacle"], old=True))
    shares, notes = report.end_cause_shares(plan, report.load_evals(tmp_path, plan))
    assert all(cell is None for by_algo in shares.values() for cell in by_algo.values())
    assert len(notes) == 2 * len(TEST_ENVS)
    assert "n/a" in report.end_cause_table(shares, notes)
    report.failure_causes_figure(tmp_path, shares)
    assert (tmp_path / "failure_causes.png").exists()


def test_end_keys_name_the_new_figures():
    result = synthetic_eval(["success"])
    assert set(END_KEYS) <= set(result)
    assert sim.step.__doc__ and "speed_mps" in sim.step.__doc__


def test_the_report_of_a_reproduction_has_the_end_cause_table_and_figure(tmp_path):
    """report.write_all on a synthetic reproduction (files only: nothing trained or flown)."""
    from eahrl.experiments import report
    from eahrl.experiments.protocol import TEST_ENVS, eval_dir, run_dir
    from eahrl.experiments.reproduce import make_plan

    plan = make_plan("smoke", 1, False)
    metrics = dict(synthetic_eval(["success", "obstacle"]), energy_per_delivery_wh=1.0,
                   avg_reward=1.0)
    for algo in plan.algos:
        directory = run_dir(tmp_path, algo, 0)
        points = report.algo_points(plan, algo)
        io.write_json(directory / "summary.json", {"episodes": points[-1], "per_seed": {"0": {
            "evaluations": [{"at_episodes": p, "metrics": metrics} for p in points[:-1]],
            "final": metrics}}})
        io.write_text(directory / "metrics.csv",
                      "episodes,charts/episodes_in_chunk,charts/episodic_return,"
                      "charts/success_rate\n1,1,-3.0,0.0\n2,1,-2.0,0.5\n")
        for env in TEST_ENVS:
            io.write_json(eval_dir(tmp_path, algo, 0) / f"{env}.json", metrics)
    for env in TEST_ENVS:  # an old planner file: no end causes
        io.write_json(eval_dir(tmp_path, "planner", None) / f"{env}.json",
                      dict(synthetic_eval(["success"] * 2, old=True),
                           energy_per_delivery_wh=1.0, avg_reward=2.0))
    for number, env in zip(range(8, 12), TEST_ENVS, strict=True):  # kept, not flown
        (tmp_path / f"fig{number}_mission_{env}.png").write_bytes(b"png")
        (tmp_path / f"fig{number}_mission_{env}.json").write_text("{}")
    lines = []
    written = report.write_all(tmp_path, plan, [], command="eahrl reproduce (test)",
                               backend="local", jobs=1, wall_s=1.0, log=lines.append)
    assert "failure_causes.png" in written
    assert (tmp_path / "failure_causes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (tmp_path / "report.md").read_text()
    assert "## Why the missions ended (test environments)" in text
    assert "![](failure_causes.png)" in text
    assert "| E1 | Planner | n/a |" in text
    assert "Note: eval/planner/E1.json has no end causes" in text
    assert sum("no end causes" in line for line in lines) == len(TEST_ENVS)
