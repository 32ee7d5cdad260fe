"""Compile and chunk seconds of the seed programs, with groups of the loops' branches turned
back into plain ``lax.cond``s: where the vmapped path's time goes.

    python benchmarks/seed_programs_profile.py ALGO SEEDS [--buffer-size 100000]
        [--chunks 2] [--chunk-steps 200] [--plain fence,loop,reset]

One process, one core (``--cpu-threads 1``'s pinning), the persistent compile cache off. It
builds ``ALGO``'s trainer on ``train`` with 4 lanes, traces and lowers the chunk program of
``SEEDS`` seeds (vmapped when more than one, :func:`eahrl.rl.programs.seed_programs`),
compiles it, then compiles and runs the init, and times ``--chunks`` chunks. ``--plain``
gives groups of branches the plain ``lax.cond`` (a select under ``vmap``) instead of
:func:`eahrl.rl.seed_axis.seed_cond`: ``fence`` the replay buffer's read fence, ``loop`` the
update gates and the chunk's ``while_loop`` predicates, ``reset`` the lane resets and
eahrl's next decisions; all three is the vmapped program as it was before them. Prints one
JSON line: the seconds of each phase, the state's megabytes and the peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

GROUPS = {
    "fence": (("eahrl.rl.buffer", "seed_cond"),),
    "loop": (("eahrl.rl.loop", "seed_cond"), ("eahrl.rl.loop", "all_seeds")),
    "reset": (("eahrl.rl.task", "seed_cond"), ("eahrl.agents.two_level", "seed_cond"),
              ("eahrl.agents.eahrl.trainer", "seed_cond")),
}


def plain(groups: list[str]) -> None:
    """The branches of ``groups`` as plain ``lax.cond``s, all seeds' predicate left batched."""
    import importlib

    import jax

    replacements = {"seed_cond": lambda pred, t, f, *ops: jax.lax.cond(pred, t, f, *ops),
                    "all_seeds": lambda pred: pred}
    for group in groups:
        for module, name in GROUPS[group]:
            setattr(importlib.import_module(module), name, replacements[name])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("algo")
    parser.add_argument("seeds", type=int)
    parser.add_argument("--buffer-size", type=int, default=100_000)
    parser.add_argument("--chunks", type=int, default=2)
    parser.add_argument("--chunk-steps", type=int, default=200)
    parser.add_argument("--plain", default="", help="comma-separated: fence, loop, reset")
    a = parser.parse_args()
    groups = [g for g in a.plain.split(",") if g]
    unknown = sorted(set(groups) - set(GROUPS))
    if unknown:
        parser.error(f"--plain: unknown {', '.join(unknown)} (known: {', '.join(GROUPS)})")

    os.environ["EAHRL_COMPILE_CACHE"] = "0"
    from eahrl.rl.cpu_threads import apply_cpu_threads

    apply_cpu_threads(1)  # before JAX starts
    import jax
    import jax.numpy as jnp

    from eahrl.agents.registry import get_algorithm
    from eahrl.rl.driver import LoopConfig
    from eahrl.rl.programs import seed_programs

    plain(groups)
    algorithm = get_algorithm(a.algo)
    config = algorithm.build_config({"buffer_size": a.buffer_size}, [])
    trainer = algorithm.make_trainer(config, "train", LoopConfig(n_envs=4,
                                                                 chunk_steps=a.chunk_steps))
    keys = jnp.stack([jax.random.PRNGKey(s) for s in range(a.seeds)])
    init, chunk = seed_programs(trainer, a.seeds)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    lowered = chunk.lower(jax.eval_shape(init, keys))
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    state = jax.block_until_ready(init.lower(keys).compile()(keys))
    t3 = time.perf_counter()
    chunk_s = []
    for _ in range(a.chunks):
        start = time.perf_counter()
        state = jax.block_until_ready(compiled(state))
        chunk_s.append(time.perf_counter() - start)
    print(json.dumps({
        "algo": a.algo, "seeds": a.seeds, "buffer_size": a.buffer_size, "plain": groups,
        "chunk_steps": a.chunk_steps, "trace_lower_s": t1 - t0, "chunk_compile_s": t2 - t1,
        "init_compile_and_run_s": t3 - t2, "chunk_s": chunk_s,
        "state_mb": sum(x.nbytes for x in jax.tree_util.tree_leaves(state)) / 1e6,
        "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "load_start_end": [load, os.getloadavg()[0]]}))


if __name__ == "__main__":
    main()
