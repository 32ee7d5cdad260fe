"""The mechanisms that keep a mission of the family alive: the stall guard moves a drone that
rests facing an obstacle, the pad approach lands a drone that would circle the station, the
last-resort rule sends a drone home when the charge is just enough, the final survivor needs no
way back, and the predictor's table follows the physics beyond the payloads it was trained
on."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.decisions import STATION, hlc_view, must_return, station_leg_wh
from eahrl.agents.eahrl.options import OptionState, flown_action
from eahrl.agents.eahrl.stall_guard import at_rest
from eahrl.battery.cruise_power import PREDICTOR_PAYLOAD_KG, cruise_power
from eahrl.sim.core import reset, step
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import MAX_OBSTACLES

SCENARIO = Scenario(name="guards", n_obstacles=1, n_targets=2, payloads_g=(25.0, 25.0),
                    initial_charge=1.0)
PARAMS = SCENARIO.to_params()
_reset = jax.jit(lambda key: reset(key, PARAMS))
_step = jax.jit(lambda state, action: step(jax.random.PRNGKey(0), state, action, PARAMS))
_flown = jax.jit(lambda llc, state, option, guard, approach=False: flown_action(
    llc, state, PARAMS, option, governor=True, turn_cap=False, stall_guard=guard,
    approach=approach), static_argnums=(3, 4))
_view = jax.jit(lambda state, cfg, energy: hlc_view(state, PARAMS, cfg, jnp.float32(0.15),
                                                    energy), static_argnums=1)
PHYSICS = EAHRLConfig(energy_source="physics")
LAST_RESORT = EAHRLConfig(energy_source="physics", last_resort=True)
ENERGY = cruise_power("physics", PARAMS)


def _facing_an_obstacle():
    """At rest mid-area heading east, an obstacle's surface 6 m ahead, the goal behind it."""
    _, s = _reset(jax.random.PRNGKey(0))
    ahead = jnp.array([200.0 + 6.0 + PARAMS.obstacle_radius_m, 200.0])
    obstacles = jnp.full((MAX_OBSTACLES, 2), -1e4).at[0].set(ahead)
    state = s.replace(position=jnp.array([200.0, 200.0]), heading=jnp.float32(0.0),
                      speed=jnp.float32(0.0), obstacles=obstacles,
                      obstacle_mask=jnp.zeros(MAX_OBSTACLES, bool).at[0].set(True),
                      at_station=jnp.array(False))
    option = OptionState(goal_xy=jnp.array([300.0, 200.0]), goal_index=jnp.int32(0),
                         budget_wh=jnp.float32(2.0), start_energy_wh=state.energy_wh,
                         steps=jnp.int32(0))
    return state, option


def _fly(guard: bool, steps: int = 15):
    """The stalled low level's command (brake, no turn) flown for ``steps`` steps."""
    state, option = _facing_an_obstacle()
    start = np.asarray(state.position)
    brake = jnp.array([-1.0, 0.0])
    for _ in range(steps):
        _, state, _, terminated, _, info = _step(state, _flown(brake, state, option, guard))
        assert not bool(info["collision"]) and not bool(terminated)
    return float(np.linalg.norm(np.asarray(state.position) - start)), state


def test_a_drone_at_rest_facing_an_obstacle_moves_again_with_the_stall_guard():
    unguarded, _ = _fly(guard=False)
    assert unguarded == 0.0  # the fixed point: braking at rest never moves
    # A low level that only ever brakes still gets somewhere: every time it stops, the guard
    # turns it to a free ray and sets off again (and never into the obstacle: no collision).
    moved, state = _fly(guard=True)
    assert moved > 5.0
    assert abs(float(state.heading)) > 0.4  # turned off the obstacle's bearing


def test_the_guard_leaves_a_moving_command_and_a_landing_alone():
    state, option = _facing_an_obstacle()
    accelerate = jnp.array([1.0, 0.3])
    assert not bool(at_rest(state, accelerate, PARAMS))
    np.testing.assert_allclose(np.asarray(_flown(accelerate, state, option, True)),
                               np.asarray(_flown(accelerate, state, option, False)))
    # On the pad below the recharge threshold, the option to the station lands: no guard.
    home = state.replace(position=state.station, at_station=jnp.array(True),
                         battery_wh=jnp.float32(0.5 * PARAMS.battery_wh))
    to_station = option.replace(goal_xy=home.station, goal_index=jnp.int32(STATION))
    np.testing.assert_allclose(np.asarray(_flown(jnp.array([-1.0, 0.0]), home, to_station,
                                                 True)), [-1.0, 0.0])


@pytest.mark.parametrize("approach, lands", [(False, False), (True, True)])
def test_the_pad_approach_lands_a_drone_that_circles_the_station(approach, lands):
    """A low level that circles 15 m from the pad at full turn never enters it; with the
    approach the drone turns in and lands (and the simulator recharges it)."""
    _, s = _reset(jax.random.PRNGKey(0))
    s = s.replace(station=jnp.array([200.0, 200.0]),  # mid-area: the circle stays inside
                  obstacle_mask=jnp.zeros(MAX_OBSTACLES, bool))
    state = s.replace(position=s.station + jnp.array([15.0, 15.0]), heading=jnp.float32(0.0),
                      speed=jnp.float32(6.0), at_station=jnp.array(False),
                      battery_wh=jnp.float32(0.3 * PARAMS.battery_wh))
    option = OptionState(goal_xy=state.station, goal_index=jnp.int32(STATION),
                         budget_wh=jnp.float32(2.0), start_energy_wh=state.energy_wh,
                         steps=jnp.int32(0))
    circle = jnp.array([0.0, 1.0])
    recharged = False
    for _ in range(40):
        _, state, _, terminated, _, info = _step(state, _flown(circle, state, option, False,
                                                               approach))
        assert not bool(terminated)
        recharged |= bool(info["recharged"])
    assert recharged == lands


