"""Does the core learn? Problems with known answers (slow: run with ``pytest -m slow``).

- the JAX Pendulum-v1 swing-up: SAC with the paper's hyperparameters averages above -250
  over 10 deterministic episodes within 20,000 steps;
- the point-goal task with a sparse reward: within 10,000 steps SAC + HER learns it and SAC
  without HER does not.
"""

from __future__ import annotations

import jax
import pytest

from eahrl.rl.buffer import HERConfig
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelConfig, make_train
from eahrl.rl.sac import SACConfig
from eahrl.rl.toy_tasks import pendulum_task, point_goal_task

pytestmark = pytest.mark.slow


def _train(task, steps: int, seed: int = 0, **sac):
    trainer = make_train(SingleLevelConfig(SACConfig(buffer_size=steps, **sac)), task,
                         LoopConfig(chunk_steps=1000))
    state = jax.jit(trainer.train, static_argnums=1)(jax.random.PRNGKey(seed), steps // 1000)
    return task.evaluate(trainer.sac, state.agent.actor_params)


def test_pendulum_swings_up_within_20000_steps():
    result = _train(pendulum_task(eval_episodes=10), 20_000)
    assert result["mean_return"] > -250, result


def test_her_clearly_beats_no_her_on_sparse_goal_reaching():
    # At 10,000 steps HER has learned the task and plain SAC has not started to (seeds 0-2:
    # 0.94-0.95 against 0.00-0.01). Plain SAC does learn it later (seed 0: 0.77 at 20,000
    # steps), so a later comparison measures only how much sooner HER gets there
    # (benchmarks/her_margin.py, docs/rl.md).
    with_her = _train(point_goal_task(her=HERConfig(("future",), 4)), 10_000)
    without = _train(point_goal_task(her=None), 10_000)
    assert with_her["success_rate"] >= 0.8, with_her
    assert with_her["success_rate"] >= without["success_rate"] + 0.5, (with_her, without)
