"""The speed profile along a waypoint path: how fast the drone may pass each waypoint.

The simulator flies one straight segment per step, so a step that spans a corner cuts it, and
a turn sharper than the yaw limit (30 degrees per step) swings wide. Both errors shrink with the
step length, which is the speed. Each waypoint therefore gets a corner speed: the largest step
length s whose chord, over the path within s/2 either side of the waypoint, strays at most
``CUT_TOLERANCE_M`` from the path (a chord across total turn T strays at most
(s/2) sin(T/2)), and, where that turn exceeds what one step can steer, a crawl speed. A
backward pass then caps each waypoint by what braking at ``PLAN_DECEL_MPS2`` (below the
simulator's 2 m/s^2, for slack) allows before the next one. All NumPy, on the host.
"""

from __future__ import annotations

import numpy as np

CUT_TOLERANCE_M = 1.0  # most a chord may stray from the path (the inflation is 3.5 m)
STEER_PER_STEP_RAD = np.deg2rad(27.0)  # turn one step may take at speed (limit is 30 deg)
CRAWL_MPS = 2.0  # corner speed where the path turns more than one step can steer
PLAN_DECEL_MPS2 = 1.8  # braking the profile assumes (the simulator allows 2 m/s^2)
SPEED_GRID = np.arange(0.5, 20.01, 0.25)


def turn_angles(points: np.ndarray) -> np.ndarray:
    """[P] absolute heading change at each waypoint (0 at both ends)."""
    d = np.diff(points, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
    return np.concatenate([[0.0], turn, [0.0]])


def corner_speeds(points: np.ndarray) -> np.ndarray:
    """[P] the fastest each waypoint may be passed (m/s), before the braking pass."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=-1))])
    turn = turn_angles(points)
    apart = np.abs(arc[:, None] - arc[None, :])  # [P, P]
    # total[g, i]: turn within half a step of waypoint i for step length SPEED_GRID[g].
    within = apart[None, :, :] <= SPEED_GRID[:, None, None] / 2
    total = within.astype(float) @ turn
    stray = SPEED_GRID[:, None] / 2 * np.sin(np.minimum(total, np.pi) / 2)
    ok = (stray <= CUT_TOLERANCE_M) & ((total <= STEER_PER_STEP_RAD)
                                       | (SPEED_GRID[:, None] <= CRAWL_MPS))
    # ok is monotone in speed (more path falls within a longer step); take the last True.
    fastest = np.where(ok.any(axis=0), SPEED_GRID[::-1][np.argmax(ok[::-1], axis=0)],
                       SPEED_GRID[0])
    return fastest


def speed_profile(points: np.ndarray, cruise_mps: np.ndarray) -> np.ndarray:
    """[P] speed limit at each waypoint: corners, the cruise speed of both adjacent segments,
    and braking for every later limit.

    cruise_mps: [P], the cruise speed of the segment that ends at each waypoint (entry 0
    unused).
    """
    n = len(points)
    limit = corner_speeds(points)
    cruise = np.asarray(cruise_mps, float)
    limit = np.minimum(limit, cruise)
    limit[:-1] = np.minimum(limit[:-1], cruise[1:])
    length = np.linalg.norm(np.diff(points, axis=0), axis=-1)
    for i in range(n - 2, -1, -1):
        limit[i] = min(limit[i], np.sqrt(limit[i + 1] ** 2 + 2 * PLAN_DECEL_MPS2 * length[i]))
    return limit
