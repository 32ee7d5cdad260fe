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

The loop is :mod:`eahrl.rl.loop` with the hindsight buffer; ``--scenario pointgoal`` trains
on the toy goal task (:mod:`eahrl.rl.toy_tasks`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp

from eahrl.agents.algorithm import Algorithm, Option
from eahrl.agents.sac import (
    SAC_OPTIONS,
    describe_loop,
    goals,
    sim_evaluator,
    sim_policy,
    train_config,
)
from eahrl.envs.gym_env import GOAL_REACHED_REWARD, GOAL_STEP_REWARD
from eahrl.rl.buffer import HERConfig
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import Trainer, make_train
from eahrl.rl.sac import SACConfig
from eahrl.rl.task import Task
from eahrl.rl.toy_tasks import point_goal_task
from eahrl.sim.core import reset, step
from eahrl.sim.observations import FLAT_FEATURES, flat_observation, goal_relative
from eahrl.sim.scenarios import Scenario, load_scenario
from eahrl.sim.types import EnvParams

GOAL_RELATIVE = 3  # flat_observation starts with distance, sin and cos of the goal bearing
CORE_FEATURES = FLAT_FEATURES - GOAL_RELATIVE + 4  # + position (2) + heading (sin, cos)
HER_FEATURES = CORE_FEATURES + 2 + GOAL_RELATIVE



@dataclass(frozen=True)
class SACHERConfig:
    """SAC + HER: flat SAC toward the current goal, with the hindsight replay buffer."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyperparameters (paper Table 2)."""
    her_strategies: tuple[str, ...] = ("future",)
    """Relabeling strategies (rl/buffer.py): future, final, episode, failure."""
    n_sampled_goal: int = 4
    """Relabeled samples per real one."""

    def __post_init__(self):
        HERConfig(self.her_strategies, self.n_sampled_goal)  # validates both


def her_observe(state, params: EnvParams):
    achieved, goal = goals(state, params)
    core = jnp.concatenate([flat_observation(state, params)[GOAL_RELATIVE:], achieved,
                            jnp.stack([jnp.sin(state.heading), jnp.cos(state.heading)])])
    return core.astype(jnp.float32), achieved, goal


def compose_goal(core: jax.Array, goal: jax.Array) -> jax.Array:
    """Network input: core, goal, and distance and bearing (sin, cos) to it from the heading."""
    position, sin_h, cos_h = core[..., -4:-2], core[..., -2], core[..., -1]
    return jnp.concatenate([core, goal, goal_relative(position, sin_h, cos_h, goal)], axis=-1)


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
        policy=sim_policy("sac_her", her_observe, compose_goal),
        describe={"scenario": scenario.to_dict(), "reward": "goal (1 reached / 0)",
                  "her": {"strategies": list(her.strategies),
                          "n_sampled_goal": her.n_sampled_goal},
                  "eval_episodes": eval_episodes, "eval_seed": eval_seed})


def make_trainer(config: SACHERConfig, scenario: str, loop: LoopConfig) -> Trainer:
    her = HERConfig(config.her_strategies, config.n_sampled_goal)
    if scenario == "pendulum":
        raise ValueError("pendulum has no goals: use --algo sac")
    if scenario == "pointgoal":
        task = point_goal_task(her=her, eval_episodes=loop.eval_episodes)
    else:
        task = her_task(load_scenario(scenario), her, loop.eval_episodes, loop.eval_seed)
    return make_train(train_config(config.sac, loop), task, algo="sac_her")


def from_description(build: dict) -> Trainer:
    scenario, sac, loop = describe_loop(build)
    her = build["task_config"]["her"]
    task = her_task(scenario, HERConfig(tuple(her["strategies"]), her["n_sampled_goal"]),
                    loop.eval_episodes, loop.eval_seed)
    return make_train(train_config(sac, loop), task, algo="sac_her")


ALGORITHM = Algorithm(
    name="sac_her", label="SAC+HER",
    summary="SAC + HER: goal-conditioned flat SAC with hindsight replay",
    config_type=SACHERConfig, make_trainer=make_trainer, from_description=from_description,
    options={**SAC_OPTIONS, "her_strategy": Option(("her_strategies",)),
             "n_sampled_goal": Option(("n_sampled_goal",))})

