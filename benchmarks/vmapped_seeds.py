"""Several seeds in one `eahrl train` against one seed, side by side: wall time, memory, and
whether each seed ends where a run of it alone ends.

    python benchmarks/vmapped_seeds.py [--algos sac,eahrl] [--steps 8000] [--seeds 3]
        [--layouts in-turn,vmapped] [--out results/speed/vmapped_seeds.json]

For each algorithm, in this order (so that the cases compared share the machine's load):
``--seeds 1`` (seed 0), then ``--seeds S`` once per ``--seed-layout`` asked, then ``--seeds 1``
for seeds 1 .. S-1. Every run is the whole process of

    eahrl train --algo A --scenario train --steps N --n-envs 4 --seeds S --cpu-threads 1
        [--seed-layout L] --out TMP --quiet

with the persistent compilation cache off (``EAHRL_COMPILE_CACHE=0``: each run pays its own
compile, which is part of what is compared) and its defaults otherwise (a 1,000,000-row buffer
per seed, the final evaluation of 200 missions per seed, a checkpoint at the end). Recorded per
run: the wall time of the process, its peak resident memory, the seconds of its training loop
(``timing.json``), the 1-minute load average before and after. Then each seed of every
``--seeds S`` run is compared with the ``--seeds 1`` run of that seed, leaf by leaf over the
whole final training state (networks, optimiser states, replay buffer, environments,
counters): equal bit for bit, or the largest differences.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EAHRL = str(Path(sys.executable).with_name("eahrl"))


def train(algo: str, steps: int, seeds: int, seed: int, layout: str | None, out: Path) -> dict:
    args = [EAHRL, "train", "--algo", algo, "--scenario", "train", "--steps", str(steps),
            "--n-envs", "4", "--seeds", str(seeds), "--seed", str(seed), "--cpu-threads", "1",
            "--out", str(out), "--quiet"]
    if layout is not None:
        args += ["--seed-layout", layout]
    env = dict(os.environ, EAHRL_COMPILE_CACHE="0")
    load = os.getloadavg()[0]
    started = time.perf_counter()
    process = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - started
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(args)}: exit {os.waitstatus_to_exitcode(status)}")
    timing = json.loads((out / "timing.json").read_text())
    return {"command": " ".join(["eahrl", *args[1:-3]]), "seeds": seeds, "seed": seed,
            "layout": layout, "wall_s": wall, "loop_s": timing["wall_s"],
            "max_rss_mb": usage.ru_maxrss / 1024, "load_start_end": [load, os.getloadavg()[0]]}


def final_state(run: Path):
    """The final training state of a run folder, every leaf with its seed axis (numpy)."""
    import jax
    import numpy as np

    from eahrl.agents.registry import get_algorithm
    from eahrl.rl.checkpoint import restore_checkpoint

    config = json.loads((run / "config.json").read_text())
    trainer = get_algorithm(config["algo"]).from_description(config["build"])
    keys = np.zeros((len(config["seeds"]), 2), np.uint32)
    template = jax.eval_shape(jax.vmap(trainer.init), keys)
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    state, _ = restore_checkpoint(run / "checkpoints", template, config["fingerprint"])
    return state


def compare(together, i: int, alone) -> dict:
    """Seed ``i`` of one state against seed 0 of another, leaf by leaf."""
    import jax
    import numpy as np

    pairs = zip(jax.tree_util.tree_leaves_with_path(together), jax.tree_util.tree_leaves(alone),
                strict=True)
    differing, worst_abs, worst_rel, worst_leaf = 0, 0.0, 0.0, None
    leaves = 0
    for (path, a), b in pairs:
        a, b = np.asarray(a)[i], np.asarray(b)[0]
        leaves += 1
        if np.array_equal(a, b, equal_nan=True):
            continue
        differing += 1
        diff = np.abs(a.astype(np.float64) - b.astype(np.float64))
        scale = np.maximum(np.abs(b.astype(np.float64)), 1e-12)
        if float(np.nanmax(diff)) > worst_abs:
            worst_abs, worst_leaf = float(np.nanmax(diff)), jax.tree_util.keystr(path)
        worst_rel = max(worst_rel, float(np.nanmax(diff / scale)))
    return {"leaves": leaves, "leaves_differing": differing, "bit_identical": differing == 0,
            "max_abs_diff": worst_abs, "max_rel_diff": worst_rel, "worst_leaf": worst_leaf}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", default="sac,eahrl")
    parser.add_argument("--steps", type=int, default=8000)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--layouts", default="in-turn,vmapped")
    parser.add_argument("--out", type=Path, default=ROOT / "results/speed/vmapped_seeds.json")
    a = parser.parse_args()
    layouts = [x.strip() for x in a.layouts.split(",") if x.strip()]
    result = {"cpu_count": os.cpu_count(), "steps": a.steps, "seeds": a.seeds,
              "peak_rss_note": "ru_maxrss of each process", "algos": {}}
    with tempfile.TemporaryDirectory(prefix="eahrl-seeds-") as tmp:
        for algo in a.algos.split(","):
            folder = Path(tmp) / algo
            runs = {"alone0": train(algo, a.steps, 1, 0, None, folder / "alone0")}
            for layout in layouts:
                runs[layout] = train(algo, a.steps, a.seeds, 0, layout, folder / layout)
            for seed in range(1, a.seeds):
                runs[f"alone{seed}"] = train(algo, a.steps, 1, seed, None,
                                             folder / f"alone{seed}")
            alone = [final_state(folder / f"alone{s}") for s in range(a.seeds)]
            row = {"runs": runs, "parity": {}, "wall_ratio": {}}
            for layout in layouts:
                together = final_state(folder / layout)
                row["parity"][layout] = [compare(together, s, alone[s]) for s in range(a.seeds)]
                row["wall_ratio"][layout] = runs[layout]["wall_s"] / runs["alone0"]["wall_s"]
            result["algos"][algo] = row
            print(json.dumps({algo: {k: round(v["wall_s"], 1) for k, v in runs.items()},
                              "wall_ratio": row["wall_ratio"]}), flush=True)
    result["max_rss_self_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
