"""Steady cruise power over speed × payload: how the agents ask the battery predictor cheaply.

The HLC needs B_est for every candidate at every decision, and the LLC's actor loss (eq. 13)
needs the energy of an action for every sample of every update. Asking the Bi-LSTM directly
costs ~40 ms per decision on this 2-core CPU (9 candidates × 2 legs × a fixed point of 8
network passes, :func:`eahrl.battery.agent.battery_needed_wh`;
``benchmarks/predictor_queries.py``) and under ``vmap`` every lane pays it every step; that
would multiply the cost of training several times.

What the agents ask is narrower than what the network can answer: the power of flying straight
at a steady speed with a given payload. That is the predictor's fixed point on a window of
constant motion (:func:`eahrl.battery.agent.leg_power`), which after convergence no longer
depends on the history. So it is computed once, on a grid of speeds and payloads, when the
agent is built, and the agents interpolate the table: bilinear, hence differentiable in speed
(piecewise constant slope) for the λ term. The same table can be filled from the physical
power model (``source="physics"``), which is what the simulator integrates — an upper bound on
how good a predictor can be, and the ablation that shows what the learned model costs.

Neither source sees acceleration or turns (the predictor's inputs have none), nor obstacles on
the way; the feasibility margin (:mod:`eahrl.agents.eahrl.feasibility`) grows with the errors this
leaves on the legs actually flown.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from eahrl.energy.power_model import PowerParams, electrical_power

SOURCES = ("lstm", "physics")
WH_PER_J = 1.0 / 3600.0


@struct.dataclass
class CruisePower:
    """Power (W) on a grid: ``power_w[i, j]`` at ``speeds_mps[i]`` and ``payloads_kg[j]``."""

    speeds_mps: jax.Array  # [S] increasing
    payloads_kg: jax.Array  # [P] increasing
    power_w: jax.Array  # [S, P]
    source: str = struct.field(pytree_node=False, default="physics")

    def __call__(self, speed, payload_kg):
        """Bilinear interpolation (clamped at the grid's edges); broadcasts over its inputs."""
        speed, payload_kg = jnp.broadcast_arrays(jnp.asarray(speed, jnp.float32),
                                                 jnp.asarray(payload_kg, jnp.float32))
        i, t = _cell(self.speeds_mps, speed)
        j, u = _cell(self.payloads_kg, payload_kg)
        p = self.power_w
        return ((1 - t) * (1 - u) * p[i, j] + t * (1 - u) * p[i + 1, j]
                + (1 - t) * u * p[i, j + 1] + t * u * p[i + 1, j + 1])

    def leg_energy_wh(self, start, end, payload_kg, speed_mps: float, length=None,
                      wind=None, gust_std_mps=0.0):
        """Energy (Wh) of flying from ``start`` to ``end`` at ``speed_mps``: straight, or along
        ``length(start, end)`` metres when a length function is given.

        ``speed_mps`` is over the ground. With a ``wind`` ([2] m/s, the steady wind known at
        the start) the leg is priced at the airspeed of its straight direction,
        ``|v d - w|``, raised to its RMS under gusts of ``gust_std_mps`` per component
        (``sqrt(a^2 + 2 sigma^2)``: power is convex in airspeed, so gusts cost on average).
        """
        start, end = jnp.broadcast_arrays(jnp.asarray(start), jnp.asarray(end))
        straight = jnp.linalg.norm(end - start, axis=-1)
        dist = straight if length is None else length(start, end)
        v = jnp.float32(speed_mps)
        air = v
        if wind is not None:
            d = (end - start) / jnp.maximum(straight, 1e-6)[..., None]
            air = jnp.sqrt(jnp.sum((v * d - wind) ** 2, axis=-1) + 2.0 * gust_std_mps**2)
        return self(air, payload_kg) * dist / v * WH_PER_J


def _cell(grid, x):
    """Index of the grid cell holding ``x`` and the position within it, both clamped."""
    # The grid points at or below x, counted (searchsorted side="right" but for the sign of
    # a zero, which the clamp hides): no loop and no total-order compare, so the ONNX export
    # can trace it.
    below = jnp.sum(grid <= jnp.asarray(x)[..., None], axis=-1)
    i = jnp.clip(below - 1, 0, grid.shape[0] - 2)
    t = jnp.clip((x - grid[i]) / (grid[i + 1] - grid[i]), 0.0, 1.0)
    return i, t


def speed_grid(max_speed_mps: float, n: int = 17) -> np.ndarray:
    return np.linspace(0.0, float(max_speed_mps), n, dtype=np.float32)


def payload_grid(max_payload_kg: float, n: int = 9) -> np.ndarray:
    return np.linspace(0.0, max(float(max_payload_kg), 1e-3), n, dtype=np.float32)


def physics_table(power: PowerParams, speeds: np.ndarray, payloads: np.ndarray) -> CruisePower:
    mass = power.airframe_mass_kg + jnp.asarray(payloads)[None, :]
    table = electrical_power(power, jnp.asarray(speeds)[:, None], mass)
    return CruisePower(jnp.asarray(speeds), jnp.asarray(payloads), table, "physics")


PREDICTOR_PAYLOAD_KG = 0.175
"""The most payload on board in the shipped simulator predictor's training telemetry
(``eahrl battery simulate`` of ``train``: 25 + 25 + 50 + 75 g). Beyond it the network
extrapolates and is not to be trusted: at 354 g it answered 440 W for a cruise that costs
187 W, so that every survivor of a heavy mission looked out of reach."""


def lstm_table(predictor, power: PowerParams, speeds: np.ndarray, payloads: np.ndarray,
               n_iter: int = 16, trusted_payload_kg: float = PREDICTOR_PAYLOAD_KG) -> CruisePower:
    """The predictor's fixed point for each (speed, payload), started from the physical
    model's value (which only speeds up convergence: the fixed point forgets its start).

    Above ``trusted_payload_kg`` the predictor answers at that payload, scaled by the
    physical model's growth with mass from there: the table keeps the predictor's level and
    the physics' slope, where the network never saw a flight."""
    from eahrl.battery.agent import leg_power, start_history

    beyond = payloads > trusted_payload_kg + 1e-6  # the grid's float32 edge is not beyond
    asked = np.where(beyond, np.float32(trusted_payload_kg), payloads).astype(np.float32)
    start = np.asarray(physics_table(power, speeds, asked).power_w)
    growth = np.asarray(physics_table(power, speeds, payloads).power_w) / start
    far = 10_000.0  # a leg longer than the window: every row describes cruise

    @jax.jit
    def fill(start):
        def one(v, kg, p0):
            history = start_history(predictor, jnp.zeros(2), p0, kg)
            return leg_power(predictor, history, jnp.zeros(2), jnp.array([far, 0.0]), v, kg,
                             n_iter=n_iter)

        v = jnp.broadcast_to(jnp.asarray(speeds)[:, None], start.shape)
        kg = jnp.broadcast_to(jnp.asarray(asked)[None, :], start.shape)
        return jax.vmap(one)(v.reshape(-1), kg.reshape(-1), start.reshape(-1)).reshape(
            start.shape)

    table = np.asarray(fill(jnp.asarray(start)))
    table = np.where(beyond[None, :], table * growth, table)
    if not np.all(np.isfinite(table)):
        raise ValueError("battery predictor gave a non-finite cruise power")
    return CruisePower(jnp.asarray(speeds), jnp.asarray(payloads), jnp.asarray(table), "lstm")


@functools.lru_cache(maxsize=8)
def _cached(source: str, power_items: tuple, max_speed: float, max_payload: float) -> tuple:
    power = PowerParams(**{k: jnp.float32(v) for k, v in power_items})
    speeds, payloads = speed_grid(max_speed), payload_grid(max_payload)
    if source == "physics":
        table = physics_table(power, speeds, payloads)
    else:
        from eahrl.battery import load_shipped

        table = lstm_table(load_shipped("power-sim"), power, speeds, payloads)
    return tuple(np.asarray(x) for x in (table.speeds_mps, table.payloads_kg, table.power_w))


def cruise_power(source: str, params) -> CruisePower:
    """The table for a scenario's :class:`~eahrl.sim.types.EnvParams` (cached per airframe),
    filled from the shipped simulator-trained predictor (``"lstm"``) or the physical model."""
    if source not in SOURCES:
        raise ValueError(f"energy source: expected one of {', '.join(SOURCES)}, got {source!r}")
    power_items = tuple(sorted((k, float(v)) for k, v in vars(params.power).items()))
    max_payload = float(jnp.sum(params.payloads_kg))
    arrays = _cached(source, power_items, float(params.max_speed_mps), max_payload)
    return CruisePower(*(jnp.asarray(a) for a in arrays), source=source)
