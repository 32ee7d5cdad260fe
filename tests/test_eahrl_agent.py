"""The proposed agent's pieces on constructed inputs: HLC transitions, masking, λ, HER."""

from __future__ import annotations

from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.decisions import STATION, decide, fresh_option, hlc_view
from eahrl.agents.eahrl.networks import (
    BUDGET_OBS,
    HLC_OBS,
    CandidateSAC,
    EnergyAwareSAC,
    budget_obs,
    make_agents,
    step_energy_from_obs,
)
from eahrl.agents.eahrl.options import OptionEnd, option_end
from eahrl.agents.eahrl.trainer import HierarchicalTrainer
from eahrl.agents.goal_conditioned import sample_llc
from eahrl.battery.cruise_power import cruise_power
from eahrl.bench.updates import random_batch
from eahrl.rl.buffer import HERConfig, Transition, buffer_add, buffer_init
from eahrl.rl.driver import LoopConfig
from eahrl.rl.sac import SAC, SACConfig
from eahrl.sim.core import reset, step
from eahrl.sim.goal_task import reached_scaled
from eahrl.sim.observations import N_CANDIDATES
from eahrl.sim.scenarios import Scenario

SMALL = SACConfig(hidden=(16, 16), buffer_size=2000, batch_size=8, learning_starts=0)
SCENARIO = Scenario(name="easy", n_obstacles=0, n_targets=2, payloads_g=(25.0, 25.0),
                    initial_charge=1.0)
PARAMS = SCENARIO.to_params()


def small_config(**kw) -> EAHRLConfig:
    return EAHRLConfig(llc=SMALL, hlc=SMALL, hlc_buffer_size=100, **kw)


def view(state, cfg: EAHRLConfig, margin_frac):
    """:func:`hlc_view` on ``PARAMS``, compiled once per setting (eagerly, its many small
    operations would each compile)."""
    return _view_program(cfg)(state, margin_frac)


@lru_cache
def _view_program(cfg: EAHRLConfig):
    energy = cruise_power(cfg.energy_source, PARAMS)  # a host-side table: built outside jit
    return jax.jit(lambda state, margin_frac: hlc_view(state, PARAMS, cfg, margin_frac, energy))


def test_candidate_scores_are_shared_and_order_free():
    sac = CandidateSAC(SMALL, obs_dim=HLC_OBS, n_actions=N_CANDIDATES)
    state = jax.jit(sac.init)(jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (HLC_OBS,))
    rows = obs[: N_CANDIDATES * 9].reshape(N_CANDIDATES, 9)
    swapped = jnp.concatenate([rows[jnp.array([1, 0, *range(2, N_CANDIDATES)])].reshape(-1),
                               obs[N_CANDIDATES * 9:]])
    # both orders through one program (eagerly, every layer's operations compile on their own)
    logits, logits_swapped = jax.jit(jax.vmap(sac.actor.apply, in_axes=(None, 0)))(
        state.actor_params, jnp.stack([obs, swapped]))
    np.testing.assert_allclose(logits_swapped[0], logits[1], rtol=1e-5)
    np.testing.assert_allclose(logits_swapped[1], logits[0], rtol=1e-5)
    q = jax.jit(sac.critic.apply)(state.critic_params, obs)
    assert q.shape == (2, N_CANDIDATES)
    assert budget_obs(obs, jnp.int32(3)).shape == (BUDGET_OBS,)


class _AllRowsSAC(CandidateSAC):
    """The same HLC with the core's critic loss: every candidate's row through the critics,
    the taken one's Q picked out."""

    def _q_taken(self, critic_params, obs, action):
        return SAC._q_taken(self, critic_params, obs, action)


def test_critic_on_the_taken_row_is_the_same_q_and_update_as_on_all_rows():
    taken = CandidateSAC(SMALL, obs_dim=HLC_OBS, n_actions=N_CANDIDATES)
    all_rows = _AllRowsSAC(SMALL, obs_dim=HLC_OBS, n_actions=N_CANDIDATES)
    state = jax.jit(all_rows.init)(jax.random.PRNGKey(0))
    batch = random_batch(all_rows, 8, jax.random.PRNGKey(1))

    @jax.jit
    def q_values(critic_params, batch):
        q_all = all_rows.critic.apply(critic_params, batch.obs)  # [2, B, K]
        return (q_all[:, jnp.arange(8), batch.action],
                all_rows._q_taken(critic_params, batch.obs, batch.action),
                taken._q_taken(critic_params, batch.obs, batch.action))

    picked, q_all_rows, q_taken = q_values(state.critic_params, batch)
    np.testing.assert_allclose(q_all_rows, picked, rtol=0, atol=0)
    np.testing.assert_allclose(q_taken, picked, rtol=1e-5, atol=1e-6)
    s_all, i_all = jax.jit(all_rows.update)(state, batch, jax.random.PRNGKey(2))
    s_taken, i_taken = jax.jit(taken.update)(state, batch, jax.random.PRNGKey(2))
    np.testing.assert_allclose(i_taken["losses/qf_loss"], i_all["losses/qf_loss"], rtol=1e-5)
    moved = jax.tree_util.tree_map(lambda a, b: float(jnp.max(jnp.abs(a - b))),
                                   s_all.critic_params, state.critic_params)
    assert max(jax.tree_util.tree_leaves(moved)) > 1e-5  # the update did move the critics
    for a, b in zip(jax.tree_util.tree_leaves(s_all), jax.tree_util.tree_leaves(s_taken),
                    strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)


