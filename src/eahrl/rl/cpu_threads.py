"""How many CPU cores a process's XLA backend uses: set before JAX starts, kept for its life.

    cores = available_cores()          # before any pinning: what the machine lends us
    limit_cpu_threads(1, cores[k:k+1]) # this process on core cores[k] only

XLA's CPU backend sizes its thread pools from the cores the process may run on (its affinity
mask) when JAX first uses it, and the compiled programs depend on that count: the same eahrl
chunk trained on one core and on two ends in states that differ in the last bits (hashed
after 7 chunks of 1,000 steps; docs/rl.md, "One core per unit"). So a result is a function of
the seed *and* the number of cores its process had. ``eahrl reproduce`` gives each unit one
core for that reason, whatever ``--jobs`` is and whatever machine it runs on; ``eahrl train
--cpu-threads 1`` rebuilds such a run.

It is also faster when processes share a machine: two paper-budget eahrl units pinned one core
apiece trained 6-9 % faster per chunk than two that each sized their pools for both cores of
this 2-core machine (docs/rl.md, "One core per unit").
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence


def available_cores() -> list[int]:
    """The cores this process may run on now (all of them on a machine without affinity)."""
    if not hasattr(os, "sched_getaffinity"):
        return list(range(os.cpu_count() or 1))
    return sorted(os.sched_getaffinity(0))


def _jax_started() -> bool:
    jax = sys.modules.get("jax")
    if jax is None:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # JAX moved it: assume the worst
        return True


def limit_cpu_threads(n: int, cores: Sequence[int] | None = None) -> list[int]:
    """Run this process, and so XLA's CPU backend, on ``n`` cores: the first ``n`` of
    ``cores`` (default: of :func:`available_cores`). Returns the cores.

    Raises ValueError for an impossible count, or when JAX has already started its backend
    on another number of cores (the count is read once, at that start)."""
    pool = list(available_cores() if cores is None else cores)
    if n < 1:
        raise ValueError(f"--cpu-threads: must be at least 1, got {n}")
    if n > len(pool):
        raise ValueError(f"--cpu-threads: this process may use {len(pool)} core(s), asked {n}")
    chosen = pool[:n]
    if _jax_started():
        if len(available_cores()) != n:
            raise ValueError(f"--cpu-threads {n}: JAX already runs on "
                               f"{len(available_cores())} core(s) in this process; the count "
                               "must be set before JAX starts")
        return available_cores()
    if not hasattr(os, "sched_setaffinity"):
        if n == len(available_cores()):
            return chosen
        raise ValueError("--cpu-threads: this system cannot pin a process to cores")
    os.sched_setaffinity(0, chosen)
    return chosen


def apply_cpu_threads(n: int | None) -> None:
    """A command's ``--cpu-threads`` (None: leave the process as it is)."""
    if n is not None:
        limit_cpu_threads(n)


def pin_worker(slots, cores: Sequence[int], n: int) -> None:
    """A process pool's initializer: take the next free slot from the ``slots`` queue and pin
    this worker to its ``n`` cores of ``cores`` (slot k: cores k*n .. k*n+n-1, wrapping), so
    that workers share no core while there are enough. It runs before the worker imports
    anything that starts JAX."""
    k = slots.get()
    start = (k * n) % len(cores)
    limit_cpu_threads(n, list(cores[start:]) + list(cores[:start]))
