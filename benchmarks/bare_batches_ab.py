"""Does the bare update's fixed batch flatter it? (docs/rl.md, "One core per unit")

    taskset -c 0 .venv/bin/python benchmarks/bare_batches_ab.py eahrl

`eahrl bench train` times each level's bare updates on fixed random batches that are constants
of the program (:func:`eahrl.rl.bench.bare_update_program`); XLA's CPU dots can take another
path for a constant operand. This times the same 1,000-update scans of the paper budget's unit
with the batches as constants, as arguments, and drawn afresh every update, and prints updates
per second for each level.
"""

from __future__ import annotations

import sys
import time

import jax
import numpy as np

from eahrl.experiments.protocol import get_budget
from eahrl.experiments.reproduce import make_unit_trainer
from eahrl.experiments.train_bench import update_levels
from eahrl.rl.bench import random_batch

N_UPDATES = 1000


def updates_per_s(parts, mode: str) -> float:
    states = tuple(jax.jit(sac.init)(jax.random.PRNGKey(i)) for i, (sac, _) in enumerate(parts))
    fixed = tuple(random_batch(sac, size, jax.random.fold_in(jax.random.PRNGKey(1), i))
                  for i, (sac, size) in enumerate(parts))

    def run(states, keys, given):
        def one(states, key):
            new = []
            for i, ((sac, size), state) in enumerate(zip(parts, states, strict=True)):
                batch = {"constant": fixed[i], "argument": given[i]}.get(mode) or \
                    random_batch(sac, size, jax.random.fold_in(key, 100 + i))
                new.append(sac.update(state, batch, jax.random.fold_in(key, i))[0])
            return tuple(new), None
        return jax.lax.scan(one, states, keys)[0]

    keys = jax.random.split(jax.random.PRNGKey(2), N_UPDATES)
    compiled = jax.jit(run).lower(states, keys, fixed).compile()
    jax.block_until_ready(compiled(states, keys, fixed))
    seconds = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(states, keys, fixed))
        seconds.append(time.perf_counter() - t0)
    return N_UPDATES / float(np.median(seconds))


def main() -> None:
    algo = sys.argv[1] if len(sys.argv) > 1 else "eahrl"
    for level in update_levels(make_unit_trainer(algo, get_budget("paper"))):
        rates = {m: updates_per_s(level.parts, m) for m in ("constant", "argument", "fresh")}
        print(f"{algo} {level.name}: " + ", ".join(f"{m} {r:.0f}/s" for m, r in rates.items()),
              flush=True)


if __name__ == "__main__":
    main()
