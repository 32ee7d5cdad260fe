"""The Gymnasium face: registration, env_checker, parity with the JAX core, vector env, render."""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np
import pytest
from conftest import VECTOR_LANES
from gymnasium.utils.env_checker import check_env

import eahrl  # noqa: F401  (registers the env)
from eahrl import sim
from eahrl.envs import SarDeliveryEnv, SarDeliveryGoalVectorEnv, SarDeliveryVectorEnv

# The core side of the parity check, jitted: eager, each step compiles a program per operation.
_core_reset = jax.jit(sim.reset)
_core_step = jax.jit(sim.step)


def test_make_and_env_checker():
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1")
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    _, _, _, _, info = env.step(env.action_space.sample())
    for key in ("delivered", "collision", "depleted", "battery_wh", "energy_wh", "is_success"):
        assert key in info


def test_core_and_gym_env_agree_step_by_step():
    env = SarDeliveryEnv("train")
    params = env.params
    obs, _ = env.reset(seed=5)
    key, reset_key = jax.random.split(jax.random.PRNGKey(5))
    core_obs, state = _core_reset(reset_key, params)
    np.testing.assert_allclose(obs["observation"], np.asarray(core_obs), rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(60):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        key, step_key = jax.random.split(key)
        core_obs, state, core_r, core_term, core_trunc, _ = _core_step(
            step_key, state, action, params)
        obs, r, term, trunc, info = env.step(action)
        np.testing.assert_allclose(obs["observation"], np.asarray(core_obs), atol=1e-5)
        assert r == pytest.approx(float(core_r), abs=1e-5)
        assert (term, trunc) == (bool(core_term), bool(core_trunc))
        if term or trunc:
            break


def test_mission_env_is_not_a_goal_env():
    """Its reward is the mission reward, not a function of the goals: no compute_reward and
    no reward mode to choose (the goal task is eahrl/SarDeliveryGoal-v0,
    tests/test_gym_goal_env.py)."""
    env = SarDeliveryEnv("E2")
    assert not hasattr(env, "compute_reward")
    assert not hasattr(SarDeliveryVectorEnv(2, "E2"), "compute_reward")
    with pytest.raises(TypeError, match="reward_mode"):
        SarDeliveryEnv("E2", reward_mode="goal")


def test_vector_env_runs_n_missions_with_autoreset():
    n = VECTOR_LANES
    venv = SarDeliveryVectorEnv(n, "train")
    obs, _ = venv.reset(seed=0)
    assert obs["observation"].shape == (n, sim.FLAT_FEATURES)
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(160):
        obs, rewards, term, trunc, infos = venv.step(rng.uniform(-1, 1, (n, 2)))
        finished += int(np.sum(term | trunc))
        assert rewards.shape == (n,) and "final_obs" in infos
    assert finished > 0  # random flight ends missions; they restart in the same step


def test_rgb_array_render_headless():
    env = gym.make("eahrl/SarDelivery-v0", scenario="E1", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0  # something was drawn


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="num_envs"):
        SarDeliveryVectorEnv(0, "E1")



@pytest.mark.parametrize("make", [
    lambda: gym.make("eahrl/SarDelivery-v0", scenario="E1"),
    lambda: SarDeliveryVectorEnv(2, "E1"),
    lambda: gym.make("eahrl/SarDeliveryGoal-v0", scenario="E1"),
    lambda: SarDeliveryGoalVectorEnv(2, "E1"),
], ids=["env", "vector", "goal", "goal-vector"])
def test_a_seed_outside_32_bits_is_refused_not_aliased(make):
    # seed 2^32 would have flown the mission of seed 0; the CLI refuses it too
    env = make()
    for seed in (2**32, 2**32 + 5, -1):
        with pytest.raises(ValueError, match=rf"^seed {seed}: seeds must be in \[0, 2\^32\)"):
            env.reset(seed=seed)


def test_every_env_pickles_into_one_that_steps_like_the_original():
    """pickle.loads(pickle.dumps(env)) mid-mission: the twin flies the same steps (the compiled
    programs are rebuilt, the mission in flight is restored)."""
    import pickle

    import gymnasium as gym

    from eahrl.envs.gym_env import SarDeliveryGoalVectorEnv, SarDeliveryVectorEnv

    def same(a, b):
        if isinstance(a, dict):
            return all(same(a[k], b[k]) for k in a)
        return np.array_equal(np.asarray(a), np.asarray(b))

    for env in (gym.make("eahrl/SarDelivery-v0"), gym.make("eahrl/SarDeliveryGoal-v0"),
                SarDeliveryVectorEnv(2), SarDeliveryGoalVectorEnv(2)):
        env.reset(seed=3)
        action = np.full(env.action_space.shape, 0.5, np.float32)
        for _ in range(3):
            env.step(action)
        twin = pickle.loads(pickle.dumps(env))
        for _ in range(4):
            mine, theirs = env.step(action), twin.step(action)
            assert same(mine[0], theirs[0]) and same(mine[1], theirs[1])
