"""The proposed method's building blocks on constructed inputs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.agents.eahrl.feasibility import (
    feasible_candidates,
    init_margin,
    margin_fraction,
    update_margin,
)
from eahrl.agents.eahrl.options import OptionEnd, OptionState, option_end, option_return
from eahrl.agents.eahrl.switching import init_switch, update_switch
from eahrl.agents.rewards import HRLRewardConfig, hlc_reward, llc_reward

CFG = HRLRewardConfig()


def hlc(**overrides):
    base = dict(chose_station=False, feasible=True, distance_m=200.0, predicted_frac=0.1,
                travelled_m=0.0, deliveries=0, mission_success=False, recharges_so_far=0,
                battery_frac=0.8)
    base.update(overrides)
    return float(hlc_reward(CFG, **base))


def test_hlc_target_achievement_term_eq_17():
    want = CFG.r_h1 - (CFG.w1 * 2.0 + CFG.w2 * 0.1)
    assert hlc() == pytest.approx(want)
    assert hlc(travelled_m=300.0) == pytest.approx(want - CFG.travel_weight * 3.0)
    assert hlc(feasible=False) == pytest.approx(want - CFG.r_h2)


def test_hlc_delivery_and_mission_bonus():
    base = hlc()
    assert hlc(deliveries=1) == pytest.approx(base + CFG.r_h3)
    assert hlc(deliveries=1, mission_success=True) == pytest.approx(base + CFG.r_h3 + CFG.r_h4)
    assert hlc(deliveries=1, mission_success=True, recharges_so_far=1) == pytest.approx(
        base + CFG.r_h3)


def test_hlc_recharge_decision_eq_18():
    station = dict(chose_station=True, distance_m=0.0, predicted_frac=0.0)
    assert hlc(**station, battery_frac=0.1) == pytest.approx(CFG.r_h5)
    assert hlc(**station, battery_frac=0.9) == pytest.approx(-CFG.r_h8)
    assert hlc(**station, battery_frac=0.4) == pytest.approx(0.0)
    assert hlc(battery_frac=0.1) == pytest.approx(hlc() - CFG.r_h7)


def llc(**overrides):
    base = dict(distance_before_m=100.0, distance_after_m=90.0, reached=False, battery_wh=6.0,
                battery_at_goal_wh=5.0, predicted_battery_wh=6.0, capacity_wh=8.0,
                in_safety_zone=False, collision=False)
    base.update(overrides)
    return float(llc_reward(CFG, **base))


def test_llc_terms():
    progress = CFG.progress_per_100m * 0.1
    assert llc() == pytest.approx(progress - CFG.r_l2)
    assert llc(reached=True) == pytest.approx(progress - CFG.r_l2 + CFG.r_l1)
    # eq. 21: (B_c - B_HLC)(B_est - B_c) / B_total
    assert llc(predicted_battery_wh=6.4) == pytest.approx(llc() + 1.0 * 0.4 / 8.0)
    assert llc(battery_wh=0.5, battery_at_goal_wh=0.5, predicted_battery_wh=0.5) == \
        pytest.approx(progress - CFG.r_l2 - CFG.r_l3)
    assert llc(in_safety_zone=True) == pytest.approx(llc() - CFG.r_l4)
    assert llc(collision=True) == pytest.approx(llc() - CFG.r_l5)
    assert CFG.r_l5 > CFG.r_l4


def opt(steps=0, budget=1.0):
    return OptionState(goal_xy=jnp.zeros(2), goal_index=jnp.int32(0),
                       budget_wh=jnp.float32(budget), start_energy_wh=jnp.float32(2.0),
                       steps=jnp.int32(steps))


@pytest.mark.parametrize("kwargs, cause", [
    (dict(), OptionEnd.RUNNING),
    (dict(reached_goal=True), OptionEnd.GOAL_REACHED),
    (dict(collision=True), OptionEnd.COLLISION),
    (dict(depleted=True), OptionEnd.DEPLETED),
    (dict(energy_wh=3.5), OptionEnd.BUDGET_SPENT),
    (dict(steps=19), OptionEnd.TIME_OUT),
    (dict(mission_done=True), OptionEnd.MISSION_OVER),
    (dict(reached_goal=True, steps=19, energy_wh=3.5), OptionEnd.GOAL_REACHED),
])
def test_option_ends_for_each_cause(kwargs, cause):
    args = dict(reached_goal=False, collision=False, depleted=False, energy_wh=2.5,
                mission_done=False)
    steps = kwargs.pop("steps", 0)
    args.update(kwargs)
    assert int(option_end(opt(steps), horizon=20, **args)) == cause


def test_option_return_is_the_discounted_sum_eq_8():
    rewards = jnp.array([1.0, 2.0, 3.0, 99.0])
    valid = jnp.array([True, True, True, False])
    total, discount = option_return(rewards, valid, 0.9)
    assert float(total) == pytest.approx(1 + 0.9 * 2 + 0.81 * 3)
    assert float(discount) == pytest.approx(0.9**3)


def test_switch_rule_on_synthetic_error_streams():
    state = init_switch("adaptive")
    # The critic's error falls from 0.5 to 0.01 of capacity; the predictor stays at 0.05.
    for episode in range(3000):
        td = 8.0 * max(0.5 * (1 - episode / 1500), 0.01)
        state = update_switch(state, mode="adaptive", episode=episode, hlc_abs=td,
                              predictor_abs=0.4, capacity_wh=8.0, min_episodes=1000)
    assert bool(state.switched)
    first = int(state.switch_episode)
    assert first >= 1000
    assert float(state.hlc_error) < float(state.predictor_error)
    # The running means crossed near episode 1400; the switch happens there, not before.
    assert 1000 <= first <= 1600


def test_switch_waits_for_min_episodes_and_modes_are_fixed():
    state = init_switch("adaptive")
    for episode in range(500):
        state = update_switch(state, mode="adaptive", episode=episode, hlc_abs=0.0,
                              predictor_abs=1.0, capacity_wh=8.0, min_episodes=1000)
    assert not bool(state.switched)
    never = init_switch("never")
    never = update_switch(never, mode="never", episode=5000, hlc_abs=0.0, predictor_abs=1.0,
                          capacity_wh=8.0)
    assert not bool(never.switched)
    assert bool(init_switch("always").switched)
    with pytest.raises(ValueError, match="switch mode"):
        init_switch("sometimes")


def test_feasibility_masks_candidates_beyond_the_battery():
    need = jnp.array([1.0, 3.0, 5.0, 0.0])
    valid = jnp.array([True, True, False, True])
    station = jnp.array([False, False, False, True])
    ok = np.asarray(feasible_candidates(need, 3.2, valid, 0.15, station))
    assert ok.tolist() == [True, False, False, True]


def test_margin_adapts_to_predictor_errors():
    state = init_margin()
    for _ in range(200):
        state = update_margin(state, predicted_wh=1.0, flown_wh=1.25)
    assert float(state.relative_error) == pytest.approx(0.2, abs=0.01)
    assert float(margin_fraction(state)) == pytest.approx(0.4, abs=0.02)
    assert float(margin_fraction(state, adaptive=False)) == pytest.approx(0.15)


# -- cruise-power tables (how the agents ask the predictor) -----------------------------------


def test_cruise_power_table_interpolates_and_has_a_speed_gradient():
    from eahrl.battery.cruise_power import cruise_power
    from eahrl.energy.power_model import electrical_power
    from eahrl.sim.scenarios import load_scenario

    params = load_scenario("train").to_params()
    table = cruise_power("physics", params)
    v, kg = table.speeds_mps[5], table.payloads_kg[3]
    exact = electrical_power(params.power, v, params.power.airframe_mass_kg + kg)
    np.testing.assert_allclose(float(table(v, kg)), float(exact), rtol=1e-5)
    # between grid points: between the neighbours, and linear in speed
    mid = 0.5 * (table.speeds_mps[5] + table.speeds_mps[6])
    lo, hi = float(table(table.speeds_mps[5], kg)), float(table(table.speeds_mps[6], kg))
    np.testing.assert_allclose(float(table(mid, kg)), 0.5 * (lo + hi), rtol=1e-5)
    slope = float(jax.grad(lambda s: table(s, kg))(mid))
    np.testing.assert_allclose(slope, (hi - lo) / float(table.speeds_mps[6] - table.speeds_mps[5]),
                               rtol=1e-4)
    # a leg's energy is power x time
    leg = float(table.leg_energy_wh(jnp.zeros(2), jnp.array([300.0, 400.0]), kg, 10.0))
    np.testing.assert_allclose(leg, float(table(10.0, kg)) * 50.0 / 3600.0, rtol=1e-5)
    with pytest.raises(ValueError, match="energy source"):
        cruise_power("oracle", params)


def test_lstm_cruise_power_follows_the_physics_it_was_trained_on():
    """The shipped simulator-trained predictor, asked for steady cruise, stays near the power
    model that generated its training flights (its held-out next-step error is ~12 W)."""
    from eahrl.battery.cruise_power import cruise_power
    from eahrl.sim.scenarios import load_scenario

    params = load_scenario("train").to_params()
    lstm, physics = cruise_power("lstm", params), cruise_power("physics", params)
    cruise = (lstm.speeds_mps >= 4.0) & (lstm.speeds_mps <= 15.0)
    rel = np.abs(np.asarray(lstm.power_w - physics.power_w)) / np.asarray(physics.power_w)
    assert np.all(np.isfinite(np.asarray(lstm.power_w)))
    assert float(np.median(rel[np.asarray(cruise)])) < 0.1
    # more payload costs more at cruise speed, as in the physics
    assert float(lstm(10.0, lstm.payloads_kg[-1])) > float(lstm(10.0, 0.0))
