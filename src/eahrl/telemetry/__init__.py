"""Telemetry: one schema for flight logs, and adapters from each source into it."""

from eahrl.telemetry.adapters import (
    FORMATS,
    detect_format,
    load,
    load_crazyflie,
    load_csv,
    load_m100,
    load_sim,
    parse_mapping,
    write_csv,
)
from eahrl.telemetry.schema import (
    MAX_RESAMPLED_STEPS,
    PHASES,
    SIGNAL_UNITS,
    Flight,
    TelemetryError,
    resample,
    resampled_steps,
)
from eahrl.telemetry.ulog import load_ulog

__all__ = [
    "FORMATS",
    "MAX_RESAMPLED_STEPS",
    "PHASES",
    "SIGNAL_UNITS",
    "Flight",
    "TelemetryError",
    "detect_format",
    "load",
    "load_crazyflie",
    "load_csv",
    "load_m100",
    "load_sim",
    "load_ulog",
    "parse_mapping",
    "resample",
    "resampled_steps",
    "write_csv",
]
