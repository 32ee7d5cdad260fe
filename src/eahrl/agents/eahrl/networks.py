"""The proposed method's networks (paper 4.3), as layers over the one SAC core.

Two levels, both :class:`eahrl.rl.sac.SAC` underneath:

- **HLC** (paper 4.3.1): a masked categorical SAC over the candidates (every target slot, then
  the station) whose actor and twin critics are *one* MLP applied to each candidate's row
  ``[candidate features, B_est, feasible, globals]`` (:class:`CandidateSAC`), so the same
  weights act on 3, 4, 5 or 7 targets; plus a one-dimensional squashed-Gaussian SAC for the
  battery budget ΔB given the chosen candidate's row (:func:`budget_obs`). The hybrid action
  (T, ΔB) of eq. 16 is thus factored into a discrete choice and a continuous budget
  conditioned on it, each trained on the same option-level transitions.
- **LLC** (paper 4.3.2): goal-conditioned continuous SAC over (speed change, yaw change) on
  the eq. 19 view, whose actor loss adds ``λ · energy(action)`` (eq. 13;
  :class:`EnergyAwareSAC`).

Where the energies come from (``EAHRLConfig.energy_source``): ``"lstm"`` (default) is the
shipped Bi-LSTM predictor trained on simulator telemetry, asked once per airframe for its
steady cruise power over a grid of speeds and payloads (:mod:`eahrl.battery.cruise_power` says
why a table and not a network pass per sample); ``"physics"`` fills the same table from the
simulator's own power model. B_est of a candidate is the table's power at the cruise speed
times the straight legs' flight time; the energy of an action is the table's power at the
step's mean commanded speed times the step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import flax.linen as nn
import jax
import jax.numpy as jnp

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.battery.cruise_power import CruisePower, cruise_power
from eahrl.energy.power_model import electrical_power
from eahrl.rl.sac import (
    MLP,
    SAC,
    SACState,
    TwinQ,
    actor_objective_continuous,
    l2_penalty,
)
from eahrl.sim.observations import (
    CANDIDATE_FEATURES,
    HLC_GLOBAL_FEATURES,
    LLC_INPUT,
    N_CANDIDATES,
)
from eahrl.sim.types import EnvParams

WH_PER_J = 1.0 / 3600.0
PRICE_SOFT_SPEED_MPS = 2.0  # the per-metre price's soft floor (see step_energy_from_obs)
HLC_ROW = CANDIDATE_FEATURES + 2  # + B_est / capacity, feasible flag
TOUR_FEATURES = 2  # with tour_lookahead: energy to go / capacity, its excess over the best
HLC_OBS = N_CANDIDATES * HLC_ROW + HLC_GLOBAL_FEATURES
BUDGET_OBS = HLC_ROW + HLC_GLOBAL_FEATURES


def hlc_obs_dim(config: EAHRLConfig) -> int:
    """Size of the HLC's observation: wider rows with the tour lookahead."""
    return N_CANDIDATES * hlc_row(config) + HLC_GLOBAL_FEATURES


def hlc_row(config: EAHRLConfig) -> int:
    return HLC_ROW + (TOUR_FEATURES if config.tour_lookahead else 0)


# ---------------------------------------------------------------------------------------------
# HLC: one network per candidate row


def candidate_rows(obs: jax.Array) -> jax.Array:
    """[..., HLC_OBS] -> [..., K, R + G]: each candidate's row with the globals (the row
    width R follows from the observation's size)."""
    row = (obs.shape[-1] - HLC_GLOBAL_FEATURES) // N_CANDIDATES
    k_part = obs[..., : N_CANDIDATES * row]
    rows = k_part.reshape(k_part.shape[:-1] + (N_CANDIDATES, row))
    g = obs[..., N_CANDIDATES * row:]
    g = jnp.broadcast_to(g[..., None, :], rows.shape[:-1] + g.shape[-1:])
    return jnp.concatenate([rows, g], axis=-1)


class CandidateActor(nn.Module):
    """Logit of each candidate from its own row: permutation-equivariant, any K."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, 1)(candidate_rows(obs))[..., 0]


class CandidateTwinQ(nn.Module):
    """Q(s, k) of both critics, one shared MLP per candidate row: [2, ..., K]."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs):
        return TwinQ(self.hidden, 1)(candidate_rows(obs))


