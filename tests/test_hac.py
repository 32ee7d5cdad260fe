"""HAC with SAC: hindsight action transitions and the subgoal-testing penalty."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.agents.hac import HACConfig, HACTrainer
from eahrl.rl.driver import LoopConfig
from eahrl.rl.sac import SACConfig
from eahrl.sim.scenarios import Scenario

SMALL = SACConfig(hidden=(16, 16), buffer_size=2000, batch_size=8, learning_starts=10_000)
EASY = Scenario(name="easy", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                initial_charge=1.0)
PARAMS = EASY.to_params()


CFG = HACConfig(low=SMALL, high=SMALL, horizon=5, high_buffer_size=100)
TRAINER = HACTrainer(CFG, EASY, LoopConfig(chunk_steps=1))
_init = jax.jit(TRAINER.init)
_step = jax.jit(TRAINER._step)  # one compiled step serves both tests


def _window_end(testing: bool):
    cfg = CFG
    rs = _init(jax.random.PRNGKey(0))
    lane = rs.lane
    # a subgoal far away that one step cannot reach, on the last step of its window
    subgoal = jnp.clip(lane.env.position + 150.0, 0.0, PARAMS.area_m)
    lane = lane.replace(subgoal=subgoal, action=jnp.array([0.7, -0.2]), steps=jnp.int32(4),
                        testing=jnp.array(testing))
    before = lane.env.position
    rs, _ = _step(rs.replace(lane=lane), None)
    return cfg, rs, before


def test_hindsight_action_transition_stores_the_achieved_subgoal():
    cfg, rs, before = _window_end(testing=False)
    assert int(rs.high_buffer.head) == 1
    t = jax.tree_util.tree_map(lambda x: x[0, 0], rs.high_buffer.data)
    after = t.achieved_goal * PARAMS.area_m
    expected = np.clip((after - before) / cfg.subgoal_range_m, -1.0, 1.0)
    np.testing.assert_allclose(t.action, expected, atol=1e-5)
    assert float(t.reward) == -1.0  # the target was not reached
    assert int(rs.penalties.head) == 0  # not a test: no penalty


def test_failed_subgoal_test_is_penalised_with_minus_h_and_the_proposed_subgoal():
    cfg, rs, _ = _window_end(testing=True)
    assert int(rs.penalties.head) == 1
    pen = jax.tree_util.tree_map(lambda x: x[0], rs.penalties.data)
    assert float(pen.reward) == -cfg.horizon
    assert float(pen.terminated) == 1.0  # no bootstrap after a failed test
    np.testing.assert_allclose(pen.action, [0.7, -0.2])
    assert int(rs.chunk.tests_failed) == 1
