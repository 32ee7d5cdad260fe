"""eahrl: energy-aware hierarchical RL for search-and-rescue delivery drones.

Importing the package registers the Gymnasium environments ``eahrl/SarDelivery-v0`` (one
mission, the mission reward) and ``eahrl/SarDeliveryGoal-v0`` (one leg, the goal task); a
script that does not import it names the module in the id:
``gymnasium.make("eahrl:eahrl/SarDelivery-v0")``. Importing it starts no JAX backend.

``eahrl.load_agent(name_or_dir, scenario=...)`` gives a trained agent that acts from the
env's observations (:mod:`eahrl.agents.deployed`).
"""

__version__ = "0.2.0"

from eahrl.envs import register_envs as _register_envs  # noqa: E402

_register_envs()

_LAZY = {"load_agent": "eahrl.agents.deployed", "Agent": "eahrl.agents.deployed"}


def __getattr__(name: str):
    # Lazy, as the envs are: the agents import JAX and the simulator.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Agent", "__version__", "load_agent"]
