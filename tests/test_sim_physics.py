"""The simulator's physics and invariants, pinned against independent reference computations."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import constructed_state
from hypothesis import example, given, settings
from hypothesis import strategies as st

from eahrl import sim
from eahrl.energy import electrical_power
from eahrl.sim.observations import ray_offsets

lidar_jit = jax.jit(sim.lidar)


def reference_ray_distance(origin, angle, centres, radius, max_range, box=None):
    """Ray-circle distance by the textbook quadratic, in float64 NumPy, one circle at a time."""
    u = np.array([np.cos(angle), np.sin(angle)])
    best = max_range
    for c in centres:
        f = origin - c
        b = f @ u
        disc = b * b - (f @ f - radius**2)
        if f @ f <= radius**2:
            return 0.0
        if disc >= 0:
            t = -b - np.sqrt(disc)
            if t >= 0:
                best = min(best, t)
    if box is not None:
        for axis in range(2):
            if u[axis] > 1e-12:
                best = min(best, (box - origin[axis]) / u[axis])
            elif u[axis] < -1e-12:
                best = min(best, -origin[axis] / u[axis])
    return best


coords = st.floats(20.0, 380.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    position=st.tuples(coords, coords),
    heading=st.floats(-np.pi, np.pi),
    obstacles=st.lists(st.tuples(st.floats(0, 400), st.floats(0, 400)), min_size=0, max_size=30),
    sees_boundary=st.booleans(),
)
# a heading a hair below 0: the ray's tiny negative sine once sent it to the wrong wall (got 0 m)
@example(position=(20.0, 20.0), heading=-1.2389850801329268e-24, obstacles=[],
         sees_boundary=True)
def test_lidar_equals_analytic_ray_circle_distance(params, position, heading, obstacles,
                                                   sees_boundary):
    p = params.replace(lidar_sees_boundary=sees_boundary)
    state = constructed_state(p, position=position, heading=heading, obstacles=obstacles)
    got = np.asarray(lidar_jit(state, p))
    origin = np.array(position, np.float64)
    for ray, offset in enumerate(np.asarray(ray_offsets())):
        want = reference_ray_distance(origin, heading + offset, np.array(obstacles).reshape(-1, 2),
                                      7.0, 50.0, box=400.0 if sees_boundary else None)
        assert got[ray] == pytest.approx(min(want, 50.0), abs=2e-3)


def test_lidar_rays_span_pi_with_seven_rays():
    offsets = np.asarray(ray_offsets())
    assert offsets.shape == (7,)
    assert offsets[-1] - offsets[0] == pytest.approx(np.pi)
    assert np.diff(offsets) == pytest.approx(np.full(6, np.pi / 6))


@settings(max_examples=80, deadline=None)
@given(
    speed=st.floats(0.0, 20.0),
    action=st.tuples(st.floats(-1, 1), st.floats(-1, 1)),
    offset=st.floats(-12.0, 12.0),
    ahead=st.floats(8.0, 30.0),
)
def test_no_step_passes_through_an_obstacle(params, jit_step, speed, action, offset, ahead):
    """An obstacle straddling the flight line is either hit (and reported) or not crossed."""
    start = np.array([100.0, 200.0])
    obstacle = start + np.array([ahead, offset])
    state = constructed_state(params, position=start, speed=speed, obstacles=[obstacle])
    _, new, _, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                              jnp.asarray(action, jnp.float32), params)
    p0, p1 = start, np.asarray(new.position, np.float64)
    gap = float(sim_point_segment(obstacle, p0, p1))
    if bool(info["collision"]):
        assert bool(terminated)
        assert gap == pytest.approx(7.0, abs=1e-3)  # stopped at first contact
    else:
        assert gap >= 7.0 - 1e-3


def sim_point_segment(point, p0, p1):
    d = p1 - p0
    a = d @ d
    s = 0.0 if a == 0 else np.clip((point - p0) @ d / a, 0.0, 1.0)
    return np.linalg.norm(point - (p0 + s * d))


def test_fast_flight_through_a_thin_gap_is_caught(params, jit_step):
    """At 20 m/s a step spans 20 m, wider than the 14 m obstacle: the endpoints miss it."""
    state = constructed_state(params, position=(100.0, 200.0), speed=20.0,
                              obstacles=[(110.0, 200.0)])
    _, new, _, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                              jnp.array([0.0, 0.0]), params)
    assert bool(info["collision"]) and bool(terminated)
    assert float(new.position[0]) == pytest.approx(103.0, abs=1e-3)


@functools.partial(jax.jit, static_argnames=("n_steps", "batch"))
def random_rollout(params, key, n_steps=300, batch=32):
    """``batch`` missions of uniform random actions; one program for every test's rollouts."""
    keys = jax.random.split(key, batch)
    _, states = jax.vmap(sim.reset, in_axes=(0, None))(keys, params)

    def body(states, k):
        actions = jax.random.uniform(k, (batch, 2), minval=-1, maxval=1)
        _, new, reward, terminated, truncated, info = jax.vmap(
            sim.step, in_axes=(None, 0, 0, None))(k, states, actions, params)
        return new, (states, new, info, reward, terminated, truncated)

    _, trace = jax.lax.scan(body, states, jax.random.split(key, n_steps))
    return trace


