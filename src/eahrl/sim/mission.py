"""Random mission layouts, generated inside jit at a cost that does not grow with the
number of obstacles squared.

Placement is stratified (a jittered grid): the area, less an edge inset, is cut into square
cells; each obstacle and each target takes a distinct random cell and a random spot inside
it, kept far enough from the cell's border that

- obstacle surfaces are at least ``obstacle_gap_m`` apart, and as far from the area's edge,
  so the free space is one connected region and every target is reachable by construction;
- every target keeps ``target_clearance_m`` from every obstacle surface;
- the start's cell and its neighbours hold no obstacle, so the start is clear too.

Why not rejection sampling: autoreset inside a vmapped scan resets every mission on every
step (both branches of a select run), so a reset of O(n^2) candidate checks dominated the
step. Cells make a reset a sort of ~100 random numbers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.sim.types import MAX_OBSTACLES, MAX_TARGETS, EnvParams

FAR_AWAY = -1.0e4  # where empty obstacle slots park; masks exclude them anyway
COUNT_STREAM = 1000  # fold_in tag of the per-mission counts' random stream
JITTER_ROOM_M = 16.0  # free play of an obstacle inside its cell
MAX_CELLS_PER_SIDE = 12  # fixed size for jit; a 400 m area with 7 m obstacles uses 10


class Grid:
    """Cell geometry of a scenario (works with traced params)."""

    def __init__(self, params: EnvParams):
        r = params.obstacle_radius_m
        half_gap = params.obstacle_gap_m / 2
        self.inset = half_gap
        span = params.area_m - 2 * self.inset
        wanted = 2 * (r + half_gap) + JITTER_ROOM_M
        self.per_side = jnp.clip(jnp.floor(span / wanted), 1, MAX_CELLS_PER_SIDE).astype(jnp.int32)
        self.size = span / self.per_side
        self.obstacle_margin = r + half_gap  # centre to cell border
        self.target_margin = jnp.maximum(params.target_clearance_m - half_gap, 0.0)
        ix, iy = jnp.meshgrid(jnp.arange(MAX_CELLS_PER_SIDE), jnp.arange(MAX_CELLS_PER_SIDE),
                              indexing="ij")
        self.ix, self.iy = ix.reshape(-1), iy.reshape(-1)
        self.exists = (self.ix < self.per_side) & (self.iy < self.per_side)

    def origin(self, cells):
        return self.inset + jnp.stack([self.ix[cells], self.iy[cells]], axis=-1) * self.size

    def cell_of(self, point):
        index = jnp.clip(jnp.floor((point - self.inset) / self.size), 0, self.per_side - 1)
        return index.astype(jnp.int32)


def cell_capacity(area_m: float, obstacle_radius_m: float, obstacle_gap_m: float) -> int:
    """Number of cells a scenario has (host-side twin of :class:`Grid`, for validation)."""
    span = area_m - obstacle_gap_m
    wanted = 2 * (obstacle_radius_m + obstacle_gap_m / 2) + JITTER_ROOM_M
    per_side = int(min(max(span // wanted, 1), MAX_CELLS_PER_SIDE))
    return per_side * per_side


def sample_start(key, params: EnvParams):
    inset = params.corner_inset_m
    far = params.area_m - inset
    corners = jnp.array([[inset, inset], [far, inset], [far, far], [inset, far]])
    corner = corners[jax.random.randint(key, (), 0, 4)]
    return jnp.where(params.start_in_corner, corner, params.start_xy)


def mission_counts(key, params: EnvParams):
    """This mission's numbers of targets and obstacles, uniform between the scenario's bounds.
    The key is folded apart from the layout's, so fixed counts leave every layout as it was."""
    k_t, k_o = jax.random.split(jax.random.fold_in(key, COUNT_STREAM))
    low_t = jnp.where(params.min_targets < 0, params.n_targets, params.min_targets)
    low_o = jnp.where(params.min_obstacles < 0, params.n_obstacles, params.min_obstacles)
    n_t = jax.random.randint(k_t, (), low_t, params.n_targets + 1)
    n_o = jax.random.randint(k_o, (), low_o, params.n_obstacles + 1)
    return n_t, n_o


def sample_layout(key, params: EnvParams, start):
    """Targets and obstacles: (targets, target_mask, obstacles, obstacle_mask, ok)."""
    grid = Grid(params)
    k_order, k_obs, k_tgt = jax.random.split(key, 3)
    start_cell = grid.cell_of(start)
    near_start = (jnp.abs(grid.ix - start_cell[0]) <= 1) & (jnp.abs(grid.iy - start_cell[1]) <= 1)
    # Random order of the usable cells; unusable ones sort last.
    priority = jax.random.uniform(k_order, grid.ix.shape)
    priority = jnp.where(grid.exists & ~near_start, priority, 2.0)
    order = jnp.argsort(priority)
    n_usable = jnp.sum(grid.exists & ~near_start)

    n_targets, n_obstacles = mission_counts(key, params)
    target_cells = order[:MAX_TARGETS]
    target_mask = jnp.arange(MAX_TARGETS) < n_targets
    t_lo, t_hi = grid.target_margin, grid.size - grid.target_margin
    targets = grid.origin(target_cells) + jax.random.uniform(
        k_tgt, (MAX_TARGETS, 2), minval=t_lo, maxval=t_hi)

    slots = jnp.arange(MAX_OBSTACLES)
    obstacle_cells = order[jnp.minimum(n_targets + slots, order.shape[0] - 1)]
    obstacle_mask = slots < n_obstacles
    o_lo, o_hi = grid.obstacle_margin, grid.size - grid.obstacle_margin
    obstacles = grid.origin(obstacle_cells) + jax.random.uniform(
        k_obs, (MAX_OBSTACLES, 2), minval=o_lo, maxval=o_hi)
    obstacles = jnp.where(obstacle_mask[:, None], obstacles, FAR_AWAY)
    ok = (params.n_targets + params.n_obstacles <= n_usable) & (o_hi >= o_lo) & (t_hi >= t_lo)
    return targets, target_mask, obstacles, obstacle_mask, ok
