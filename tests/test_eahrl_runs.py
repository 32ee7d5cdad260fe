"""An ``eahrl`` run directory round-trips: the agent ``load_policy`` rebuilds from it scores the
same missions exactly as the run's own final evaluation. Slow: ``pytest -m slow``."""

from __future__ import annotations

import pytest

from eahrl.evaluation import evaluate
from eahrl.experiments.hierarchical_runner import load_policy, run_eahrl
from eahrl.experiments.runner import RunSpec
from eahrl.rl.algos.eahrl import EAHRLConfig
from eahrl.rl.sac import SACConfig
from eahrl.sim.scenarios import Scenario

pytestmark = pytest.mark.slow  # about 75 s of CPU: training, checkpoint, two evaluations

TINY = SACConfig(hidden=(16, 16), buffer_size=2000, batch_size=8, learning_starts=20)
SHORT = Scenario(name="short", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                 initial_charge=1.0, max_steps=40)


def test_run_directory_round_trips_through_load_policy(tmp_path):
    config = EAHRLConfig(llc=TINY, hlc=TINY, hlc_buffer_size=200, hlc_learning_starts=5)
    spec = RunSpec(algo="eahrl", total_steps=100, seeds=(0,), eval_at=(), checkpoint_every=0)
    summary = run_eahrl(SHORT, config, spec, tmp_path, chunk_steps=50, eval_episodes=3)
    final = summary["per_seed"]["0"]["final"]
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and "charts/switch_episode" in rows[0]
    policy, scenario = load_policy(tmp_path)
    assert scenario == SHORT
    again = evaluate(policy, scenario, episodes=3, seed=0)
    for key in ("success_rate", "collision_rate", "depletion_rate", "avg_reward",
                "mean_energy_wh"):
        assert again[key] == final[key], key
    assert final["hlc_decisions"] >= 3
