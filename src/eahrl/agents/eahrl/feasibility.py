"""Which HLC candidates are feasible: predicted need, plus a margin, within the battery.

The need of a candidate is the predictor's battery to reach it and then the station
(:func:`eahrl.battery.agent.battery_needed_wh`). The paper tuned its margin by hand after 1000
episodes; here the margin adapts to the predictor's observed errors — a running mean of its
relative error on the legs actually flown, times a factor — and never drops below a fixed
floor, which alone is the ``fixed`` option.

Used by the HLC view in :mod:`eahrl.agents.eahrl.decisions` (``hlc_view``).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class MarginState:
    relative_error: jnp.ndarray  # running mean of |predicted - flown| / flown on finished legs


def init_margin() -> MarginState:
    return MarginState(relative_error=jnp.float32(0.0))


def update_margin(state: MarginState, predicted_wh, flown_wh, smoothing: float = 0.05):
    error = jnp.abs(predicted_wh - flown_wh) / jnp.maximum(flown_wh, 1e-6)
    return MarginState(relative_error=(1 - smoothing) * state.relative_error + smoothing * error)


def margin_fraction(state: MarginState, *, floor: float = 0.15, factor: float = 2.0,
                    adaptive: bool = True):
    return jnp.maximum(floor, factor * state.relative_error) if adaptive else jnp.float32(floor)


def feasible_candidates(need_wh, battery_wh, valid, margin_frac, is_station):
    """[K] bool: a valid candidate whose need with the margin fits the charge; the station is
    always feasible (it is where the charge comes from)."""
    fits = need_wh * (1.0 + margin_frac) <= battery_wh
    return valid & (fits | is_station)