@jax.jit
def _low_battery_state(frac):
    """Off the station (standing on it, the station is no choice), with ``frac`` of the
    charge."""
    _, state = reset(jax.random.PRNGKey(3), PARAMS)
    centre = jnp.full(2, PARAMS.area_m / 2)
    off = state.station + 30.0 * (centre - state.station) / jnp.linalg.norm(centre - state.station)
    return state.replace(battery_wh=jnp.float32(frac * PARAMS.battery_wh), position=off)


@pytest.fixture(scope="module")
def small_agents():
    """The agents of ``small_config()`` with fresh HLC and budget networks (initialised in
    one program: eagerly every layer's operations would compile on their own)."""
    agents = make_agents(small_config(), PARAMS)
    hlc, budget = jax.jit(lambda k0, k1: (agents.hlc.init(k0), agents.budget.init(k1)))(
        jax.random.PRNGKey(0), jax.random.PRNGKey(1))
    return agents, hlc, budget


@pytest.fixture(scope="module")
def decisions(small_agents):
    """The decisions of those agents in ``state``, one per key: one program for both tests."""
    agents, hlc, budget = small_agents
    cfg = small_config()

    @jax.jit
    def decide_each(state, keys, explore):
        return jax.vmap(lambda key: decide(agents, hlc.actor_params, budget.actor_params, key,
                                           state, PARAMS, cfg, False, 0.15, explore, False))(keys)

    return decide_each


def test_feasibility_masks_targets_beyond_the_battery_and_never_the_station(decisions):
    cfg = small_config()
    full = view(_low_battery_state(1.0), cfg, 0.15)
    assert bool(full.mask[0]) and bool(full.mask[1]) and bool(full.mask[STATION])
    low = view(_low_battery_state(0.02), cfg, 0.15)
    assert not bool(low.mask[0]) and not bool(low.mask[1]) and bool(low.mask[STATION])
    assert not bool(low.feasible[0])
    # padding slots are never choosable
    assert not bool(np.any(np.asarray(full.mask[2:STATION])))
    # the policy never picks a masked candidate, even exploring
    state = _low_battery_state(0.02)
    keys = jax.random.split(jax.random.PRNGKey(2), 64)
    for explore in (True, False):
        picks = decisions(state, keys, jnp.array(explore)).k
        assert set(np.asarray(picks).tolist()) == {STATION}
    # ablation: no predictor, no B_est column, no feasibility help
    blind = view(_low_battery_state(0.02), small_config(use_predictor=False), 0.15)
    assert bool(blind.mask[0]) and bool(blind.mask[1])
    rows = np.asarray(blind.obs[: N_CANDIDATES * 9]).reshape(N_CANDIDATES, 9)
    assert np.all(rows[:, 7:] == 0.0)


def _one_lane_step(trainer, lane, key, llc_actor, hlc_actor, budget_actor, switched,
                   margin_frac, explore_llc, explore_hlc):
    """One lane of the trainer's seed-level step, deciding on every step (the trainer decides
    only where an option ended): LLC act, sim step, rewards, option end, next decision."""
    lane, out = trainer._lane_advance(lane, key, llc_actor, explore_llc)
    next_d = trainer._decide(out["k_dec"], lane.env, hlc_actor, budget_actor, switched,
                             margin_frac, explore_hlc)
    return trainer._renew(lane, next_d, out["ended"]), trainer._with_next(out, next_d)


