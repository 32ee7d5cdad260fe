"""SAC + HER on the goal task: the stored reward is the goal task's, recomputed exactly for
relabelled goals; reaching the goal ends the goal phase; the view holds no other target."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.agents.sac_her import her_observe, her_task
from eahrl.rl.buffer import HERConfig, Transition, buffer_add, buffer_init
from eahrl.sim.core import reset, step
from eahrl.sim.goal_task import REACH_TOLERANCE_M, goal_reached
from eahrl.sim.observations import llc_compose
from eahrl.sim.scenarios import Scenario, load_scenario

EASY = Scenario(name="easy", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                initial_charge=1.0)


TASK = her_task(EASY)
STEPS = 200


def _toward_goal(state):
    goal = state.targets[state.goal_index]
    bearing = jnp.arctan2(*(goal - state.position)[::-1]) - state.heading
    turn = jnp.clip(jnp.arctan2(jnp.sin(bearing), jnp.cos(bearing)) / 0.5, -1.0, 1.0)
    return jnp.array([1.0, turn])


@jax.jit
def _flight(key):
    """Stored transitions of ``STEPS`` steps toward the goal, and whether the mission had
    ended by each: one compiled scan rather than hundreds of small eager programs."""
    def body(carry, _):
        state, (obs, achieved, goal) = carry
        action = _toward_goal(state)
        nxt, reward, terminated, truncated, info = TASK.step(key, state, action)
        seen = TASK.observe(nxt)  # this step's next view is the next step's view
        next_obs, achieved, _ = seen
        t = Transition(obs=obs, action=action, reward=reward, next_obs=next_obs,
                       terminated=terminated, truncated=truncated,
                       success=info["is_success"], achieved_goal=achieved, goal=goal)
        return (nxt, seen), (TASK.store(t, state, nxt, info), terminated | truncated)

    state = TASK.reset(key)
    _, (stored, done) = jax.lax.scan(body, (state, TASK.observe(state)), None, length=STEPS)
    return stored, done


@pytest.fixture(scope="module")
def stored():
    """The stored transitions of one mission, up to and including the step that ends it."""
    batch, done = _flight(jax.random.PRNGKey(1))
    done = np.asarray(done)
    n = int(np.argmax(done)) + 1 if done.any() else STEPS
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], batch)


def _len(batch):
    return int(batch.reward.shape[0])


def test_stored_reward_is_the_goal_reward_recomputed_for_any_goal(stored):
    task, batch = TASK, stored
    # the real goals: recomputation gives the stored reward (to float32 round-off: one step
    # alone and a batch are fused differently by XLA)
    again = jax.jit(task.reward_fn)(batch.achieved_goal, batch.goal, batch.extras)
    np.testing.assert_allclose(np.asarray(again), np.asarray(batch.reward), rtol=1e-6,
                               atol=1e-6)
    # every stored step that served the goal scored as reached (the swept-segment test)
    reached = np.asarray(batch.terminated) & ~np.asarray(batch.extras["crash"])
    assert reached.sum() == 2  # the easy mission has two survivors, served in turn
    assert (np.asarray(batch.reward)[reached] > 5.0).all()
    # a relabelled goal: the achieved goal of a later step, reached there and not before
    later = _len(batch) // 2
    goal = np.broadcast_to(np.asarray(batch.achieved_goal[later]), batch.goal.shape)
    relabelled = np.asarray(jax.jit(task.reward_fn)(batch.achieved_goal, goal, batch.extras))
    assert relabelled[later] > 5.0


def test_reaching_the_goal_ends_the_goal_phase_while_the_mission_goes_on(stored):
    terminated = [bool(t) for t in np.asarray(stored.terminated)]
    first = terminated.index(True)
    assert first < _len(stored) - 1  # the mission went on to the second survivor
    goals = np.asarray(stored.goal)
    assert not bool(goals[first + 1].tolist() == goals[first].tolist())


_goal_reached = jax.jit(goal_reached)


def test_a_step_clipped_onto_the_reach_circle_counts_as_reached():
    params = EASY.to_params()
    goal = np.array([100.0, 100.0], np.float32)
    # an end point on the circle, off by the round-off of a clipped step
    p1 = goal + np.array([params.reach_radius_m + 1e-5, 0.0], np.float32)
    assert bool(_goal_reached(goal, p1 + np.float32([10.0, 0.0]), p1, params.reach_radius_m))
    outside = goal + np.array([params.reach_radius_m + 10 * REACH_TOLERANCE_M, 0.0], np.float32)
    assert not bool(_goal_reached(goal, outside + np.float32([10.0, 0.0]), outside,
                                  params.reach_radius_m))


TRAIN = load_scenario("train").to_params()


@jax.jit
def _views(key):
    """The views of a state and of the same state with every other target moved."""
    _, state = reset(key, TRAIN)
    moved = state.replace(targets=state.targets.at[state.goal_index - 1].add(37.0))
    both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), state, moved)
    core, _, goal = jax.vmap(lambda s: her_observe(s, TRAIN))(both)
    view = llc_compose(core, goal)
    return core[0], core[1], view[0], view[1]


def test_the_view_holds_no_target_but_the_goal():
    core, core2, view, view2 = _views(jax.random.PRNGKey(2))
    np.testing.assert_array_equal(np.asarray(core), np.asarray(core2))
    np.testing.assert_array_equal(np.asarray(view), np.asarray(view2))


FUTURE = her_task(EASY, HERConfig(("future",), n_sampled_goal=1000))


@jax.jit
def _relabelled_batch(stored, key):
    """Every stored step added one at a time to a hindsight buffer, then a sample of it."""
    first = jax.tree_util.tree_map(lambda x: x[0], stored)
    buffer = buffer_init(1000, 1, first)

    def add(buffer, t):
        return buffer_add(buffer, jax.tree_util.tree_map(lambda x: x[None], t),
                          FUTURE.max_episode_steps), None

    buffer, _ = jax.lax.scan(add, buffer, stored)
    return FUTURE.sample(buffer, key, 512)


def test_relabelled_samples_that_reach_their_goal_are_terminal(stored):
    # the flight's stored transitions do not depend on the HER settings, only the sampling
    batch = _relabelled_batch(stored, jax.random.PRNGKey(0))
    # nearly every sample is relabelled; the ones whose reward carries the reach bonus end
    bonus = np.asarray(batch.reward) > 5.0
    assert bonus.any()
    assert (np.asarray(batch.terminated)[bonus] == 1.0).all()


def _one_step(key):
    params = EASY.to_params()
    _, state = reset(key, params)
    return step(key, state, jnp.zeros(2), params)


def test_step_signature_is_the_simulators():
    # traced, not compiled: the signature is all this asks about
    out = jax.eval_shape(_one_step, jax.random.PRNGKey(0))
    assert len(out) == 6
