"""Soft actor-critic as pure, jitted functions over explicit state: the one core of every agent.

    sac = SAC(SACConfig(), obs_dim=3, action_dim=1)           # squashed Gaussian head
    sac = SAC(SACConfig(), obs_dim=12, n_actions=5)           # masked categorical head
    state = sac.init(key)
    action = sac.act(state.actor_params, obs, key, deterministic=False)
    state, info = jax.jit(sac.update)(state, batch, key)

One update is: the twin critics regress on the soft TD target of the target critics (a
crash, ``terminated``, does not bootstrap; a time-out is stored as not terminated and does),
the actor minimises ``alpha * log pi - min(Q1, Q2)``, the temperature follows
``-log_alpha * (log pi + target_entropy)`` from alpha = 0.2, and every
``target_update_interval`` updates the target critics move toward the critics by Polyak tau.
Actor and critic losses carry ``l2 / 2 * sum(kernel ** 2)`` (paper Table 2; the form of
MATLAB's L2Regularization, whose gradient ``l2 * w`` is coupled Adam weight decay). The pieces the
update is built from (:func:`td_target`, :func:`critic_mse`, ...) are module-level functions
so tests can pin them on hand-computed inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # as SB3/SBX: keeps exp(log_std) finite
NEG_INF = -1e9  # masked logits: finite, so softmax and its gradient stay NaN-free


@dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters; defaults are the paper's Table 2 for the LLC and the flat agents."""

    learning_rate: float = 3e-4
    """Adam step size of actor, critics and temperature (Table 2: 3e-4 LLC/flat, 1e-4 HLC)."""
    l2: float = 1e-5
    """L2 coefficient: l2 / 2 * sum(kernel ** 2) added to actor and critic losses (Table 2)."""
    batch_size: int = 64
    """Transitions per gradient update (Table 2)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions, per seed (Table 2)."""
    gamma: float = 0.99
    """Discount factor (Table 2)."""
    tau: float = 0.005
    """Polyak coefficient of the target-critic update (Table 2)."""
    target_update_interval: int = 5
    """Gradient updates between two Polyak updates of the target critics (Table 2)."""
    hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of actor and critics, ReLU activations (Table 2)."""
    init_alpha: float = 0.2
    """Initial entropy temperature (paper 3.2)."""
    autotune_alpha: bool = True
    """Tune the temperature toward the target entropy; False keeps it at init_alpha."""
    target_entropy: float | None = None
    """Continuous head: target entropy; None means -action_dim (Haarnoja et al. 2018)."""
    target_entropy_scale: float = 0.98
    """Categorical head: target entropy = scale * log(number of valid actions)."""
    learning_starts: int = 100
    """Environment steps per seed with uniform random actions before updates start (as SB3)."""
    updates_per_step: int = 1
    """Gradient updates per (vectorised) environment step once learning has started."""

    def __post_init__(self):
        if self.batch_size < 1 or self.buffer_size < self.batch_size:
            raise ValueError("batch_size must be >= 1 and buffer_size >= batch_size")
        if not 0.0 < self.tau <= 1.0 or not 0.0 <= self.gamma <= 1.0:
            raise ValueError("tau must be in (0, 1] and gamma in [0, 1]")
        if self.target_update_interval < 1 or self.updates_per_step < 0:
            raise ValueError("target_update_interval must be >= 1, updates_per_step >= 0")
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate: must be finite and positive, got "
                             f"{self.learning_rate}")
        if not self.hidden or any(int(w) < 1 for w in self.hidden):
            raise ValueError(f"hidden: every width must be at least 1, got {list(self.hidden)}")
        if not (math.isfinite(self.l2) and self.l2 >= 0):
            raise ValueError(f"l2: must be finite and non-negative, got {self.l2}")
        if not (math.isfinite(self.init_alpha) and self.init_alpha > 0):
            raise ValueError(f"init_alpha: must be finite and positive, got {self.init_alpha}")
        if self.learning_starts < 0:
            raise ValueError(f"learning_starts: must be at least 0, got {self.learning_starts}")


# ---------------------------------------------------------------------------------------------
# Networks


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.out)(x)


class GaussianActor(nn.Module):
    """Mean and log std of the pre-tanh Gaussian."""

    hidden: Sequence[int]
    action_dim: int

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, 2 * self.action_dim)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


class CategoricalActor(nn.Module):
    hidden: Sequence[int]
    n_actions: int

    @nn.compact
    def __call__(self, obs):
        return MLP(self.hidden, self.n_actions)(obs)


class TwinQ(nn.Module):
    """Two independent critics evaluated as one batched network (one matmul per layer)."""

    hidden: Sequence[int]
    out: int = 1

    @nn.compact
    def __call__(self, x):
        twin = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True},
                       in_axes=None, out_axes=0, axis_size=2)
        q = twin(self.hidden, self.out)(x)  # [2, ..., out]
        return q[..., 0] if self.out == 1 else q


# ---------------------------------------------------------------------------------------------
# The pieces of the losses (pure, pinned by tests)


def squashed_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log pi(tanh(u)) for u ~ N(mean, std): Gaussian density plus the tanh change of variables.

    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` is the form that stays finite
    for large |u|, where ``1 - tanh(u)^2`` rounds to 0.
    """
    gauss = -0.5 * ((u - mean) / jnp.exp(log_std)) ** 2 - log_std - 0.5 * jnp.log(2 * jnp.pi)
    correction = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    return jnp.sum(gauss - correction, axis=-1)


