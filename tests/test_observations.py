"""The three views: shapes, scales, and values on constructed states."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import constructed_state

from eahrl import sim
from eahrl.sim.observations import CANDIDATE_FEATURES, LLC_FEATURES, N_CANDIDATES


def test_llc_view_is_paper_eq_19(params):
    state = constructed_state(params, position=(100.0, 100.0), heading=0.0, speed=10.0,
                              obstacles=[(130.0, 100.0)], battery_wh=4.0)
    goal = jnp.array([100.0, 200.0])  # straight to the left of the heading
    view = np.asarray(sim.llc_observation(state, params, goal, 2.0))
    assert view.shape == (LLC_FEATURES,) == (15,)
    dist, sin_b, cos_b, vx, vy, vz = view[:6]
    assert dist == pytest.approx(100.0 / 400.0)
    assert (sin_b, cos_b) == pytest.approx((1.0, 0.0), abs=1e-6)
    assert (vx, vy, vz) == pytest.approx((0.5, 0.0, 0.0), abs=1e-6)
    lidar = view[6:13]
    assert lidar[3] == pytest.approx(23.0 / 50.0, abs=1e-4)  # centre ray hits the obstacle
    assert view[13] == pytest.approx(2.0 / params.battery_wh)
    assert view[14] == pytest.approx(4.0 / params.battery_wh)


def test_hlc_view_masks_served_targets_and_keeps_the_station(params):
    state = constructed_state(params, position=(50.0, 50.0),
                              targets=[(150.0, 50.0), (50.0, 250.0)], payloads_kg=[0.05, 0.025],
                              served=[True, False], station=(10.0, 10.0))
    view = sim.hlc_observation(state, params)
    assert view.candidates.shape == (N_CANDIDATES, CANDIDATE_FEATURES)
    valid = np.asarray(view.valid)
    assert not valid[0] and valid[1] and not valid[2:-1].any() and valid[-1]
    station_row = np.asarray(view.candidates[-1])
    assert station_row[5] == 1.0  # is_station
    assert station_row[0] == pytest.approx(np.hypot(40, 40) / 400.0, rel=1e-5)
    target_row = np.asarray(view.candidates[1])
    assert target_row[3] == pytest.approx(0.025) and target_row[4] == 0.0
    remaining_payload = float(view.globals[1])
    assert remaining_payload == pytest.approx(0.025)


def test_flat_view_size_and_finite(params):
    import jax

    obs, state = sim.reset(jax.random.PRNGKey(3), params)
    assert obs.shape == (sim.FLAT_FEATURES,)
    assert np.all(np.isfinite(np.asarray(obs))) and np.abs(np.asarray(obs)).max() <= 4.0
