"""Every registered algorithm learns something in a few thousand steps (``make test-learning``).

The mission is the easiest of the family: one target, no obstacle, a full battery. An untrained
agent of any of the four leaves the area (a collision, as an obstacle hit is) in nearly every
one of the 50 missions below. After its steps of training (6,000; the proposed agent 3,000),
the same agent on the same missions collides far less often. The rates the thresholds were set
from, seed 0, at the widths below, in two builds of the same programs (with and without LLVM's
optimisation: they round apart, and so learn apart):

    algo     collisions untrained -> trained
    sac      1.00 -> 0.00, 0.04
    sac_her  1.00 -> 0.78, 0.52
    hac      1.00 -> 0.60
    eahrl    1.00 -> 0.00, 0.00 (3,000 steps; also 0.00 at 2,000 and 4,000 in both builds)

(the second build's hac was not printed; it passes.) HAC's rate does not fall steadily: in the
unoptimised build it was 0.14 after 2,000 and 3,000 steps and 0.66 after 6,000, so its steps
are not cut.

The return is not checked: an agent that stays in the area longer also collects more of the
per-step costs, so a return can fall while the agent learns (sac_her: -21.5 before, -22.1
after, 0.52 collisions). Success is not checked either: 6,000 steps are enough to stay in the
area, not to deliver (flat SAC delivered in 10-80 % of the missions in the two builds).

Learning broken in the shared SAC core fails every case: with the critic's update multiplied by
zero, eahrl, hac and sac_her stayed at 1.00 collisions, and sac fell only to 0.64.
"""

from __future__ import annotations

import dataclasses

import jax
import pytest

from eahrl.agents.registry import get_algorithm
from eahrl.evaluation import evaluate
from eahrl.rl.driver import LoopConfig
from eahrl.sim.scenarios import load_scenario

pytestmark = pytest.mark.learning

ONE_TARGET = """
n_obstacles = 0
n_targets = 1
payloads_g = [25.0]
initial_charge = 1.0
"""
STEPS = {"sac": 6000, "sac_her": 6000, "hac": 6000, "eahrl": 3000}
# the proposed agent passes at half the width, which halves its time; HAC did not
HIDDEN = {"sac": "64,64", "sac_her": "64,64", "hac": "64,64", "eahrl": "32,32"}
MISSIONS = 50
LEAST_DROP = {"sac": 0.5, "sac_her": 0.1, "hac": 0.2, "eahrl": 0.4}
"""The least fall of the collision rate that training must bring, per algorithm."""


def _bare(policy):
    """The policy without its extra evaluation figures (the HLC's pick counts fly every
    mission again in a program of their own, and nothing here reads them)."""
    return dataclasses.replace(policy, diagnostics=None)


@pytest.mark.parametrize("algo", sorted(LEAST_DROP))
def test_training_lowers_the_collision_rate(tmp_path_factory, algo):
    path = tmp_path_factory.mktemp("scenario") / "one_target.toml"
    path.write_text(ONE_TARGET)
    scenario = load_scenario(path)
    algorithm = get_algorithm(algo)
    config = algorithm.build_config({"hidden": HIDDEN[algo], "learning_starts": 500,
                                     "buffer_size": 6000})
    trainer = algorithm.make_trainer(config, str(path), LoopConfig(chunk_steps=1000))
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    before = evaluate(_bare(trainer.policy(state)), scenario, episodes=MISSIONS, seed=1000)
    chunk = jax.jit(trainer.run_chunk, donate_argnums=0)
    for _ in range(STEPS[algo] // 1000):
        state = chunk(state)
    after = evaluate(_bare(trainer.policy(state)), scenario, episodes=MISSIONS, seed=1000)
    summary = {k: (before[k], after[k]) for k in ("collision_rate", "avg_reward",
                                                  "success_rate")}
    assert after["collision_rate"] <= before["collision_rate"] - LEAST_DROP[algo], summary