@dataclass(frozen=True)
class CandidateSAC(SAC):
    """The masked categorical SAC of the core with candidate-shared networks. Its critic loss
    passes only the taken candidate's row through the critics."""

    def __post_init__(self):
        rows = self.obs_dim - HLC_GLOBAL_FEATURES
        if (self.n_actions != N_CANDIDATES or rows % N_CANDIDATES
                or rows // N_CANDIDATES < HLC_ROW):
            raise ValueError(f"CandidateSAC: n_actions {N_CANDIDATES}, obs_dim "
                             f"{N_CANDIDATES} x (at least {HLC_ROW}) + {HLC_GLOBAL_FEATURES}")
        hidden = tuple(self.config.hidden)
        object.__setattr__(self, "_nets", (CandidateActor(hidden), CandidateTwinQ(hidden)))
        object.__setattr__(self, "_row_critic", TwinQ(hidden, 1))

    def _q_taken(self, critic_params, obs, action):
        """Only the taken candidate's row through the critics. Each row is its own pass of
        the shared MLP, so this is the Q that picking from all K rows gives, at 1/K of the
        critic loss's forward and backward (the actor loss still scores every row)."""
        rows = {"params": critic_params["params"]["TwinQ_0"]}
        return self._row_critic.apply(rows, budget_obs(obs, action))


def budget_obs(obs: jax.Array, k: jax.Array) -> jax.Array:
    """The budget head's input: the chosen candidate's row and the globals."""
    rows = candidate_rows(obs)  # [..., K, R + G]
    return jnp.take_along_axis(rows, k[..., None, None].astype(jnp.int32), axis=-2)[..., 0, :]


def budget_wh_from_action(action: jax.Array, battery_wh: jax.Array) -> jax.Array:
    """ΔB in [-1, 1] -> a budget between 0 and the whole current charge."""
    return 0.5 * (action + 1.0) * battery_wh


def action_from_budget_wh(budget_wh: jax.Array, battery_wh: jax.Array) -> jax.Array:
    """Inverse of :func:`budget_wh_from_action`, kept inside tanh's open range."""
    return jnp.clip(2.0 * budget_wh / jnp.maximum(battery_wh, 1e-6) - 1.0, -0.999, 0.999)


# ---------------------------------------------------------------------------------------------
# Energy of an action (the λ term of eq. 13)


def step_energy_from_obs(params: EnvParams, llc_input: jax.Array, action: jax.Array,
                         energy: CruisePower | None = None, per_metre_at: float | None = None):
    """Energy (Wh) of ``action`` over the next step from the LLC's own input, differentiably.

    Speed is |v| of the input, the payload its last feature; the motion is the simulator's
    (:func:`eahrl.sim.core.commanded_motion`) without the motor-limit scaling, which only
    binds near full speed where the cost is already steep. With ``energy`` (a cruise-power
    table) the power is the table's at the step's mean speed, which is all the predictor can
    see; without it, the physical model's with the step's acceleration and turn.

    With ``per_metre_at`` (a speed, m/s) the energy is priced per metre flown and scaled to a
    step at that speed: ``E · v_ref / sqrt(v_mean² + c²)`` with c = 2 m/s, within 2 % of
    E at ``v_ref`` and least within 0.2 m/s of the best-range speed. The soft floor keeps
    hovering priced and its slope pointing at speed (a hard floor, ``max(v, 2)``, leaves the
    term flat near hover).
    """
    v0 = jnp.linalg.norm(llc_input[..., 3:5], axis=-1) * params.max_speed_mps
    payload = llc_input[..., -1]
    v1 = jnp.clip(v0 + action[..., 0] * params.max_accel_mps2 * params.dt_s, 0.0,
                  params.max_speed_mps)
    if energy is not None:
        power = energy(0.5 * (v0 + v1), payload)
    else:
        turn = action[..., 1] * params.max_yaw_rate_rps
        power = electrical_power(params.power, 0.5 * (v0 + v1),
                                 params.power.airframe_mass_kg + payload,
                                 (v1 - v0) / params.dt_s, turn)
    wh = power * params.dt_s * WH_PER_J
    if per_metre_at is not None:
        v_mean = 0.5 * (v0 + v1)
        wh = wh * per_metre_at / jnp.sqrt(v_mean**2 + PRICE_SOFT_SPEED_MPS**2)
    return wh


@dataclass(frozen=True)
class EnergyAwareSAC(SAC):
    """Continuous SAC whose actor loss is eq. 13: α log π - min Q + λ · energy(a)."""

    energy_cost: Callable[[jax.Array, jax.Array], jax.Array] | None = None
    energy_lambda: float = 0.0

    def actor_loss(self, actor_params, state: SACState, batch, key):
        action, logp = self._sample(actor_params, batch.obs, key)
        q = self._q(state.critic_params, batch.obs, action)
        objective = actor_objective_continuous(q, logp, jnp.exp(state.log_alpha))
        if self.energy_cost is not None and self.energy_lambda:
            objective = objective + self.energy_lambda * jnp.mean(
                self.energy_cost(batch.obs, action))
        return objective + l2_penalty(actor_params, self.config.l2), logp


@dataclass(frozen=True, eq=False)  # hashed by identity: closes over jitted code
class Agents:
    """The three SAC instances of the method."""

    hlc: CandidateSAC
    budget: SAC
    llc: EnergyAwareSAC
    energy: CruisePower
    """Steady cruise power for B_est (from ``config.energy_source``)."""


def make_agents(config: EAHRLConfig, params: EnvParams) -> Agents:
    # The HLC's transitions span k steps and bootstrap with gamma^k (eq. 8). The core's
    # target is r + gamma (1 - d) V'; with its gamma set to 1 and d stored as
    # 1 - gamma^k (1 - terminated) (see agents/eahrl/trainer.py) it is exactly the
    # semi-MDP target r + gamma^k (1 - terminated) V', with no change to the core.
    hlc_core = replace(config.hlc, gamma=1.0)
    energy = cruise_power(config.energy_source, params)
    step_table = energy if config.energy_source == "lstm" else None
    per_metre = config.cruise_speed_mps if config.energy_price == "per_metre" else None
    return Agents(
        hlc=CandidateSAC(hlc_core, obs_dim=hlc_obs_dim(config), n_actions=N_CANDIDATES),
        budget=SAC(hlc_core, obs_dim=hlc_row(config) + HLC_GLOBAL_FEATURES, action_dim=1),
        llc=EnergyAwareSAC(config.llc, obs_dim=LLC_INPUT, action_dim=2,
                           energy_cost=lambda obs, a: step_energy_from_obs(params, obs, a,
                                                                            step_table,
                                                                            per_metre),
                           energy_lambda=config.effective_lambda),
        energy=energy)
