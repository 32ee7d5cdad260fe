"""Throughput of the simulator: the batched JAX core against one Gymnasium env from Python.

Both run random actions on the same scenario. The batched figure is live environment steps
per second (steps of missions still in flight; see ``sim.batch``) of a jitted ``lax.scan``
over vmapped ``step`` calls with autoreset, timed after compilation; the Gymnasium figure is
one env stepped in a Python loop, also after warm-up.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.sim.batch import autoreset_from_pool, batched_reset, batched_step, default_pool_size
from eahrl.sim.scenarios import load_scenario

DEFAULT_BATCH_SIZES = (64, 256, 1024, 4096)


def make_batched_runner(params, batch_size: int, n_steps: int):
    """A jitted function (key) -> live env steps, flying `batch_size` missions `n_steps`."""
    pool_size = default_pool_size(batch_size)

    def run(key):
        k_reset, k_run = jax.random.split(key)
        _, states = batched_reset(jax.random.split(k_reset, batch_size), params)

        def one_step(carry, step_key):
            states, live_steps = carry
            k_act, k_step, k_reset = jax.random.split(step_key, 3)
            actions = jax.random.uniform(k_act, (batch_size, 2), minval=-1.0, maxval=1.0)
            live_steps = live_steps + jnp.sum(~states.done)
            _, states, _, _, _, _ = batched_step(
                jax.random.split(k_step, batch_size), states, actions, params)
            states, _ = autoreset_from_pool(k_reset, states, params, pool_size)
            return (states, live_steps), None

        (_, live), _ = jax.lax.scan(one_step, (states, 0), jax.random.split(k_run, n_steps))
        return live

    return jax.jit(run)


def batched_steps_per_s(params, batch_size: int, n_steps: int, repeats: int = 3) -> float:
    run = make_batched_runner(params, batch_size, n_steps)
    run(jax.random.PRNGKey(0)).block_until_ready()  # compile
    best = 0.0
    for i in range(repeats):
        start = time.perf_counter()
        live = int(run(jax.random.PRNGKey(i + 1)))
        best = max(best, live / (time.perf_counter() - start))
    return best


def gym_steps_per_s(scenario: str, n_steps: int) -> float:
    from eahrl.envs import SarDeliveryEnv

    env = SarDeliveryEnv(scenario)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):  # compile and warm up
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2))
        if terminated or truncated:
            env.reset()
    env.reset(seed=1)
    start = time.perf_counter()
    for _ in range(n_steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2))
        if terminated or truncated:
            env.reset()
    return n_steps / (time.perf_counter() - start)


def run_env_benchmark(scenario: str = "train", batch_sizes=DEFAULT_BATCH_SIZES,
                      scan_steps: int = 200, gym_steps: int = 2000, progress=None) -> dict:
    params = load_scenario(scenario).to_params()
    sweep = {}
    for b in batch_sizes:
        sweep[int(b)] = batched_steps_per_s(params, int(b), scan_steps)
        if progress:
            progress(f"batch {b}: {sweep[int(b)]:,.0f} steps/s")
    best = max(sweep, key=sweep.get)
    gym_rate = gym_steps_per_s(scenario, gym_steps)
    return {
        "scenario": scenario,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "batch_size": best,
        "batched_steps_per_s": sweep[best],
        "gym_steps_per_s": gym_rate,
        "speedup": sweep[best] / gym_rate,
        "sweep": {str(k): v for k, v in sweep.items()},
        "scan_steps": scan_steps,
    }