def masked_log_softmax(logits: jax.Array, mask: jax.Array | None) -> tuple[jax.Array, jax.Array]:
    """(probs, log probs) with invalid actions at probability 0 and log prob 0 (not -inf)."""
    if mask is not None:
        logits = jnp.where(mask, logits, NEG_INF)
    logp = jax.nn.log_softmax(logits, axis=-1)
    probs = jnp.exp(logp)
    if mask is not None:
        logp = jnp.where(mask, logp, 0.0)
        probs = jnp.where(mask, probs, 0.0)
    return probs, logp


def td_target(reward, terminated, next_value, gamma: float):
    """r + gamma * (1 - terminated) * V(s'): a crash does not bootstrap, a time-out does."""
    return reward + gamma * (1.0 - terminated.astype(jnp.float32)) * next_value


def soft_value_continuous(next_q_twin, next_logp, alpha):
    """V(s') = min(Q1', Q2')(s', a') - alpha log pi(a'|s') for a sampled a'."""
    return jnp.min(next_q_twin, axis=0) - alpha * next_logp


def soft_value_discrete(next_q_twin, next_probs, next_logp, alpha):
    """V(s') = sum_a pi(a|s') (min(Q1', Q2')(s', a) - alpha log pi(a|s')), valid actions only."""
    return jnp.sum(next_probs * (jnp.min(next_q_twin, axis=0) - alpha * next_logp), axis=-1)


def critic_mse(q_twin, target):
    """Sum over the two critics of 0.5 * mean squared TD error (as SB3)."""
    return jnp.sum(0.5 * jnp.mean((q_twin - target[None]) ** 2, axis=-1))


def actor_objective_continuous(q_twin, logp, alpha):
    return jnp.mean(alpha * logp - jnp.min(q_twin, axis=0))


def actor_objective_discrete(q_twin, probs, logp, alpha):
    return jnp.mean(jnp.sum(probs * (alpha * logp - jnp.min(q_twin, axis=0)), axis=-1))


def temperature_loss(log_alpha, logp, target_entropy):
    """-log_alpha * (log pi + target entropy): alpha grows while the entropy is below target."""
    return -log_alpha * jnp.mean(jax.lax.stop_gradient(logp + target_entropy))


def l2_penalty(params, coefficient: float):
    """coefficient / 2 * sum of squared kernel weights (biases are not regularised)."""
    leaves = jax.tree_util.tree_leaves_with_path(params)
    total = sum(jnp.sum(x ** 2) for path, x in leaves if getattr(path[-1], "key", "") == "kernel")
    return 0.5 * coefficient * total


def polyak(target, online, tau: float):
    return jax.tree_util.tree_map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


# ---------------------------------------------------------------------------------------------
# State, batch, and the update


@struct.dataclass
class SACState:
    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    n_updates: jax.Array


@struct.dataclass
class Batch:
    obs: jax.Array
    action: jax.Array  # [B, action_dim] floats, or [B] ints for the categorical head
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    mask: jax.Array | None = None  # [B, n_actions] bool, categorical head only
    next_mask: jax.Array | None = None


