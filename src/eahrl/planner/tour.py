"""The energy-optimal visiting order, with recharges at the station where the battery needs them.

Energy of a leg is ``length * e(m)``, where e is the energy per metre at the best-range speed
(:mod:`eahrl.planner.cruise`) and m the total mass while flying it: the airframe plus every
payload not yet delivered. Since the mass on a leg depends only on *which* targets were served
before it, not in what order, Held-Karp dynamic programming over (served set, last target) is
exact; 8 targets give 256 x 8 states.

With a battery limit the problem gains a resource: a label-setting DP over the same states
keeps, per state, every label (energy spent, battery left) that no other label beats on both
counts, and may route any leg through the station, which refills the battery to capacity. That
is exact too, and costs nothing when the plain tour already fits, which is tried first.

Key-point indices into the distance matrix: 0 = the drone, 1..n = the targets still to serve,
n + 1 = the station.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

STATION = -1  # marks a station visit in an order


@dataclass(frozen=True)
class BatteryBudget:
    """What the battery allows. ``required(e)`` is the charge (Wh) a planned trip of e Wh needs:
    the plan prices ideal cruise, and the margin covers turns, speed changes and slow arcs."""

    now_wh: float
    capacity_wh: float
    margin_frac: float = 0.0
    margin_wh: float = 0.0
    can_recharge: bool = True
    recharge_below_wh: float = np.inf  # the station refills only a battery below this

    def required(self, energy_wh):
        return np.asarray(energy_wh) * (1.0 + self.margin_frac) + self.margin_wh

    def slack(self, charge_wh: float) -> float:
        """The most planned energy a trip starting on ``charge_wh`` may spend."""
        return (charge_wh - self.margin_wh) / (1.0 + self.margin_frac)


@dataclass
class Tour:
    order: list[int]  # target indices (0..n-1 of the given targets) and STATION, in flight order
    energy_wh: float  # planned energy, ideal cruise
    leg_energy_wh: list[float] = field(default_factory=list)  # per flown leg (station legs split)
    feasible: bool = True  # the battery budget holds (always true without a budget)


def subset_masses(payloads_kg: np.ndarray, base_mass_kg: float) -> np.ndarray:
    """[2^n] total mass after delivering each subset (bit i set: target i delivered)."""
    n = len(payloads_kg)
    bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
    return base_mass_kg + float(np.sum(payloads_kg)) - bits @ np.asarray(payloads_kg, float)


def _leg_costs(dist: np.ndarray, n: int, joule_per_m: np.ndarray):
    """Energy (Wh) of every leg for every served set: [2^n, n+2, n+2] (from, to key index)."""
    return joule_per_m[:, None, None] * dist[None, :n + 2, :n + 2] / 3600.0


def best_order(dist: np.ndarray, payloads_kg: np.ndarray, base_mass_kg: float,
               energy_per_m: Callable[[np.ndarray], np.ndarray],
               budget: BatteryBudget | None = None,
               leg_cost_wh: np.ndarray | None = None) -> Tour:
    """The minimum-energy order over all targets, inserting station visits if ``budget`` asks.

    dist: [n + 2, n + 2] shortest path lengths between the key points (see module doc);
    payloads_kg: [n]; energy_per_m maps total mass (kg) to J/m. ``leg_cost_wh``
    [2^n, n + 2, n + 2], when given, replaces ``length * e(m)`` as every leg's energy for
    every served set (the planner's prices in wind, which depend on each leg's direction).
    """
    n = len(payloads_kg)
    if n == 0:
        return Tour([], 0.0, [], True)
    if leg_cost_wh is None:
        joule_per_m = np.asarray(energy_per_m(subset_masses(payloads_kg, base_mass_kg)), float)
        cost = _leg_costs(np.asarray(dist, float), n, joule_per_m)
    else:
        cost = np.asarray(leg_cost_wh, float)
    tour = _held_karp(cost, n)
    if budget is None:
        return tour
    if tour.energy_wh <= budget.slack(budget.now_wh):
        return tour
    if not budget.can_recharge:
        tour.feasible = False
        return tour
    constrained = _with_recharges(cost, n, budget)
    if constrained is None:
        tour.feasible = False
        return tour
    return constrained


def _held_karp(cost: np.ndarray, n: int) -> Tour:
    """Exact minimum-energy Hamiltonian path from the drone over all targets (no battery)."""
    full = 2**n
    best = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, int)
    single = 1 << np.arange(n)
    best[single, np.arange(n)] = cost[0, 0, 1:n + 1]
    masks = np.arange(full)
    bits = (masks[:, None] >> np.arange(n)[None, :]) & 1  # [2^n, n]
    popcount = bits.sum(axis=1)
    targets = np.arange(n)
    for size in range(2, n + 1):
        # All sets of this size at once: totals[m, j, i] ends at j coming from i, where the
        # leg i -> j is flown with `mask - {j}` already delivered.
        layer = masks[popcount == size]
        before = layer[:, None] & ~(1 << targets)[None, :]  # [M, n]: the set without j
        totals = best[before] + cost[before[:, :, None], targets[None, None, :] + 1,
                                     targets[None, :, None] + 1]  # [M, j, i]
        usable = bits[before].astype(bool) & bits[layer][:, :, None].astype(bool)
        totals = np.where(usable, totals, np.inf)
        k = np.argmin(totals, axis=2)
        best[layer] = np.take_along_axis(totals, k[..., None], axis=2)[..., 0]
        parent[layer] = k
    last = int(np.argmin(best[full - 1]))
    order, mask, j = [], full - 1, last
    while j >= 0:
        order.append(j)
        mask, j = mask & ~(1 << j), parent[mask, j]
    order.reverse()
    legs, served, prev_key = [], 0, 0
    for j in order:
        legs.append(float(cost[served, prev_key, j + 1]))
        served |= 1 << j
        prev_key = j + 1
    return Tour(order, float(best[full - 1, last]), legs, True)


def _with_recharges(cost: np.ndarray, n: int, budget: BatteryBudget) -> Tour | None:
    """Exact minimum-energy order with station visits, or None if no order fits the battery.

    Feasibility is per trip (between refills): a trip of planned energy e may start on a
    charge c if ``budget.required(e) <= c``. A label's slack is the planned energy its current
    trip may still spend; labels are kept per (served set, last target) unless another label
    there has both lower energy and more slack.

    Labels are plain tuples ``(energy, slack, battery, order, legs)`` and the costs nested
    lists: with 8 targets this loop visits ~10^5 labels, and NumPy scalar indexing or
    dataclass construction would dominate its time.
    """
    station = n + 1
    full = 2**n
    # Branch and bound: a label whose energy plus the least energy that could finish from it
    # (no battery, so a lower bound: a detour via the station never shortens a leg) exceeds a
    # known feasible plan cannot win.
    to_go = _remaining_lower_bound(cost, n).tolist()
    bound = _greedy_recharge_energy(cost, n, budget) + 1e-9
    costs = cost.tolist()
    full_slack = budget.slack(budget.capacity_wh)
    capacity, refill_below = budget.capacity_wh, budget.recharge_below_wh
    frontier: dict[tuple[int, int], list[tuple]] = {
        (0, -1): [(0.0, budget.slack(budget.now_wh), budget.now_wh, (), ())]}
    for _size in range(n):
        nxt: dict[tuple[int, int], list[tuple]] = {}
        for (mask, j), labels in frontier.items():
            here = 0 if j < 0 else j + 1
            row = costs[mask]
            to_station = row[here][station]
            for k in range(n):
                if mask >> k & 1:
                    continue
                direct, from_station = row[here][k + 1], row[station][k + 1]
                bucket = nxt.setdefault((mask | 1 << k, k), [])
                # Through the station: only if the plan arrives below the refill threshold
                # (the simulator does not refill above it) and the next leg fits a full charge.
                via_ok = full_slack >= from_station
                finish = to_go[mask | 1 << k][k]
                for energy, slack, battery, order, legs in labels:
                    if energy + direct + finish > bound:
                        continue
                    if slack >= direct:
                        bucket.append((energy + direct, slack - direct, battery - direct,
                                       order + (k,), legs + (direct,)))
                    if via_ok and slack >= to_station and battery - to_station < refill_below:
                        bucket.append((energy + to_station + from_station,
                                       full_slack - from_station, capacity - from_station,
                                       order + (STATION, k), legs + (to_station, from_station)))
        frontier = {key: _pareto(labs) for key, labs in nxt.items() if labs}
    finals = [lab for (mask, _j), labs in frontier.items() if mask == full - 1 for lab in labs]
    if not finals:
        return None
    energy, _slack, _battery, order, legs = min(finals, key=lambda lab: lab[0])
    return Tour(list(order), float(energy), list(legs), True)


def _remaining_lower_bound(cost: np.ndarray, n: int) -> np.ndarray:
    """[2^n, n]: least energy to serve every target outside ``mask`` starting from target j
    (with ``mask`` served), ignoring the battery. Held-Karp run backwards."""
    full = 2**n
    rest = np.full((full, n), np.inf)
    rest[full - 1] = 0.0
    masks = np.arange(full)
    bits = ((masks[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)
    targets = np.arange(n)
    for size in range(n - 1, 0, -1):
        layer = masks[bits.sum(axis=1) == size]  # [M]
        after = layer[:, None] | (1 << targets)[None, :]  # [M, k]
        # totals[m, j, k]: from j (in the set) to k (not yet), then the best from k.
        totals = cost[layer[:, None, None], targets[None, :, None] + 1,
                      targets[None, None, :] + 1] + rest[after, targets[None, :]][:, None, :]
        totals = np.where(~bits[layer][:, None, :], totals, np.inf)
        rest[layer] = np.where(bits[layer], totals.min(axis=2), np.inf)
    return rest


def _greedy_recharge_energy(cost: np.ndarray, n: int, budget: BatteryBudget) -> float:
    """Energy of the battery-blind optimal order with a recharge inserted wherever the next
    target does not fit: a feasible plan (an upper bound), or inf if that fails."""
    order = _held_karp(cost, n).order
    station = n + 1
    energy, here, mask = 0.0, 0, 0
    slack, battery = budget.slack(budget.now_wh), budget.now_wh
    for k in order:
        direct = cost[mask, here, k + 1]
        if slack >= direct:
            energy, slack, battery = energy + direct, slack - direct, battery - direct
        else:
            to_station, from_station = cost[mask, here, station], cost[mask, station, k + 1]
            if (slack < to_station or battery - to_station >= budget.recharge_below_wh
                    or budget.slack(budget.capacity_wh) < from_station):
                return np.inf
            energy += to_station + from_station
            slack = budget.slack(budget.capacity_wh) - from_station
            battery = budget.capacity_wh - from_station
        mask |= 1 << k
        here = k + 1
    return float(energy)


def _pareto(labels: list[tuple]) -> list[tuple]:
    """Labels that no other label beats on both energy (lower) and slack (higher)."""
    labels.sort(key=lambda lab: (lab[0], -lab[1]))
    kept, best_slack = [], -np.inf
    for lab in labels:
        if lab[1] > best_slack + 1e-12:
            kept.append(lab)
            best_slack = lab[1]
    return kept
