"""The SAC core: losses on hand-computed inputs, squashing, masking, temperature and targets."""

from __future__ import annotations

from dataclasses import replace
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.rl import sac as S
from eahrl.rl.sac import SAC, Batch, SACConfig

# One network size and learning rate for every agent here, so each program compiles once;
# the few variants differ only where a test needs them to.
CFG = SACConfig(hidden=(8,), l2=0.0, learning_rate=1e-3, target_update_interval=5, tau=0.1)
CONT = SAC(CFG, obs_dim=3, action_dim=1)
CONT_L2 = SAC(replace(CFG, l2=1e-2), obs_dim=3, action_dim=1)
FIXED = SAC(replace(CFG, autotune_alpha=False), obs_dim=3, action_dim=1)
DISC = SAC(CFG, obs_dim=3, n_actions=4)

_init = {sac: jax.jit(sac.init) for sac in (CONT, FIXED, DISC)}
_update = {sac: jax.jit(sac.update) for sac in (CONT, FIXED, DISC)}


def test_td_target_bootstraps_only_when_not_terminated():
    reward = jnp.array([1.0, 1.0])
    terminated = jnp.array([0.0, 1.0])
    td = jax.jit(S.td_target, static_argnums=3)
    np.testing.assert_allclose(td(reward, terminated, jnp.array([2.0, 2.0]), 0.5), [2.0, 1.0])


def test_soft_values_and_critic_mse_by_hand():
    q = jnp.array([[1.0, 3.0], [2.0, 1.0]])  # [critic, batch]
    logp = jnp.array([0.5, -1.0])
    np.testing.assert_allclose(jax.jit(S.soft_value_continuous)(q, logp, 0.2),
                               [1.0 - 0.1, 1.0 + 0.2])
    # discrete: 2 actions, batch 1
    qd = jnp.array([[[1.0, 4.0]], [[2.0, 3.0]]])
    probs = np.array([[0.25, 0.75]], np.float32)
    logpd = jnp.asarray(np.log(probs))
    expected = 0.25 * (1.0 - 0.5 * np.log(0.25)) + 0.75 * (3.0 - 0.5 * np.log(0.75))
    np.testing.assert_allclose(jax.jit(S.soft_value_discrete)(qd, jnp.asarray(probs), logpd,
                                                              0.5),
                               [expected], rtol=1e-6)
    target = jnp.array([0.0, 1.0])
    # critic 1 errors (1, 2), critic 2 errors (2, 0): 0.5 * (5/2) + 0.5 * (4/2)
    np.testing.assert_allclose(jax.jit(S.critic_mse)(q, target), 0.5 * 2.5 + 0.5 * 2.0)


def test_actor_objectives_by_hand():
    q = jnp.array([[1.0, 3.0], [2.0, 1.0]])
    logp = jnp.array([0.5, -1.0])
    np.testing.assert_allclose(jax.jit(S.actor_objective_continuous)(q, logp, 0.2),
                               np.mean([0.1 - 1.0, -0.2 - 1.0]), rtol=1e-6)
    qd = jnp.array([[[1.0, 4.0]], [[2.0, 3.0]]])
    probs = np.array([[0.25, 0.75]], np.float32)
    expected = 0.25 * (0.5 * np.log(0.25) - 1.0) + 0.75 * (0.5 * np.log(0.75) - 3.0)
    np.testing.assert_allclose(
        jax.jit(S.actor_objective_discrete)(qd, jnp.asarray(probs), jnp.asarray(np.log(probs)),
                                            0.5),
        expected, rtol=1e-6)


def test_temperature_loss_value_and_direction():
    logp = jnp.array([1.0, 3.0])  # entropy -2, below a target of -1
    loss, grad = jax.jit(jax.value_and_grad(S.temperature_loss))(
        jnp.float32(np.log(0.2)), logp, -1.0)
    np.testing.assert_allclose(loss, -np.log(0.2) * 1.0, rtol=1e-6)
    assert grad < 0  # gradient descent raises alpha while the entropy is too low


def test_l2_penalty_counts_kernels_only():
    params = {"params": {"Dense_0": {"kernel": jnp.array([[1.0, 2.0]]), "bias": jnp.ones(2)}}}
    np.testing.assert_allclose(jax.jit(S.l2_penalty, static_argnums=1)(params, 1e-5),
                               0.5 * 1e-5 * 5.0)


