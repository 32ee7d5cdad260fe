"""The classical planner: exact order, obstacle-free shortest paths, recharges, and the
acceptance check (at least 99% of 200 seeded missions of every preset, no collision)."""

from __future__ import annotations

import itertools
import time

import jax
import numpy as np
import pytest

from eahrl.planner import STATION, plan_mission
from eahrl.planner.cruise import cruise_table
from eahrl.planner.tour import BatteryBudget, best_order, subset_masses
from eahrl.planner.visibility import build_graph, segments_clear
from eahrl.policies import PLANNER, get_policy
from eahrl.rollout import rollout
from eahrl.sim.core import reset as _reset
from eahrl.sim.core import step as _step
from eahrl.sim.scenarios import PRESETS, with_overrides

BASE_MASS = 1.0
ACCEPTANCE_MISSIONS = 200
reset = jax.jit(_reset)


def linear_energy(mass):
    """A stand-in energy per metre (J/m) that grows with mass, for hand-checkable cases."""
    return 10.0 * np.asarray(mass)


def _dist_matrix(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None] - points[None], axis=-1)


def _order_energy(order, dist, payloads, energy_per_m):
    """Energy (Wh) of visiting `order` (targets and STATION) from key point 0."""
    n = len(payloads)
    total, here, delivered = 0.0, 0, np.zeros(n, bool)
    for visit in order:
        to = n + 1 if visit == STATION else visit + 1
        mass = BASE_MASS + payloads[~delivered].sum()
        total += dist[here, to] * float(energy_per_m(mass)) / 3600.0
        if visit != STATION:
            delivered[visit] = True
        here = to
    return total


def test_order_is_exact_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(5):
        n = 6
        points = rng.uniform(0, 400, (n + 2, 2))
        dist = _dist_matrix(points)
        payloads = rng.choice([0.025, 0.05, 0.075, 0.2], n)
        tour = best_order(dist, payloads, BASE_MASS, linear_energy)
        brute = min(itertools.permutations(range(n)),
                    key=lambda p: _order_energy(p, dist, payloads, linear_energy))
        assert tour.energy_wh == pytest.approx(
            _order_energy(brute, dist, payloads, linear_energy), rel=1e-9)
        assert tour.energy_wh == pytest.approx(
            _order_energy(tour.order, dist, payloads, linear_energy), rel=1e-9)
        assert sorted(tour.order) == list(range(n))


def test_heavier_payload_goes_first_when_distances_tie():
    # Two targets at the same distance on opposite sides: either order flies 100 m then
    # 200 m, so the cheaper one drops the heavy payload first and flies the long leg light.
    points = np.array([[0.0, 0.0], [-100.0, 0.0], [100.0, 0.0], [0.0, 0.0]])
    dist = _dist_matrix(points)
    table = cruise_table(PRESETS["train"].to_params())
    for payloads, heavy in (([0.025, 0.075], 1), ([0.075, 0.025], 0)):
        tour = best_order(dist, np.array(payloads), 1.2726, table.energy_per_m)
        assert tour.order[0] == heavy


def test_subset_masses():
    masses = subset_masses(np.array([0.1, 0.2]), 1.0)
    np.testing.assert_allclose(masses, [1.3, 1.2, 1.1, 1.0])


def _brute_force_with_recharges(dist, payloads, budget, energy_per_m):
    """Every order and every choice of recharging before each target."""
    n = len(payloads)
    best = np.inf
    for perm in itertools.permutations(range(n)):
        for stops in itertools.product((False, True), repeat=n):
            order = []
            for target, stop in zip(perm, stops, strict=True):
                order += [STATION, target] if stop else [target]
            if _fits(order, dist, payloads, budget, energy_per_m):
                best = min(best, _order_energy(order, dist, payloads, energy_per_m))
    return best


