"""Wind in the simulator, the scenario keys, the planner's and B_est's prices (sim/wind.py)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.battery.cruise_power import physics_table
from eahrl.energy.power_model import max_feasible_speed
from eahrl.planner.cruise import cruise_table
from eahrl.planner.wind_pricing import WindPricing
from eahrl.sim import core, wind
from eahrl.sim.family import family_from_dict
from eahrl.sim.scenarios import PRESETS, Scenario, ScenarioError, from_dict, with_overrides

OPEN = dict(n_obstacles=0, n_targets=1, payloads_g=(25.0,), start=(20.0, 200.0),
            initial_charge=1.0)


def _fly_straight(scenario: Scenario, steps: int = 25, throttle: float = 1.0):
    """Fly +x from rest with a constant command; (positions, energy used, state)."""
    params = scenario.to_params()
    _, state = core.reset(jax.random.PRNGKey(0), params)
    state = state.replace(heading=jnp.float32(0.0), targets=state.targets.at[0].set(
        jnp.array([390.0, 390.0])))
    step = jax.jit(core.step)
    xs = []
    for _ in range(steps):
        _, state, *_ = step(jax.random.PRNGKey(0), state, jnp.array([throttle, 0.0]), params)
        xs.append(np.asarray(state.position))
    return np.array(xs), float(state.energy_wh), state


def test_still_air_is_the_default_and_compiles_no_wind():
    params = PRESETS["E1"].to_params()
    assert not params.wind.enabled
    _, state = core.reset(jax.random.PRNGKey(1), params)
    assert np.all(np.asarray(state.wind()) == 0.0)


def test_wind_leaves_the_mission_draw_unchanged():
    """The wind's stream is folded off the reset key: the same seed lays out the same
    mission, start and charge with and without wind."""
    still = PRESETS["E3"].to_params()
    windy = PRESETS["windy"].to_params()
    key = jax.random.PRNGKey(7)
    _, a = core.reset(key, still)
    _, b = core.reset(key, windy)
    for name in ("position", "targets", "obstacles", "battery_wh", "station", "heading"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
    speed = float(jnp.linalg.norm(b.wind_steady))
    assert 4.0 <= speed <= 8.0


def test_gusts_have_the_documented_statistics():
    """Stationary std sigma per component and lag-one correlation exp(-dt / tau)."""
    w = wind.WindParams(gust_std_mps=2.0, gust_time_constant_s=5.0, enabled=True)
    n, steps = 2000, 200

    def run(key):
        _, gust, k = wind.draw(key, w)

        def body(carry, _):
            g, k = carry
            g2, k2 = wind.advance_gust(k, g, w, 1.0)
            return (g2, k2), g2
        _, path = jax.lax.scan(body, (gust, k), None, length=steps)
        return path

    paths = np.asarray(jax.vmap(run)(jax.random.split(jax.random.PRNGKey(0), n)))
    assert np.std(paths) == pytest.approx(2.0, rel=0.03)
    x = paths[:, :-1, 0].ravel()
    y = paths[:, 1:, 0].ravel()
    assert np.corrcoef(x, y)[0, 1] == pytest.approx(math.exp(-1.0 / 5.0), abs=0.02)


def test_the_autopilot_holds_the_ground_path_and_headwind_costs_more():
    base = Scenario(**OPEN)
    head = with_overrides(base, wind_mps=6.0, wind_toward_deg=180.0)
    tail = with_overrides(base, wind_mps=6.0, wind_toward_deg=0.0)
    x_still, e_still, _ = _fly_straight(base, steps=15, throttle=0.3)
    x_head, e_head, _ = _fly_straight(head, steps=15, throttle=0.3)
    x_tail, e_tail, _ = _fly_straight(tail, steps=15, throttle=0.3)
    np.testing.assert_allclose(x_head, x_still, atol=1e-4)  # speeds well within the motors
    np.testing.assert_allclose(x_tail, x_still, atol=1e-4)
    assert e_head > e_still * 1.05
    assert e_tail < e_head


def test_the_motors_cap_the_ground_speed_into_a_headwind():
    head = Scenario(**OPEN, wind_mps=12.0, wind_toward_deg=180.0)
    params = head.to_params()
    _, _, state = _fly_straight(head, steps=30)
    cap = float(max_feasible_speed(params.power, state.total_mass_kg(params), 40.0))
    assert float(state.speed) + 12.0 <= cap + 1e-3
    assert float(state.speed) > 5.0  # the headway the validation keeps


def test_wind_runs_vmapped_and_frozen_missions_stay_frozen():
    params = PRESETS["gale"].to_params()
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    _, states = jax.vmap(core.reset, in_axes=(0, None))(keys, params)
    step = jax.jit(jax.vmap(core.step, in_axes=(0, 0, 0, None)))
    actions = jnp.tile(jnp.array([1.0, 0.2]), (8, 1))
    gusts = []
    for _ in range(60):
        _, states, *_ = step(keys, states, actions, params)
        gusts.append(np.asarray(states.wind_gust))
    assert np.all(np.isfinite(np.asarray(states.energy_wh)))
    done = np.asarray(states.done)
    assert done.any()
    again = np.asarray(step(keys, states, actions, params)[1].wind_gust)
    np.testing.assert_array_equal(again[done], gusts[-1][done])


@pytest.mark.parametrize("overrides, words", [
    ({"wind_mps": -1.0}, "wind_mps: must be between 0"),
    ({"wind_mps": [1.0, 2.0, 3.0]}, "wind_mps: expected a value or a [low, high]"),
    ({"wind_mps": [8.0, 4.0]}, "wind_mps: range [8.0, 4.0] has low above high"),
    ({"wind_mps": "strong"}, "wind_mps: expected a value"),
    ({"wind_toward_deg": 1000.0}, "wind_toward_deg: must be between -360 and 720"),
    ({"gust_mps": -0.5}, "gust_mps: must be between 0 and 30"),
    ({"gust_time_constant_s": 0.0}, "gust_time_constant_s: must be between 0.5"),
    ({"wind_mps": 16.0, "gust_mps": 2.0}, "needs 2 m/s of headway"),
])
def test_bad_wind_keys_are_refused_in_one_line(overrides, words):
    with pytest.raises(ScenarioError) as err:
        from_dict(dict(OPEN, payloads_g=[25.0], start=[20.0, 200.0], **overrides),
                  source="w.toml")
    message = str(err.value)
    assert words in message and "\n" not in message and message.startswith("w.toml: ")


def test_wind_keys_round_trip_and_reach_the_params():
    s = from_dict({"wind_mps": [4, 8], "wind_toward_deg": [90, 180], "gust_mps": 1.0,
                   "gust_time_constant_s": 3.0})
    p = s.to_params().wind
    assert p.enabled and (p.speed_low_mps, p.speed_high_mps) == (4.0, 8.0)
    assert p.toward_low_rad == pytest.approx(math.pi / 2)
    assert p.gust_time_constant_s == 3.0
    assert from_dict({k: v for k, v in s.to_dict().items() if k != "name"}) == s


def test_a_family_passes_its_wind_to_every_mission():
    fam = family_from_dict({"wind_mps": [2.0, 6.0], "gust_mps": 1.0})
    drawn = fam.draw(5)
    assert drawn.wind_mps == (2.0, 6.0) and drawn.gust_mps == 1.0
    with pytest.raises(ScenarioError, match="gust_mps"):
        family_from_dict({"gust_mps": -1.0}, source="f.toml")


def test_planner_prices_headwind_above_still_air_above_tailwind():
    params = PRESETS["E3"].to_params()
    table = cruise_table(params)
    mass = float(params.power.airframe_mass_kg) + 0.1
    pricing = WindPricing.build(table, np.array([6.0, 0.0]), 0.0, [mass], 20.0)
    tail, head = pricing.joule_per_m(np.array([[1.0, 0.0], [-1.0, 0.0]]))[0]
    still = float(table.energy_per_m(mass))
    assert tail < still < head
    # Into a headwind the best ground speed flies a faster airspeed than still air's best.
    v_head = float(pricing.speed(np.array([[-1.0, 0.0]]))[0, 0])
    assert v_head + 6.0 > float(table.speed(mass))


def test_b_est_prices_the_steady_wind_and_is_unchanged_without_it():
    power = PRESETS["E3"].to_params().power
    table = physics_table(power, np.linspace(0, 20, 17, dtype=np.float32),
                          np.linspace(0, 0.4, 9, dtype=np.float32))
    a, b = jnp.zeros(2), jnp.array([300.0, 0.0])
    still = table.leg_energy_wh(a, b, 0.1, 10.0)
    assert float(table.leg_energy_wh(a, b, 0.1, 10.0, None)) == float(still)
    wind_vec = jnp.array([6.0, 0.0])
    downwind = table.leg_energy_wh(a, b, 0.1, 10.0, wind=wind_vec)
    upwind = table.leg_energy_wh(b, a, 0.1, 10.0, wind=wind_vec)
    gusty = table.leg_energy_wh(b, a, 0.1, 10.0, wind=wind_vec, gust_std_mps=2.0)
    assert float(downwind) < float(still) < float(upwind) < float(gusty)


def test_the_windy_presets_are_flown_by_the_planner():
    from eahrl.evaluation import evaluate
    from eahrl.policies import PLANNER

    for name in ("windy", "gale"):
        result = evaluate(PLANNER, PRESETS[name], episodes=6, seed=0)
        assert result["success_rate"] >= 5 / 6, (name, result["end_counts"])


def test_at_the_motor_limit_into_the_wind_the_autopilot_keeps_the_turn():
    """Flying at the airspeed limit into a gale, a full turn is kept and speed is given up
    (without that priority the drone could not turn away from an obstacle)."""
    gale = Scenario(**OPEN, wind_mps=12.0, wind_toward_deg=180.0)
    params = gale.to_params()
    _, _, state = _fly_straight(gale, steps=30)
    heading = float(state.heading)
    _, turned, *_ = core.step(jax.random.PRNGKey(0), state, jnp.array([1.0, 1.0]), params)
    turn = float(turned.heading) - heading
    assert turn == pytest.approx(float(params.max_yaw_rate_rps * params.dt_s), rel=1e-4)
    d = jnp.array([jnp.cos(turned.heading), jnp.sin(turned.heading)])
    air = float(wind.airspeed(turned.speed, d, state.wind()))
    cap = float(max_feasible_speed(params.power, state.total_mass_kg(params), 40.0))
    assert air <= cap + 1e-3
