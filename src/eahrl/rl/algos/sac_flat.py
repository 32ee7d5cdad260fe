"""``sac``: the flat SAC baseline (paper 5.2): one policy flies the whole mission.

Observation: :func:`eahrl.sim.observations.flat_observation` (83 floats: the LLC view toward
the current goal survivor, then every candidate's features and the globals). Action: speed
change and heading change in [-1, 1]. Reward: the mission reward
(:class:`eahrl.sim.types.MissionReward`), the same function every algorithm is scored with.
A trained agent is wrapped as a :class:`eahrl.policies.Policy` (deterministic actions) and
scored by :func:`eahrl.evaluation.evaluate`, exactly like the planner.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from eahrl.experiments.task import Task, identity_compose
from eahrl.policies import Policy
from eahrl.rl.sac import SAC
from eahrl.rl.toy_envs import Pendulum
from eahrl.sim.core import reset, step
from eahrl.sim.observations import FLAT_FEATURES, current_goal, flat_observation
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import EnvParams


def goals(state, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """(achieved, desired) goals as the Gymnasium face gives them: position / area."""
    return state.position / params.area_m, current_goal(state) / params.area_m


def flat_observe(state, params: EnvParams):
    achieved, goal = goals(state, params)
    return flat_observation(state, params), achieved, goal


def sac_policy(name: str, sac: SAC, actor_params, observe: Callable, compose: Callable) -> Policy:
    """A trained actor as a Policy: ``observe(state, params)``, deterministic actions."""
    def init(key, state, params):
        return jnp.zeros(())

    def act(key, policy_state, state, params):
        obs, _, goal = observe(state, params)
        return sac.act(actor_params, compose(obs, goal), key, deterministic=True), policy_state

    return Policy(name, init, act)


def sim_evaluator(scenario: Scenario, name: str, observe: Callable, compose: Callable,
                  eval_episodes: int, eval_seed: int):
    from eahrl.evaluation import evaluate

    def run(sac: SAC, actor_params) -> dict:
        policy = sac_policy(name, sac, actor_params, observe, compose)
        return evaluate(policy, scenario, episodes=eval_episodes, seed=eval_seed)

    return run


def flat_task(scenario: Scenario, eval_episodes: int = 200, eval_seed: int = 0) -> Task:
    params = scenario.to_params()

    def sim_step(key, state, action):
        _, state, reward, terminated, truncated, info = step(key, state, action, params)
        return state, reward, terminated, truncated, info

    return Task(
        name=f"sac/{scenario.name}", obs_dim=FLAT_FEATURES, action_dim=2,
        max_episode_steps=int(params.max_steps),
        reset=lambda key: reset(key, params)[1], step=sim_step,
        observe=lambda state: flat_observe(state, params), compose=identity_compose,
        evaluate=sim_evaluator(scenario, "sac", flat_observe, identity_compose, eval_episodes,
                               eval_seed),
        describe={"scenario": scenario.to_dict(), "reward": "mission",
                  "eval_episodes": eval_episodes, "eval_seed": eval_seed})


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
