"""Which missions of a scenario the planner finds no fitting plan for, and how those end.

    python benchmarks/planner_feasibility.py SCENARIO --episodes 100 --out OUT.json

For each seeded mission (seeds 0 .. N-1, as ``eahrl evaluate --seed 0``) it plans at reset and
records whether the plan fits the battery (``Plan.feasible``: some order with recharges fits
every trip with the planner's margins), then flies the planner on the same missions and
crosses the two: a failure among the fitting plans would be the planner's own fault, a failure
among the others the wind's (or the scenario's). Writes the counts and each mission's row.
"""

from __future__ import annotations

import argparse

import numpy as np

from eahrl import io
from eahrl.evaluation import mission_keys
from eahrl.planner.plan import plan_mission
from eahrl.policies import PLANNER
from eahrl.rollout import rollout
from eahrl.sim import core
from eahrl.sim.scenarios import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scenario", help="a preset or a TOML scenario file")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    params = scenario.to_params()
    keys = mission_keys(0, args.episodes)
    final, _ = rollout(PLANNER, params, keys)
    served = np.asarray(final.served & final.target_mask).sum(axis=1)
    wanted = np.asarray(final.target_mask).sum(axis=1)
    rows = []
    for i in range(args.episodes):
        _, state = core.reset(keys[i], params)
        plan = plan_mission(state, params)
        rows.append({"seed": i, "plan_fits_battery": bool(plan.feasible),
                     "success": bool(served[i] == wanted[i]),
                     "planned_energy_wh": float(plan.energy_wh),
                     "steady_wind_mps": float(np.linalg.norm(np.asarray(state.wind_steady)))})
    fits = [r for r in rows if r["plan_fits_battery"]]
    others = [r for r in rows if not r["plan_fits_battery"]]
    report = {
        "scenario": scenario.name, "episodes": args.episodes,
        "plans_that_fit": len(fits),
        "failures_with_a_fitting_plan": sum(not r["success"] for r in fits),
        "plans_that_do_not_fit": len(others),
        "failures_without_one": sum(not r["success"] for r in others),
        "missions": rows,
        "command": f"python benchmarks/planner_feasibility.py {args.scenario} "
                   f"--episodes {args.episodes} --out {args.out}",
    }
    io.write_json(args.out, report)
    print({k: v for k, v in report.items() if k != "missions"})


if __name__ == "__main__":
    main()