def test_hlc_transition_spans_the_option_with_discounted_reward_and_next_state():
    cfg = small_config(horizon=5)
    trainer = HierarchicalTrainer(cfg, SCENARIO, LoopConfig(chunk_steps=1))
    rs = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    lane_step = jax.jit(lambda *a: _one_lane_step(trainer, *a))
    sim_step = jax.jit(step, static_argnums=())
    lane = jax.tree_util.tree_map(lambda x: x[0], rs.lanes)
    # a target, so the option runs to the horizon (it cannot be reached in five steps)
    d = lane.decision.replace(k=jnp.int32(0), goal_xy=lane.env.targets[0])
    lane = lane.replace(decision=d, option=lane.option.replace(goal_xy=d.goal_xy,
                                                               goal_index=d.k))
    lane = lane.replace(option=lane.option.replace(budget_wh=jnp.float32(100.0)))
    args = (rs.llc.actor_params, rs.hlc.actor_params, rs.budget.actor_params, jnp.array(False),
            jnp.float32(0.15), jnp.array(False), jnp.array(False))
    start_env = lane.env
    actions, outs = [], []
    for i in range(cfg.horizon):
        lane, out = lane_step(lane, jax.random.PRNGKey(10 + i), *args)
        actions.append(out["llc"].action)
        outs.append(out)
    assert [bool(o["ended"]) for o in outs] == [False] * 4 + [True]
    # replay the same actions: the option's return is eq. 8 plus the decision terms at its end
    env, rewards = start_env, []
    for a in actions:
        _, env, r, *_ = sim_step(jax.random.PRNGKey(0), env, a, PARAMS)
        rewards.append(float(r))
    t = outs[-1]["hlc"]
    gamma = cfg.hlc.gamma
    summed = sum(gamma**i * r for i, r in enumerate(rewards))
    from eahrl.agents.rewards import hlc_reward

    r_dec = float(hlc_reward(
        cfg.rewards, chose_station=False, feasible=d.feasible, distance_m=d.distance_m,
        predicted_frac=d.need_frac, travelled_m=env.path_length_m - start_env.path_length_m,
        deliveries=0, mission_success=False, recharges_so_far=0,
        battery_frac=start_env.battery_wh / PARAMS.battery_wh))
    np.testing.assert_allclose(float(t.reward), summed + gamma**4 * r_dec, rtol=1e-5)
    np.testing.assert_allclose(float(t.done), 1.0 - gamma**5, rtol=1e-5)
    np.testing.assert_allclose(t.next_obs, view(env, cfg, 0.15).obs, atol=1e-5)
    np.testing.assert_allclose(t.obs, d.obs)
    assert int(t.k) == 0
    # the lane now flies the next option from where the last one ended
    assert int(lane.option.steps) == 0
    np.testing.assert_allclose(lane.env.position, env.position, atol=1e-5)


def test_an_option_ends_when_its_budget_is_spent(decisions):
    _, env = jax.jit(reset)(jax.random.PRNGKey(0), PARAMS)
    # the feasibility test's batch of 64 keys, so its program serves here too
    keys = jnp.broadcast_to(jax.random.PRNGKey(1), (64, 2))
    d = jax.tree_util.tree_map(lambda x: x[0], decisions(env, keys, jnp.array(True)))
    option = fresh_option(d, env)
    assert float(option.budget_wh) > 0.0  # the predictor's budget, at least an option of cruise
    end = option_end(option, reached_goal=False, collision=False, depleted=False,
                     energy_wh=option.start_energy_wh + option.budget_wh, mission_done=False,
                     horizon=20)
    assert int(end) == OptionEnd.BUDGET_SPENT


def _llc_input(speed_mps) -> jnp.ndarray:
    inp = jnp.zeros(16).at[3].set(speed_mps / PARAMS.max_speed_mps)
    return inp.at[-1].set(0.05)


ENERGY_SPEEDS = (2.0, 16.0)
ENERGY_LAMBDAS = (10.0, 0.0)


