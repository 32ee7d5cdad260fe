"""The goal-conditioned low level both hierarchies share: the proposed method's LLC and HAC's
lower level.

Both fly toward a goal point handed down by their upper level, see the same view
(:func:`eahrl.sim.observations.llc_core` stored, :func:`~eahrl.sim.observations.llc_compose`
composed with the goal), store their steps in the episode replay buffer with one "episode"
per option (or subgoal window, so HER's ``future`` stays within it), and are rewarded by
progress and reach recomputed from positions for any relabeled goal, the goal-free rest
carried in the transition's ``extras``: paper eqs. 20-21 for the proposed LLC
(:func:`llc_reward_fn`), the goal task of :mod:`eahrl.sim.goal_task` for HAC's lower level and
SAC + HER (:func:`goal_task_reward_fn`). A goal counts as
reached when the step's swept segment passes within the reach radius, as the simulator
counts a delivery (:func:`reached_goal`).

Both hierarchies also describe their runs the same way (:func:`describe_hierarchy`: the
``config.json`` and shipped-agent format) and evaluate their policy the same way
(:func:`evaluate_policy`).
"""

from __future__ import annotations

from dataclasses import asdict

import jax.numpy as jnp

from eahrl import io
from eahrl.agents.algorithm import Algorithm
from eahrl.agents.rewards import HRLRewardConfig
from eahrl.agents.settings import check_fields
from eahrl.policies import Policy
from eahrl.rl.buffer import (
    HERConfig,
    ReplayBuffer,
    Transition,
    sample_rows,
)
from eahrl.rl.driver import LoopConfig, select_parts
from eahrl.rl.sac import Batch
from eahrl.sim import goal_task
from eahrl.sim.observations import llc_compose
from eahrl.sim.scenarios import Scenario, from_dict, load_scenario
from eahrl.sim.types import EnvParams


def reached_goal(goal_xy, p0, p1, reach_radius_m):
    """The step's swept segment passes within the reach radius of the goal (as the simulator
    counts a delivery; :func:`eahrl.sim.goal_task.goal_reached`)."""
    return goal_task.goal_reached(goal_xy, p0, p1, reach_radius_m)


def reached_batch(params: EnvParams, achieved_goal, goal, p0):
    """:func:`reached_goal` on batches of goal-space points (positions / area)."""
    return goal_task.reached_scaled(params, achieved_goal, goal, p0)


def llc_reward_fn(params: EnvParams, cfg: HRLRewardConfig):
    """Eq. 20-21 for any goal: progress and reach from positions, the rest from ``extras``."""
    def reward(achieved_goal, goal, extras):
        return goal_task.dense_reward(params, cfg.progress_per_100m, cfg.r_l1, achieved_goal,
                                      goal, extras["p0"], extras["other"])

    return reward


def goal_task_reward_fn(params: EnvParams, cfg: goal_task.GoalReward):
    """The goal task's reward (:mod:`eahrl.sim.goal_task`) for any goal, from ``extras``."""
    def reward(achieved_goal, goal, extras):
        return goal_task.goal_reward(params, cfg, achieved_goal, goal, extras["p0"],
                                     extras["other"])

    return reward


def goal_transition(params: EnvParams, obs, action, next_obs, p0, p1, goal_xy, other, crash,
                    reached, ended) -> Transition:
    """One low-level step toward ``goal_xy`` (m) from ``p0`` to ``p1`` (m). The reward is
    filled in by :func:`llc_reward_fn` once stored; ``other`` is its goal-free part."""
    a = params.area_m
    terminated = reached | crash
    return Transition(obs=obs, action=action, reward=jnp.float32(0.0), next_obs=next_obs,
                      terminated=terminated, truncated=ended & ~terminated, success=reached,
                      achieved_goal=p1 / a, goal=goal_xy / a,
                      extras={"p0": p0 / a, "other": jnp.float32(other), "crash": crash})


