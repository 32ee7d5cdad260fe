"""``eahrl bench sac``: throughput and return of the SAC training loop on the JAX pendulum.

One run measures, side by side on the same machine and process:

- the training loop (rollout + one update per environment step, fused in jit): environment
  steps per second of wall time, with the first compilation included and excluded;
- one bare jitted SAC update of the same size (a scan of updates on one fixed batch): the
  ceiling the loop can approach, and the loop's share of it;
- the final return: mean return of deterministic episodes after training, per seed;
- the training curve: the mean return of the episodes finished in each chunk.

The bare update is timed between the loop's chunks, a block of 1000 updates after each chunk
of 1000 steps, and both rates are totals over the run (work done / time spent): on a shared
virtual machine the speed of a core drifts by 10-20 % within a minute, and interleaving lets
the loop and its ceiling see the same machine. The loop's share counts the updates it really
ran (none during the first ``learning_starts`` steps). The load average (1 min) is recorded at
the start and the end. The bare updates are :func:`eahrl.bench.updates.bare_update_program`'s,
which ``eahrl bench train`` (:mod:`eahrl.bench.train`) times every level of every algorithm with.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.bench.updates import bare_update_program
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelConfig, make_train
from eahrl.rl.programs import compile_seed_programs, seed_slice
from eahrl.rl.sac import SACConfig, update_flops
from eahrl.rl.toy_tasks import pendulum_task

ENVS = ("pendulum",)


def pendulum_sac_config(steps: int, **overrides) -> SACConfig:
    """The benchmark's SAC: the paper's Table 2, a replay buffer that holds the whole run."""
    return SACConfig(buffer_size=max(steps, 1000), **overrides)


GYM_EVAL_SEED = 10_000  # benchmarks/sac_peers.py scores the peers from the same resets


def gymnasium_pendulum_returns(sac, actor_params, episodes: int,
                               first_seed: int = GYM_EVAL_SEED) -> list[float]:
    """Returns of deterministic episodes on Gymnasium's own Pendulum-v1 (the peers' env).

    The initial state of a pendulum episode decides much of its return (a start hanging
    down costs a swing-up), so agents are compared from the same ``reset(seed=...)`` states.
    """
    import gymnasium as gym

    act = jax.jit(lambda p, o: sac.act(p, o, jax.random.PRNGKey(0), deterministic=True))
    env = gym.make("Pendulum-v1")
    max_torque = float(env.action_space.high[0])
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        done, total = False, 0.0
        while not done:
            action = np.asarray(act(actor_params, jnp.asarray(obs, jnp.float32)))
            obs, reward, terminated, truncated, _ = env.step(max_torque * action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return returns


def run_sac_benchmark(env: str = "pendulum", steps: int = 20_000, seeds: int = 1,
                      chunk_steps: int = 1000, sac: SACConfig | None = None,
                      progress: Callable[[int], None] | None = None, seed: int = 0,
                      gym_eval_episodes: int = 0) -> dict:
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r} (known: {', '.join(ENVS)})")
    if steps < chunk_steps:
        chunk_steps = steps
    if steps % chunk_steps:
        raise ValueError(f"--steps {steps} must be a multiple of the chunk ({chunk_steps})")
    sac = sac or pendulum_sac_config(steps)
    task = pendulum_task(eval_episodes=10)
    trainer = make_train(SingleLevelConfig(sac), task, LoopConfig(chunk_steps=chunk_steps))
    keys = jnp.stack([jax.random.PRNGKey(seed + s) for s in range(seeds)])

    load_start = os.getloadavg()[0]
    bare_updates = chunk_steps * sac.updates_per_step or 1  # one block per chunk
    bare_block = bare_update_program([(trainer.sac, sac.batch_size)], bare_updates)
    bare_s = []  # seconds of each bare block, one after every chunk
    t_start = time.perf_counter()
    init, compiled = compile_seed_programs(trainer, keys)  # the programs `eahrl train` runs
    state = jax.block_until_ready(init(keys))
    t_compiled = time.perf_counter()
    curve = []  # (steps, mean return of the episodes of all seeds that ended in the chunk)
    chunk_s, chunk_updates = [], []  # wall seconds and updates (per seed) of each chunk
    for i in range(steps // chunk_steps):
        t0 = time.perf_counter()
        state = jax.block_until_ready(compiled(state))
        chunk_s.append(time.perf_counter() - t0)
        c = jax.device_get(state.chunk)
        chunk_updates.append(int(np.sum(c.updates)) / seeds)
        episodes = int(np.sum(c.episodes))
        if episodes:  # a chunk shorter than an episode may end none: no point, not a 0
            curve.append([(i + 1) * chunk_steps, float(np.sum(c.return_sum)) / episodes])
        bare_s.append(bare_block())
        if progress:
            progress(chunk_steps)
    train_s = float(np.sum(chunk_s))
    t_end = t_compiled + train_s  # the loop's own time: the bare blocks between are not in it

    actors = state.agent.actor_params
    final, final_gym = [], []
    for i in range(seeds):
        actor = seed_slice(actors, i)
        final.append(task.evaluate(trainer.sac, actor)["mean_return"])
        if gym_eval_episodes:
            final_gym.append(float(np.mean(gymnasium_pendulum_returns(
                trainer.sac, actor, gym_eval_episodes))))
    total_steps = steps * seeds
    loop_rate = total_steps / train_s
    bare = bare_updates * len(bare_s) / float(np.sum(bare_s))
    loop_updates_rate = sum(chunk_updates) / train_s  # per seed, as the bare update is one seed's
    pair_shares = [(u / c) / (bare_updates / b)
                   for u, c, b in zip(chunk_updates, chunk_s, bare_s, strict=True)]
    return {
        "env": env, "steps": steps, "seeds": seeds, "chunk_steps": chunk_steps,
        "steps_per_s": total_steps / (t_end - t_start),
        "steps_per_s_excluding_compile": loop_rate,
        "compile_s": t_compiled - t_start,
        "train_s": train_s,
        "bare_updates_per_s": bare,
        "bare_updates_per_s_min_max": [bare_updates / max(bare_s), bare_updates / min(bare_s)],
        "loop_updates_per_s": loop_updates_rate,
        "loop_vs_bare_update": loop_updates_rate / bare,
        "loop_vs_bare_update_median_pair": float(np.median(pair_shares)),
        "update_flops": update_flops(trainer.sac.obs_dim, trainer.sac.action_dim, sac.hidden,
                                     sac.batch_size),
        "final_return": float(np.mean(final)),
        "final_return_per_seed": [float(r) for r in final],
        "seed": seed,
        "gym_eval": ({"episodes": gym_eval_episodes, "first_seed": GYM_EVAL_SEED,
                      "mean_return": float(np.mean(final_gym)), "per_seed": final_gym}
                     if gym_eval_episodes else None),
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
