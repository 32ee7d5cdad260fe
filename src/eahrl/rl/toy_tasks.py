"""The two toy problems of :mod:`eahrl.rl.toy_envs` as :class:`~eahrl.rl.task.Task` s.

They check that the SAC core and the hindsight buffer learn (tests, ``eahrl bench sac``,
``eahrl train --scenario pendulum|pointgoal``); they fly no missions, so they have no policy.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from eahrl.rl.buffer import HERConfig
from eahrl.rl.sac import SAC
from eahrl.rl.task import Task
from eahrl.rl.toy_envs import Pendulum, PointGoal


def pendulum_task(eval_episodes: int = 10, env: Pendulum | None = None) -> Task:
    """The JAX Pendulum-v1, evaluated by the mean return of deterministic episodes."""
    env = env or Pendulum()

    def observe(state):
        return env.observe(state), jnp.zeros(0), jnp.zeros(0)

    compiled: dict[SAC, Callable] = {}

    def returns_fn(sac: SAC):
        def episode(actor_params, key):
            def body(state, _):
                action = sac.act(actor_params, env.observe(state), key, deterministic=True)
                state, reward, *_ = env.step(key, state, action)
                return state, reward

            _, rewards = jax.lax.scan(body, env.reset(key), None, length=env.max_episode_steps)
            return jnp.sum(rewards)

        return jax.jit(jax.vmap(episode, in_axes=(None, 0)))

    def evaluate(sac: SAC, actor_params) -> dict:
        if sac not in compiled:
            compiled[sac] = returns_fn(sac)
        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(10_000, 10_000 + eval_episodes))
        r = jax.device_get(compiled[sac](actor_params, keys))
        return {"episodes": eval_episodes, "mean_return": float(r.mean()),
                "std_return": float(r.std())}

    return Task(name="sac/pendulum", obs_dim=env.obs_dim, action_dim=env.action_dim,
                max_episode_steps=env.max_episode_steps, reset=env.reset, step=env.step,
                observe=observe, evaluate=evaluate,
                describe={"env": "pendulum", "eval_episodes": eval_episodes})


def point_goal_task(her: HERConfig | None = None, eval_episodes: int = 100,
                    env: PointGoal | None = None) -> Task:
    """The toy goal-reaching task, with (``her``) or without hindsight relabeling."""
    env = env or PointGoal()

    def observe(state):
        return state.position, state.position, state.goal

    def compose(obs, goal):
        return jnp.concatenate([obs, goal], axis=-1)

    compiled = {}

    def rollout_fn(sac):
        def episode(actor_params, key):
            def body(state, _):
                action = sac.act(actor_params, compose(state.position, state.goal), key,
                                 deterministic=True)
                state, reward, _, truncated, info = env.step(key, state, action)
                return state, (reward, info["is_success"])

            _, (rewards, success) = jax.lax.scan(body, env.reset(key), None,
                                                 length=env.max_episode_steps)
            return jnp.sum(rewards), jnp.any(success)

        return jax.jit(jax.vmap(episode, in_axes=(None, 0)))

    def evaluate(sac, actor_params) -> dict:
        if sac not in compiled:
            compiled[sac] = rollout_fn(sac)
        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(20_000, 20_000 + eval_episodes))
        returns, success = jax.device_get(compiled[sac](actor_params, keys))
        return {"episodes": eval_episodes, "mean_return": float(returns.mean()),
                "success_rate": float(success.mean())}

    name = "sac_her/pointgoal" if her else "sac/pointgoal"
    return Task(name=name, obs_dim=2 * env.obs_dim, action_dim=env.action_dim,
                max_episode_steps=env.max_episode_steps, reset=env.reset, step=env.step,
                observe=observe, compose=compose, reward_fn=env.reward, her=her,
                evaluate=evaluate,
                describe={"env": "pointgoal", "eval_episodes": eval_episodes,
                          "her": None if her is None else {
                              "strategies": list(her.strategies),
                              "n_sampled_goal": her.n_sampled_goal}})
