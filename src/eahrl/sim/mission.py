"""Random mission layouts, generated inside jit.

Reachability holds by construction rather than by search: obstacle discs keep a free gap
(``obstacle_gap_m``) between each other and to the area's edge, so the free space is one
connected region, and every target and the start keep ``target_clearance_m`` from every
obstacle. Placement is sequential rejection sampling with a fixed number of candidates per
slot (a fixed-shape loop jit can compile); a slot that finds no valid spot stays empty and
``layout_ok`` turns false, which the scenario validator and the tests check never happens for
a scenario it accepts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.sim.types import MAX_OBSTACLES, MAX_TARGETS, EnvParams

CANDIDATES_PER_SLOT = 64
FAR_AWAY = -1.0e4  # where empty obstacle slots park; masks exclude them anyway


def _pick_first_valid(candidates, valid):
    index = jnp.argmax(valid)
    return candidates[index], valid[index]


def sample_start(key, params: EnvParams):
    inset = params.corner_inset_m
    far = params.area_m - inset
    corners = jnp.array([[inset, inset], [far, inset], [far, far], [inset, far]])
    corner = corners[jax.random.randint(key, (), 0, 4)]
    return jnp.where(params.start_in_corner, corner, params.start_xy)


def sample_targets(key, params: EnvParams, start):
    margin = params.target_clearance_m + params.obstacle_gap_m
    target_mask = jnp.arange(MAX_TARGETS) < params.n_targets

    def place(placed, slot_key_index):
        slot_key, index = slot_key_index
        cand = jax.random.uniform(
            slot_key, (CANDIDATES_PER_SLOT, 2), minval=margin, maxval=params.area_m - margin
        )
        d_start = jnp.linalg.norm(cand - start, axis=-1)
        d_prev = jnp.linalg.norm(cand[:, None, :] - placed[None, :, :], axis=-1)
        prev_mask = jnp.arange(MAX_TARGETS) < index
        far_enough = jnp.all(jnp.where(prev_mask, d_prev >= params.target_separation_m, True), -1)
        valid = (d_start >= params.target_separation_m) & far_enough
        point, ok = _pick_first_valid(cand, valid)
        placed = placed.at[index].set(point)
        return placed, ok

    keys = jax.random.split(key, MAX_TARGETS)
    placed, ok = jax.lax.scan(place, jnp.zeros((MAX_TARGETS, 2)), (keys, jnp.arange(MAX_TARGETS)))
    return placed, target_mask, jnp.all(jnp.where(target_mask, ok, True))


def sample_obstacles(key, params: EnvParams, start, targets, target_mask):
    r = params.obstacle_radius_m
    lo = r + params.obstacle_gap_m
    hi = params.area_m - r - params.obstacle_gap_m
    wanted = jnp.arange(MAX_OBSTACLES) < params.n_obstacles
    keep_clear = jnp.concatenate([targets, start[None]], axis=0)
    keep_clear_mask = jnp.concatenate([target_mask, jnp.array([True])])

    def place(carry, slot):
        placed, placed_mask = carry
        slot_key, index = slot
        cand = jax.random.uniform(slot_key, (CANDIDATES_PER_SLOT, 2), minval=lo, maxval=hi)
        d_obs = jnp.linalg.norm(cand[:, None, :] - placed[None, :, :], axis=-1)
        apart = jnp.all(jnp.where(placed_mask, d_obs >= 2 * r + params.obstacle_gap_m, True), -1)
        d_clear = jnp.linalg.norm(cand[:, None, :] - keep_clear[None, :, :], axis=-1)
        clear = jnp.all(
            jnp.where(keep_clear_mask, d_clear >= r + params.target_clearance_m, True), -1
        )
        point, ok = _pick_first_valid(cand, apart & clear)
        use = wanted[index] & ok
        placed = placed.at[index].set(jnp.where(use, point, FAR_AWAY))
        placed_mask = placed_mask.at[index].set(use)
        return (placed, placed_mask), ok | ~wanted[index]

    keys = jax.random.split(key, MAX_OBSTACLES)
    init = (jnp.full((MAX_OBSTACLES, 2), FAR_AWAY), jnp.zeros(MAX_OBSTACLES, bool))
    (placed, placed_mask), ok = jax.lax.scan(place, init, (keys, jnp.arange(MAX_OBSTACLES)))
    return placed, placed_mask, jnp.all(ok)
