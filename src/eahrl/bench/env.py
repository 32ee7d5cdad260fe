"""Throughput of the simulator: the batched JAX core against one Gymnasium env from Python.

Both run random actions on the same scenario. The batched figure is live environment steps
per second (steps of missions still in flight; see ``sim.batch``) of a jitted ``lax.scan``
over vmapped ``step`` calls with autoreset, timed after compilation; the Gymnasium figure is
one env stepped in a Python loop, also after warm-up.

With ``wind`` the same scenario is also flown in the ``windy`` preset's wind (steady 4-8 m/s
with 1.5 m/s gusts, see :mod:`eahrl.sim.wind`), each batch size alternating still air and wind
repeat by repeat so that both see the same machine, and the ratio is reported.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.sim.batch import autoreset_from_pool, batched_reset, batched_step, default_pool_size
from eahrl.sim.scenarios import PRESETS, load_scenario, with_overrides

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
    return batched_rates([params], batch_size, n_steps, repeats)[0]


def batched_rates(all_params: list, batch_size: int, n_steps: int,
                  repeats: int = 3) -> list[float]:
    """Best-of-``repeats`` live steps/s of each params, the params taking turns each repeat."""
    runs = [make_batched_runner(params, batch_size, n_steps) for params in all_params]
    for run in runs:
        run(jax.random.PRNGKey(0)).block_until_ready()  # compile
    best = [0.0] * len(runs)
    for i in range(repeats):
        for j, run in enumerate(runs):
            start = time.perf_counter()
            live = int(run(jax.random.PRNGKey(i + 1)))
            best[j] = max(best[j], live / (time.perf_counter() - start))
    return best


def in_wind(scenario):
    """The scenario with the ``windy`` preset's wind."""
    windy = PRESETS["windy"]
    return with_overrides(scenario, wind_mps=windy.wind_mps, gust_mps=windy.gust_mps,
                          gust_time_constant_s=windy.gust_time_constant_s)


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
                      scan_steps: int = 200, gym_steps: int = 2000, progress=None,
                      wind: bool = False) -> dict:
    loaded = load_scenario(scenario)
    variants = [loaded.to_params()] + ([in_wind(loaded).to_params()] if wind else [])
    sweep, windy = {}, {}
    for b in batch_sizes:
        rates = batched_rates(variants, int(b), scan_steps)
        sweep[int(b)] = rates[0]
        line = f"batch {b}: {rates[0]:,.0f} steps/s"
        if wind:
            windy[int(b)] = rates[1]
            line += f"; in wind {rates[1]:,.0f} ({rates[1] / rates[0]:.2f} of still air)"
        if progress:
            progress(line)
    best = max(sweep, key=sweep.get)
    gym_rate = gym_steps_per_s(scenario, gym_steps)
    extra = {}
    if wind:
        extra["wind"] = {
            "batched_steps_per_s": windy[best],
            "ratio_to_still_air": windy[best] / sweep[best],
            "sweep": {str(k): v for k, v in windy.items()},
            "ratio_sweep": {str(k): windy[k] / sweep[k] for k in windy},
        }
    return extra | {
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
