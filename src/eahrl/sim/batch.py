"""Running many missions at once: vmapped reset/step and a cheap autoreset.

Under ``vmap`` a plain autoreset (``where(done, reset(...), state)``) generates a fresh mission
for *every* lane on *every* step, because both sides of a select are computed; mission
generation then costs more than the step itself. :func:`autoreset_from_pool` instead draws a
small pool of fresh missions per step (a fraction of the batch) and hands them to the lanes
that just finished, in lane order. A finished lane that finds the pool empty stays frozen
(its steps are no-ops, see ``sim.step``) until a later step refills it; throughput figures
count only live steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.sim.core import reset, step
from eahrl.sim.types import EnvParams, EnvState

batched_reset = jax.vmap(reset, in_axes=(0, None))
batched_step = jax.vmap(step, in_axes=(0, 0, 0, None))


def where_lanes(mask: jax.Array, new, old):
    """``new`` in the lanes where ``mask`` holds, ``old`` elsewhere: a pytree select along the
    leading lane axis (every leaf's first axis is the lane). The one way every loop and env
    face puts fresh missions, options or windows into the lanes that finished."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old)


def default_pool_size(batch_size: int) -> int:
    return max(batch_size // 16, 1)


def autoreset_from_pool(key: jax.Array, states: EnvState, params: EnvParams,
                        pool_size: int) -> tuple[EnvState, jax.Array]:
    """Replace finished lanes with fresh missions from a pool of `pool_size`.

    Returns the new states and a [batch] bool of the lanes that were reset.
    """
    _, pool = batched_reset(jax.random.split(key, pool_size), params)
    done = states.done
    rank = jnp.cumsum(done) - 1
    take = done & (rank < pool_size)
    index = jnp.clip(rank, 0, pool_size - 1)

    fresh = jax.tree_util.tree_map(lambda x: x[index], pool)
    return where_lanes(take, fresh, states), take
