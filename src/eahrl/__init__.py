"""eahrl: energy-aware hierarchical RL for search-and-rescue delivery drones.

Importing the package registers the Gymnasium environment ``eahrl/SarDelivery-v0``.
"""

__version__ = "0.1.0"

from eahrl.envs import register_envs as _register_envs  # noqa: E402

_register_envs()
