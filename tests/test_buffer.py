"""The episode replay buffer: storage, terminated vs truncated, and hindsight relabeling."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.rl.buffer import (
    UNFINISHED,
    HERConfig,
    Transition,
    buffer_add,
    buffer_init,
    buffer_sample,
    buffer_size,
)

# Four episodes in one lane, by absolute index t:
#   A: 0..4 crash (terminated, no success)   -> failed
#   B: 5..9 time-out (truncated)             -> failed
#   C: 10..14 success (terminated)           -> not failed
#   D: 15..17 still running
ENDS = {4: "crash", 9: "timeout", 14: "success"}
EPISODE = [(0, 4), (5, 9), (10, 14), (15, 17)]


def _transition(t: int) -> Transition:
    kind = ENDS.get(t)
    # obs carries t; the achieved goal after step t is 100 + t; the stored goal is -1
    return Transition(obs=jnp.array([float(t)]), action=jnp.zeros(1), reward=jnp.float32(-1.0),
                      next_obs=jnp.array([float(t + 1)]),
                      terminated=jnp.array(kind in ("crash", "success")),
                      truncated=jnp.array(kind == "timeout"),
                      success=jnp.array(kind == "success"),
                      achieved_goal=jnp.array([100.0 + t]), goal=jnp.array([-1.0]))


_init = jax.jit(buffer_init, static_argnums=(0, 1))
_add = jax.jit(buffer_add, static_argnums=(2, 3))
_size = jax.jit(buffer_size)


@functools.cache
def _filled(capacity=64, upto=18):
    buf = _init(capacity, 1, _transition(0))
    for t in range(upto):
        tr = jax.tree_util.tree_map(lambda x: np.asarray(x)[None], _transition(t))
        buf = _add(buf, tr, 8, True)
    return buf


def _reward(achieved, goal, extras):
    return goal[..., 0] * 10.0  # recognisable: the recomputed reward names its goal


def _compose(obs, goal):
    return jnp.concatenate([obs, goal], axis=-1)


def _sample(buf, strategies, n=4096, seed=0):
    batch = buffer_sample(buf, jax.random.PRNGKey(seed), n, HERConfig(strategies, 4), _reward,
                          _compose)
    t = np.asarray(batch.obs[:, 0]).astype(int)
    goal = np.asarray(batch.obs[:, 1])
    return t, goal, batch


def _episode_of(t):
    return next((s, e) for s, e in EPISODE if s <= t <= e)


def test_episode_bookkeeping():
    buf = _filled()
    assert int(_size(buf)) == 18
    np.testing.assert_array_equal(np.asarray(buf.ep_start)[0, :18], [s for s, e in EPISODE
                                                          for _ in range(s, e + 1)])
    ends = np.asarray(buf.ep_end)[0, :18]
    np.testing.assert_array_equal(ends[:15], [e for s, e in EPISODE[:3] for _ in range(s, e + 1)])
    assert (ends[15:] == int(UNFINISHED)).all()


def test_time_outs_bootstrap_and_crashes_do_not():
    buf = _filled()
    batch = buffer_sample(buf, jax.random.PRNGKey(0), 4096)
    t = np.asarray(batch.obs[:, 0]).astype(int)
    term = np.asarray(batch.terminated)
    assert (term[t == 4] == 1).all() and (term[t == 14] == 1).all()
    assert (term[t == 9] == 0).all()  # the time-out stays bootstrapped
    assert (term[~np.isin(t, [4, 14])] == 0).all()
    np.testing.assert_array_equal(np.asarray(batch.next_obs[:, 0]), t + 1)


def test_future_goals_come_from_the_rest_of_the_episode_and_rewards_are_recomputed():
    t, goal, batch = _sample(_filled(), ("future",))
    relabeled = goal != -1
    assert 0.7 < relabeled.mean() < 0.9  # 1 - 1/(1 + 4) = 0.8
    for ti, gi in zip(t[relabeled], goal[relabeled], strict=True):
        source = int(gi) - 100
        _, end = _episode_of(ti)
        assert ti <= source <= end
    np.testing.assert_allclose(np.asarray(batch.reward)[relabeled], goal[relabeled] * 10.0)
    np.testing.assert_allclose(np.asarray(batch.reward)[~relabeled], -1.0)
    # every later step of the episode is drawn
    sources = {int(g) - 100 for ti, g in zip(t[relabeled], goal[relabeled], strict=True)
               if ti == 5}
    assert sources == set(range(5, 10))


def test_final_goal_is_the_last_achieved_goal_of_finished_episodes():
    t, goal, _ = _sample(_filled(), ("final",))
    for ti, gi in zip(t, goal, strict=True):
        start, end = _episode_of(ti)
        if ti >= 15:  # the running episode has no final goal yet
            assert gi == -1
        elif gi != -1:
            assert int(gi) - 100 == end


def test_episode_goals_span_the_whole_episode():
    t, goal, _ = _sample(_filled(), ("episode",))
    sources = {int(g) - 100 for ti, g in zip(t, goal, strict=True) if ti == 7 and g != -1}
    assert sources == set(range(5, 10))


def test_failure_relabels_crashes_and_time_outs_only():
    t, goal, _ = _sample(_filled(), ("failure",))
    for ti, gi in zip(t, goal, strict=True):
        start, end = _episode_of(ti)
        if start in (0, 5):  # crash, time-out: the point reached becomes the goal
            assert gi in (-1, 100 + end)
        else:  # success, or still running: the goal is kept
            assert gi == -1
    assert (goal[t <= 9] != -1).mean() > 0.7


def test_mixed_strategies_and_no_relabeling():
    t, goal, _ = _sample(_filled(), ("future", "failure"))
    assert (goal != -1).any()
    batch = buffer_sample(_filled(), jax.random.PRNGKey(0), 4096, HERConfig(("future",), 0),
                          _reward, _compose)
    assert (np.asarray(batch.obs[:, 1]) == -1).all()


def test_ring_wraps_and_keeps_episode_ranges_valid():
    buf = _filled(capacity=8, upto=18)  # holds t = 10..17
    t, goal, _ = _sample(buf, ("episode",))
    assert t.min() >= 10 and t.max() <= 17
    for ti, gi in zip(t, goal, strict=True):
        if gi != -1:
            start, end = _episode_of(ti)
            assert max(start, 10) <= int(gi) - 100 <= min(end, 17)


def test_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="known"):
        HERConfig(("nearest",))


def test_lanes_keep_their_episodes_apart():
    buf = _init(32, 2, _transition(0))
    for t in range(6):
        a, b = _transition(t), _transition(t + 3)  # lane 1 ends an episode at its step 1
        tr = jax.tree_util.tree_map(lambda x, y: np.stack([x, y]), a, b)
        buf = _add(buf, tr, 8, True)
    ep_start, ep_end = np.asarray(buf.ep_start), np.asarray(buf.ep_end)
    assert int(ep_end[0, 4]) == 4  # lane 0: t = 4 crash
    assert int(ep_end[1, 1]) == 1  # lane 1 ended at its own index 1 (t = 4)
    assert int(ep_start[1, 3]) == 2
