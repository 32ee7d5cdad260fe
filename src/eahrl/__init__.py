"""eahrl: energy-aware hierarchical RL for search-and-rescue delivery drones."""
__version__ = "0.1.0"
