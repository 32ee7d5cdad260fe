"""Shortest obstacle-free paths: a tangent visibility graph over inflated discs.

Obstacles are discs of one radius; inflated by a clearance they stay discs, and the shortest
path between two points around discs is made of straight segments tangent to the discs and
arcs along them. So the graph's nodes are the key points (drone, targets, station) and the
tangent points of every point-disc and disc-disc tangent (four per pair of discs: two outer,
two crossing); its edges are the tangent segments that no other disc blocks, plus arcs joining
neighbouring tangent points on each disc. Dijkstra on that graph gives exact shortest paths
(up to float tolerance), with far fewer segment tests than a polygonal approximation needs.

For flying, each arc is replaced by a polyline on the disc's circumscribed polygon (every
piece tangent to the disc), so straight flight between waypoints never enters the inflated
disc. All work here is NumPy on the host.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

ARC_STEP_RAD = np.deg2rad(20.0)  # widest arc piece between two waypoints on a disc
CLEAR_TOL_M = 1e-3  # float32 rounding allowance when a segment grazes another disc
ZERO_EDGE = 1e-9  # scipy's graphs drop zero weights; coincident points still need an edge
ARC_SAMPLES = 8  # points per arc checked against other discs when discs overlap


@dataclass
class VisibilityGraph:
    """Shortest paths between the key points of one mission."""

    centres: np.ndarray  # [O, 2] obstacle centres
    radius: float  # inflated radius
    key_points: np.ndarray  # [K, 2]
    node_xy: np.ndarray  # [N, 2]; the first K nodes are the key points
    node_disc: np.ndarray  # [N] disc index of a tangent node, -1 for key points
    node_angle: np.ndarray  # [N] angle of a tangent node on its disc
    ccw_next: np.ndarray  # [N] the node an arc joins counter-clockwise on the disc, or -1
    distances: np.ndarray  # [K, K] shortest path lengths (inf: unreachable)
    predecessors: np.ndarray  # [K, N] Dijkstra predecessors from each key point

    def node_path(self, i: int, j: int) -> list[int]:
        """Node ids of the shortest path from key point i to key point j (both included)."""
        if not np.isfinite(self.distances[i, j]):
            raise ValueError(f"key point {j} is unreachable from key point {i}")
        path = [j]
        while path[-1] != i:
            path.append(int(self.predecessors[i, path[-1]]))
        return path[::-1]

    def waypoints(self, i: int, j: int) -> np.ndarray:
        """The flyable polyline from key point i to key point j: [P, 2], ends included."""
        nodes = self.node_path(i, j)
        points = [self.node_xy[nodes[0]]]
        k = 1
        while k < len(nodes):
            a, b = nodes[k - 1], nodes[k]
            span = self.arc_span(a, b)
            if span is not None:
                # Consecutive arcs along one disc are one arc: discretising them piece by
                # piece would leave needlessly short segments.
                while k + 1 < len(nodes):
                    more = self.arc_span(nodes[k], nodes[k + 1])
                    if more is None or more * span < 0:
                        break
                    span += more
                    k += 1
                points.extend(self._arc_polyline(a, span))
            elif k + 1 >= len(nodes) or self.arc_span(b, nodes[k + 1]) is None:
                # A key point, or a tangent point the path does not wrap around (only when
                # segments are collinear through it): keep it as a waypoint.
                points.append(self.node_xy[b])
            k += 1
        return _drop_repeats(np.asarray(points))

    def arc_span(self, a: int, b: int) -> float | None:
        """Signed angle swept from node a to node b along their disc, None if no arc joins
        them (tangent segments never join two points of one disc, so this tells arcs apart)."""
        disc = self.node_disc[a]
        if disc < 0 or self.node_disc[b] != disc:
            return None
        ccw = np.mod(self.node_angle[b] - self.node_angle[a], 2 * np.pi)
        if self.ccw_next[a] == b:
            return float(ccw)
        if self.ccw_next[b] == a:
            return float(ccw - 2 * np.pi)
        return None

    def _arc_polyline(self, start_node: int, span: float) -> list[np.ndarray]:
        """Vertices of the circumscribed polyline of an arc (tangent points themselves dropped:
        they lie on the straight pieces that meet the first and last vertex)."""
        if abs(span) < 1e-12:
            return []
        pieces = int(np.ceil(abs(span) / ARC_STEP_RAD))
        half = span / (2 * pieces)
        outer = self.radius / np.cos(half)
        angles = self.node_angle[start_node] + half * (2 * np.arange(pieces) + 1)
        centre = self.centres[self.node_disc[start_node]]
        return list(centre + outer * np.stack([np.cos(angles), np.sin(angles)], axis=-1))


def _drop_repeats(points: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    keep = np.ones(len(points), bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=-1) > tol
    return points[keep]


def segments_clear(a: np.ndarray, b: np.ndarray, centres: np.ndarray, radius: float,
                   own_a: np.ndarray | None = None, own_b: np.ndarray | None = None
                   ) -> np.ndarray:
    """[S] bool: the segment a->b keeps at least ``radius`` from every centre, except the
    discs ``own_a``/``own_b`` (index per segment, -1 for none) it is tangent to.

    a, b: [S, 2]; centres: [O, 2]. This is the planner's hot loop (thousands of tangent
    segments against every disc), so it works in float32 on component-wise [S, O] arrays;
    the discs a segment touches by construction are excluded instead of relying on a float
    tolerance at the tangent point.
    """
    if len(centres) == 0:
        return np.ones(len(a), bool)
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    c32 = centres.astype(np.float32)
    dx, dy = (b32[:, 0] - a32[:, 0])[:, None], (b32[:, 1] - a32[:, 1])[:, None]
    fx = c32[None, :, 0] - a32[:, 0, None]
    fy = c32[None, :, 1] - a32[:, 1, None]
    length2 = np.maximum(dx * dx + dy * dy, np.float32(1e-12))
    t = np.clip((fx * dx + fy * dy) / length2, 0.0, 1.0)
    ex, ey = fx - t * dx, fy - t * dy
    blocked = ex * ex + ey * ey < np.float32((radius - CLEAR_TOL_M) ** 2)
    rows = np.arange(len(a))
    for own in (own_a, own_b):
        if own is not None:
            has = own >= 0
            blocked[rows[has], own[has]] = False
    return ~np.any(blocked, axis=-1)


def _unit(angle: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def _tangent_segments(centres: np.ndarray, radius: float, points: np.ndarray):
    """Every candidate tangent segment.

    Returns (a, b, a_id, b_id) where ids are key-point indices (>= 0) or ``-(1 + slot)`` for a
    tangent point; slots index (disc, angle) rows returned alongside.
    """
    n_obs, n_pts = len(centres), len(points)
    seg_a, seg_b, disc_a, disc_b, ang_a, ang_b, key_a, key_b = ([] for _ in range(8))

    # Key point to key point.
    ii, jj = np.triu_indices(n_pts, k=1)
    seg_a.append(points[ii]), seg_b.append(points[jj])
    disc_a.append(np.full(len(ii), -1)), disc_b.append(np.full(len(ii), -1))
    ang_a.append(np.zeros(len(ii))), ang_b.append(np.zeros(len(ii)))
    key_a.append(ii), key_b.append(jj)

    if n_obs:
        # Key point to disc: two tangents per pair, if the point is outside the disc.
        p_idx, o_idx = np.meshgrid(np.arange(n_pts), np.arange(n_obs), indexing="ij")
        p_idx, o_idx = p_idx.ravel(), o_idx.ravel()
        rel = points[p_idx] - centres[o_idx]
        dist = np.linalg.norm(rel, axis=-1)
        outside = dist > radius
        p_idx, o_idx, rel, dist = p_idx[outside], o_idx[outside], rel[outside], dist[outside]
        base = np.arctan2(rel[:, 1], rel[:, 0])
        opening = np.arccos(radius / dist)
        for sign in (1.0, -1.0):
            angle = base + sign * opening
            seg_a.append(points[p_idx]), seg_b.append(centres[o_idx] + radius * _unit(angle))
            disc_a.append(np.full(len(p_idx), -1)), disc_b.append(o_idx)
            ang_a.append(np.zeros(len(p_idx))), ang_b.append(angle)
            key_a.append(p_idx), key_b.append(np.full(len(p_idx), -1))

        # Disc to disc (equal radii): outer tangents always, crossing ones if apart.
        i, j = np.triu_indices(n_obs, k=1)
        rel = centres[j] - centres[i]
        dist = np.linalg.norm(rel, axis=-1)
        phi = np.arctan2(rel[:, 1], rel[:, 0])
        distinct = dist > 1e-9
        for sign in (1.0, -1.0):
            angle = phi[distinct] + sign * np.pi / 2
            ii, jj = i[distinct], j[distinct]
            seg_a.append(centres[ii] + radius * _unit(angle))
            seg_b.append(centres[jj] + radius * _unit(angle))
            disc_a.append(ii), disc_b.append(jj), ang_a.append(angle), ang_b.append(angle)
            key_a.append(np.full(len(ii), -1)), key_b.append(np.full(len(ii), -1))
        apart = dist > 2 * radius
        beta = np.arccos(2 * radius / dist[apart])
        for sign in (1.0, -1.0):
            angle = phi[apart] + sign * beta
            ii, jj = i[apart], j[apart]
            seg_a.append(centres[ii] + radius * _unit(angle))
            seg_b.append(centres[jj] - radius * _unit(angle))
            disc_a.append(ii), disc_b.append(jj)
            ang_a.append(angle), ang_b.append(angle + np.pi)
            key_a.append(np.full(len(ii), -1)), key_b.append(np.full(len(ii), -1))

    cat = np.concatenate
    return (cat(seg_a), cat(seg_b), cat(disc_a), cat(disc_b), cat(ang_a), cat(ang_b),
            cat(key_a), cat(key_b))


def _inside_box(points: np.ndarray, area: float) -> np.ndarray:
    return np.all((points >= 0.0) & (points <= area), axis=-1)


def build_graph(centres: np.ndarray, radius: float, key_points: np.ndarray,
                area: float) -> VisibilityGraph:
    """The visibility graph of one mission and all shortest paths from its key points.

    centres: [O, 2] (only real obstacles); radius: the inflated radius; key_points: [K, 2];
    area: side of the square flight area (segments must stay inside it).
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 2)
    key_points = np.asarray(key_points, np.float64).reshape(-1, 2)
    n_keys = len(key_points)
    a, b, disc_a, disc_b, ang_a, ang_b, key_a, key_b = _tangent_segments(
        centres, radius, key_points)
    ok = (segments_clear(a, b, centres, radius, disc_a, disc_b) & _inside_box(a, area)
          & _inside_box(b, area))
    a, b, disc_a, disc_b = a[ok], b[ok], disc_a[ok], disc_b[ok]
    ang_a, ang_b, key_a, key_b = ang_a[ok], ang_b[ok], key_a[ok], key_b[ok]

    # Node ids: key points first, then one node per tangent end of a surviving segment.
    tangent_a, tangent_b = disc_a >= 0, disc_b >= 0
    n_ta, n_tb = int(tangent_a.sum()), int(tangent_b.sum())
    id_a = np.where(tangent_a, 0, key_a)
    id_b = np.where(tangent_b, 0, key_b)
    id_a[tangent_a] = n_keys + np.arange(n_ta)
    id_b[tangent_b] = n_keys + n_ta + np.arange(n_tb)
    node_xy = np.concatenate([key_points, a[tangent_a], b[tangent_b]])
    node_disc = np.concatenate([np.full(n_keys, -1), disc_a[tangent_a], disc_b[tangent_b]])
    node_angle = np.concatenate([np.zeros(n_keys), ang_a[tangent_a], ang_b[tangent_b]])
    node_angle = np.mod(node_angle, 2 * np.pi)

    rows = [id_a]
    cols = [id_b]
    weights = [np.linalg.norm(b - a, axis=-1)]
    arc_rows, arc_cols, arc_spans = _arcs(centres, radius, node_disc, node_angle, area)
    rows.append(arc_rows), cols.append(arc_cols), weights.append(radius * np.abs(arc_spans))
    n_nodes = len(node_xy)
    graph = coo_matrix(
        (np.maximum(np.concatenate(weights), ZERO_EDGE), (np.concatenate(rows),
                                                          np.concatenate(cols))),
        shape=(n_nodes, n_nodes)).tocsr()
    dist, pred = dijkstra(graph, directed=False, indices=np.arange(n_keys),
                          return_predecessors=True)
    ccw_next = np.full(n_nodes, -1)
    ccw_next[arc_rows] = arc_cols
    return VisibilityGraph(centres, float(radius), key_points, node_xy, node_disc, node_angle,
                           ccw_next, dist[:, :n_keys], pred)


