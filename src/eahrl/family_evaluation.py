"""Evaluate a policy on a family of missions, against the planner, overall and per cell.

Mission i of ``evaluate_family(policy, family, episodes=N, seed=S)`` is mission S + i of the
family (:mod:`eahrl.sim.family`): its scenario is ``family.draw(S + i)`` and its layout that
scenario's mission of seed S + i, so ``eahrl render --family F --seed S + i`` draws it.

The result is :func:`eahrl.evaluation.summarise`'s figures over every mission, the planner's
on the same missions (``planner``), the energy per delivery against the planner's
(``energy_ratio``), and ``cells``: the same figures per cell of a small grid of the family's
ranges, three bins each of obstacle count (density), survivor count and initial charge, so
that a weakness shows where it lies. ``missions`` lists, per mission, what it was (counts,
radius, payload, charge, station) and how it ended (cause, leg, charge left), with the
planner's end beside it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from eahrl.evaluation import (
    CHUNK,
    END_CAUSES,
    check_episodes,
    check_mission_seeds,
    mission_keys,
    mission_outcomes,
    summarise,
)
from eahrl.policies import Policy
from eahrl.rollout import rollout, stack_params
from eahrl.sim.family import Family
from eahrl.sim.types import MAX_TARGETS

BINS = 3
GRID_AXES = ("obstacles", "targets", "initial_charge")
"""The grid's axes, each cut into :data:`BINS` bins of the family's range."""
CELL_FIGURES = ("episodes", "success_rate", "collision_rate", "depletion_rate",
                "timeout_rate", "energy_per_delivery_wh")


def bin_edges(low: float, high: float, integer: bool) -> list[float]:
    """``BINS + 1`` edges over [low, high]; integer ranges are cut between whole numbers."""
    if integer:
        edges = np.linspace(low - 0.5, high + 0.5, BINS + 1)
        return [float(e) for e in edges]
    return [float(e) for e in np.linspace(low, high, BINS + 1)]


def grid_edges(family: Family) -> dict[str, list[float]]:
    return {"obstacles": bin_edges(*family.obstacles, True),
            "targets": bin_edges(*family.targets, True),
            "initial_charge": bin_edges(*family.initial_charge, False)}


def bin_of(value: float, edges: list[float]) -> int:
    return int(np.clip(np.searchsorted(edges, value, side="right") - 1, 0, BINS - 1))


def bin_label(edges: list[float], i: int, integer: bool) -> str:
    low, high = edges[i], edges[i + 1]
    if integer:
        a, b = int(np.ceil(low)), int(np.floor(high))
        return str(a) if a == b else f"{a}-{b}"
    return f"{low:.2f}-{high:.2f}"


def fly_family(policy: Policy, family: Family, episodes: int, seed: int,
               progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Per-mission outcomes (:func:`eahrl.evaluation.mission_outcomes`) of ``episodes``
    family missions from ``seed``, plus each mission's kind, its charge left at the end and,
    for a policy with a ``trace``, its upper level's decisions (:func:`decision_history`)."""
    check_episodes(episodes)
    check_mission_seeds(seed, episodes)
    traced = policy.trace is not None
    parts = []
    for start in range(0, episodes, CHUNK):
        n = min(CHUNK, episodes - start)
        scenarios = [family.draw(seed + start + i) for i in range(n)]
        params = stack_params([s.to_params() for s in scenarios])
        final_states, infos = rollout(policy, params, mission_keys(seed + start, n),
                                      per_mission=True, trace=traced)
        outcome = mission_outcomes(final_states, infos)
        if traced:
            histories = np.empty(n, dtype=object)  # one list per mission, never a 2-D array
            histories[:] = decision_history(infos)
            outcome["history"] = histories
        outcome.update(
            obstacles=np.array([s.n_obstacles for s in scenarios]),
            targets=np.array([s.n_targets for s in scenarios]),
            obstacle_radius_m=np.array([s.obstacle_radius_m for s in scenarios]),
            payload_g=np.array([sum(s.payloads_g) for s in scenarios]),
            initial_charge=np.array([s.initial_charge for s in scenarios]),
            station=np.array([list(s.start) for s in scenarios]),
            charge_left=np.asarray(final_states.battery_wh) / family.battery_wh)
        parts.append(outcome)
        if progress:
            progress(n)
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


