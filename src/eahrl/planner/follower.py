"""The path-following controller: pure JAX, one action per step, jit- and vmap-safe.

The plan arrives as a padded waypoint polyline (:class:`FollowerState`) with a speed limit per
waypoint and "holds": waypoints that must really be reached (a target, which the simulator
serves within its reach radius; the station, which must refill the battery; a turning point
of the hop out of the station zone) before progress may pass them. Each step the controller

1. moves past holds that are done (target served, recharge counted, point reached);
2. projects the drone onto the next few segments to update its progress along the path
   (monotone, never beyond the current hold, and never far ahead of the drone, so a path that
   doubles back on itself cannot be skipped);
3. picks the new speed: the cruise speed of the segment, capped so that braking at the
   profile's rate still meets every upcoming waypoint's limit, and capped further while the
   heading is still turning toward the path (a step flown off-heading strays sideways);
4. aims at the point one step length ahead along the path (the "carrot"), so each step's
   straight segment is a chord of the path, which the speed profile keeps close to it; off
   the path it aims further ahead, to rejoin it at a moderate angle.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.planner.profile import CUT_TOLERANCE_M, PLAN_DECEL_MPS2
from eahrl.sim.geometry import on_station, wrap_angle
from eahrl.sim.types import MAX_TARGETS, EnvParams, EnvState

MAX_WAYPOINTS = 256
NO_HOLD = -1
STATION_HOLD = MAX_TARGETS  # hold code of a station visit; 0..MAX_TARGETS-1 are targets
POINT_HOLD = MAX_TARGETS + 1  # a turning point the drone must really reach (within POINT_REACH_M)
POINT_REACH_M = 1.5
WINDOW = 12  # segments searched for the drone's projection, waypoints checked for braking
HOLD_ADVANCES = 3  # holds that may complete in one step (several targets close together)
TIE_M = 0.25  # projections this close to the nearest count as equally near
ADVANCE_SLACK_M = 3.0  # progress may run ahead of the drone's last step by this much
LAG_M = 2.0  # ... unless the drone is this much closer to the path further on
REJOIN_GAIN = 1.5  # off the path by e, aim 1.5 e ahead: rejoin at ~34 degrees
TURN_ON_SPOT_RAD = float(jnp.deg2rad(60.0))  # carrot further off the heading than this (after
# this step's yaw): stop and turn in place rather than fly off sideways


@struct.dataclass
class FollowerState:
    """The plan in fixed-shape arrays, plus the controller's progress. Padding repeats the last
    waypoint; ``n_waypoints`` says how many are real."""

    waypoints: jax.Array  # [W, 2] m
    arc_m: jax.Array  # [W] path length from waypoint 0
    speed_limit: jax.Array  # [W] m/s when passing each waypoint
    cruise: jax.Array  # [W] m/s on the segment that ends at each waypoint
    hold: jax.Array  # [W] int32: NO_HOLD, a target index, STATION_HOLD or POINT_HOLD
    next_hold: jax.Array  # [W] int32: the first hold after each waypoint (last one if none)
    n_waypoints: jax.Array  # int32
    progress_m: jax.Array  # float32: how far along the path the drone is
    hold_index: jax.Array  # int32: the waypoint of the hold the drone is heading for
    recharges_seen: jax.Array  # int32: recharges already accounted for


def _hold_done(fs: FollowerState, state: EnvState, params: EnvParams):
    code = fs.hold[fs.hold_index]
    target_done = (code >= 0) & (code < MAX_TARGETS) & state.served[jnp.clip(code, 0,
                                                                            MAX_TARGETS - 1)]
    recharged = state.recharge_count > fs.recharges_seen
    # Arriving with a battery the station would not refill counts as done too, or the drone
    # would wait at the station forever.
    full_enough = state.battery_wh >= params.recharge_below_frac * params.battery_wh
    at_station = on_station(state.position, state.station, params.reach_radius_m)
    station_done = (code == STATION_HOLD) & (recharged | (full_enough & at_station))
    point_done = (code == POINT_HOLD) & (
        jnp.linalg.norm(state.position - fs.waypoints[fs.hold_index]) <= POINT_REACH_M)
    last = fs.hold_index >= fs.n_waypoints - 1
    return ((target_done | station_done | point_done) & ~last,
            (code == STATION_HOLD) & recharged)


def _advance_holds(fs: FollowerState, state: EnvState, params: EnvParams) -> FollowerState:
    def body(_, fs):
        done, used_recharge = _hold_done(fs, state, params)
        return fs.replace(
            hold_index=jnp.where(done, fs.next_hold[fs.hold_index], fs.hold_index),
            recharges_seen=fs.recharges_seen + (done & used_recharge),
        )

    return jax.lax.fori_loop(0, HOLD_ADVANCES, body, fs)


def _segment_at(fs: FollowerState, arc):
    """Index i of the segment (waypoint i-1 -> i) containing path position ``arc``."""
    i = jnp.searchsorted(fs.arc_m, arc, side="right")
    return jnp.clip(i, 1, jnp.maximum(fs.n_waypoints - 1, 1))


def _update_progress(fs: FollowerState, position, max_advance) -> tuple[FollowerState,
                                                                        jax.Array]:
    """Progress along the path, and the drone's distance from it (m).

    The drone is projected onto the next few segments (never past the hold). A path that
    doubles back lies on itself, so among projections about as close as the nearest, the one
    furthest along wins, as long as it is no more than ``max_advance`` ahead: progress cannot
    outrun the drone.
    """
    first = _segment_at(fs, fs.progress_m)
    seg = jnp.minimum(first + jnp.arange(WINDOW), fs.hold_index)
    seg = jnp.clip(seg, 1, fs.waypoints.shape[0] - 1)
    a, b = fs.waypoints[seg - 1], fs.waypoints[seg]
    d = b - a
    length2 = jnp.maximum(jnp.sum(d * d, axis=-1), 1e-12)
    t = jnp.clip(jnp.sum((position - a) * d, axis=-1) / length2, 0.0, 1.0)
    gap = jnp.linalg.norm(a + t[:, None] * d - position, axis=-1)
    arc = fs.arc_m[seg - 1] + t * jnp.sqrt(length2)
    # If every projection within reach is far worse than one beyond it, progress has fallen
    # behind (it must never get stuck there): then the limit gives way.
    reachable = arc <= fs.progress_m + max_advance
    lagging = jnp.min(jnp.where(reachable, gap, jnp.inf)) > jnp.min(gap) + LAG_M
    gap = jnp.where(reachable | lagging, gap, jnp.inf)
    nearest = jnp.min(gap)
    near = gap <= nearest + TIE_M
    best = jnp.argmax(jnp.where(near, arc, -jnp.inf))
    new = jnp.clip(jnp.maximum(arc[best], fs.progress_m), 0.0, fs.arc_m[fs.hold_index])
    return fs.replace(progress_m=new), nearest


def _point_at(fs: FollowerState, arc):
    i = _segment_at(fs, arc)
    a, b = fs.waypoints[i - 1], fs.waypoints[i]
    length = jnp.maximum(fs.arc_m[i] - fs.arc_m[i - 1], 1e-9)
    t = jnp.clip((arc - fs.arc_m[i - 1]) / length, 0.0, 1.0)
    return a + t * (b - a)


def _speed_command(fs: FollowerState, state: EnvState, params: EnvParams):
    """New speed: cruise, capped so braking still meets each upcoming waypoint's limit."""
    v = state.speed
    a = PLAN_DECEL_MPS2
    seg = _segment_at(fs, fs.progress_m)
    ahead = jnp.clip(seg + jnp.arange(WINDOW), 0, fs.n_waypoints - 1)
    to_go = fs.arc_m[ahead] - fs.progress_m
    u = fs.speed_limit[ahead]
    # After this step (length (v + v')/2) the drone must still brake from v' to u within what
    # is left: v'^2 <= u^2 + 2 a (to_go - (v + v')/2), solved for v'.
    disc = a * a / 4 + u * u + 2 * a * to_go - a * v
    allowed = -a / 2 + jnp.sqrt(jnp.maximum(disc, 0.0))
    allowed = jnp.where(to_go >= 0.0, allowed, jnp.inf)
    return jnp.minimum(jnp.min(allowed), fs.cruise[seg])