@pytest.fixture(scope="module")
def chosen_speed_changes() -> dict[tuple[float, float], float]:
    """The speed change the actor chooses after 300 steps on a constant critic, for every
    start speed and λ: one program trains all four actors side by side."""
    from eahrl.rl.sac import Batch

    def chosen_speed_change(speed, lam):
        # λ is traced, so it scales the energy cost: the loss still adds λ · energy, and one
        # program serves every λ
        sac = EnergyAwareSAC(SACConfig(hidden=(32, 32), init_alpha=0.01, l2=0.0), obs_dim=16,
                             action_dim=2, energy_cost=lambda o, a: lam * step_energy_from_obs(
                                 PARAMS, o, a), energy_lambda=1.0)
        state = sac.init(jax.random.PRNGKey(0))
        # the constructed critic: zero weights, so Q(s, a) = 0 for every action
        state = state.replace(critic_params=jax.tree_util.tree_map(jnp.zeros_like,
                                                                   state.critic_params))
        obs = jnp.broadcast_to(_llc_input(speed), (64, 16))
        batch = Batch(obs=obs, action=jnp.zeros((64, 2)), reward=jnp.zeros(64), next_obs=obs,
                      terminated=jnp.zeros(64))
        opt = optax.adam(3e-3)

        def one(carry, i):
            params, opt_state = carry
            grad = jax.grad(lambda p: sac.actor_loss(p, state, batch,
                                                     jax.random.PRNGKey(i))[0])(params)
            updates, opt_state = opt.update(grad, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), None

        params = state.actor_params
        (params, _), _ = jax.lax.scan(one, (params, opt.init(params)), jnp.arange(300))
        return sac.act(params, obs[:1], jax.random.PRNGKey(0), deterministic=True)[0, 0]

    cases = [(v, lam) for v in ENERGY_SPEEDS for lam in ENERGY_LAMBDAS]
    speeds, lams = (jnp.array(c, jnp.float32) for c in zip(*cases, strict=True))
    changes = jax.jit(jax.vmap(chosen_speed_change))(speeds, lams)
    return {c: float(x) for c, x in zip(cases, changes, strict=True)}


@pytest.mark.parametrize("speed", ENERGY_SPEEDS)
def test_energy_term_moves_the_speed_toward_the_energy_optimal_one(speed, chosen_speed_changes):
    """On a constant critic only entropy and λ·energy shape the actor: with λ the chosen
    speed change points at the minimum-power speed (below it: speed up; above: slow down)."""
    grid = jnp.linspace(0.0, 20.0, 201)
    power = jax.jit(jax.vmap(lambda v: step_energy_from_obs(PARAMS, _llc_input(0.0).at[3].set(
        v / PARAMS.max_speed_mps), jnp.zeros(2))))(grid)
    v_opt = float(grid[jnp.argmin(power)])
    assert 2.0 < v_opt < 16.0

    with_lambda = chosen_speed_changes[speed, 10.0]
    without = chosen_speed_changes[speed, 0.0]
    direction = np.sign(v_opt - speed)
    assert direction * with_lambda > 0.1  # a push toward the optimum
    assert direction * with_lambda > direction * without + 0.1


def test_failure_relabeling_of_a_crashed_option_makes_the_crash_point_the_goal():
    trainer = HierarchicalTrainer(small_config(her_strategies=("failure",), n_sampled_goal=1000),
                                  SCENARIO)
    goal = jnp.array([0.9, 0.9])
    positions = jnp.array([[0.1, 0.1], [0.12, 0.1], [0.14, 0.1]])

    def t(i, crash):
        p0 = positions[i - 1] if i else jnp.array([0.08, 0.1])
        return Transition(
            obs=jnp.zeros(17).at[0:2].set(p0), action=jnp.zeros(2), reward=jnp.float32(-1.0),
            next_obs=jnp.zeros(17).at[0:2].set(positions[i]), terminated=jnp.array(crash),
            truncated=jnp.array(False), success=jnp.array(False),
            achieved_goal=positions[i], goal=goal,
            extras={"p0": p0, "other": jnp.float32(-20.0 if crash else -0.05),
                    "crash": jnp.array(crash)})

    buf = buffer_init(100, 1, t(0, False))
    add = jax.jit(lambda buf, one: buffer_add(buf, one, 20, track_episodes=True))
    for i in range(3):
        buf = add(buf, jax.tree_util.tree_map(lambda x: x[None], t(i, i == 2)))
    batch = jax.jit(lambda buf, key: sample_llc(buf, key, 256, HERConfig(("failure",), 1000),
                                                trainer.reward_fn, PARAMS))(
        buf, jax.random.PRNGKey(0))
    # every sample's goal is now the crash point: the distance left after each step is that
    # step's distance to it, and only the crashing step reaches it
    left = np.asarray(batch.next_obs[:, 0])
    np.testing.assert_allclose(np.sort(np.unique(left.round(4))), [0.0, 0.02, 0.04], atol=1e-4)
    last = left < 1e-3
    terminated, rewards = np.asarray(batch.terminated), np.asarray(batch.reward)
    assert np.all(terminated[last] == 1.0) and np.all(terminated[~last] == 0.0)
    r_l1 = trainer.config.rewards.r_l1
    assert np.all(rewards[last] > r_l1 - 20.0 - 0.1)  # reach reward on top of the crash terms
    assert np.all(rewards[~last] < 0.5)  # earlier steps: progress and the step cost only
    hit = reached_scaled(PARAMS, positions[2:3], positions[2:3], positions[1:2])
    assert bool(hit[0])
