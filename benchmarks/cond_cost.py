"""What a ``lax.cond`` around a SAC update costs on the CPU, taken or not (docs/rl.md, "Fast
blocks"):

    .venv/bin/python benchmarks/cond_cost.py --rounds 2

On eahrl's own networks and fixed random batches, in one process, taking turns:

- "plain": 1,000 LLC updates in a scan; "cond": the same behind a ``cond`` that is always
  true (its operands, the parameters and Adam state, are copied in and out);
- "cond every step": 1,000 LLC updates and an HLC update behind a ``cond`` every step, taken
  every 8th (how the loops gated it); "nested": 125 blocks of 8 LLC updates, then the HLC's.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from eahrl.agents.registry import get_algorithm
from eahrl.rl.bench import random_batch
from eahrl.rl.driver import LoopConfig


def programs(llc, hlc, b_llc, b_hlc):
    def upd(sac, state, batch, key):
        return sac.update(state, batch, key)[0]

    def plain(states, keys):
        a, h = states
        return jax.lax.scan(lambda a, k: (upd(llc, a, b_llc, k), None), a, keys)[0], h

    def cond(states, keys):
        a, h = states

        def one(carry, k):
            a, n = carry
            a = jax.lax.cond(n >= 0, lambda a: upd(llc, a, b_llc, k), lambda a: a, a)
            return (a, n + 1), None

        return jax.lax.scan(one, (a, jnp.int32(0)), keys)[0][0], h

    def every_step(states, keys):
        def one(carry, k):
            a, h, n = carry
            a = upd(llc, a, b_llc, k)
            h = jax.lax.cond(n % 8 == 0, lambda h: upd(hlc, h, b_hlc, k), lambda h: h, h)
            return (a, h, n + 1), None

        return jax.lax.scan(one, (*states, jnp.int32(0)), keys)[0][:2]

    def nested(states, keys):
        def block(carry, ks):
            a, h = carry
            a = jax.lax.scan(lambda a, k: (upd(llc, a, b_llc, k), None), a, ks)[0]
            return (a, upd(hlc, h, b_hlc, ks[0])), None

        return jax.lax.scan(block, states, keys.reshape(125, 8, -1))[0]

    return {"plain": plain, "cond": cond, "cond every step": every_step, "nested": nested}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    algorithm = get_algorithm("eahrl")
    trainer = algorithm.make_trainer(algorithm.build_config(None, []), "train", LoopConfig())
    llc, hlc = trainer.agents.llc, trainer.agents.hlc
    start = (jax.jit(llc.init)(jax.random.PRNGKey(0)), jax.jit(hlc.init)(jax.random.PRNGKey(1)))
    b_llc = random_batch(llc, 64, jax.random.PRNGKey(2))
    b_hlc = random_batch(hlc, 64, jax.random.PRNGKey(3))
    keys = jax.random.split(jax.random.PRNGKey(4), 1000)
    runs = {name: [jax.jit(f, donate_argnums=0), None, []]
            for name, f in programs(llc, hlc, b_llc, b_hlc).items()}
    for run in runs.values():  # compile and warm up
        run[1] = jax.block_until_ready(run[0](jax.tree_util.tree_map(jnp.copy, start), keys))
    for _ in range(args.rounds):
        for run in runs.values():
            t0 = time.perf_counter()
            run[1] = jax.block_until_ready(run[0](run[1], keys))
            run[2].append(time.perf_counter() - t0)
    for name, (_, _, seconds) in runs.items():
        print(f"{name:>16}: {', '.join(f'{s:.3f}' for s in seconds)} s")


if __name__ == "__main__":
    main()
