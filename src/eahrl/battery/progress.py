"""Progress of `eahrl battery fit`: plain lines on stderr, terminal or not.

A fit can run for minutes; with its output going to a file a progress *bar* shows nothing (rich
draws none off a terminal), so the fit reports in plain lines wherever stderr goes: what it is
about to train and the time it expects, then one line per epoch (epoch k of n, training loss,
held-out RMSE of each candidate, seconds per epoch, ETA), then the folds' results (fold k of n).
stdout stays free for ``--json``.

The expected time printed before a stage starts is a worst case (every epoch run) from a rate
measured on the project's 2-core development machine (:data:`WINDOWS_PER_S`); from the first
epochs on, the ETA uses the measured epoch time instead.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import TextIO

from eahrl.battery.features import Windows
from eahrl.battery.train import EpochInfo, fold_masks

#: Training windows per second and CPU core at 128 units, window 20, batch 128 (the paper's
#: network): measured on the 2-core development machine (one core, the other one busy; 6675
#: windows an epoch in 8.0 s). Cost grows about with the square of the width.
WINDOWS_PER_S = 830.0
#: Compiling the stacked epoch program (seconds, measured there as well: 14 s at 128 units).
COMPILE_S = 15.0


def fmt_seconds(s: float) -> str:
    s = max(0.0, float(s))
    if s < 60:
        return f"{s:.0f} s"
    m, sec = divmod(int(round(s)), 60)
    if m < 60:
        return f"{m}:{sec:02d} min"
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{sec:02d} h"


#: Where early stopping ended on the shipped data sets (Crazyflie, M100: 5-10 epochs at the
#: defaults); used for the typical figure printed before a stage starts.
TYPICAL_EPOCHS = 10


def expected_seconds(
    n_models: int, windows_per_epoch: int, epochs: int, hidden: int = 128, devices: int = 1
) -> float:
    """Worst-case wall time of a stage (all ``epochs``), at :data:`WINDOWS_PER_S`."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    rate = WINDOWS_PER_S * max(1, min(devices, cores)) * (128.0 / max(hidden, 8)) ** 2
    return COMPILE_S + n_models * windows_per_epoch * epochs / rate


def plan_line(
    what: str,
    n_models: int,
    n_windows: int,
    stride: int,
    epochs: int,
    *,
    patience: int,
    hidden: int,
    devices: int,
    stop: bool = True,
) -> str:
    """The line announcing a stage: what it trains, how much an epoch, and the time to expect
    (typical and worst case when it may stop early; ``stop=False``: it runs every epoch)."""
    per_epoch = max(1, n_windows // stride)
    worst = expected_seconds(n_models, per_epoch, epochs, hidden, devices)
    typical = expected_seconds(n_models, per_epoch, min(epochs, TYPICAL_EPOCHS), hidden, devices)
    stops = stop and patience and epochs > TYPICAL_EPOCHS
    return (
        f"{what}: {n_models} model(s) trained together, ~{per_epoch} windows each an epoch "
        f"(stride {stride}), {'at most ' if stop and patience else ''}{epochs} epochs"
        + (f", stopping after {patience} without clear improvement" if stop and patience
           else "")
        + "; expected "
        + (f"about {fmt_seconds(typical)} if it stops near epoch {TYPICAL_EPOCHS}, "
           f"at most {fmt_seconds(worst)}" if stops else f"about {fmt_seconds(worst)}")
        + " (at the rate measured on one core of the 2-core development machine)"
    )


class FitProgress:
    """Callable with :class:`~eahrl.battery.train.EpochInfo`; prints one line per epoch."""

    def __init__(self, stream: TextIO | None = None, quiet: bool = False, unit: str = "") -> None:
        self.stream = stream
        self.quiet = quiet
        self.unit = unit
        self.stage_name = ""
        self.labels: tuple[str, ...] = ()
        self.pending: list[str] = []
        self.t0 = time.perf_counter()

    def say(self, text: str) -> None:
        if self.quiet:
            return
        self._flush()
        self._print(text)

    def announce(self, text: str) -> None:
        """A line about work that is about to start: printed when it starts (the training's
        start event, epoch 0), or before the next plain line; never if the work is refused
        first (the refusal stays the only line)."""
        self.pending.append(text)

    def _flush(self) -> None:
        for text in self.pending:
            self._print(text)
        self.pending.clear()

    def _print(self, text: str) -> None:
        if not self.quiet:
            print(f"battery fit: {text}", file=self.stream or sys.stderr, flush=True)

    def say_folds(self, w: Windows, n_folds: int, seed: int, rows: list[dict]) -> None:
        """One line per fold: its held-out flights and every candidate's RMSE on them; then
        one line per candidate: its out-of-fold error beside the two baselines."""
        _, val = fold_masks(w, n_folds, seed)
        for k in range(n_folds):
            n_f = len(set(w.group[val[k]].tolist()))
            vals = ", ".join(f"{r['inputs']} {r['fold_rmse'][k]:.4g}" for r in rows)
            self.say(f"cv fold {k + 1} of {n_folds} ({n_f} flights, {int(val[k].sum())} windows "
                     f"held out): RMSE [{w.unit}] {vals}")
        for r in rows:
            cv = r["cv"]
            b = cv["baselines"]
            self.say(
                f"cv {r['inputs']}: out-of-fold next-step RMSE {cv['next_step_rmse']:.4g} "
                f"{w.unit} at epoch {r['best_epoch']} (persistence "
                f"{b['persistence']['next_step_rmse']:.4g}, linear trend "
                f"{b['linear_trend']['next_step_rmse']:.4g})"
            )

    def stage(self, name: str, labels: tuple[str, ...] = ()) -> None:
        """Epoch lines that follow belong to ``name``; ``labels`` name the model groups."""
        self.stage_name = name
        self.labels = tuple(labels)

    def __call__(self, info: EpochInfo) -> None:
        if self.quiet:
            return
        self._flush()
        if info.epoch == 0:  # training set up, about to start
            return
        parts = [
            f"{self.stage_name} epoch {info.epoch}/{info.epochs}",
            f"train loss {info.train_loss:.4g}",
        ]
        if info.val_rmse:
            live = [i for i, v in enumerate(info.val_rmse) if math.isfinite(v)]
            best = min(live, key=lambda i: info.val_rmse[i]) if live else -1
            vals = []
            for i, v in enumerate(info.val_rmse):
                label = self.labels[i] if i < len(self.labels) else f"#{i + 1}"
                if not math.isfinite(v):
                    vals.append(f"{label} retired (far behind; best @{info.best_epoch[i]})")
                    continue
                mark = "*" if i == best else ""
                vals.append(f"{label} {v:.4g}{mark} (best @{info.best_epoch[i]})")
            parts.append(f"held-out RMSE [{self.unit}] " + ", ".join(vals))
        # The first epoch includes compilation; later ones are the steady rate.
        per = info.seconds if info.epoch > 1 else info.elapsed
        left = info.epochs - info.epoch
        parts.append(f"{info.seconds:.1f} s/epoch")
        parts.append(f"elapsed {fmt_seconds(info.elapsed)}")
        if info.stopping:
            parts.append(f"stopping early: no clear improvement in the last {info.stale} epochs")
        elif left and info.patience:
            soonest = min(left, max(info.patience - info.stale, 1))
            parts.append(
                f"ETA {fmt_seconds(soonest * per)} (if it stops early) to "
                f"{fmt_seconds(left * per)} (all epochs)"
            )
        elif left:
            parts.append(f"ETA {fmt_seconds(left * per)}")
        self.say(", ".join(parts))
