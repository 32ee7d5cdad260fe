"""The policy protocol every evaluator, renderer and benchmark drives.

A policy has two halves, so that planning can run on the host while flying runs in jit:

- ``init(key, state, params) -> policy_state``: called once per mission on an *unbatched*
  simulator state; may use NumPy (the classical planner builds its graph here). Its result
  must be a pytree of fixed-shape arrays so many missions can be stacked and vmapped.
- ``act(key, policy_state, state, params) -> (action, policy_state)``: pure JAX, jit- and
  vmap-safe; ``action`` is in [-1, 1]^2 (speed change, heading change).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class Policy:
    name: str
    init: Callable[..., Any]
    act: Callable[..., tuple[jax.Array, Any]]


def _random_init(key, state, params):
    return jnp.zeros(())


def _random_act(key, policy_state, state, params):
    return jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0), policy_state


RANDOM = Policy("random", _random_init, _random_act)


def get_policy(name: str) -> Policy:
    if name == "random":
        return RANDOM
    if name == "planner":
        from eahrl.planner import PLANNER

        return PLANNER
    raise ValueError(f"unknown policy {name!r} (known: planner, random)")
