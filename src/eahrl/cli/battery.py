"""`eahrl battery ...` commands: fit (Table 4 grid, grouped CV), evaluate, simulate telemetry."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from eahrl.cli.common import UserError, echo_json, progress_bar
from eahrl.cli.energy import (
    ColumnsOpt,
    DataOpt,
    FormatOpt,
    JsonOpt,
    check_outputs,
    command_line,
    fail,
    load_flights,
    require,
)
from eahrl.cli.paths import check_dir_creatable

app = typer.Typer(no_args_is_help=True)

DtOpt = Annotated[
    float, typer.Option("--dt", help="Fixed step the logs are resampled to (s, finite, > 0).")
]
#: Seeds go to NumPy (non-negative) and JAX (64-bit).
SEED_MAX = 2**63 - 1
#: Most missions one `battery simulate` flies: they fly as one batch, and all their logs stay in
#: memory until written (up to some 40 kB per mission of 500 steps).
MAX_MISSIONS = 100_000
#: The paper's chosen setting (Table 4), what --no-grid trains unless told otherwise.
PAPER_DROPOUT, PAPER_LEARNING_RATE = 0.5, 1e-3


def use_all_cpu_cores() -> int:
    """Expose every CPU core as a JAX device, so the stacked fits split across cores (XLA runs
    these small recurrent matmuls on one thread per device). Only possible before JAX has run
    anything in this process (importing ``eahrl`` does run JAX today), otherwise it keeps what
    there is; ``JAX_NUM_CPU_DEVICES=N`` in the environment always works. Returns the count."""
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)
    except RuntimeError:
        pass
    return len(jax.devices())


def _windows(data: Path, fmt: str | None, columns: str | None, dt: float):
    from eahrl.battery import prepare

    flights, fmt = load_flights(data, fmt, columns)
    try:
        return prepare(flights, dt=dt), fmt
    except ValueError as exc:
        fail(f"{data}: {exc}")


@app.command()
def fit(
    data: DataOpt,
    out: Annotated[
        Path, typer.Option("--out", help="Where to write the trained model (.msgpack).")
    ],
    fmt: FormatOpt = None,
    columns: ColumnsOpt = None,
    grid: Annotated[
        bool,
        typer.Option(
            "--grid/--no-grid",
            help="Run the paper's Table 4 grid (dropout 0.2/0.5 x lr 0.01/0.001/0.0001), keep the "
            "best; --no-grid trains the paper's chosen setting (dropout 0.5, lr 0.001) directly.",
        ),
    ] = True,
    cv: Annotated[
        bool, typer.Option("--cv/--no-cv", help="With --no-grid: still cross-validate the setting.")
    ] = True,
    final: Annotated[
        bool,
        typer.Option(
            "--final/--no-final",
            help="Train and write the final model; --no-final writes only the CV report.",
        ),
    ] = True,
    epochs: Annotated[int, typer.Option(help="Epochs per fit (paper: 50; >= 1).")] = 50,
    folds: Annotated[int, typer.Option(help="Grouped cross-validation folds (>= 2).")] = 5,
    stride: Annotated[
        int,
        typer.Option(
            help="Keep every n-th training window in cross-validation (metrics always use all "
            "held-out windows); the final model trains on all windows (>= 1).",
        ),
    ] = 1,
    dt: DtOpt = 1.0,
    dropout: Annotated[
        float | None,
        typer.Option(
            help="With --no-grid: dropout rate (default: the paper's choice 0.5; 0 to 0.95). "
            "The grid tries its own.",
            show_default=False,
        ),
    ] = None,
    learning_rate: Annotated[
        float | None,
        typer.Option(
            help="With --no-grid: Adam learning rate (default: the paper's choice 0.001; above "
            "0, at most 1). The grid tries its own.",
            show_default=False,
        ),
    ] = None,
    hidden: Annotated[
        int,
        typer.Option(
            help="Units per LSTM and dense layer (paper: 128; fewer: quick checks; >= 1)."
        ),
    ] = 128,
    seed: Annotated[
        int, typer.Option(help="Seed of folds, initialisation, shuffling, dropout (>= 0).")
    ] = 0,
    relative_history: Annotated[
        bool,
        typer.Option(
            "--relative-history/--level-history",
            help="Give the network the battery history as differences from the last reading "
            "(for signals whose steps are tiny next to their level, e.g. voltage).",
        ),
    ] = False,
    drop_feature: Annotated[
        list[str] | None,
        typer.Option(
            "--drop-feature",
            help="Zero this input feature (repeatable), e.g. --drop-feature x --drop-feature y.",
        ),
    ] = None,
    report: Annotated[
        Path | None,
        typer.Option(help="Where to write the grid/CV report (default: OUT with .json)."),
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(help="Validation-curve figure (paper Fig. 3; default: OUT with _curves.png)."),
    ] = None,
    cv_plot: Annotated[
        Path | None,
        typer.Option(
            help="Out-of-fold predicted vs measured signal of the chosen setting (paper Fig. 4; "
            "default: OUT with _cv_fig4.png)."
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Cross-validate (grouped by flight), pick the best setting, train the final model to OUT."""
    # Every option and output path is checked before any work: a refusal costs a second, not
    # the training.
    if grid:
        given = [(o, i) for o, v, i in (("--dropout", dropout, 0),
                                        ("--learning-rate", learning_rate, 1)) if v is not None]
        if given:
            from eahrl.battery.train import GRID

            option, i = given[0]
            tried = ", ".join(f"{v:g}" for v in sorted({g[i] for g in GRID}, reverse=True))
            fail(f"{option}: the grid (--grid, the default) sets it, trying {tried}; give "
                 "--no-grid to train one setting")
        if not cv:
            fail("--no-cv: the grid (--grid, the default) cross-validates every setting; "
                 "give --no-grid --no-cv to train one setting without cross-validation")
    dropout = PAPER_DROPOUT if dropout is None else dropout
    learning_rate = PAPER_LEARNING_RATE if learning_rate is None else learning_rate
    require("--epochs", epochs, at_least=1)
    require("--folds", folds, at_least=2)
    require("--stride", stride, at_least=1)
    require("--dt", dt, above=0)
    require("--dropout", dropout, at_least=0, at_most=0.95)
    require("--learning-rate", learning_rate, above=0, at_most=1)
    require("--hidden", hidden, at_least=1)
    require("--seed", seed, at_least=0, at_most=SEED_MAX)
    from eahrl.battery.features import FEATURES

    drop = tuple(drop_feature or ())
    for f in drop:
        if f not in FEATURES:
            fail(f"--drop-feature {f!r}: not a feature (one of {', '.join(FEATURES)})")
    with_cv = grid or cv
    report = report or out.with_suffix(".json")
    plot = plot or out.with_name(out.stem + "_curves.png")
    cv_plot = cv_plot or out.with_name(out.stem + "_cv_fig4.png")
    check_outputs(
        {
            "--out": out if final else None,
            "--report": report,
            "--plot": plot if with_cv else None,
            "--cv-plot": cv_plot if with_cv else None,
        }
    )
    from eahrl.battery import save
    from eahrl.battery import train as tr
    from eahrl.battery.plots import predicted_vs_measured, validation_curves
    from eahrl.energy.calibration import write_json

    n_devices = use_all_cpu_cores()
    inputs = {"relative": relative_history, "drop": drop}
    w, fmt = _windows(data, fmt, columns, dt)
    if with_cv:
        n_flights = len(w.flight_ids)
        if folds > n_flights:
            fail(
                f"--folds {folds}: {data} has {n_flights} flight(s) long enough for a window, "
                "and grouped cross-validation needs at least one flight per fold"
            )
        if not (w.start % stride == 0).any():
            fail(f"--stride {stride}: keeps no training window of {data} ({len(w)} windows)")
    n_settings = len(tr.GRID) if grid else (1 if cv else 0)
    total = epochs * (n_settings + int(final))
    doc: dict = {
        "data": str(data),
        "format": fmt,
        "unit": w.unit,
        "signal": w.signal_kind,
        "dt_s": dt,
        "window": int(w.x.shape[1]),
        "n_flights": len(w.flight_ids),
        "n_windows": len(w),
        "folds": folds,
        "epochs": epochs,
        "cv_train_stride": stride,
        "devices": n_devices,
        "relative_history": relative_history,
        "dropped_features": list(drop),
        "command": command_line(),
    }
    try:
        with progress_bar("training", total, quiet=as_json) as advance:
            if grid:
                g = tr.grid_search(
                    w, tr.GRID, folds, epochs, 128, stride, seed, advance, hidden=hidden, **inputs
                )
                rows = g["rows"]
                best = rows[g["best"]]
                doc["grid_seconds"] = g["seconds"]
            elif cv:
                rows = [
                    tr.cross_validate(
                        w,
                        dropout,
                        learning_rate,
                        folds,
                        epochs,
                        128,
                        stride,
                        seed,
                        advance,
                        hidden=hidden,
                        **inputs,
                    )
                ]
                best = rows[0]
            else:
                rows, best = [], {"dropout": dropout, "learning_rate": learning_rate}
            predictor = (
                None
                if not final
                else tr.fit_final(
                    w,
                    best["dropout"],
                    best["learning_rate"],
                    epochs,
                    128,
                    seed,
                    advance,
                    trained_on=f"{fmt}:{data.name}",
                    command=command_line(),
                    hidden=hidden,
                    **inputs,
                )
            )
    except ValueError as exc:
        fail(f"{data}: {exc}")
    if predictor is not None:
        save(predictor, out)
    doc["model"] = str(out) if predictor is not None else None
    doc["grid"] = [
        {
            k: r[k]
            for k in (
                "dropout",
                "learning_rate",
                "batch_size",
                "mean_mse",
                "mean_rmse",
                "fold_rmse",
                "seconds",
            )
        }
        for r in rows
    ]
    doc["chosen"] = {"dropout": best["dropout"], "learning_rate": best["learning_rate"]}
    if rows:
        doc["cv"] = best["cv"]
        doc["curves"] = {f"{r['dropout']}/{r['learning_rate']:g}": r["val_curve"] for r in rows}
        doc["paper_table4"] = [
            dict(
                zip(
                    ("dropout", "learning_rate", "batch_size", "mean_mse", "mean_rmse"),
                    r,
                    strict=True,
                )
            )
            for r in tr.PAPER_TABLE4
        ]
    write_json(doc, report)
    if rows:
        validation_curves(rows, w.unit, plot)
        predicted_vs_measured(w, best["oof"], cv_plot)
    if as_json:
        echo_json(doc)
        return
    _print_fit(doc, out, report)


