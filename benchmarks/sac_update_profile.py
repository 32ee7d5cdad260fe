"""Where one SAC update's time goes, in CPU time (robust to other jobs' load, unlike wall time).

    XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \\
        .venv/bin/python benchmarks/sac_update_profile.py

Compiles, in one process, (1) the bare update (paper sizes: batch 64, 256x256, Pendulum's
3 -> 1), (2) the full training loop (env step, replay write, sample, update) per step,
(3) 16 chained 64x256x256 matmuls (the forward/input-gradient matmuls an update holds) and
(4) the weight-gradient matmul x^T dy of two critics (contraction over the batch of 64), then
times them round-robin, best of many rounds, by process CPU time. On a machine shared with
other jobs wall time mostly measures the others; CPU time measures the program.
"""

from __future__ import annotations

import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.experiments.train import TrainConfig, make_train
from eahrl.rl.algos.sac_flat import pendulum_task
from eahrl.rl.buffer import buffer_sample
from eahrl.rl.sac import SACConfig

N = 200  # units per timed call
MATMUL_FLOP = 2 * 64 * 256 * 256


def _scan(body, carry):
    return lambda c: jax.lax.scan(lambda c, _: (body(c), None), c, None, length=N)[0]


def main(rounds: int = 15) -> None:
    trainer = make_train(TrainConfig(sac=SACConfig(buffer_size=20_000, learning_starts=0),
                                     chunk_steps=N), pendulum_task())
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    state = jax.jit(trainer.run_chunk)(state)  # a filled buffer to sample from
    batch = buffer_sample(state.buffer, jax.random.PRNGKey(1), 64)
    keys = jax.random.split(jax.random.PRNGKey(2), N)

    def bare(agent, keys):
        return jax.lax.scan(lambda a, k: (trainer.sac.update(a, batch, k)[0], None),
                            agent, keys)[0]

    x = jax.random.normal(jax.random.PRNGKey(3), (2, 64, 256))
    w = jax.random.normal(jax.random.PRNGKey(4), (256, 256)) * 0.06

    def dots(h):  # 16 dependent forward matmuls
        for _ in range(16):
            h = jnp.tanh(h @ w)
        return h

    def wgrad(c):  # two critics' dW = x^T dy, as the critic step computes them
        g = jnp.einsum("cbi,cbj->cij", x + c, x)
        return c + 1e-6 * g[0, 0, 0]

    progs = {
        "bare update": (jax.jit(bare).lower(state.agent, keys).compile(), (state.agent, keys)),
        "training loop step": (jax.jit(trainer.run_chunk).lower(state).compile(), (state,)),
        "16 fwd matmuls 64x256x256": (jax.jit(_scan(dots, x[0])).lower(x[0]).compile(),
                                      (x[0],)),
        "2 weight-grad matmuls": (jax.jit(_scan(wgrad, 0.0)).lower(0.0).compile(), (0.0,)),
    }
    best = dict.fromkeys(progs, np.inf)
    for f, args in progs.values():
        jax.block_until_ready(f(*args))
    load = os.getloadavg()[0]
    for _ in range(rounds):
        for name, (f, args) in progs.items():
            c0 = time.process_time()
            jax.block_until_ready(f(*args))
            best[name] = min(best[name], (time.process_time() - c0) / N)
    flops = {"16 fwd matmuls 64x256x256": 16 * MATMUL_FLOP, "2 weight-grad matmuls":
             2 * MATMUL_FLOP}
    print(f"CPU time per unit, best of {rounds} rounds (load {load:.1f} -> "
          f"{os.getloadavg()[0]:.1f}, {jax.devices()[0].platform})")
    for name, t in best.items():
        extra = f"  {flops[name] / t / 1e9:5.1f} GFLOP/s" if name in flops else ""
        print(f"  {name:28s} {1e3 * t:6.3f} ms  ({1 / t:5.0f}/s){extra}")
    print(f"  loop / bare update: {best['bare update'] / best['training loop step']:.0%}")


if __name__ == "__main__":
    main()
