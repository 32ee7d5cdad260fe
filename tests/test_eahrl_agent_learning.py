"""The proposed agent learns the easy scenario (no obstacles, 2 targets) in a few CPU minutes.

Slow (about 4-6 minutes on 2 CPU cores): run with ``pytest -m slow``.
"""

from __future__ import annotations

import jax
import pytest

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.trainer import HierarchicalTrainer
from eahrl.evaluation import evaluate
from eahrl.rl.driver import LoopConfig
from eahrl.rl.sac import SACConfig
from eahrl.sim.scenarios import Scenario

pytestmark = pytest.mark.slow

EASY = Scenario(name="easy", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                initial_charge=1.0)


def test_eahrl_serves_both_targets_in_most_easy_missions():
    config = EAHRLConfig(llc=SACConfig(learning_rate=3e-4, buffer_size=200_000,
                                       learning_starts=1000),
                         hlc=SACConfig(learning_rate=1e-4, buffer_size=10_000),
                         hlc_learning_starts=100)
    trainer = HierarchicalTrainer(config, EASY, LoopConfig(chunk_steps=1000))
    rs = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    chunk = jax.jit(trainer.run_chunk, donate_argnums=0)
    for _ in range(20):  # 20 000 environment steps, about 400 missions
        rs = chunk(rs)
    result = evaluate(trainer.policy(rs), EASY, episodes=50, seed=1000)
    assert result["success_rate"] >= 0.6, result
