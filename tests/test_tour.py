"""The HLC's tour lookahead (beyond the paper): exact against brute force, and the
hierarchy trains and acts with the wider rows."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.agents.eahrl.config import EAHRLConfig
from eahrl.agents.eahrl.decisions import hlc_view
from eahrl.agents.eahrl.networks import HLC_OBS, hlc_obs_dim, make_agents
from eahrl.agents.eahrl.tour import energy_per_metre_wh, energy_to_go_wh
from eahrl.agents.eahrl.trainer import HierarchicalTrainer
from eahrl.battery.cruise_power import cruise_power
from eahrl.evaluation import evaluate
from eahrl.rl.driver import LoopConfig, select_parts
from eahrl.rl.sac import SACConfig
from eahrl.sim.core import reset
from eahrl.sim.scenarios import Scenario

SCENARIO = Scenario(name="five", n_obstacles=5, n_targets=5,
                    payloads_g=(75.0, 25.0, 50.0, 25.0, 75.0), initial_charge=1.0)
PARAMS = SCENARIO.to_params()
ENERGY = cruise_power("physics", PARAMS)
SMALL_LOOKAHEAD = EAHRLConfig(tour_lookahead=True, hlc=SACConfig(hidden=(16,), batch_size=8),
                              llc=SACConfig(hidden=(16,), batch_size=8, learning_starts=10,
                                            buffer_size=2000),
                              hlc_learning_starts=2, hlc_buffer_size=500, horizon=5,
                              energy_source="physics")
# Jitted once for the file: eager, each check compiles dozens of one-op programs.
_to_go = jax.jit(energy_to_go_wh, static_argnums=2)
_per_metre = jax.jit(lambda payload_kg: energy_per_metre_wh(ENERGY, 10.0, payload_kg))
_reset = jax.jit(lambda key: reset(key, PARAMS))
_hlc_view = jax.jit(lambda state, cfg, margin, energy: hlc_view(state, PARAMS, cfg, margin,
                                                                energy), static_argnums=1)


def _brute_force(state, first) -> float:
    """Least energy over every order that starts with ``first`` (a target slot or None for
    the station), legs priced per metre at the payload still aboard."""
    targets, pay = np.asarray(state.targets), np.asarray(state.payloads_kg)
    left = [i for i in range(len(pay)) if state.target_mask[i] and not state.served[i]]

    def per_metre(aboard):
        return float(_per_metre(jnp.float32(sum(pay[i] for i in aboard))))

    def cost(start, order):
        aboard, here, total = set(order), start, 0.0
        for i in order:
            total += np.linalg.norm(targets[i] - here) * per_metre(aboard)
            aboard.discard(i)
            here = targets[i]
        return total

    position, station = np.asarray(state.position), np.asarray(state.station)
    if first is None:
        return (np.linalg.norm(station - position) * per_metre(left)
                + min(cost(station, o) for o in itertools.permutations(left)))
    rest = [i for i in left if i != first]
    return min(cost(position, (first, *o)) for o in itertools.permutations(rest))


@pytest.mark.parametrize("seed", [0, 1])
def test_energy_to_go_is_the_best_order_for_each_first_choice(seed):
    _, state = _reset(jax.random.PRNGKey(seed))
    state = state.replace(position=state.position + jnp.array([120.0, 40.0]),
                          served=state.served.at[2].set(True))
    got = np.asarray(_to_go(state, ENERGY, 10.0))
    for k in range(SCENARIO.n_targets):
        expected = 0.0 if k == 2 else _brute_force(state, k)
        assert got[k] == pytest.approx(expected, rel=1e-4, abs=1e-6)
    assert got[5:-1].tolist() == [0.0] * 3  # empty slots
    assert got[-1] == pytest.approx(_brute_force(state, None), rel=1e-4)


def test_heavy_payloads_first_is_cheaper_at_equal_distance():
    """Two survivors at the same distance on opposite sides: dropping the heavy one first
    carries less mass over the long leg between them."""
    _, state = _reset(jax.random.PRNGKey(0))
    centre = jnp.array([200.0, 200.0])
    targets = state.targets.at[0].set(centre + jnp.array([50.0, 0.0])).at[1].set(
        centre - jnp.array([50.0, 0.0]))
    state = state.replace(position=centre, targets=targets,
                          target_mask=jnp.arange(8) < 2,
                          payloads_kg=state.payloads_kg.at[0].set(0.075).at[1].set(0.025))
    to_go = _to_go(state, ENERGY, 10.0)
    assert float(to_go[0]) < float(to_go[1])


def test_the_lookahead_widens_the_rows_and_the_hlc_acts_on_them():
    cfg = SMALL_LOOKAHEAD
    _, state = _reset(jax.random.PRNGKey(0))
    view = _hlc_view(state, cfg, jnp.float32(0.15), cruise_power(cfg.energy_source, PARAMS))
    assert view.obs.shape == (hlc_obs_dim(cfg),) and hlc_obs_dim(cfg) == HLC_OBS + 2 * 9
    rows = np.asarray(view.obs[: 9 * 11]).reshape(9, 11)
    valid = rows[:, 6] > 0  # the simulator's valid flag
    assert rows[valid, 10].min() == pytest.approx(0.0, abs=1e-6)  # the best candidate
    assert np.all(rows[valid, 10] >= 0.0) and np.all(rows[~valid, 9:] == 0.0)
    agents = make_agents(cfg, PARAMS)  # the HLC's networks take the wider rows
    hlc = jax.jit(agents.hlc.init)(jax.random.PRNGKey(1))
    act = jax.jit(agents.hlc.act, static_argnums=3)
    k = act(hlc.actor_params, view.obs, jax.random.PRNGKey(2), True, view.mask)
    assert bool(view.mask[int(k)])


@pytest.mark.slow
def test_the_hierarchy_trains_and_flies_with_the_lookahead():
    cfg = SMALL_LOOKAHEAD
    trainer = HierarchicalTrainer(cfg, SCENARIO, LoopConfig(chunk_steps=60))
    rs = jax.jit(trainer.run_chunk)(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
    assert int(rs.hlc_buffer.head) > 0
    assert rs.hlc_buffer.data.obs.shape[-1] == hlc_obs_dim(cfg)
    policy = trainer.policy(select_parts(rs, trainer.policy_parts))
    result = evaluate(policy, SCENARIO, episodes=2, seed=0)
    assert result["episodes"] == 2


def test_tour_prune_keeps_only_the_targets_near_the_best_tour_and_the_station():
    """With ``tour_prune`` the HLC's mask keeps the targets whose energy to go is within the
    tolerance of the best one's, and the station; without it, every served-free target."""
    _, state = _reset(jax.random.PRNGKey(3))
    margin = jnp.float32(0.15)
    base = EAHRLConfig(energy_source="physics")
    free = np.asarray(_hlc_view(state, base, margin, ENERGY).mask)
    to_go = np.asarray(_to_go(state, ENERGY, base.cruise_speed_mps))
    open_targets = free[:8]
    best = to_go[:8][open_targets].min()
    for tolerance in (0.001, 0.05, 0.5):
        cfg = EAHRLConfig(energy_source="physics", tour_prune=tolerance)
        mask = np.asarray(_hlc_view(state, cfg, margin, ENERGY).mask)
        near = open_targets & (to_go[:8] <= best * (1 + tolerance))
        assert mask[:8].tolist() == near.tolist()
        assert mask[8] == free[8]  # the station is the feasibility mask's alone
    strict = np.asarray(_hlc_view(state, EAHRLConfig(energy_source="physics", tour_prune=0.001),
                                margin, ENERGY).mask)
    assert strict[:8].sum() == 1 and open_targets.sum() > 1  # the test can tell them apart


def test_tour_prune_must_be_a_fraction():
    with pytest.raises(ValueError, match="tour_prune"):
        EAHRLConfig(tour_prune=-0.1)