STATION_GOAL = MAX_TARGETS  # the upper level's goal index of the station, after the slots
HISTORY_KEPT = 8  # decisions kept per failed mission, the last ones


def decision_history(infos) -> list[list[dict]]:
    """Per mission, each upper-level decision up to the mission's end: the step, the goal
    (``station`` or a survivor's slot), whether B_est called it feasible, the charge, and what
    B_est said the way home would cost (Wh)."""
    goal = np.asarray(infos["trace/goal"])
    decisions = np.asarray(infos["trace/decisions"])
    feasible = np.asarray(infos["trace/feasible"])
    battery = np.asarray(infos["trace/battery_wh"])
    home = np.asarray(infos["trace/station_wh"])
    recharges = np.asarray(infos["trace/recharges"])
    ended = np.asarray(infos["terminated"]) | np.asarray(infos["truncated"])
    histories = []
    for m in range(goal.shape[1]):
        last = int(ended[:, m].argmax()) if ended[:, m].any() else goal.shape[0] - 1
        new = np.flatnonzero(np.diff(decisions[: last + 1, m], prepend=-1) != 0)
        histories.append([{"step": int(t),
                           "goal": "station" if goal[t, m] == STATION_GOAL else int(goal[t, m]),
                           "feasible": bool(feasible[t, m]),
                           "battery_wh": round(float(battery[t, m]), 3),
                           "home_wh": round(float(home[t, m]), 3),
                           "recharges": int(recharges[t, m])} for t in new])
    return histories


def depletion_diagnosis(history: list[dict]) -> dict:
    """For a depleted mission: did the upper level choose the station in time? The point of
    no return is the last decision at which the charge still covered B_est's way home; in
    time means a decision for the station at or before it, after the last recharge."""
    last = history[-1]["recharges"] if history else 0
    tail = [d for d in history if d["recharges"] == last]
    covered = [d["step"] for d in tail if d["battery_wh"] >= d["home_wh"]]
    chosen = [d["step"] for d in tail if d["goal"] == "station"]
    no_return = covered[-1] if covered else None
    first = chosen[0] if chosen else None
    return {"station_chosen_at": first, "point_of_no_return": no_return,
            "station_in_time": first is not None and no_return is not None
            and first <= no_return,
            "decisions": tail[-HISTORY_KEPT:]}


def _select(outcomes: dict[str, np.ndarray], where: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[where] for k, v in outcomes.items() if k != "history"}


def _ratio(agent: float, planner: float) -> float:
    return agent / planner if planner and np.isfinite(planner) else float("nan")


def cells(family: Family, agent: dict, planner: dict | None) -> list[dict]:
    """The grid's cells (only those with missions), each with the agent's and the planner's
    figures (:data:`CELL_FIGURES`)."""
    edges = grid_edges(family)
    index = {axis: np.array([bin_of(v, edges[axis]) for v in agent[axis]]) for axis in GRID_AXES}
    rows = []
    for i in range(BINS):
        for j in range(BINS):
            for k in range(BINS):
                where = ((index["obstacles"] == i) & (index["targets"] == j)
                         & (index["initial_charge"] == k))
                if not where.any():
                    continue
                mine = summarise(_select(agent, where))
                row = {"obstacles": bin_label(edges["obstacles"], i, True),
                       "targets": bin_label(edges["targets"], j, True),
                       "initial_charge": bin_label(edges["initial_charge"], k, False),
                       "bin": [i, j, k], **{f: mine[f] for f in CELL_FIGURES}}
                if planner is not None:
                    theirs = summarise(_select(planner, where))
                    row["planner_success_rate"] = theirs["success_rate"]
                    row["planner_energy_per_delivery_wh"] = theirs["energy_per_delivery_wh"]
                    row["energy_ratio"] = _ratio(mine["energy_per_delivery_wh"],
                                                 theirs["energy_per_delivery_wh"])
                rows.append(row)
    return rows