def _arcs(centres, radius, node_disc, node_angle, area):
    """Arcs between angularly neighbouring tangent nodes on each disc.

    Returns (from, to, signed span) with spans counter-clockwise from ``from`` to ``to``.
    Where discs overlap or cross the area's edge, arcs that pass through another disc or
    outside the area are dropped.
    """
    tangent = np.flatnonzero(node_disc >= 0)
    if len(tangent) == 0:
        empty = np.zeros(0, int)
        return empty, empty, np.zeros(0)
    order = tangent[np.lexsort((node_angle[tangent], node_disc[tangent]))]
    disc = node_disc[order]
    # Each node's counter-clockwise neighbour on the same disc (cyclic within the disc).
    first = np.r_[True, disc[1:] != disc[:-1]]
    group_start = np.maximum.accumulate(np.where(first, np.arange(len(order)), 0))
    last = np.r_[disc[1:] != disc[:-1], True]
    nxt = np.where(last, group_start, np.arange(len(order)) + 1)
    count = np.bincount(disc, minlength=len(centres))[disc]
    src, dst = order, order[nxt]
    span = np.mod(node_angle[dst] - node_angle[src], 2 * np.pi)
    # Two nodes on a disc: the cyclic pairing lists the same pair twice (both ways round);
    # keep only the shorter way. One node: no arc.
    keep = (count >= 3) | ((count == 2) & (span <= np.pi))
    src, dst, span = src[keep], dst[keep], span[keep]

    overlapping = _needs_arc_check(centres, radius, area)
    if overlapping.any():
        check = overlapping[node_disc[src]]
        if check.any():
            t = (np.arange(ARC_SAMPLES) + 0.5) / ARC_SAMPLES
            angles = node_angle[src[check], None] + span[check, None] * t[None, :]
            pts = centres[node_disc[src[check]], None, :] + radius * _unit(angles)
            gap = np.linalg.norm(pts[:, :, None, :] - centres[None, None, :, :], axis=-1)
            own = node_disc[src[check]]
            gap[np.arange(len(own)), :, own] = np.inf
            blocked = np.any(gap < radius - CLEAR_TOL_M, axis=(1, 2)) | ~np.all(
                _inside_box(pts, area), axis=-1)
            keep = np.ones(len(src), bool)
            keep[np.flatnonzero(check)[blocked]] = False
            src, dst, span = src[keep], dst[keep], span[keep]
    return src, dst, span


def _needs_arc_check(centres, radius, area):
    """[O] bool: discs whose arcs might pass through another disc or leave the area."""
    if len(centres) == 0:
        return np.zeros(0, bool)
    gap = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    np.fill_diagonal(gap, np.inf)
    near_edge = np.any((centres < radius) | (centres > area - radius), axis=-1)
    return np.any(gap < 2 * radius, axis=-1) | near_edge