def _far_from_home(charge_wh: float, served=(False, False)):
    _, s = _reset(jax.random.PRNGKey(3))
    served = jnp.zeros_like(s.served).at[:2].set(jnp.asarray(served))
    return s.replace(position=jnp.array([300.0, 300.0]), battery_wh=jnp.float32(charge_wh),
                     served=served, at_station=jnp.array(False))


def test_the_last_resort_leaves_only_the_station_when_the_charge_is_just_enough():
    home_wh = float(station_leg_wh(_far_from_home(8.0), PARAMS, LAST_RESORT, ENERGY))
    # Just enough for home with the margin and the reserve, but every target still in reach by
    # the paper's own feasibility test? Pick the charge where the rule fires.
    limit = home_wh * 1.3 + LAST_RESORT.last_resort_reserve * PARAMS.battery_wh
    low = _far_from_home(limit - 0.01)
    assert bool(must_return(low, PARAMS, LAST_RESORT, jnp.float32(0.15), home_wh))
    forced = _view(low, LAST_RESORT, ENERGY)
    assert bool(forced.mask[STATION]) and not bool(jnp.any(forced.mask[:STATION]))
    plenty = _far_from_home(limit + 1.0)
    assert not bool(must_return(plenty, PARAMS, LAST_RESORT, jnp.float32(0.15), home_wh))
    assert bool(jnp.any(_view(plenty, LAST_RESORT, ENERGY).mask[:STATION]))
    # On the pad there is nothing to return to: the rule never fires there.
    on_pad = low.replace(position=low.station)
    assert not bool(must_return(on_pad, PARAMS, LAST_RESORT, jnp.float32(0.15), home_wh))


def test_the_final_survivor_needs_no_way_back_with_the_last_resort():
    one_left = _far_from_home(8.0, served=(True, False))
    paper = _view(one_left, PHYSICS, ENERGY)
    ours = _view(one_left, LAST_RESORT, ENERGY)
    leg = float(ours.leg_wh[1])
    assert float(ours.need_wh[1]) == pytest.approx(leg)  # the leg alone
    assert float(paper.need_wh[1]) > leg + 0.1  # the paper's: the leg and the way back
    # A charge enough for the leg but not for the way back: only ours can finish the mission.
    tight = one_left.replace(battery_wh=jnp.float32(leg * 1.2))
    assert bool(_view(tight, LAST_RESORT, ENERGY).mask[1])
    assert not bool(_view(tight, PHYSICS, ENERGY).feasible[1])
    # Two survivors left: the way back still counts.
    two_left = _far_from_home(8.0)
    view = _view(two_left, LAST_RESORT, ENERGY)
    assert float(view.need_wh[1]) > float(view.leg_wh[1]) + 0.1


def test_the_predictor_table_follows_the_physics_beyond_its_training_payloads():
    heavy = Scenario(name="heavy", n_obstacles=1, n_targets=8, payloads_g=(75.0,) * 8,
                     initial_charge=1.0).to_params()
    lstm, physics = cruise_power("lstm", heavy), cruise_power("physics", heavy)
    edge = PREDICTOR_PAYLOAD_KG
    for speed in (6.0, 10.0, 14.0):
        growth = float(physics(speed, 0.6)) / float(physics(speed, edge))
        # the grid's nodes lie around the edge, so the interpolated edge value is close to it
        assert float(lstm(speed, 0.6)) == pytest.approx(float(lstm(speed, edge)) * growth,
                                                        rel=0.03)
        assert float(lstm(speed, 0.6)) < 1.25 * float(physics(speed, 0.6))


TOUR_FINISH = EAHRLConfig(energy_source="physics", last_resort=True, tour_finish=True)


def test_a_survivor_from_which_the_rest_of_the_mission_fits_needs_no_way_back():
    """tour_finish: two survivors beyond the drone, far from home. Serving them both costs
    less than one and the way back, so a charge that covers the rest of the mission keeps them
    choosable, even where the last-resort rule alone would send the drone home."""
    s = _far_from_home(8.0)
    s = s.replace(targets=s.targets.at[0].set(jnp.array([330.0, 330.0]))
                  .at[1].set(jnp.array([360.0, 360.0])))
    paper = _view(s, LAST_RESORT, ENERGY)
    ours = _view(s, TOUR_FINISH, ENERGY)
    assert float(ours.need_wh[0]) < float(paper.need_wh[0]) - 0.5
    assert float(ours.need_wh[0]) >= float(ours.leg_wh[0])  # the rest of the tour is in it
    home_wh = float(station_leg_wh(s, PARAMS, LAST_RESORT, ENERGY))
    tight = s.replace(battery_wh=jnp.float32(min(home_wh * 1.2, float(ours.need_wh[0]) * 1.3)))
    assert float(tight.battery_wh) >= float(ours.need_wh[0]) * 1.15
    assert not bool(jnp.any(_view(tight, LAST_RESORT, ENERGY).mask[:STATION]))
    assert bool(_view(tight, TOUR_FINISH, ENERGY).mask[0])
