"""Figures of the battery predictor: validation curves per setting (paper Fig. 3) and predicted
against measured battery signal over flights (paper Fig. 4). Written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eahrl.battery.features import Windows
from eahrl.io import atomic_path


def _save(fig, path: str | Path) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def validation_curves(rows: list[dict], unit: str, path: str | Path) -> None:
    """Mean validation RMSE over the folds against epoch, one line per candidate."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for r in rows:
        curve = np.sqrt(np.asarray(r["val_curve"]))
        ax.plot(
            np.arange(1, len(curve) + 1),
            curve,
            label=f"{r.get('inputs', 'paper')}, dropout {r['dropout']}, lr {r['learning_rate']:g}",
        )
    ax.set_xlabel("epoch")
    ax.set_ylabel(f"validation RMSE ({unit}), mean over folds")
    ax.set_title("Validation loss per candidate (CV grouped by flight)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def predicted_vs_measured(
    w: Windows, predictions: np.ndarray, path: str | Path, max_flights: int = 6
) -> None:
    """Measured and predicted next-step battery signal over each flight (up to ``max_flights``)."""
    plt = _plt()
    groups = list(range(min(len(w.flight_ids), max_flights)))
    fig, axes = plt.subplots(len(groups), 1, figsize=(8, 2.0 * len(groups) + 0.6), squeeze=False)
    for ax, g in zip(axes[:, 0], groups, strict=True):
        m = w.group == g
        t = w.start[m] * w.dt
        ax.plot(t, w.y[m], lw=1, color="k", label="measured")
        ax.plot(t, predictions[m], lw=1, color="tab:orange", label="predicted (next step)")
        ax.set_ylabel(w.unit)
        ax.set_title(f"flight {w.flight_ids[g]}", fontsize=9)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time in the segment (s)")
    fig.tight_layout()
    _save(fig, path)
