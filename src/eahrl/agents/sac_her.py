"""``sac_her``: flat SAC + HER on the goal task (:mod:`eahrl.sim.goal_task`), one policy for the
whole mission.

The goal it chases is the simulator's *current goal* (:func:`eahrl.sim.observations.current_goal`):
the nearest unserved survivor, chosen at reset and re-chosen each time the current one is
served (the Gymnasium goal env's ``desired_goal``). The mission runs on to its end (all
served, a crash, depletion or the step limit) and is scored on the mission metrics by
:func:`eahrl.evaluation.evaluate` like every other agent; what the agent *learns* from is the
goal task, one "episode" of the hindsight buffer per goal phase:

- reward: the goal task's dense reward (progress, reach bonus, and the costs of time, the
  safety zone, a low battery and a crash), recomputed for every relabelled goal from
  positions, the reach tested along the step's swept segment;
- a goal phase ends on reaching its goal (terminal: no bootstrap past the goal; a relabelled
  goal the step reaches is terminal too), on a crash (terminal) or when the mission ends
  otherwise (truncated);
- observation: the low level's goal-free view (:func:`eahrl.sim.observations.llc_core`:
  position, heading, velocity, lidar, battery, payload; the budget feature is the charge),
  composed with the goal as the LLC's eq. 19 input (:func:`~eahrl.sim.observations.llc_compose`).
  Nothing in it points at any survivor but the goal, so a relabelled goal is consistent.

This is HAC's lower level flying straight to the survivor, and the proposed method's LLC
without its budget. Runs saved before the goal-task reward (a sparse reward, 1 on reaching
and else 0, with nothing for crashing or time; reaching a goal was not terminal; the
observation listed every target) are refused.

The loop is :mod:`eahrl.rl.loop` with the task's ``store``/``sample`` hooks;
``--scenario pointgoal`` trains on the toy goal task (:mod:`eahrl.rl.toy_tasks`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from eahrl import io
from eahrl.agents import settings
from eahrl.agents.algorithm import Algorithm, Option
from eahrl.agents.goal_conditioned import goal_task_reward_fn, goal_transition, sample_llc
from eahrl.agents.sac import (
    SAC_OPTIONS,
    goals,
    legacy_flat_run,
    sim_evaluator,
    sim_policy,
)
from eahrl.agents.two_level import run_from_description
from eahrl.rl.buffer import HERConfig, Transition
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelTrainer, make_train
from eahrl.rl.sac import SACConfig
from eahrl.rl.task import Task
from eahrl.rl.toy_tasks import point_goal_task
from eahrl.sim.core import reset, step
from eahrl.sim.goal_task import GoalReward, crashed, goal_free_reward, goal_reached
from eahrl.sim.observations import LLC_INPUT, llc_compose, llc_core
from eahrl.sim.scenarios import Scenario, load_scenario
from eahrl.sim.types import EnvParams

HER_FEATURES = LLC_INPUT


@dataclass(frozen=True)
class SACHERConfig:
    """SAC + HER: flat SAC toward the current goal, with the hindsight replay buffer."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyperparameters (paper Table 2)."""
    rewards: GoalReward = field(default_factory=GoalReward)
    """The goal task's reward constants (those of the proposed LLC)."""
    her_strategies: tuple[str, ...] = ("future",)
    """Relabeling strategies (rl/buffer.py): future, final, episode, failure."""
    n_sampled_goal: int = 4
    """Relabeled samples per real one."""

    def __post_init__(self):
        HERConfig(self.her_strategies, self.n_sampled_goal)  # validates both


def her_observe(state, params: EnvParams):
    """(goal-free core, achieved goal, current goal) of a state."""
    achieved, goal = goals(state, params)
    return llc_core(state, params, state.battery_wh), achieved, goal


