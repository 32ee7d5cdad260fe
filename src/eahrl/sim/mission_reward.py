"""The mission reward: the extrinsic reward every algorithm is scored with, its constants and
its terms, in one place.

:func:`eahrl.sim.core.step` pays :func:`mission_reward` on every step. The proposed method's
high level counts deliveries through its own term (R_H3 of eq. 18), so it takes the step's
reward without the delivery term (:func:`less_delivery`).
"""

from __future__ import annotations

from flax import struct


@struct.dataclass
class MissionReward:
    """The extrinsic, mission-level reward's constants: one function for every algorithm.

    The paper gives no constants; these are ours, documented here and kept fixed across
    algorithms. Units: per event, per step, per Wh, per metre.
    """

    delivery: float = 10.0  # each survivor served
    success: float = 20.0  # all survivors served
    collision: float = -20.0  # obstacle hit or area left
    depletion: float = -20.0  # battery ran out
    step: float = -0.01  # each control step (time efficiency)
    energy_per_wh: float = -1.0  # battery energy spent
    progress_per_m: float = 0.02  # metres gained toward the nearest unserved survivor


def mission_reward(rw: MissionReward, *, deliveries, success, crashed, depleted, energy_wh,
                   progress_m):
    """One step's mission reward: ``deliveries`` survivors served, ``success`` (all served),
    ``crashed`` (an obstacle hit or the area left), ``depleted``, ``energy_wh`` drawn and
    ``progress_m`` gained toward the nearest unserved survivor."""
    return (rw.delivery * deliveries + rw.success * success + rw.collision * crashed
            + rw.depletion * depleted + rw.step + rw.energy_per_wh * energy_wh
            + rw.progress_per_m * progress_m)


def less_delivery(rw: MissionReward, reward, newly_delivered):
    """A step's mission reward (``step``'s ``reward``) without its delivery term, from the
    survivors the step served (``info["newly_delivered"]``)."""
    return reward - rw.delivery * newly_delivered
