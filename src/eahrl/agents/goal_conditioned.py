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
reached when the step's swept segment passes within the reach radius
(:func:`eahrl.sim.goal_task.goal_reached`). The rest both hierarchies share, their loop, host
side and run format, is :mod:`eahrl.agents.two_level`.
"""

from __future__ import annotations

import jax.numpy as jnp

from eahrl.agents.rewards import HRLRewardConfig
from eahrl.rl.buffer import (
    HERConfig,
    ReplayBuffer,
    Transition,
    sample_rows,
)
from eahrl.rl.sac import Batch
from eahrl.sim import goal_task
from eahrl.sim.observations import llc_compose
from eahrl.sim.types import EnvParams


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
        hit = goal_task.reached_scaled(params, sample.achieved_goal, goal, sample.extras["p0"])
        terminated = jnp.where(relabeled, sample.extras["crash"] | hit, terminated)
    return Batch(obs=compose(sample.obs, goal), action=sample.action, reward=reward,
                 next_obs=compose(sample.next_obs, goal),
                 terminated=terminated.astype(jnp.float32))
