"""Energy model: electrical power of the multirotor as a function of flight state and mass."""

from eahrl.energy.power_model import (
    PowerParams,
    electrical_power,
    max_feasible_speed,
    mechanical_power,
    motor_load,
    within_motor_limits,
)

__all__ = [
    "PowerParams",
    "electrical_power",
    "max_feasible_speed",
    "mechanical_power",
    "motor_load",
    "within_motor_limits",
]
