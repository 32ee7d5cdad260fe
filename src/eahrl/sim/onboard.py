"""What a drone's onboard computer knows of its mission, as one float32 vector.

A trained agent decides from more than the flat view the Gymnasium env observes: its high
level prices each candidate leg with B_est around the obstacles, so it needs the mission's map,
and its low level's lidar is computed from that map. :func:`onboard_vector` packs everything
an agent reads into one vector of :data:`ONBOARD_SIZE` entries (the layout is
:data:`ONBOARD_LAYOUT`, in raw units: metres, m/s, radians, Wh, kg, 0/1 flags), and
:func:`state_from_onboard` unpacks it into the :class:`~eahrl.sim.types.EnvState` every
policy takes. The round trip keeps every field an agent reads exactly (they are float32 in the
state as here), so an agent acting on the vector acts as on the simulator's own state
(``tests/test_agent_api.py``).

What it holds: the drone's pose and speed, its battery charge and the energy it has spent, the
recharges so far, the survivors (positions, payloads, which are real, which are served, which
one the flat view points at), the station, the obstacle map, and the steady wind a forecast
gives. What it leaves out, because no agent reads it and no drone knows it: the gust of the
moment and its random stream, the clock, the path flown, the end flag. Those come back as
zeros (``done`` false, ``layout_ok`` true).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eahrl.sim.types import MAX_OBSTACLES, MAX_TARGETS, EnvState

ONBOARD_LAYOUT: tuple[tuple[str, tuple[int, ...], str], ...] = (
    ("position", (2,), "m, east and north of the area's corner"),
    ("speed", (), "m/s along the heading"),
    ("heading", (), "rad, 0 = east, counter-clockwise"),
    ("battery_wh", (), "Wh of charge left"),
    ("energy_wh", (), "Wh spent since take-off (recharges do not reset it)"),
    ("recharge_count", (), "recharges so far"),
    ("served", (MAX_TARGETS,), "1 where the survivor has been served"),
    ("goal_index", (), "the survivor the flat view points at (the nearest unserved one)"),
    ("targets", (MAX_TARGETS, 2), "m, survivor positions (slots past the mission's are 0)"),
    ("target_mask", (MAX_TARGETS,), "1 where the slot holds a survivor"),
    ("payloads_kg", (MAX_TARGETS,), "kg of aid for each survivor"),
    ("obstacles", (MAX_OBSTACLES, 2), "m, obstacle centres"),
    ("obstacle_mask", (MAX_OBSTACLES,), "1 where the slot holds an obstacle"),
    ("station", (2,), "m, the recharge station"),
    ("wind_steady", (2,), "m/s, the steady wind's velocity (where it blows toward)"),
)
"""(field, shape, meaning) in the order the vector holds them."""

_SIZES = tuple(int(np.prod(shape)) for _, shape, _ in ONBOARD_LAYOUT)
ONBOARD_SIZE = sum(_SIZES)
_INTEGER_FIELDS = ("recharge_count", "goal_index")
_FLAG_FIELDS = ("served", "target_mask", "obstacle_mask")


def onboard_vector(state: EnvState) -> jax.Array:
    """[ONBOARD_SIZE] float32: what the onboard computer knows of ``state``."""
    parts = [jnp.asarray(getattr(state, name), jnp.float32).reshape(-1)
             for name, _, _ in ONBOARD_LAYOUT]
    return jnp.concatenate(parts)


def onboard_fields(vector) -> dict[str, jax.Array]:
    """The fields of an onboard vector by name, each in its shape (float32)."""
    vector = jnp.asarray(vector, jnp.float32)
    if vector.shape != (ONBOARD_SIZE,):
        raise ValueError(f"onboard observation: expected shape ({ONBOARD_SIZE},), got "
                         f"{tuple(vector.shape)}")
    fields, start = {}, 0
    for (name, shape, _), size in zip(ONBOARD_LAYOUT, _SIZES, strict=True):
        fields[name] = vector[start:start + size].reshape(shape)
        start += size
    return fields


def state_from_onboard(vector) -> EnvState:
    """The :class:`EnvState` an agent acts on, from an onboard vector (see the module
    docstring for the fields it cannot know, which come back as zeros)."""
    f = onboard_fields(vector)
    zero = jnp.float32(0.0)
    as_int = {name: f[name].astype(jnp.int32) for name in _INTEGER_FIELDS}
    flags = {name: f[name] > 0.5 for name in _FLAG_FIELDS}
    return EnvState(
        position=f["position"], speed=f["speed"], heading=f["heading"],
        battery_wh=f["battery_wh"], energy_wh=f["energy_wh"], time_s=zero,
        step=jnp.int32(0), path_length_m=zero, served=flags["served"],
        goal_index=as_int["goal_index"], at_station=jnp.array(False),
        recharge_count=as_int["recharge_count"], done=jnp.array(False),
        targets=f["targets"], target_mask=flags["target_mask"],
        payloads_kg=f["payloads_kg"], obstacles=f["obstacles"],
        obstacle_mask=flags["obstacle_mask"], station=f["station"],
        layout_ok=jnp.array(True), wind_steady=f["wind_steady"],
        wind_gust=jnp.zeros(2, jnp.float32), wind_key=jnp.zeros(2, jnp.uint32))
