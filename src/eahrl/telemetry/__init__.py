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
from eahrl.telemetry.schema import PHASES, SIGNAL_UNITS, Flight, TelemetryError, resample

__all__ = [
    "FORMATS",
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
    "parse_mapping",
    "resample",
    "write_csv",
]
