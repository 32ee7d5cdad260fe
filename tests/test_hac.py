"""HAC with SAC: the upper level's view, hindsight action transitions, the -H bound of failed
tests and crashes, the exemption of windows that reached the target, and several lanes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.agents.hac import HACConfig, HACTrainer, high_bound, high_compose
from eahrl.rl.driver import LoopConfig
from eahrl.rl.sac import SACConfig
from eahrl.sim.observations import llc_core
from eahrl.sim.scenarios import Scenario

SMALL = SACConfig(hidden=(16, 16), buffer_size=2000, batch_size=8, learning_starts=10_000)
EASY = Scenario(name="easy", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                initial_charge=1.0)
PARAMS = EASY.to_params()
LANES = 2

CFG = HACConfig(low=SMALL, high=SMALL, horizon=5, high_buffer_size=100)
TRAINER = HACTrainer(CFG, EASY, LoopConfig(chunk_steps=1, n_envs=LANES))
H = high_bound(PARAMS, CFG.horizon)
_init = jax.jit(TRAINER.init)
_step = jax.jit(TRAINER._step)  # one compiled step serves every test


def _lane_set(lane, i, **fields):
    """Lane ``i`` with ``fields`` replaced."""
    return lane.replace(**{k: getattr(lane, k).at[i].set(v) for k, v in fields.items()})


@jax.jit
def _window_end_lanes(rs, testing, lane_to_end):
    """Lane ``lane_to_end`` on the last step of a window whose subgoal one step cannot reach;
    the other lane in the middle of its window. Traced lane and flag: one program for all."""
    lane = rs.lane
    far = jnp.clip(lane.env.position[lane_to_end] + 150.0, 0.0, PARAMS.area_m)
    lane = _lane_set(lane, lane_to_end, subgoal=far, action=jnp.array([0.7, -0.2]),
                     steps=jnp.int32(4), testing=testing)
    other = 1 - lane_to_end
    lane = _lane_set(lane, other, steps=jnp.int32(0), testing=jnp.array(False),
                     subgoal=jnp.clip(lane.env.position[other] + 150.0, 0.0, PARAMS.area_m))
    return rs.replace(lane=lane), lane.env.position[lane_to_end]


def _window_end(testing: bool, lane_to_end: int = 0):
    rs = _init(jax.random.PRNGKey(0))
    rs, before = _window_end_lanes(rs, jnp.array(testing), jnp.int32(lane_to_end))
    rs, _ = _step(rs, None)
    return rs, np.asarray(before)


@jax.jit
def _upper_views(rs):
    """(view, view of the drone turned by a radian, position) of lane 0."""
    env = jax.tree_util.tree_map(lambda x: x[0], rs.lane.env)
    core = llc_core(env, PARAMS, env.battery_wh)
    target = jnp.array([300.0, 120.0]) / PARAMS.area_m
    view = high_compose(core, target)
    turned = high_compose(llc_core(env.replace(heading=env.heading + 1.0), PARAMS,
                                   env.battery_wh), target)
    return view, turned, env.position


def test_upper_view_holds_the_target_in_the_frame_of_its_action():
    view, turned, position = map(np.asarray, _upper_views(_init(jax.random.PRNGKey(3))))
    target = np.array([300.0, 120.0], np.float32) / PARAMS.area_m
    np.testing.assert_allclose(view[-4:-2], target)
    np.testing.assert_allclose(view[-2:], target - position / PARAMS.area_m, atol=1e-6)
    # turning the drone changes nothing in where the target lies in world coordinates
    np.testing.assert_allclose(turned[-4:], view[-4:])


def test_hindsight_action_transition_stores_the_achieved_subgoal_in_its_lane_only():
    rs, before = _window_end(testing=False, lane_to_end=1)
    np.testing.assert_array_equal(np.asarray(rs.high_buffer.head), [0, 1])
    t = jax.tree_util.tree_map(lambda x: np.asarray(x)[1, 0], rs.high_buffer.data)
    after = t.achieved_goal * PARAMS.area_m
    expected = np.clip((after - before) / CFG.subgoal_range_m, -1.0, 1.0)
    np.testing.assert_allclose(t.action, expected, atol=1e-5)
    assert float(t.reward) == -1.0  # the target was not reached
    assert int(rs.penalties.head) == 0  # not a test: no penalty


def test_failed_subgoal_test_is_penalised_with_minus_h_and_the_proposed_subgoal():
    rs, _ = _window_end(testing=True)
    assert H == 100.0  # 500 mission steps over windows of 5
    assert int(rs.penalties.head) == 1
    pen = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], rs.penalties.data)
    assert float(pen.reward) == -H
    assert float(pen.terminated) == 1.0  # no bootstrap after a failed test
    np.testing.assert_allclose(pen.action, [0.7, -0.2])
    assert int(rs.chunk.tests_failed) == 1


@jax.jit
def _target_ahead(rs):
    """Lane 0 testing a subgoal out of reach, with its target right ahead within one step."""
    lane = rs.lane
    env0 = jax.tree_util.tree_map(lambda x: x[0], lane.env)
    ahead = env0.position + 3.0 * jnp.stack([jnp.cos(env0.heading), jnp.sin(env0.heading)])
    far = jnp.clip(env0.position + 150.0, 0.0, PARAMS.area_m)
    lane = _lane_set(lane, 0, target=ahead, subgoal=far, testing=jnp.array(True),
                     steps=jnp.int32(1))
    return rs.replace(lane=lane)


def test_a_tested_window_that_reached_the_target_is_not_penalised():
    rs, _ = _step(_target_ahead(_init(jax.random.PRNGKey(0))), None)
    assert int(rs.high_buffer.head[0]) == 1  # the window ended on the target
    t = jax.tree_util.tree_map(lambda x: np.asarray(x)[0, 0], rs.high_buffer.data)
    assert float(t.reward) == 0.0
    assert int(rs.penalties.head) == 0


@jax.jit
def _crashing(rs):
    """Lane 0 at the edge of the area, facing out, at full speed."""
    lane = rs.lane
    env0 = jax.tree_util.tree_map(lambda x: x[0], lane.env)
    crashing = env0.replace(position=jnp.array([1.0, 200.0]), heading=jnp.float32(jnp.pi),
                            speed=jnp.float32(PARAMS.max_speed_mps))
    envs = jax.tree_util.tree_map(lambda all_, one: all_.at[0].set(one), lane.env, crashing)
    return rs.replace(lane=lane.replace(env=envs))


@jax.jit
def _relabelled_high_reward(t):
    return TRAINER.high_reward(t.achieved_goal[None], jnp.array([[0.9, 0.9]]),
                               jax.tree_util.tree_map(lambda x: x[None], t.extras))


def test_a_crash_costs_the_lower_bound_and_ends_the_pursuit():
    rs, _ = _step(_crashing(_init(jax.random.PRNGKey(0))), None)
    assert int(rs.high_buffer.head[0]) == 1
    t = jax.tree_util.tree_map(lambda x: np.asarray(x)[0, 0], rs.high_buffer.data)
    assert bool(t.terminated) and bool(t.extras["crash"])
    assert float(t.reward) == -H
    # relabelled, the crash keeps its cost unless the relabelled goal was reached
    assert float(_relabelled_high_reward(t)[0]) == -H


def test_upper_td_targets_are_clipped_to_the_bound():
    assert TRAINER.high.target_bounds == (-H, 0.0)
    assert TRAINER.low.target_bounds is None
