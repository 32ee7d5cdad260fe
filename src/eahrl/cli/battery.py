"""`eahrl battery ...` commands: fit (grouped CV; the Table 4 grid on request), evaluate,
simulate telemetry."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Annotated

import typer

from eahrl.cli.common import UserError, echo_json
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
    """Expose every CPU core this process may use (its affinity, e.g. under ``taskset``) as a
    JAX device, so the stacked fits split across cores (XLA runs these small recurrent matmuls
    on one thread per device). Only possible before JAX has run
    anything in this process (importing ``eahrl`` already runs JAX), otherwise it keeps what
    there is; ``JAX_NUM_CPU_DEVICES=N`` in the environment always works. Returns the count."""
    import jax

    try:
        cores = len(os.sched_getaffinity(0))  # the cores this process may run on
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    try:
        jax.config.update("jax_num_cpu_devices", cores)
    except RuntimeError:
        pass
    return len(jax.devices())


def _windows(data: Path, fmt: str | None, columns: str | None, dt: float):
    from eahrl.battery import prepare

    flights, fmt = load_flights(data, fmt, columns)
    try:
        return prepare(flights, dt=dt), fmt
    except ValueError as exc:
        text = str(exc)
        # A telemetry error already starts with the file it is about.
        fail(text if text.startswith(str(data)) else f"{data}: {text}")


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
            help="Run the paper's Table 4 grid (dropout 0.2/0.5 x lr 0.01/0.001/0.0001) on the "
            "chosen inputs and keep the best (slow: 6 settings x the folds); --no-grid (the "
            "default) trains the paper's chosen setting (dropout 0.5, lr 0.001), "
            "still choosing the inputs by CV.",
        ),
    ] = False,
    cv: Annotated[
        bool,
        typer.Option(
            "--cv/--no-cv",
            help="With --no-grid: cross-validate (choose the inputs and the epoch count); "
            "--no-cv trains on all but one fold of flights, stopped early on that fold "
            "(with --patience 0: on every flight for --epochs).",
        ),
    ] = True,
    final: Annotated[
        bool,
        typer.Option(
            "--final/--no-final",
            help="Train and write the final model; --no-final writes only the CV report.",
        ),
    ] = True,
    inputs: Annotated[
        str,
        typer.Option(
            "--inputs",
            help="Input configuration: 'auto' chooses by grouped CV among paper, relative, "
            "relative+state (see docs/battery_and_energy.md); or one of those names. Without CV "
            "'auto' means relative+state.",
        ),
    ] = "auto",
    epochs: Annotated[
        int, typer.Option(help="Most epochs per fit (paper: 50; >= 1); see --patience.")
    ] = 50,
    patience: Annotated[
        int,
        typer.Option(
            help="Stop once the held-out loss has not improved for this many epochs, keeping "
            "the best epoch (0: train every epoch; >= 0).",
        ),
    ] = 3,
    folds: Annotated[int, typer.Option(help="Grouped cross-validation folds (>= 2).")] = 5,
    stride: Annotated[
        int | None,
        typer.Option(
            help="Train on every n-th window an epoch (the offset rotates over epochs; metrics "
            "always use every held-out window; >= 1). Default: about 1500 windows a fold.",
            show_default=False,
        ),
    ] = None,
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
        bool | None,
        typer.Option(
            "--relative-history/--level-history",
            help="A custom input configuration instead of --inputs: the battery history as "
            "differences from the last reading (or as levels), with --drop-feature.",
            show_default=False,
        ),
    ] = None,
    drop_feature: Annotated[
        list[str] | None,
        typer.Option(
            "--drop-feature",
            help="A custom input configuration instead of --inputs: zero this input "
            "(repeatable), e.g. --drop-feature x --drop-feature y.",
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
    quiet: Annotated[
        bool, typer.Option("--quiet", help="No progress lines on stderr.")
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Cross-validate (grouped by flight), choose the inputs, setting and epoch count, train the
    final model to OUT. Progress goes to stderr as plain lines."""
    # Every option and output path is checked before any work: a refusal costs a second, not
    # the training.
    if grid:
        given = [(o, i) for o, v, i in (("--dropout", dropout, 0),
                                        ("--learning-rate", learning_rate, 1)) if v is not None]
        if given:
            from eahrl.battery.train import GRID

            option, i = given[0]
            tried = ", ".join(f"{v:g}" for v in sorted({g[i] for g in GRID}, reverse=True))
            fail(f"{option}: the grid (--grid) sets it, trying {tried}; leave out --grid "
                 "to train one setting")
        if not cv:
            fail("--no-cv: the grid (--grid) cross-validates every setting; leave out --grid "
                 "to train one setting without cross-validation")
    dropout = PAPER_DROPOUT if dropout is None else dropout
    learning_rate = PAPER_LEARNING_RATE if learning_rate is None else learning_rate
    require("--epochs", epochs, at_least=1)
    require("--patience", patience, at_least=0)
    require("--folds", folds, at_least=2)
    if stride is not None:
        require("--stride", stride, at_least=1)
    require("--dt", dt, above=0)
    require("--dropout", dropout, at_least=0, at_most=0.95)
    require("--learning-rate", learning_rate, above=0, at_most=1)
    require("--hidden", hidden, at_least=1)
    require("--seed", seed, at_least=0, at_most=SEED_MAX)
    from eahrl.battery.features import DEFAULT_INPUTS, INPUT_CONFIGS, INPUTS

    drop = tuple(drop_feature or ())
    for f in drop:
        if f not in INPUTS:
            fail(f"--drop-feature {f!r}: not a feature (one of {', '.join(INPUTS)})")
    custom = relative_history is not None or bool(drop)
    if inputs != "auto" and inputs not in INPUT_CONFIGS:
        fail(f"--inputs {inputs!r}: one of auto, {', '.join(INPUT_CONFIGS)}")
    if custom and inputs != "auto":
        fail(f"--inputs {inputs}: give either --inputs or --relative-history/--level-history "
             "and --drop-feature (a custom configuration), not both")
    with_cv = grid or cv
    if custom:
        names = ["custom"]
    elif inputs == "auto":
        names = list(INPUT_CONFIGS) if with_cv else [DEFAULT_INPUTS]
    else:
        names = [inputs]
    custom_inputs = {"relative": bool(relative_history), "drop": drop} if custom else {}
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
    t_start = time.perf_counter()
    from eahrl.battery import save
    from eahrl.battery import train as tr
    from eahrl.battery.plots import predicted_vs_measured, validation_curves
    from eahrl.battery.progress import (
        TYPICAL_EPOCHS,
        FitProgress,
        expected_seconds,
        fmt_seconds,
    )
    from eahrl.energy.calibration import write_json

    n_devices = use_all_cpu_cores()
    w, fmt = _windows(data, fmt, columns, dt)
    say = FitProgress(quiet=quiet, unit=w.unit)
    if with_cv:
        n_flights = len(w.flight_ids)
        if folds > n_flights:
            fail(
                f"--folds {folds}: {data} has {n_flights} flight(s) long enough for a window, "
                "and grouped cross-validation needs at least one flight per fold"
            )
        if stride is not None and not (w.start % stride == 0).any():
            fail(f"--stride {stride}: keeps no training window of {data} ({len(w)} windows)")
    n_fold_train = int(round(len(w) * (folds - 1) / folds))
    cv_stride = stride or tr.auto_stride(n_fold_train)
    timing = {"read_s": time.perf_counter() - t_start}
    say.announce(
        f"{len(w.flight_ids)} flights, {len(w)} windows of {w.signal_kind} ({w.unit}) at "
        f"{dt:g} s, {n_devices} JAX device(s), read in "
        f"{fmt_seconds(time.perf_counter() - t_start)}"
    )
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
        "patience": patience,
        "cv_train_stride": cv_stride,
        "devices": n_devices,
        "inputs_tried": names,
        "command": command_line(),
    }

    def plan(what: str, n_models: int, n_windows: int, stage_stride: int,
             n_epochs: int = epochs, stop: bool = True) -> None:
        per_epoch = max(1, n_windows // stage_stride)
        worst = expected_seconds(n_models, per_epoch, n_epochs, hidden, n_devices)
        typical = expected_seconds(
            n_models, per_epoch, min(n_epochs, TYPICAL_EPOCHS), hidden, n_devices
        )
        stops = stop and patience and n_epochs > TYPICAL_EPOCHS
        say.announce(
            f"{what}: {n_models} model(s) trained together, ~{per_epoch} windows each an epoch "
            f"(stride {stage_stride}), {'at most ' if stop and patience else ''}{n_epochs} epochs"
            + (f", stopping after {patience} without clear improvement" if stop and patience
               else "")
            + "; expected "
            + (f"about {fmt_seconds(typical)} if it stops near epoch {TYPICAL_EPOCHS}, "
               f"at most {fmt_seconds(worst)}" if stops else f"about {fmt_seconds(worst)}")
            + " (at the rate measured on one core of the 2-core development machine)"
        )

    rows: list[dict] = []
    best: dict = {"dropout": dropout, "learning_rate": learning_rate, "inputs": names[0]}
    selection_rows: list[dict] = []
    try:
        if with_cv:
            d0, lr0 = (PAPER_DROPOUT, PAPER_LEARNING_RATE) if grid else (dropout, learning_rate)
            what = (f"grouped {folds}-fold CV of {len(names)} input configuration(s) "
                    f"({', '.join(names)}) at dropout {d0:g}, lr {lr0:g}")
            plan(what, folds * len(names), n_fold_train, cv_stride)
            say.stage("cv", tuple(names))
            sel = tr.cross_validate(
                w, d0, lr0, n_folds=folds, epochs=epochs, batch_size=128, stride=cv_stride,
                seed=seed, progress=say, hidden=hidden,
                inputs=names if not custom else "custom", patience=patience, **custom_inputs,
            )
            selection_rows = list(sel["rows"])
            timing["cv_training_s"] = sel["train_seconds"]
            best = sel["rows"][sel["best"]]
            rows = [best]
            _say_folds(say, w, folds, seed, sel["rows"])
            say.say(f"inputs chosen by CV: {best['inputs']}")
            if grid:
                chosen = best["inputs"]
                todo = len(tr.GRID) - 1
                plan(f"Table 4 grid on inputs {chosen}: {todo} more settings x {folds} folds",
                     folds * todo, n_fold_train, cv_stride)
                say.stage("grid", tuple(f"{d:g}/{lr:g}" for d, lr in tr.GRID
                                        if (d, lr) != (d0, lr0)))
                g = tr.grid_search(
                    w, tr.GRID, folds, epochs, 128, cv_stride, seed, say, hidden=hidden,
                    inputs=chosen if not custom else "custom", patience=patience,
                    done={(d0, lr0): best}, **custom_inputs,
                )
                rows = g["rows"]
                best = rows[g["best"]]
                selection_rows += [r for r in rows if r is not sel["rows"][sel["best"]]]
                doc["grid_seconds"] = g["seconds"]
            doc["cv_seconds"] = time.perf_counter() - t_start
        timing["cv_s"] = time.perf_counter() - t_start - timing["read_s"]
        predictor = None
        t_final = time.perf_counter()
        if final:
            n_epochs = int(best.get("best_epoch", epochs)) if with_cv else epochs
            selection = _selection_record(doc, selection_rows, best) if with_cv else ""
            if with_cv:
                plan(f"final model on all {len(w.flight_ids)} flights, {best['inputs']}, "
                     f"dropout {best['dropout']:g}, lr {best['learning_rate']:g}, "
                     f"{n_epochs} epochs (the count CV chose)", 1, len(w), cv_stride,
                     n_epochs, False)
            elif patience:
                plan(f"model on {folds - 1} of {folds} folds of flights, {best['inputs']}, "
                     "stopped early on the remaining fold", 1, n_fold_train, cv_stride)
            else:
                plan(f"model on all {len(w.flight_ids)} flights, {best['inputs']}, "
                     f"{epochs} epochs", 1, len(w), cv_stride, epochs, False)
            say.stage("final", ("held-out fold",) if not with_cv and patience else ())
            predictor = tr.fit_final(
                w,
                best["dropout"],
                best["learning_rate"],
                n_epochs,
                128,
                seed,
                say,
                trained_on=f"{fmt}:{data.name}",
                command=command_line(),
                hidden=hidden,
                inputs=best["inputs"] if not custom else "custom",
                stride=cv_stride,
                holdout_folds=0 if with_cv else folds,
                patience=patience,
                selection=selection,
                **custom_inputs,
            )
            timing["final_s"] = time.perf_counter() - t_final
    except ValueError as exc:
        fail(f"{data}: {exc}")
    if predictor is not None:
        save(predictor, out)
    doc["timing"] = timing
    doc["seconds"] = time.perf_counter() - t_start
    doc["model"] = str(out) if predictor is not None else None
    keys = ("inputs", "relative_history", "dropped_features", "dropout", "learning_rate",
            "batch_size", "best_epoch", "epochs_run", "mean_mse", "mean_rmse", "fold_rmse",
            "seconds")
    doc["grid"] = [{k: r[k] for k in keys if k in r} for r in rows]
    doc["selection"] = [
        {**{k: r[k] for k in keys if k in r}, "cv": r["cv"]} for r in selection_rows
    ]
    doc["chosen"] = {
        "inputs": best["inputs"],
        "dropout": best["dropout"],
        "learning_rate": best["learning_rate"],
        "epochs": predictor.config.epochs if predictor is not None else best.get("best_epoch"),
    }
    if rows:
        doc["cv"] = best["cv"]
        doc["curves"] = {
            f"{r['inputs']} {r['dropout']}/{r['learning_rate']:g}": r["val_curve"]
            for r in selection_rows
        }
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
    t_report = time.perf_counter()
    if rows:
        validation_curves(selection_rows, w.unit, plot)
        predicted_vs_measured(w, best["oof"], cv_plot)
    timing["figures_s"] = time.perf_counter() - t_report
    write_json(doc, report)
    say.say(f"done in {fmt_seconds(doc['seconds'])}")
    if as_json:
        echo_json(doc)
        return
    _print_fit(doc, out, report)


def _say_folds(say, w, folds: int, seed: int, rows: list[dict]) -> None:
    """One line per fold: its held-out flights and every candidate's RMSE on them."""
    from eahrl.battery.train import fold_masks

    _, val = fold_masks(w, folds, seed)
    for k in range(folds):
        n_f = len(set(w.group[val[k]].tolist()))
        vals = ", ".join(f"{r['inputs']} {r['fold_rmse'][k]:.4g}" for r in rows)
        say.say(f"cv fold {k + 1} of {folds} ({n_f} flights, {int(val[k].sum())} windows "
                f"held out): RMSE [{w.unit}] {vals}")
    for r in rows:
        cv = r["cv"]
        b = cv["baselines"]
        say.say(
            f"cv {r['inputs']}: out-of-fold next-step RMSE {cv['next_step_rmse']:.4g} {w.unit} "
            f"at epoch {r['best_epoch']} (persistence {b['persistence']['next_step_rmse']:.4g}, "
            f"linear trend {b['linear_trend']['next_step_rmse']:.4g})"
        )


def _selection_record(doc: dict, rows: list[dict], best: dict) -> str:
    """What the model file keeps of how it was chosen (JSON text, see model.selection)."""
    import json

    from eahrl.io import json_safe

    rec = {
        "method": f"grouped {doc['folds']}-fold CV by flight",
        "data": doc["data"],
        "n_flights": doc["n_flights"],
        "n_windows": doc["n_windows"],
        "cv_train_stride": doc["cv_train_stride"],
        "patience": doc["patience"],
        "table": [
            {
                "inputs": r["inputs"],
                "dropout": r["dropout"],
                "learning_rate": r["learning_rate"],
                "best_epoch": r["best_epoch"],
                "mean_rmse": r["mean_rmse"],
                "cv_next_step_rmse": r["cv"]["next_step_rmse"],
                "cv_horizon_energy_rel_error": r["cv"]["horizon_energy_rel_error"],
            }
            for r in rows
        ],
        "baselines": rows[0]["cv"]["baselines"] if rows else {},
        "chosen": {k: best[k] for k in ("inputs", "dropout", "learning_rate", "best_epoch")},
    }
    return json.dumps(json_safe(rec), sort_keys=True)


def _print_fit(doc: dict, out: Path, report: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    unit = doc["unit"]
    if doc["selection"]:
        t = Table(title=f"grouped {doc['folds']}-fold CV, {doc['n_flights']} flights")
        for c in ("inputs", "dropout", "lr", "epoch", f"mean MSE ({unit}²)",
                  f"mean RMSE ({unit})", "s"):
            t.add_column(c, justify="right")
        for r in doc["selection"]:
            t.add_row(
                r["inputs"],
                str(r["dropout"]),
                f"{r['learning_rate']:g}",
                str(r["best_epoch"]),
                f"{r['mean_mse']:.4g}",
                f"{r['mean_rmse']:.4g}",
                f"{r['seconds']:.0f}",
            )
        console.print(t)
    if "cv" in doc:
        cv = doc["cv"]
        ch = doc["chosen"]
        console.print(
            f"chosen inputs {ch['inputs']}, dropout {ch['dropout']}, lr "
            f"{ch['learning_rate']:g}, {ch['epochs']} epochs: "
            f"CV next_step_rmse {cv['next_step_rmse']:.4g} {unit} "
            f"(persistence {cv['baselines']['persistence']['next_step_rmse']:.4g}, "
            f"linear_trend {cv['baselines']['linear_trend']['next_step_rmse']:.4g})"
        )
    console.print(f"wall time {doc['seconds']:.0f} s on {doc['devices']} device(s)")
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
    result["model_inputs"] = predictor.config.inputs or "paper"
    result["model_trained_on"] = predictor.config.trained_on
    if plot is not None:
        predicted_vs_measured(w, pred, plot)
    if as_json:
        echo_json(result)
        return
    unit = result["unit"]
    typer.echo(
        f"{result['n_flights']} flights, {result['n_windows']} windows, signal {result['signal']}"
    )
    typer.echo(f"model {result['model']}: inputs {result['model_inputs']}, "
               f"{predictor.config.epochs} epochs, trained on {predictor.config.trained_on or '?'}")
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
