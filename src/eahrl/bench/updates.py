"""The bare updates every training benchmark holds a loop against: jitted scans of SAC
updates on fixed random batches, of one network or several per level, each at its own batch size
(``eahrl bench sac``, :mod:`eahrl.bench.sac`; ``eahrl bench train``, :mod:`eahrl.bench.train`).

They hold only what any SAC of these sizes must compute: no environment, buffer or policy step.
"""

from __future__ import annotations

import functools
import operator
import time
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

from eahrl.rl.sac import SAC, Batch


def random_batch(sac: SAC, batch_size: int, key: jax.Array) -> Batch:
    """A fixed random batch of the shapes ``sac`` learns from: actions in [-1, 1] for a
    squashed-Gaussian head, indices with every action valid for a categorical one."""
    k = jax.random.split(key, 4)
    obs = jax.random.normal(k[0], (batch_size, sac.obs_dim))
    next_obs = jax.random.normal(k[3], (batch_size, sac.obs_dim))
    reward, terminated = jax.random.normal(k[2], (batch_size,)), jnp.zeros(batch_size)
    if sac.discrete:
        mask = jnp.ones((batch_size, sac.n_actions), bool)
        return Batch(obs=obs, action=jax.random.randint(k[1], (batch_size,), 0, sac.n_actions),
                     reward=reward, next_obs=next_obs, terminated=terminated, mask=mask,
                     next_mask=mask)
    return Batch(obs=obs, action=jax.random.uniform(k[1], (batch_size, sac.action_dim),
                                                    minval=-1, maxval=1),
                 reward=reward, next_obs=next_obs, terminated=terminated)


def bare_update_program(parts: Sequence[tuple[SAC, int]],
                        n_updates: int = 1000) -> Callable[[], float]:
    """A timer of jitted updates alone: each call runs ``n_updates`` steps and returns their
    wall seconds (compiled once, before the first call). A step updates every ``(sac,
    batch_size)`` of ``parts`` in turn, each on its own fixed random batch: one level of an
    algorithm, whose update may train several networks (the proposed HLC: choice and budget).

    The program is a scan of updates on fixed batches, so it holds only what any SAC of these
    sizes must compute: no environment, buffer or policy step.
    """
    return bare_mix_program(((tuple(parts), 1),), n_updates)


def bare_mix_program(groups: Sequence[tuple[Sequence[tuple[SAC, int]], int]],
                     n_blocks: int) -> Callable[[], float]:
    """:func:`bare_update_program` for several levels at once, interleaved as a loop runs them:
    each of the ``n_blocks`` steps runs, group by group, ``repeats`` updates of that group's
    ``parts`` (an inner scan when more than one). eahrl's loop, for one, runs 8 LLC updates
    for each HLC update, so the two levels' weights share the core's caches, which separate
    blocks of one level never see (measured within ±5 % of separate blocks: CHANGELOG.md,
    0.1.0)."""
    flat = [part for parts, _ in groups for part in parts]
    states = tuple(jax.jit(sac.init)(jax.random.PRNGKey(i)) for i, (sac, _) in enumerate(flat))
    batches = tuple(random_batch(sac, size, jax.random.fold_in(jax.random.PRNGKey(1), i))
                    for i, (sac, size) in enumerate(flat))
    spans, start = [], 0  # which states each group updates
    for parts, repeats in groups:
        spans.append((start, start + len(parts), repeats))
        start += len(parts)

    def update_group(states, key, lo, hi):
        new, qf = [], 0.0
        for i in range(lo, hi):
            state, info = flat[i][0].update(states[i - lo], batches[i], jax.random.fold_in(key, i))
            new.append(state)
            qf = qf + info["losses/qf_loss"]
        return tuple(new), qf

    def run(states, keys):
        def one(states, key):
            new, qfs = [], []
            for g, (lo, hi, repeats) in enumerate(spans):
                # one group updated once per step: exactly the program of one level alone
                if repeats == 1:
                    part, q = update_group(states[lo:hi], key, lo, hi)
                else:
                    def inner(st, k, lo=lo, hi=hi):
                        return update_group(st, k, lo, hi)
                    inner_keys = jax.random.split(jax.random.fold_in(key, len(flat) + g),
                                                  repeats)
                    part, q = jax.lax.scan(inner, states[lo:hi], inner_keys)
                    q = q.sum()
                new.extend(part)
                qfs.append(q)
            return tuple(new), functools.reduce(operator.add, qfs)

        return jax.lax.scan(one, states, keys)

    keys = jax.random.split(jax.random.PRNGKey(2), n_blocks)
    compiled = jax.jit(run).lower(states, keys).compile()
    jax.block_until_ready(compiled(states, keys))

    def seconds() -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(states, keys))
        return time.perf_counter() - t0

    return seconds


def bare_update_rates(levels, n_updates: int = 1000, blocks: int = 3) -> dict[str, float]:
    """Bare updates per second of each level (``UpdateLevel``s: ``name`` and ``parts``, as
    :attr:`eahrl.agents.algorithm.Algorithm.update_levels` gives them): ``blocks`` timed
    blocks of ``n_updates`` after one to warm up, all updates over all their seconds."""
    rates = {}
    for level in levels:
        timer = bare_update_program(level.parts, n_updates)
        rates[level.name] = n_updates * blocks / sum(timer() for _ in range(blocks))
    return rates
