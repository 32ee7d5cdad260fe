"""eahrl: energy-aware hierarchical RL for search-and-rescue delivery drones.

Importing the package registers the Gymnasium environments ``eahrl/SarDelivery-v0`` (one
mission, the mission reward) and ``eahrl/SarDeliveryGoal-v0`` (one leg, the goal task).
"""

__version__ = "0.2.0"

from eahrl.envs import register_envs as _register_envs  # noqa: E402

_register_envs()
