"""The two levels' rewards of the proposed method (paper 4.3.1, eqs. 17-18; 4.3.2, eqs. 20-21).

The paper names the terms but gives no constants; every constant is in :class:`HRLRewardConfig`
with its unit, chosen here and kept fixed across algorithms where a term is shared. Distances
enter in units of 100 m and battery quantities as fractions of the capacity, so the terms are
of comparable size.

These are pure functions of the quantities the option loop tracks; the loop that calls them is
:mod:`eahrl.agents.eahrl.trainer`. HAC's lower level and SAC + HER learn the goal task of
:mod:`eahrl.sim.goal_task` instead (the same progress, reach and cost terms with the LLC's
default constants, no budget term, and an energy cost).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from eahrl.sim.goal_task import HUNDRED_M, GoalReward, battery_low, progress_reward, reach_bonus

_GOAL_TASK = GoalReward()  # the low level's constants are the goal task's


@struct.dataclass
class HRLRewardConfig:
    """Reward constants of both levels. Names follow the paper's R_H*, R_L*, w1, w2."""

    # High level (eq. 17-18).
    r_h1: float = 1.0
    """Base reward for targeting a new goal."""
    w1: float = 0.5
    """Per 100 m of distance to the chosen target."""
    w2: float = 2.0
    """Per unit of predicted battery fraction to reach it."""
    travel_weight: float = 0.5
    """Per 100 m actually flown during the option (D_t)."""
    r_h2: float = 5.0
    """Penalty for choosing an infeasible target."""
    r_h3: float = 10.0
    """Per delivery."""
    r_h4: float = 10.0
    """All targets served without a recharge."""
    r_h5: float = 2.0
    """Recharging when critically low."""
    r_h7: float = 5.0
    """Not recharging when critically low."""
    r_h8: float = 2.0
    """Recharging when not needed."""
    critical_battery_frac: float = 0.25
    """Below this, the battery is "critically low"."""
    needless_recharge_frac: float = 0.6
    """Above this, a recharge is unnecessary."""
    # Low level (eq. 20-21 and R_L1..R_L5): by default the goal task's constants.
    progress_per_100m: float = _GOAL_TASK.progress_per_100m
    """Scale of R1 = d(s_t) - d(s_t+1)."""
    r_l1: float = _GOAL_TASK.reached
    """Goal reached."""
    r_l2: float = _GOAL_TASK.step
    """Per step."""
    r_l3: float = _GOAL_TASK.low_battery
    """Battery below the threshold."""
    r_l4: float = _GOAL_TASK.safety_zone
    """Inside an obstacle's safety zone."""
    r_l5: float = _GOAL_TASK.crash
    """Collision (R_L5 > R_L4, as the paper requires)."""
    low_battery_frac: float = _GOAL_TASK.low_battery_frac
    """Threshold of R5."""


def check_rewards(cfg: HRLRewardConfig) -> None:
    """The ranges the constants must keep (one line naming the first that does not)."""
    import math

    for name in ("critical_battery_frac", "needless_recharge_frac", "low_battery_frac"):
        value = getattr(cfg, name)
        if not 0 <= value <= 1:
            raise ValueError(f"rewards.{name}: a battery fraction, between 0 and 1, got {value}")
    for name, value in vars(cfg).items():
        if not math.isfinite(value):
            raise ValueError(f"rewards.{name}: must be finite, got {value}")
    if not cfg.r_l5 > cfg.r_l4:
        raise ValueError(f"rewards.r_l5: the collision penalty must exceed the safety-zone one "
                         f"(paper: R_L5 > R_L4 = {cfg.r_l4}), got {cfg.r_l5}")


def hlc_reward(cfg: HRLRewardConfig, *, chose_station, feasible, distance_m, predicted_frac,
               travelled_m, deliveries, mission_success, recharges_so_far, battery_frac):
    """Reward of one high-level decision, paid at the end of its option.

    ``predicted_frac`` is B_est of the chosen candidate (battery fraction the predictor says
    reaching it costs); ``battery_frac`` is the charge when the decision was taken.
    """
    critical = battery_frac < cfg.critical_battery_frac
    # R1 (eq. 17) applies to choosing a target; the station's choice is scored by R4.
    r1 = jnp.where(chose_station, 0.0,
                   cfg.r_h1 - (cfg.w1 * distance_m / HUNDRED_M + cfg.w2 * predicted_frac))
    r1 = r1 - cfg.travel_weight * travelled_m / HUNDRED_M
    r1 = r1 - jnp.where(feasible | chose_station, 0.0, cfg.r_h2)
    r2 = cfg.r_h3 * deliveries
    r3 = jnp.where(mission_success & (recharges_so_far == 0), cfg.r_h4, 0.0)
    r4 = jnp.where(chose_station,
                   jnp.where(critical, cfg.r_h5,
                             jnp.where(battery_frac > cfg.needless_recharge_frac, -cfg.r_h8, 0.0)),
                   jnp.where(critical, -cfg.r_h7, 0.0))
    return r1 + r2 + r3 + r4


def llc_reward(cfg: HRLRewardConfig, *, distance_before_m, distance_after_m, reached,
               battery_wh, battery_at_goal_wh, predicted_battery_wh, capacity_wh,
               in_safety_zone, collision):
    """Intrinsic reward of one low-level step toward the HLC's goal.

    ``battery_at_goal_wh`` is B_HLC (the charge the HLC expects on arrival: the option's start
    charge minus its budget); ``predicted_battery_wh`` is the predictor's B_est for this state.
    """
    r1 = progress_reward(cfg.progress_per_100m, distance_before_m, distance_after_m)
    r2 = reach_bonus(reached, cfg.r_l1)
    r3 = -cfg.r_l2
    r4 = (battery_wh - battery_at_goal_wh) * (predicted_battery_wh - battery_wh) / capacity_wh
    r5 = jnp.where(battery_low(battery_wh, capacity_wh, cfg.low_battery_frac), -cfg.r_l3, 0.0)
    r6 = jnp.where(in_safety_zone, -cfg.r_l4, 0.0)
    r7 = jnp.where(collision, -cfg.r_l5, 0.0)
    return r1 + r2 + r3 + r4 + r5 + r6 + r7
