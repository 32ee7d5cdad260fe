"""Scenario presets, TOML files, refusals with one clear line, and generated layouts."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from eahrl import sim
from eahrl.sim.scenarios import PRESETS, Scenario, ScenarioError, load_scenario

# One jitted reset for the file: scenarios with the same static settings share a program, and
# an eager reset compiles one per operation.
_reset = jax.jit(sim.reset)
_reset_many = jax.jit(jax.vmap(sim.reset, in_axes=(0, None)))


def test_presets_match_the_paper():
    assert PRESETS["train"].n_obstacles == 20
    assert PRESETS["train"].payloads_g == (25.0, 25.0, 50.0, 75.0)
    assert PRESETS["train"].start == "corner"
    expected = {"E1": (50, 3), "E2": (30, 3), "E3": (30, 5), "E4": (30, 7)}
    for name, (n_obs, n_tgt) in expected.items():
        s = PRESETS[name]
        assert (s.n_obstacles, s.n_targets) == (n_obs, n_tgt)
        assert s.payloads_g == (25.0,) * n_tgt
        assert s.obstacle_radius_m == 7.0 and s.area_m == 400.0


@pytest.mark.parametrize("overrides, field", [
    ({"n_obstacles": 300}, "n_obstacles"),
    ({"n_obstacles": 80, "obstacle_radius_m": 15.0}, "n_obstacles"),
    ({"payloads_g": (25.0, 25.0)}, "payloads_g"),
    ({"obstacle_radius_m": -1.0}, "obstacle_radius_m"),
    ({"n_targets": 9, "payloads_g": (25.0,) * 9}, "n_targets"),
    ({"battery_wh": 0.0}, "battery_wh"),
    ({"initial_charge": (0.9, 0.5)}, "initial_charge"),
    ({"initial_charge": 1.5}, "initial_charge"),
    ({"start": "middle"}, "start"),
    ({"start": (500.0, 10.0)}, "start"),
    ({"payloads_g": (25.0, 25.0, 50.0, 5000.0)}, "payloads_g"),
    ({"area_m": "big"}, "area_m"),
    ({"n_obstacles": 2.5}, "n_obstacles"),
])
def test_impossible_scenarios_are_refused_naming_the_field(overrides, field):
    with pytest.raises(ScenarioError) as err:
        Scenario(**overrides)
    message = str(err.value)
    assert message.startswith(field) and "\n" not in message


def test_toml_file_round_trip(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(
        'area_m = 300.0\nn_obstacles = 12\nobstacle_radius_m = 6.0\nn_targets = 3\n'
        'payloads_g = [10, 20, 30]\nstart = [20.0, 30.0]\nbattery_wh = 5.0\n'
        'initial_charge = [0.6, 0.9]\n')
    s = load_scenario(path)
    assert s.name == "mine" and s.start == (20.0, 30.0) and s.charge_range == (0.6, 0.9)
    params = s.to_params()
    _, state = _reset(jax.random.PRNGKey(0), params)
    assert int(state.obstacle_mask.sum()) == 12 and int(state.target_mask.sum()) == 3
    np.testing.assert_allclose(np.asarray(state.position), [20.0, 30.0])
    assert 0.6 * 5.0 - 1e-5 <= float(state.battery_wh) <= 0.9 * 5.0 + 1e-5


@pytest.mark.parametrize("text, field", [
    ('n_obstacles = 10\nwind = 3\n', "wind"),
    ('n_targets = 2\npayloads_g = [25]\n', "payloads_g"),
    ('obstacle_radius_m = -7\n', "obstacle_radius_m"),
    ('n_obstacles = = 3\n', "TOML"),
    ('n_targets = 3\npayloads_g = [25, 25, 25]\nmin_targets = 4\n', "min_targets"),
    ('n_obstacles = 10\nmin_obstacles = 11\n', "min_obstacles"),
    ('min_targets = 0\n', "min_targets"),
    ('min_obstacles = 2.5\n', "min_obstacles"),
])
def test_bad_toml_files_get_one_line_naming_the_problem(tmp_path, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert field in str(err.value) and str(path) in str(err.value)


def test_unknown_scenario_name():
    with pytest.raises(ScenarioError, match="neither a preset"):
        load_scenario("E9")


@pytest.mark.parametrize("name", list(PRESETS))
def test_generated_layouts_keep_every_target_reachable(name):
    """200 missions: obstacles apart and off the edge, targets and start clear of obstacles."""
    params = PRESETS[name].to_params()
    keys = jax.random.split(jax.random.PRNGKey(11), 200)
    _, s = _reset_many(keys, params)
    assert bool(s.layout_ok.all())
    counts = np.asarray(s.obstacle_mask.sum(-1))
    low = params.min_obstacles if params.min_obstacles >= 0 else params.n_obstacles
    assert np.all((counts >= low) & (counts <= params.n_obstacles))
    r, gap, clear = params.obstacle_radius_m, params.obstacle_gap_m, params.target_clearance_m
    for i in range(0, 200, 7):
        obs = np.asarray(s.obstacles[i])[np.asarray(s.obstacle_mask[i])]
        tgt = np.asarray(s.targets[i])[np.asarray(s.target_mask[i])]
        start = np.asarray(s.position[i])
        if len(obs):
            d = np.linalg.norm(obs[:, None] - obs[None], axis=-1) + np.eye(len(obs)) * 1e9
            assert d.min() >= 2 * r + gap - 1e-3
            assert obs.min() >= r + gap - 1e-3 and obs.max() <= params.area_m - r - gap + 1e-3
            for p in np.vstack([tgt, start[None]]):
                assert np.linalg.norm(obs - p, axis=-1).min() - r >= clear - 1e-3
        assert len({tuple(t) for t in tgt.round(3)}) == len(tgt)


def test_mission_counts_span_the_bounds_and_fixed_counts_keep_their_layouts():
    """min_targets / min_obstacles: every count in the range occurs; fixed counts (the test
    presets) draw exactly the layouts they drew before the range existed."""
    wide = PRESETS["train-wide"].to_params()
    keys = jax.random.split(jax.random.PRNGKey(5), 400)
    _, s = _reset_many(keys, wide)
    targets = np.asarray(s.target_mask.sum(-1))
    assert set(targets) == set(range(3, 9))
    obstacles = np.asarray(s.obstacle_mask.sum(-1))
    assert obstacles.min() >= 20 and obstacles.max() <= 60 and len(set(obstacles)) > 30
    # Unserved payloads: only the drawn targets carry one.
    assert np.all(np.asarray(s.payloads_kg)[~np.asarray(s.target_mask)] == 0)
    fixed = PRESETS["E4"].to_params()
    same = fixed.replace(min_targets=-1, min_obstacles=-1)
    a = _reset(jax.random.PRNGKey(3), fixed)[1]
    b = _reset(jax.random.PRNGKey(3), same)[1]
    assert np.array_equal(np.asarray(a.obstacles), np.asarray(b.obstacles))
    assert np.array_equal(np.asarray(a.targets), np.asarray(b.targets))

