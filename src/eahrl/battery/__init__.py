"""Bi-LSTM battery predictor: features, model, training (grouped CV, Table 4 grid), agent API."""

from eahrl.battery.features import FEATURES, Windows, grouped_folds, prepare
from eahrl.battery.model import Config, Predictor, load, load_shipped, save

__all__ = [
    "FEATURES",
    "Config",
    "Predictor",
    "Windows",
    "grouped_folds",
    "load",
    "load_shipped",
    "prepare",
    "save",
]