def sample_llc(buffer: ReplayBuffer, key, batch_size: int, her: HERConfig | None,
               reward_fn, params: EnvParams, compose=None) -> Batch:
    """A batch of goal-conditioned steps; relabeled samples get their reward *and* their
    termination recomputed (reaching the relabeled goal ends that option, as a real arrival
    does). ``extras`` must hold ``p0`` (position / area before the step) and ``crash``."""
    compose = llc_compose if compose is None else compose
    sample, goal, relabeled = sample_rows(buffer, key, batch_size, her)
    reward, terminated = sample.reward, sample.terminated
    if her is not None:
        reward = jnp.where(relabeled, reward_fn(sample.achieved_goal, goal, sample.extras),
                           reward)
        hit = reached_batch(params, sample.achieved_goal, goal, sample.extras["p0"])
        terminated = jnp.where(relabeled, sample.extras["crash"] | hit, terminated)
    return Batch(obs=compose(sample.obs, goal), action=sample.action, reward=reward,
                 next_obs=compose(sample.next_obs, goal),
                 terminated=terminated.astype(jnp.float32))


def evaluate_policy(policy: Policy, scenario: Scenario, loop: LoopConfig) -> dict:
    """The evaluation every hierarchy reports: the mission metrics of ``loop``'s seeded
    missions, and the policy's own diagnostics on the same missions."""
    from eahrl.evaluation import evaluate, mission_keys

    result = evaluate(policy, scenario, episodes=loop.eval_episodes, seed=loop.eval_seed)
    if policy.diagnostics is not None:
        result.update(policy.diagnostics(scenario.to_params(),
                                         mission_keys(loop.eval_seed, loop.eval_episodes)))
    return result


def describe_hierarchy(algo: str, scenario: Scenario, config, loop: LoopConfig) -> dict:
    """The description both hierarchies write (``config.json``, shipped agents)."""
    return {"algo": algo, "scenario": scenario.to_dict(), "config": io.json_safe(asdict(config)),
            "n_envs": loop.n_envs, "chunk_steps": loop.chunk_steps,
            "eval_episodes": loop.eval_episodes, "eval_seed": loop.eval_seed}


class HierarchyHost:
    """The host side (rl/driver.py's Trainer protocol) both hierarchies share; the trainer
    has ``algo``, ``scenario``, ``config``, ``loop``, ``policy_parts`` and ``policy``."""

    def evaluate(self, state, i: int) -> dict:
        return evaluate_policy(self.policy(select_parts(state, self.policy_parts, i)),
                               self.scenario, self.loop)

    def describe(self) -> dict:
        return describe_hierarchy(self.algo, self.scenario, self.config, self.loop)

    def summary_header(self) -> dict:
        return {"task": f"{self.algo}/{self.scenario.name}", "task_config": self.describe()}


def hierarchy_algorithm(trainer_cls, check=None, **record) -> Algorithm:
    """The registry record of a hierarchy whose trainer is ``trainer_cls(config, scenario,
    loop)``: built from a scenario name, or rebuilt from :func:`describe_hierarchy`
    (``check(build)`` first refuses descriptions the trainer can no longer rebuild, or returns
    the description completed with what an older run did)."""
    def make_trainer(config, scenario: str, loop: LoopConfig):
        return trainer_cls(config, load_scenario(scenario), loop)

    def from_description(build: dict):
        if check is not None:
            build = check(build) or build
        scenario, loop = hierarchy_from_description(build)
        return trainer_cls(algorithm.config_from_dict(build["config"], "config."), scenario,
                           loop)

    algorithm = Algorithm(make_trainer=make_trainer, from_description=from_description,
                          **record)
    return algorithm


HIERARCHY_DESCRIPTION = {"scenario": dict, "config": dict, "n_envs": int, "chunk_steps": int,
                         "eval_episodes": int, "eval_seed": int}
"""What :func:`describe_hierarchy` writes, every field required."""


def hierarchy_from_description(build: dict) -> tuple[Scenario, LoopConfig]:
    fields = check_fields(build, HIERARCHY_DESCRIPTION)
    scenario = from_dict(fields["scenario"], source="scenario")
    return scenario, LoopConfig(n_envs=fields["n_envs"], chunk_steps=fields["chunk_steps"],
                                eval_episodes=fields["eval_episodes"],
                                eval_seed=fields["eval_seed"])
