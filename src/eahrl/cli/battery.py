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
    from eahrl.battery import fit as bf
    from eahrl.battery.progress import FitProgress

    # Every option and output path is checked before any work: a refusal costs a second, not
    # the training.
    options = _fit_options(
        grid=grid, cv=cv, final=final, inputs=inputs, epochs=epochs, patience=patience,
        folds=folds, stride=stride, dt=dt, dropout=dropout, learning_rate=learning_rate,
        hidden=hidden, seed=seed, relative_history=relative_history, drop_feature=drop_feature,
    )
    report = report or out.with_suffix(".json")
    plot = plot or out.with_name(out.stem + "_curves.png")
    cv_plot = cv_plot or out.with_name(out.stem + "_cv_fig4.png")
    check_outputs(
        {
            "--out": out if final else None,
            "--report": report,
            "--plot": plot if options.with_cv else None,
            "--cv-plot": cv_plot if options.with_cv else None,
        }
    )
    started = time.perf_counter()
    devices = bf.use_all_cpu_cores()
    w, fmt = _windows(data, fmt, columns, dt)
    if options.with_cv:
        _check_folds(w, data, folds, stride)
    try:
        result = bf.fit_predictor(
            w, options, FitProgress(quiet=quiet, unit=w.unit), data=data, fmt=fmt,
            command=command_line(), devices=devices, started=started,
        )
    except ValueError as exc:
        fail(f"{data}: {exc}")
    doc = bf.write_fit(result, report, model=out, plot=plot, cv_plot=cv_plot)
    if as_json:
        echo_json(doc)
        return
    _print_fit(doc, out, report)


def _fit_options(*, grid: bool, cv: bool, final: bool, inputs: str, epochs: int, patience: int,
                 folds: int, stride: int | None, dt: float, dropout: float | None,
                 learning_rate: float | None, hidden: int, seed: int,
                 relative_history: bool | None, drop_feature: list[str] | None):
    """The options of `fit`, checked (one error line on the first that is wrong), as the
    :class:`~eahrl.battery.fit.FitOptions` they give."""
    from eahrl.battery.features import INPUT_CONFIGS, INPUTS
    from eahrl.battery.fit import PAPER_DROPOUT, PAPER_LEARNING_RATE, FitOptions

    if grid:
        _refuse_what_the_grid_sets(cv, dropout, learning_rate)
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
    return FitOptions(
        grid=grid, cv=cv, final=final, inputs=inputs, epochs=epochs, patience=patience,
        folds=folds, stride=stride, dropout=dropout, learning_rate=learning_rate,
        hidden=hidden, seed=seed, relative_history=relative_history, drop_features=drop,
    )


def _refuse_what_the_grid_sets(cv: bool, dropout: float | None,
                               learning_rate: float | None) -> None:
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


def _check_folds(w, data: Path, folds: int, stride: int | None) -> None:
    """Cross-validation needs a flight per fold, and a stride that keeps a training window."""
    n_flights = len(w.flight_ids)
    if folds > n_flights:
        fail(
            f"--folds {folds}: {data} has {n_flights} flight(s) long enough for a window, "
            "and grouped cross-validation needs at least one flight per fold"
        )
    if stride is not None and not (w.start % stride == 0).any():
        fail(f"--stride {stride}: keeps no training window of {data} ({len(w)} windows)")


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
