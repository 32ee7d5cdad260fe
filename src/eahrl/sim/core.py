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

:func:`step` runs in stages, each a pure function: the flight dynamics (the commanded
segment and its power), the events along the swept segment (failures, deliveries), the
recharge, the reward (:func:`eahrl.sim.mission_reward.mission_reward`), the next state, and
the freeze of a finished mission.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from eahrl.energy.power_model import electrical_power, max_feasible_speed, within_motor_limits
from eahrl.sim import geometry, mission, wind
from eahrl.sim.mission_reward import mission_reward
from eahrl.sim.observations import flat_observation
from eahrl.sim.types import MAX_TARGETS, EnvParams, EnvState

WH_PER_J = 1.0 / 3600.0
SEED_LIMIT = 2**32  # jax.random.PRNGKey takes the seed modulo 2^32: larger ones would alias


def mission_key(seed) -> tuple[jax.Array, jax.Array]:
    """(step key, reset key) of mission `seed`: the one convention every entry point uses."""
    step_key, reset_key = jax.random.split(jax.random.PRNGKey(seed))
    return step_key, reset_key


def reset(key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """A new mission of the scenario ``params``, drawn from ``key`` (vmap it for many).

    The start (a random corner, or the scenario's fixed point), which is also the station; the
    obstacles and survivors; the charge, uniform in the scenario's range of the battery; the
    wind, when the scenario has one. The drone is at rest on the station, facing the middle
    of the area, its goal the nearest survivor. Returns ``(obs, state)``: the flat
    observation (:func:`eahrl.sim.observations.flat_observation`) and the
    :class:`EnvState` at step 0.
    """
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
    wind_steady, wind_gust, wind_key = (wind.draw(key, params.wind) if params.wind.enabled
                                        else wind.still_air_state())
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
        wind_steady=wind_steady,
        wind_gust=wind_gust,
        wind_key=wind_key,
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

    Speeds are ground speeds: the autopilot holds the commanded velocity over the ground. A
    command the motors cannot deliver (paper Table 3: 160 W, 0.8 N m per motor) is not
    flown: the speed is capped at the fastest the motors sustain at the current mass, and the
    acceleration and turn rate are scaled down together until the step is feasible. In wind
    (:mod:`eahrl.sim.wind`) the motors and the power model see the airspeed along the new
    heading, ``|v d - w|``, with the wind at the step's start; the turn's centripetal force
    stays the ground path's (``m v_ground r``).
    """
    action = jnp.clip(action, -1.0, 1.0)
    mass = state.total_mass_kg(params)
    v0 = state.speed
    v_cmd = jnp.clip(v0 + action[0] * params.max_accel_mps2 * params.dt_s, 0.0,
                     params.max_speed_mps)
    dpsi = action[1] * params.max_yaw_rate_rps * params.dt_s
    if params.wind.enabled:
        return _commanded_motion_in_wind(state, params, mass, v0, v_cmd, dpsi)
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


def _shrink_to_feasible(feasible, iterations: int = 12):
    """The largest k in [0, 1] with ``feasible(k)`` (1 if feasible at full command), found by
    bisection to 2^-iterations; what k scales is the caller's (in still air the acceleration
    and the turn together, in wind the speed change or the turn)."""

    def shrink(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        ok = feasible(mid)
        return jnp.where(ok, mid, lo), jnp.where(ok, hi, mid)

    k_lo, _ = jax.lax.fori_loop(0, iterations, shrink, (jnp.float32(0.0), jnp.float32(1.0)))
    return jnp.where(feasible(1.0), 1.0, k_lo)


def _within_motor_limits(params: EnvParams, mass, v0, v_cmd, dpsi):
    v_cap = max_feasible_speed(params.power, mass, jnp.float32(params.max_speed_mps))
    v1 = jnp.minimum(v_cmd, v_cap)
    v_mean = 0.5 * (v0 + v1)

    def feasible(k):
        return within_motor_limits(
            params.power, v_mean, mass, k * (v1 - v0) / params.dt_s, k * dpsi / params.dt_s
        )

    k = _shrink_to_feasible(feasible)
    return v0 + k * (v1 - v0), k * dpsi


AIRSPEED_SEARCH_CAP_MPS = 40.0  # above any airspeed the motors reach: the search's ceiling
WIND_SHRINK_ITERATIONS = 8  # each of the two searches in wind: to 1/256 of the command
AIRSPEED_SEARCH_ITERATIONS = 16  # the airspeed limit to 40 / 2^16, under 1 mm/s


def _commanded_motion_in_wind(state: EnvState, params: EnvParams, mass, v0, v_cmd, dpsi):
    """:func:`commanded_motion` with the wind at the drone: the motors' airspeed limit caps
    the ground speed along the new heading, and power is priced at the airspeed.

    Near that limit (a strong headwind) a turn needs thrust the motors may not have. The
    autopilot then keeps the turn and gives up speed, braking at most at the full
    deceleration; only a turn that no speed allows is scaled down (with the braking, as in
    still air). Without that priority a drone flying at the limit into the wind could not
    turn away from an obstacle.
    """
    w = state.wind()
    air_cap = max_feasible_speed(params.power, mass, jnp.float32(AIRSPEED_SEARCH_CAP_MPS),
                                 AIRSPEED_SEARCH_ITERATIONS)
    v_brake = jnp.maximum(v0 - params.max_accel_mps2 * params.dt_s, 0.0)

    def along(k_turn):
        """(unit direction, the command's end speed within the ground-speed cap) of the
        heading after the turn at fraction ``k_turn``."""
        heading = state.heading + k_turn * dpsi
        d = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
        return d, jnp.minimum(v_cmd, wind.ground_speed_cap(air_cap, d, w))

    def condition(k_speed, k_turn, d, target):
        """(end speed, mean speed, airspeed, accel, turn rate as the power model takes it)
        with the speed change toward ``target`` at fraction ``k_speed`` from full braking and
        the turn at fraction ``k_turn``."""
        v1 = v_brake + k_speed * (jnp.maximum(target, v_brake) - v_brake)
        v1 = jnp.where(k_speed >= 1.0, target, v1)
        v_mean = 0.5 * (v0 + v1)
        air = wind.airspeed(v_mean, d, w)
        turn = k_turn * dpsi / params.dt_s * v_mean / jnp.maximum(air, 1e-3)
        return v1, v_mean, air, (v1 - v0) / params.dt_s, turn

    def feasible(k_speed, k_turn, d, target):
        _, _, air, accel, turn = condition(k_speed, k_turn, d, target)
        return within_motor_limits(params.power, air, mass, accel, turn)

    d_full, target_full = along(1.0)
    k_speed = _shrink_to_feasible(lambda k: feasible(k, 1.0, d_full, target_full),
                                  WIND_SHRINK_ITERATIONS)
    turn_ok = (feasible(0.0, 1.0, d_full, target_full)
               | feasible(1.0, 1.0, d_full, target_full))
    k_turn = jnp.where(turn_ok, 1.0, _shrink_to_feasible(
        lambda k: feasible(0.0, k, *along(k)), WIND_SHRINK_ITERATIONS))
    k_speed = jnp.where(turn_ok, k_speed, 0.0)
    v1, v_mean, air, accel, turn = condition(k_speed, k_turn, *along(k_turn))
    return v1, k_turn * dpsi, v_mean, electrical_power(params.power, air, mass, accel, turn)


class _Flight(NamedTuple):
    """The step as commanded: the swept segment p0 -> p1 and what flying it costs."""

    p0: jax.Array
    p1: jax.Array
    v1: jax.Array  # speed at the step's end
    heading: jax.Array  # heading flown (the new one)
    v_mean: jax.Array  # speed along the segment
    power_w: jax.Array
    energy_wh: jax.Array  # energy of the whole segment


class _Outcome(NamedTuple):
    """How far along the segment the step got and what happened there."""

    newly_served: jax.Array  # [MAX_TARGETS] bool
    served: jax.Array  # [MAX_TARGETS] bool
    success: jax.Array
    collision: jax.Array  # an obstacle hit
    out_of_bounds: jax.Array  # the area left
    depleted: jax.Array
    terminated: jax.Array
    recharged: jax.Array
    s_end: jax.Array  # segment parameter where the step ends
    p_end: jax.Array
    energy_used: jax.Array  # Wh drawn from the battery
    battery: jax.Array  # charge at the step's end
    extra_steps: jax.Array  # control steps a recharge adds


def _flight_dynamics(state: EnvState, action, params: EnvParams) -> _Flight:
    v1, dpsi, v_mean, power_w = commanded_motion(state, action, params)
    heading1 = geometry.wrap_angle(state.heading + dpsi)
    direction = jnp.stack([jnp.cos(heading1), jnp.sin(heading1)])
    p0 = state.position
    p1 = p0 + params.dt_s * v_mean * direction
    return _Flight(p0, p1, v1, heading1, v_mean, power_w, power_w * params.dt_s * WH_PER_J)


def _failure_points(state: EnvState, flight: _Flight, params: EnvParams):
    """Where on the segment each failure would happen (inf: it does not): an obstacle hit,
    leaving the area, the battery running out; and the first of them."""
    s_hit = jnp.min(jnp.where(state.obstacle_mask, geometry.segment_circle_entry(
        flight.p0, flight.p1, state.obstacles, params.obstacle_radius_m), jnp.inf))
    s_out = geometry.segment_box_exit(flight.p0, flight.p1, params.area_m)
    s_empty = jnp.where(flight.energy_wh > state.battery_wh,
                        state.battery_wh / jnp.maximum(flight.energy_wh, 1e-9), jnp.inf)
    return s_hit, s_out, jnp.minimum(jnp.minimum(s_hit, s_out), s_empty)


def _deliveries(state: EnvState, flight: _Flight, s_fail, params: EnvParams):
    """The survivors served on the segment: reached (entering the reach circle, at the entry's
    segment parameter, which orders it against the failures) before any failure."""
    open_targets = state.target_mask & ~state.served
    s_reach = jnp.where(open_targets, geometry.segment_circle_entry(
        flight.p0, flight.p1, state.targets, params.reach_radius_m), jnp.inf)
    newly_served = s_reach <= jnp.minimum(s_fail, 1.0)
    served = state.served | newly_served
    success = jnp.all(served | ~state.target_mask)
    s_last_delivery = jnp.max(jnp.where(newly_served, s_reach, 0.0))
    return newly_served, served, success, s_last_delivery


def _events_along_segment(state: EnvState, flight: _Flight, params: EnvParams) -> _Outcome:
    """Deliveries and failures located on the segment: the step ends at the last delivery on
    a success, at the first failure, or at the segment's end."""
    s_hit, s_out, s_fail = _failure_points(state, flight, params)
    newly_served, served, success, s_last_delivery = _deliveries(state, flight, s_fail, params)
    failed = ~success & (s_fail <= 1.0)
    s_end = jnp.where(success, s_last_delivery, jnp.where(failed, s_fail, 1.0))

    collision = failed & (s_hit == s_fail)
    out_of_bounds = failed & ~collision & (s_out == s_fail)
    depleted = failed & ~collision & ~out_of_bounds
    p_end = flight.p0 + s_end * (flight.p1 - flight.p0)
    energy_used = jnp.where(depleted, state.battery_wh, s_end * flight.energy_wh)
    battery = jnp.maximum(state.battery_wh - energy_used, 0.0)
    return _Outcome(newly_served, served, success, collision, out_of_bounds, depleted,
                    terminated=success | failed, recharged=jnp.array(False), s_end=s_end,
                    p_end=p_end, energy_used=energy_used, battery=battery,
                    extra_steps=jnp.int32(0))


def _recharge(state: EnvState, flight: _Flight, out: _Outcome, params: EnvParams) -> _Outcome:
    """A recharge is a landing: entering the station zone with a charge below
    ``recharge_below_frac`` ends the step there; the drone lands on the station, recharges
    for ``recharge_steps`` and waits at rest (speed 0, heading kept) for its next command, so
    the next step cannot carry it out of the area from a station near the edges. A drone
    already in the zone lands by stopping there: a step that ends at rest in the zone below
    that charge recharges too, without flying out and back in."""
    s_station = geometry.segment_circle_entry(flight.p0, flight.p1, state.station,
                                              params.reach_radius_m)
    entered_station = ~state.at_station & (s_station <= out.s_end)
    charge_on_arrival = state.battery_wh - jnp.minimum(s_station, 1.0) * flight.energy_wh
    low = params.recharge_below_frac * params.battery_wh
    arrived = entered_station & ~out.terminated & (charge_on_arrival < low)
    stopped_on_pad = (state.at_station & (flight.v1 <= 0.0)
                      & geometry.on_station(out.p_end, state.station, params.reach_radius_m))
    landed = ~entered_station & stopped_on_pad & ~out.terminated & (out.battery < low)
    recharged = arrived | landed
    return out._replace(
        recharged=recharged,
        energy_used=jnp.where(arrived, s_station * flight.energy_wh, out.energy_used),
        battery=jnp.where(recharged, params.battery_wh, out.battery),
        s_end=jnp.where(arrived, s_station, out.s_end),
        p_end=jnp.where(arrived, state.station, out.p_end),
        extra_steps=jnp.where(recharged, params.recharge_steps, 0),
    )


def _reward(state: EnvState, flight: _Flight, out: _Outcome, params: EnvParams):
    progress = (_distance_to_nearest_unserved(flight.p0, state)
                - _distance_to_nearest_unserved(out.p_end, state))
    return mission_reward(params.reward, deliveries=jnp.sum(out.newly_served),
                          success=out.success, crashed=out.collision | out.out_of_bounds,
                          depleted=out.depleted, energy_wh=out.energy_used, progress_m=progress)


def _next_state(state: EnvState, flight: _Flight, out: _Outcome, step_count, done,
                params: EnvParams) -> EnvState:
    # At rest after a failure or a landing; a success keeps the speed it ended with.
    speed = jnp.where(out.terminated, jnp.where(out.success, flight.v1, 0.0),
                      jnp.where(out.recharged, 0.0, flight.v1))
    elapsed = out.s_end * params.dt_s + out.extra_steps * params.dt_s
    new_state = state.replace(
        position=out.p_end,
        speed=speed,
        heading=flight.heading,
        battery_wh=out.battery,
        energy_wh=state.energy_wh + out.energy_used,
        time_s=state.time_s + elapsed,
        step=step_count,
        path_length_m=state.path_length_m + jnp.linalg.norm(out.p_end - flight.p0),
        served=out.served,
        at_station=geometry.on_station(out.p_end, state.station, params.reach_radius_m),
        recharge_count=state.recharge_count + out.recharged,
        done=done,
    )
    if params.wind.enabled:
        gust, key = wind.advance_gust(state.wind_key, state.wind_gust, params.wind, elapsed)
        new_state = new_state.replace(wind_gust=gust, wind_key=key)
    return new_state.replace(goal_index=jnp.where(
        out.served[state.goal_index], nearest_unserved(new_state, out.served), state.goal_index))


def _step_info(new_state: EnvState, flight: _Flight, out: _Outcome, frozen, params: EnvParams):
    """The step's events (none on a frozen mission) and the running totals of ``new_state``."""
    # Clearance along the whole swept segment, so a step cannot cut the safety zone unseen.
    clearance = swept_clearance(flight.p0, new_state.position, new_state, params)
    return {
        "delivered": jnp.sum(new_state.served & new_state.target_mask).astype(jnp.int32),
        "newly_delivered": jnp.where(frozen, 0, jnp.sum(out.newly_served)).astype(jnp.int32),
        "collision": ~frozen & (out.collision | out.out_of_bounds),
        "out_of_bounds": ~frozen & out.out_of_bounds,
        "depleted": ~frozen & out.depleted,
        "is_success": ~frozen & out.success,
        "recharged": ~frozen & out.recharged,
        "battery_wh": new_state.battery_wh,
        "energy_wh": new_state.energy_wh,
        "step_energy_wh": jnp.where(frozen, 0.0, out.energy_used),
        "power_w": jnp.where(frozen, 0.0, flight.power_w),
        # The speed flown on the step: the drone covers its segment at the mean of its old and
        # new speed, so this is the speed at the step's end, a collision's or depletion's
        # included (``state.speed`` is set to 0 on a failure and cannot tell it); 0 if frozen.
        "speed_mps": jnp.where(frozen, 0.0, flight.v_mean).astype(jnp.float32),
        "min_obstacle_distance_m": clearance,
        "in_safety_zone": clearance < params.safety_distance_m,
        "time_s": new_state.time_s,
        "position": new_state.position,
        "path_length_m": new_state.path_length_m,
    }


def step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
         ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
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
        ``(obs, state, reward, terminated, truncated, info)``. ``reward`` is the mission
        reward (:func:`eahrl.sim.mission_reward.mission_reward`); less its delivery term it is
        ``less_delivery(params.reward, reward, info["newly_delivered"])``. ``terminated`` on
        success, collision (obstacle or the area's edge) or depletion; ``truncated`` when the
        step limit is reached first; the step that ends a mission sets ``state.done``.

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
    flight = _flight_dynamics(state, action, params)
    out = _recharge(state, flight, _events_along_segment(state, flight, params), params)
    step_count = state.step + 1 + out.extra_steps
    truncated = ~out.terminated & (step_count >= params.max_steps)
    reward = _reward(state, flight, out, params)
    new_state = _next_state(state, flight, out, step_count, out.terminated | truncated, params)

    # A finished mission stays as it was.
    frozen = state.done
    new_state = jax.tree_util.tree_map(lambda old, new: jnp.where(frozen, old, new),
                                       state, new_state)
    reward = jnp.where(frozen, 0.0, reward)
    terminated = ~frozen & out.terminated
    truncated = ~frozen & truncated
    info = _step_info(new_state, flight, out, frozen, params)
    return (flat_observation(new_state, params), new_state, reward.astype(jnp.float32),
            terminated, truncated, info)
