"""Evaluate a policy on a fixed, seeded set of missions and summarise what happened.

Mission i of ``evaluate(policy, scenario, episodes=N, seed=S)`` is the mission of seed S + i,
the same one ``SarDeliveryEnv.reset(seed=S + i)`` gives and ``eahrl render --seed S + i``
draws, so any number in a table can be looked at.

Definitions (every algorithm and the planner are scored by the same function):

- success: every survivor served without collision or battery depletion;
- collision: an obstacle hit or the area left; depletion: battery empty (counted apart);
- timeout: the step limit reached first (truncation, neither success nor failure);
- avg_reward: mean over missions of the summed mission reward (:class:`MissionReward`);
- energy_per_delivery_wh: energy spent over all missions / deliveries over all missions;
- mean_path_length_m, mean_mission_time_s: over all missions (recharge time included);
- ci95: 95% percentile-bootstrap intervals over missions of the main means.

Why each mission ended (:data:`END_CAUSES`, exactly one per mission):

- ``success``: every survivor served;
- ``obstacle``: an obstacle hit; ``boundary``: the area left (both count as collision);
- ``depletion``: the battery ran empty;
- ``timeout``: the step limit reached first (or, for a rollout shorter than the step limit,
  still flying at its last step).

Each mission also records its ``leg``, the 0-based index of the delivery it was flying to
when it ended: the number of survivors served by then for a failure or a timeout, and the
last leg (``n_targets - 1``) for a success; and ``end_speed_mps``, the speed flown on the step
that ended it (``info["speed_mps"]`` of :func:`eahrl.sim.core.step`: the mean of the step's
old and new speed, i.e. the impact speed of a collision, which the state itself no longer
holds, since the simulator sets its speed to 0 on a failure).

:func:`summarise` adds ``end_causes`` (rate of each cause, summing to 1), ``end_counts``
(missions per cause), ``failures_by_leg`` (per failure cause, missions per leg: a list of
``max n_targets`` counts) and ``end_speed_mps`` (mean end speed per cause, NaN where none);
:func:`evaluate` also returns ``missions``, the per-mission ``end``, ``leg`` and
``end_speed_mps`` lists, mission i of the suite at index i.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from eahrl.policies import Policy
from eahrl.rollout import rollout
from eahrl.sim.core import SEED_LIMIT, mission_key
from eahrl.sim.scenarios import Scenario

END_KEYS = ("end_causes", "end_counts", "failures_by_leg", "end_speed_mps", "missions")
"""The keys of an evaluation about why its missions ended (see the module docstring)."""
CHUNK = 250  # missions per rollout call: bounds the memory of the per-step records


def check_mission_seeds(seed: int, n: int) -> None:
    """Mission seeds are 32-bit: refuse a range that would wrap around (one line)."""
    if not (0 <= seed and seed + n <= SEED_LIMIT):
        raise ValueError(f"--seed: missions {seed} .. {seed + n - 1} must lie in [0, 2^32) "
                         "(mission seeds are 32-bit)")


def mission_keys(seed: int, n: int) -> jax.Array:
    """Reset keys of the missions of seeds seed .. seed + n - 1 (as the Gymnasium env uses)."""
    seeds = jnp.arange(seed, seed + n, dtype=jnp.uint32)
    return jax.vmap(lambda s: mission_key(s)[1])(seeds)


END_CAUSES = ("success", "obstacle", "boundary", "depletion", "timeout")
"""Why a mission ended, in this order; ``mission_outcomes(...)["end"]`` indexes it."""
FAILURE_CAUSES = END_CAUSES[1:]


def end_causes(success, obstacle, boundary, depleted) -> np.ndarray:
    """Index into :data:`END_CAUSES` of each mission (the simulator reports one event per
    ending step; the order only matters for a hand-built record)."""
    return np.select([success, obstacle, boundary, depleted], [0, 1, 2, 3], 4).astype(np.int8)


def mission_outcomes(final_states, infos) -> dict[str, np.ndarray]:
    """Per-mission arrays of a rollout (see :func:`eahrl.rollout.rollout`)."""
    success = np.asarray(infos["is_success"]).any(0)
    collision = np.asarray(infos["collision"]).any(0)
    boundary = np.asarray(infos["out_of_bounds"]).any(0)
    depleted = np.asarray(infos["depleted"]).any(0)
    truncated = np.asarray(infos["truncated"])
    ended = np.asarray(infos["terminated"]) | truncated
    # the step that ended each mission (the last one scanned for a mission still flying)
    end_step = np.where(ended.any(0), ended.argmax(0), ended.shape[0] - 1)
    missions = np.arange(ended.shape[1])
    n_targets = np.asarray(final_states.target_mask).sum(-1)
    delivered = np.asarray(final_states.served & final_states.target_mask).sum(-1)
    return {
        "success": success,
        "collision": collision,
        "depleted": depleted,
        "timeout": truncated.any(0),
        "end": end_causes(success, collision & ~boundary, boundary, depleted),
        "leg": np.where(success, n_targets - 1, delivered).astype(np.int32),
        "end_speed_mps": np.asarray(infos["speed_mps"])[end_step, missions].astype(np.float64),
        "n_targets": n_targets.astype(np.int32),
        "reward": np.asarray(infos["reward"]).sum(0),
        "energy_wh": np.asarray(final_states.energy_wh),
        "delivered": delivered,
        "path_length_m": np.asarray(final_states.path_length_m),
        "time_s": np.asarray(final_states.time_s),
        "recharges": np.asarray(final_states.recharge_count),
    }


def bootstrap_ci95(values: np.ndarray, seed: int = 0) -> list[float]:
    """95% percentile-bootstrap interval of the mean over missions (scipy.stats.bootstrap)."""
    values = np.asarray(values, np.float64)
    if len(values) < 2 or np.all(values == values[0]):
        return [float(values.mean()), float(values.mean())]
    res = stats.bootstrap((values,), np.mean, n_resamples=2000, method="percentile",
                          confidence_level=0.95, rng=np.random.default_rng(seed))
    return [float(res.confidence_interval.low), float(res.confidence_interval.high)]


def end_summary(outcomes: dict[str, np.ndarray]) -> dict:
    """``end_causes``, ``end_counts``, ``failures_by_leg`` and ``end_speed_mps`` of
    :func:`summarise` (see the module docstring)."""
    end, leg, speed = outcomes["end"], outcomes["leg"], outcomes["end_speed_mps"]
    n = len(end)
    legs = int(max(outcomes["n_targets"].max(initial=0), leg.max(initial=-1) + 1))
    counts = {c: int((end == i).sum()) for i, c in enumerate(END_CAUSES)}
    return {
        "end_causes": {c: counts[c] / n if n else float("nan") for c in END_CAUSES},
        "end_counts": counts,
        "failures_by_leg": {
            c: np.bincount(leg[end == i], minlength=legs).astype(int).tolist()
            for i, c in enumerate(END_CAUSES) if c in FAILURE_CAUSES},
        "end_speed_mps": {c: float(speed[end == i].mean()) if counts[c] else float("nan")
                          for i, c in enumerate(END_CAUSES)},
    }


def mission_list(outcomes: dict[str, np.ndarray]) -> dict[str, list]:
    """The compact per-mission record of :func:`evaluate` (``missions``)."""
    return {"end": [END_CAUSES[int(i)] for i in outcomes["end"]],
            "leg": outcomes["leg"].astype(int).tolist(),
            "end_speed_mps": np.round(outcomes["end_speed_mps"], 3).tolist()}


def describe_ends(result: dict) -> list[str]:
    """Two human-readable lines of an evaluation's end causes (empty for an old result)."""
    if "end_causes" not in result:
        return []
    counts, speeds = result["end_counts"], result["end_speed_mps"]
    ends = ", ".join(
        f"{c} {100 * result['end_causes'][c]:.1f}% ({counts[c]}"
        + (f", {speeds[c]:.1f} m/s" if counts[c] and speeds[c] is not None else "") + ")"
        for c in END_CAUSES)
    legs = "; ".join(f"{c} {result['failures_by_leg'][c]}" for c in FAILURE_CAUSES
                     if counts[c])
    return [f"ends (share, missions, mean end speed): {ends}",
            f"failures by leg (missions at legs 0, 1, ...): {legs or 'none'}"]


