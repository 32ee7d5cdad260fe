"""Branches that stay branches when several seeds run as one vmapped program.

    chunk = jax.jit(over_seeds(trainer.run_chunk))         # what rl.programs compiles
    state = seed_cond(jnp.any(done), fresh, lambda s: s, state)   # inside the traced code

Under ``vmap`` a ``lax.cond`` whose predicate differs per seed becomes a select: both branches
run on every step for every seed, and a loop's skips (no update before the warm-up ends, no
mission generation on the steps where no lane finished, no HLC forward where no option ended,
the buffer's read fence) are lost. A ``while_loop`` whose predicate differs per seed steps
every seed while any needs it and selects the whole carry, the replay buffers included, at each
iteration: a copy of every buffer per step.

:func:`over_seeds` vmaps a function over the leading seed axis with the axis named, and marks
the trace. Inside it :func:`any_seed` and :func:`all_seeds` reduce a predicate over the seeds
to one value that is the same for all of them, so a ``cond`` or a ``while_loop`` on it stays
one: :func:`seed_cond` runs the branch once some seed takes it (each seed then keeps its own
branch's result) and skips it when none does. Outside :func:`over_seeds` (one seed, unbatched;
an evaluation) they are plain ``jnp.any``, identity and ``lax.cond``: that program is the same
as without them, bit for bit.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

SEED_AXIS = "seeds"
_tracing_seeds = contextvars.ContextVar("eahrl_tracing_seeds", default=False)


def under_seeds() -> bool:
    """Whether the code being traced runs inside :func:`over_seeds`."""
    return _tracing_seeds.get()


@contextlib.contextmanager
def _seeds_traced():
    token = _tracing_seeds.set(True)
    try:
        yield
    finally:
        _tracing_seeds.reset(token)


def over_seeds(fn: Callable) -> Callable:
    """``fn`` vmapped over the leading axis of its arguments, the axis named
    :data:`SEED_AXIS`, traced with :func:`under_seeds` set."""
    batched = jax.vmap(fn, axis_name=SEED_AXIS)

    @functools.wraps(fn)
    def run(*args):
        with _seeds_traced():
            return batched(*args)

    return run


def any_seed(pred: jax.Array) -> jax.Array:
    """``pred`` (a scalar bool) holds for some seed: one value for all seeds."""
    if not under_seeds():
        return pred
    return jax.lax.psum(pred.astype(jnp.int32), SEED_AXIS) > 0


def all_seeds(pred: jax.Array) -> jax.Array:
    """``pred`` (a scalar bool) holds for every seed: one value for all seeds."""
    if not under_seeds():
        return pred
    return ~any_seed(~pred)


def seed_cond(pred: jax.Array, true_fn: Callable, false_fn: Callable, *operands):
    """``lax.cond(pred, true_fn, false_fn, *operands)`` with ``pred`` a scalar bool per seed.

    Under :func:`over_seeds` the branch runs once some seed's ``pred`` holds: both functions
    then run and each seed keeps the result of its own; on the steps where no seed's holds,
    only ``false_fn`` runs. The result of every seed is the one ``lax.cond`` gives it.
    """
    if not under_seeds():
        return jax.lax.cond(pred, true_fn, false_fn, *operands)

    def each_its_own(*ops):
        taken, skipped = true_fn(*ops), false_fn(*ops)
        return jax.tree_util.tree_map(lambda t, f: jnp.where(pred, t, f), taken, skipped)

    return jax.lax.cond(any_seed(pred), each_its_own, false_fn, *operands)
