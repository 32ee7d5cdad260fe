"""Do a hierarchy's bare updates cost more run interleaved, as its loop runs them, than in
separate blocks of one level each (what `eahrl bench train` times as its ceiling)?

    taskset -c 0 .venv/bin/python benchmarks/interleaved_bare_ab.py eahrl --rounds 5

Builds the paper budget's unit of the algorithm (the `train` scenario, 4 lanes, 1,000-step
chunks; one core with --cpu-threads 1 by default), then times, in alternating rounds, the updates of
one chunk of 1,000 vector steps two ways: each level in its own block
(:func:`eahrl.rl.bench.bare_update_program`, summed) and all levels in one program, in the
loop's ratio (:func:`eahrl.rl.bench.bare_mix_program`: eahrl 8 LLC updates, then one HLC
update, 125 times). Prints each round's seconds and the medians.
"""

from __future__ import annotations

import argparse
import statistics
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("algo", choices=("hac", "eahrl", "sac", "sac_her"))
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cpu-threads", type=int, default=1)
    args = ap.parse_args(argv)
    from eahrl.rl.cpu_threads import limit_cpu_threads
    limit_cpu_threads(args.cpu_threads)
    from eahrl.agents.registry import get_algorithm
    from eahrl.experiments.protocol import get_budget
    from eahrl.experiments.reproduce import make_unit_trainer
    from eahrl.experiments.train_bench import chunk_updates, mix_groups, update_levels
    from eahrl.rl.bench import bare_mix_program, bare_update_program

    trainer = make_unit_trainer(args.algo, get_budget("paper"))
    levels = update_levels(trainer)
    per_step = get_algorithm(args.algo).updates_per_vector_step(trainer.config)
    steps = trainer.chunk_steps
    block = chunk_updates(levels, per_step, steps)
    separate = [bare_update_program(lv.parts, block[lv.name]) for lv in levels]
    groups, n_blocks = mix_groups(levels, per_step, steps)
    mixed = bare_mix_program(groups, n_blocks)
    print(f"{args.algo}: separate blocks {block}; mixed {n_blocks} x "
          f"{[(len(p), r) for p, r in groups]}", flush=True)
    sep_s, mix_s = [], []
    for r in range(args.rounds):
        sep_s.append(sum(t() for t in separate))
        mix_s.append(mixed())
        print(f"round {r + 1}: separate {sep_s[-1]:.3f} s, mixed {mix_s[-1]:.3f} s, "
              f"ratio {sep_s[-1] / mix_s[-1]:.3f}", flush=True)
    a, b = statistics.median(sep_s), statistics.median(mix_s)
    print(f"median: separate {a:.3f} s, mixed {b:.3f} s, separate/mixed {a / b:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
