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
from eahrl.planner.estimate import segment_costs
from eahrl.planner.follower import (
    MAX_WAYPOINTS,
    NO_HOLD,
    POINT_HOLD,
    STATION_HOLD,
    FollowerState,
)
from eahrl.planner.profile import speed_profile
from eahrl.planner.smoothing import round_hold_corners
from eahrl.planner.tour import STATION, BatteryBudget, best_order, subset_masses
from eahrl.planner.visibility import build_graph
from eahrl.planner.wind_pricing import PowerAlong, WindPricing, directions_of, rms_airspeed
from eahrl.sim.geometry import on_station
from eahrl.sim.types import EnvParams, EnvState

# The order is priced at ideal cruise; flying adds speed changes, turns and slow arcs. The
# order search first allows a trip only if the charge covers its ideal energy with this
# margin; the estimate of the flown path then has the last word (with its own, smaller
# margin), and the order is re-planned with a wider margin if a trip does not fit. (Flown
# energy runs 9-14% above ideal on the presets; the flown estimate is within ~11% of it.)
ENERGY_MARGIN_FRAC = 0.15
ENERGY_MARGIN_WH = 0.25
FLOWN_MARGIN_FRAC = 0.15
FLOWN_MARGIN_WH = 0.15
REPLANS = 4
KEY_CLEARANCE_M = 0.5  # a key point must lie this far outside every inflated disc
HOP_M = 8.0  # how far the drone steps out of the station zone to come back and recharge


@dataclass
class Plan:
    """A mission plan, in mission coordinates (metres). For flying and for rendering."""

    waypoints: np.ndarray  # [P, 2]
    hold: np.ndarray  # [P] NO_HOLD, target index, STATION_HOLD or POINT_HOLD
    speed_limit: np.ndarray  # [P] m/s
    cruise: np.ndarray  # [P] m/s on the segment ending at each waypoint
    order: list[int]  # simulator target indices in visiting order; STATION (-1): a recharge
    energy_wh: float  # planned energy (ideal cruise on every leg)
    leg_energy_wh: list[float]  # ideal energy per flown leg (a station visit: two legs)
    length_m: float
    feasible: bool  # every trip between recharges fits its charge, with margin
    inflated_radius_m: float
    segment_time_s: np.ndarray  # [P - 1] estimated flight time of each segment
    segment_energy_wh: np.ndarray  # [P - 1] estimated flown energy of each segment
    start_turn_wh: float  # estimated energy of turning toward the path before leaving

    @property
    def flown_energy_wh(self) -> float:
        """Estimated energy of flying the plan (speed changes and slow corners included)."""
        return float(np.sum(self.segment_energy_wh)) + self.start_turn_wh

    @property
    def flight_time_s(self) -> float:
        """Estimated flight time, recharges excluded."""
        return float(np.sum(self.segment_time_s))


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


def _escape(position: np.ndarray, centres: np.ndarray, radius: float,
            area: float) -> np.ndarray | None:
    """The point just outside the inflated disc the drone is in, straight away from its
    centre (the drone itself if it is in none); None if that point is not free."""
    if len(centres) == 0:
        return position
    gap = np.linalg.norm(centres - position, axis=-1)
    inside = gap < radius + KEY_CLEARANCE_M
    if not inside.any():
        return position
    if inside.sum() > 1:
        return None
    centre = centres[np.argmax(inside)]
    away = position - centre
    away = away / max(float(np.linalg.norm(away)), 1e-9)
    out = centre + (radius + KEY_CLEARANCE_M + 1e-6) * away
    free = np.all(np.linalg.norm(centres - out, axis=-1) >= radius + KEY_CLEARANCE_M - 1e-6)
    return out if free and np.all((out > 0) & (out < area)) else None


def _host(x) -> np.ndarray:
    return np.asarray(x)


@dataclass
class _Mission:
    """The host-side facts planning needs, pulled out of an unbatched state once."""

    position: np.ndarray
    heading: float
    speed: float
    station: np.ndarray
    target_ids: np.ndarray  # simulator indices of the targets still to serve
    payloads: np.ndarray
    battery_wh: float
    in_station: bool
    wind: np.ndarray | None = None  # [2] the steady wind the plan knows (None: still air)
    departure: np.ndarray | None = None  # where the path proper starts (outside every disc)


def _mission(state: EnvState, params: EnvParams) -> _Mission:
    position = _host(state.position).astype(np.float64)
    station = _host(state.station).astype(np.float64)
    target_ids = np.flatnonzero(_host(state.target_mask) & ~_host(state.served))
    return _Mission(
        position=position, heading=float(state.heading), speed=float(state.speed),
        station=station, target_ids=target_ids,
        payloads=_host(state.payloads_kg).astype(np.float64)[target_ids],
        battery_wh=float(state.battery_wh),
        in_station=bool(on_station(position, station, float(params.reach_radius_m), xp=np)),
        wind=_host(state.wind_steady).astype(np.float64) if params.wind.enabled else None)


