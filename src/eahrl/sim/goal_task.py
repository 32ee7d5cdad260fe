"""The goal task: fly to one goal point. SAC + HER, HAC's lower level and the Gymnasium goal
environment (``eahrl/SarDeliveryGoal-v0``) all learn it; the proposed method's LLC learns it
with a battery-budget term on top (:func:`eahrl.agents.rewards.llc_reward`).

- **Reached** (:func:`goal_reached`): the step's swept segment passes within the reach radius
  of the goal, exactly as the simulator serves a survivor anywhere on the segment. The
  simulator clips a mission's last step onto the reach circle, so the end point lies on the
  circle up to float round-off; :data:`REACH_TOLERANCE_M` absorbs that round-off (without it
  about half of the mission-completing steps scored as misses).
- **Reward** (:class:`GoalReward`, paper eqs. 20-21 without the budget term): progress toward
  the goal, a bonus on reaching it, and the goal-free costs of time, energy, the obstacle
  safety zone, a low battery and a crash (obstacle hit, area left or battery depleted). The
  goal-dependent part is recomputed from positions for any relabelled goal
  (:func:`goal_reward`); the goal-free part is computed once per step
  (:func:`goal_free_reward`) and carried beside the transition (``extras["other"]``, or
  ``info["goal_free_reward"]`` in the Gymnasium env). The terms eq. 20 shares with the
  proposed LLC's reward (:func:`progress_reward`, :func:`reach_bonus`, :func:`battery_low`)
  are defined here once, and :class:`GoalReward`'s defaults are the LLC's.
- **End of a goal phase**: reaching the goal ends it (no bootstrap past the goal), as does a
  crash; so a relabelled goal that the step reaches is terminal too.

Goals are positions / area (the Gymnasium ``achieved_goal`` / ``desired_goal``); ``p0`` is the
position before the step, / area.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from eahrl.sim import geometry
from eahrl.sim.types import EnvParams

REACH_TOLERANCE_M = 1e-3
"""Slack of the reach test (m): the float round-off of a step clipped onto the reach circle."""
HUNDRED_M = 100.0
"""Distances enter the low level's rewards in units of 100 m (both levels' progress terms)."""


@struct.dataclass
class GoalReward:
    """Constants of the goal task's dense reward (the proposed LLC's R_L1..R_L5 defaults)."""

    progress_per_100m: float = 1.0
    """Per 100 m gained toward the goal."""
    reached: float = 10.0
    """On the step that reaches the goal."""
    step: float = 0.05
    """Cost of each step."""
    energy_per_wh: float = 2.0
    """Cost per Wh the step drew from the battery. With the step cost it puts the cheapest
    way to cover ground near the power model's most economical cruise (about 12 m/s for the
    default airframe: per metre, (0.05 + 2 P(v) / 3600) / v is least there), where the time
    cost alone would send the drone at full speed (20 m/s: twice the Wh per km) and deplete
    long missions."""
    safety_zone: float = 0.5
    """Cost of a step that ends inside an obstacle's safety zone."""
    crash: float = 20.0
    """Cost of an obstacle hit, leaving the area or depleting the battery."""
    low_battery: float = 1.0
    """Cost of a step that ends below ``low_battery_frac`` of the capacity."""
    low_battery_frac: float = 0.1
    """Threshold of the low-battery cost."""


def progress_reward(per_100m, distance_before_m, distance_after_m):
    """R1 of eq. 20: ``per_100m`` for each 100 m gained toward the goal."""
    return per_100m * (distance_before_m - distance_after_m) / HUNDRED_M


def reach_bonus(reached, bonus):
    """R2 of eq. 20: ``bonus`` on the step that reaches the goal."""
    return jnp.where(reached, bonus, 0.0)


def battery_low(battery_wh, capacity_wh, low_frac):
    """The condition of the low-battery cost (R5 of eq. 20): below ``low_frac`` of capacity."""
    return battery_wh < low_frac * capacity_wh


def goal_reached(goal_xy, p0, p1, reach_radius_m):
    """The segment p0 -> p1 (m) passes within the reach radius of ``goal_xy`` (m), up to
    :data:`REACH_TOLERANCE_M`."""
    return geometry.passes_within(goal_xy, p0, p1, reach_radius_m, REACH_TOLERANCE_M)


def reached_scaled(params: EnvParams, achieved_goal, goal, p0):
    """:func:`goal_reached` on goal-space points (/ area), any leading axes."""
    a = params.area_m
    return goal_reached(goal * a, p0 * a, achieved_goal * a, params.reach_radius_m)


def crashed(info) -> jnp.ndarray:
    """The step ended the mission in a failure that is the flyer's fault: an obstacle hit,
    leaving the area (both in ``info["collision"]``) or an empty battery."""
    return info["collision"] | info["depleted"]


def goal_free_reward(cfg: GoalReward, params: EnvParams, info) -> jnp.ndarray:
    """The part of a step's goal reward that does not depend on the goal, from the step's
    ``info`` (:func:`eahrl.sim.core.step`): time, energy, a low battery, the safety zone and
    a crash."""
    low = battery_low(info["battery_wh"], params.battery_wh, cfg.low_battery_frac)
    return (-cfg.step - cfg.energy_per_wh * info["step_energy_wh"]
            - jnp.where(low, cfg.low_battery, 0.0)
            - jnp.where(info["in_safety_zone"], cfg.safety_zone, 0.0)
            - jnp.where(crashed(info), cfg.crash, 0.0)).astype(jnp.float32)


def dense_reward(params: EnvParams, progress_per_100m, reached_bonus, achieved_goal, goal, p0,
                 other):
    """Progress and reach toward ``goal`` from positions (/ area), plus the goal-free ``other``;
    any leading axes (a relabelled batch)."""
    a = params.area_m
    d0 = jnp.linalg.norm(goal * a - p0 * a, axis=-1)
    d1 = jnp.linalg.norm(goal * a - achieved_goal * a, axis=-1)
    hit = reached_scaled(params, achieved_goal, goal, p0)
    return progress_reward(progress_per_100m, d0, d1) + reach_bonus(hit, reached_bonus) + other


def goal_reward(params: EnvParams, cfg: GoalReward, achieved_goal, goal, p0, other):
    """The goal task's reward of a step from ``p0`` to ``achieved_goal`` toward ``goal``."""
    return dense_reward(params, cfg.progress_per_100m, cfg.reached, achieved_goal, goal, p0,
                        other).astype(jnp.float32)


def check_goal_reward(cfg: GoalReward) -> None:
    """The ranges the constants keep (one line naming the first that does not)."""
    import math

    for name, value in vars(cfg).items():
        if not math.isfinite(value):
            raise ValueError(f"rewards.{name}: must be finite, got {value}")
    if not 0 <= cfg.low_battery_frac <= 1:
        raise ValueError(f"rewards.low_battery_frac: a battery fraction, between 0 and 1, got "
                         f"{cfg.low_battery_frac}")
    for name in ("reached", "step", "energy_per_wh", "safety_zone", "crash", "low_battery"):
        if getattr(cfg, name) < 0:
            raise ValueError(f"rewards.{name}: a bonus or a cost's size, at least 0, got "
                             f"{getattr(cfg, name)}")
