"""Two training processes on a 2-core machine: sharing both cores, or pinned one core each
(docs/rl.md, "One core per unit"):

    .venv/bin/python benchmarks/cpu_threads_ab.py eahrl --reps 6

Four rounds, each in fresh processes: one process on all cores, one on one core, two at once
on all cores (as `eahrl reproduce --jobs 2` ran before issue 15's pinning), two at once on a
core each (as it runs now). Every process builds the trainer as `eahrl bench train` does
(`train`, 4 lanes, 1,000-step chunks, one seed), runs one warm-up chunk and ``--reps`` timed
ones, and prints its median seconds per chunk and a hash of its final state: equal hashes,
equal bits.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import time


def child(algo: str, reps: int) -> None:
    import jax
    import numpy as np

    from eahrl.agents.registry import get_algorithm
    from eahrl.rl.driver import LoopConfig
    from eahrl.rl.programs import compile_seed_programs

    algorithm = get_algorithm(algo)
    trainer = algorithm.make_trainer(algorithm.build_config(None, []), "train",
                                     LoopConfig(n_envs=4, chunk_steps=1000))
    keys = jax.random.PRNGKey(0)[None]
    init, chunk = compile_seed_programs(trainer, keys)
    state = jax.block_until_ready(chunk(init(keys)))
    seconds = []
    for _ in range(reps):
        t0 = time.perf_counter()
        state = jax.block_until_ready(chunk(state))
        seconds.append(time.perf_counter() - t0)
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(state):
        digest.update(np.asarray(leaf).tobytes())
    print(f"cores {sorted(os.sched_getaffinity(0))}: median {np.median(seconds):.2f} s per "
          f"chunk ({', '.join(f'{s:.2f}' for s in seconds)}), state {digest.hexdigest()[:16]}",
          flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("algo")
    parser.add_argument("--reps", type=int, default=6, help="timed chunks per process")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args.algo, args.reps)
    cores = sorted(os.sched_getaffinity(0))
    me = [sys.executable, __file__, args.algo, "--reps", str(args.reps), "--child"]
    rounds = {"one process, all cores": [None], "one process, one core": [cores[:1]],
              "two at once, all cores each": [None, None],
              "two at once, one core each": [cores[:1], cores[1:2] or cores[:1]]}
    print(f"{args.algo}; load average {os.getloadavg()[0]:.2f}; {len(cores)} cores")
    for name, pins in rounds.items():
        procs = [subprocess.Popen(me, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                  text=True, env=dict(os.environ, EAHRL_COMPILE_CACHE="0"),
                                  preexec_fn=None if pin is None else
                                  (lambda pin=pin: os.sched_setaffinity(0, pin)))
                 for pin in pins]
        for proc in procs:
            out, _ = proc.communicate()
            print(f"{name}: {out.strip()}")


if __name__ == "__main__":
    main()
