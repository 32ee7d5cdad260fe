"""Does hac's fast-block path leave its gated path once the high level's replay ring wraps?
(docs/rl.md, "Fast blocks": at the paper's scale, hac seed 0 with fast blocks matched the
gated run for 182 chunks, about where the first of the high ring's lanes fills.)

    taskset -c 0 .venv/bin/python benchmarks/hac_wrap_probe.py fast  --chunks 12 > /tmp/f.txt &
    taskset -c 1 .venv/bin/python benchmarks/hac_wrap_probe.py gated --chunks 12 > /tmp/g.txt
    diff /tmp/f.txt /tmp/g.txt

The trainer is the paper budget's hac unit (one core, 4 lanes, 1,000-step chunks) with a
small high ring (``--high-buffer-size``, windows over all lanes), so that it wraps within a
few chunks. After each chunk it prints the ring's heads and one hash per state leaf; the two
paths' lines are the same as long as their states are the same bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
from dataclasses import replace

import jax
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("path", choices=("fast", "gated"))
    ap.add_argument("--chunks", type=int, default=12)
    ap.add_argument("--high-buffer-size", type=int, default=2000)
    args = ap.parse_args()
    from eahrl.rl.cpu_threads import limit_cpu_threads
    limit_cpu_threads(1)
    from eahrl.experiments.protocol import get_budget
    from eahrl.experiments.reproduce import make_unit_trainer
    from eahrl.rl.programs import compile_seed_programs

    trainer = make_unit_trainer("hac", get_budget("paper"))
    trainer = replace(trainer, config=replace(trainer.config,
                                              high_buffer_size=args.high_buffer_size))
    if args.path == "gated":
        from fast_blocks_ab import gated  # beside this script (benchmarks/)

        trainer = gated(trainer)
    keys = jax.random.PRNGKey(0)[None]
    init, chunk = compile_seed_programs(trainer, keys)
    state = init(keys)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(state)]
    for i in range(args.chunks):
        state = jax.block_until_ready(chunk(state))
        leaves = jax.device_get(jax.tree_util.tree_leaves(state))
        digest = [hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest()[:10]
                  for x in leaves]
        for path, d in zip(paths, digest, strict=True):
            print(f"chunk {i + 1} {path} {d}")
        heads = jax.device_get(state.high_buffer.head).tolist()
        windows = int(np.sum(jax.device_get(state.chunk.windows)))
        print(f"chunk {i + 1} all {hashlib.sha1(''.join(digest).encode()).hexdigest()[:12]} "
              f"high ring heads {heads} (lanes of {trainer.config.high_buffer_size // 4}), "
              f"windows in chunk {windows}", flush=True)


if __name__ == "__main__":
    main()
