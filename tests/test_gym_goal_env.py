"""The goal environment ``eahrl/SarDeliveryGoal-v0`` keeps the goal-env contract:
the step's reward is ``compute_reward(achieved_goal, desired_goal, info)``, also for relabelled
goals and in batches; an episode is one leg (it ends on reaching the goal); the observation
carries no goal information; SB3's ``check_env`` passes on both environments (when SB3 is
installed: the ``sb3`` extra)."""

from __future__ import annotations

import copy
import functools
import warnings

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import eahrl  # noqa: F401  (registers the environments)
from eahrl import sim
from eahrl.envs import (
    ENV_ID,
    GOAL_ENV_ID,
    SarDeliveryEnv,
    SarDeliveryGoalEnv,
    SarDeliveryGoalVectorEnv,
    gym_env,
)
from eahrl.envs.gym_env import StepInfo, goal_observation, goal_reward_np
from eahrl.sim import goal_task
from eahrl.sim.observations import LLC_CORE
from eahrl.sim.scenarios import PRESETS, with_overrides

OPEN = with_overrides(PRESETS["E1"], name="open", n_obstacles=0)  # nothing to crash into


def toward_goal(obs, rng, noise=0.3, cruise_mps=12.0):
    """Steer at the goal (with some noise): legs that reach it, not only crashes."""
    core, goal = obs["observation"], obs["desired_goal"]
    heading = np.arctan2(core[2], core[3])
    delta = goal - core[:2]
    turn = np.arctan2(np.sin(np.arctan2(delta[1], delta[0]) - heading),
                      np.cos(np.arctan2(delta[1], delta[0]) - heading))
    speed = float(np.linalg.norm(core[4:6])) * 20.0
    action = np.array([(cruise_mps - speed) / 2.0, turn / (np.pi / 6)])
    return np.clip(action + rng.normal(0.0, noise, 2), -1.0, 1.0).astype(np.float32)


