"""Simulator telemetry for the agents' predictor: many missions at varied speeds, payloads and
paths, flown by a simple stochastic pilot, logged in the telemetry schema.

Why a scripted pilot and not random actions: uniformly random actions stall near the start
(speed changes average out) and crash, which gives narrow speed coverage. The pilot steers
toward the current survivor (then the station), tracks a cruise-speed set-point redrawn every
10-60 s uniformly in [0, max speed], and adds action noise; it does not avoid obstacles, so
some missions end in a collision - their flown part is still valid telemetry. The power is the
simulator's (the calibrated physical model), so the predictor learns the energy the agents
will actually pay.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.telemetry import PHASES, Flight


def _pilot_rollout(key, params, n_steps: int):
    from eahrl.sim import reset, step
    from eahrl.sim.observations import current_goal

    k_reset, k_run = jax.random.split(key)
    _, state = reset(k_reset, params)

    def body(carry, k):
        state, v_set, hold = carry
        k1, k2, k3 = jax.random.split(k, 3)
        redraw = hold <= 0
        v_set = jnp.where(
            redraw, jax.random.uniform(k1, (), minval=0.0, maxval=params.max_speed_mps), v_set
        )
        hold = jnp.where(redraw, jax.random.randint(k2, (), 10, 61), hold - 1)
        goal = jnp.where(
            jnp.all(state.served | ~state.target_mask), state.station, current_goal(state)
        )
        d = goal - state.position
        err = jnp.arctan2(d[1], d[0]) - state.heading
        err = jnp.arctan2(jnp.sin(err), jnp.cos(err))
        a_yaw = err / (params.max_yaw_rate_rps * params.dt_s)
        a_spd = (v_set - state.speed) / (params.max_accel_mps2 * params.dt_s)
        action = jnp.clip(jnp.stack([a_spd, a_yaw]) + 0.3 * jax.random.normal(k3, (2,)), -1.0, 1.0)
        payload = state.total_mass_kg(params) - params.power.airframe_mass_kg
        was_done = state.done
        _, state, _, _, _, info = step(k3, state, action, params)
        rec = (state.position, info["power_w"], payload, ~was_done)
        return (state, v_set, hold), rec

    keys = jax.random.split(k_run, n_steps)
    init = (state, jnp.float32(0.0), jnp.int32(0))
    _, (pos, power, payload, live) = jax.lax.scan(body, init, keys)
    return state.position, pos, power, payload, live


def simulate_flights(n_missions: int = 64, seed: int = 0, scenario: str = "train") -> list[Flight]:
    """Fly ``n_missions`` seeded missions of ``scenario``; one schema flight per mission."""
    from eahrl.sim.scenarios import load_scenario

    params = load_scenario(scenario).to_params()
    n_steps = int(params.max_steps)
    keys = jax.random.split(jax.random.key(seed), n_missions)
    run = jax.jit(jax.vmap(lambda k: _pilot_rollout(k, params, n_steps)))
    start, pos, power, payload, live = (np.asarray(a) for a in run(keys))
    dt = float(params.dt_s)
    flights = []
    for i in range(n_missions):
        n = int(live[i].sum())  # steps flown before the mission ended
        if n < 2:
            continue
        p = pos[i, :n]
        prev = np.vstack([start[i][None], p[:-1]])
        vel = (p - prev) / dt  # mean velocity over each step
        zeros = np.zeros((n, 1))
        flights.append(
            Flight(
                flight_id=f"sim-{seed}-{i}",
                time=dt * np.arange(n),
                position=np.hstack([p, zeros]),
                velocity=np.hstack([vel, zeros]),
                payload_kg=payload[i, :n].astype(np.float64),
                signal=power[i, :n].astype(np.float64),
                signal_kind="power",
                phase=np.full(n, PHASES.index("cruise")),
                source=f"eahrl battery simulate (scenario {scenario}, seed {seed})",
            )
        )
    return flights
