"""From a simulator state to a flyable plan: graph, order, waypoints, speed limits.

:func:`plan_mission` is the host-side half of the planner (NumPy and SciPy): it inflates the
obstacles, builds the visibility graph over the drone, the unserved targets and the station,
chooses the energy-optimal order with the recharges the battery needs, and stitches the legs
into one waypoint path with a speed limit per waypoint. :func:`init` packs that plan into the
fixed-shape :class:`FollowerState` the JAX follower flies.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from eahrl.planner.cruise import cruise_table
from eahrl.planner.follower import MAX_WAYPOINTS, NO_HOLD, STATION_HOLD, FollowerState
from eahrl.planner.profile import speed_profile
from eahrl.planner.tour import STATION, BatteryBudget, best_order
from eahrl.planner.visibility import build_graph
from eahrl.sim.types import EnvParams, EnvState

# Planned energy prices ideal cruise; flight adds speed changes, turns and slow arcs. A trip
# may start only if the battery covers its plan by this margin (measured over the presets:
# flown / planned energy stays below ~1.1, see the tests).
ENERGY_MARGIN_FRAC = 0.15
ENERGY_MARGIN_WH = 0.25
KEY_CLEARANCE_M = 0.5  # a key point must lie this far outside every inflated disc
HOP_M = 8.0  # how far the drone steps out of the station zone to come back and recharge


@dataclass
class Plan:
    """A mission plan, in mission coordinates (metres). For flying and for rendering."""

    waypoints: np.ndarray  # [P, 2]
    hold: np.ndarray  # [P] NO_HOLD, target index or STATION_HOLD
    speed_limit: np.ndarray  # [P] m/s
    cruise: np.ndarray  # [P] m/s on the segment ending at each waypoint
    order: list[int]  # target indices in visiting order; STATION (-1) marks a recharge
    energy_wh: float  # planned energy (ideal cruise on every leg)
    leg_energy_wh: list[float]
    length_m: float
    feasible: bool  # the battery budget holds with its margin
    inflated_radius_m: float


def inflated_radius(params: EnvParams, key_points: np.ndarray, centres: np.ndarray) -> float:
    """Obstacle radius plus the safety zone, shrunk if needed so no gap the generator keeps
    between obstacles closes and no key point ends up inside an inflated disc."""
    r = float(params.obstacle_radius_m)
    margin = min(float(params.safety_margin) * r, 0.5 * float(params.obstacle_gap_m) - 0.25)
    radius = r + max(margin, 0.0)
    if len(centres) and len(key_points):
        nearest = np.min(np.linalg.norm(key_points[:, None] - centres[None], axis=-1))
        radius = min(radius, nearest - KEY_CLEARANCE_M)
    return max(radius, r)


def _host(x) -> np.ndarray:
    return np.asarray(x)


def plan_mission(state: EnvState, params: EnvParams) -> Plan:
    """Plan the rest of the mission from an unbatched state (at reset or mid-flight)."""
    position = _host(state.position).astype(np.float64)
    station = _host(state.station).astype(np.float64)
    open_mask = _host(state.target_mask) & ~_host(state.served)
    target_ids = np.flatnonzero(open_mask)
    targets = _host(state.targets).astype(np.float64)[target_ids]
    payloads = _host(state.payloads_kg).astype(np.float64)[target_ids]
    centres = _host(state.obstacles).astype(np.float64)[_host(state.obstacle_mask)]
    key_points = np.concatenate([position[None], targets, station[None]])
    radius = inflated_radius(params, key_points, centres)
    graph = build_graph(centres, radius, key_points, float(params.area_m))

    table = cruise_table(params)
    base_mass = float(params.power.airframe_mass_kg)
    capacity = float(params.battery_wh)
    in_station = bool(np.linalg.norm(position - station) <= float(params.reach_radius_m))
    dist = graph.distances.copy()
    station_key = len(key_points) - 1
    if in_station:
        # Refilling without leaving the zone is impossible: price the hop out and back.
        dist[0, station_key] = dist[station_key, 0] = 2 * HOP_M
    budget = BatteryBudget(
        now_wh=float(state.battery_wh), capacity_wh=capacity,
        margin_frac=ENERGY_MARGIN_FRAC, margin_wh=ENERGY_MARGIN_WH,
        recharge_below_wh=float(params.recharge_below_frac) * capacity)
    tour = best_order(dist, payloads, base_mass, table.energy_per_m, budget)

    points, hold, cruise = [position], [NO_HOLD], [0.0]
    here, delivered = 0, np.zeros(len(target_ids), bool)
    for visit in tour.order:
        to = station_key if visit == STATION else visit + 1
        mass = base_mass + float(np.sum(payloads[~delivered]))
        leg = graph.waypoints(here, to)
        if visit == STATION and here == 0 and in_station:
            leg = _hop(graph, position, station, to_first=_first_leg_target(graph, tour, to))
        v = float(table.speed(mass))
        points.extend(leg[1:])
        hold.extend([NO_HOLD] * (len(leg) - 2))
        hold.append(STATION_HOLD if visit == STATION else int(target_ids[visit]))
        cruise.extend([v] * (len(leg) - 1))
        if visit != STATION:
            delivered[visit] = True
        here = to
    waypoints = np.asarray(points, np.float64).reshape(-1, 2)
    hold_arr = np.asarray(hold, np.int32)
    cruise_arr = np.asarray(cruise, np.float64)
    cruise_arr[0] = cruise_arr[min(1, len(cruise_arr) - 1)]  # no segment ends at the start
    limits = (speed_profile(waypoints, cruise_arr) if len(waypoints) > 1
              else np.zeros(len(waypoints)))
    length = float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=-1)))
    return Plan(waypoints, hold_arr, limits, cruise_arr, tour.order, tour.energy_wh,
                tour.leg_energy_wh, length, tour.feasible, radius)


def _first_leg_target(graph, tour, station_key: int) -> np.ndarray:
    """Where the drone heads after the station, to step out of the zone in that direction."""
    after = tour.order[1] + 1 if len(tour.order) > 1 else station_key
    leg = graph.waypoints(station_key, after)
    return leg[1] if len(leg) > 1 else leg[0]


def _hop(graph, position, station, to_first) -> np.ndarray:
    """Out of the station zone and back: drone -> a point HOP_M from the station -> station."""
    direction = to_first - station
    norm = np.linalg.norm(direction)
    direction = direction / norm if norm > 1e-9 else np.array([1.0, 0.0])
    return np.stack([position, station + HOP_M * direction, station])


def init(key, state: EnvState, params: EnvParams) -> FollowerState:
    """Policy ``init``: plan on the host and pack the plan for the JAX follower."""
    del key  # the planner is deterministic
    return pack(plan_mission(state, params), int(np.asarray(state.recharge_count)))


def pack(plan: Plan, recharges_seen: int = 0) -> FollowerState:
    """The plan as fixed-shape arrays (padding repeats the last waypoint)."""
    n = len(plan.waypoints)
    if n > MAX_WAYPOINTS:
        raise ValueError(f"plan has {n} waypoints, more than MAX_WAYPOINTS={MAX_WAYPOINTS}")
    pad = MAX_WAYPOINTS - n

    def padded(x, fill=None):
        x = np.asarray(x)
        tail = np.repeat(x[-1:], pad, axis=0) if fill is None else np.full((pad,) + x.shape[1:],
                                                                           fill, x.dtype)
        return np.concatenate([x, tail])

    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(plan.waypoints, axis=0),
                                                          axis=-1))])
    hold = padded(plan.hold, NO_HOLD)
    # next_hold[i]: first hold strictly after i (the last real waypoint when none is).
    is_hold = np.flatnonzero(hold[:n] != NO_HOLD)
    nxt = np.searchsorted(is_hold, np.arange(MAX_WAYPOINTS), side="right")
    next_hold = np.where(nxt < len(is_hold), is_hold[np.minimum(nxt, len(is_hold) - 1)], n - 1)
    first_hold = int(is_hold[0]) if len(is_hold) else n - 1
    return FollowerState(
        waypoints=jnp.asarray(padded(plan.waypoints), jnp.float32),
        arc_m=jnp.asarray(padded(arc), jnp.float32),
        speed_limit=jnp.asarray(padded(plan.speed_limit), jnp.float32),
        cruise=jnp.asarray(padded(plan.cruise), jnp.float32),
        hold=jnp.asarray(hold, jnp.int32),
        next_hold=jnp.asarray(next_hold, jnp.int32),
        n_waypoints=jnp.int32(n),
        progress_m=jnp.float32(0.0),
        hold_index=jnp.int32(first_hold),
        recharges_seen=jnp.int32(recharges_seen),
    )
