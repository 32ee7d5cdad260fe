"""The README's compact tables of a reproduction, from its table5.csv and table6.csv.

    python benchmarks/results_summary.py results/paper

Prints two Markdown tables: Table 5's success / collision at each evaluation point beside the
paper's, and Table 6 as success / collision / depletion per environment (the paper's success
/ collision in brackets) with energy per delivery over the planner's. Means over seeds; the
intervals are in the reproduction's own table5.md and table6.md.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from eahrl.experiments.protocol import TEST_ENVS, label


def _read(path: Path, column: str) -> tuple[list[str], dict, list[str]]:
    """A table's algorithms in order, its rows by (metric, ``column``, algo), and the
    header and rule of a Markdown table with one column per algorithm."""
    with path.open() as f:
        rows = list(csv.DictReader(f))
    algos = list(dict.fromkeys(r["algo"] for r in rows))
    cell = {(r["metric"], r[column], r["algo"]): r for r in rows}
    lines = [f"| {'episodes' if column == 'episodes' else column} | "
             + " | ".join(label(a) for a in algos) + " |", "| --- |" + " --- |" * len(algos)]
    return algos, cell, lines


def _paper(success: dict, collision: dict) -> str:
    return "" if success["paper"] == "n/a" else f" ({success['paper']} / {collision['paper']})"


def _pct(value: str) -> str:
    return "n/a" if value == "nan" else f"{100 * float(value):.1f}"


def table5(out: Path) -> str:
    algos, cell, lines = _read(out / "table5.csv", "episodes")
    for point in dict.fromkeys(point for _, point, _ in cell):
        cells = []
        for algo in algos:
            s, c = cell[("success_rate", point, algo)], cell[("collision_rate", point, algo)]
            cells.append(f"{_pct(s['mean'])} / {_pct(c['mean'])}{_paper(s, c)}")
        lines.append(f"| {int(point):,} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table6(out: Path) -> str:
    algos, cell, lines = _read(out / "table6.csv", "env")
    for env in TEST_ENVS:
        cells = []
        for algo in algos:
            s, c = cell[("success_rate", env, algo)], cell[("collision_rate", env, algo)]
            text = f"{_pct(s['mean'])} / {_pct(c['mean'])}"
            if algo != "planner":
                d = cell[("depletion_rate", env, algo)]
                energy = cell[("energy_vs_planner", env, algo)]["mean"]
                ratio = "n/a" if energy == "nan" else f"{float(energy):.2f}×"
                text += f" / {_pct(d['mean'])}{_paper(s, c)}; {ratio}"
            cells.append(text)
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    folder = Path(sys.argv[1])
    print("Table 5: success / collision in percent on `train` (the paper's in brackets)\n")
    print(table5(folder))
    print("\nTable 6: success / collision / depletion in percent (the paper's success / "
          "collision in brackets); energy per delivery over the planner's\n")
    print(table6(folder))
