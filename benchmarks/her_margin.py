"""What HER buys on the sparse point-goal task, step by step, over seeds (docs/rl.md, "Does it
learn?"):

    .venv/bin/python benchmarks/her_margin.py --seeds 0 1 2 --steps 20000 --every 2000

The slow test `test_her_clearly_beats_no_her_on_sparse_goal_reaching` trains SAC with and
without HER (`future`, 4) with the test's settings and compares one evaluation at the end.
This prints the evaluation (100 deterministic episodes, the test's) every ``--every`` steps
of the same runs, for each seed, so the test's budget and margin can be read off a curve
instead of one point. One JSON line per (variant, seed, step), then a table of the means.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from eahrl.rl.buffer import HERConfig
from eahrl.rl.driver import LoopConfig
from eahrl.rl.loop import SingleLevelConfig, make_train
from eahrl.rl.sac import SACConfig
from eahrl.rl.toy_tasks import point_goal_task

CHUNK = 1000


def curve(her: HERConfig | None, seed: int, steps: int, every: int) -> list[dict]:
    """Evaluations of one run at every ``every`` steps; the test's ``_train`` at the end."""
    task = point_goal_task(her=her)
    trainer = make_train(SingleLevelConfig(SACConfig(buffer_size=steps)), task,
                         LoopConfig(chunk_steps=CHUNK))
    run_chunks = jax.jit(trainer.run_chunks, static_argnums=1)  # the test's trainer.train, cut
    state = trainer.init(jax.random.PRNGKey(seed))
    rows = []
    for done in range(every, steps + 1, every):
        state = run_chunks(state, every // CHUNK)
        result = task.evaluate(trainer.sac, state.agent.actor_params)
        rows.append({"her": her is not None, "seed": seed, "steps": done, **result})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--every", type=int, default=2000, help="a multiple of 1000")
    args = ap.parse_args(argv)
    if args.every % CHUNK or args.steps % args.every:
        ap.error(f"--every must be a multiple of {CHUNK} that divides --steps")

    rows = [row for her in (HERConfig(("future",), 4), None) for seed in args.seeds
            for row in curve(her, seed, args.steps, args.every)]
    print("\nsteps | HER success (mean, min) | HER return | no HER success (mean, max) | "
          "no HER return")

    def pick(her: bool, steps: int, key: str) -> np.ndarray:
        return np.array([r[key] for r in rows if r["her"] == her and r["steps"] == steps])

    for steps in range(args.every, args.steps + 1, args.every):
        hs, ns = pick(True, steps, "success_rate"), pick(False, steps, "success_rate")
        print(f"{steps} | {hs.mean():.2f}, {hs.min():.2f} | "
              f"{pick(True, steps, 'mean_return').mean():.1f} | {ns.mean():.2f}, {ns.max():.2f}"
              f" | {pick(False, steps, 'mean_return').mean():.1f}")


if __name__ == "__main__":
    main()