def test_battery_never_rises_except_at_the_station(params):
    # A station in the middle of the area and forward-biased flight make recharges happen.
    before, after, info, *_ = random_rollout(params, jax.random.PRNGKey(1))
    rise = np.asarray(after.battery_wh - before.battery_wh)
    recharged = np.asarray(info["recharged"])
    assert np.all(rise[~recharged] <= 1e-6)
    assert np.all(np.asarray(info["step_energy_wh"]) >= 0)


def test_recharge_refills_and_costs_time(params, jit_step):
    station = (200.0, 200.0)
    state = constructed_state(params, position=(188.0, 200.0), speed=10.0, station=station,
                              battery_wh=2.0)
    _, new, _, terminated, truncated, info = jit_step(jax.random.PRNGKey(0), state,
                                                      jnp.array([0.0, 0.0]), params)
    assert bool(info["recharged"]) and not bool(terminated)
    assert float(new.battery_wh) == pytest.approx(params.battery_wh)
    assert int(new.step) == 1 + params.recharge_steps
    assert float(new.time_s) > params.recharge_steps * params.dt_s


@pytest.mark.parametrize("speed, action, charge_frac, lands", [
    (0.0, (-1.0, 0.0), 0.5, True),   # at rest on the pad, half charged: stopping is a landing
    (1.5, (-1.0, 0.3), 0.5, True),   # braking to a stop in the zone lands too
    (0.0, (0.5, 0.0), 0.5, False),   # taking off is no landing
    (0.0, (-1.0, 0.0), 0.99, False),  # a topped-up battery is not recharged
])
def test_stopping_on_the_pad_below_the_recharge_charge_recharges(params, jit_step, speed,
                                                                 action, charge_frac, lands):
    """A drone already in the station zone lands by coming to rest there: a drone that starts
    on the pad half charged recharges without flying out and back in."""
    state = constructed_state(params, position=(100.0, 100.0), speed=speed,
                              battery_wh=charge_frac * params.battery_wh)
    assert bool(state.at_station)
    _, new, _, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                              jnp.asarray(action, jnp.float32), params)
    assert bool(info["recharged"]) is lands and not bool(terminated)
    assert int(new.recharge_count) == int(lands)
    assert int(new.step) == 1 + (params.recharge_steps if lands else 0)
    if lands:
        assert float(new.battery_wh) == pytest.approx(params.battery_wh)
        assert float(new.speed) == 0.0
        assert float(new.heading) == pytest.approx(float(state.heading) + action[1]
                                                   * float(params.max_yaw_rate_rps), abs=1e-6)
    else:
        assert float(new.battery_wh) < float(state.battery_wh)


def test_delivery_lowers_mass_by_exactly_the_payload_and_power_with_it(params, jit_step):
    payloads = [0.075, 0.025]
    state = constructed_state(params, position=(100.0, 100.0), speed=10.0,
                              targets=[(108.0, 100.0), (300.0, 300.0)], payloads_kg=payloads)
    mass_before = float(state.total_mass_kg(params))
    action = jnp.array([0.0, 0.0])
    _, new, reward, _, _, info = jit_step(jax.random.PRNGKey(0), state, action, params)
    assert int(info["newly_delivered"]) == 1 and bool(new.served[0])
    assert mass_before - float(new.total_mass_kg(params)) == pytest.approx(0.075, abs=1e-6)
    # Same flight condition, lighter drone: less power.
    p_before = electrical_power(params.power, 10.0, mass_before)
    p_after = electrical_power(params.power, 10.0, new.total_mass_kg(params))
    assert float(p_after) < float(p_before)
    _, later, _, _, _, info2 = jit_step(jax.random.PRNGKey(0), new, action, params)
    assert float(info2["power_w"]) == pytest.approx(float(p_after), rel=1e-5)


def test_leaving_the_area_counts_as_a_collision(params, jit_step):
    state = constructed_state(params, position=(395.0, 200.0), speed=10.0)
    _, new, _, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                              jnp.array([0.0, 0.0]), params)
    assert bool(info["collision"]) and bool(info["out_of_bounds"]) and bool(terminated)
    assert float(new.position[0]) == pytest.approx(400.0, abs=1e-3)


def test_empty_battery_is_depletion_not_collision(params, jit_step):
    state = constructed_state(params, position=(100.0, 100.0), speed=10.0, battery_wh=0.001)
    _, new, _, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                              jnp.array([0.0, 0.0]), params)
    assert bool(info["depleted"]) and not bool(info["collision"]) and bool(terminated)
    assert float(new.battery_wh) == 0.0


