"""The JAX simulator: pure `reset`/`step` over pytree state and params (gymnax style)."""

from eahrl.sim.core import mission_key, reset, step
from eahrl.sim.mission_reward import MissionReward, less_delivery
from eahrl.sim.observations import (
    FLAT_FEATURES,
    HLCObservation,
    flat_observation,
    hlc_observation,
    lidar,
    llc_observation,
)
from eahrl.sim.types import MAX_OBSTACLES, MAX_TARGETS, EnvParams, EnvState

__all__ = [
    "FLAT_FEATURES",
    "MAX_OBSTACLES",
    "MAX_TARGETS",
    "EnvParams",
    "EnvState",
    "HLCObservation",
    "MissionReward",
    "flat_observation",
    "hlc_observation",
    "less_delivery",
    "lidar",
    "mission_key",
    "llc_observation",
    "reset",
    "step",
]
