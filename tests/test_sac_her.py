"""SAC + HER on the goal task: the stored reward is the goal task's, recomputed exactly for
relabelled goals; reaching the goal ends the goal phase; the view holds no other target."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.agents.sac_her import her_observe, her_task
from eahrl.rl.buffer import HERConfig, Transition, buffer_add, buffer_init
from eahrl.sim.core import reset, step
from eahrl.sim.goal_task import REACH_TOLERANCE_M, goal_reached
from eahrl.sim.observations import llc_compose
from eahrl.sim.scenarios import Scenario, load_scenario

EASY = Scenario(name="easy", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                initial_charge=1.0)


def _fly(task, params, key, policy, steps):
    """Stored transitions of one mission under ``policy(state) -> action``."""
    state = task.reset(key)
    stored = []
    for _ in range(steps):
        obs, achieved, goal = task.observe(state)
        action = policy(state)
        nxt, reward, terminated, truncated, info = task.step(key, state, action)
        next_obs, achieved, _ = task.observe(nxt)
        t = Transition(obs=obs, action=action, reward=reward, next_obs=next_obs,
                       terminated=terminated, truncated=truncated,
                       success=info["is_success"], achieved_goal=achieved, goal=goal)
        stored.append(task.store(t, state, nxt, info))
        state = nxt
        if bool(terminated | truncated):
            break
    return stored


def _toward_goal(params):
    def policy(state):
        goal = state.targets[state.goal_index]
        bearing = jnp.arctan2(*(goal - state.position)[::-1]) - state.heading
        turn = jnp.clip(jnp.arctan2(jnp.sin(bearing), jnp.cos(bearing)) / 0.5, -1.0, 1.0)
        return jnp.array([1.0, turn])

    return policy


def test_stored_reward_is_the_goal_reward_recomputed_for_any_goal():
    task = her_task(EASY)
    params = EASY.to_params()
    stored = _fly(task, params, jax.random.PRNGKey(1), _toward_goal(params), 200)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *stored)
    # the real goals: recomputation gives the stored reward (to float32 round-off: one step
    # alone and a batch are fused differently by XLA)
    again = task.reward_fn(batch.achieved_goal, batch.goal, batch.extras)
    np.testing.assert_allclose(np.asarray(again), np.asarray(batch.reward), rtol=1e-6,
                               atol=1e-6)
    # every stored step that served the goal scored as reached (the swept-segment test)
    reached = np.asarray(batch.terminated) & ~np.asarray(batch.extras["crash"])
    assert reached.sum() == 2  # the easy mission has two survivors, served in turn
    assert (np.asarray(batch.reward)[reached] > 5.0).all()
    # a relabelled goal: the achieved goal of a later step, reached there and not before
    later = len(stored) // 2
    goal = jnp.broadcast_to(batch.achieved_goal[later], batch.goal.shape)
    relabelled = np.asarray(task.reward_fn(batch.achieved_goal, goal, batch.extras))
    assert relabelled[later] > 5.0


def test_reaching_the_goal_ends_the_goal_phase_while_the_mission_goes_on():
    task = her_task(EASY)
    params = EASY.to_params()
    stored = _fly(task, params, jax.random.PRNGKey(1), _toward_goal(params), 200)
    terminated = [bool(t.terminated) for t in stored]
    first = terminated.index(True)
    assert first < len(stored) - 1  # the mission went on to the second survivor
    assert not bool(stored[first + 1].goal.tolist() == stored[first].goal.tolist())


def test_a_step_clipped_onto_the_reach_circle_counts_as_reached():
    params = EASY.to_params()
    goal = jnp.array([100.0, 100.0])
    # an end point on the circle, off by the round-off of a clipped step
    p1 = goal + jnp.array([params.reach_radius_m + 1e-5, 0.0])
    assert bool(goal_reached(goal, p1 + jnp.array([10.0, 0.0]), p1, params.reach_radius_m))
    outside = goal + jnp.array([params.reach_radius_m + 10 * REACH_TOLERANCE_M, 0.0])
    assert not bool(goal_reached(goal, outside + jnp.array([10.0, 0.0]), outside,
                                 params.reach_radius_m))


def test_the_view_holds_no_target_but_the_goal():
    params = load_scenario("train").to_params()
    _, state = reset(jax.random.PRNGKey(2), params)
    core, _, goal = her_observe(state, params)
    moved = state.replace(targets=state.targets.at[state.goal_index - 1].add(37.0))
    core2, _, goal2 = her_observe(moved, params)
    np.testing.assert_array_equal(np.asarray(core), np.asarray(core2))
    np.testing.assert_array_equal(np.asarray(llc_compose(core, goal)),
                                  np.asarray(llc_compose(core2, goal2)))


def test_relabelled_samples_that_reach_their_goal_are_terminal():
    task = her_task(EASY, HERConfig(("future",), n_sampled_goal=1000))
    params = EASY.to_params()
    stored = _fly(task, params, jax.random.PRNGKey(1), _toward_goal(params), 200)
    buffer = buffer_init(1000, 1, stored[0])
    for t in stored:
        buffer = buffer_add(buffer, jax.tree_util.tree_map(lambda x: x[None], t),
                            task.max_episode_steps)
    batch = task.sample(buffer, jax.random.PRNGKey(0), 512)
    # nearly every sample is relabelled; the ones whose reward carries the reach bonus end
    bonus = np.asarray(batch.reward) > 5.0
    assert bonus.any()
    assert (np.asarray(batch.terminated)[bonus] == 1.0).all()


def test_step_signature_is_the_simulators():
    params = EASY.to_params()
    _, state = reset(jax.random.PRNGKey(0), params)
    out = step(jax.random.PRNGKey(0), state, jnp.zeros(2), params)
    assert len(out) == 6
