"""Families of missions: seeded draws within the ranges, validation like a scenario's, missions
flown with their own params in one batch as each would fly alone, and the per-cell report."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from eahrl.evaluation import mission_keys, mission_outcomes
from eahrl.family_evaluation import BINS, evaluate_family, grid_edges
from eahrl.policies import get_policy
from eahrl.rollout import rollout, stack_params
from eahrl.sim.family import FAMILIES, Family, family_from_dict, load_family
from eahrl.sim.scenarios import PRESETS, ScenarioError

FAMILY = FAMILIES["family"]


def test_draws_are_seeded_within_the_ranges_and_vary():
    draws = [FAMILY.draw(seed) for seed in range(200)]
    assert [FAMILY.draw(seed) for seed in range(5)] == draws[:5]
    for s in draws:
        assert FAMILY.obstacles[0] <= s.n_obstacles <= FAMILY.obstacles[1]
        assert FAMILY.targets[0] <= s.n_targets <= FAMILY.targets[1]
        assert FAMILY.obstacle_radius_m[0] <= s.obstacle_radius_m <= FAMILY.obstacle_radius_m[1]
        assert all(FAMILY.payload_g[0] <= p <= FAMILY.payload_g[1] for p in s.payloads_g)
        assert FAMILY.initial_charge[0] <= s.initial_charge <= FAMILY.initial_charge[1]
    assert len({s.n_targets for s in draws}) == 8  # every count of 1-8 is drawn
    assert len({tuple(s.start) for s in draws}) == 4  # a station in each corner
    assert min(s.n_obstacles for s in draws) < 15 and max(s.n_obstacles for s in draws) > 58


def test_the_family_preset_is_wider_than_train():
    train = PRESETS["train"]
    assert FAMILY.obstacles[0] < train.n_obstacles < FAMILY.obstacles[1]
    assert FAMILY.targets[0] < train.n_targets < FAMILY.targets[1]
    assert FAMILY.initial_charge[0] < train.charge_range[0]
    assert FAMILY.obstacle_radius_m[0] < train.obstacle_radius_m < FAMILY.obstacle_radius_m[1]


@pytest.mark.parametrize("data, named", [
    ({"obstacles": [30, 10]}, "obstacles: range [30, 10] has low above high"),
    ({"targets": [1, 2.5]}, "targets: expected two integers"),
    ({"payload_g": "heavy"}, "payload_g: expected a [low, high] range"),
    ({"initial_charge": [0.0, 1.0]}, "initial_charge"),
    ({"station": "roof"}, "station: expected one of corner, edge, anywhere"),
    ({"obstacles": [10, 90]}, "n_obstacles: must be between 0 and 80"),
    ({"payload_g": [25, 2000]}, "more than the motors can lift"),
    ({"wind": 3}, "unknown key 'wind'"),
])
def test_a_bad_family_is_refused_with_one_line_naming_it(data, named):
    with pytest.raises(ScenarioError, match=re.escape(named)) as info:
        family_from_dict(data, source="f.toml")
    assert str(info.value).startswith("f.toml: ") and "\n" not in str(info.value)


def test_a_family_file_loads_and_a_missing_one_is_named(tmp_path):
    path = tmp_path / "sparse.toml"
    path.write_text('obstacles = [0, 5]\ntargets = [2, 3]\nstation = "anywhere"\n')
    family = load_family(str(path))
    assert family == Family(name="sparse", obstacles=(0, 5), targets=(2, 3), station="anywhere")
    with pytest.raises(ScenarioError, match="neither a preset"):
        load_family(str(tmp_path / "absent.toml"))


def test_stations_on_an_edge_or_anywhere_lie_inside_the_area():
    for where in ("edge", "anywhere"):
        family = Family(station=where)
        for seed in range(50):
            x, y = family.draw(seed).start
            assert 10.0 <= x <= 390.0 and 10.0 <= y <= 390.0
            if where == "edge":
                assert min(x, y, 400 - x, 400 - y) == pytest.approx(10.0)


def test_missions_with_their_own_params_fly_in_one_batch_as_each_alone():
    policy = get_policy("random")
    seeds = [7, 8, 9]
    scenarios = [FAMILY.draw(s) for s in seeds]
    final, infos = rollout(policy, stack_params([s.to_params() for s in scenarios]),
                           mission_keys(seeds[0], 3), per_mission=True)
    together = mission_outcomes(final, infos)
    for i, (seed, scenario) in enumerate(zip(seeds, scenarios, strict=True)):
        alone = mission_outcomes(*rollout(policy, scenario.to_params(), mission_keys(seed, 1)))
        assert together["end"][i] == alone["end"][0]
        assert together["energy_wh"][i] == pytest.approx(alone["energy_wh"][0], rel=1e-5)
        assert together["n_targets"][i] == scenario.n_targets


def test_the_family_report_counts_every_mission_once_in_its_cell():
    result = evaluate_family(get_policy("random"), FAMILY, 12, seed=40,
                             planner=get_policy("planner"))
    assert result["episodes"] == 12 and len(result["missions"]) == 12
    assert sum(c["episodes"] for c in result["cells"]) == 12
    assert result["planner"]["success_rate"] == 1.0  # the planner serves all of them
    edges = grid_edges(FAMILY)
    for record in result["missions"]:
        assert record["planner_end"] == "success"
        assert FAMILY.draw(record["seed"]).n_targets == record["targets"]
    for cell in result["cells"]:
        assert all(0 <= b < BINS for b in cell["bin"])
    assert len(edges["obstacles"]) == BINS + 1
    json.dumps(result)  # a plain JSON document (the CLI writes it with --json)
    assert np.isfinite(result["planner"]["energy_per_delivery_wh"])


@pytest.mark.parametrize("args, message", [
    (["--family", "family", "--scenario", "E1"], "give --scenario or --family, not both"),
    (["--figure", "x.png"], "--figure: only with --family"),
    (["--family", "nowhere.toml"], "family 'nowhere.toml': neither a preset (family) nor an "
                                   "existing file"),
    (["--family", "family", "--episodes", "0"], "--episodes: must be between 1"),
])
def test_evaluate_family_refuses_bad_input_in_one_line(args, message):
    from typer.testing import CliRunner

    from eahrl.cli import app

    result = CliRunner().invoke(app, ["evaluate", *args])
    assert result.exit_code == 2
    assert message in result.output and len(result.output.strip().splitlines()) == 1
