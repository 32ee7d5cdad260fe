"""Closed-form plane geometry the simulator needs: rays and segments against circles and the box.

Every function works on single points and broadcasts over leading axes, so the callers vmap
nothing by hand. Distances are in metres; a "segment parameter" s in [0, 1] locates a point
p0 + s (p1 - p0) on a step's swept segment; ``jnp.inf`` means "never".
"""

from __future__ import annotations

import jax.numpy as jnp

INF = jnp.inf


def wrap_angle(angle):
    """Map an angle to [-pi, pi)."""
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def bearing_to(position, heading, point):
    """The turn (rad, in (-pi, pi], counter-clockwise positive) from ``heading`` onto the
    direction from ``position`` to ``point``."""
    offset = point - position
    bearing = jnp.arctan2(offset[1], offset[0]) - heading
    return jnp.arctan2(jnp.sin(bearing), jnp.cos(bearing))


def ray_circle_distance(origin, direction, centre, radius):
    """Distance along a unit ray to the first point of a disc (0 if inside, inf if missed).

    origin, direction: [..., 2]; centre: [..., 2]; radius: [...] or scalar.
    """
    f = origin - centre
    b = jnp.sum(f * direction, axis=-1)
    c = jnp.sum(f * f, axis=-1) - radius**2
    disc = b * b - c
    t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (t >= 0.0)
    return jnp.where(c <= 0.0, 0.0, jnp.where(hit, t, INF))


def ray_box_distance(origin, direction, size):
    """Distance along a ray from inside the square [0, size]^2 to its boundary."""
    # a near-zero component keeps its sign: +1e-12 for a tiny negative one sent the ray to the
    # wrong wall, behind it (distance clipped to 0), e.g. heading -1e-24 (found by hypothesis)
    # (a zero's sign does not matter: its exit is inf below; a comparison rather than copysign
    # keeps the function exportable to ONNX, which has no bit casts)
    safe = jnp.where(jnp.abs(direction) < 1e-12, jnp.where(direction < 0, -1e-12, 1e-12),
                     direction)
    to_low = (0.0 - origin) / safe
    to_high = (size - origin) / safe
    exit_t = jnp.where(direction > 0, to_high, jnp.where(direction < 0, to_low, INF))
    return jnp.maximum(jnp.min(exit_t, axis=-1), 0.0)


def segment_circle_entry(p0, p1, centre, radius):
    """Smallest s in [0, 1] where the segment p0->p1 is within `radius` of `centre`, else inf.

    Returns 0 when p0 is already inside. Exact for any step length, which is what makes the
    collision and delivery checks hold at 20 m/s.
    """
    d = p1 - p0
    f = p0 - centre
    a = jnp.sum(d * d, axis=-1)
    b = jnp.sum(f * d, axis=-1)
    c = jnp.sum(f * f, axis=-1) - radius**2
    disc = b * b - a * c
    safe_a = jnp.where(a > 0.0, a, 1.0)
    s = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / safe_a
    hit = (a > 0.0) & (disc >= 0.0) & (s >= 0.0) & (s <= 1.0)
    return jnp.where(c <= 0.0, 0.0, jnp.where(hit, s, INF))


def segment_box_exit(p0, p1, size):
    """Smallest s in [0, 1] where the segment from p0 (inside) leaves [0, size]^2, else inf."""
    d = p1 - p0
    safe = jnp.where(jnp.abs(d) < 1e-12, 1e-12, d)
    s_low = jnp.where(p1 < 0.0, (0.0 - p0) / safe, INF)
    s_high = jnp.where(p1 > size, (size - p0) / safe, INF)
    return jnp.min(jnp.minimum(s_low, s_high), axis=-1)


def point_segment_distance(point, p0, p1):
    """Euclidean distance from a point to the segment p0->p1."""
    d = p1 - p0
    a = jnp.sum(d * d, axis=-1)
    s = jnp.sum((point - p0) * d, axis=-1) / jnp.where(a > 0.0, a, 1.0)
    s = jnp.clip(s, 0.0, 1.0)
    closest = p0 + s[..., None] * d
    return jnp.linalg.norm(point - closest, axis=-1)


def disc_detour_length(start, end, centres, mask, radius):
    """Length (m) of flying from ``start`` to ``end`` around discs, each disc on its own.

    For every disc the straight segment enters, the shortest way around that one disc is the
    two tangents from the end points plus the arc between the tangent points; the extra over
    the chord is summed over the discs. Exact for one disc in the way, an estimate for
    several (overlapping detours are counted twice, a detour that meets another disc is not),
    and within a few per cent of the visibility graph on the shipped scenarios
    (``benchmarks/path_estimate.py``). It costs O(discs) per leg, so it runs inside jit.

    start, end: [..., 2]; centres: [O, 2]; mask: [O] bool; radius: scalar (inflated radius).
    """
    start, end = start[..., None, :], end[..., None, :]
    chord = jnp.linalg.norm(end - start, axis=-1)[..., 0]
    blocked = point_segment_distance(centres, start, end) < radius  # [..., O]
    a, b = start - centres, end - centres
    da, db = jnp.linalg.norm(a, axis=-1), jnp.linalg.norm(b, axis=-1)
    # An end point inside the disc (a drone in a safety zone) walks the disc's edge from there.
    r = jnp.minimum(radius, jnp.minimum(da, db) - 1e-3)
    r = jnp.maximum(r, 0.0)
    cos_ab = jnp.sum(a * b, axis=-1) / jnp.maximum(da * db, 1e-9)
    angle = jnp.arccos(jnp.clip(cos_ab, -1.0, 1.0))
    arc = angle - jnp.arccos(jnp.clip(r / jnp.maximum(da, 1e-9), -1.0, 1.0)) \
        - jnp.arccos(jnp.clip(r / jnp.maximum(db, 1e-9), -1.0, 1.0))
    around = (jnp.sqrt(jnp.maximum(da**2 - r**2, 0.0)) + jnp.sqrt(jnp.maximum(db**2 - r**2, 0.0))
              + r * jnp.maximum(arc, 0.0))
    extra = jnp.where(blocked & mask, jnp.maximum(around - chord[..., None], 0.0), 0.0)
    return chord + jnp.sum(extra, axis=-1)


def on_station(position, station, reach_radius_m, xp=jnp):
    """Whether ``position`` is on the station pad: within the reach radius of ``station``.

    ``xp`` is the array module: ``numpy`` keeps a host-side caller (the planner) in float64.
    """
    return xp.linalg.norm(position - station) <= reach_radius_m


def passes_within(point, p0, p1, radius_m, tolerance_m):
    """Whether the segment p0->p1 passes within ``radius_m + tolerance_m`` of ``point``."""
    return point_segment_distance(point, p0, p1) <= radius_m + tolerance_m