def _fits(order, dist, payloads, budget, energy_per_m):
    n = len(payloads)
    here, delivered = 0, np.zeros(n, bool)
    slack, battery = budget.slack(budget.now_wh), budget.now_wh
    for visit in order:
        to = n + 1 if visit == STATION else visit + 1
        leg = dist[here, to] * float(energy_per_m(BASE_MASS + payloads[~delivered].sum())) / 3600
        slack, battery = slack - leg, battery - leg
        if slack < 0:
            return False
        if visit == STATION:
            if battery >= budget.recharge_below_wh:
                return False
            slack, battery = budget.slack(budget.capacity_wh), budget.capacity_wh
        else:
            delivered[visit] = True
        here = to
    return True


def test_recharge_order_is_exact_against_brute_force():
    rng = np.random.default_rng(1)
    checked = 0
    while checked < 4:
        n = 4
        points = rng.uniform(0, 400, (n + 2, 2))
        points[-1] = points[0]  # the station is where the drone starts
        dist = _dist_matrix(points)
        payloads = rng.choice([0.025, 0.075, 0.3], n)
        budget = BatteryBudget(now_wh=1.2, capacity_wh=2.5, margin_frac=0.1, margin_wh=0.1,
                               recharge_below_wh=0.95 * 2.5)
        brute = _brute_force_with_recharges(dist, payloads, budget, linear_energy)
        tour = best_order(dist, payloads, BASE_MASS, linear_energy, budget)
        if not np.isfinite(brute):
            assert not tour.feasible
            continue
        assert tour.feasible and STATION in tour.order
        assert tour.energy_wh == pytest.approx(brute, rel=1e-9)
        assert _fits(tour.order, dist, payloads, budget, linear_energy)
        checked += 1


def test_shortest_path_around_one_disc_is_analytic():
    d, r = 50.0, 10.0
    graph = build_graph(np.array([[100.0, 100.0]]), r,
                        np.array([[100.0 - d, 100.0], [100.0 + d, 100.0]]), 400.0)
    expected = 2 * np.sqrt(d**2 - r**2) + r * (np.pi - 2 * np.arccos(r / d))
    assert graph.distances[0, 1] == pytest.approx(expected, rel=1e-9)
    path = graph.waypoints(0, 1)
    flown = np.sum(np.linalg.norm(np.diff(path, axis=0), axis=-1))
    assert expected <= flown <= expected * 1.01  # the arc flown as a circumscribed polyline


def test_no_obstacles_gives_straight_lines():
    points = np.array([[10.0, 10.0], [200.0, 300.0], [390.0, 20.0]])
    graph = build_graph(np.zeros((0, 2)), 10.0, points, 400.0)
    np.testing.assert_allclose(graph.distances, _dist_matrix(points), rtol=1e-9)
    np.testing.assert_allclose(graph.waypoints(0, 1), points[:2])


@pytest.mark.parametrize("preset", ["E1", "train"])
def test_paths_avoid_inflated_obstacles(preset):
    params = PRESETS[preset].to_params()
    for seed in range(5):
        _, state = reset(jax.random.PRNGKey(seed), params)
        plan = plan_mission(jax.device_get(state), params)
        centres = np.asarray(state.obstacles)[np.asarray(state.obstacle_mask)]
        path = plan.waypoints
        clear = segments_clear(path[:-1], path[1:], centres, plan.inflated_radius_m - 1e-2)
        assert clear.all(), f"seed {seed}: a path segment enters an inflated obstacle"
        assert plan.inflated_radius_m == pytest.approx(
            params.obstacle_radius_m * (1 + params.safety_margin))
        assert np.all((path >= 0) & (path <= params.area_m))


def test_station_inserted_only_when_battery_is_short():
    params = PRESETS["train"].to_params()
    _, state = reset(jax.random.PRNGKey(3), params)
    state = jax.device_get(state)
    full = plan_mission(state.replace(battery_wh=np.float32(params.battery_wh)), params)
    assert STATION not in full.order and full.feasible
    need = full.flown_energy_wh
    short = plan_mission(state.replace(battery_wh=np.float32(0.5 * need)), params)
    assert STATION in short.order and short.feasible
    assert short.energy_wh > full.energy_wh  # the detour to the station costs energy
    assert sorted(v for v in short.order if v != STATION) == sorted(full.order)