_squashed_log_prob = jax.jit(S.squashed_log_prob)


def test_squashing_correction_matches_the_change_of_variables():
    u = np.array([[-3.0], [-0.4], [0.0], [1.5], [6.0]], np.float32)
    mean, log_std = np.zeros_like(u) + 0.3, np.zeros_like(u) - 0.5
    std = np.exp(-0.5)
    gauss = -0.5 * ((u - 0.3) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    naive = (gauss - np.log(1 - np.tanh(u.astype(np.float64)) ** 2))[:, 0]
    np.testing.assert_allclose(_squashed_log_prob(u, mean, log_std), naive, rtol=1e-5)
    # finite where the naive form is not (tanh(u)^2 rounds to 1 in float32)
    assert np.isfinite(_squashed_log_prob(np.array([[30.0]], np.float32),
                                          np.zeros((1, 1), np.float32),
                                          np.zeros((1, 1), np.float32))).all()


def test_squashed_density_integrates_to_one():
    # numerically: p(a) over a in (-1, 1) for one Gaussian integrates to 1
    a = np.linspace(-0.999999, 0.999999, 200001)
    u = np.arctanh(a)[:, None]
    logp = _squashed_log_prob(u.astype(np.float32), np.full_like(u, 0.5, np.float32),
                              np.full_like(u, -0.3, np.float32))
    assert abs(np.trapezoid(np.exp(np.asarray(logp, np.float64)), a) - 1.0) < 1e-3


@jax.jit
def _masked_actions(actor_params, obs, key, mask):
    return (DISC.act(actor_params, obs, key, mask=mask),
            DISC.act(actor_params, obs, key, deterministic=True, mask=mask))


def test_action_masking():
    logits = jnp.array([[5.0, 1.0, 0.0, 2.0]])
    mask = jnp.array([[False, True, True, False]])
    probs, logp = map(np.asarray, jax.jit(S.masked_log_softmax)(logits, mask))
    assert probs[0, 0] == 0 and probs[0, 3] == 0 and logp[0, 0] == 0
    np.testing.assert_allclose(np.sum(probs), 1.0, rtol=1e-6)
    np.testing.assert_allclose(probs[0, 1] / probs[0, 2], np.e, rtol=1e-5)
    state = _init[DISC](jax.random.PRNGKey(0))
    obs = np.ones((512, 3), np.float32)
    mask = np.tile(np.array([[False, True, False, True]]), (512, 1))
    actions, greedy = _masked_actions(state.actor_params, obs, jax.random.PRNGKey(1), mask)
    assert set(np.unique(actions)) <= {1, 3}
    assert set(np.unique(greedy)) <= {1, 3}


@partial(jax.jit, static_argnames=("obs_dim", "action_dim", "n", "discrete"))
def _batch(key, obs_dim=3, action_dim=1, n=4, discrete=0):
    k = jax.random.split(key, 4)
    action = (jax.random.randint(k[1], (n,), 0, discrete) if discrete
              else jax.random.uniform(k[1], (n, action_dim), minval=-1, maxval=1))
    mask = jnp.ones((n, discrete), bool).at[:, 0].set(False) if discrete else None
    return Batch(obs=jax.random.normal(k[0], (n, obs_dim)), action=action,
                 reward=jax.random.normal(k[2], (n,)),
                 next_obs=jax.random.normal(k[3], (n, obs_dim)),
                 terminated=jnp.array([0.0, 1.0, 0.0, 0.0])[:n], mask=mask, next_mask=mask)


@jax.jit
def _continuous_critic_by_hand(state, batch, key):
    """(critic loss, the same loss from its pieces, the loss with an L2 penalty)."""
    sac = CONT
    loss, _ = sac.critic_loss(state.critic_params, state, batch, key)
    mean, log_std = sac.actor.apply(state.actor_params, batch.next_obs)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    next_q = sac.critic.apply(state.target_critic_params,
                              jnp.concatenate([batch.next_obs, jnp.tanh(u)], -1))
    v = jnp.min(next_q, 0) - 0.2 * S.squashed_log_prob(u, mean, log_std)
    y = batch.reward + 0.99 * (1 - batch.terminated) * v
    q = sac.critic.apply(state.critic_params, jnp.concatenate([batch.obs, batch.action], -1))
    expected = 0.5 * jnp.mean((q[0] - y) ** 2) + 0.5 * jnp.mean((q[1] - y) ** 2)
    loss_l2, _ = CONT_L2.critic_loss(state.critic_params, state, batch, key)
    return loss, expected, loss_l2, S.l2_penalty(state.critic_params, 1e-2)


def test_critic_loss_is_the_composition_of_the_pieces():
    state = _init[CONT](jax.random.PRNGKey(0))
    batch = _batch(jax.random.PRNGKey(1))
    loss, expected, loss_l2, penalty = _continuous_critic_by_hand(state, batch,
                                                                  jax.random.PRNGKey(2))
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    np.testing.assert_allclose(loss_l2 - loss, penalty, rtol=1e-4)


def test_target_critics_move_by_polyak_every_interval():
    sac = CONT
    assert (sac.config.target_update_interval, sac.config.tau) == (5, 0.1)
    state = _init[sac](jax.random.PRNGKey(0))
    update = _update[sac]
    initial_target = state.target_critic_params
    for i in range(4):
        state, _ = update(state, _batch(jax.random.PRNGKey(10 + i)), jax.random.PRNGKey(i))
        jax.tree_util.tree_map(np.testing.assert_array_equal, state.target_critic_params,
                               initial_target)
    state, _ = update(state, _batch(jax.random.PRNGKey(20)), jax.random.PRNGKey(20))
    expected = jax.tree_util.tree_map(lambda t, c: 0.9 * np.asarray(t) + 0.1 * np.asarray(c),
                                      initial_target, state.critic_params)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6),
                           state.target_critic_params, expected)
    assert int(state.n_updates) == 5


