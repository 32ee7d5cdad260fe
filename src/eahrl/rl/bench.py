"""``eahrl bench sac``: throughput and return of the SAC training loop on the JAX pendulum.

One run measures, side by side on the same machine and process:

- the training loop (rollout + one update per environment step, fused in jit): environment
  steps per second of wall time, with the first compilation included and excluded;
- one bare jitted SAC update of the same size (a scan of updates on one fixed batch): the
  ceiling the loop can approach, and the loop's share of it;
- the final return: mean return of deterministic episodes after training, per seed;
- the training curve: the mean return of the episodes finished in each chunk.

The bare update is timed once before and once after the loop and the loop's share is taken
against their mean: on a machine shared with other jobs the load moves during a run, and
bracketing the loop keeps one timing from seeing a lighter or heavier machine than the other.
The load average (1 min) is recorded at the start and the end for the same reason.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.experiments.train import TrainConfig, make_train
from eahrl.rl.algos.sac_flat import pendulum_task
from eahrl.rl.sac import Batch, SACConfig, update_flops

ENVS = ("pendulum",)


def bare_update_program(trainer, n_updates: int = 1000) -> Callable[[], float]:
    """A timer of the jitted update alone: each call returns updates per second, compiled once.

    The program is a scan of ``n_updates`` updates on one fixed batch of the loop's size, so
    it holds only what any SAC must compute: no environment, buffer or policy step.
    """
    sac, cfg = trainer.sac, trainer.config.sac
    state = jax.jit(sac.init)(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    batch = Batch(obs=jax.random.normal(k[0], (cfg.batch_size, sac.obs_dim)),
                  action=jax.random.uniform(k[1], (cfg.batch_size, sac.action_dim),
                                            minval=-1, maxval=1),
                  reward=jax.random.normal(k[2], (cfg.batch_size,)),
                  next_obs=jax.random.normal(k[3], (cfg.batch_size, sac.obs_dim)),
                  terminated=jnp.zeros(cfg.batch_size))

    def run(state, keys):
        def one(s, key):
            s, info = sac.update(s, batch, key)
            return s, info["losses/qf_loss"]

        return jax.lax.scan(one, state, keys)

    keys = jax.random.split(jax.random.PRNGKey(2), n_updates)
    compiled = jax.jit(run).lower(state, keys).compile()
    jax.block_until_ready(compiled(state, keys))

    def rate(repeats: int = 3) -> float:
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(state, keys))
            best = min(best, time.perf_counter() - t0)
        return n_updates / best

    return rate


def bare_update_rate(trainer, n_updates: int = 1000, repeats: int = 3) -> float:
    """Updates per second of the jitted update alone (compilation excluded), best of repeats."""
    return bare_update_program(trainer, n_updates)(repeats)


def run_sac_benchmark(env: str = "pendulum", steps: int = 20_000, seeds: int = 1,
                      chunk_steps: int = 1000, sac: SACConfig | None = None,
                      progress: Callable[[int], None] | None = None) -> dict:
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r} (known: {', '.join(ENVS)})")
    if steps < chunk_steps:
        chunk_steps = steps
    if steps % chunk_steps:
        raise ValueError(f"--steps {steps} must be a multiple of the chunk ({chunk_steps})")
    sac = sac or SACConfig(buffer_size=max(steps, 1000))
    task = pendulum_task(eval_episodes=10)
    trainer = make_train(TrainConfig(sac=sac, chunk_steps=chunk_steps), task)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(seeds)])

    load_start = os.getloadavg()[0]
    bare_rate = bare_update_program(trainer)
    bare_before = bare_rate()
    t_start = time.perf_counter()
    if seeds == 1:
        init = jax.jit(lambda k: trainer.init(k[0]))
        chunk = trainer.run_chunk
    else:
        init = jax.jit(jax.vmap(trainer.init))
        chunk = jax.vmap(trainer.run_chunk)
    state = jax.block_until_ready(init(keys))
    compiled = jax.jit(chunk, donate_argnums=0).lower(state).compile()
    t_compiled = time.perf_counter()
    curve = []  # (steps, mean return of the episodes of all seeds that ended in the chunk)
    for i in range(steps // chunk_steps):
        state = compiled(state)
        c = jax.device_get(state.chunk)
        episodes = int(np.sum(c.episodes))
        if episodes:  # a chunk shorter than an episode may end none: no point, not a 0
            curve.append([(i + 1) * chunk_steps, float(np.sum(c.return_sum)) / episodes])
        if progress:
            progress(chunk_steps)
    jax.block_until_ready(state)
    t_end = time.perf_counter()

    actors = state.agent.actor_params
    final = []
    for i in range(seeds):
        actor = actors if seeds == 1 else jax.tree_util.tree_map(lambda x, i=i: x[i], actors)
        final.append(task.evaluate(trainer.sac, actor)["mean_return"])
    bare_after = bare_rate()
    bare = 0.5 * (bare_before + bare_after)
    total_steps = steps * seeds
    loop_rate = total_steps / (t_end - t_compiled)
    updates_per_step = sac.updates_per_step
    return {
        "env": env, "steps": steps, "seeds": seeds, "chunk_steps": chunk_steps,
        "steps_per_s": total_steps / (t_end - t_start),
        "steps_per_s_excluding_compile": loop_rate,
        "compile_s": t_compiled - t_start,
        "train_s": t_end - t_compiled,
        "bare_updates_per_s": bare,
        "bare_updates_per_s_before_after": [bare_before, bare_after],
        "loop_vs_bare_update": loop_rate * updates_per_step / (bare * seeds),
        "update_flops": update_flops(trainer.sac.obs_dim, trainer.sac.action_dim, sac.hidden,
                                     sac.batch_size),
        "final_return": float(np.mean(final)),
        "final_return_per_seed": [float(r) for r in final],
        "last_training_return": curve[-1][1] if curve else None,
        "training_curve": curve,
        "hyperparameters": {"hidden": list(sac.hidden), "batch_size": sac.batch_size,
                            "learning_rate": sac.learning_rate, "gamma": sac.gamma,
                            "tau": sac.tau, "target_update_interval": sac.target_update_interval,
                            "l2": sac.l2, "init_alpha": sac.init_alpha,
                            "learning_starts": sac.learning_starts,
                            "updates_per_step": sac.updates_per_step},
        "device": str(jax.devices()[0].platform),
        "load_average_start_end": [load_start, os.getloadavg()[0]],
    }