def test_step_limit_truncates_and_does_not_terminate(params, jit_step):
    state = constructed_state(params, position=(100.0, 100.0), speed=1.0)
    state = state.replace(step=jnp.int32(params.max_steps - 1))
    _, new, _, terminated, truncated, _ = jit_step(jax.random.PRNGKey(0), state,
                                                   jnp.array([0.0, 0.0]), params)
    assert bool(truncated) and not bool(terminated) and bool(new.done)


def test_serving_every_target_is_success(params, jit_step):
    state = constructed_state(params, position=(100.0, 100.0), speed=10.0,
                              targets=[(108.0, 100.0)])
    _, new, reward, terminated, _, info = jit_step(jax.random.PRNGKey(0), state,
                                                   jnp.array([0.0, 0.0]), params)
    assert bool(info["is_success"]) and bool(terminated) and not bool(info["collision"])
    assert float(reward) > params.reward.delivery


def test_finished_missions_do_not_change(params, jit_step):
    state = constructed_state(params, position=(100.0, 100.0), speed=10.0).replace(
        done=jnp.array(True))
    _, new, reward, terminated, truncated, _ = jit_step(jax.random.PRNGKey(0), state,
                                                        jnp.array([1.0, 1.0]), params)
    assert float(reward) == 0.0 and not bool(terminated) and not bool(truncated)
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(new),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_commands_beyond_the_motors_are_not_flown(params, jit_step):
    """With weak motors the drone cannot reach the commanded speed; the cap holds."""
    weak = params.replace(power=params.power.replace(motor_max_power_w=45.0))
    from eahrl.energy import max_feasible_speed, within_motor_limits

    state = constructed_state(weak, position=(100.0, 100.0), speed=0.0)
    mass = float(state.total_mass_kg(weak))
    cap = float(max_feasible_speed(weak.power, mass, jnp.float32(20.0)))
    assert 0.0 < cap < 20.0
    for _ in range(15):
        _, state, _, _, _, info = jit_step(jax.random.PRNGKey(0), state, jnp.array([1.0, 0.3]),
                                           weak)
        assert float(state.speed) <= cap + 1e-3
        assert bool(within_motor_limits(weak.power, float(state.speed), mass))


def test_safety_zone_and_clearance_in_info(params, jit_step):
    state = constructed_state(params, position=(100.0, 100.0), speed=0.0,
                              obstacles=[(100.0, 110.0)])
    _, new, _, _, _, info = jit_step(jax.random.PRNGKey(0), state, jnp.array([0.0, 0.0]), params)
    assert float(info["min_obstacle_distance_m"]) == pytest.approx(3.0, abs=1e-3)
    assert bool(info["in_safety_zone"])  # 3 m < 0.5 * 7 m


def test_same_seed_same_mission_and_rollout(params):
    # the battery test's rollout size: its program serves here too
    a = random_rollout(params, jax.random.PRNGKey(7))
    b = random_rollout(params, jax.random.PRNGKey(7))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = random_rollout(params, jax.random.PRNGKey(8))
    assert not np.array_equal(np.asarray(a[0].targets), np.asarray(c[0].targets))


def test_missions_of_different_sizes_share_one_program():
    from eahrl.sim.scenarios import PRESETS

    step = jax.jit(lambda *args: sim.step(*args))  # a fresh cache, not shared with other tests
    reset = jax.jit(sim.reset)  # eager, a reset compiles a program per operation
    for name in ("train", "E1", "E4"):
        p = PRESETS[name].to_params()
        _, s = reset(jax.random.PRNGKey(0), p)
        step(jax.random.PRNGKey(0), s, jnp.zeros(2), p)
    assert step._cache_size() == 1


def test_safety_zone_is_checked_along_the_segment_not_only_at_its_end(params, jit_step):
    state = constructed_state(params, position=(100.0, 100.0), speed=20.0,
                              obstacles=[(110.0, 109.0)])
    _, new, _, _, _, info = jit_step(jax.random.PRNGKey(0), state, jnp.array([0.0, 0.0]), params)
    end_clearance = np.hypot(*(np.asarray(new.position) - [110.0, 109.0])) - 7.0
    assert end_clearance > params.safety_distance_m  # both endpoints are outside the zone
    assert float(info["min_obstacle_distance_m"]) == pytest.approx(2.0, abs=1e-3)
    assert bool(info["in_safety_zone"])


def test_ray_box_distance_with_a_near_zero_component_of_either_sign():
    from eahrl.sim.geometry import ray_box_distance

    origin = np.array([20.0, 20.0], np.float32)
    for tiny in (-1e-24, -0.0, 0.0, 1e-24):
        # along +x: the wall x = 400 is 380 m away whatever the sign of the tiny y component
        d = float(ray_box_distance(origin, np.array([1.0, tiny], np.float32), 400.0))
        assert d == pytest.approx(380.0), tiny
        # along -y: the wall y = 0 is 20 m away
        assert float(ray_box_distance(origin, np.array([tiny, -1.0], np.float32), 400.0)) == \
            pytest.approx(20.0), tiny
