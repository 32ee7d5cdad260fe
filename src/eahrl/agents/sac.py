"""``sac``: the flat SAC baseline (paper 5.2): one policy flies the whole mission.

Observation: :func:`eahrl.sim.observations.flat_observation` (83 floats: the LLC view toward
the current goal survivor, then every candidate's features and the globals). Action: speed
change and heading change in [-1, 1]. Reward: the mission reward
(:class:`eahrl.sim.types.MissionReward`), the same function every algorithm is scored with.
A trained agent is wrapped as a :class:`eahrl.policies.Policy` (deterministic actions) and
scored by :func:`eahrl.evaluation.evaluate`, exactly like the planner.

The loop is the single-level one of :mod:`eahrl.rl.loop`; this module gives it the task and
registers the algorithm (:data:`ALGORITHM`). ``--scenario pendulum`` trains on the JAX
Pendulum instead (:mod:`eahrl.rl.toy_tasks`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache

import jax
import jax.numpy as jnp

from eahrl.agents import settings
from eahrl.agents.algorithm import Algorithm, Option
from eahrl.agents.two_level import run_from_description
from eahrl.policies import Policy, learned_policy
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelTrainer, make_train
from eahrl.rl.sac import SAC, SACConfig
from eahrl.rl.task import Task, identity_compose
from eahrl.rl.toy_tasks import pendulum_task
from eahrl.sim.core import reset, step
from eahrl.sim.observations import FLAT_FEATURES, current_goal, flat_observation
from eahrl.sim.scenarios import Scenario, from_dict, load_scenario
from eahrl.sim.types import EnvParams


@dataclass(frozen=True)
class FlatSACConfig:
    """Flat SAC: one SAC policy flies the whole mission."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyperparameters (paper Table 2)."""


def goals(state, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """(achieved, desired) goals as the Gymnasium face gives them: position / area."""
    return state.position / params.area_m, current_goal(state) / params.area_m


def flat_observe(state, params: EnvParams):
    achieved, goal = goals(state, params)
    return flat_observation(state, params), achieved, goal


def sac_policy(name: str, sac: SAC, actor_params, observe: Callable, compose: Callable) -> Policy:
    """A trained actor as a Policy: ``observe(state, params)``, deterministic actions."""
    init, act = _sac_policy_fns(sac, observe, compose)
    return learned_policy(name, init, act, actor_params)


@lru_cache(maxsize=32)
def _sac_policy_fns(sac: SAC, observe: Callable, compose: Callable):
    # One pair per agent: rollouts keep their compiled programs per pair (policies.py).
    def init(actor_params, key, state, params):
        return jnp.zeros(())

    def act(actor_params, key, policy_state, state, params):
        obs, _, goal = observe(state, params)
        return sac.act(actor_params, compose(obs, goal), key, deterministic=True), policy_state

    return init, act


def sim_evaluator(scenario: Scenario, name: str, observe: Callable, compose: Callable,
                  eval_episodes: int, eval_seed: int):
    from eahrl.evaluation import evaluate

    def run(sac: SAC, actor_params) -> dict:
        policy = sac_policy(name, sac, actor_params, observe, compose)
        return evaluate(policy, scenario, episodes=eval_episodes, seed=eval_seed)

    return run


def sim_policy(name: str, observe: Callable, compose: Callable):
    """A Task's ``policy``: (sac, actor_params) -> the deterministic Policy."""
    return lambda sac, actor_params: sac_policy(name, sac, actor_params, observe, compose)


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
        policy=sim_policy("sac", flat_observe, identity_compose),
        describe={"scenario": scenario.to_dict(), "reward": "mission",
                  "eval_episodes": eval_episodes, "eval_seed": eval_seed})


def make_trainer(config: FlatSACConfig, scenario: str, loop: LoopConfig) -> SingleLevelTrainer:
    if scenario == "pendulum":
        task = pendulum_task(eval_episodes=min(loop.eval_episodes, 50))
    elif scenario == "pointgoal":
        from eahrl.rl.toy_tasks import point_goal_task

        task = point_goal_task(her=None, eval_episodes=loop.eval_episodes)
    else:
        task = flat_task(load_scenario(scenario), loop.eval_episodes, loop.eval_seed)
    return make_train(config, task, loop, algo="sac")


def legacy_flat_run(build: dict) -> tuple[Scenario, SACConfig, LoopConfig]:
    """(scenario, SAC config, loop) of a description a single-level run wrote before the one
    run format (``task_config`` and ``train_config``; refused for toy tasks)."""
    fields = settings.check_fields(build, {"algo": str, "task_config": object,
                                           "train_config": dict})
    task_config = fields["task_config"]
    if not isinstance(task_config, dict) or "scenario" not in task_config:
        raise ValueError(f"{fields['algo']} run on {build.get('task')}: not a simulator task, "
                         "so not an agent that flies missions")
    task = settings.check_fields(task_config, {"scenario": dict, "eval_episodes": int,
                                               "eval_seed": int}, "task_config.")
    tc = settings.check_fields(fields["train_config"], {"sac": dict, "n_envs": int,
                                                        "chunk_steps": int}, "train_config.")
    scenario = from_dict(task["scenario"], source="task_config.scenario")
    sac = settings.from_dict(SACConfig, tc["sac"], "train_config.sac.")
    loop = LoopConfig(n_envs=tc["n_envs"], chunk_steps=tc["chunk_steps"],
                      eval_episodes=task["eval_episodes"], eval_seed=task["eval_seed"])
    return scenario, sac, loop


def from_description(build: dict) -> SingleLevelTrainer:
    if "train_config" in build:
        scenario, sac, loop = legacy_flat_run(build)
        config = FlatSACConfig(sac)
    else:
        scenario, loop = run_from_description(build)
        config = ALGORITHM.config_from_dict(build["config"], "config.")
    task = flat_task(scenario, loop.eval_episodes, loop.eval_seed)
    return make_train(config, task, loop, algo="sac")


SAC_OPTIONS = {name: Option((f"sac.{name}",)) for name in
               ("hidden", "buffer_size", "batch_size", "learning_rate", "learning_starts")}

ALGORITHM = Algorithm(
    name="sac", label="SAC",
    summary="flat SAC (paper 5.2): one policy flies the whole mission",
    config_type=FlatSACConfig, make_trainer=make_trainer, from_description=from_description,
    options=SAC_OPTIONS,
    updates=lambda c: {"SAC": float(c.sac.updates_per_step)})