def mission_records(agent: dict, planner: dict | None, seed: int) -> list[dict]:
    """One record per mission: its kind, how the agent's (and the planner's) flight ended, and
    for a traced policy whether its last pick was feasible by B_est, its infeasible picks,
    and for a depletion :func:`depletion_diagnosis`."""
    records = []
    for i in range(len(agent["end"])):
        record = {"seed": seed + i, "obstacles": int(agent["obstacles"][i]),
                  "obstacle_radius_m": float(agent["obstacle_radius_m"][i]),
                  "targets": int(agent["n_targets"][i]),
                  "payload_g": float(agent["payload_g"][i]),
                  "initial_charge": float(agent["initial_charge"][i]),
                  "station": [float(c) for c in agent["station"][i]],
                  "end": END_CAUSES[int(agent["end"][i])], "leg": int(agent["leg"][i]),
                  "charge_left": round(float(agent["charge_left"][i]), 4),
                  "energy_wh": round(float(agent["energy_wh"][i]), 4),
                  "recharges": int(agent["recharges"][i])}
        if planner is not None:
            record["planner_end"] = END_CAUSES[int(planner["end"][i])]
            record["planner_energy_wh"] = round(float(planner["energy_wh"][i]), 4)
        if "history" in agent:
            history = agent["history"][i]
            record["decisions"] = len(history)
            record["infeasible_picks"] = sum(not d["feasible"] for d in history)
            record["last_pick_feasible"] = bool(history[-1]["feasible"]) if history else None
            if record["end"] == "depletion":
                record["depletion"] = depletion_diagnosis(history)
            elif record["end"] != "success":
                record["last_decisions"] = history[-HISTORY_KEPT:]
        records.append(record)
    return records


def diagnosis(records: list[dict]) -> dict:
    """Where and why the family's missions ended: per end cause, the missions, their mean
    leg and charge left, and (traced policies) how many ended on a pick B_est called
    infeasible; for the depletions, how many chose the station in time, too late or never."""
    by_cause = {}
    for cause in END_CAUSES:
        mine = [r for r in records if r["end"] == cause]
        if not mine:
            continue
        row = {"missions": len(mine),
               "mean_leg": float(np.mean([r["leg"] for r in mine])),
               "mean_charge_left": float(np.mean([r["charge_left"] for r in mine]))}
        if "last_pick_feasible" in mine[0]:
            row["last_pick_infeasible"] = sum(r["last_pick_feasible"] is False for r in mine)
        by_cause[cause] = row
    result = {"by_cause": by_cause}
    depleted = [r["depletion"] for r in records if "depletion" in r]
    if depleted:
        result["depletions"] = {
            "station_in_time": sum(d["station_in_time"] for d in depleted),
            "station_too_late": sum(d["station_chosen_at"] is not None
                                    and not d["station_in_time"] for d in depleted),
            "station_never": sum(d["station_chosen_at"] is None for d in depleted)}
    return result


def evaluate_named(policy: Policy, name: str, episodes: int, seed: int = 0) -> dict:
    """A test environment by name: a family preset (:data:`eahrl.sim.family.FAMILIES`),
    flown by :func:`evaluate_family` without the planner beside it, or a scenario preset or
    file, flown by :func:`eahrl.evaluation.evaluate`."""
    from eahrl.evaluation import evaluate
    from eahrl.sim.family import FAMILIES
    from eahrl.sim.scenarios import load_scenario

    if name in FAMILIES:
        result = evaluate_family(policy, FAMILIES[name], episodes, seed)
        result["scenario"] = name
        return result
    return evaluate(policy, load_scenario(name), episodes, seed=seed)


def evaluate_family(policy: Policy, family: Family, episodes: int, seed: int = 0,
                    progress: Callable[[int], None] | None = None,
                    planner: Policy | None = None) -> dict:
    """Fly ``episodes`` missions of ``family`` from ``seed`` with ``policy`` (and the
    ``planner`` on the same missions, unless ``None``), and report them overall and per cell
    (see the module docstring)."""
    agent = fly_family(policy, family, episodes, seed, progress)
    theirs = fly_family(planner, family, episodes, seed) if planner is not None else None
    result = summarise(agent)
    result.update(policy=policy.name, family=family.name, family_ranges=family.to_dict(),
                  seed=seed, grid=dict(axes=list(GRID_AXES), edges=grid_edges(family)))
    if theirs is not None:
        summary = summarise(theirs)
        result["planner"] = {k: summary[k] for k in CELL_FIGURES}
        result["energy_ratio"] = _ratio(result["energy_per_delivery_wh"],
                                        summary["energy_per_delivery_wh"])
    result["cells"] = cells(family, agent, theirs)
    result["missions"] = mission_records(agent, theirs, seed)
    result["diagnosis"] = diagnosis(result["missions"])
    return result
