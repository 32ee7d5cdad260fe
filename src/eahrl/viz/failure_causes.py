"""Why missions ended: per environment, a stacked bar per algorithm of its end causes.

    fig = failure_causes_figure({"E1": {"eahrl": {"success": 0.9, "obstacle": 0.05, ...},
                                        "planner": None}}, labels={"eahrl": "EA-HRL"})

A bar's segments are the shares of :data:`eahrl.evaluation.END_CAUSES` (success, obstacle,
boundary, depletion, timeout), bottom to top; a ``None`` entry (no end causes recorded, e.g.
an evaluation written before they were) is drawn as an empty slot marked ``n/a``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from eahrl.evaluation import END_CAUSES

CAUSE_COLORS = {"success": "tab:green", "obstacle": "tab:red", "boundary": "tab:orange",
                "depletion": "tab:purple", "timeout": "tab:gray"}


def failure_causes_figure(shares: Mapping[str, Mapping[str, Mapping[str, float] | None]],
                          labels: Mapping[str, str] | None = None, title: str | None = None):
    """One panel per environment (in ``shares``' order), one stacked bar per algorithm (in
    each environment's order); ``labels`` names the algorithms on the axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or {}
    envs = list(shares)
    fig, axes = plt.subplots(1, max(len(envs), 1), figsize=(2.2 + 2.6 * max(len(envs), 1), 4.2),
                             sharey=True, squeeze=False)
    for ax, env in zip(axes[0], envs, strict=False):
        algos = list(shares[env])
        x = np.arange(len(algos))
        bottom = np.zeros(len(algos))
        for cause in END_CAUSES:
            height = np.array([(shares[env][a] or {}).get(cause) or 0.0 for a in algos])
            ax.bar(x, height, 0.7, bottom=bottom, color=CAUSE_COLORS[cause],
                   label=cause if env == envs[0] else None)
            bottom += height
        for xi, algo in zip(x, algos, strict=True):
            if shares[env][algo] is None:
                ax.text(xi, 0.02, "n/a", ha="center", fontsize=7, rotation=90)
        ax.set_xticks(x, [labels.get(a, a) for a in algos], rotation=45, ha="right",
                      fontsize=8)
        ax.set_title(env, fontsize=10)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3, axis="y")
    axes[0][0].set_ylabel("share of missions")
    fig.suptitle(title or "why the missions ended", fontsize=10, y=0.98)
    fig.legend(loc="upper center", ncol=len(END_CAUSES), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, 0.935))
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    return fig