def plan_mission(state: EnvState, params: EnvParams) -> Plan:
    """Plan the rest of the mission from an unbatched state (at reset or mid-flight).

    The order is optimised on ideal cruise energy with a battery margin; the resulting path is
    then costed as it will be flown (:mod:`~eahrl.planner.estimate`), and if a trip between
    recharges would not fit its charge, the order is re-planned with the margin that estimate
    shows, a few times at most.
    """
    m = _mission(state, params)
    targets = _host(state.targets).astype(np.float64)[m.target_ids]
    centres = _host(state.obstacles).astype(np.float64)[_host(state.obstacle_mask)]
    # Targets and the station keep their clearance by construction; the drone, replanning in
    # flight, may be inside an inflated disc: it then first backs straight out of it.
    fixed = np.concatenate([targets, m.station[None]])
    radius = inflated_radius(params, fixed, centres)
    m.departure = _escape(m.position, centres, radius, float(params.area_m))
    if m.departure is None:  # no room to back out: shrink the inflation instead
        m.departure = m.position
        radius = inflated_radius(params, np.concatenate([m.position[None], fixed]), centres)
    key_points = np.concatenate([m.departure[None], fixed])
    graph = build_graph(centres, radius, key_points, float(params.area_m))
    table = cruise_table(params)
    dist = graph.distances.copy()
    if m.in_station:
        # Refilling without leaving the zone is impossible: price the hop out and back.
        dist[0, -1] = dist[-1, 0] = 2 * HOP_M
    capacity = float(params.battery_wh)
    pricing = leg_cost = None
    if m.wind is not None:
        masses = subset_masses(m.payloads, float(params.power.airframe_mass_kg))
        pricing = WindPricing.build(table, m.wind, float(params.wind.gust_std_mps), masses,
                                    float(params.max_speed_mps))
        leg_cost = _windy_leg_costs(graph, pricing, m.in_station)

    margin = ENERGY_MARGIN_FRAC
    fallback = None  # the last plan whose order fitted, if a wider margin finds none
    for _attempt in range(REPLANS + 1):
        budget = BatteryBudget(
            now_wh=m.battery_wh, capacity_wh=capacity, margin_frac=margin,
            margin_wh=ENERGY_MARGIN_WH,
            recharge_below_wh=float(params.recharge_below_frac) * capacity)
        tour = best_order(dist, m.payloads, float(params.power.airframe_mass_kg),
                          table.energy_per_m, budget, leg_cost)
        plan = _path_plan(graph, tour, m, params, table, radius, pricing)
        ideal, flown = _trip_energies(plan, tour)
        charges = np.r_[m.battery_wh, np.full(len(ideal) - 1, capacity)]
        fits = flown * (1 + FLOWN_MARGIN_FRAC) + FLOWN_MARGIN_WH <= charges
        plan.feasible = bool(tour.feasible and fits.all())
        if plan.feasible:
            return plan
        if not tour.feasible:
            return fallback if fallback is not None else plan
        fallback = plan
        worst = float(np.max(flown / np.maximum(ideal, 1e-9)))
        margin = max(margin + 0.05, worst * (1 + FLOWN_MARGIN_FRAC) - 1)
    return plan


def _windy_leg_costs(graph, pricing: WindPricing, in_station: bool) -> np.ndarray:
    """[2^n, K, K] Wh of every leg between key points for every served set, priced along
    its polyline in the steady wind (inf where unreachable)."""
    k = len(graph.key_points)
    cost = np.full((len(pricing.masses_kg), k, k), np.inf)
    for a in range(k):
        for b in range(k):
            if a == b:
                cost[:, a, b] = 0.0
            elif np.isfinite(graph.distances[a, b]):
                cost[:, a, b] = pricing.leg_energy_wh(graph.waypoints(a, b))
    if in_station:  # the hop out of the zone and back, whichever way it points
        cost[:, 0, -1] = cost[:, -1, 0] = 2 * HOP_M * pricing.mean_joule_per_m() / 3600.0
    return cost


def _trip_energies(plan: Plan, tour) -> tuple[np.ndarray, np.ndarray]:
    """Ideal and estimated flown energy (Wh) of each trip between recharges."""
    ideal, trip = [], 0.0
    for visit, leg in zip(tour.order, tour.leg_energy_wh, strict=True):
        trip += leg
        if visit == STATION:
            ideal.append(trip)
            trip = 0.0
    ideal.append(trip)
    cut = np.flatnonzero(plan.hold == STATION_HOLD)
    flown = [float(np.sum(part)) for part in np.split(plan.segment_energy_wh, cut)]
    flown[0] += plan.start_turn_wh
    return np.asarray(ideal), np.asarray(flown)


