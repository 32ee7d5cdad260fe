"""Run N missions of a policy in one batch: the loop every evaluator, renderer and test shares.

    final_states, infos = rollout(policy, params, keys)

Mission i is ``reset(keys[i], params)`` (the same mission the single-env API gives for that
key). Resets run vmapped under jit; each mission's ``policy.init`` runs on the host (planning
may use NumPy); then one jitted ``lax.scan`` over the steps applies the vmapped
``policy.act`` and ``step``. Finished missions are frozen by the simulator, so every mission
runs the same number of steps and the per-step records stay aligned.

A learned policy (:func:`eahrl.policies.learned_policy`) is pure JAX: its inits run vmapped
in one jitted call (bit-identical to one call per mission), and its weights are an argument
of that call and of its steps' scan, never constants: one compiled program serves every
evaluation of an agent, whatever its weights, so an evaluation during training does not
compile again.
"""

from __future__ import annotations

from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.policies import Policy
from eahrl.sim.core import reset, step
from eahrl.sim.types import EnvParams, EnvState

_INIT_SALT = 1  # policy.init key of mission i: fold_in(keys[i], _INIT_SALT)
_ACT_SALT = 2  # policy.act key at step t: fold_in(fold_in(keys[i], _ACT_SALT), t)


@partial(jax.jit, static_argnames="params_axis")
def _reset_batch(keys, params, params_axis=None):
    return jax.vmap(reset, in_axes=(0, params_axis))(keys, params)[1]


def stack_params(params: list[EnvParams]) -> EnvParams:
    """One :class:`EnvParams` whose leaves hold mission i's at index i (``per_mission``)."""
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *params)


@lru_cache(maxsize=32)
def _scan_fn(act, n_steps: int, params_axis: int | None = None, trace=None):
    """The rollout's scan for ``act``: a learned policy's pure ``act(weights, ...)``, or a
    :class:`Policy` (whose ``act`` then ignores the ``weights`` argument, ``None``).
    ``params_axis``: 0 when every mission has its own params, None when they share one."""
    if isinstance(act, Policy):
        act = _without_weights(act.act)

    def one_step(weights, policy_state, state, key, t, params):
        act_key = jax.random.fold_in(key, t)
        action, policy_state = act(weights, act_key, policy_state, state, params)
        before = state
        _, state, reward, terminated, truncated, info = step(act_key, state, action, params)
        record = dict(info, reward=reward, terminated=terminated, truncated=truncated,
                      action=action, position=state.position, speed=state.speed)
        if trace is not None:
            record.update({f"trace/{k}": v for k, v in trace(policy_state, before,
                                                             params).items()})
        return policy_state, state, record

    batched = jax.vmap(one_step, in_axes=(None, 0, 0, 0, None, params_axis))

    @jax.jit
    def run(weights, states, policy_states, act_keys, params):
        def body(carry, t):
            policy_states, states = carry
            policy_states, states, record = batched(weights, policy_states, states, act_keys, t,
                                                    params)
            return (policy_states, states), record

        (_, states), records = jax.lax.scan(body, (policy_states, states), jnp.arange(n_steps))
        return states, records

    return run


def _without_weights(act):
    return lambda weights, *args: act(*args)


@lru_cache(maxsize=32)
def _init_batch(init, params_axis: int | None = None):
    return jax.jit(jax.vmap(init, in_axes=(None, 0, 0, params_axis)))


def _init_keys(keys):
    return jax.vmap(lambda k: jax.random.fold_in(k, _INIT_SALT))(keys)


def init_policy_states(policy: Policy, states: EnvState, params: EnvParams, keys,
                       params_axis: int | None = None):
    """``policy.init`` for each mission of a batched state, on the host, stacked (a learned
    policy's in one vmapped call)."""
    if policy.pure is not None:
        return _init_batch(policy.pure[0], params_axis)(policy.weights, _init_keys(keys),
                                                        states, params)
    host_states = jax.device_get(states)
    init_keys = np.asarray(_init_keys(keys))
    n = init_keys.shape[0]

    def mission(tree, i):
        return jax.tree.map(lambda x: x[i], tree)

    per_mission = [
        policy.init(init_keys[i], mission(host_states, i),
                    params if params_axis is None else mission(params, i))
        for i in range(n)
    ]
    return jax.tree.map(lambda *xs: jnp.asarray(np.stack([np.asarray(x) for x in xs])),
                        *per_mission)


def rollout(policy: Policy, params: EnvParams, keys: jax.Array, max_steps: int | None = None,
            per_mission: bool = False, trace: bool = False):
    """Fly ``len(keys)`` missions of ``policy`` under ``params``.

    Args:
        policy: a :class:`eahrl.policies.Policy`.
        params: the scenario's :class:`EnvParams` (e.g. ``PRESETS["E1"].to_params()``).
        keys: ``[N, 2]`` PRNG keys, one per mission (e.g. ``jax.random.split(key, N)``).
        max_steps: steps to scan; defaults to ``params.max_steps``, after which every mission
            has ended (recharges count toward the simulator's step limit).
        per_mission: ``params`` holds one mission's params per index (:func:`stack_params`,
            a family's missions); their step limit is the largest of them.
        trace: also record ``policy.trace`` at each step (keys ``trace/...``), for a policy
            that has one.

    Returns:
        ``(final_states, infos)``: the batched :class:`EnvState` after the last step, and a
        dict of arrays shaped ``[max_steps, N, ...]`` holding each step's ``info`` (see
        :func:`eahrl.sim.core.step`) plus ``reward``, ``terminated``, ``truncated``, the
        ``action`` taken, and the ``position`` and ``speed`` after the step (the flown path).
        A mission's outcome: ``infos["is_success"].any(0)``, ``infos["collision"].any(0)``,
        ``infos["depleted"].any(0)``; energy spent: ``final_states.energy_wh``; why, where
        and how fast it ended (``infos["out_of_bounds"]``, ``infos["speed_mps"]`` at the step
        ``terminated | truncated``): :func:`eahrl.evaluation.mission_outcomes`.
    """
    keys = jnp.asarray(keys)
    axis = 0 if per_mission else None
    limit = np.max(np.asarray(params.max_steps)) if max_steps is None else max_steps
    n_steps = int(limit)
    states = _reset_batch(keys, params, params_axis=axis)
    policy_states = init_policy_states(policy, states, params, keys, axis)
    act_keys = jax.vmap(lambda k: jax.random.fold_in(k, _ACT_SALT))(keys)
    tracer = policy.trace if trace else None
    if policy.pure is not None:
        return _scan_fn(policy.pure[1], n_steps, axis, tracer)(
            policy.weights, states, policy_states, act_keys, params)
    return _scan_fn(policy, n_steps, axis, tracer)(None, states, policy_states, act_keys,
                                                   params)
