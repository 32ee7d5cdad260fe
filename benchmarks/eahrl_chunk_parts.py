"""Where an eahrl training chunk of the paper budget goes, by taking parts out (docs/rl.md,
"One core per unit"):

    taskset -c 0 .venv/bin/python benchmarks/eahrl_chunk_parts.py full no_updates &
    taskset -c 1 .venv/bin/python benchmarks/eahrl_chunk_parts.py no_llc_update no_decisions

The trainer is the paper budget's unit (`make_unit_trainer("eahrl", paper)`: 4 lanes,
1,000-step chunks, 1,000,000-transition buffer). Variants, each a subclass that replaces
methods by no-ops (so the chunks that follow are no longer training; only their seconds mean
anything): ``full``; ``no_llc_update`` (the LLC's sample and update); ``no_updates`` (those and
the HLC's); ``no_decisions`` (no updates, and the HLC's next decisions replaced by zeros).
Each compiles, runs two chunks past the warm-up and prints the median of three timed chunks.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.experiments.protocol import get_budget
from eahrl.experiments.reproduce import make_unit_trainer
from eahrl.rl.programs import compile_seed_programs

BASE = make_unit_trainer("eahrl", get_budget("paper"))
ZERO = jnp.float32(0.0)


class NoLLCUpdate(type(BASE)):
    def _llc_update(self, agent, buffer, key):
        return agent, {"losses/qf_loss": ZERO, "losses/actor_loss": ZERO, "losses/alpha": ZERO}


class NoUpdates(NoLLCUpdate):
    def _periodic_update(self, rs, key, due):
        return rs


class NoDecisions(NoUpdates):
    def _next_decisions(self, keys, envs, ended, parts, explore):
        def decide_all(_):
            return jax.vmap(lambda k, e: self._decide(k, e, *parts, explore=explore))(keys,
                                                                                      envs)
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                      jax.eval_shape(decide_all, None))


VARIANTS = {"full": type(BASE), "no_llc_update": NoLLCUpdate, "no_updates": NoUpdates,
            "no_decisions": NoDecisions}


def main() -> None:
    for name in sys.argv[1:] or list(VARIANTS):
        trainer = VARIANTS[name](**{f: getattr(BASE, f) for f in BASE.__dataclass_fields__})
        keys = jax.random.PRNGKey(0)[None]
        init, chunk = compile_seed_programs(trainer, keys)
        state = jax.block_until_ready(chunk(chunk(init(keys))))  # past the 1,000-step warm-up
        seconds = []
        for _ in range(3):
            t0 = time.perf_counter()
            state = jax.block_until_ready(chunk(state))
            seconds.append(time.perf_counter() - t0)
        print(f"{name}: median {np.median(seconds):.2f} s per chunk "
              f"({', '.join(f'{s:.2f}' for s in seconds)})", flush=True)


if __name__ == "__main__":
    main()
