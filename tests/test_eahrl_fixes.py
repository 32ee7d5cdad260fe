"""The proposed method's energy and choice details: λ per metre, B_est around obstacles, the
switch in Wh, the HLC's entropy target, the landing on the station, and how saved runs from
before these settings load."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.decisions import hlc_view
from eahrl.agents.eahrl.governor import best_range_speed
from eahrl.agents.eahrl.networks import step_energy_from_obs
from eahrl.agents.eahrl.options import STATION_GOAL, OptionState, flown_action
from eahrl.agents.eahrl.switching import init_switch, update_switch
from eahrl.agents.eahrl.trainer import ALGORITHM
from eahrl.battery.cruise_power import cruise_power
from eahrl.sim.core import reset, step
from eahrl.sim.geometry import disc_detour_length
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import MAX_OBSTACLES

SCENARIO = Scenario(name="one", n_obstacles=1, n_targets=2, payloads_g=(25.0, 25.0),
                    initial_charge=1.0)
PARAMS = SCENARIO.to_params()

# Jitted once for the file: eager, these checks compile hundreds of one-op programs.
_reset = jax.jit(lambda key: reset(key, PARAMS))
# The cruise-power table is built outside: it reads the parameters as concrete numbers.
_hlc_view_jit = jax.jit(lambda state, cfg, margin, energy: hlc_view(state, PARAMS, cfg, margin,
                                                                    energy), static_argnums=1)


def _hlc_view(state, cfg, margin):
    return _hlc_view_jit(state, cfg, margin, cruise_power(cfg.energy_source, PARAMS))


_detour = jax.jit(disc_detour_length, static_argnums=4)
_flown = jax.jit(lambda llc, state, option: flown_action(llc, state, PARAMS, option,
                                                         governor=False))
_step = jax.jit(lambda key, state, action: step(key, state, action, PARAMS))


def _input(speed):
    return jnp.zeros(16).at[3].set(speed / PARAMS.max_speed_mps).at[-1].set(0.0)


def test_lambda_per_metre_is_least_at_best_range_and_equal_at_the_reference_speed():
    @jax.jit
    def prices(grid):
        per_step = jax.vmap(lambda v: step_energy_from_obs(PARAMS, _input(v), jnp.zeros(2)))
        per_metre = jax.vmap(lambda v: step_energy_from_obs(PARAMS, _input(v), jnp.zeros(2),
                                                            per_metre_at=10.0))
        return (per_step(grid), per_metre(grid),
                best_range_speed(PARAMS, PARAMS.power.airframe_mass_kg))

    grid = np.linspace(0.5, 19.5, 381, dtype=np.float32)
    per_step, per_metre, best = map(np.asarray, prices(grid))
    best = float(best)
    assert abs(float(grid[np.argmin(per_metre)]) - best) < 0.3
    assert float(grid[np.argmin(per_step)]) < best - 2.0  # per step: the slow minimum
    at_ten = int(np.argmin(np.abs(grid - 10.0)))
    np.testing.assert_allclose(float(per_metre[at_ten]), float(per_step[at_ten]), rtol=0.025)
    # near hover the price still falls with speed: the actor is pushed to fly, not to hover
    slow = grid < 3.0
    assert np.all(np.diff(np.asarray(per_metre)[slow]) < 0)


def test_disc_detour_is_the_chord_when_clear_and_tangents_plus_arc_around_one_disc():
    centres = np.full((MAX_OBSTACLES, 2), -1e4, np.float32)
    centres[0] = [50.0, 0.0]
    mask = np.arange(MAX_OBSTACLES) == 0
    a, b, r = np.zeros(2, np.float32), np.array([100.0, 0.0], np.float32), 10.0
    # straight through the centre: two tangents of sqrt(50² - 10²) and the arc between them
    t = np.sqrt(50.0**2 - r**2)
    arc = np.pi - 2 * np.arccos(r / 50.0)
    want = 2 * t + r * arc
    got = float(_detour(a, b, centres, mask, r))
    assert got == pytest.approx(want, rel=1e-5)
    assert got > 100.0
    # a leg that passes 15 m from the centre is not blocked
    up = np.array([0.0, 15.0], np.float32)
    clear = float(_detour(a + up, b + up, centres, mask, r))
    assert clear == pytest.approx(100.0, rel=1e-6)
    # masked obstacles are ignored
    assert float(_detour(a, b, centres, ~mask, r)) == pytest.approx(100.0)


def test_b_est_goes_around_an_obstacle_in_the_way():
    _, state = _reset(jax.random.PRNGKey(0))
    target = state.targets[0]
    middle = 0.5 * (state.position + target)
    state = state.replace(obstacles=state.obstacles.at[0].set(middle))
    detour = _hlc_view(state, EAHRLConfig(), jnp.float32(0.15))
    straight = _hlc_view(state, EAHRLConfig(path_estimate="straight"), jnp.float32(0.15))
    assert float(detour.leg_wh[0]) > float(straight.leg_wh[0]) * 1.001
    # a candidate the obstacle does not block keeps the straight estimate when nothing blocks
    # its way back either: the station (no leg back)
    np.testing.assert_allclose(float(detour.leg_wh[-1]), float(straight.leg_wh[-1]), rtol=1e-6)


def test_switch_compares_errors_in_wh_and_fires_when_the_hlc_budget_is_better():
    """The HLC's ΔB misses the flown energy by 0.2 Wh, the predictor by 0.5 Wh: the switch
    fires right after the minimum episodes; with the errors the other way round it never
    does."""
    @jax.jit
    def episodes(hlc_abs, predictor_abs):
        def one(state, episode):
            return update_switch(state, mode="adaptive", episode=episode, hlc_abs=hlc_abs,
                                 predictor_abs=predictor_abs, capacity_wh=8.0,
                                 min_episodes=300), None

        return jax.lax.scan(one, init_switch("adaptive"), jnp.arange(400))[0]

    better, worse = episodes(0.2, 0.5), episodes(0.5, 0.2)
    assert bool(better.switched) and int(better.switch_episode) == 300
    assert float(better.hlc_error) == pytest.approx(0.2 / 8.0, rel=1e-5)
    assert not bool(worse.switched) and int(worse.switch_episode) == -1


def test_hlc_entropy_target_is_below_uniform():
    cfg = EAHRLConfig()
    assert cfg.hlc.target_entropy_scale == pytest.approx(0.3)
    assert cfg.llc.target_entropy_scale == pytest.approx(0.98)  # the LLC is continuous anyway


def _build(**config):
    """The description of a trainer with ``config``'s settings, every other one saved."""
    saved = json.loads(json.dumps(dataclasses.asdict(EAHRLConfig())))
    saved = {k: v for k, v in {**saved, **config}.items() if v is not None}
    return {"config": saved, "scenario": SCENARIO.to_dict(), "n_envs": 1, "chunk_steps": 10,
            "eval_episodes": 3, "eval_seed": 0}


