"""Round the corners the path takes at targets and the station.

A target counts as served anywhere within the reach radius, so the path need not pass through
its centre. A sharp corner there would force the drone to crawl (the yaw limit is 30 degrees
per step); a circular fillet tangent to both legs that passes within ``reach - margin`` of the
target can be flown several times faster, and in this power model time is energy. Fillets stay
within ``FILLET_REACH_M`` of the corner, inside the clearance the mission generator keeps
around targets and the start, so they never approach an obstacle.

A fillet replaces the corner by the vertices of its circumscribed polyline; the vertex nearest
the target carries the hold. Corners too sharp for a useful fillet (near U-turns) are kept.
"""

from __future__ import annotations

import numpy as np

from eahrl.planner.follower import NO_HOLD, POINT_HOLD
from eahrl.planner.visibility import ARC_STEP_RAD

REACH_MARGIN_M = 1.0  # the fillet passes at most reach - this from the target
FILLET_REACH_M = 8.0  # fillet ends at most this far from the corner (targets keep 12 m)
MIN_TURN_RAD = np.deg2rad(10.0)  # gentler corners are flown as they are
MIN_RADIUS_M = 4.0  # below this a fillet is no faster than crawling round the corner


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def fillet(prev: np.ndarray, corner: np.ndarray, nxt: np.ndarray, pass_within_m: float):
    """Vertices replacing ``corner``, and the index of the one nearest it; None to keep it."""
    d1, d2 = _unit(corner - prev), _unit(nxt - corner)
    cross = d1[0] * d2[1] - d1[1] * d2[0]
    turn = float(np.arccos(np.clip(np.dot(d1, d2), -1.0, 1.0)))
    if turn < MIN_TURN_RAD or turn > np.pi - 1e-3:
        return None
    half = turn / 2
    by_reach = pass_within_m / (1.0 / np.cos(half) - 1.0)
    reach_along = min(FILLET_REACH_M, 0.45 * np.linalg.norm(corner - prev),
                      0.45 * np.linalg.norm(nxt - corner))
    radius = min(by_reach, reach_along / np.tan(half))
    if radius < MIN_RADIUS_M:
        return None
    side = 1.0 if cross > 0 else -1.0  # turning left: the centre lies left of the legs
    start = corner - radius * np.tan(half) * d1
    centre = start + side * radius * np.array([-d1[1], d1[0]])
    a0 = np.arctan2(*(start - centre)[::-1])
    span = side * turn
    pieces = int(np.ceil(turn / ARC_STEP_RAD))
    step = span / pieces
    angles = a0 + step * (np.arange(pieces) + 0.5)
    outer = radius / np.cos(step / 2)
    vertices = centre + outer * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    nearest = int(np.argmin(np.linalg.norm(vertices - corner, axis=-1)))
    return vertices, nearest


def round_hold_corners(points: np.ndarray, hold: np.ndarray, cruise: np.ndarray,
                       reach_m: float):
    """Fillet every interior hold corner. Returns new (points, hold, cruise)."""
    pass_within = reach_m - REACH_MARGIN_M
    out_p, out_h, out_c = [points[0]], [hold[0]], [cruise[0]]
    for i in range(1, len(points)):
        rounded = None
        # Targets and the station count within the reach radius; a turning point does not.
        if hold[i] not in (NO_HOLD, POINT_HOLD) and i + 1 < len(points) and pass_within > 0:
            rounded = fillet(points[i - 1], points[i], points[i + 1], pass_within)
        if rounded is None:
            out_p.append(points[i]), out_h.append(hold[i]), out_c.append(cruise[i])
            continue
        vertices, nearest = rounded
        codes = np.full(len(vertices), NO_HOLD)
        codes[nearest] = hold[i]
        # Arriving legs keep their cruise speed up to the hold, leaving ones after it.
        speeds = np.where(np.arange(len(vertices)) <= nearest, cruise[i], cruise[i + 1])
        out_p.extend(vertices), out_h.extend(codes), out_c.extend(speeds)
    return np.asarray(out_p), np.asarray(out_h, np.int32), np.asarray(out_c, float)