def act(key: jax.Array, fs: FollowerState, state: EnvState, params: EnvParams):
    """One step of path following: ``(action, new follower state)``."""
    del key  # deterministic
    fs = _advance_holds(fs, state, params)
    fs, off_path = _update_progress(fs, state.position,
                                    state.speed * params.dt_s + ADVANCE_SLACK_M)
    v = state.speed
    dv_max = params.max_accel_mps2 * params.dt_s
    dpsi_max = params.max_yaw_rate_rps * params.dt_s
    v_new = _speed_command(fs, state, params)

    # Aim one step ahead along the path (never past the hold); off the path, aim further
    # ahead than the offset, or a slow drone would circle the path instead of rejoining it.
    step_len = jnp.maximum(0.5 * (v + jnp.clip(v_new, v - dv_max, v + dv_max)), 0.5)
    lookahead = jnp.maximum(step_len, REJOIN_GAIN * off_path)
    carrot_arc = jnp.minimum(fs.progress_m + lookahead, fs.arc_m[fs.hold_index])
    carrot = _point_at(fs, carrot_arc)
    # At a hold the simulator has not yet counted (a rounded corner passes off-centre), head
    # for the target or station itself.
    code = fs.hold[fs.hold_index]
    goal = jnp.where(code == STATION_HOLD, state.station,
                     jnp.where(code == POINT_HOLD, fs.waypoints[fs.hold_index],
                               state.targets[jnp.clip(code, 0, MAX_TARGETS - 1)]))
    stuck = (fs.progress_m >= fs.arc_m[fs.hold_index] - 1e-3) & (code != NO_HOLD)
    carrot = jnp.where(stuck, goal, carrot)
    offset = carrot - state.position
    close = jnp.linalg.norm(offset) < 1e-3
    wanted = jnp.where(close, state.heading, jnp.arctan2(offset[1], offset[0]))
    error = wrap_angle(wanted - state.heading)
    dpsi = jnp.clip(error, -dpsi_max, dpsi_max)

    # Heading the simulator cannot reach this step: a step flown that far off the path's
    # direction strays sideways by step * sin(residual); keep that within the tolerance, and
    # turn on the spot when the carrot is well behind the heading.
    residual = jnp.abs(error) - jnp.abs(dpsi)
    strays = residual > 1e-3
    max_step = jnp.where(residual < TURN_ON_SPOT_RAD,
                         CUT_TOLERANCE_M / jnp.maximum(jnp.sin(residual), 1e-3), 0.0)
    v_new = jnp.where(strays, jnp.minimum(v_new, 2 * max_step - v), v_new)
    v_new = jnp.clip(v_new, jnp.maximum(v - dv_max, 0.0), jnp.minimum(v + dv_max,
                                                                       params.max_speed_mps))
    action = jnp.stack([(v_new - v) / dv_max, dpsi / dpsi_max])
    return jnp.clip(action, -1.0, 1.0), fs
