"""Contracts at the edges: what the Gymnasium faces and the core refuse or report, and the
scenario values that must stay physical. Nothing may be lost or silently wrong.

The tests pin two groups of cases:
1. the env contract (bad actions refused; steps after the end as Gymnasium's envs do them;
   the core's action-shape check);
2. scenario validation where the values are physical.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import VECTOR_LANES
from typer.testing import CliRunner

from eahrl import sim
from eahrl.envs import SarDeliveryEnv, SarDeliveryVectorEnv
from eahrl.sim.scenarios import PRESETS, Scenario, ScenarioError, load_scenario, with_overrides

# ---------------------------------------------------------------------------------------------
# 1. Bad actions are refused, with one line naming the problem.
# ---------------------------------------------------------------------------------------------

NOT_FINITE = [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 0.5], [np.nan, np.nan]]


@pytest.fixture(scope="module")
def env():
    return SarDeliveryEnv("E1")


@pytest.mark.parametrize("action", NOT_FINITE)
def test_single_env_refuses_a_nan_or_infinite_action(env, action):
    """Case 1: unchecked, a NaN action would make position, battery and reward NaN for the
    episode."""
    env.reset(seed=0)
    before = env.state
    with pytest.raises(ValueError, match="finite") as err:
        env.step(np.asarray(action, np.float32))
    assert "\n" not in str(err.value) and str(err.value).startswith("action")
    # Refused, not half-applied: the mission is untouched and flies on normally.
    for a, b in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(env.state),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    obs, reward, *_ = env.step(np.zeros(2, np.float32))
    assert np.isfinite(reward) and np.all(np.isfinite(obs["observation"]))


@pytest.mark.parametrize("action", [np.zeros(3), np.zeros((1, 2)), np.zeros(1), np.float32(0.5),
                                    [[0.1, 0.2], [0.3, 0.4]]])
def test_single_env_refuses_a_wrong_shaped_action(env, action):
    """Case 1: unchecked, (1, 2) would be silently reshaped; (3,) and scalars would fail deep
    inside NumPy."""
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)") as err:
        env.step(action)
    assert "\n" not in str(err.value) and str(err.value).startswith("action")


def test_single_env_refuses_non_numbers(env):
    env.reset(seed=0)
    with pytest.raises(ValueError) as err:
        env.step(["fast", "left"])
    assert "\n" not in str(err.value) and str(err.value).startswith("action")


def test_a_huge_but_finite_action_is_still_flown_as_full_command(env):
    """Only NaN and infinity are refused: a finite command out of [-1, 1] is clipped, as ever."""
    env.reset(seed=3)
    obs_big, r_big, *_ = env.step(np.array([1e300, -1e300]))
    env.reset(seed=3)
    obs_one, r_one, *_ = env.step(np.array([1.0, -1.0], np.float32))
    np.testing.assert_array_equal(obs_big["observation"], obs_one["observation"])
    assert r_big == r_one


@pytest.fixture(scope="module")
def venv():
    return SarDeliveryVectorEnv(VECTOR_LANES, "E1")


def test_vector_env_refuses_a_nan_or_infinite_action_naming_the_lane(venv):
    venv.reset(seed=0)
    actions = np.zeros((VECTOR_LANES, 2), np.float32)
    actions[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite") as err:
        venv.step(actions)
    message = str(err.value)
    assert "\n" not in message and message.startswith("actions") and "2" in message
    actions[2, 1] = np.inf
    with pytest.raises(ValueError, match="finite"):
        venv.step(actions)
    obs, rewards, *_ = venv.step(np.zeros((4, 2), np.float32))
    assert np.all(np.isfinite(rewards)) and np.all(np.isfinite(obs["observation"]))


@pytest.mark.parametrize("shape", [(4, 3), (8,), (2, 2), (4,), (1, 4, 2)])
def test_vector_env_refuses_a_wrong_shaped_action(venv, shape):
    """Unchecked, (8,) would be silently reshaped to (4, 2); (2, 2) would fail deep inside
    NumPy."""
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)") as err:
        venv.step(np.zeros(shape, np.float32))
    assert "\n" not in str(err.value) and str(err.value).startswith("actions")


# ---------------------------------------------------------------------------------------------
# 1. A step after the end behaves as Gymnasium's own envs do (CartPole): a warning, reward 0,
#    the terminal flags still set.
# ---------------------------------------------------------------------------------------------


def fly_until_the_end(env, action, limit=600):
    for _ in range(limit):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return obs, reward, terminated, truncated, info
    raise AssertionError("the mission did not end")


def test_step_after_termination_warns_and_keeps_terminated():
    env = SarDeliveryEnv("E1")
    env.reset(seed=4)
    # Full throttle straight ahead: an obstacle or the far edge ends the mission.
    last_obs, _, terminated, truncated, _ = fly_until_the_end(env, np.array([1.0, 0.0]))
    assert terminated and not truncated
    with pytest.warns(UserWarning, match="already returned terminated = True"):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0]))
    assert (reward, terminated, truncated) == (0.0, True, False)
    assert isinstance(reward, float) and type(terminated) is bool and type(truncated) is bool
    for key in last_obs:
        np.testing.assert_array_equal(obs[key], last_obs[key])  # the mission stays frozen
    assert info["newly_delivered"] == 0 and info["step_energy_wh"] == 0.0
    # Like CartPole: warned once per episode, the flags stay set on every further step.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, reward, terminated, truncated, _ = env.step(np.array([-1.0, 0.0]))
    assert (reward, terminated, truncated) == (0.0, True, False)
    # reset() starts afresh: flags cleared, the next end warns again.
    env.reset(seed=4)
    _, _, terminated, truncated, _ = env.step(np.array([1.0, 0.0]))
    assert not terminated and not truncated
    fly_until_the_end(env, np.array([1.0, 0.0]))
    with pytest.warns(UserWarning, match="terminated = True"):
        env.step(np.zeros(2))


def test_step_after_truncation_warns_and_keeps_truncated():
    env = SarDeliveryEnv(with_overrides(PRESETS["E1"], name="short", max_steps=3))
    env.reset(seed=0)
    hover = np.array([-1.0, 0.0])
    _, _, terminated, truncated, _ = fly_until_the_end(env, hover, limit=3)
    assert truncated and not terminated
    with pytest.warns(UserWarning, match="already returned truncated = True"):
        _, reward, terminated, truncated, _ = env.step(hover)
    assert (reward, terminated, truncated) == (0.0, False, True)
    assert int(env.state.step) == 3  # nothing was flown


def test_bad_actions_are_refused_after_the_end_too():
    env = SarDeliveryEnv(with_overrides(PRESETS["E1"], name="short", max_steps=1))
    env.reset(seed=0)
    env.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


def test_docstrings_say_what_a_step_after_the_end_does():
    assert "reset()" in SarDeliveryEnv.__doc__ and "reward 0" in SarDeliveryEnv.__doc__
    assert "autoreset" in SarDeliveryVectorEnv.__doc__.lower()
    assert "frozen" in sim.core.__doc__ or "frozen" in sim.step.__doc__
    assert "shape" in sim.step.__doc__


# ---------------------------------------------------------------------------------------------
# 1. The core checks the action's shape at its entry, also under jit and vmap (shapes are
#    static, so the check costs nothing in the compiled step).
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def core_mission():
    params = PRESETS["E1"].to_params()
    _, state = jax.jit(sim.reset)(jax.random.PRNGKey(0), params)
    return state, params


@pytest.mark.parametrize("shape", [(3,), (1, 2), (), (2, 1), (4,)])
def test_core_step_refuses_a_wrong_shaped_action(core_mission, shape):
    state, params = core_mission
    key = jax.random.PRNGKey(0)
    action = jnp.zeros(shape)
    with pytest.raises(ValueError, match=r"shape \(2,\)") as err:
        sim.step(key, state, action, params)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        jax.jit(sim.step)(key, state, action, params)


def test_core_step_refuses_a_wrong_shaped_action_under_vmap(core_mission):
    state, params = core_mission
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), state)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    batched = jax.jit(jax.vmap(sim.step, in_axes=(0, 0, 0, None)))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        batched(keys, states, jnp.zeros((2, 3)), params)
    _, new, *_ = batched(keys, states, jnp.zeros((2, 2)), params)  # the right shape still flies
    assert new.position.shape == (2, 2)


# ---------------------------------------------------------------------------------------------
# 2. Scenario values that are physical: each refusal is one ScenarioError line naming the key.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("overrides, field", [
    ({"reach_radius_m": 1000.0}, "reach_radius_m"),  # unchecked: 100 % success at 0 Wh
    ({"reach_radius_m": 51.0, "area_m": 1000.0}, "reach_radius_m"),  # above the 50 m cap
    ({"reach_radius_m": 45.0}, "reach_radius_m"),  # above 10 % of the 400 m side
    ({"reach_radius_m": 21.0, "area_m": 200.0, "n_obstacles": 0}, "reach_radius_m"),
    ({"reach_radius_m": 0.1}, "reach_radius_m"),  # below the airframe's own size
    ({"reach_radius_m": 1e-6}, "reach_radius_m"),
    ({"reach_radius_m": float("nan")}, "reach_radius_m"),
    ({"safety_margin": 1.5}, "safety_margin"),  # wider than the obstacle itself
    ({"safety_margin": 1.0, "obstacle_radius_m": 13.0, "n_obstacles": 5}, "safety_margin"),
    ({"safety_margin": -0.1}, "safety_margin"),
    ({"safety_margin": float("inf")}, "safety_margin"),
    ({"battery_wh": 0.0001}, "battery_wh"),  # unchecked: NaN in `eahrl evaluate --json`
    ({"battery_wh": 0.05}, "battery_wh"),
    ({"battery_wh": 1e6}, "battery_wh"),
    ({"battery_wh": 150.0}, "battery_wh"),
    ({"battery_wh": float("nan")}, "battery_wh"),
])
def test_unphysical_values_are_refused_naming_the_key(overrides, field):
    with pytest.raises(ScenarioError) as err:
        Scenario(**overrides)
    message = str(err.value)
    assert message.startswith(field) and "\n" not in message


@pytest.mark.parametrize("overrides", [
    {"reach_radius_m": 0.5}, {"reach_radius_m": 40.0}, {"reach_radius_m": 50.0, "area_m": 800.0},
    {"reach_radius_m": 20.0, "area_m": 200.0, "n_obstacles": 0},
    {"safety_margin": 0.0}, {"safety_margin": 1.0}, {"battery_wh": 0.1}, {"battery_wh": 100.0},
])
def test_values_at_the_bounds_are_accepted(overrides):
    Scenario(**overrides)


def test_presets_and_shipped_scenario_files_are_within_the_bounds():
    from pathlib import Path

    for name in PRESETS:
        assert load_scenario(name) == PRESETS[name]
    for path in sorted((Path(__file__).parents[1] / "docs" / "scenarios").glob("*.toml")):
        load_scenario(path)


def test_the_bounds_are_documented_with_the_fields():
    doc = Scenario.__doc__
    for key in ("reach_radius_m", "safety_margin", "battery_wh"):
        assert key in doc
    assert "50 m" in doc and "10 %" in doc and "0.1 Wh" in doc and "100 Wh" in doc


@pytest.mark.parametrize("text, field", [
    ("battery_wh = 0.0001\n", "battery_wh"),
    ("reach_radius_m = 1000.0\n", "reach_radius_m"),
    ("safety_margin = 3.0\n", "safety_margin"),
])
def test_evaluate_refuses_an_unphysical_file_with_one_line(tmp_path, text, field):
    """`eahrl evaluate --policy planner --scenario FILE --episodes 3 --json` on a tiny battery
    printed `"energy_per_delivery_wh": NaN`; now the file is refused before anything flies."""
    from eahrl.cli import app

    path = tmp_path / "tiny.toml"
    path.write_text(text)
    result = CliRunner().invoke(app, ["evaluate", "--policy", "planner", "--scenario",
                                      str(path), "--episodes", "3", "--json"])
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    assert "NaN" not in result.output
    assert field in lines[0] and str(path) in lines[0]
