"""The HLC's next decisions behind their ``cond`` (as trained) against computed at every step
(the session note of issue 15, eighth session):

    taskset -c 0 .venv/bin/python benchmarks/decisions_cond_ab.py

Both trainers are the paper budget's eahrl unit; "always" replaces
``_next_decisions`` by the same decisions without the ``cond`` on "some lane's option ended".
One process, chunks taken in turn after two warm-up chunks each; prints each one's median
seconds per chunk and a hash of its final state (equal hashes: the same bits).
"""

from __future__ import annotations

import hashlib
import time

import jax
import numpy as np

from eahrl.experiments.protocol import get_budget
from eahrl.experiments.reproduce import make_unit_trainer
from eahrl.rl.programs import compile_seed_programs

BASE = make_unit_trainer("eahrl", get_budget("paper"))


class Always(type(BASE)):
    def _next_decisions(self, keys, envs, ended, parts, explore):
        return jax.vmap(lambda k, e: self._decide(k, e, *parts, explore=explore))(keys, envs)


def main() -> None:
    runs = {}
    for name, cls in (("cond", type(BASE)), ("always", Always)):
        trainer = cls(**{f: getattr(BASE, f) for f in BASE.__dataclass_fields__})
        keys = jax.random.PRNGKey(0)[None]
        init, chunk = compile_seed_programs(trainer, keys)
        runs[name] = [chunk, jax.block_until_ready(chunk(chunk(init(keys)))), []]
    for _ in range(4):
        for run in runs.values():
            t0 = time.perf_counter()
            run[1] = jax.block_until_ready(run[0](run[1]))
            run[2].append(time.perf_counter() - t0)
    for name, (_, state, seconds) in runs.items():
        digest = hashlib.sha256()
        for leaf in jax.tree_util.tree_leaves(state):
            digest.update(np.asarray(leaf).tobytes())
        print(f"{name}: median {np.median(seconds):.2f} s per chunk "
              f"({', '.join(f'{s:.2f}' for s in seconds)}), state {digest.hexdigest()[:12]}")


if __name__ == "__main__":
    main()
