"""The HLC's critic loss on the taken candidate's row only, against all K rows (docs/rl.md,
"One core per unit"):

    taskset -c 0 .venv/bin/python benchmarks/hlc_taken_row_ab.py --rounds 3

The HLC's critics are one MLP applied to each candidate's row, so Q(s, k) of the taken
candidate k needs only row k. With ``taken_row`` (the setting ``hlc_critic_taken_row``),
`CandidateSAC._q_taken` passes only that row (the default since the ninth session); without
it the critic loss runs all K = 9 rows forward and backward and picks k.
On the paper budget's HLC (its batch, a random batch, one core) this prints both variants'
bare updates per second, taking turns, and how far one update of each lands from the same
state (the same loss in exact arithmetic; XLA's products round differently for 1 row than
for 9).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.experiments.protocol import get_budget
from eahrl.experiments.reproduce import make_unit_trainer
from eahrl.rl.bench import random_batch


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--updates", type=int, default=200, help="updates per timed scan")
    args = ap.parse_args(argv)

    trainer = make_unit_trainer("eahrl", get_budget("paper"))
    hlc = trainer.agents.hlc
    variants = {"all rows": replace(hlc, taken_row=False),
                "taken row": replace(hlc, taken_row=True)}
    taken = variants["taken row"]
    size = trainer.config.hlc.batch_size
    state = jax.jit(taken.init)(jax.random.PRNGKey(0))
    batch = random_batch(taken, size, jax.random.PRNGKey(1))
    keys = jax.random.split(jax.random.PRNGKey(2), args.updates)

    after = {name: jax.jit(sac.update)(state, batch, keys[0]) for name, sac in variants.items()}
    (s_all, i_all), (s_row, i_row) = after["all rows"], after["taken row"]
    diffs = jax.tree_util.tree_map(lambda a, b: jnp.max(jnp.abs(a - b)), s_all, s_row)
    largest = max(float(d) for d in jax.tree_util.tree_leaves(diffs))
    same = all(bool(jnp.array_equal(a, b)) for a, b in zip(
        jax.tree_util.tree_leaves(s_all), jax.tree_util.tree_leaves(s_row), strict=True))
    print(f"HLC batch {size}, {taken.n_actions} candidates; one update from the same state: "
          f"{'bit-identical' if same else f'largest parameter difference {largest:.2e}'}; "
          f"qf_loss {float(i_all['losses/qf_loss']):.6f} / {float(i_row['losses/qf_loss']):.6f}")

    def program(sac):
        def run(state):
            return jax.lax.scan(lambda s, k: (sac.update(s, batch, k)[0], None), state, keys)[0]
        compiled = jax.jit(run).lower(state).compile()
        jax.block_until_ready(compiled(state))
        return compiled

    compiled = {name: program(sac) for name, sac in variants.items()}
    rates = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, run in compiled.items():
            t0 = time.perf_counter()
            jax.block_until_ready(run(state))
            rates[name].append(args.updates / (time.perf_counter() - t0))
    for name, r in rates.items():
        print(f"{name}: median {np.median(r):.1f} updates/s "
              f"({', '.join(f'{x:.1f}' for x in r)})", flush=True)


if __name__ == "__main__":
    main()