@pytest.mark.parametrize("discrete", [0, 4])
def test_temperature_update_starts_at_0_2_and_follows_the_entropy(discrete):
    sac = DISC if discrete else CONT
    assert sac.config.learning_rate == 1e-3
    state = _init[sac](jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.exp(state.log_alpha), 0.2, rtol=1e-6)
    batch = _batch(jax.random.PRNGKey(1), discrete=discrete)
    new, info = _update[sac](state, batch, jax.random.PRNGKey(2))
    # Adam's first step has size lr, against the sign of the gradient -(log pi + target)
    entropy = float(info["losses/entropy"])
    target = float(np.mean(jax.jit(sac.target_entropy)(batch.mask)))
    step = float(new.log_alpha) - float(state.log_alpha)
    np.testing.assert_allclose(abs(step), 1e-3, rtol=1e-3)
    assert np.sign(step) == np.sign(target - entropy)
    assert all(np.isfinite(float(v)) for v in info.values())


def test_fixed_temperature_stays():
    state = _init[FIXED](jax.random.PRNGKey(0))
    new, _ = _update[FIXED](state, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    assert float(new.log_alpha) == float(state.log_alpha)


@jax.jit
def _discrete_critic_by_hand(state, batch, key):
    """(critic loss, the same loss from its pieces)."""
    sac = DISC
    loss, _ = sac.critic_loss(state.critic_params, state, batch, key)
    probs, logp = S.masked_log_softmax(sac.actor.apply(state.actor_params, batch.next_obs),
                                       batch.next_mask)
    next_q = sac.critic.apply(state.target_critic_params, batch.next_obs)
    v = S.soft_value_discrete(next_q, probs, logp, 0.2)
    y = batch.reward + 0.99 * (1 - batch.terminated) * v
    q = sac.critic.apply(state.critic_params, batch.obs)
    q_taken = q[:, jnp.arange(4), batch.action]
    return loss, S.critic_mse(q_taken, y)


def test_discrete_critic_uses_the_taken_action_and_masked_soft_value():
    state = _init[DISC](jax.random.PRNGKey(0))
    batch = _batch(jax.random.PRNGKey(1), discrete=4)
    loss, expected = _discrete_critic_by_hand(state, batch, jax.random.PRNGKey(2))
    np.testing.assert_allclose(loss, expected, rtol=1e-5)


def test_config_defaults_are_table_2():
    c = SACConfig()
    assert (c.learning_rate, c.l2, c.batch_size, c.buffer_size, c.gamma, c.tau,
            c.target_update_interval, c.hidden, c.init_alpha) == (
        3e-4, 1e-5, 64, 1_000_000, 0.99, 0.005, 5, (256, 256), 0.2)
