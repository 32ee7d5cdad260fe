"""What the agents ask the battery predictor (brief part 3).

Two questions, both pure JAX functions of a :class:`~eahrl.battery.model.Predictor` (a pytree),
batched and jit-compatible:

(a) :func:`battery_needed_wh` - the battery needed to fly from here to each candidate point and
    from there to the station, with a safety margin, for all candidates at once (the HLC's
    feasibility check and the LLC's budget before the switch, paper 4.2.3).
(b) :func:`step_energy_wh` - the predicted energy of one action over the next step,
    differentiable with respect to the action (the lambda-weighted term of the LLC actor loss,
    paper eq. 13).

Both speak the predictor's feature rows (:mod:`eahrl.battery.features`): a row pairs a step's
motion with the battery reading of the step before it. The agent keeps a :class:`History` of
the last ``window`` rows, updated with :func:`push` after each executed step. The predictor
trained on simulator telemetry predicts power in W, and energies here are in Wh (the
simulator's battery unit); a predictor trained on voltage data cannot answer energy questions,
and these functions refuse it.

How (a) stays cheap: a leg flown straight at a constant cruise speed has constant motion
features, so its power is the fixed point of the predictor on a window whose rows all describe
that leg; a few fixed-point iterations from the current reading converge to it (the network
predicts a change, so each iteration is one step of relaxation). The leg energy is that power
times the leg's flight time. The path is the straight line; obstacles lengthen real paths, which
is one reason for the margin.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.battery.model import Predictor

WH_PER_J = 1.0 / 3600.0


@struct.dataclass
class History:
    """The last ``window`` feature rows (oldest first) and the latest battery reading."""

    rows: jax.Array  # (W, F)
    last_signal: jax.Array  # () battery reading of the last executed step (W)
    origin: jax.Array  # (2,) where the flight started: positions are relative to it


def motion_row(signal_prev, speed, distance, dt, position, origin, payload_kg) -> jax.Array:
    """One feature row, in the order of :data:`eahrl.battery.features.FEATURES`."""
    rel = jnp.asarray(position) - origin
    return jnp.stack(
        [
            jnp.asarray(signal_prev, jnp.float32),
            jnp.asarray(speed, jnp.float32),
            jnp.asarray(distance, jnp.float32),
            jnp.asarray(dt, jnp.float32),
            rel[0].astype(jnp.float32),
            rel[1].astype(jnp.float32),
            jnp.asarray(payload_kg, jnp.float32),
        ]
    )


def start_history(predictor: Predictor, origin, signal0, payload_kg, dt=None) -> History:
    """History at the start of a flight: the window is filled with standing-still rows."""
    dt = predictor.config.dt if dt is None else dt
    origin = jnp.asarray(origin, jnp.float32)
    row = motion_row(signal0, 0.0, 0.0, dt, origin, origin, payload_kg)
    rows = jnp.broadcast_to(row, (predictor.config.window, row.shape[0]))
    return History(rows=rows, last_signal=jnp.asarray(signal0, jnp.float32), origin=origin)


def push(history: History, signal, speed, distance, dt, position, payload_kg) -> History:
    """Record an executed step: its motion and the battery reading it produced."""
    row = motion_row(history.last_signal, speed, distance, dt, position, history.origin, payload_kg)
    rows = jnp.concatenate([history.rows[1:], row[None]], axis=0)
    return History(rows=rows, last_signal=jnp.asarray(signal, jnp.float32), origin=history.origin)


def _check_power(predictor: Predictor) -> None:
    if predictor.config.signal_kind != "power":
        raise ValueError(
            "energy questions need a power predictor, this one predicts "
            f"{predictor.config.signal_kind}"
        )


def predict_step_power(
    predictor: Predictor, history: History, speed, distance, dt, position, payload_kg
):
    """Predicted power (W) of a step with this motion, given the history."""
    row = motion_row(history.last_signal, speed, distance, dt, position, history.origin, payload_kg)
    window = jnp.concatenate([history.rows[1:], row[None]], axis=0)
    return predictor(window[None])[0]


def step_energy_wh(predictor: Predictor, history: History, state, action, env_params):
    """(b) Predicted energy (Wh) of ``action`` over the next simulator step.

    The action is turned into motion exactly as the simulator does
    (:func:`eahrl.sim.core.commanded_motion`: speed change, yaw change, motor limits), so the
    gradient with respect to the action flows through the same kinematics the agent will fly.
    ``jax.grad`` over ``action`` works; ``jax.vmap`` batches over states/histories/actions.
    """
    from eahrl.sim.core import commanded_motion

    _check_power(predictor)
    dt = env_params.dt_s
    _, dpsi, v_mean, _ = commanded_motion(state, action, env_params)
    heading = state.heading + dpsi
    p1 = state.position + dt * v_mean * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    payload = state.total_mass_kg(env_params) - env_params.power.airframe_mass_kg
    power = predict_step_power(predictor, history, v_mean, v_mean * dt, dt, p1, payload)
    return power * dt * WH_PER_J


def leg_power(
    predictor: Predictor, history: History, start, end, speed, payload_kg, n_iter: int = 8
):
    """Steady power (W) of flying straight from ``start`` to ``end`` at ``speed`` (fixed point)."""
    cfg = predictor.config
    dt = cfg.dt
    delta = jnp.asarray(end, jnp.float32) - jnp.asarray(start, jnp.float32)
    dist = jnp.linalg.norm(delta)
    u = delta / jnp.maximum(dist, 1e-6)
    steps = jnp.arange(1, cfg.window + 1, dtype=jnp.float32)[:, None]
    pos = jnp.asarray(start, jnp.float32) + u * jnp.minimum(steps * speed * dt, dist)
    rel = pos - history.origin
    const = jnp.stack(
        [
            jnp.full(cfg.window, speed),
            jnp.full(cfg.window, speed * dt),
            jnp.full(cfg.window, dt),
            rel[:, 0],
            rel[:, 1],
            jnp.full(cfg.window, payload_kg),
        ],
        axis=1,
    ).astype(jnp.float32)

    def body(p, _):
        window = jnp.concatenate([jnp.full((cfg.window, 1), p), const], axis=1)
        return predictor(window[None])[0], None

    p, _ = jax.lax.scan(body, history.last_signal, None, length=n_iter)
    return p


def battery_needed_wh(
    predictor: Predictor,
    history: History,
    position,
    targets,
    station,
    payload_now_kg,
    payload_after_kg,
    cruise_speed_mps=10.0,
    margin=0.2,
    n_iter: int = 8,
):
    """(a) Battery (Wh) to fly to each target (K, 2) and then to the station, times (1 + margin).

    ``payload_after_kg`` (K,) is the payload left after serving each target (the return leg is
    lighter). Returns (K,) Wh. To ask only "reach the station", pass the station as the target.
    """
    _check_power(predictor)
    targets = jnp.asarray(targets, jnp.float32)
    position = jnp.asarray(position, jnp.float32)
    station = jnp.asarray(station, jnp.float32)
    payload_after = jnp.broadcast_to(jnp.asarray(payload_after_kg, jnp.float32), targets.shape[:1])
    v = jnp.asarray(cruise_speed_mps, jnp.float32)

    def one(target, after):
        p1 = leg_power(predictor, history, position, target, v, payload_now_kg, n_iter)
        p2 = leg_power(predictor, history, target, station, v, after, n_iter)
        t1 = jnp.linalg.norm(target - position) / v
        t2 = jnp.linalg.norm(station - target) / v
        return (p1 * t1 + p2 * t2) * WH_PER_J

    return jax.vmap(one)(targets, payload_after) * (1.0 + margin)
