"""Where an agent's extra path comes from: its delivery order or its flying (issue 14).

    python benchmarks/order_quality.py eahrl-governor E4 100

On the agent's successful missions without a recharge: the straight, centre-to-centre tour of
its own delivery order against the best order (brute force over the orders) and against a
nearest-first order, and its flown path against the straight tour of its own order.
"""

from __future__ import annotations

import itertools
import sys

import numpy as np

from eahrl.agents.loading import load_pretrained
from eahrl.evaluation import mission_keys
from eahrl.rollout import rollout
from eahrl.sim.core import reset
from eahrl.sim.scenarios import load_scenario


def tour_length(start, points, order) -> float:
    path = [start] + [points[i] for i in order]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(path, path[1:], strict=False)))


def nearest_first(start, points) -> list[int]:
    left, here, order = set(range(len(points))), start, []
    while left:
        i = min(left, key=lambda j: np.linalg.norm(points[j] - here))
        order.append(i)
        left.remove(i)
        here = points[i]
    return order


def delivery_order(points, delivered, positions) -> list[int]:
    """The targets in the order served: at each delivery step, the nearest not yet served."""
    order: list[int] = []
    for t in np.nonzero(delivered)[0]:
        d = np.linalg.norm(points - positions[t], axis=-1)
        d[order] = np.inf
        for _ in range(int(delivered[t])):
            i = int(np.argmin(d))
            order.append(i)
            d[i] = np.inf
    return order


def main(name: str, env: str, n: int) -> None:
    params = load_scenario(env).to_params()
    policy, _ = load_pretrained(name)
    keys = mission_keys(0, n)
    final, infos = rollout(policy, params, keys)
    delivered, positions = np.asarray(infos["newly_delivered"]), np.asarray(infos["position"])
    success = np.asarray(infos["is_success"]).any(0)
    own, nearest, flown = [], [], []
    for m in np.nonzero(success & (np.asarray(final.recharge_count) == 0))[0]:
        _, s = reset(keys[m], params)
        points = np.asarray(s.targets)[np.asarray(s.target_mask)]
        start = np.asarray(s.position)
        best = min(tour_length(start, points, o)
                   for o in itertools.permutations(range(len(points))))
        order = delivery_order(points, delivered[:, m], positions[:, m])
        own.append(tour_length(start, points, order) / best)
        nearest.append(tour_length(start, points, nearest_first(start, points)) / best)
        flown.append(float(final.path_length_m[m]) / tour_length(start, points, order))
    print(f"{name} on {env}: {len(own)} of {n} missions (successful, no recharge); "
          f"own order / best {np.mean(own):.3f} (median {np.median(own):.3f}); "
          f"nearest-first / best {np.mean(nearest):.3f}; "
          f"flown / straight tour of own order {np.mean(flown):.3f}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
