"""Held-out test of `eahrl battery fit` with its default settings: fit on some flights, then
`eahrl battery evaluate` on flights the fit never saw, beside persistence and the linear trend.

    python benchmarks/battery_heldout.py --dataset crazyflie \
        --out results/battery/heldout_crazyflie.json
    python benchmarks/battery_heldout.py --dataset m100 --out results/battery/heldout_m100.json

Crazyflie: every 5th flight (in file order) is held out, the fit sees the other four fifths.
M100 (6 flights): leave one flight out, six times (a fit on five flights, grouped 5-fold CV
inside it, then evaluated on the sixth); the held-out errors are pooled over the six flights
(RMSE from the window-weighted mean squared error, MAE window-weighted; the 20-step energy
error weighted by windows, an approximation: `evaluate` reports it per run).

Each fit is the CLI as a user runs it (``--no-grid``, everything else default, unless
``--fit-args`` adds options); the wall time of every fit is recorded with the load average at
its start and end (the machine may be shared). Nothing here is asserted: this measures.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from eahrl.telemetry.adapters import crazyflie_sources

REPO = Path(__file__).resolve().parents[1]

def _run(cmd: list[str], log) -> tuple[str, float]:
    log.write(f"$ {shlex.join(cmd)}\n")
    log.flush()
    t0 = time.perf_counter()
    # stderr (the fit's progress lines) streams into the log as it comes
    res = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=log, text=True)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        sys.exit(f"failed ({res.returncode}): {shlex.join(cmd)}; see {log.name}")
    return res.stdout, wall


def _fit_eval(fit_dir: Path, test_dir: Path, fmt: str, work: Path, tag: str, fit_args, log):
    model = work / f"{tag}.msgpack"
    fit = [
        "eahrl",
        "battery",
        "fit",
        "--data",
        str(fit_dir),
        "--format",
        fmt,
        "--no-grid",
        "--out",
        str(model),
        "--json",
        *fit_args,
    ]
    load0 = os.getloadavg()
    out, wall = _run(fit, log)
    load1 = os.getloadavg()
    doc = json.loads(out)
    ev_out, _ = _run(
        [
            "eahrl",
            "battery",
            "evaluate",
            "--data",
            str(test_dir),
            "--format",
            fmt,
            "--model",
            str(model),
            "--json",
        ],
        log,
    )
    ev = json.loads(ev_out)
    return {
        "fit_command": shlex.join(fit),
        "fit_wall_s": wall,
        "load_average_start": [round(v, 2) for v in load0],
        "load_average_end": [round(v, 2) for v in load1],
        "fit_flights": doc["n_flights"],
        "chosen": doc["chosen"],
        "cv_next_step_rmse": doc.get("cv", {}).get("next_step_rmse"),
        "selection": [
            {k: r[k] for k in ("inputs", "best_epoch", "mean_rmse")}
            for r in doc.get("selection", [])
        ],
        "heldout": ev,
    }


def _pool(runs: list[dict]) -> dict:
    """Window-weighted pooling of several `evaluate` documents."""
    import math

    n = [r["heldout"]["n_windows"] for r in runs]
    total = sum(n)

    def pooled(get):
        mse = sum(w * get(r)["next_step_rmse"] ** 2 for w, r in zip(n, runs, strict=True))
        mae = sum(w * get(r)["next_step_mae"] for w, r in zip(n, runs, strict=True))
        hz = [get(r)["horizon_energy_rel_error"] for r in runs]
        hz_ok = [(w, h) for w, h in zip(n, hz, strict=True) if h is not None]
        return {
            "next_step_rmse": math.sqrt(mse / total),
            "next_step_mae": mae / total,
            "horizon_energy_rel_error": (sum(w * h for w, h in hz_ok) / sum(w for w, _ in hz_ok))
            if hz_ok
            else None,
        }

    out = {
        "n_windows": total,
        "n_flights": sum(r["heldout"]["n_flights"] for r in runs),
        "model": pooled(lambda r: r["heldout"]),
    }
    for b in ("persistence", "linear_trend"):
        out[b] = pooled(lambda r, b=b: r["heldout"]["baselines"][b])
    out["beats_baselines"] = all(
        out["model"]["next_step_rmse"] < out[b]["next_step_rmse"]
        for b in ("persistence", "linear_trend")
    )
    return out


def _m100_subset(src: Path, dst: Path, keep: set[str]) -> None:
    dst.mkdir(parents=True)
    for phase in ("takeoff", "cruise", "landing"):
        f = src / f"telemetry_{phase}.csv"
        if not f.exists():
            continue
        with open(f, newline="") as fin, open(dst / f.name, "w", newline="") as fout:
            r = csv.DictReader(fin)
            wr = csv.DictWriter(fout, fieldnames=r.fieldnames)
            wr.writeheader()
            for row in r:
                if str(int(float(row["flight"]))) in keep:
                    wr.writerow(row)


def _m100_flights(src: Path) -> list[str]:
    with open(src / "telemetry_cruise.csv", newline="") as fin:
        return sorted({str(int(float(row["flight"]))) for row in csv.DictReader(fin)})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=("crazyflie", "m100"), required=True)
    ap.add_argument("--data", default=None,
                    help="default: the repository's data/<dataset>")
    ap.add_argument("--every", type=int, default=5, help="Crazyflie: hold out every n-th flight")
    ap.add_argument("--fit-args", default="", help="extra `battery fit` options (quoted)")
    ap.add_argument("--out", default=None, help="write the JSON document here (atomically)")
    args = ap.parse_args()
    data = Path(args.data or REPO / "data" / args.dataset).resolve()
    fit_args = shlex.split(args.fit_args)
    work = Path(tempfile.mkdtemp(prefix=f"heldout_{args.dataset}_"))
    log = open(work / "log.txt", "w")  # noqa: SIM115 - kept open for the whole run
    t0 = time.perf_counter()
    runs = []
    if args.dataset == "crazyflie":
        # the adapter's own listing: a folder of CSVs, or the archive data/crazyflie ships
        reals = crazyflie_sources(data)
        test = reals[:: args.every]
        fit_dir, test_dir = work / "fit", work / "test"
        for d, files in ((fit_dir, [r for r in reals if r not in test]), (test_dir, test)):
            d.mkdir()
            for name, content in files:
                target = d / Path(name.rsplit(":", 1)[-1]).name
                if content is None:
                    target.symlink_to(Path(name).resolve())
                else:
                    target.write_bytes(content)
        runs.append(_fit_eval(fit_dir, test_dir, "crazyflie", work, "cf", fit_args, log))
        runs[-1]["heldout_flights"] = [Path(name.rsplit(":", 1)[-1]).name for name, _ in test]
    else:
        flights = _m100_flights(data)
        for f in flights:
            fit_dir, test_dir = work / f"fit_{f}", work / f"test_{f}"
            _m100_subset(data, fit_dir, set(flights) - {f})
            _m100_subset(data, test_dir, {f})
            runs.append(_fit_eval(fit_dir, test_dir, "m100", work, f"m100_{f}", fit_args, log))
            runs[-1]["heldout_flights"] = [f]
            print(
                f"held out {f}: model {runs[-1]['heldout']['next_step_rmse']:.4g}, "
                f"fit {runs[-1]['fit_wall_s']:.0f} s",
                file=sys.stderr,
                flush=True,
            )
    doc = {
        "benchmark": "battery_heldout",
        "dataset": args.dataset,
        "data": str(data),
        "pooled": _pool(runs),
        "runs": runs,
        "wall_s": time.perf_counter() - t0,
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "command": "python " + shlex.join(sys.argv),
        "work_dir": str(work),
    }
    text = json.dumps(doc, indent=2)
    if args.out:
        from eahrl.io import write_json

        write_json(args.out, doc)
    print(text)


if __name__ == "__main__":
    main()
