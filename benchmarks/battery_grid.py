"""Wall time of the battery predictor's Table 4 grid (6 settings x grouped 5-fold CV x 50 epochs).

    python benchmarks/battery_grid.py --data data/m100 --json --out results/battery/grid.json

Runs exactly what ``eahrl battery fit`` runs for the grid (same code path, same defaults), with
every CPU core exposed as a JAX device, and prints the wall time, the devices, the data size
and the grid's result. Compilation is included (a user pays it too). Speed is measured here,
never asserted in tests. The load average at the start and the end is recorded beside the
wall time: on a shared machine it says how much of the wall time was someone else's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1] / "data" / "m100"),
                    help="default: the repository's data/m100")
    ap.add_argument("--format", default="m100")
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--patience", type=int, default=0,
                    help="early stopping (0: every epoch, the paper's 50; `battery fit` uses 3)")
    ap.add_argument("--dt", type=float, default=1.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default=None, help="also write the JSON document here (atomically)")
    args = ap.parse_args()

    import jax

    try:  # as the CLI does: one JAX device per core, before JAX runs anything
        jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)
    except RuntimeError:
        pass

    from eahrl.battery import prepare
    from eahrl.battery import train as tr
    from eahrl.telemetry import load

    w = prepare(load(args.data, args.format), dt=args.dt)
    load_start = os.getloadavg()
    t0 = time.perf_counter()
    grid = tr.grid_search(w, tr.GRID, 5, args.epochs, 128, args.stride, 0, patience=args.patience)
    wall = time.perf_counter() - t0
    load_end = os.getloadavg()
    best = grid["rows"][grid["best"]]
    doc = {
        "benchmark": "battery_grid",
        "wall_s": wall,
        "settings": len(tr.GRID),
        "folds": 5,
        "epochs": args.epochs,
        "cv_train_stride": args.stride,
        "dt_s": args.dt,
        "n_windows": len(w),
        "n_flights": len(w.flight_ids),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "best": {"dropout": best["dropout"], "learning_rate": best["learning_rate"]},
        "best_cv_next_step_rmse": best["cv"]["next_step_rmse"],
        "load_average_start": [round(v, 2) for v in load_start],
        "load_average_end": [round(v, 2) for v in load_end],
        "table": [
            {k: r[k] for k in ("dropout", "learning_rate", "batch_size", "mean_mse", "mean_rmse")}
            for r in grid["rows"]
        ],
        "command": "python " + " ".join(sys.argv),
    }
    if args.out:
        from eahrl.io import write_json

        write_json(args.out, doc)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(
            f"grid {doc['settings']} settings x 5 folds x {args.epochs} epochs, {len(w)} windows: "
            f"{wall:.0f} s wall on {len(doc['devices'])} device(s)"
        )


if __name__ == "__main__":
    main()
