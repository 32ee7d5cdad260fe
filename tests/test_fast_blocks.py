"""The chunk's fast blocks (updates with no ``cond``) change no bit of a run.

:class:`eahrl.rl.loop.ChunkedLoop` runs a loop's steps one at a time, each update behind a
``lax.cond`` on its schedule, until every gate is open, then whole blocks with every update
unconditional, then single steps for what is left of the chunk. Each algorithm's run is
checked against the same trainer with the fast blocks switched off, on chunks that are not
whole blocks (so all three phases run) and with buffers small enough to wrap, to the last
bit of every leaf of the state.
"""

from __future__ import annotations

import copy

import jax
import numpy as np
import pytest

from eahrl.agents.registry import get_algorithm
from eahrl.rl.driver import LoopConfig

pytestmark = pytest.mark.learning

SMALL = {"hidden": "8", "buffer_size": 64, "batch_size": 4, "learning_starts": 12}  # 32 rows a lane
CASES = {  # algo: (--set, chunk steps): chunks that are not whole blocks (but sac_her's)
    "eahrl": (["hlc_updates_every=4", "hlc.batch_size=4", "hlc_buffer_size=8"], 10),
    "hac": (["horizon=3", "high_updates_every=2", "high.batch_size=4",
             "high_learning_starts=4", "high_buffer_size=8"], 7),
    "sac_her": ([], 9),
}


def _without_fast_blocks(trainer):
    """The same trainer, every step one at a time behind its ``cond`` gates."""
    generic = copy.copy(trainer)
    generic.fast_blocks = False
    return generic


@pytest.mark.parametrize("algo", sorted(CASES))
def test_fast_blocks_give_the_same_run_bit_for_bit(algo):
    algorithm = get_algorithm(algo)
    sets, chunk_steps = CASES[algo]
    config = algorithm.build_config(SMALL, sets)
    trainer = algorithm.make_trainer(config, "E2", LoopConfig(n_envs=2, chunk_steps=chunk_steps))
    if algo != "sac_her":  # the single-level loop's block is one step: it has no tail
        assert chunk_steps % trainer.fast_block_steps, "the case must leave single steps"
    generic = _without_fast_blocks(trainer)
    assert generic.fast_block_steps == 0

    def run(t):
        chunk = jax.jit(t.run_chunk)
        state = jax.jit(t.init)(jax.random.PRNGKey(7))
        ready = [bool(trainer._fast_ready(state))]
        for _ in range(4):
            state = chunk(state)
            ready.append(bool(trainer._fast_ready(state)))
        return state, ready

    fast, ready = run(trainer)
    slow, _ = run(generic)
    # not vacuous: the run starts behind its gates, and they are open for the later chunks
    assert ready[-1] and not ready[0]
    jax.tree_util.tree_map(np.testing.assert_array_equal, fast, slow)