def test_runs_from_before_the_governor_load_as_they_were():
    """A config.json without the governor, detour and per-metre settings is rebuilt with the
    straight-line B_est, λ per step and no governor, whatever the defaults are."""
    before = {name: None for name in EAHRLConfig.ADDED_SETTINGS}
    trainer = ALGORITHM.from_description(_build(**before))
    assert trainer.config.path_estimate == "straight" and not trainer.config.governor
    assert trainer.config.energy_price == "per_step"
    current = ALGORITHM.from_description(_build(governor=True, path_estimate="detour"))
    assert current.config.governor and current.config.path_estimate == "detour"


def test_a_saved_taken_row_setting_loads_and_the_all_rows_loss_is_refused():
    """``hlc_critic_taken_row: true`` (runs saved while it was a setting) means the loss the
    method has; ``false`` asked for the loss on every row, which is gone."""
    trainer = ALGORITHM.from_description(_build(hlc_critic_taken_row=True))
    assert trainer.config == EAHRLConfig()
    with pytest.raises(ValueError, match="on every candidate's row was removed") as err:
        ALGORITHM.from_description(_build(hlc_critic_taken_row=False))
    assert "hlc_critic_taken_row=false" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("field, value", [("energy_price", "per_second"),
                                          ("path_estimate", "visibility")])
def test_bad_choices_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        EAHRLConfig(**{field: value})


def test_the_station_is_no_choice_while_standing_on_it_topped_up_unless_no_target_is_left():
    _, state = _reset(jax.random.PRNGKey(0))  # a mission starts on the station
    state = state.replace(battery_wh=jnp.float32(PARAMS.battery_wh))
    view = _hlc_view(state, EAHRLConfig(), jnp.float32(0.15))
    assert not bool(view.mask[-1]) and bool(jnp.any(view.mask[:-1]))
    away = state.replace(position=state.position + 50.0)
    assert bool(_hlc_view(away, EAHRLConfig(), jnp.float32(0.15)).mask[-1])
    done = state.replace(served=jnp.ones_like(state.served))  # nothing left but the station
    assert bool(_hlc_view(done, EAHRLConfig(), jnp.float32(0.15)).mask[-1])
    # Topped up on the pad with every target beyond the margin: the targets, not the station.
    wide = _hlc_view(state, EAHRLConfig(), jnp.float32(100.0))
    assert not bool(jnp.any(wide.feasible[:-1]))
    assert not bool(wide.mask[-1]) and bool(jnp.any(wide.mask[:-1]))
    # Below the charge a recharge tops up, picking the station on the pad means landing there.
    low = state.replace(battery_wh=jnp.float32(0.5 * PARAMS.battery_wh))
    assert bool(_hlc_view(low, EAHRLConfig(), jnp.float32(0.15)).mask[-1])


@pytest.mark.parametrize("goal, charge_frac, offset, lands", [
    (STATION_GOAL, 0.5, 0.0, True),
    (STATION_GOAL, 0.99, 0.0, False),  # topped up: no recharge to land for
    (STATION_GOAL, 0.5, 50.0, False),  # not on the pad yet: the LLC flies there
    (0, 0.5, 0.0, False),  # an option to a survivor takes off
])
def test_an_option_to_the_station_lands_when_the_drone_is_on_the_pad(goal, charge_frac, offset,
                                                                     lands):
    _, state = _reset(jax.random.PRNGKey(0))
    state = state.replace(battery_wh=jnp.float32(charge_frac * PARAMS.battery_wh),
                          position=state.station + offset)
    option = OptionState(goal_xy=state.station, goal_index=jnp.int32(goal),
                         budget_wh=jnp.float32(1.0), start_energy_wh=state.energy_wh,
                         steps=jnp.int32(0))
    llc = jnp.array([0.7, -0.4])
    flown = _flown(llc, state, option)
    expected = [-1.0, 0.0] if lands else [0.7, -0.4]
    np.testing.assert_allclose(np.asarray(flown), expected)
    if lands:  # and the simulator recharges it
        info = _step(jax.random.PRNGKey(0), state, flown)[-1]
        assert bool(info["recharged"])
