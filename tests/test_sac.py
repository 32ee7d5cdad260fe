"""The SAC core: losses on hand-computed inputs, squashing, masking, temperature and targets."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.rl import sac as S
from eahrl.rl.sac import SAC, Batch, SACConfig

TINY = SACConfig(hidden=(8, 8), batch_size=4, buffer_size=16, learning_rate=1e-2)


def test_td_target_bootstraps_only_when_not_terminated():
    reward = jnp.array([1.0, 1.0])
    terminated = jnp.array([0.0, 1.0])
    np.testing.assert_allclose(S.td_target(reward, terminated, jnp.array([2.0, 2.0]), 0.5),
                               [2.0, 1.0])


def test_soft_values_and_critic_mse_by_hand():
    q = jnp.array([[1.0, 3.0], [2.0, 1.0]])  # [critic, batch]
    logp = jnp.array([0.5, -1.0])
    np.testing.assert_allclose(S.soft_value_continuous(q, logp, 0.2), [1.0 - 0.1, 1.0 + 0.2])
    # discrete: 2 actions, batch 1
    qd = jnp.array([[[1.0, 4.0]], [[2.0, 3.0]]])
    probs = jnp.array([[0.25, 0.75]])
    logpd = jnp.log(probs)
    expected = 0.25 * (1.0 - 0.5 * np.log(0.25)) + 0.75 * (3.0 - 0.5 * np.log(0.75))
    np.testing.assert_allclose(S.soft_value_discrete(qd, probs, logpd, 0.5), [expected],
                               rtol=1e-6)
    target = jnp.array([0.0, 1.0])
    # critic 1 errors (1, 2), critic 2 errors (2, 0): 0.5 * (5/2) + 0.5 * (4/2)
    np.testing.assert_allclose(S.critic_mse(q, target), 0.5 * 2.5 + 0.5 * 2.0)


def test_actor_objectives_by_hand():
    q = jnp.array([[1.0, 3.0], [2.0, 1.0]])
    logp = jnp.array([0.5, -1.0])
    np.testing.assert_allclose(S.actor_objective_continuous(q, logp, 0.2),
                               np.mean([0.1 - 1.0, -0.2 - 1.0]), rtol=1e-6)
    qd = jnp.array([[[1.0, 4.0]], [[2.0, 3.0]]])
    probs = jnp.array([[0.25, 0.75]])
    expected = 0.25 * (0.5 * np.log(0.25) - 1.0) + 0.75 * (0.5 * np.log(0.75) - 3.0)
    np.testing.assert_allclose(S.actor_objective_discrete(qd, probs, jnp.log(probs), 0.5),
                               expected, rtol=1e-6)


def test_temperature_loss_value_and_direction():
    logp = jnp.array([1.0, 3.0])  # entropy -2, below a target of -1
    loss, grad = jax.value_and_grad(S.temperature_loss)(jnp.log(0.2), logp, -1.0)
    np.testing.assert_allclose(loss, -np.log(0.2) * 1.0, rtol=1e-6)
    assert grad < 0  # gradient descent raises alpha while the entropy is too low


def test_l2_penalty_counts_kernels_only():
    params = {"params": {"Dense_0": {"kernel": jnp.array([[1.0, 2.0]]), "bias": jnp.ones(2)}}}
    np.testing.assert_allclose(S.l2_penalty(params, 1e-5), 0.5 * 1e-5 * 5.0)


def test_squashing_correction_matches_the_change_of_variables():
    u = jnp.array([[-3.0], [-0.4], [0.0], [1.5], [6.0]])
    mean, log_std = jnp.zeros_like(u) + 0.3, jnp.zeros_like(u) - 0.5
    std = np.exp(-0.5)
    gauss = -0.5 * ((np.asarray(u) - 0.3) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    naive = (gauss - np.log(1 - np.tanh(np.asarray(u, np.float64)) ** 2))[:, 0]
    np.testing.assert_allclose(S.squashed_log_prob(u, mean, log_std), naive, rtol=1e-5)
    # finite where the naive form is not (tanh(u)^2 rounds to 1 in float32)
    assert np.isfinite(S.squashed_log_prob(jnp.array([[30.0]]), jnp.zeros((1, 1)),
                                           jnp.zeros((1, 1)))).all()


def test_squashed_density_integrates_to_one():
    # numerically: p(a) over a in (-1, 1) for one Gaussian integrates to 1
    a = np.linspace(-0.999999, 0.999999, 200001)
    u = np.arctanh(a)[:, None]
    logp = S.squashed_log_prob(jnp.asarray(u, jnp.float32), jnp.full_like(u, 0.5, np.float32),
                               jnp.full_like(u, -0.3, np.float32))
    assert abs(np.trapezoid(np.exp(np.asarray(logp, np.float64)), a) - 1.0) < 1e-3


def test_action_masking():
    logits = jnp.array([[5.0, 1.0, 0.0, 2.0]])
    mask = jnp.array([[False, True, True, False]])
    probs, logp = S.masked_log_softmax(logits, mask)
    assert probs[0, 0] == 0 and probs[0, 3] == 0 and logp[0, 0] == 0
    np.testing.assert_allclose(probs.sum(), 1.0, rtol=1e-6)
    np.testing.assert_allclose(probs[0, 1] / probs[0, 2], np.e, rtol=1e-5)
    sac = SAC(TINY, obs_dim=3, n_actions=4)
    state = sac.init(jax.random.PRNGKey(0))
    obs = jnp.ones((512, 3))
    mask = jnp.tile(jnp.array([[False, True, False, True]]), (512, 1))
    actions = sac.act(state.actor_params, obs, jax.random.PRNGKey(1), mask=mask)
    assert set(np.unique(actions)) <= {1, 3}
    greedy = sac.act(state.actor_params, obs, jax.random.PRNGKey(1), deterministic=True,
                     mask=mask)
    assert set(np.unique(greedy)) <= {1, 3}


def _batch(key, obs_dim=3, action_dim=1, n=4, discrete=0):
    k = jax.random.split(key, 4)
    action = (jax.random.randint(k[1], (n,), 0, discrete) if discrete
              else jax.random.uniform(k[1], (n, action_dim), minval=-1, maxval=1))
    mask = jnp.ones((n, discrete), bool).at[:, 0].set(False) if discrete else None
    return Batch(obs=jax.random.normal(k[0], (n, obs_dim)), action=action,
                 reward=jax.random.normal(k[2], (n,)),
                 next_obs=jax.random.normal(k[3], (n, obs_dim)),
                 terminated=jnp.array([0.0, 1.0, 0.0, 0.0])[:n], mask=mask, next_mask=mask)


def test_critic_loss_is_the_composition_of_the_pieces():
    cfg = SACConfig(hidden=(8,), l2=0.0)
    sac = SAC(cfg, obs_dim=3, action_dim=1)
    state = sac.init(jax.random.PRNGKey(0))
    batch = _batch(jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(2)
    loss, _ = sac.critic_loss(state.critic_params, state, batch, key)
    mean, log_std = sac.actor.apply(state.actor_params, batch.next_obs)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    next_q = sac.critic.apply(state.target_critic_params,
                              jnp.concatenate([batch.next_obs, jnp.tanh(u)], -1))
    v = jnp.min(next_q, 0) - 0.2 * S.squashed_log_prob(u, mean, log_std)
    y = batch.reward + 0.99 * (1 - batch.terminated) * v
    q = sac.critic.apply(state.critic_params, jnp.concatenate([batch.obs, batch.action], -1))
    expected = 0.5 * jnp.mean((q[0] - y) ** 2) + 0.5 * jnp.mean((q[1] - y) ** 2)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    cfg_l2 = SACConfig(hidden=(8,), l2=1e-2)
    loss_l2, _ = SAC(cfg_l2, 3, 1).critic_loss(state.critic_params, state, batch, key)
    np.testing.assert_allclose(loss_l2 - loss, S.l2_penalty(state.critic_params, 1e-2),
                               rtol=1e-4)


def test_target_critics_move_by_polyak_every_interval():
    cfg = SACConfig(hidden=(8,), target_update_interval=5, tau=0.1, learning_rate=1e-2)
    sac = SAC(cfg, obs_dim=3, action_dim=1)
    state = sac.init(jax.random.PRNGKey(0))
    update = jax.jit(sac.update)
    initial_target = state.target_critic_params
    for i in range(4):
        state, _ = update(state, _batch(jax.random.PRNGKey(10 + i)), jax.random.PRNGKey(i))
        jax.tree_util.tree_map(np.testing.assert_array_equal, state.target_critic_params,
                               initial_target)
    state, _ = update(state, _batch(jax.random.PRNGKey(20)), jax.random.PRNGKey(20))
    expected = jax.tree_util.tree_map(lambda t, c: 0.9 * t + 0.1 * c, initial_target,
                                      state.critic_params)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6),
                           state.target_critic_params, expected)
    assert int(state.n_updates) == 5


@pytest.mark.parametrize("discrete", [0, 4])
def test_temperature_update_starts_at_0_2_and_follows_the_entropy(discrete):
    cfg = SACConfig(hidden=(8,), learning_rate=1e-3)
    sac = SAC(cfg, obs_dim=3, n_actions=discrete) if discrete else SAC(cfg, 3, action_dim=1)
    state = sac.init(jax.random.PRNGKey(0))
    np.testing.assert_allclose(jnp.exp(state.log_alpha), 0.2, rtol=1e-6)
    batch = _batch(jax.random.PRNGKey(1), discrete=discrete)
    new, info = jax.jit(sac.update)(state, batch, jax.random.PRNGKey(2))
    # Adam's first step has size lr, against the sign of the gradient -(log pi + target)
    entropy = float(info["losses/entropy"])
    target = float(jnp.mean(sac.target_entropy(batch.mask)))
    step = float(new.log_alpha - state.log_alpha)
    np.testing.assert_allclose(abs(step), 1e-3, rtol=1e-3)
    assert np.sign(step) == np.sign(target - entropy)
    assert all(np.isfinite(float(v)) for v in info.values())


def test_fixed_temperature_stays():
    sac = SAC(SACConfig(hidden=(8,), autotune_alpha=False), 3, action_dim=1)
    state = sac.init(jax.random.PRNGKey(0))
    new, _ = jax.jit(sac.update)(state, _batch(jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    assert float(new.log_alpha) == float(state.log_alpha)


def test_discrete_critic_uses_the_taken_action_and_masked_soft_value():
    cfg = SACConfig(hidden=(8,), l2=0.0)
    sac = SAC(cfg, obs_dim=3, n_actions=4)
    state = sac.init(jax.random.PRNGKey(0))
    batch = _batch(jax.random.PRNGKey(1), discrete=4)
    loss, _ = sac.critic_loss(state.critic_params, state, batch, jax.random.PRNGKey(2))
    probs, logp = S.masked_log_softmax(sac.actor.apply(state.actor_params, batch.next_obs),
                                       batch.next_mask)
    next_q = sac.critic.apply(state.target_critic_params, batch.next_obs)
    v = S.soft_value_discrete(next_q, probs, logp, 0.2)
    y = batch.reward + 0.99 * (1 - batch.terminated) * v
    q = sac.critic.apply(state.critic_params, batch.obs)
    q_taken = q[:, jnp.arange(4), batch.action]
    np.testing.assert_allclose(loss, S.critic_mse(q_taken, y), rtol=1e-5)


def test_config_defaults_are_table_2():
    c = SACConfig()
    assert (c.learning_rate, c.l2, c.batch_size, c.buffer_size, c.gamma, c.tau,
            c.target_update_interval, c.hidden, c.init_alpha) == (
        3e-4, 1e-5, 64, 1_000_000, 0.99, 0.005, 5, (256, 256), 0.2)
