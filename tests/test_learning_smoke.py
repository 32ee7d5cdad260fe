"""A learning check that runs in CI (40-50 s on a cold compile cache): SAC + HER learns sparse
goal reaching on the toy point-goal task where SAC alone does not, on the same core, buffer and
loop every agent uses. The longer checks (pendulum swing-up, the proposed agent on an easy
mission) are in the ``slow`` set."""

from __future__ import annotations

import jax
import pytest

from eahrl.rl.buffer import HERConfig
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelConfig, make_train
from eahrl.rl.sac import SACConfig
from eahrl.rl.toy_tasks import point_goal_task

pytestmark = pytest.mark.learning


def _success(her, steps: int = 8000) -> float:
    task = point_goal_task(her=her, eval_episodes=100)
    trainer = make_train(SingleLevelConfig(SACConfig(buffer_size=steps, hidden=(64, 64))), task,
                         LoopConfig(chunk_steps=1000))
    state = jax.jit(trainer.train, static_argnums=1)(jax.random.PRNGKey(0), steps // 1000)
    return task.evaluate(trainer.sac, state.agent.actor_params)["success_rate"]


def test_her_learns_sparse_goal_reaching_in_8000_steps_and_plain_sac_does_not():
    # measured at seeds 0 and 1: with HER 0.99 / 0.97, without 0.00 / 0.01
    with_her, without = _success(HERConfig(("future",), 4)), _success(None)
    assert with_her >= 0.8, with_her
    assert without <= 0.3 and with_her >= without + 0.5, (with_her, without)
