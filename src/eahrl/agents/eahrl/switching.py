"""The HLC's switching mechanism (paper 4.2.3).

At first the HLC trusts the battery predictor for budgets and feasibility; it hands over to
its own ΔB once that is at least as trustworthy as the predictor: the running mean of the
HLC's error falls below the running mean of the predictor's error and a minimum number of
episodes has passed. The paper compares a battery error with a reward-unit TD error; here
both are errors of the same quantity in the same unit, on the same legs: on every leg that
reached its goal, |ΔB - flown| for the budget the HLC's own head proposed (whether or not it
was used) and |B_est - flown| for the predictor, in Wh, each episode's mean divided by the
battery capacity. (A TD error cannot serve: it holds the spread of option returns, which no
critic removes, and never fell below the predictor's error in any run.)

Modes: ``never`` (always the predictor), ``always`` (always the HLC's ΔB), ``adaptive`` (the
rule above). The switch is one-way and its episode is recorded so training logs can show it.

Applied per finished episode by :mod:`eahrl.agents.eahrl.trainer`.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

MODES = ("never", "always", "adaptive")


@struct.dataclass
class SwitchState:
    hlc_error: jnp.ndarray  # running mean of the HLC's |ΔB - flown| / capacity
    predictor_error: jnp.ndarray  # running mean of the predictor's |B_est - flown| / capacity
    switched: jnp.ndarray  # bool
    switch_episode: jnp.ndarray  # -1 until the switch


def init_switch(mode: str) -> SwitchState:
    if mode not in MODES:
        raise ValueError(f"switch mode: expected one of {', '.join(MODES)}, got {mode!r}")
    always = mode == "always"
    return SwitchState(hlc_error=jnp.float32(jnp.inf), predictor_error=jnp.float32(jnp.inf),
                       switched=jnp.array(always),
                       switch_episode=jnp.int32(0 if always else -1))


def update_switch(state: SwitchState, *, mode: str, episode, hlc_abs, predictor_abs,
                  capacity_wh=1.0, min_episodes: int = 1000, smoothing: float = 0.01):
    """Fold one episode's mean |ΔB - flown| and |B_est - flown| (Wh) into the running means
    and apply the rule. ``capacity_wh`` divides both, so the logged means are fractions of
    the battery. Running means are exponential with weight ``smoothing`` (the first value
    seeds them)."""

    def running(old, new):
        new = new / capacity_wh
        return jnp.where(jnp.isfinite(old), (1 - smoothing) * old + smoothing * new, new)

    hlc = running(state.hlc_error, hlc_abs)
    lstm = running(state.predictor_error, predictor_abs)
    if mode == "adaptive":
        now = ~state.switched & (episode >= min_episodes) & (hlc < lstm)
    else:
        now = jnp.array(False)
    return SwitchState(hlc_error=hlc, predictor_error=lstm, switched=state.switched | now,
                       switch_episode=jnp.where(now, jnp.int32(episode), state.switch_episode))
