"""The table of an agent's evaluations beside the planner's, with ratios: E1-E4, recharge,
windy, gale, dense and many_targets, as ``benchmarks/shipped_agent_eval.sh`` flies them.

    python benchmarks/agent_table.py results/shipped_eahrl_governor
    python benchmarks/agent_table.py runs/my_eval results/shipped_eahrl/planner

Reads OUT/<env>.json (``eahrl evaluate --json``) and the planner's, from OUT/planner or the
folder given second; prints the Markdown table of the README.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ENVS = ("E1", "E2", "E3", "E4", "recharge", "windy", "gale", "dense", "many_targets")


def table(out: Path, planner: Path) -> str:
    lines = ["| env | missions | success % | collisions % | depletion % | energy / delivery (Wh) "
             "| planner (Wh) | ratio | recharges / mission |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for env in ENVS:
        a = json.loads((out / f"{env}.json").read_text())
        p = json.loads((planner / f"{env}.json").read_text())
        e, pe = a.get("energy_per_delivery_wh"), p.get("energy_per_delivery_wh")
        ratio = f"{e / pe:.2f}" if e and pe else "n/a"
        lines.append(f"| {env} | {a['episodes']} | {100 * a['success_rate']:.1f} | "
                     f"{100 * a['collision_rate']:.1f} | {100 * a['depletion_rate']:.1f} | "
                     f"{e if e is None else round(e, 3)} | {round(pe, 3)} | {ratio} | "
                     f"{a['recharge_count']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    folder = Path(sys.argv[1])
    print(table(folder, Path(sys.argv[2]) if len(sys.argv) > 2 else folder / "planner"))
