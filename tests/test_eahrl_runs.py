"""An ``eahrl`` run directory round-trips: the agent ``load_run_policy`` rebuilds from it scores the
same missions exactly as the run's own final evaluation (slow: ``pytest -m slow``); an
interrupted hierarchical run resumes to the same summary (in CI)."""

from __future__ import annotations

import csv

import pytest

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.trainer import HierarchicalTrainer
from eahrl.agents.loading import load_run_policy
from eahrl.evaluation import evaluate
from eahrl.rl.driver import LoopConfig, RunSpec, run_training
from eahrl.rl.sac import SACConfig
from eahrl.sim.scenarios import Scenario

TINY = SACConfig(hidden=(16, 16), buffer_size=2000, batch_size=8, learning_starts=20)
SHORT = Scenario(name="short", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                 initial_charge=1.0, max_steps=40)
LOOP = LoopConfig(chunk_steps=50, eval_episodes=3)


def run_eahrl(config, spec, out, **kwargs):
    return run_training(HierarchicalTrainer(config, SHORT, LOOP), spec, out, **kwargs)


@pytest.mark.slow  # training, checkpoint, two evaluations
def test_run_directory_round_trips_through_load_agent(tmp_path):
    config = EAHRLConfig(llc=TINY, hlc=TINY, hlc_buffer_size=200, hlc_learning_starts=5)
    spec = RunSpec(total_steps=100, seeds=(0,), eval_at=(), checkpoint_every=0)
    summary = run_eahrl(config, spec, tmp_path)
    final = summary["per_seed"]["0"]["final"]
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and "charts/switch_episode" in rows[0]
    policy, info = load_run_policy(tmp_path)
    assert info["algo"] == "eahrl"
    again = evaluate(policy, SHORT, episodes=3, seed=0)
    for key in ("success_rate", "collision_rate", "depletion_rate", "avg_reward",
                "mean_energy_wh"):
        assert again[key] == final[key], key
    assert final["hlc_decisions"] >= 3


class _Crash(RuntimeError):
    pass


# slow: two eahrl trainings on a cold compile cache (~220 s of the default suite's ~35 min
# here); the flat agents' SIGKILL resume (tests/test_train.py) stays in the default run
@pytest.mark.slow
def test_interrupted_run_resumes_to_the_same_summary(tmp_path):
    """A run that dies after a checkpoint and is resumed ends exactly where an uninterrupted
    run ends (the SIGKILL version for the flat agents is tests/test_train.py)."""
    config = EAHRLConfig(llc=TINY, hlc=TINY, hlc_buffer_size=200, hlc_learning_starts=5)
    spec = RunSpec(total_steps=200, seeds=(0,), eval_at=(), checkpoint_every=1)
    whole = run_eahrl(config, spec, tmp_path / "whole")

    chunks = []

    def die_at_third_chunk(progress):
        if progress["phase"] != "training":
            return
        chunks.append(progress)
        if len(chunks) == 3:  # after chunk 2's checkpoint, before chunk 3's
            raise _Crash

    with pytest.raises(_Crash):
        run_eahrl(config, spec, tmp_path / "cut", on_chunk=die_at_third_chunk)
    assert not (tmp_path / "cut" / "summary.json").exists()
    resumed = run_eahrl(config, spec, tmp_path / "cut", resume=True)
    assert resumed == whole

    def rows(run):  # wall-clock throughput is the one column that may differ
        with (tmp_path / run / "metrics.csv").open() as f:
            return [{k: v for k, v in r.items() if k != "charts/steps_per_s"}
                    for r in csv.DictReader(f)]

    assert rows("cut") == rows("whole") and len(rows("whole")) == 4
