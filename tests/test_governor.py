"""The lidar speed governor: brakes for what the rays see on the path, caps at best range."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.agents.eahrl.governor import (
    STOP_SLACK_M,
    best_range_speed,
    free_range_along,
    govern,
    stopping_speed,
    turn_speed,
)
from eahrl.energy.power_model import electrical_power
from eahrl.sim.core import reset, step
from eahrl.sim.scenarios import load_scenario
from eahrl.sim.types import MAX_OBSTACLES, N_LIDAR_RAYS

PARAMS = load_scenario("E2").to_params()


def _open_state(speed=0.0, obstacle=None):
    """A drone mid-area heading east, with at most one obstacle (centre given)."""
    s = jax.jit(reset)(jax.random.PRNGKey(0), PARAMS)[1]
    obstacles = jnp.full((MAX_OBSTACLES, 2), -1e4)
    mask = jnp.zeros(MAX_OBSTACLES, bool)
    if obstacle is not None:
        obstacles = obstacles.at[0].set(jnp.asarray(obstacle, jnp.float32))
        mask = mask.at[0].set(True)
    return s.replace(position=jnp.array([200.0, 200.0]), heading=jnp.float32(0.0),
                     speed=jnp.float32(speed), obstacles=obstacles, obstacle_mask=mask)


def test_best_range_speed_minimises_energy_per_metre():
    mass = PARAMS.power.airframe_mass_kg + 0.075
    v = float(best_range_speed(PARAMS, mass))
    grid = np.linspace(2.0, 20.0, 2000)
    per_m = np.asarray(electrical_power(PARAMS.power, jnp.asarray(grid), mass)) / grid
    assert abs(v - grid[np.argmin(per_m)]) < 0.1
    assert 8.0 < v < 20.0


def test_stopping_speed_stops_short_of_the_free_range():
    for v0 in (0.0, 6.0, 12.0):
        for free in (10.0, 30.0, 50.0):
            v1 = float(stopping_speed(jnp.float32(v0), jnp.float32(free), PARAMS))
            travelled = 0.5 * (v0 + v1) * PARAMS.dt_s + v1**2 / (2 * PARAMS.max_accel_mps2)
            if v1 > 0:  # at the root the step plus a full brake ends at the zone's edge
                assert travelled + PARAMS.safety_distance_m + STOP_SLACK_M == pytest.approx(
                    free, abs=1e-3)
    assert float(stopping_speed(jnp.float32(12.0), jnp.float32(5.0), PARAMS)) == 0.0


def test_free_range_covers_the_path_not_the_side():
    far = PARAMS.lidar_range_m
    ranges = jnp.full(N_LIDAR_RAYS, far)
    assert float(free_range_along(ranges, 0.0, PARAMS)) == pytest.approx(far)
    ahead = ranges.at[3].set(20.0)  # the middle ray: straight ahead
    assert float(free_range_along(ahead, 0.0, PARAMS)) == pytest.approx(20.0)
    side = ranges.at[0].set(5.0)  # the ray 90 degrees to the right, 5 m lateral
    assert float(free_range_along(side, 0.0, PARAMS)) == pytest.approx(far)
    # A turn of 15 degrees toward the ray at 30 degrees puts it among the bracketing rays.
    beside = ranges.at[4].set(30.0)
    got = float(free_range_along(beside, float(np.pi / 12), PARAMS))
    assert got == pytest.approx(30.0 * np.cos(np.pi / 12), rel=1e-4)


def test_governor_only_lowers_speed_and_never_touches_the_turn():
    @jax.jit
    def governed_random_actions(key):
        keys = jax.random.split(key, 256)
        states = jax.vmap(lambda k: reset(k, PARAMS)[1])(keys)
        states = states.replace(speed=jax.random.uniform(keys[0], (256,), maxval=20.0))
        actions = jax.random.uniform(keys[1], (256, 2), minval=-1.0, maxval=1.0)
        return actions, jax.vmap(govern, in_axes=(0, 0, None))(states, actions, PARAMS)

    actions, out = governed_random_actions(jax.random.PRNGKey(1))
    assert np.all(np.asarray(out[:, 0]) <= np.asarray(actions[:, 0]) + 1e-6)
    assert np.array_equal(np.asarray(out[:, 1]), np.asarray(actions[:, 1]))


def test_governor_brakes_before_an_obstacle_ahead_and_stops_short_of_it():
    """Full throttle at an obstacle 60 m ahead: the governed drone never enters its safety
    zone; the ungoverned one hits it."""
    state = _open_state(speed=12.0, obstacle=(200.0 + 60.0 + PARAMS.obstacle_radius_m, 200.0))
    key = jax.random.PRNGKey(0)

    @jax.jit
    def fly(governed):
        """20 steps at full throttle; whether any entered the safety zone or hit."""
        def body(s, _):
            a = jnp.array([1.0, 0.0])
            a = jnp.where(governed, govern(s, a, PARAMS), a)
            _, s, _, _, _, info = step(key, s, a, PARAMS)
            return s, info["in_safety_zone"] | info["collision"]

        s, zone = jax.lax.scan(body, state, None, length=20)
        return s, zone.any()

    governed, hit_governed = fly(jnp.array(True))
    _, hit_free = fly(jnp.array(False))
    assert bool(hit_free) and not bool(hit_governed)
    assert float(governed.speed) < 1.0  # it came to rest in front of the obstacle


def test_governor_caps_cruise_in_the_open():
    """In the open the governor settles where it can still stop within the lidar's range,
    never above best range."""
    key = jax.random.PRNGKey(0)

    @jax.jit
    def cruise(s):
        def body(s, _):
            a = govern(s, jnp.array([1.0, 0.0]), PARAMS)
            _, s, *_ = step(key, s, a, PARAMS)
            return s.replace(position=jnp.array([200.0, 200.0])), None  # stay mid-area

        return jax.lax.scan(body, s, None, length=30)[0]

    s = cruise(_open_state(speed=0.0))
    mass = s.total_mass_kg(PARAMS)
    cap = min(float(best_range_speed(PARAMS, mass)),
              float(stopping_speed(s.speed, jnp.float32(PARAMS.lidar_range_m), PARAMS)) + 0.5)
    assert 9.0 < float(s.speed) <= cap + 1e-3


def test_turn_speed_is_free_ahead_and_bounds_the_circle_around_a_goal_beside():
    s = _open_state(speed=10.0)
    ahead = jnp.array([260.0, 200.0])
    assert float(turn_speed(s, ahead, PARAMS)) == np.inf
    beside = jnp.array([200.0, 215.0])  # 15 m to the left: inside the 19 m circle at 10 m/s
    v = float(turn_speed(s, beside, PARAMS))
    assert 0.0 < v < 10.0
    # at that speed the tightest left turn passes the goal at half the reach radius
    rho = v / PARAMS.max_yaw_rate_rps
    centre = np.array([200.0, 200.0 + rho])
    gap = rho - np.linalg.norm(np.asarray(beside) - centre)
    assert gap == pytest.approx(0.5 * PARAMS.reach_radius_m, abs=1e-3)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_the_turn_cap_ends_the_orbit_around_a_goal_inside_the_turning_circle(side):
    """Held at 10 m/s with a full turn toward a survivor 15 m to one side, the drone orbits
    it for ever (its tightest circle has a 19 m radius); with the turn cap it reaches it."""
    state = _open_state(speed=10.0)
    goal = jnp.array([200.0, 200.0 + side * 15.0])
    targets = state.targets.at[0].set(goal)
    state = state.replace(targets=targets, target_mask=jnp.arange(targets.shape[0]) == 0,
                          served=jnp.zeros(targets.shape[0], bool))

    def reaches(capped):
        return bool(_orbit(state, goal, jnp.float32(side), jnp.array(capped)))

    assert not reaches(False) and reaches(True)


@jax.jit
def _orbit(state, goal, side, capped):
    """40 steps of a full turn toward ``side``: whether the drone served the first target.
    One program for both sides and both governors (a served target stays served)."""
    key = jax.random.PRNGKey(0)

    def body(s, _):
        a = jnp.array([0.0, 1.0]) * side
        a = jnp.where(capped, govern(s, a, PARAMS, goal), govern(s, a, PARAMS))
        s = step(key, s, a, PARAMS)[1]
        # it only circles: a full battery keeps it flying
        return s.replace(battery_wh=jnp.where(s.served[0], s.battery_wh,
                                              jnp.float32(PARAMS.battery_wh))), None

    return jax.lax.scan(body, state, None, length=40)[0].served[0]


def test_the_turn_cap_is_one_of_the_governors_caps():
    from eahrl.agents.eahrl.config import EAHRLConfig

    with pytest.raises(ValueError, match="turn_cap: only with governor=true"):
        EAHRLConfig(turn_cap=True)
    assert EAHRLConfig(turn_cap=True, governor=True).turn_cap
