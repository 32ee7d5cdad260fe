"""Each fix for the family of missions, measured on the same seeded missions.

    python benchmarks/family_fixes.py OUT.json --episodes 1000 --seed 100000 \\
        AGENT[:FIELD=VALUE,...] [AGENT[:...] ...]

Every AGENT (a shipped agent's name or an exported folder, with optional flight settings
after a colon, as ``--fly-with`` takes them) flies the same ``--episodes`` missions of the
``family`` preset from ``--seed``; the planner flies them once, and every row's energy is set
against its. Writes OUT.json (one row per AGENT: success, collisions, depletions, timeouts,
energy against the planner, the diagnosis of why missions ended, and the record of each failed
mission, with its upper level's last decisions) and prints a Markdown
table. About 1-2 minutes per row on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from eahrl import io
from eahrl.agents.loading import load_pretrained
from eahrl.evaluation import summarise
from eahrl.family_evaluation import diagnosis, fly_family, mission_records
from eahrl.policies import get_policy
from eahrl.sim.family import load_family


def row(label: str, agent: dict, planner: dict, seed: int, wall_s: float) -> dict:
    mine, theirs = summarise(agent), summarise(planner)
    records = mission_records(agent, planner, seed)
    return {"agent": label, "episodes": mine["episodes"],
            "success_rate": mine["success_rate"], "collision_rate": mine["collision_rate"],
            "depletion_rate": mine["depletion_rate"], "timeout_rate": mine["timeout_rate"],
            "recharges": mine["recharge_count"],
            "energy_ratio": mine["energy_per_delivery_wh"] / theirs["energy_per_delivery_wh"],
            "diagnosis": diagnosis(records),
            "failures": [r for r in records if r["end"] != "success"],
            "wall_s": round(wall_s, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("agents", nargs="+")
    parser.add_argument("--family", default="family")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=100_000)
    args = parser.parse_args()
    family = load_family(args.family)
    planner = fly_family(get_policy("planner"), family, args.episodes, args.seed)
    rows = []
    for spec in args.agents:
        name, _, settings = spec.partition(":")
        fly_with = tuple(s for s in settings.split(",") if s)
        policy = load_pretrained(name, fly_with=fly_with)[0]
        started = time.perf_counter()
        agent = fly_family(policy, family, args.episodes, args.seed)
        rows.append(row(spec, agent, planner, args.seed, time.perf_counter() - started))
        io.write_json(args.out, io.json_safe({"family": family.name, "seed": args.seed,
                                              "rows": rows}))
    print("| agent | success % | collisions % | depletions % | timeouts % | energy / planner |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['agent']} | {100 * r['success_rate']:.1f} | {100 * r['collision_rate']:.1f} "
              f"| {100 * r['depletion_rate']:.1f} | {100 * r['timeout_rate']:.1f} "
              f"| {r['energy_ratio']:.2f} |")


if __name__ == "__main__":
    main()
