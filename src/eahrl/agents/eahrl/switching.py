"""The HLC's switching mechanism (paper 4.2.3).

At first the HLC trusts the battery predictor for budgets and feasibility; it hands over to
its own ΔB once its critic is at least as trustworthy as the predictor: the running mean of
|δ_TD| falls below the running mean of |δ_LSTM| and a minimum number of episodes has passed.
The two errors live in different units (reward vs Wh), so the trainer compares them as
relative errors: the budget critic's RMS TD error over the size of its values
(|δ| / (|Q| + 1)), and the predictor's |predicted - flown| / flown on legs that reached their
goal. Both are then fractions of what they estimate. Modes: ``never`` (always the
predictor), ``always`` (always the HLC's ΔB), ``adaptive`` (the rule above). The switch is
one-way and its episode is recorded so training logs can show it.

Applied per finished episode by :mod:`eahrl.agents.eahrl.trainer`.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

MODES = ("never", "always", "adaptive")


@struct.dataclass
class SwitchState:
    td_error: jnp.ndarray  # running mean of |delta_TD| (relative, see the module docstring)
    predictor_error: jnp.ndarray  # running mean of |delta_LSTM| (relative)
    switched: jnp.ndarray  # bool
    switch_episode: jnp.ndarray  # -1 until the switch


def init_switch(mode: str) -> SwitchState:
    if mode not in MODES:
        raise ValueError(f"switch mode: expected one of {', '.join(MODES)}, got {mode!r}")
    always = mode == "always"
    return SwitchState(td_error=jnp.float32(jnp.inf), predictor_error=jnp.float32(jnp.inf),
                       switched=jnp.array(always),
                       switch_episode=jnp.int32(0 if always else -1))


def update_switch(state: SwitchState, *, mode: str, episode, td_abs, predictor_abs,
                  capacity_wh=1.0, min_episodes: int = 1000, smoothing: float = 0.01):
    """Fold one episode's mean |δ_TD| and |δ_LSTM| into the running means and apply the rule.
    Both must be in one unit; ``capacity_wh`` divides both (1 for relative errors, the
    battery capacity for errors in Wh). Running means are exponential with weight
    ``smoothing`` (the first value seeds them)."""

    def running(old, new):
        new = new / capacity_wh
        return jnp.where(jnp.isfinite(old), (1 - smoothing) * old + smoothing * new, new)

    td = running(state.td_error, td_abs)
    lstm = running(state.predictor_error, predictor_abs)
    if mode == "adaptive":
        now = ~state.switched & (episode >= min_episodes) & (td < lstm)
    else:
        now = jnp.array(False)
    return SwitchState(td_error=td, predictor_error=lstm, switched=state.switched | now,
                       switch_episode=jnp.where(now, jnp.int32(episode), state.switch_episode))
