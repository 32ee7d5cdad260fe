"""Tour lookahead for the HLC (beyond the paper): the energy to serve every survivor left if a
candidate comes next.

The paper's HLC sees each candidate on its own (distance, bearing, payload, B_est), so the best
it can learn is a one-step choice, and a one-step order flies farther than the planner's
ordered tour when many survivors are left. With ``EAHRLConfig.tour_lookahead`` each candidate's row
also carries the least energy of serving all unserved survivors with that candidate next:
straight legs at the cruise speed, each priced per metre at the mass still aboard (heavy
payloads first saves energy), minimised exactly over the orders by dynamic programming over
subsets of the MAX_TARGETS slots (256 subsets x 9 start points, MAX_TARGETS sweeps, inside
jit). Recharges are not part of it: feasibility and the station stay the HLC's to weigh.
Straight legs suffice: the visibility graph's paths are only 0.1-0.2 % longer on the presets
(``benchmarks/path_estimate.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from eahrl.battery.cruise_power import CruisePower
from eahrl.sim.types import MAX_TARGETS, EnvState

N_SUBSETS = 2**MAX_TARGETS
_BITS = (jnp.arange(N_SUBSETS)[:, None] >> jnp.arange(MAX_TARGETS)[None, :]) & 1 == 1
_SLOT_BIT = 1 << jnp.arange(MAX_TARGETS)  # a constant: ONNX shifts no signed integers
_WITHOUT = jnp.arange(N_SUBSETS)[:, None] ^ _SLOT_BIT[None, :]


def energy_per_metre_wh(energy: CruisePower, speed_mps: float, payload_kg):
    """Wh per metre of steady cruise at ``speed_mps`` carrying ``payload_kg``."""
    return energy(jnp.float32(speed_mps), payload_kg) / speed_mps / 3600.0


def energy_to_go_wh(state: EnvState, energy: CruisePower, speed_mps: float,
                    wind=None, gust_std_mps=0.0) -> jax.Array:
    """[MAX_TARGETS + 1] Wh: serving every unserved survivor with each candidate next (each
    target slot, then the station); 0 for a slot that is served or empty. With a ``wind``
    (the steady wind B_est knows) each leg is priced by
    :meth:`~eahrl.battery.cruise_power.CruisePower.leg_energy_wh` along its direction."""
    open_ = state.target_mask & ~state.served
    nodes = jnp.concatenate([state.targets, state.station[None]], axis=0)  # [T + 1, 2]
    dist = jnp.linalg.norm(nodes[:, None, :] - state.targets[None, :, :], axis=-1)  # [T+1, T]
    aboard = _BITS.astype(jnp.float32) @ state.payloads_kg  # [S] payload while S is left
    if wind is None:
        per_metre = energy_per_metre_wh(energy, speed_mps, aboard)  # [S]
        legs_wh = dist[None, :, :] * per_metre[:, None, None]  # [S, j, i]
    else:  # a leg's price depends on its direction: [S, j, i] from the table directly
        legs_wh = jax.vmap(lambda kg: energy.leg_energy_wh(
            nodes[:, None, :], state.targets[None, :, :], kg, speed_mps, None, wind,
            gust_std_mps))(aboard)

    # h[S, j]: least energy to serve the targets of S starting at node j; each sweep makes it
    # exact for one more target, so MAX_TARGETS sweeps give every subset.
    def sweep(h):
        after = h[_WITHOUT, jnp.arange(MAX_TARGETS)[None, :]]  # [S, i]: h[S - {i}, i]
        legs = legs_wh + after[:, None, :]  # [S, j, i]
        best = jnp.min(jnp.where(_BITS[:, None, :], legs, jnp.inf), axis=-1)
        return jnp.where(jnp.arange(N_SUBSETS)[:, None] == 0, 0.0, best)

    # Unrolled rather than a fori_loop: the ONNX export (jax2onnx) batches no loop.
    h = jnp.zeros((N_SUBSETS, MAX_TARGETS + 1))
    for _ in range(MAX_TARGETS):
        h = sweep(h)
    left = jnp.sum(jnp.where(open_, _SLOT_BIT, 0))
    if wind is None:
        first = jnp.linalg.norm(nodes - state.position, axis=-1) * per_metre[left]  # [T + 1]
    else:
        first = energy.leg_energy_wh(state.position, nodes, aboard[left], speed_mps, None,
                                     wind, gust_std_mps)
    targets = first[:MAX_TARGETS] + h[left ^ _SLOT_BIT,
                                      jnp.arange(MAX_TARGETS)]
    station = first[MAX_TARGETS] + h[left, MAX_TARGETS]
    return jnp.concatenate([jnp.where(open_, targets, 0.0), station[None]])
