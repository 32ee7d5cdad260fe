"""Where in a family of missions a policy succeeds: heat maps of an ``evaluate --family`` result.

    fig = family_heatmap(result)   # result: eahrl.family_evaluation.evaluate_family(...)

One panel per bin of the initial charge; in each, obstacle count (rows) against survivor
count (columns), coloured by success rate. Each cell is written with its success %, its
depletions and collisions (``d``, ``c``, in %) and its number of missions, so a weak corner of
the family (dense, many survivors, low charge) shows at a glance. Empty cells are grey.
"""

from __future__ import annotations

import numpy as np

from eahrl.family_evaluation import BINS, bin_label


def _labels(edges: list[float], integer: bool) -> list[str]:
    return [bin_label(edges, i, integer) for i in range(BINS)]


def family_heatmap(result: dict, title: str | None = None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    edges = result["grid"]["edges"]
    success = np.full((BINS, BINS, BINS), np.nan)
    text = np.full((BINS, BINS, BINS), "", dtype=object)
    for cell in result["cells"]:
        i, j, k = cell["bin"]
        success[i, j, k] = 100 * cell["success_rate"]
        text[i, j, k] = (f"{100 * cell['success_rate']:.0f}%\n"
                         f"d{100 * cell['depletion_rate']:.0f} c{100 * cell['collision_rate']:.0f}"
                         f"\nn={cell['episodes']}")
    charge = _labels(edges["initial_charge"], False)
    fig, axes = plt.subplots(1, BINS, figsize=(3.6 * BINS + 1.2, 4.0), squeeze=False)
    cmap = matplotlib.colormaps["RdYlGn"].copy()
    cmap.set_bad("lightgrey")
    image = None
    for k, ax in enumerate(axes[0]):
        image = ax.imshow(np.ma.masked_invalid(success[:, :, k]), cmap=cmap, vmin=80, vmax=100,
                          origin="lower", aspect="auto")
        for i in range(BINS):
            for j in range(BINS):
                if text[i, j, k]:
                    ax.text(j, i, text[i, j, k], ha="center", va="center", fontsize=7.5)
        ax.set_xticks(range(BINS), _labels(edges["targets"], True))
        ax.set_yticks(range(BINS), _labels(edges["obstacles"], True) if k == 0 else [])
        ax.set_xlabel("survivors")
        if k == 0:
            ax.set_ylabel("obstacles")
        ax.set_title(f"initial charge {charge[k]}", fontsize=9)
    bar = fig.colorbar(image, ax=axes[0].tolist(), shrink=0.85)
    bar.set_label("success % (80 % and below: red)")
    overall = (f"{result['policy']} on {result['family']}: {result['episodes']} missions from "
               f"seed {result['seed']}, success {100 * result['success_rate']:.1f} %, "
               f"depletions {100 * result['depletion_rate']:.1f} %, collisions "
               f"{100 * result['collision_rate']:.1f} %")
    fig.suptitle(title or overall, fontsize=10)
    return fig
