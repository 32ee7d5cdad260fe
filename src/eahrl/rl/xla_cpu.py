"""JAX's Threefry random numbers on XLA's CPU backend, without copies in every loop iteration.

JAX lowers its Threefry-2x32 hash on CPU as a ``fori_loop`` of five iterations whose carry
holds the three key words and the two rotation schedules and *rotates* them by one place every
iteration. XLA cannot update a permuted loop carry in place, so each iteration copies it: on
the pendulum benchmark a training step ran about 300 such tiny copies and a dozen ``while``
loops, some 10 % of the step next to the matrix products that are the real work (counted with
``jax.profiler`` on the 2-core CPU machine; the bare update, with fewer draws, paid about half
as much). The straight-line lowering JAX uses on other backends avoids the copies but made the
training chunk compile three times slower (3.5 s -> 11 s).

:func:`use_fixed_carry_threefry` registers, for the CPU only, the same hash written as a loop
whose carry is just the two data words: the key words and the rotation amounts are picked by
the iteration index from loop-invariant arrays. Same operations on the same values, so every
random number, and every result of this project, is bit for bit what JAX's own lowering gives
(pinned by tests against it); compile time is unchanged. It touches a private JAX module: when
that module has moved the call changes nothing and :data:`STATUS` says why.
``EAHRL_JAX_THREEFRY=1`` keeps JAX's lowering (the tests use it as the reference).

It is a choice of the training runtime, made explicitly: every trainer calls it when it is
built (:class:`eahrl.rl.loop.ChunkedLoop`), before any of its programs is traced; importing
this package changes nothing. Programs traced earlier keep JAX's lowering (same numbers).
"""

from __future__ import annotations

import os

import numpy as np

STATUS = "not installed"
ROTATIONS = np.array([[13, 15, 26, 6], [17, 29, 16, 24]], dtype=np.uint32)  # Salmon et al. 2011
KEY_PARITY = np.uint32(0x1BD11BDA)


def threefry2x32(key1, key2, x1, x2):
    """Threefry-2x32 with 20 rounds (JAX's variant): the hash of ``(x1, x2)`` under the key."""
    import jax.numpy as jnp
    from jax import lax

    x1, x2, key1, key2 = (jnp.asarray(a, jnp.uint32) for a in (x1, x2, key1, key2))
    shape = jnp.broadcast_shapes(x1.shape, x2.shape, key1.shape, key2.shape)
    keys = jnp.stack([jnp.broadcast_to(k, shape) for k in (key1, key2, key1 ^ key2 ^ KEY_PARITY)])
    rotations = jnp.asarray(ROTATIONS)

    def four_rounds_and_injection(i, x):
        a, b = x
        r = rotations[i % 2]
        for j in range(4):
            a = a + b
            b = (b << r[j]) | (b >> (np.uint32(32) - r[j]))
            b = a ^ b
        return (a + keys[(i + 1) % 3],
                b + keys[(i + 2) % 3] + (i + 1).astype(jnp.uint32))

    start = (jnp.broadcast_to(x1, shape) + keys[0], jnp.broadcast_to(x2, shape) + keys[1])
    return lax.fori_loop(0, 5, four_rounds_and_injection, start)


def use_fixed_carry_threefry() -> bool:
    """Lower Threefry on CPU with :func:`threefry2x32`; True when the lowering is in place."""
    global STATUS
    if STATUS == "fixed-carry loop":  # registered once per process
        return True
    if os.environ.get("EAHRL_JAX_THREEFRY") == "1":
        STATUS = "JAX's lowering kept (EAHRL_JAX_THREEFRY=1)"
        return False
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32 as jax_threefry

        rule = mlir.lower_fun(threefry2x32, multiple_results=True)
        mlir.register_lowering(jax_threefry.threefry2x32_p, rule, platform="cpu")
    except (ImportError, AttributeError) as exc:  # JAX moved its internals: keep its default
        STATUS = f"JAX's lowering kept ({type(exc).__name__}: {exc})"
        return False
    STATUS = "fixed-carry loop"
    return True
