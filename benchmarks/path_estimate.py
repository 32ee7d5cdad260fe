"""How far the straight line and the per-disc detour are from the visibility graph's path.

B_est (the HLC's predicted energy of a leg) is a length times energy per metre; this measures
the length part alone on seeded missions of each scenario: for every pair of key points
(start/station and targets), the relative error of the straight line and of
:func:`eahrl.sim.geometry.disc_detour_length` against the visibility graph's shortest path
(the planner's, obstacles inflated by the safety zone).

    python benchmarks/path_estimate.py --missions 200 --json --out results/path_estimate.json
"""

from __future__ import annotations

import argparse
import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.planner.plan import inflated_radius
from eahrl.planner.visibility import build_graph
from eahrl.sim.core import mission_key, reset
from eahrl.sim.geometry import disc_detour_length
from eahrl.sim.scenarios import load_scenario

SCENARIOS = ("E1", "E2", "E3", "E4", "recharge", "train-wide")


def measure(name: str, missions: int) -> dict:
    params = load_scenario(name).to_params()
    straight_err, detour_err = [], []
    detour = jax.jit(disc_detour_length)
    for seed in range(missions):
        state = reset(mission_key(seed)[1], params)[1]
        mask = np.asarray(state.target_mask)
        points = np.concatenate([np.asarray(state.station)[None], np.asarray(state.targets)[mask]])
        centres = np.asarray(state.obstacles)[np.asarray(state.obstacle_mask)]
        radius = inflated_radius(params, points, centres)
        graph = build_graph(centres.astype(np.float64), radius, points.astype(np.float64),
                            float(params.area_m))
        i, j = np.triu_indices(len(points), 1)
        truth = graph.distances[i, j]
        line = np.linalg.norm(points[i] - points[j], axis=-1)
        est = np.asarray(detour(jnp.asarray(points[i]), jnp.asarray(points[j]),
                                state.obstacles, state.obstacle_mask, jnp.float32(radius)))
        ok = np.isfinite(truth)
        straight_err.append((line[ok] - truth[ok]) / truth[ok])
        detour_err.append((est[ok] - truth[ok]) / truth[ok])
    s, d = np.concatenate(straight_err), np.concatenate(detour_err)
    return {"scenario": name, "missions": missions, "legs": int(s.size),
            "straight_mean_abs_rel_error": float(np.mean(np.abs(s))),
            "straight_mean_rel_error": float(np.mean(s)),
            "detour_mean_abs_rel_error": float(np.mean(np.abs(d))),
            "detour_mean_rel_error": float(np.mean(d)),
            "detour_p95_abs_rel_error": float(np.percentile(np.abs(d), 95))}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--missions", type=int, default=200)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--out", help="write the JSON here too")
    args = parser.parse_args(argv)
    rows = [measure(name, args.missions) for name in SCENARIOS]
    if args.out:
        from eahrl.io import write_json

        write_json(args.out, {"command": " ".join(["python", *sys.argv]), "rows": rows})
    for r in rows:
        if args.json:
            print(json.dumps(r))
            continue
        print(f"{r['scenario']:10s} legs {r['legs']:5d}  "
              f"straight {r['straight_mean_rel_error']:+.3f} "
              f"(|.| {r['straight_mean_abs_rel_error']:.3f})  "
              f"detour {r['detour_mean_rel_error']:+.3f} "
              f"(|.| {r['detour_mean_abs_rel_error']:.3f}, "
              f"p95 {r['detour_p95_abs_rel_error']:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