def _print_fit(doc: dict, out: Path, report: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    unit = doc["unit"]
    if doc["grid"]:
        t = Table(title=f"grouped {doc['folds']}-fold CV, {doc['n_flights']} flights")
        for c in ("dropout", "lr", "batch", f"mean MSE ({unit}²)", f"mean RMSE ({unit})", "s"):
            t.add_column(c, justify="right")
        for r in doc["grid"]:
            t.add_row(
                str(r["dropout"]),
                f"{r['learning_rate']:g}",
                str(r["batch_size"]),
                f"{r['mean_mse']:.4g}",
                f"{r['mean_rmse']:.4g}",
                f"{r['seconds']:.0f}",
            )
        console.print(t)
    if "cv" in doc:
        cv = doc["cv"]
        console.print(
            f"chosen dropout {doc['chosen']['dropout']}, lr {doc['chosen']['learning_rate']:g}: "
            f"CV next_step_rmse {cv['next_step_rmse']:.4g} {unit} "
            f"(persistence {cv['baselines']['persistence']['next_step_rmse']:.4g}, "
            f"linear_trend {cv['baselines']['linear_trend']['next_step_rmse']:.4g})"
        )
    if "grid_seconds" in doc:
        console.print(f"grid wall time {doc['grid_seconds']:.0f} s on {doc['devices']} device(s)")
    cores = os.cpu_count() or 1
    if doc["devices"] == 1 and cores > 1:
        console.print(
            f"tip: JAX_NUM_CPU_DEVICES={cores} eahrl battery fit ... splits the fits across "
            f"{cores} cores"
        )
    console.print(f"wrote {doc['model'] + ' and ' if doc['model'] else ''}{report}")


@app.command()
def evaluate(
    data: DataOpt,
    fmt: FormatOpt = None,
    columns: ColumnsOpt = None,
    model: Annotated[
        Path | None,
        typer.Option(
            help="Model file; default: the shipped model that fits the data (M100 for power)."
        ),
    ] = None,
    plot: Annotated[
        Path | None,
        typer.Option(help="Write predicted vs measured signal per flight (paper Fig. 4)."),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Next-step RMSE/MAE and 20-step energy error of a model, beside two naive baselines."""
    check_outputs({"--plot": plot})
    from eahrl.battery import load, load_shipped, prepare
    from eahrl.battery import train as tr
    from eahrl.battery.plots import predicted_vs_measured

    flights, fmt = load_flights(data, fmt, columns)
    try:
        if model is not None:
            predictor = load(model)
        elif flights[0].signal_kind == "power":
            predictor = load_shipped("power-sim" if fmt == "sim" else "power-m100")
        else:
            fail(
                f"no shipped model for {flights[0].signal_kind} data (none is shipped for the "
                "Crazyflie licence); train one with `eahrl battery fit` and pass --model"
            )
        if predictor.config.signal_kind != flights[0].signal_kind:
            fail(
                f"model predicts {predictor.config.signal_kind}, data has {flights[0].signal_kind}"
            )
        w = prepare(flights, dt=predictor.config.dt, window=predictor.config.window)
        result = tr.evaluate(predictor, w)
    except ValueError as exc:
        fail(str(exc))
    pred = result.pop("predictions")
    result["model"] = str(model) if model else "shipped"
    if plot is not None:
        predicted_vs_measured(w, pred, plot)
    if as_json:
        echo_json(result)
        return
    unit = result["unit"]
    typer.echo(
        f"{result['n_flights']} flights, {result['n_windows']} windows, signal {result['signal']}"
    )
    typer.echo(f"{'':14s}{'rmse':>10s}{'mae':>10s}{'20-step energy err':>20s}")
    lines = [("model", result)] + list(result["baselines"].items())
    for name, r in lines:
        hz = r["horizon_energy_rel_error"]
        typer.echo(
            f"{name:14s}{r['next_step_rmse']:10.4g}{r['next_step_mae']:10.4g}"
            f"{(100 * hz if hz is not None else float('nan')):19.2f}%"
        )
    typer.echo(f"(errors in {unit})")


@app.command()
def simulate(
    out: Annotated[
        Path,
        typer.Option(
            "--out", help="Directory to write telemetry CSVs into (created once they are flown)."
        ),
    ],
    missions: Annotated[
        int,
        typer.Option(
            help=f"Missions to fly (one flight each; 1 to {MAX_MISSIONS:,}: their logs are held "
            "in memory until written)."
        ),
    ] = 64,
    seed: Annotated[int, typer.Option(help="Seed of the missions and the pilot (64-bit).")] = 0,
    scenario: Annotated[str, typer.Option(help="Scenario preset or TOML file.")] = "train",
    per_file: Annotated[int, typer.Option(help="Flights per CSV file (>= 1).")] = 16,
    as_json: JsonOpt = False,
) -> None:
    """Fly seeded missions in the simulator with a stochastic pilot and write schema telemetry
    (read back with --format sim), for training the agents' predictor."""
    require("--missions", missions, at_least=1, at_most=MAX_MISSIONS)
    require("--seed", seed, at_least=-SEED_MAX - 1, at_most=SEED_MAX)
    require("--per-file", per_file, at_least=1)
    try:
        check_dir_creatable(out, "--out")  # nothing is created until there is data to write
    except UserError as exc:
        fail(str(exc))
    from eahrl.battery.simulate import simulate_flights
    from eahrl.telemetry import write_csv

    try:
        flights = simulate_flights(missions, seed, scenario)
    except ValueError as exc:
        fail(str(exc))
    if not flights:
        fail("no mission flew long enough to log")
    files = []
    for i in range(0, len(flights), per_file):
        path = out / f"sim_seed{seed}_{i // per_file:03d}.csv"
        write_csv(flights[i : i + per_file], path)
        files.append(str(path))
    doc = {
        "flights": len(flights),
        "steps": int(sum(len(f) for f in flights)),
        "files": files,
        "command": command_line(),
    }
    if as_json:
        echo_json(doc)
    else:
        typer.echo(f"wrote {doc['flights']} flights ({doc['steps']} steps) to {out}")