def _path_plan(graph, tour, m: _Mission, params: EnvParams, table, radius: float,
               pricing: WindPricing | None = None) -> Plan:
    """Stitch the legs of ``tour`` into one waypoint path with holds, speeds and costs
    (in wind, ``pricing`` gives each segment its best ground speed and its cost)."""
    base_mass = float(params.power.airframe_mass_kg)
    station_key = len(graph.key_points) - 1
    points, hold, cruise = [m.position], [NO_HOLD], [0.0]
    if np.linalg.norm(m.departure - m.position) > 1e-9:
        points.append(m.departure), hold.append(NO_HOLD), cruise.append(0.0)
    here, delivered = 0, np.zeros(len(m.target_ids), bool)
    for visit in tour.order:
        to = station_key if visit == STATION else visit + 1
        mass = base_mass + float(np.sum(m.payloads[~delivered]))
        if visit == STATION and here == 0 and m.in_station:
            leg = _hop(m.position, m.station, _first_leg_target(graph, tour, to))
        else:
            leg = graph.waypoints(here, to)
        points.extend(leg[1:])
        hop = visit == STATION and here == 0 and m.in_station
        hold.extend([POINT_HOLD if hop else NO_HOLD] * (len(leg) - 2))
        hold.append(STATION_HOLD if visit == STATION else int(m.target_ids[visit]))
        cruise.extend(_leg_speeds(leg, mass, table, pricing))
        if visit != STATION:
            delivered[visit] = True
        here = to
    # No segment ends at the start, and backing out of a disc flies at the first leg's speed.
    first_leg = int(np.linalg.norm(m.departure - m.position) > 1e-9)
    for i in range(first_leg, -1, -1):
        cruise[i] = cruise[min(i + 1, len(cruise) - 1)]
    order = [STATION if v == STATION else int(m.target_ids[v]) for v in tour.order]
    waypoints, hold_arr, cruise_arr = round_hold_corners(
        np.asarray(points, np.float64).reshape(-1, 2), np.asarray(hold, np.int32),
        np.asarray(cruise, np.float64), float(params.reach_radius_m))
    if len(waypoints) < 2:
        empty = np.zeros(0)
        return Plan(waypoints, hold_arr, np.zeros(len(waypoints)), cruise_arr, order,
                    tour.energy_wh, tour.leg_energy_wh, 0.0, tour.feasible, radius, empty,
                    empty, 0.0)
    limits = speed_profile(waypoints, cruise_arr)
    # Mass on each segment: every target whose hold lies beyond the segment's start is aboard.
    aboard = {int(t): p for t, p in zip(m.target_ids, m.payloads, strict=True)}
    drop = np.array([aboard.get(int(h), 0.0) for h in hold_arr])
    mass = base_mass + float(np.sum(m.payloads)) - np.cumsum(drop)[:-1]
    priced = table if m.wind is None else PowerAlong(table, directions_of(waypoints), m.wind,
                                                         float(params.wind.gust_std_mps))
    seconds, joules = segment_costs(
        waypoints, limits, cruise_arr, mass, m.speed, float(params.max_accel_mps2),
        float(params.max_yaw_rate_rps * params.dt_s), float(params.dt_s), priced)
    # Turning on the spot toward the first segment, beyond the first step's yaw.
    first = waypoints[1] - waypoints[0]
    turn = abs((np.arctan2(first[1], first[0]) - m.heading + np.pi) % (2 * np.pi) - np.pi)
    turn_steps = max(0.0, turn / float(params.max_yaw_rate_rps) - 1.0)
    hover_air = 0.0 if m.wind is None else float(rms_airspeed(
        np.linalg.norm(m.wind), float(params.wind.gust_std_mps)))
    start_turn_wh = (float(table.power(mass[0], hover_air)) * turn_steps * float(params.dt_s)
                     / 3600)
    length = float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=-1)))
    return Plan(waypoints, hold_arr, limits, cruise_arr, order, tour.energy_wh,
                tour.leg_energy_wh, length, tour.feasible, radius, seconds, joules / 3600,
                start_turn_wh)


def _leg_speeds(leg: np.ndarray, mass: float, table, pricing: WindPricing | None) -> list:
    """Cruise speed of each segment of a leg: the best-range speed, or in wind the best
    ground speed along each segment's direction (the still-air one where none is flyable)."""
    still = float(table.speed(mass))
    if pricing is None:
        return [still] * (len(leg) - 1)
    row = int(np.argmin(np.abs(pricing.masses_kg - mass)))
    speeds = pricing.speed(directions_of(leg))[row]
    return [float(v) if np.isfinite(v) else still for v in speeds]


def _first_leg_target(graph, tour, station_key: int) -> np.ndarray:
    """Where the drone heads after the station, to step out of the zone in that direction."""
    after = tour.order[1] + 1 if len(tour.order) > 1 else station_key
    leg = graph.waypoints(station_key, after)
    return leg[1] if len(leg) > 1 else leg[0]


def _hop(position, station, to_first) -> np.ndarray:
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
    # The last real waypoint ends the path: it acts as the final hold even without a code.
    is_hold = np.union1d(np.flatnonzero(hold[:n] != NO_HOLD), [n - 1])
    nxt = np.searchsorted(is_hold, np.arange(MAX_WAYPOINTS), side="right")
    next_hold = is_hold[np.minimum(nxt, len(is_hold) - 1)]
    first_hold = int(is_hold[0])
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