@dataclass(frozen=True)
class SAC:
    """The core: static description (hashable, so it can close over jitted functions)."""

    config: SACConfig
    obs_dim: int
    action_dim: int = 0
    n_actions: int = 0
    target_bounds: tuple[float, float] | None = None
    """Clip TD targets to [low, high]: the bound of HAC's upper level, whose rewards are in
    [-H, 0] (Levy et al. 2019, section 4.3). None: no clip."""
    _nets: tuple = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self):
        if (self.action_dim > 0) == (self.n_actions > 0):
            raise ValueError("give exactly one of action_dim (continuous) or n_actions (discrete)")
        hidden = tuple(self.config.hidden)
        if self.discrete:
            nets = (CategoricalActor(hidden, self.n_actions), TwinQ(hidden, self.n_actions))
        else:
            nets = (GaussianActor(hidden, self.action_dim), TwinQ(hidden, 1))
        object.__setattr__(self, "_nets", nets)

    @property
    def discrete(self) -> bool:
        return self.n_actions > 0

    @property
    def actor(self) -> nn.Module:
        return self._nets[0]

    @property
    def critic(self) -> nn.Module:
        return self._nets[1]

    def _optimizer(self):
        return optax.adam(self.config.learning_rate)

    def init(self, key: jax.Array) -> SACState:
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_dim))
        actor_params = self.actor.init(k_actor, obs)
        critic_in = obs if self.discrete else jnp.zeros((1, self.obs_dim + self.action_dim))
        critic_params = self.critic.init(k_critic, critic_in)
        log_alpha = jnp.log(jnp.float32(self.config.init_alpha))
        opt = self._optimizer()
        return SACState(
            actor_params=actor_params, critic_params=critic_params,
            target_critic_params=jax.tree_util.tree_map(jnp.copy, critic_params),
            log_alpha=log_alpha,
            actor_opt=opt.init(actor_params), critic_opt=opt.init(critic_params),
            alpha_opt=opt.init(log_alpha), n_updates=jnp.int32(0))

    # -- acting ---------------------------------------------------------------------------

    def _sample(self, actor_params, obs, key, mask=None):
        """(action, log pi, extra): a reparameterised squashed sample, or all-action probs."""
        if self.discrete:
            probs, logp = masked_log_softmax(self.actor.apply(actor_params, obs), mask)
            return probs, logp
        mean, log_std = self.actor.apply(actor_params, obs)
        u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
        return jnp.tanh(u), squashed_log_prob(u, mean, log_std)

    def act(self, actor_params, obs: jax.Array, key: jax.Array, deterministic: bool = False,
            mask: jax.Array | None = None) -> jax.Array:
        """One action per observation: in [-1, 1]^action_dim, or an index of a valid action."""
        if self.discrete:
            logits = self.actor.apply(actor_params, obs)
            if mask is not None:
                logits = jnp.where(mask, logits, NEG_INF)
            if deterministic:
                return jnp.argmax(logits, axis=-1)
            return jax.random.categorical(key, logits, axis=-1)
        mean, log_std = self.actor.apply(actor_params, obs)
        if deterministic:
            return jnp.tanh(mean)
        return jnp.tanh(mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape))

    def _q(self, critic_params, obs, action=None):
        if self.discrete:
            return self.critic.apply(critic_params, obs)  # [2, B, n]
        return self.critic.apply(critic_params, jnp.concatenate([obs, action], axis=-1))

    def _q_taken(self, critic_params, obs, action):
        """Both critics' Q at the actions taken: [2, B]."""
        if not self.discrete:
            return self._q(critic_params, obs, action)
        q_all = self._q(critic_params, obs)
        index = action.astype(jnp.int32)[None, :, None]
        return jnp.take_along_axis(q_all, jnp.broadcast_to(index, (2,) + index.shape[1:]),
                                   axis=-1)[..., 0]

    def target_entropy(self, mask=None):
        cfg = self.config
        if self.discrete:
            n_valid = (jnp.float32(self.n_actions) if mask is None
                       else jnp.sum(mask, axis=-1).astype(jnp.float32))
            return cfg.target_entropy_scale * jnp.log(n_valid)
        return jnp.float32(-self.action_dim if cfg.target_entropy is None else cfg.target_entropy)

    # -- learning -------------------------------------------------------------------------

    def critic_loss(self, critic_params, state: SACState, batch: Batch, key):
        alpha = jnp.exp(state.log_alpha)
        if self.discrete:
            next_probs, next_logp = self._sample(state.actor_params, batch.next_obs, key,
                                                 batch.next_mask)
            next_q = self._q(state.target_critic_params, batch.next_obs)
            next_v = soft_value_discrete(next_q, next_probs, next_logp, alpha)
        else:
            next_a, next_logp = self._sample(state.actor_params, batch.next_obs, key)
            next_q = self._q(state.target_critic_params, batch.next_obs, next_a)
            next_v = soft_value_continuous(next_q, next_logp, alpha)
        target = td_target(batch.reward, batch.terminated, next_v, self.config.gamma)
        if self.target_bounds is not None:
            target = jnp.clip(target, *self.target_bounds)
        target = jax.lax.stop_gradient(target)
        q = self._q_taken(critic_params, batch.obs, batch.action)
        loss = critic_mse(q, target) + l2_penalty(critic_params, self.config.l2)
        return loss, {"losses/qf_loss": loss, "losses/qf_values": jnp.mean(q)}

    def actor_loss(self, actor_params, state: SACState, batch: Batch, key):
        alpha = jnp.exp(state.log_alpha)
        if self.discrete:
            probs, logp = self._sample(actor_params, batch.obs, key, batch.mask)
            q = self._q(state.critic_params, batch.obs)
            objective = actor_objective_discrete(q, probs, logp, alpha)
            mean_logp = jnp.sum(probs * logp, axis=-1)  # -entropy per state
        else:
            action, logp = self._sample(actor_params, batch.obs, key)
            q = self._q(state.critic_params, batch.obs, action)
            objective = actor_objective_continuous(q, logp, alpha)
            mean_logp = logp
        loss = objective + l2_penalty(actor_params, self.config.l2)
        return loss, mean_logp

    def update(self, state: SACState, batch: Batch, key: jax.Array):
        """One gradient step of critics, actor and temperature; Polyak targets on schedule."""
        cfg = self.config
        opt = self._optimizer()
        k_critic, k_actor = jax.random.split(key)

        (_, critic_info), grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critic_params, state, batch, k_critic)
        updates, critic_opt = opt.update(grads, state.critic_opt, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, updates)
        state = state.replace(critic_params=critic_params, critic_opt=critic_opt)

        (actor_loss, mean_logp), grads = jax.value_and_grad(self.actor_loss, has_aux=True)(
            state.actor_params, state, batch, k_actor)
        updates, actor_opt = opt.update(grads, state.actor_opt, state.actor_params)
        actor_params = optax.apply_updates(state.actor_params, updates)

        target_entropy = self.target_entropy(batch.mask)
        alpha_loss, grad = jax.value_and_grad(temperature_loss)(
            state.log_alpha, mean_logp, target_entropy)
        if cfg.autotune_alpha:
            updates, alpha_opt = opt.update(grad, state.alpha_opt, state.log_alpha)
            log_alpha = optax.apply_updates(state.log_alpha, updates)
        else:
            alpha_opt, log_alpha = state.alpha_opt, state.log_alpha

        n_updates = state.n_updates + 1
        due = (n_updates % cfg.target_update_interval) == 0
        moved = polyak(state.target_critic_params, critic_params, cfg.tau)
        target = jax.tree_util.tree_map(lambda m, t: jnp.where(due, m, t), moved,
                                        state.target_critic_params)
        state = state.replace(actor_params=actor_params, actor_opt=actor_opt,
                              log_alpha=log_alpha, alpha_opt=alpha_opt,
                              target_critic_params=target, n_updates=n_updates)
        info = dict(critic_info)
        info.update({"losses/actor_loss": actor_loss, "losses/alpha_loss": alpha_loss,
                     "losses/alpha": jnp.exp(log_alpha), "losses/entropy": -jnp.mean(mean_logp)})
        return state, info


def update_flops(obs_dim: int, action_dim: int, hidden: Sequence[int], batch: int) -> float:
    """Rough multiply-add FLOPs of one continuous update (forward + backward ~ 3x forward)."""
    def mlp(n_in, n_out):
        sizes = [n_in, *hidden, n_out]
        return sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))

    actor = mlp(obs_dim, 2 * action_dim)
    critic = 2 * mlp(obs_dim + action_dim, 1)
    # critic step: actor fwd (next) + target fwd + critic fwd/bwd; actor step: actor fwd/bwd +
    # critic fwd/bwd (gradient flows through the critic to the action).
    per_sample = actor + critic + 3 * critic + 3 * actor + 3 * critic
    return float(np.float64(per_sample) * batch)
