"""How an agent's depleted missions ended (issue 14): where it flew in its last steps, at what
speed and with what command, and the survivors it had left.

    python benchmarks/depleted_missions.py eahrl-governor E4 500
    python benchmarks/depleted_missions.py runs/gov_prune E4 500   # a run directory

The orbits that ``turn_cap`` ends show as a constant full turn at ~10 m/s with positions
circling one survivor 18-20 m away; a drone stuck at rest shows speed 0 and a brake.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from eahrl.agents.loading import load_agent, load_pretrained
from eahrl.evaluation import mission_keys
from eahrl.rollout import rollout
from eahrl.sim.scenarios import load_scenario


def main(agent: str, env: str, n: int, shown: int = 4, last: int = 30) -> None:
    params = load_scenario(env).to_params()
    is_run = (Path(agent) / "checkpoints").is_dir()
    policy = (load_agent(Path(agent)) if is_run else load_pretrained(agent))[0]
    final, infos = rollout(policy, params, mission_keys(0, n))
    pos, speed = np.asarray(infos["position"]), np.asarray(infos["speed_mps"])
    action = np.asarray(infos["action"])
    depleted = np.nonzero(np.asarray(final.battery_wh) <= 1e-6)[0]
    print(f"{agent} on {env}: {len(depleted)} of {n} missions depleted: {depleted.tolist()}")
    for m in depleted[:shown]:
        steps = int(np.asarray(final.step[m]))
        served = np.asarray(final.served[m])
        left = np.asarray(final.targets[m])[~served & np.asarray(final.target_mask[m])]
        path = float(np.linalg.norm(np.diff(pos[:steps, m], axis=0), axis=1).sum())
        left = [[round(float(x)) for x in xy] for xy in left]
        print(f"mission {m}: {int(served.sum())} served in {steps} steps, {path:.0f} m flown; "
              f"left: {left}")
        for t in range(max(0, steps - last), steps, 3):
            at = [round(float(x), 1) for x in pos[t, m]]
            command = [round(float(x), 2) for x in action[t, m]]
            print(f"  step {t}: at {at}, {speed[t, m]:.1f} m/s, command {command}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
