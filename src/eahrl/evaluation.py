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
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from eahrl.policies import Policy
from eahrl.rollout import rollout
from eahrl.sim.core import mission_key
from eahrl.sim.scenarios import Scenario

CHUNK = 250  # missions per rollout call: bounds the memory of the per-step records


def check_mission_seeds(seed: int, n: int) -> None:
    """Mission seeds are 32-bit: refuse a range that would wrap around (one line)."""
    if not (0 <= seed and seed + n <= 2**32):
        raise ValueError(f"--seed: missions {seed} .. {seed + n - 1} must lie in [0, 2^32) "
                         "(mission seeds are 32-bit)")


def mission_keys(seed: int, n: int) -> jax.Array:
    """Reset keys of the missions of seeds seed .. seed + n - 1 (as the Gymnasium env uses)."""
    seeds = jnp.arange(seed, seed + n, dtype=jnp.uint32)
    return jax.vmap(lambda s: mission_key(s)[1])(seeds)


def mission_outcomes(final_states, infos) -> dict[str, np.ndarray]:
    """Per-mission arrays of a rollout (see :func:`eahrl.rollout.rollout`)."""
    success = np.asarray(infos["is_success"]).any(0)
    collision = np.asarray(infos["collision"]).any(0)
    depleted = np.asarray(infos["depleted"]).any(0)
    return {
        "success": success,
        "collision": collision,
        "depleted": depleted,
        "timeout": np.asarray(infos["truncated"]).any(0),
        "reward": np.asarray(infos["reward"]).sum(0),
        "energy_wh": np.asarray(final_states.energy_wh),
        "delivered": np.asarray(final_states.served & final_states.target_mask).sum(-1),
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
    }


MAX_EPISODES = 1_000_000
"""Largest evaluation suite (about an hour of the planner on this CPU)."""


def evaluate(policy: Policy, scenario: Scenario, episodes: int, seed: int = 0,
             progress: Callable[[int], None] | None = None) -> dict[str, float]:
    """Fly ``episodes`` seeded missions and return :func:`summarise`'s figures."""
    if not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"--episodes: must be between 1 and {MAX_EPISODES:,}, got {episodes}")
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
    result.update(policy=policy.name, scenario=scenario.name, seed=seed)
    return result
