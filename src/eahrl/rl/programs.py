"""The two compiled programs of a run: build every seed's state, and advance it by one chunk.

    init, chunk = compile_seed_programs(trainer, keys)   # keys: [S, 2], one PRNG key per seed
    state = init(keys)                                   # every leaf has a leading seed axis
    state = chunk(state)                                 # donates its argument
    init, chunk = compile_seed_programs(trainer, keys, layout="in-turn")  # S one-seed states

Any trainer with ``init(key)`` and ``run_chunk(state)`` (flat SAC, the hierarchy, HAC) is
driven this way. One seed runs unbatched, its state given a seed axis of 1 only at the
program's boundary: that program is the one a single-seed run has always compiled. Several
seeds run as one program vmapped by :func:`~eahrl.rl.seed_axis.over_seeds`: the loops'
branches go through :mod:`eahrl.rl.seed_axis`, so under the seed axis a ``cond`` stays a
``cond`` (taken when some seed takes it) and a ``while_loop`` a loop, instead of a select that
runs both branches and copies every replay buffer at each step (docs/rl.md, "Several seeds at
once"). Or several seeds run in turn (``in-turn``, the CPU's layout): the one-seed program,
compiled once, advances each seed's own state, so each seed's result is that of a run of it
alone, bit for bit, at the cost of one seed per seed; the state is then a
:class:`SeedsInTurn`, stacked like a vmapped one where the driver reads or stores it.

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
import jax.numpy as jnp
import numpy as np

from eahrl.rl.seed_axis import over_seeds


def seed_slice(tree, i: int):
    """Seed i of a state (or metrics) with a leading seed axis."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _add_seed_axis(tree):
    return jax.tree_util.tree_map(lambda x: x[None], tree)


VMAPPED, IN_TURN = "vmapped", "in-turn"
SEED_LAYOUTS = (VMAPPED, IN_TURN)
"""How several seeds run: one vmapped program, or the one-seed program on each in turn."""


def device_seed_layout(backend: str) -> str:
    """The layout of several seeds on a JAX backend (``jax.default_backend()``): in turn on
    the CPU, where a seed's program already keeps its core busy and vmapped seeds are not
    cheaper per seed (docs/rl.md, "Several seeds at once"), vmapped on an accelerator, which
    one seed leaves mostly idle."""
    return IN_TURN if backend == "cpu" else VMAPPED


class SeedsInTurn:
    """The states of several seeds run in turn, each with a seed axis of 1 (the one-seed
    program's). An attribute read gives that field of every seed stacked on the seed axis,
    as a vmapped state has it: for the small fields the driver and the trainers read between
    chunks (counters, chunk sums, networks); :func:`stack_seeds` stacks the whole state."""

    def __init__(self, states):
        object.__setattr__(self, "states", tuple(states))

    def __getattr__(self, name: str):
        parts = [getattr(s, name) for s in object.__getattribute__(self, "states")]
        return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *parts)


def seed_view(state, i: int):
    """(a state, an index in it) that hold seed ``i``: its own state where the seeds run in
    turn (index 0), else the state itself (index ``i``)."""
    if isinstance(state, SeedsInTurn):
        return state.states[i], 0
    return state, i


def stack_seeds(state):
    """The state with every leaf on a leading seed axis (a vmapped state is already)."""
    if not isinstance(state, SeedsInTurn):
        return state
    return jax.tree_util.tree_map(lambda *xs: np.concatenate([np.asarray(x) for x in xs]),
                                  *state.states)


def split_seeds(state, layout: str):
    """A stacked state (a checkpoint's) in ``layout``: as it is, or one state per seed."""
    n_seeds = jax.tree_util.tree_leaves(state)[0].shape[0]
    if layout != IN_TURN or n_seeds == 1:
        return state
    return SeedsInTurn(jax.tree_util.tree_map(lambda x, i=i: x[i:i + 1], state)
                       for i in range(n_seeds))


def seed_programs(trainer, n_seeds: int, layout: str = VMAPPED) -> tuple[Callable, Callable]:
    """The jitted (not yet compiled) init and chunk for ``n_seeds`` seeds: one seed's (also
    for several in turn), or the vmapped ones."""
    if n_seeds == 1 or layout == IN_TURN:
        init = jax.jit(lambda keys: _add_seed_axis(trainer.init(keys[0])))
        chunk = jax.jit(lambda s: _add_seed_axis(trainer.run_chunk(seed_slice(s, 0))),
                        donate_argnums=0)
    elif layout == VMAPPED:
        init = jax.jit(over_seeds(trainer.init))
        chunk = jax.jit(over_seeds(trainer.run_chunk), donate_argnums=0)
    else:
        raise ValueError(f"--seed-layout: unknown {layout!r} (known: {', '.join(SEED_LAYOUTS)})")
    return init, chunk


def state_shapes(keys: jax.Array, programs: tuple[Callable, Callable], layout: str = VMAPPED):
    """The shapes of the stacked state of the seeds of ``keys`` (a checkpoint's template),
    from ``programs`` (:func:`seed_programs` in ``layout``)."""
    if keys.shape[0] > 1 and layout == IN_TURN:  # every seed's state is shaped as the first's
        one = jax.eval_shape(programs[0], keys[:1])
        return jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct((keys.shape[0], *x.shape[1:]), x.dtype), one)
    return jax.eval_shape(programs[0], keys)


def compile_seed_programs(trainer, keys: jax.Array,
                          programs: tuple[Callable, Callable] | None = None,
                          layout: str = VMAPPED) -> tuple[Callable, Callable]:
    """Compiled (init, chunk) for the seeds whose PRNG keys are the rows of ``keys``; of
    ``programs`` when given (from :func:`seed_programs`, e.g. already traced for shapes).
    In turn, the one-seed programs are compiled once and run on each seed: the state is then
    a :class:`SeedsInTurn`."""
    n_seeds = int(keys.shape[0])
    init, chunk = programs or seed_programs(trainer, n_seeds, layout)
    if n_seeds > 1 and layout == IN_TURN:
        one_init, one_chunk = _compile(init, chunk, keys[:1])
        def chunk_in_turn(state: SeedsInTurn, running=None) -> SeedsInTurn:
            """Every seed (or those where ``running`` is set) one chunk further."""
            return SeedsInTurn(one_chunk(s) if running is None or running[i] else s
                               for i, s in enumerate(state.states))

        return (lambda keys: SeedsInTurn(one_init(keys[i:i + 1]) for i in range(n_seeds)),
                chunk_in_turn)
    return _compile(init, chunk, keys)


def _compile(init, chunk, keys):
    init_lowered = init.lower(keys)
    state_shapes = jax.eval_shape(init, keys)
    with ThreadPoolExecutor(max_workers=1) as pool:
        init_compiled = pool.submit(init_lowered.compile)
        chunk_compiled = chunk.lower(state_shapes).compile()
        return init_compiled.result(), chunk_compiled
