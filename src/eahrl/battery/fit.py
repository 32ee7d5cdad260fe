"""Fitting a predictor end to end, what ``eahrl battery fit`` runs: choose the inputs by
grouped cross-validation, optionally the Table 4 setting, then train the final model and write
it with its report (JSON) and figures.

From Python, without the command line::

    from eahrl.battery import prepare
    from eahrl.battery.fit import FitOptions, fit_predictor, write_fit
    from eahrl.battery.progress import FitProgress
    from eahrl.telemetry import load

    windows = prepare(load("data/m100", "m100"), dt=1.0)
    fit = fit_predictor(windows, FitOptions(hidden=16, epochs=10, folds=3),
                        FitProgress(unit=windows.unit),  # progress lines on stderr
                        data="data/m100", fmt="m100")
    report = write_fit(fit, "m100_fit.json", model="m100.msgpack")
    fit.predictor  # the trained Predictor; report["cv"]: its out-of-fold errors

The training itself (stacked folds, early stopping, the grid) is :mod:`eahrl.battery.train`'s;
this module chooses which stages run, in which order, with which settings, announces each,
and assembles what they found into one report.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from eahrl.battery import train as tr
from eahrl.battery.features import DEFAULT_INPUTS, INPUT_CONFIGS, Windows
from eahrl.battery.model import Predictor, save
from eahrl.battery.progress import FitProgress, fmt_seconds, plan_line
from eahrl.energy.calibration import write_json
from eahrl.io import json_safe

#: The paper's chosen setting (Table 4), what a fit without the grid trains unless told
#: otherwise.
PAPER_DROPOUT, PAPER_LEARNING_RATE = 0.5, 1e-3
#: Mini-batch size of every fit (the paper's).
BATCH_SIZE = 128
#: What the report keeps of each cross-validated row (the rest: curves, predictions).
ROW_KEYS = ("inputs", "relative_history", "dropped_features", "dropout", "learning_rate",
            "batch_size", "best_epoch", "epochs_run", "mean_mse", "mean_rmse", "fold_rmse",
            "seconds")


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


@dataclass(frozen=True)
class FitOptions:
    """What a fit trains (the options of ``eahrl battery fit``, already checked).

    ``grid``: the Table 4 grid on the inputs CV chose (it sets dropout and learning rate).
    ``cv``: without the grid, cross-validate (choose the inputs and the epoch count); else train
    on all but one of ``folds`` folds of flights, stopped early on that fold (with
    ``patience = 0``: on every flight for ``epochs``). ``final``: train the final model.
    ``inputs``: ``"auto"`` (chosen by CV; without CV :data:`DEFAULT_INPUTS`) or a name of
    :data:`~eahrl.battery.features.INPUT_CONFIGS`; ``relative_history`` or ``drop_features``
    given: one custom configuration instead. ``stride``: None picks one
    (:func:`~eahrl.battery.train.auto_stride`).
    """

    grid: bool = False
    cv: bool = True
    final: bool = True
    inputs: str = "auto"
    epochs: int = 50
    patience: int = tr.PATIENCE
    folds: int = 5
    stride: int | None = None
    dropout: float = PAPER_DROPOUT
    learning_rate: float = PAPER_LEARNING_RATE
    hidden: int = 128
    seed: int = 0
    relative_history: bool | None = None
    drop_features: tuple[str, ...] = ()

    @property
    def with_cv(self) -> bool:
        return self.grid or self.cv

    @property
    def custom(self) -> bool:
        return self.relative_history is not None or bool(self.drop_features)

    def input_names(self) -> list[str]:
        """The input configurations the fit tries (one without CV)."""
        if self.custom:
            return ["custom"]
        if self.inputs == "auto":
            return list(INPUT_CONFIGS) if self.with_cv else [DEFAULT_INPUTS]
        return [self.inputs]

    def custom_inputs(self) -> dict:
        """The custom configuration as the training functions take it (empty: a named one)."""
        if not self.custom:
            return {}
        return {"relative": bool(self.relative_history), "drop": self.drop_features}


@dataclass
class Fit:
    """What :func:`fit_predictor` found: the model (None without ``final``), the report so far,
    the rows of the chosen stage (``rows``: the grid, or the chosen CV row), every row
    cross-validated (``selection``) and the chosen one (``best``)."""

    windows: Windows
    predictor: Predictor | None
    report: dict
    rows: list[dict] = field(default_factory=list)
    selection: list[dict] = field(default_factory=list)
    best: dict = field(default_factory=dict)
    started: float = 0.0
    progress: FitProgress | None = None


def fit_predictor(
    w: Windows,
    options: FitOptions = FitOptions(),
    progress: FitProgress | None = None,
    *,
    data: str | Path = "",
    fmt: str = "",
    command: str = "",
    devices: int | None = None,
    started: float | None = None,
) -> Fit:
    """Cross-validate (grouped by flight), choose the inputs, the setting and the epoch count,
    and train the final model, as ``options`` say. ``data``, ``fmt`` and ``command`` are
    provenance for the report and the model file; ``devices`` the JAX devices the fits split
    over (default: all there are); ``started``: ``time.perf_counter()`` when reading the data
    began, so the report's times count it. Raises ``ValueError`` on data the training cannot
    use. Write the result with :func:`write_fit`."""
    if started is None:
        started = time.perf_counter()
    if devices is None:
        import jax

        devices = len(jax.devices())
    progress = progress or FitProgress(quiet=True, unit=w.unit)
    stages = _Stages(w, options, progress, devices)
    timing = {"read_s": time.perf_counter() - started}
    progress.announce(
        f"{len(w.flight_ids)} flights, {len(w)} windows of {w.signal_kind} ({w.unit}) at "
        f"{w.dt:g} s, {devices} JAX device(s), read in "
        f"{fmt_seconds(time.perf_counter() - started)}"
    )
    report = _report_header(w, options, stages.stride, devices, data, fmt, command)
    fit = Fit(w, None, report, started=started, progress=progress, best={
        "dropout": options.dropout, "learning_rate": options.learning_rate,
        "inputs": report["inputs_tried"][0],
    })
    if options.with_cv:
        _choose(fit, stages, timing)
        report["cv_seconds"] = time.perf_counter() - started
    timing["cv_s"] = time.perf_counter() - started - timing["read_s"]
    t_final = time.perf_counter()
    if options.final:
        trained_on = f"{fmt}:{Path(data).name}" if data else ""
        fit.predictor = stages.final(fit, trained_on, command)
        timing["final_s"] = time.perf_counter() - t_final
    report["timing"] = timing
    return fit


def _report_header(w: Windows, o: FitOptions, stride: int, devices: int, data, fmt: str,
                   command: str) -> dict:
    return {
        "data": str(data),
        "format": fmt,
        "unit": w.unit,
        "signal": w.signal_kind,
        "dt_s": w.dt,
        "window": int(w.x.shape[1]),
        "n_flights": len(w.flight_ids),
        "n_windows": len(w),
        "folds": o.folds,
        "epochs": o.epochs,
        "patience": o.patience,
        "cv_train_stride": stride,
        "devices": devices,
        "inputs_tried": o.input_names(),
        "command": command,
    }


def _choose(fit: Fit, stages: _Stages, timing: dict) -> None:
    """CV of the input configurations, then (``grid``) the other Table 4 settings on the
    chosen ones; fills ``fit.rows``, ``fit.selection``, ``fit.best``."""
    o = stages.options
    sel = stages.cross_validate()
    fit.selection = list(sel["rows"])
    timing["cv_training_s"] = sel["train_seconds"]
    chosen = sel["rows"][sel["best"]]
    fit.best, fit.rows = chosen, [chosen]
    stages.progress.say_folds(fit.windows, o.folds, o.seed, sel["rows"])
    stages.progress.say(f"inputs chosen by CV: {chosen['inputs']}")
    if o.grid:
        g = stages.grid(chosen)
        fit.rows = g["rows"]
        fit.best = fit.rows[g["best"]]
        fit.selection += [r for r in fit.rows if r is not chosen]
        fit.report["grid_seconds"] = g["seconds"]


class _Stages:
    """The training stages of one fit, each announced (what it trains, the time it expects)
    before it starts."""

    def __init__(self, w: Windows, options: FitOptions, progress: FitProgress, devices: int):
        self.w, self.options, self.progress, self.devices = w, options, progress, devices
        o = options
        self.n_fold_train = int(round(len(w) * (o.folds - 1) / o.folds))
        self.stride = o.stride or tr.auto_stride(self.n_fold_train)
        # The grid starts from the paper's setting, which the input CV has already trained.
        self.first = ((PAPER_DROPOUT, PAPER_LEARNING_RATE) if o.grid
                      else (o.dropout, o.learning_rate))

    def plan(self, what: str, n_models: int, n_windows: int, epochs: int | None = None,
             stop: bool = True) -> None:
        o = self.options
        self.progress.announce(plan_line(
            what, n_models, n_windows, self.stride, o.epochs if epochs is None else epochs,
            patience=o.patience, hidden=o.hidden, devices=self.devices, stop=stop,
        ))

    def cross_validate(self) -> dict:
        o, names = self.options, self.options.input_names()
        d0, lr0 = self.first
        self.plan(f"grouped {o.folds}-fold CV of {len(names)} input configuration(s) "
                  f"({', '.join(names)}) at dropout {d0:g}, lr {lr0:g}",
                  o.folds * len(names), self.n_fold_train)
        self.progress.stage("cv", tuple(names))
        return tr.cross_validate(
            self.w, d0, lr0, n_folds=o.folds, epochs=o.epochs, batch_size=BATCH_SIZE,
            stride=self.stride, seed=o.seed, progress=self.progress, hidden=o.hidden,
            inputs=names, patience=o.patience, **o.custom_inputs(),
        )

    def grid(self, chosen: dict) -> dict:
        o = self.options
        todo = len(tr.GRID) - 1
        self.plan(f"Table 4 grid on inputs {chosen['inputs']}: {todo} more settings x "
                  f"{o.folds} folds", o.folds * todo, self.n_fold_train)
        self.progress.stage("grid", tuple(f"{d:g}/{lr:g}" for d, lr in tr.GRID
                                          if (d, lr) != self.first))
        return tr.grid_search(
            self.w, tr.GRID, o.folds, o.epochs, BATCH_SIZE, self.stride, o.seed, self.progress,
            hidden=o.hidden, inputs=chosen["inputs"], patience=o.patience,
            done={self.first: chosen}, **o.custom_inputs(),
        )

    def final(self, fit: Fit, trained_on: str, command: str) -> Predictor:
        o, w, best = self.options, self.w, fit.best
        n_epochs = int(best.get("best_epoch", o.epochs)) if o.with_cv else o.epochs
        selection = selection_record(fit.report, fit.selection, best) if o.with_cv else ""
        if o.with_cv:
            self.plan(f"final model on all {len(w.flight_ids)} flights, {best['inputs']}, "
                      f"dropout {best['dropout']:g}, lr {best['learning_rate']:g}, "
                      f"{n_epochs} epochs (the count CV chose)", 1, len(w), n_epochs, False)
        elif o.patience:
            self.plan(f"model on {o.folds - 1} of {o.folds} folds of flights, {best['inputs']}, "
                      "stopped early on the remaining fold", 1, self.n_fold_train)
        else:
            self.plan(f"model on all {len(w.flight_ids)} flights, {best['inputs']}, "
                      f"{o.epochs} epochs", 1, len(w), o.epochs, False)
        self.progress.stage("final", ("held-out fold",) if not o.with_cv and o.patience else ())
        return tr.fit_final(
            w, best["dropout"], best["learning_rate"], n_epochs, BATCH_SIZE, o.seed,
            self.progress, trained_on=trained_on, command=command, hidden=o.hidden,
            inputs=best["inputs"], stride=self.stride,
            holdout_folds=0 if o.with_cv else o.folds, patience=o.patience,
            selection=selection, **o.custom_inputs(),
        )


def selection_record(report: dict, rows: list[dict], best: dict) -> str:
    """What the model file keeps of how it was chosen (JSON text, see
    :func:`eahrl.battery.model.selection`)."""
    rec = {
        "method": f"grouped {report['folds']}-fold CV by flight",
        "data": report["data"],
        "n_flights": report["n_flights"],
        "n_windows": report["n_windows"],
        "cv_train_stride": report["cv_train_stride"],
        "patience": report["patience"],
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


def write_fit(
    fit: Fit,
    report: str | Path,
    *,
    model: str | Path | None = None,
    plot: str | Path | None = None,
    cv_plot: str | Path | None = None,
) -> dict:
    """Write what :func:`fit_predictor` found: the model to ``model`` (when there is one and a
    path), the validation curves (paper Fig. 3) to ``plot`` and the chosen setting's
    out-of-fold predictions (Fig. 4) to ``cv_plot`` (when cross-validated and given), the
    report to ``report`` (JSON). Returns the report."""
    from eahrl.battery.plots import predicted_vs_measured, validation_curves

    saved = fit.predictor is not None and model is not None
    if saved:
        save(fit.predictor, model)
    doc = _complete_report(fit, model if saved else None)
    t_figures = time.perf_counter()
    if fit.rows:
        if plot is not None:
            validation_curves(fit.selection, fit.windows.unit, plot)
        if cv_plot is not None:
            predicted_vs_measured(fit.windows, fit.best["oof"], cv_plot)
    doc["timing"]["figures_s"] = time.perf_counter() - t_figures
    write_json(doc, report)
    if fit.progress is not None:
        fit.progress.say(f"done in {fmt_seconds(doc['seconds'])}")
    return doc


def _complete_report(fit: Fit, model: str | Path | None) -> dict:
    """The report with the rows, the choice, its CV metrics and curves beside Table 4."""
    doc, best = fit.report, fit.best
    doc["seconds"] = time.perf_counter() - fit.started
    doc["model"] = str(model) if model is not None else None
    doc["grid"] = [{k: r[k] for k in ROW_KEYS if k in r} for r in fit.rows]
    doc["selection"] = [
        {**{k: r[k] for k in ROW_KEYS if k in r}, "cv": r["cv"]} for r in fit.selection
    ]
    doc["chosen"] = {
        "inputs": best["inputs"],
        "dropout": best["dropout"],
        "learning_rate": best["learning_rate"],
        "epochs": (fit.predictor.config.epochs if fit.predictor is not None
                   else best.get("best_epoch")),
    }
    if fit.rows:
        doc["cv"] = best["cv"]
        doc["curves"] = {
            f"{r['inputs']} {r['dropout']}/{r['learning_rate']:g}": r["val_curve"]
            for r in fit.selection
        }
        table4 = ("dropout", "learning_rate", "batch_size", "mean_mse", "mean_rmse")
        doc["paper_table4"] = [dict(zip(table4, r, strict=True)) for r in tr.PAPER_TABLE4]
    return doc