def her_task(scenario: Scenario, her: HERConfig | None = None,
             rewards: GoalReward | None = None, eval_episodes: int = 200,
             eval_seed: int = 0) -> Task:
    params = scenario.to_params()
    her = her or HERConfig()
    rewards = rewards or GoalReward()
    reward_fn = goal_task_reward_fn(params, rewards)

    def sim_step(key, state, action):
        _, state, reward, terminated, truncated, info = step(key, state, action, params)
        return state, reward, terminated, truncated, info  # the mission reward, for the charts

    def store(t: Transition, state, next_state, info) -> Transition:
        crash = crashed(info)
        other = goal_free_reward(rewards, params, info)
        goal_xy = t.goal * params.area_m
        reached = goal_reached(goal_xy, state.position, next_state.position,
                               params.reach_radius_m)
        stored = goal_transition(params, t.obs, t.action, t.next_obs, state.position,
                                 next_state.position, goal_xy, other, crash, reached,
                                 t.terminated | t.truncated)
        return stored.replace(reward=reward_fn(stored.achieved_goal, stored.goal,
                                               stored.extras))

    def sample(buffer, key, batch_size):
        return sample_llc(buffer, key, batch_size, her, reward_fn, params)

    return Task(
        name=f"sac_her/{scenario.name}", obs_dim=HER_FEATURES, action_dim=2,
        max_episode_steps=int(params.max_steps),
        reset=lambda key: reset(key, params)[1], step=sim_step,
        observe=lambda state: her_observe(state, params), compose=llc_compose,
        reward_fn=reward_fn, her=her, store=store, sample=sample,
        evaluate=sim_evaluator(scenario, "sac_her", her_observe, llc_compose, eval_episodes,
                               eval_seed),
        policy=sim_policy("sac_her", her_observe, llc_compose),
        describe={"scenario": scenario.to_dict(), "reward": "goal task (sim/goal_task.py)",
                  "goal_reward": io.json_safe(asdict(rewards)),
                  "her": {"strategies": list(her.strategies),
                          "n_sampled_goal": her.n_sampled_goal},
                  "eval_episodes": eval_episodes, "eval_seed": eval_seed})


def make_trainer(config: SACHERConfig, scenario: str, loop: LoopConfig) -> SingleLevelTrainer:
    her = HERConfig(config.her_strategies, config.n_sampled_goal)
    if scenario == "pendulum":
        raise ValueError("pendulum has no goals: use --algo sac")
    if scenario == "pointgoal":
        task = point_goal_task(her=her, eval_episodes=loop.eval_episodes)
    else:
        task = her_task(load_scenario(scenario), her, config.rewards, loop.eval_episodes,
                        loop.eval_seed)
    return make_train(config, task, loop, algo="sac_her")


def legacy_her_config(build: dict) -> tuple[Scenario, SACHERConfig, LoopConfig]:
    """A description written before the one run format: the goal-task reward and the HER
    settings in ``task_config`` (runs from before the goal-task reward refused)."""
    scenario, sac, loop = legacy_flat_run(build)
    task_config = build["task_config"]
    if "goal_reward" not in task_config:
        raise ValueError("a sac_her run from before the goal-task reward (a sparse reward, "
                         "every target in the view); retrain it")
    her = settings.check_fields(task_config, {"her": dict}, "task_config.")["her"]
    her = settings.check_fields(her, {"strategies": tuple[str, ...], "n_sampled_goal": int},
                                "task_config.her.")
    rewards = settings.from_dict(GoalReward, task_config["goal_reward"],
                                 "task_config.goal_reward.")
    config = SACHERConfig(sac=sac, rewards=rewards, her_strategies=tuple(her["strategies"]),
                          n_sampled_goal=her["n_sampled_goal"])
    return scenario, config, loop


def from_description(build: dict) -> SingleLevelTrainer:
    if "train_config" in build:
        scenario, config, loop = legacy_her_config(build)
    else:
        scenario, loop = run_from_description(build)
        config = ALGORITHM.config_from_dict(build["config"], "config.")
    task = her_task(scenario, HERConfig(config.her_strategies, config.n_sampled_goal),
                    config.rewards, loop.eval_episodes, loop.eval_seed)
    return make_train(config, task, loop, algo="sac_her")


ALGORITHM = Algorithm(
    name="sac_her", label="SAC+HER",
    summary="SAC + HER: goal-conditioned flat SAC with hindsight replay",
    config_type=SACHERConfig, make_trainer=make_trainer, from_description=from_description,
    options={**SAC_OPTIONS, "her_strategy": Option(("her_strategies",)),
             "n_sampled_goal": Option(("n_sampled_goal",))},
    updates=lambda c: {"SAC": float(c.sac.updates_per_step)})

