"""Options: when a high-level decision ends, and the transition it leaves for the HLC.

An option starts when the HLC picks a goal (a target or the station) and a battery budget; it
ends on the first of: the goal reached, a collision (or leaving the area), the battery empty,
the budget spent, T_c steps elapsed (paper 5.3: T_c = 20), or the mission ending otherwise
(all served, step limit). The HLC's transition spans the option and carries its discounted
summed reward (paper eq. 8): R = sum_i gamma^i r_i, bootstrapped with gamma^k at the state the
option ended in.

Driven by the option loop in :mod:`eahrl.agents.eahrl.trainer`.
"""

from __future__ import annotations

import enum

import jax.numpy as jnp
from flax import struct

from eahrl.agents.eahrl.governor import govern
from eahrl.agents.eahrl.stall_guard import guard
from eahrl.sim.geometry import bearing_to, on_station
from eahrl.sim.types import MAX_TARGETS, EnvParams, EnvState

STATION_GOAL = MAX_TARGETS  # OptionState.goal_index of the station


class OptionEnd(enum.IntEnum):
    """Why an option ended (0: it has not)."""

    RUNNING = 0
    GOAL_REACHED = 1
    COLLISION = 2
    DEPLETED = 3
    BUDGET_SPENT = 4
    TIME_OUT = 5
    MISSION_OVER = 6


@struct.dataclass
class OptionState:
    goal_xy: jnp.ndarray  # [2] m
    goal_index: jnp.ndarray  # candidate index chosen by the HLC (MAX_TARGETS: the station)
    budget_wh: jnp.ndarray
    start_energy_wh: jnp.ndarray  # state.energy_wh when the option began
    steps: jnp.ndarray


def option_end(option: OptionState, *, reached_goal, collision, depleted, energy_wh,
               mission_done, horizon: int):
    """The cause that ends the option after a step, by priority (RUNNING if none)."""
    spent = energy_wh - option.start_energy_wh
    causes = [
        (reached_goal, OptionEnd.GOAL_REACHED),
        (collision, OptionEnd.COLLISION),
        (depleted, OptionEnd.DEPLETED),
        (spent >= option.budget_wh, OptionEnd.BUDGET_SPENT),
        (option.steps + 1 >= horizon, OptionEnd.TIME_OUT),
        (mission_done, OptionEnd.MISSION_OVER),
    ]
    end = jnp.int32(OptionEnd.RUNNING)
    for condition, cause in reversed(causes):  # the first listed wins
        end = jnp.where(condition, jnp.int32(cause), end)
    return end


def option_return(rewards, valid, gamma: float):
    """Discounted sum of an option's per-step rewards and the bootstrap discount gamma^k.

    ``rewards`` and ``valid`` are [T_c] (steps after the option's end are masked out).
    """
    k = jnp.sum(valid)
    powers = gamma ** jnp.arange(rewards.shape[0])
    summed = jnp.sum(jnp.where(valid, rewards * powers, 0.0))
    return summed, gamma**k


APPROACH_RADIUS_M = 30.0
"""Within this distance of the station the pad approach flies straight at it. The generator
keeps the start's grid cell and its eight neighbours free of obstacles (sim/mission.py), and a
cell is at least 35 m wide in any scenario the family draws (5 m obstacles), so the disc is
free of obstacles around any station."""
APPROACH_SPEED_MPS = 3.0  # slow enough to turn onto the pad in a step or two
APPROACH_TURN_FIRST_RAD = 0.5  # further off the bearing, turn before moving


def pad_approach(state: EnvState, params: EnvParams):
    """The command that flies straight onto the station: turn to its bearing, then close in
    at :data:`APPROACH_SPEED_MPS` at most, slowing to arrive rather than overshoot."""
    distance = jnp.linalg.norm(state.station - state.position)
    bearing = bearing_to(state.position, state.heading, state.station)
    turn = jnp.clip(bearing / (params.max_yaw_rate_rps * params.dt_s), -1.0, 1.0)
    wanted = jnp.where(jnp.abs(bearing) > APPROACH_TURN_FIRST_RAD, 0.0,
                       jnp.minimum(APPROACH_SPEED_MPS, distance / params.dt_s))
    accel = jnp.clip((wanted - state.speed) / (params.max_accel_mps2 * params.dt_s), -1.0, 1.0)
    return jnp.stack([accel, turn])


def flown_action(action, state: EnvState, params: EnvParams, option: OptionState,
                 governor: bool, turn_cap: bool = False, stall_guard: bool = False,
                 approach: bool = False):
    """What the drone is commanded on this step of ``option``: the LLC's ``action``, through
    the lidar speed governor when the config has it, and a landing (full brake, no turn)
    when the option goes to the station and the drone is already in its zone below the charge
    a recharge tops up: the simulator recharges a drone that stops on the pad, and an LLC left
    to hover there drains the battery. With ``turn_cap`` the governor also keeps
    the speed at which the drone can still turn onto the option's goal. Replay keeps the
    LLC's own ``action``. With ``stall_guard``, a command that would keep the drone at rest
    is replaced by :mod:`~eahrl.agents.eahrl.stall_guard`'s, which moves it again. With
    ``approach``, an option to the station below the recharge charge flies straight onto the
    pad once within :data:`APPROACH_RADIUS_M` (:func:`pad_approach`), where a low level can
    otherwise circle the pad a few metres out until the battery is empty."""
    goal = option.goal_xy if turn_cap else None
    flown = govern(state, action, params, goal) if governor else action
    if stall_guard:
        flown = guard(flown, state, params, option.goal_xy)
    on_pad = on_station(state.position, state.station, params.reach_radius_m)
    low = state.battery_wh < params.recharge_below_frac * params.battery_wh
    home = (option.goal_index == STATION_GOAL) & low
    land = home & on_pad
    if approach:
        near = home & ~on_pad & (jnp.linalg.norm(state.station - state.position)
                                 < APPROACH_RADIUS_M)
        flown = jnp.where(near, pad_approach(state, params).astype(flown.dtype), flown)
    return jnp.where(land, jnp.array([-1.0, 0.0], flown.dtype), flown)