def test_recharging_missions_fly_to_success():
    # A small battery makes many missions recharge on the way. (200 missions, like the
    # acceptance runs, so the batched program compiles once for both.)
    params = with_overrides(PRESETS["train"], battery_wh=5.0).to_params()
    keys = jax.random.split(jax.random.PRNGKey(7), ACCEPTANCE_MISSIONS)
    final, infos = rollout(PLANNER, params, keys)
    assert int(np.asarray(final.recharge_count).sum()) >= 30
    assert not np.asarray(infos["collision"]).any()
    assert not np.asarray(infos["depleted"]).any()
    assert np.asarray(infos["is_success"]).any(0).mean() >= 0.95


def test_registry_and_policy_state_shapes():
    assert get_policy("planner") is PLANNER
    params = PRESETS["E4"].to_params()
    shapes = set()
    for seed in range(3):
        _, state = reset(jax.random.PRNGKey(seed), params)
        policy_state = PLANNER.init(None, jax.device_get(state), params)
        shapes.add(tuple(x.shape for x in jax.tree.leaves(policy_state)))
    assert len(shapes) == 1  # fixed shapes: missions stack and vmap


def test_replanning_mid_flight_skips_served_targets():
    params = PRESETS["E3"].to_params()
    _, state = reset(jax.random.PRNGKey(0), params)
    state = jax.device_get(state)
    served = np.zeros_like(state.served)
    served[[0, 2]] = True
    plan = plan_mission(state.replace(served=served), params)
    assert sorted(plan.order) == [1, 3, 4]



def test_replanning_next_to_an_obstacle_backs_out_and_flies_clear():
    params = PRESETS["E1"].to_params()
    act, step = jax.jit(PLANNER.act), jax.jit(_step)
    for seed in range(4):
        _, state = reset(jax.random.PRNGKey(seed), params)
        state = jax.device_get(state)
        centre = state.obstacles[state.obstacle_mask][seed]
        angle = 0.7 * seed
        # 0.4 m from the obstacle's surface, deep inside its inflated disc, flying tangentially.
        state = state.replace(
            position=(centre + 7.4 * np.array([np.cos(angle), np.sin(angle)])).astype(np.float32),
            heading=np.float32(angle + 1.5), at_station=np.array(False))
        plan = plan_mission(state, params)
        assert plan.inflated_radius_m == pytest.approx(10.5)  # not shrunk for the drone
        policy_state = PLANNER.init(None, state, params)
        state = jax.tree.map(jax.numpy.asarray, state)
        for _ in range(params.max_steps):
            action, policy_state = act(None, policy_state, state, params)
            _, state, _, terminated, truncated, info = step(None, state, action, params)
            assert not bool(info["collision"])
            if bool(terminated | truncated):
                break
        assert bool(info["is_success"])


@pytest.mark.parametrize("preset", ["train", "E1", "E2", "E3", "E4"])
def test_acceptance_success_without_collision(preset):
    """Deliverable 5's acceptance line: >= 99% of 200 seeded missions, no collision."""
    params = PRESETS[preset].to_params()
    keys = jax.random.split(jax.random.PRNGKey(2026), ACCEPTANCE_MISSIONS)
    start = time.perf_counter()
    final, infos = rollout(PLANNER, params, keys)
    success = np.asarray(infos["is_success"]).any(0)
    collided = np.asarray(infos["collision"]).any(0)
    energy = np.asarray(final.energy_wh)
    print(f"{preset}: success {success.mean():.3f}, collisions {collided.sum()}, "
          f"depleted {np.asarray(infos['depleted']).any(0).sum()}, "
          f"energy {energy.mean():.2f} Wh, {time.perf_counter() - start:.1f} s")
    assert not collided.any()
    assert success.mean() >= 0.99
