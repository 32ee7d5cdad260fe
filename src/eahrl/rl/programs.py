"""The two compiled programs of a run: build every seed's state, and advance it by one chunk.

    init, chunk = compile_seed_programs(trainer, keys)   # keys: [S, 2], one PRNG key per seed
    state = init(keys)                                   # every leaf has a leading seed axis
    state = chunk(state)                                 # donates its argument

Any trainer with ``init(key)`` and ``run_chunk(state)`` (flat SAC, the hierarchy, HAC) is
driven this way. One seed runs unbatched, its state given a seed axis of 1 only at the
program's boundary: under ``vmap`` a ``lax.cond`` runs both branches, so the skips it buys
(no update before ``learning_starts``, an HLC update only when an option ends) would be lost.
Several seeds run as one vmapped program.

Both programs are compiled before the first chunk runs (so no chunk's time holds a compile),
the init's XLA compilation on a second thread while this one traces, lowers and compiles the
chunk: tracing is Python and overlaps the init's compilation instead of waiting for it. XLA's
compiler is itself multi-threaded, so this saves a few tenths of a second at most
(docs/rl.md, "Throughput"); the compiled code is the same.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import jax


def seed_slice(tree, i: int):
    """Seed i of a state (or metrics) with a leading seed axis."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _add_seed_axis(tree):
    return jax.tree_util.tree_map(lambda x: x[None], tree)


def seed_programs(trainer, n_seeds: int) -> tuple[Callable, Callable]:
    """The jitted (not yet compiled) init and chunk for ``n_seeds`` seeds."""
    if n_seeds == 1:
        init = jax.jit(lambda keys: _add_seed_axis(trainer.init(keys[0])))
        chunk = jax.jit(lambda s: _add_seed_axis(trainer.run_chunk(seed_slice(s, 0))),
                        donate_argnums=0)
    else:
        init = jax.jit(jax.vmap(trainer.init))
        chunk = jax.jit(jax.vmap(trainer.run_chunk), donate_argnums=0)
    return init, chunk


def compile_seed_programs(trainer, keys: jax.Array,
                          programs: tuple[Callable, Callable] | None = None
                          ) -> tuple[Callable, Callable]:
    """Compiled (init, chunk) for the seeds whose PRNG keys are the rows of ``keys``; of
    ``programs`` when given (from :func:`seed_programs`, e.g. already traced for shapes)."""
    init, chunk = programs or seed_programs(trainer, int(keys.shape[0]))
    init_lowered = init.lower(keys)
    state_shapes = jax.eval_shape(init, keys)
    with ThreadPoolExecutor(max_workers=1) as pool:
        init_compiled = pool.submit(init_lowered.compile)
        chunk_compiled = chunk.lower(state_shapes).compile()
        return init_compiled.result(), chunk_compiled
