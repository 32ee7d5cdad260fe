"""One algorithm's training chunk with its fast blocks and without, in one process, taking turns
(docs/rl.md, "Fast blocks"):

    .venv/bin/python benchmarks/fast_blocks_ab.py eahrl --reps 5

Both trainers are built as `eahrl bench train` builds them (`train`, 4 lanes, 1,000-step
chunks, one seed); "gated" is the same trainer with ``fast_block_steps = 0``, every step one
at a time behind its ``cond`` gates, as every loop ran before issue 15's fast blocks. Prints the
median seconds per chunk of each and whether their states are equal bit for bit.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from eahrl.agents.registry import get_algorithm
from eahrl.rl.driver import LoopConfig
from eahrl.rl.programs import compile_seed_programs


def gated(trainer):
    """The same trainer with its fast blocks off."""
    cls = type("Gated" + type(trainer).__name__, (type(trainer),), {"fast_block_steps": 0})
    return cls(**{name: getattr(trainer, name) for name in trainer.__dataclass_fields__})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("algo")
    parser.add_argument("--reps", type=int, default=5, help="timed chunks of each")
    args = parser.parse_args()
    algorithm = get_algorithm(args.algo)
    config = algorithm.build_config(None, [])
    fast = algorithm.make_trainer(config, "train", LoopConfig(n_envs=4, chunk_steps=1000))
    keys = jax.random.PRNGKey(0)[None]
    runs = {}
    for name, trainer in (("gated", gated(fast)), ("fast blocks", fast)):
        init, chunk = compile_seed_programs(trainer, keys)
        runs[name] = [chunk, jax.block_until_ready(chunk(init(keys))), []]  # one warm-up chunk
    for _ in range(args.reps):
        for run in runs.values():
            t0 = time.perf_counter()
            run[1] = jax.block_until_ready(run[0](run[1]))
            run[2].append(time.perf_counter() - t0)
    for name, (_, _, seconds) in runs.items():
        print(f"{args.algo} {name}: median {np.median(seconds):.3f} s per chunk "
              f"({', '.join(f'{s:.2f}' for s in seconds)})")
    same = all(np.array_equal(a, b) for a, b in zip(
        jax.tree_util.tree_leaves(runs["gated"][1]),
        jax.tree_util.tree_leaves(runs["fast blocks"][1]), strict=True))
    print(f"states after {args.reps + 1} chunks equal bit for bit: {same}")


if __name__ == "__main__":
    main()
