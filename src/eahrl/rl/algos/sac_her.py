"""``sac_her``: flat SAC with goal-conditioned observations and the hindsight replay buffer.

The goal it chases in a multi-target mission is the simulator's *current goal*
(:func:`eahrl.sim.observations.current_goal`): the nearest unserved survivor, chosen at reset
and re-chosen each time the current one is served, the same ``desired_goal`` the Gymnasium
face exposes. Its reward is sparse: 1 when the drone ends the step within the reach radius of
the goal, else 0 (recomputed for relabeled goals). That is the Gymnasium face's
``compute_reward`` (0 / -1) shifted by one, and the shift matters here: a crash ends the
episode, and with -1 per step ending early *saves* penalties, so the agent learns to crash (the
first reproduction measured 100 % collisions on E1-E4). With 0 / 1 a crash forfeits the goal's
reward instead. A mission
still ends on success (all served), collision, depletion or the step limit, and the agent is
scored on the mission metrics by :func:`eahrl.evaluation.evaluate` like every other one.

Observation: the flat view without its three goal-relative features, plus the position /
area and the heading (sin, cos) — the goal-free part the buffer stores. ``compose`` appends
the goal (/ area) and recomputes distance and relative bearing to it, so a relabeled goal
gets a consistent observation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.envs.gym_env import GOAL_REACHED_REWARD, GOAL_STEP_REWARD
from eahrl.experiments.task import Task
from eahrl.rl.algos.sac_flat import goals, sim_evaluator
from eahrl.rl.buffer import HERConfig
from eahrl.rl.toy_envs import PointGoal
from eahrl.sim.core import reset, step
from eahrl.sim.observations import FLAT_FEATURES, flat_observation
from eahrl.sim.scenarios import Scenario
from eahrl.sim.types import EnvParams

GOAL_RELATIVE = 3  # flat_observation starts with distance, sin and cos of the goal bearing
CORE_FEATURES = FLAT_FEATURES - GOAL_RELATIVE + 4  # + position (2) + heading (sin, cos)
HER_FEATURES = CORE_FEATURES + 2 + GOAL_RELATIVE

__all__ = ["HERConfig", "her_task", "point_goal_task", "compose_goal"]


def her_observe(state, params: EnvParams):
    achieved, goal = goals(state, params)
    core = jnp.concatenate([flat_observation(state, params)[GOAL_RELATIVE:], achieved,
                            jnp.stack([jnp.sin(state.heading), jnp.cos(state.heading)])])
    return core.astype(jnp.float32), achieved, goal


def compose_goal(core: jax.Array, goal: jax.Array) -> jax.Array:
    """Network input: core, goal, and distance and bearing (sin, cos) to it from the heading."""
    position, sin_h, cos_h = core[..., -4:-2], core[..., -2], core[..., -1]
    delta = goal - position
    dist = jnp.linalg.norm(delta, axis=-1)
    safe = jnp.maximum(dist, 1e-6)
    sin_b = (delta[..., 1] * cos_h - delta[..., 0] * sin_h) / safe
    cos_b = (delta[..., 0] * cos_h + delta[..., 1] * sin_h) / safe
    return jnp.concatenate([core, goal, jnp.stack([dist, sin_b, cos_b], axis=-1)], axis=-1)


GOAL_REACHED, GOAL_MISSED = 1.0, 0.0  # the mission task's sparse reward (module docstring)


def goal_reward(params: EnvParams, reached: float = GOAL_REACHED_REWARD,
                missed: float = GOAL_STEP_REWARD):
    """Sparse goal reward: ``reached`` within the reach radius, else ``missed`` (defaults:
    the Gymnasium face's 0 / -1)."""
    def reward(achieved_goal, goal, extras=None):
        gap = jnp.linalg.norm(achieved_goal - goal, axis=-1) * params.area_m
        return jnp.where(gap <= params.reach_radius_m, reached, missed).astype(jnp.float32)

    return reward


def her_task(scenario: Scenario, her: HERConfig | None = None, eval_episodes: int = 200,
             eval_seed: int = 0) -> Task:
    params = scenario.to_params()
    her = her or HERConfig()
    reward_fn = goal_reward(params, GOAL_REACHED, GOAL_MISSED)

    def sim_step(key, state, action):
        _, goal = goals(state, params)
        _, state, _, terminated, truncated, info = step(key, state, action, params)
        return state, reward_fn(state.position / params.area_m, goal), terminated, truncated, info

    return Task(
        name=f"sac_her/{scenario.name}", obs_dim=HER_FEATURES, action_dim=2,
        max_episode_steps=int(params.max_steps),
        reset=lambda key: reset(key, params)[1], step=sim_step,
        observe=lambda state: her_observe(state, params), compose=compose_goal,
        reward_fn=reward_fn, her=her,
        evaluate=sim_evaluator(scenario, "sac_her", her_observe, compose_goal, eval_episodes,
                               eval_seed),
        describe={"scenario": scenario.to_dict(), "reward": "goal (1 reached / 0)",
                  "her": {"strategies": list(her.strategies),
                          "n_sampled_goal": her.n_sampled_goal},
                  "eval_episodes": eval_episodes, "eval_seed": eval_seed})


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