def summarise(outcomes: dict[str, np.ndarray]) -> dict:
    deliveries = outcomes["delivered"].sum()
    ci = {
        "success_rate": bootstrap_ci95(outcomes["success"]),
        "collision_rate": bootstrap_ci95(outcomes["collision"]),
        "depletion_rate": bootstrap_ci95(outcomes["depleted"]),
        "avg_reward": bootstrap_ci95(outcomes["reward"]),
        "mean_energy_wh": bootstrap_ci95(outcomes["energy_wh"]),
    }
    return {
        "episodes": int(len(outcomes["success"])),
        "success_rate": float(outcomes["success"].mean()),
        "collision_rate": float(outcomes["collision"].mean()),
        "depletion_rate": float(outcomes["depleted"].mean()),
        "timeout_rate": float(outcomes["timeout"].mean()),
        "avg_reward": float(outcomes["reward"].mean()),
        "energy_per_delivery_wh": (float(outcomes["energy_wh"].sum() / deliveries)
                                   if deliveries else float("nan")),
        "mean_energy_wh": float(outcomes["energy_wh"].mean()),
        "mean_path_length_m": float(outcomes["path_length_m"].mean()),
        "mean_mission_time_s": float(outcomes["time_s"].mean()),
        "recharge_count": float(outcomes["recharges"].mean()),
        "ci95": ci,
        **end_summary(outcomes),
    }


MAX_EPISODES = 1_000_000
"""Largest evaluation suite (about an hour of the planner on this CPU)."""


def check_episodes(episodes: int) -> None:
    if not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"--episodes: must be between 1 and {MAX_EPISODES:,}, got {episodes}")


def evaluate(policy: Policy, scenario: Scenario, episodes: int, seed: int = 0,
             progress: Callable[[int], None] | None = None) -> dict:
    """Fly ``episodes`` seeded missions and return :func:`summarise`'s figures, plus
    ``missions`` (:func:`mission_list`: why each mission ended, its leg and end speed)."""
    check_episodes(episodes)
    check_mission_seeds(seed, episodes)
    params = scenario.to_params()
    parts = []
    for start in range(0, episodes, CHUNK):
        n = min(CHUNK, episodes - start)
        final_states, infos = rollout(policy, params, mission_keys(seed + start, n))
        parts.append(mission_outcomes(final_states, infos))
        if progress:
            progress(n)
    outcomes = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    result = summarise(outcomes)
    result.update(missions=mission_list(outcomes), policy=policy.name, scenario=scenario.name,
                  seed=seed)
    return result
