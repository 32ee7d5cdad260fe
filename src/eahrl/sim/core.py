"""The simulator: gymnax-style pure functions over pytree state and params.

    obs, state = reset(key, params)
    obs, state, reward, terminated, truncated, info = step(key, state, action, params)

Both are jit-, vmap- and scan-safe. One control step lasts ``params.dt_s`` seconds; the drone
flies a straight segment at the mean of its old and new speed along its new heading, and every
event of the step (collision, leaving the area, battery empty, survivor or station reached) is
located exactly on that segment, so nothing is skipped at 20 m/s. A step on a finished mission
(``state.done``) changes nothing and returns zero reward, which lets fixed-length scans run
batches of missions that end at different times (see :func:`step` for exactly what it returns).

``obs`` is the flat view (:func:`eahrl.sim.observations.flat_observation`); the hierarchical
agents compute their own views from ``state``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.energy.power_model import electrical_power, max_feasible_speed, within_motor_limits
from eahrl.sim import geometry, mission
from eahrl.sim.observations import flat_observation
from eahrl.sim.types import MAX_TARGETS, EnvParams, EnvState

WH_PER_J = 1.0 / 3600.0
SEED_LIMIT = 2**32  # jax.random.PRNGKey takes the seed modulo 2^32: larger ones would alias


def mission_key(seed) -> tuple[jax.Array, jax.Array]:
    """(step key, reset key) of mission `seed`: the one convention every entry point uses."""
    step_key, reset_key = jax.random.split(jax.random.PRNGKey(seed))
    return step_key, reset_key


def reset(key: jax.Array, params: EnvParams):
    k_start, k_layout, k_charge = jax.random.split(key, 3)
    start = mission.sample_start(k_start, params)
    targets, target_mask, obstacles, obstacle_mask, layout_ok = mission.sample_layout(
        k_layout, params, start)
    charge = jax.random.uniform(
        k_charge, minval=params.initial_charge_low, maxval=params.initial_charge_high
    )
    # Face the middle of the area so the first step never leaves it from a corner.
    centre = jnp.full(2, params.area_m / 2)
    heading = jnp.arctan2(centre[1] - start[1], centre[0] - start[0])
    payloads = jnp.where(target_mask, params.payloads_kg, 0.0)
    state = EnvState(
        position=start.astype(jnp.float32),
        speed=jnp.float32(0.0),
        heading=jnp.float32(heading),
        battery_wh=jnp.float32(charge * params.battery_wh),
        energy_wh=jnp.float32(0.0),
        time_s=jnp.float32(0.0),
        step=jnp.int32(0),
        path_length_m=jnp.float32(0.0),
        served=jnp.zeros(MAX_TARGETS, bool),
        goal_index=jnp.int32(0),
        at_station=jnp.array(True),
        recharge_count=jnp.int32(0),
        done=jnp.array(False),
        targets=targets.astype(jnp.float32),
        target_mask=target_mask,
        payloads_kg=payloads.astype(jnp.float32),
        obstacles=obstacles.astype(jnp.float32),
        obstacle_mask=obstacle_mask,
        station=start.astype(jnp.float32),
        layout_ok=layout_ok,
    )
    state = state.replace(goal_index=nearest_unserved(state, state.served))
    return flat_observation(state, params), state


def _unserved_distances(position, state: EnvState, served):
    """Distance from a point to each active, unserved target (inf elsewhere)."""
    d = jnp.linalg.norm(state.targets - position, axis=-1)
    return jnp.where(state.target_mask & ~served, d, jnp.inf)


def nearest_unserved(state: EnvState, served):
    """Index of the closest active, unserved target (0 when none is left)."""
    return jnp.argmin(_unserved_distances(state.position, state, served)).astype(jnp.int32)


def _distance_to_nearest_unserved(position, state: EnvState):
    nearest = jnp.min(_unserved_distances(position, state, state.served))
    return jnp.where(jnp.isfinite(nearest), nearest, 0.0)


def commanded_motion(state: EnvState, action, params: EnvParams):
    """New speed, heading change and the flight condition of the step, within motor limits.

    A command the motors cannot deliver (paper Table 3: 160 W, 0.8 N m per motor) is not
    flown: the speed is capped at the fastest the motors sustain at the current mass, and the
    acceleration and turn rate are scaled down together until the step is feasible.
    """
    action = jnp.clip(action, -1.0, 1.0)
    mass = state.total_mass_kg(params)
    v0 = state.speed
    v_cmd = jnp.clip(v0 + action[0] * params.max_accel_mps2 * params.dt_s, 0.0,
                     params.max_speed_mps)
    dpsi = action[1] * params.max_yaw_rate_rps * params.dt_s
    v1, dpsi = _within_motor_limits(params, mass, v0, v_cmd, dpsi)
    v_mean = 0.5 * (v0 + v1)
    accel = (v1 - v0) / params.dt_s
    turn_rate = dpsi / params.dt_s
    power_w = electrical_power(params.power, v_mean, mass, accel, turn_rate)
    return v1, dpsi, v_mean, power_w


def swept_clearance(p0, p1, state: EnvState, params: EnvParams):
    """Smallest distance (m) from the segment p0->p1 to any obstacle surface."""
    d = geometry.point_segment_distance(state.obstacles, p0[None], p1[None])
    return jnp.min(jnp.where(state.obstacle_mask, d, jnp.inf)) - params.obstacle_radius_m


def _within_motor_limits(params: EnvParams, mass, v0, v_cmd, dpsi):
    v_cap = max_feasible_speed(params.power, mass, jnp.float32(params.max_speed_mps))
    v1 = jnp.minimum(v_cmd, v_cap)
    v_mean = 0.5 * (v0 + v1)

    def feasible(k):
        return within_motor_limits(
            params.power, v_mean, mass, k * (v1 - v0) / params.dt_s, k * dpsi / params.dt_s
        )

    def shrink(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        ok = feasible(mid)
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    k_lo, _ = jax.lax.fori_loop(0, 12, shrink, (jnp.float32(0.0), jnp.float32(1.0)))
    k = jnp.where(feasible(1.0), 1.0, k_lo)
    return v0 + k * (v1 - v0), k * dpsi


def step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
    """One control step of one mission (vmap it for many).

    Args:
        key: unused (the dynamics are deterministic); it keeps the gymnax signature.
        state: the mission in flight.
        action: shape (2,): speed and heading commands, clipped to [-1, 1]. Any other shape
            is refused with a ``ValueError`` at trace time (shapes are static under jit and
            vmap, so the check costs nothing in the compiled step). Values are not checked
            here (jit cannot raise on them): a NaN action flies NaN; the Gymnasium faces
            (:mod:`eahrl.envs.gym_env`) refuse NaN and infinite actions.
        params: the scenario's :class:`EnvParams`.

    Returns:
        ``(obs, state, reward, terminated, truncated, info)``. ``terminated`` on success,
        collision (obstacle or the area's edge) or depletion; ``truncated`` when the step limit
        is reached first; the step that ends a mission sets ``state.done``.

    Stepping a finished mission (``state.done``) returns it frozen: the state comes back
    unchanged (leaf for leaf), the observation is that state's, the reward is 0,
    ``terminated`` and ``truncated`` are False (the end was reported once, on the step that
    ended it), and ``info`` reports no event (``newly_delivered`` 0, no collision, depletion,
    success or recharge, ``step_energy_wh``, ``power_w`` and ``speed_mps`` 0) while its
    running totals (``delivered``, ``battery_wh``, ``energy_wh``, ``time_s``, ...) are the
    final ones. This is what lets fixed-length scans and vmapped batches run missions that end
    at different times; a Gymnasium env on top keeps the flags set instead (see
    ``SarDeliveryEnv``).
    """
    if jnp.shape(action) != (2,):
        raise ValueError(f"action: expected shape (2,) (speed and heading commands), got shape "
                         f"{tuple(jnp.shape(action))}")
    del key  # the dynamics are deterministic; the key keeps the gymnax signature
    v1, dpsi, v_mean, power_w = commanded_motion(state, action, params)
    heading1 = geometry.wrap_angle(state.heading + dpsi)
    direction = jnp.stack([jnp.cos(heading1), jnp.sin(heading1)])
    p0 = state.position
    p1 = p0 + params.dt_s * v_mean * direction
    step_energy_wh = power_w * params.dt_s * WH_PER_J

    # Where on the segment each failure would happen (inf: it does not).
    r = params.obstacle_radius_m
    s_hit = jnp.min(jnp.where(
        state.obstacle_mask, geometry.segment_circle_entry(p0, p1, state.obstacles, r), jnp.inf))
    s_out = geometry.segment_box_exit(p0, p1, params.area_m)
    s_empty = jnp.where(step_energy_wh > state.battery_wh,
                        state.battery_wh / jnp.maximum(step_energy_wh, 1e-9), jnp.inf)
    s_fail = jnp.minimum(jnp.minimum(s_hit, s_out), s_empty)

    # Deliveries count if they happen before any failure on the segment.
    open_targets = state.target_mask & ~state.served
    s_reach = jnp.where(open_targets, geometry.segment_circle_entry(
        p0, p1, state.targets, params.reach_radius_m), jnp.inf)
    newly_served = s_reach <= jnp.minimum(s_fail, 1.0)
    served = state.served | newly_served
    success = jnp.all(served | ~state.target_mask)
    s_last_delivery = jnp.max(jnp.where(newly_served, s_reach, 0.0))
    failed = ~success & (s_fail <= 1.0)
    s_end = jnp.where(success, s_last_delivery, jnp.where(failed, s_fail, 1.0))

    collision = failed & (s_hit == s_fail)
    out_of_bounds = failed & ~collision & (s_out == s_fail)
    depleted = failed & ~collision & ~out_of_bounds
    p_end = p0 + s_end * (p1 - p0)
    energy_used = jnp.where(depleted, state.battery_wh, s_end * step_energy_wh)
    battery = jnp.maximum(state.battery_wh - energy_used, 0.0)
    terminated = success | failed

    # A recharge is a landing: entering the station zone with a charge below
    # recharge_below_frac ends the step there; the drone lands on the station, recharges for
    # recharge_steps and waits at rest (speed 0, heading kept) for its next command, so the
    # next step cannot carry it out of the area from a station near the edges. A drone
    # already in the zone lands by stopping there: a step that ends at rest in the zone below
    # that charge recharges too, without flying out and back in.
    s_station = geometry.segment_circle_entry(p0, p1, state.station, params.reach_radius_m)
    entered_station = ~state.at_station & (s_station <= s_end)
    charge_on_arrival = state.battery_wh - jnp.minimum(s_station, 1.0) * step_energy_wh
    low = params.recharge_below_frac * params.battery_wh
    arrived = entered_station & ~terminated & (charge_on_arrival < low)
    stopped_on_pad = (state.at_station & (v1 <= 0.0)
                      & (jnp.linalg.norm(p_end - state.station) <= params.reach_radius_m))
    landed = ~entered_station & stopped_on_pad & ~terminated & (battery < low)
    recharged = arrived | landed
    energy_used = jnp.where(arrived, s_station * step_energy_wh, energy_used)
    battery = jnp.where(recharged, params.battery_wh, battery)
    s_end = jnp.where(arrived, s_station, s_end)
    p_end = jnp.where(arrived, state.station, p_end)
    extra_steps = jnp.where(recharged, params.recharge_steps, 0)

    step_count = state.step + 1 + extra_steps
    truncated = ~terminated & (step_count >= params.max_steps)
    elapsed = s_end * params.dt_s + extra_steps * params.dt_s

    rw = params.reward
    progress = (_distance_to_nearest_unserved(p0, state)
                - _distance_to_nearest_unserved(p_end, state))
    reward = (rw.delivery * jnp.sum(newly_served) + rw.success * success
              + rw.collision * (collision | out_of_bounds) + rw.depletion * depleted
              + rw.step + rw.energy_per_wh * energy_used + rw.progress_per_m * progress)

    goal_served = served[state.goal_index]
    new_state = state.replace(
        position=p_end,
        speed=jnp.where(terminated, jnp.where(success, v1, 0.0),
                        jnp.where(recharged, 0.0, v1)),
        heading=heading1,
        battery_wh=battery,
        energy_wh=state.energy_wh + energy_used,
        time_s=state.time_s + elapsed,
        step=step_count,
        path_length_m=state.path_length_m + jnp.linalg.norm(p_end - p0),
        served=served,
        at_station=jnp.linalg.norm(p_end - state.station) <= params.reach_radius_m,
        recharge_count=state.recharge_count + recharged,
        done=terminated | truncated,
    )
    new_state = new_state.replace(goal_index=jnp.where(
        goal_served, nearest_unserved(new_state, served), state.goal_index))

    # A finished mission stays as it was.
    frozen = state.done
    new_state = jax.tree_util.tree_map(lambda old, new: jnp.where(frozen, old, new),
                                       state, new_state)
    reward = jnp.where(frozen, 0.0, reward)
    terminated = ~frozen & terminated
    truncated = ~frozen & truncated
    # Clearance along the whole swept segment, so a step cannot cut the safety zone unseen.
    clearance = swept_clearance(p0, new_state.position, new_state, params)
    info = {
        "delivered": jnp.sum(new_state.served & new_state.target_mask).astype(jnp.int32),
        "newly_delivered": jnp.where(frozen, 0, jnp.sum(newly_served)).astype(jnp.int32),
        "collision": ~frozen & (collision | out_of_bounds),
        "out_of_bounds": ~frozen & out_of_bounds,
        "depleted": ~frozen & depleted,
        "is_success": ~frozen & success,
        "recharged": ~frozen & recharged,
        "battery_wh": new_state.battery_wh,
        "energy_wh": new_state.energy_wh,
        "step_energy_wh": jnp.where(frozen, 0.0, energy_used),
        "power_w": jnp.where(frozen, 0.0, power_w),
        # The speed flown on the step: the drone covers its segment at the mean of its old and
        # new speed, so this is the speed at the step's end, a collision's or depletion's
        # included (``state.speed`` is set to 0 on a failure and cannot tell it); 0 if frozen.
        "speed_mps": jnp.where(frozen, 0.0, v_mean).astype(jnp.float32),
        "min_obstacle_distance_m": clearance,
        "in_safety_zone": clearance < params.safety_distance_m,
        "time_s": new_state.time_s,
        "position": new_state.position,
        "path_length_m": new_state.path_length_m,
    }
    return (flat_observation(new_state, params), new_state, reward.astype(jnp.float32),
            terminated, truncated, info)
