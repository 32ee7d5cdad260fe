"""The policy protocol every evaluator, renderer and benchmark drives.

A policy has two halves, so that planning can run on the host while flying runs in jit:

- ``init(key, state, params) -> policy_state``: called once per mission on an *unbatched*
  simulator state; may use NumPy (the classical planner builds its graph here). Its result
  must be a pytree of fixed-shape arrays so many missions can be stacked and vmapped.
- ``act(key, policy_state, state, params) -> (action, policy_state)``: pure JAX, jit- and
  vmap-safe; ``action`` is in [-1, 1]^2 (speed change, heading change).

Two optional hooks let the renderer and the evaluator show more of a policy without knowing
which one it is:

- ``upper_goal(policy_state) -> [2] array``: for hierarchical policies, the world position (m)
  the upper level is currently sending the drone to, read off an *unbatched* policy state
  (:func:`eahrl.viz.flight.upper_choices` joins the successive goals of a mission).
- ``diagnostics(params, keys) -> dict``: extra evaluation figures the policy computes for the
  missions of ``keys`` (e.g. how often an upper level picked an infeasible target); ``eahrl
  evaluate`` adds them to its report.

The classical planner is offered here as :data:`PLANNER` (built from :mod:`eahrl.planner`'s
``init`` and ``act``), so that the planner package itself needs nothing from this layer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from eahrl import planner


@dataclass(frozen=True)
class Policy:
    """A named ``init``/``act`` pair, plus optional hooks (``None`` when a policy has none).

    Attributes:
        name: what reports and figures call the policy.
        init: ``(key, state, params) -> policy_state``, once per mission, host-side allowed.
        act: ``(key, policy_state, state, params) -> (action, policy_state)``, pure JAX.
        upper_goal: ``(policy_state) -> jax.Array`` of shape [2]: for a hierarchical policy,
            the world position (m) its upper level is currently sending the drone to.
        diagnostics: ``(params, keys) -> dict``: extra evaluation figures the policy computes
            for the missions of the [n] reset ``keys`` under ``params``.
        weights, pure: for a learned policy (:func:`learned_policy`), its weights and the
            ``(init, act)`` pair that takes them as first argument; ``None`` otherwise.
        trace: ``(policy_state, state, params) -> dict`` of scalars: what a policy's upper
            level decided at a step (pure JAX); a rollout asked to trace records it after
            each ``act``, on the state the step started from.
    """

    name: str
    init: Callable[..., Any]
    act: Callable[..., tuple[jax.Array, Any]]
    upper_goal: Callable[[Any], jax.Array] | None = None
    diagnostics: Callable[[Any, jax.Array], dict] | None = None
    weights: Any = field(default=None, compare=False)
    pure: tuple[Callable, Callable] | None = field(default=None, compare=False)
    trace: Callable[..., dict] | None = field(default=None, compare=False)


def learned_policy(name: str, init: Callable, act: Callable, weights: Any,
                   **hooks) -> Policy:
    """A policy of learned ``weights`` (a pytree of arrays): ``init(weights, key, state,
    params)`` and ``act(weights, key, policy_state, state, params)``, both pure JAX.

    Rollouts run the inits of all missions in one vmapped call, and the steps in one scan,
    that take the weights as an argument (a closure would make them constants, and every new
    set of weights would compile them again).
    Pass the same ``init`` and ``act`` objects for every policy of one agent, so that one
    compiled program serves them all.
    """
    return Policy(name, partial(init, weights), partial(act, weights), weights=weights,
                  pure=(init, act), **hooks)


def _random_init(key, state, params):
    return jnp.zeros(())


def _random_act(key, policy_state, state, params):
    return jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0), policy_state


RANDOM = Policy("random", _random_init, _random_act)
PLANNER = Policy("planner", planner.init, planner.act)


def get_policy(name: str) -> Policy:
    if name == "random":
        return RANDOM
    if name == "planner":
        return PLANNER
    raise ValueError(f"unknown policy {name!r} (known: planner, random)")