def fly_leg(env, seed, rng, policy="goal", limit=600):
    """One episode: (observations before each step, steps as (obs, reward, term, trunc, info))."""
    obs, _ = env.reset(seed=seed)
    before, steps = [], []
    for _ in range(limit):
        action = (toward_goal(obs, rng) if policy == "goal"
                  else rng.uniform(-1, 1, 2).astype(np.float32))
        before.append(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        steps.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            return before, steps
    raise AssertionError("the leg did not end")


# Jitted: eager, the observation and the distance compile a program per operation.
_goal_observation = jax.jit(goal_observation)
_point_segment_distance = jax.jit(sim.geometry.point_segment_distance)


@functools.partial(jax.jit, static_argnums=1)
def _jax_goal_reward(params, reward, achieved, desired, p0, other):
    return (goal_task.goal_reward(params, reward, achieved, desired, p0, other),
            goal_task.reached_scaled(params, achieved, desired, p0))


def jax_goal_reward(env, achieved, desired, p0, other, length=600):
    """The reward as :mod:`eahrl.sim.goal_task` (JAX) defines it, and its reach test.
    Both are per step, so the steps are padded to ``length`` (repeating the last) and one
    program serves legs of every length."""
    n = len(achieved)
    pad = [np.pad(np.asarray(x), [(0, length - n)] + [(0, 0)] * (np.ndim(x) - 1), mode="edge")
           for x in (achieved, desired, p0, other)]
    reward, reached = _jax_goal_reward(env.params, env.reward, *map(jnp.asarray, pad))
    return np.asarray(reward)[:n], np.asarray(reached)[:n]


@pytest.fixture(scope="module")
def env():
    return SarDeliveryGoalEnv("E1")


# ---------------------------------------------------------------------------------------------
# Registration and the Gymnasium checker.
# ---------------------------------------------------------------------------------------------


def test_both_ids_registered_and_pass_gymnasiums_checker():
    goal = gym.make(GOAL_ENV_ID, scenario="E1")
    assert isinstance(goal, SarDeliveryGoalEnv)  # unwrapped: compute_reward reachable
    check_env(goal.unwrapped, skip_render_check=True)
    obs, info = goal.reset(seed=0)
    assert obs["observation"].shape == (LLC_CORE,) and obs["observation"].dtype == np.float32
    assert goal.observation_space.contains(obs)
    assert set(info) == {"battery_wh", "goal_index"}
    _, _, _, _, info = goal.step(goal.action_space.sample())
    for key in ("p0", "goal_free_reward", "is_success", "crashed", "mission_success",
                "collision", "depleted", "battery_wh", "delivered"):
        assert key in info
    assert info["p0"].dtype == np.float32 and info["p0"].shape == (2,)
    assert isinstance(gym.make(ENV_ID, scenario="E1").unwrapped, SarDeliveryEnv)
    assert (gym_env.ENV_ID, gym_env.GOAL_ENV_ID) == (ENV_ID, GOAL_ENV_ID)
    venv = gym.make_vec(GOAL_ENV_ID, num_envs=2, vectorization_mode="vector_entry_point",
                        scenario="E1")
    assert isinstance(venv, SarDeliveryGoalVectorEnv)


def test_same_seed_same_mission_as_the_mission_env(env):
    mission = SarDeliveryEnv("E1")
    for seed in (0, 7):
        obs, info = env.reset(seed=seed)
        m_obs, _ = mission.reset(seed=seed)
        np.testing.assert_array_equal(np.asarray(env.state.targets),
                                      np.asarray(mission.state.targets))
        np.testing.assert_array_equal(obs["desired_goal"], m_obs["desired_goal"])
        np.testing.assert_array_equal(obs["achieved_goal"], m_obs["achieved_goal"])
        assert info["goal_index"] == int(mission.state.goal_index)


# ---------------------------------------------------------------------------------------------
# The reward is compute_reward, for the real goal and for relabelled ones.
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("scenario,policy,seeds", [
    ("E1", "random", (0, 1, 2)), ("E1", "goal", (3, 4)), (OPEN, "goal", (5, 6, 7))])
def test_step_reward_is_compute_reward_on_rollouts_relabelled_goals_included(
        scenario, policy, seeds):
    """Exact equality (==) everywhere between the step's reward and compute_reward, one by one
    and in batches; against goal_task's JAX formulas within 1e-5 (the env computes in float32
    NumPy), with the same reach decisions."""
    env = SarDeliveryGoalEnv(scenario)
    rng = np.random.default_rng(seeds[0])
    reached_legs = 0
    for seed in seeds:
        before, steps = fly_leg(env, seed, rng, policy)
        achieved = np.stack([s[0]["achieved_goal"] for s in steps])
        desired = np.stack([s[0]["desired_goal"] for s in steps])
        rewards = np.array([s[1] for s in steps], np.float32)
        infos = [s[4] for s in steps]
        # Single steps: the reward is compute_reward, as SB3's checker calls it.
        for (obs, reward, _, _, info), prev in zip(steps, before, strict=True):
            assert isinstance(reward, float)
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            np.testing.assert_array_equal(info["p0"], prev["achieved_goal"])
            np.testing.assert_array_equal(obs["desired_goal"], before[0]["desired_goal"])
        # The episode's goal in one batch, with info as a list, an object array, a dict.
        batched = {"p0": np.stack([i["p0"] for i in infos]),
                   "goal_free_reward": np.array([i["goal_free_reward"] for i in infos])}
        for info_arg in (infos, np.array(infos), batched):
            got = env.compute_reward(achieved, desired, info_arg)
            assert got.dtype == np.float32 and got.shape == rewards.shape
            np.testing.assert_array_equal(got, rewards)
        # Relabelled goals, HER's "future": the achieved goal of a later step of the episode.
        n = len(steps)
        later = np.array([rng.integers(t, n) for t in range(n)])
        relabelled = achieved[later]
        batch = env.compute_reward(achieved, relabelled, np.array(infos))
        one_by_one = np.array([env.compute_reward(achieved[t], relabelled[t], infos[t])
                               for t in range(n)], np.float32)
        np.testing.assert_array_equal(batch, one_by_one)
        # Both against the JAX definition, reach decisions included.
        p0 = batched["p0"]
        other = batched["goal_free_reward"].astype(np.float32)
        for goals, got in ((desired, rewards), (relabelled, batch)):
            want, reached = jax_goal_reward(env, achieved, goals, p0, other)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
            _, hit = goal_reward_np(env._c, achieved, goals, p0, other)
            np.testing.assert_array_equal(hit, reached)
            if goals is relabelled:  # a goal the step itself ends at is reached
                assert hit[later == np.arange(n)].all()
            else:  # the real goal: reached on the last step at most, as is_success says
                np.testing.assert_array_equal(hit, [i["is_success"] for i in infos])
        assert all(i["goal_free_reward"] <= -env.reward.step for i in infos)  # costs only
        reached_legs += bool(infos[-1]["is_success"])
    if policy == "goal" and scenario is OPEN:
        assert reached_legs == len(seeds)


def test_the_numpy_reward_is_goal_tasks_on_random_steps(env):
    """goal_reward_np (the env's float32 NumPy reward) against goal_task's JAX definition on
    random steps, goals at, near and far from the segment: within 1e-5, same reach decisions."""
    rng = np.random.default_rng(7)
    n = 600
    p0 = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    achieved = (p0 + rng.normal(0, 0.03, (n, 2))).astype(np.float32)
    near = achieved + rng.normal(0, env.params.reach_radius_m / env.params.area_m, (n, 2))
    desired = np.where(rng.uniform(size=(n, 1)) < 0.5, near, rng.uniform(0, 1, (n, 2)))
    desired = desired.astype(np.float32)
    other = rng.uniform(-25, 0, n).astype(np.float32)
    want, reached = jax_goal_reward(env, achieved, desired, p0, other)
    got, hit = goal_reward_np(env._c, achieved, desired, p0, other)
    assert 0 < hit.sum() < n
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    np.testing.assert_array_equal(hit, reached)


def test_compute_reward_shapes_and_what_it_needs(env):
    obs, _ = env.reset(seed=2)
    obs, reward, _, _, info = env.step(np.array([0.5, 0.1], np.float32))
    single = env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    assert isinstance(single, np.float32) and single == reward
    # SB3's checker: two copies of the step, info as an object array of dicts.
    pair = env.compute_reward(np.stack([obs["achieved_goal"]] * 2),
                              np.stack([obs["desired_goal"]] * 2), np.array([info, info]))
    assert pair.shape == (2,) and pair.dtype == np.float32 and pair[0] == reward
    # Without the step's info there is no reward to compute: SB3's HerReplayBuffer hands
    # over empty dicts unless copy_info_dict=True, and the message says so.
    for missing in ({}, [{}, {}], {"p0": info["p0"]}):
        goals = obs["achieved_goal"] if isinstance(missing, dict) else np.zeros((2, 2))
        with pytest.raises(ValueError, match="copy_info_dict") as err:
            env.compute_reward(goals, goals, missing)
        assert "\n" not in str(err.value)


def test_a_step_info_deep_copies_cheaply_and_correctly(env):
    """StepInfo's deep copy shares only immutable values (p0 is read-only)."""
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert isinstance(info, StepInfo) and isinstance(info, dict)
    assert not info["p0"].flags.writeable
    assert copy.deepcopy(info) is info
    info["terminal_observation"] = {"observation": np.ones(3)}  # what SB3's DummyVecEnv adds
    clone = copy.deepcopy(info)
    assert clone == {k: v for k, v in clone.items()} and clone is not info
    clone["terminal_observation"]["observation"][0] = 5.0
    assert info["terminal_observation"]["observation"][0] == 1.0


# ---------------------------------------------------------------------------------------------
# One leg per episode.
# ---------------------------------------------------------------------------------------------


def test_the_episode_ends_on_reaching_the_goal():
    env = SarDeliveryGoalEnv(OPEN)
    rng = np.random.default_rng(0)
    before, steps = fly_leg(env, 11, rng, policy="goal")
    obs, reward, terminated, truncated, info = steps[-1]
    assert terminated and not truncated and info["is_success"] and not info["crashed"]
    assert reward > env.reward.reached - 1.0
    assert not any(s[4]["is_success"] for s in steps[:-1])
    # The segment of the last step passed within the reach radius of the goal.
    a = env.params.area_m
    gap = _point_segment_distance(
        jnp.asarray(obs["desired_goal"]) * a, jnp.asarray(info["p0"]) * a,
        jnp.asarray(obs["achieved_goal"]) * a)
    assert float(gap) <= env.params.reach_radius_m + goal_task.REACH_TOLERANCE_M
    # The mission goes on (other survivors are left), but the leg is over.
    assert not info["mission_success"] and info["delivered"] >= 1
    with pytest.warns(UserWarning, match="terminated = True"):
        obs2, reward2, terminated2, truncated2, info2 = env.step(np.zeros(2, np.float32))
    assert (reward2, terminated2, truncated2, info2) == (0.0, True, False, {})
    for key in obs:
        np.testing.assert_array_equal(obs2[key], obs[key])
    # reset() starts the next leg.
    obs, _ = env.reset(seed=12)
    _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
    assert not terminated and not truncated


def test_a_crash_ends_the_leg_and_costs_the_crash():
    env = SarDeliveryGoalEnv("E1")
    env.reset(seed=4)
    for _ in range(600):  # full throttle straight ahead: an obstacle or the edge
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated or truncated:
            break
    assert terminated and info["crashed"] and not info["is_success"]
    assert info["goal_free_reward"] <= -env.reward.crash


def test_the_leg_is_truncated_at_the_step_limit():
    env = SarDeliveryGoalEnv(with_overrides(PRESETS["E1"], name="short", max_steps=3))
    env.reset(seed=0)
    hover = np.array([-1.0, 0.0], np.float32)
    flags = [env.step(hover)[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    with pytest.warns(UserWarning, match="truncated = True"):
        assert env.step(hover)[1:4] == (0.0, False, True)


def test_bad_actions_are_refused(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.step(np.zeros(3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.step(np.array([1e300, -1e300]))  # finite: clipped, flown


# ---------------------------------------------------------------------------------------------
# The observation holds no goal information.
# ---------------------------------------------------------------------------------------------


def test_the_observation_does_not_depend_on_where_the_goals_are(env):
    env.reset(seed=3)
    state = env.state
    goal = int(state.goal_index)
    others = np.array([i for i in range(state.targets.shape[0]) if i != goal])
    moved = state.replace(targets=state.targets.at[others].set(
        jnp.asarray([env.params.area_m - 20.0, env.params.area_m - 30.0])))
    base, alt = _goal_observation(state, env.params), _goal_observation(moved, env.params)
    for key in base:
        np.testing.assert_array_equal(np.asarray(base[key]), np.asarray(alt[key]))
    # Another goal changes the desired goal only.
    regoaled = state.replace(goal_index=jnp.int32(others[0]))
    other_goal = _goal_observation(regoaled, env.params)
    np.testing.assert_array_equal(np.asarray(other_goal["observation"]),
                                  np.asarray(base["observation"]))
    assert not np.array_equal(np.asarray(other_goal["desired_goal"]),
                              np.asarray(base["desired_goal"]))
    # Flown: the same actions from the moved layout give the same observations.
    twin = SarDeliveryGoalEnv("E1")
    twin.reset(seed=3)
    twin._state = moved
    rng = np.random.default_rng(1)
    for _ in range(5):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        a, *_ = env.step(action)
        b, *_ = twin.step(action)
        np.testing.assert_array_equal(a["observation"], b["observation"])


# ---------------------------------------------------------------------------------------------
# The vector goal env.
# ---------------------------------------------------------------------------------------------


def test_vector_goal_env_rewards_are_compute_reward_and_legs_restart():
    n = 6
    venv = SarDeliveryGoalVectorEnv(n, OPEN)
    single = SarDeliveryGoalEnv(OPEN)
    obs, _ = venv.reset(seed=3)
    rng = np.random.default_rng(0)
    finished = reached = 0
    for _ in range(150):
        actions = np.stack([toward_goal({k: v[i] for k, v in obs.items()}, rng)
                            for i in range(n)])
        states_before, obs_before = venv.states, obs
        obs, rewards, term, trunc, infos = venv.step(actions)
        last = infos["final_obs"]
        np.testing.assert_array_equal(
            venv.compute_reward(last["achieved_goal"], last["desired_goal"], infos), rewards)
        np.testing.assert_array_equal(infos["p0"], obs_before["achieved_goal"])
        done = term | trunc
        np.testing.assert_array_equal(infos["_final_obs"], done)
        for i in np.flatnonzero(done):
            assert int(venv.states.step[i]) == 0  # a fresh mission in that lane
            # The single env flying lane i's leg from the same state, same action, same goal.
            single.reset(seed=0)
            single._state = jax.tree_util.tree_map(lambda x, i=i: x[i], states_before)
            single._obs = {k: v[i].copy() for k, v in obs_before.items()}
            single._obs["achieved_goal"].flags.writeable = False
            s_obs, s_reward, s_term, s_trunc, s_info = single.step(actions[i])
            # vmapped XLA may round differently from the single step by an ulp or so
            assert (s_term, s_trunc) == (term[i], trunc[i])
            assert s_reward == pytest.approx(float(rewards[i]), abs=1e-5)
            for key in s_obs:
                np.testing.assert_allclose(s_obs[key], last[key][i], rtol=0, atol=1e-6)
        finished += int(done.sum())
        reached += int(infos["is_success"].sum())
    assert finished >= n and reached >= 1


# ---------------------------------------------------------------------------------------------
# Stable-Baselines3 (the sb3 extra; skipped without it).
# ---------------------------------------------------------------------------------------------


def test_sb3_check_env_passes_on_both_envs():
    env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a warning
        env_checker.check_env(SarDeliveryEnv("E1"))
        env_checker.check_env(SarDeliveryGoalEnv("E1"))
        # gym.make hands out the goal env itself (Gymnasium's wrappers would hide
        # compute_reward from SB3's checker and HER)
        env_checker.check_env(gym.make(GOAL_ENV_ID, scenario="E2"))
        env_checker.check_env(gym.make(ENV_ID, scenario="E2"))


def test_sb3_sac_her_trains_on_the_goal_env():
    sb3 = pytest.importorskip("stable_baselines3")
    env = gym.make(GOAL_ENV_ID, scenario="E1")
    kwargs = dict(learning_starts=40, batch_size=32, buffer_size=1000, seed=0, device="cpu",
                  policy_kwargs=dict(net_arch=[16]))
    model = sb3.SAC("MultiInputPolicy", env, replay_buffer_class=sb3.HerReplayBuffer,
                    replay_buffer_kwargs=dict(n_sampled_goal=4, copy_info_dict=True), **kwargs)
    model.learn(total_timesteps=80)
    assert model.num_timesteps == 80
    # Without copy_info_dict SB3 hands compute_reward empty infos: refused, saying what to do.
    model = sb3.SAC("MultiInputPolicy", env, replay_buffer_class=sb3.HerReplayBuffer, **kwargs)
    with pytest.raises(ValueError, match="copy_info_dict"):
        model.learn(total_timesteps=80)
