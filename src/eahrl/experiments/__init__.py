"""Experiments: the one training loop every agent shares, its checkpoints and its driver."""
