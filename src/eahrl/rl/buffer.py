"""A JAX replay buffer over whole episodes (or options), with hindsight relabeling at sample time.

    buf = buffer_init(capacity, n_lanes, example_transition)
    buf = buffer_add(buf, transitions, max_episode_steps)        # one step of every lane
    batch = buffer_sample(buf, key, batch_size, her, reward_fn, compose)

Each lane (one environment of a vectorised seed) writes its own ring of ``capacity // n_lanes``
slots, so an episode's transitions are contiguous in its lane and "the rest of the episode"
is an index range. Every transition records where its episode started and, once it has ended,
where it ended (written back over the episode's window when the episode finishes), so at
sample time each strategy picks its goal by index arithmetic alone:

- ``future``: the goal achieved at a uniformly drawn step of the same episode, at or after
  the sampled one (Andrychowicz et al. 2017);
- ``final``: the goal achieved at the episode's last step (finished episodes only);
- ``episode``: the goal achieved at any step of the episode still in the buffer;
- ``failure``: paper 4.4: in an episode that ended in a crash, battery depletion or a
  time-out, the point the drone reached at the end becomes the goal (others keep theirs).

A sampled transition is relabeled with probability ``1 - 1 / (1 + n_sampled_goal)`` (four
relabeled per real one, as SB3's ``n_sampled_goal=4``), its reward recomputed by the
environment's ``reward_fn(achieved_goal, goal, extras)``. ``terminated`` (a crash or mission
success: no bootstrap) and ``truncated`` (a time-out: bootstrap) are stored apart; only
``terminated`` reaches the TD target.

Why not flashbax: its flat buffer forgets episode boundaries and its trajectory buffer
samples fixed-length windows; hindsight goals need (sampled step, some later step of the
same episode) pairs with per-episode end points, which is the bookkeeping below; storing it
beside a flashbax buffer would duplicate its ring logic rather than reuse it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.rl.sac import Batch
from eahrl.rl.seed_axis import seed_cond

STRATEGIES = ("future", "final", "episode", "failure")
UNFINISHED = jnp.iinfo(jnp.int32).max  # episode end not known yet


@dataclass(frozen=True)
class HERConfig:
    """Hindsight relabeling at sample time."""

    strategies: tuple[str, ...] = ("future",)
    """Strategies, drawn uniformly per relabeled sample: future, final, episode, failure."""
    n_sampled_goal: int = 4
    """Relabeled samples per real one: a sample is relabeled with prob 1 - 1/(1 + n)."""

    def __post_init__(self):
        unknown = [s for s in self.strategies if s not in STRATEGIES]
        if unknown or not self.strategies:
            raise ValueError(f"HER strategies: {unknown or 'none'} "
                             f"(known: {', '.join(STRATEGIES)})")
        if self.n_sampled_goal < 0:
            raise ValueError("n_sampled_goal must be >= 0")

    @property
    def relabel_prob(self) -> float:
        return 1.0 - 1.0 / (1.0 + self.n_sampled_goal)


@struct.dataclass
class Transition:
    """One step of one lane. ``obs``/``next_obs`` are goal-free; ``compose`` adds the goal."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    success: jax.Array  # the episode ended in success at this step (for ``failure``)
    achieved_goal: jax.Array  # goal achieved after the step: the relabeling source, [G]
    goal: jax.Array  # goal the step was taken toward, [G] (G = 0 without goals)
    extras: Any = None  # anything else the reward or the agent needs (action masks, ...)


@struct.dataclass
class ReplayBuffer:
    data: Transition  # leaves [L, C, ...]
    ep_start: jax.Array  # [L, C] absolute lane index of the first step of the episode
    ep_end: jax.Array  # [L, C] absolute lane index of its last step, UNFINISHED until known
    lane_start: jax.Array  # [L] absolute index where each lane's running episode began
    head: jax.Array  # transitions written per lane so far


def buffer_init(capacity: int, n_lanes: int, example: Transition,
                lane_heads: bool = False) -> ReplayBuffer:
    """An empty buffer of ``capacity`` transitions (split over lanes) shaped like ``example``.

    ``lane_heads``: every lane keeps its own write count, so :func:`buffer_add` can write
    some lanes and not others (``write``): for transitions that end at different steps in
    different lanes, as HAC's subgoal windows do. Otherwise all lanes write every step.
    """
    per_lane = capacity // n_lanes
    if per_lane < 1:
        raise ValueError(f"buffer capacity {capacity} is smaller than the {n_lanes} lanes")
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((n_lanes, per_lane) + jnp.shape(x), jnp.asarray(x).dtype), example)
    return ReplayBuffer(
        data=data,
        ep_start=jnp.zeros((n_lanes, per_lane), jnp.int32),
        ep_end=jnp.full((n_lanes, per_lane), UNFINISHED, jnp.int32),
        lane_start=jnp.zeros(n_lanes, jnp.int32),
        head=jnp.zeros(n_lanes, jnp.int32) if lane_heads else jnp.int32(0))


def lane_head(buffer: ReplayBuffer, lane: jax.Array) -> jax.Array:
    """Transitions written so far to each of the lanes ``lane``."""
    return buffer.head[lane] if buffer.head.ndim else buffer.head


def capacity_per_lane(buffer: ReplayBuffer) -> int:
    return buffer.ep_start.shape[1]


def buffer_add(buffer: ReplayBuffer, transitions: Transition, max_episode_steps: int,
               track_episodes: bool = True, write: jax.Array | None = None) -> ReplayBuffer:
    """Append one transition per lane (leaves [L, ...]), or only in the lanes where ``write``
    ([L] bool) is set (a buffer with ``lane_heads``).

    With ``track_episodes`` the end of a finished episode is written back over the window of
    ``max_episode_steps`` slots from its start, so later samples can find it; without it
    (plain SAC) only the ring is written.
    """
    if buffer.head.ndim:
        return _add_lanes(buffer, transitions, max_episode_steps, track_episodes, write)
    if write is not None:
        raise ValueError("buffer_add(write=...) needs a buffer made with lane_heads=True")
    cap = capacity_per_lane(buffer)
    slot = buffer.head % cap
    data = jax.tree_util.tree_map(lambda d, x: d.at[:, slot].set(x), buffer.data, transitions)
    ep_start = buffer.ep_start.at[:, slot].set(buffer.lane_start)
    ep_end = buffer.ep_end.at[:, slot].set(UNFINISHED)
    done = transitions.terminated | transitions.truncated
    if track_episodes:
        ep_end = _write_episode_ends(ep_end, buffer.lane_start, done, buffer.head,
                                     max_episode_steps)
    lane_start = jnp.where(done, buffer.head + 1, buffer.lane_start)
    return ReplayBuffer(data=data, ep_start=ep_start, ep_end=ep_end, lane_start=lane_start,
                        head=buffer.head + 1)


def _write_episode_ends(ep_end, lane_start, done, head, max_episode_steps: int):
    """``ep_end`` with each finished lane's end index (``head``: scalar, or [L] per lane)
    written over the window of ``max_episode_steps`` slots from its episode's start."""
    cap = ep_end.shape[1]
    head = jnp.reshape(head, (-1, 1))  # [1, 1] or [L, 1]
    absolute = lane_start[:, None] + jnp.arange(min(max_episode_steps, cap))[None]  # [L, W]
    write = done[:, None] & (absolute <= head)
    slots = absolute % cap
    old = jnp.take_along_axis(ep_end, slots, axis=1)
    new = jnp.where(write, head, old)
    return jax.vmap(lambda row, s, v: row.at[s].set(v))(ep_end, slots, new)


def _add_lanes(buffer: ReplayBuffer, transitions: Transition, max_episode_steps: int,
               track_episodes: bool, write: jax.Array | None) -> ReplayBuffer:
    """:func:`buffer_add` with a write count per lane."""
    cap = capacity_per_lane(buffer)
    n_lanes = buffer.ep_start.shape[0]
    write = jnp.ones(n_lanes, bool) if write is None else write
    rows = jnp.arange(n_lanes)
    slot = jnp.where(write, buffer.head % cap, cap)  # out of range: dropped
    data = jax.tree_util.tree_map(lambda d, x: d.at[rows, slot].set(x, mode="drop"),
                                  buffer.data, transitions)
    ep_start = buffer.ep_start.at[rows, slot].set(buffer.lane_start, mode="drop")
    ep_end = buffer.ep_end.at[rows, slot].set(UNFINISHED, mode="drop")
    done = write & (transitions.terminated | transitions.truncated)
    if track_episodes:
        ep_end = _write_episode_ends(ep_end, buffer.lane_start, done, buffer.head,
                                     max_episode_steps)
    lane_start = jnp.where(done, buffer.head + 1, buffer.lane_start)
    return ReplayBuffer(data=data, ep_start=ep_start, ep_end=ep_end, lane_start=lane_start,
                        head=buffer.head + write.astype(jnp.int32))


def buffer_size(buffer: ReplayBuffer) -> jax.Array:
    """Transitions held (all lanes)."""
    if buffer.head.ndim:
        return jnp.sum(jnp.minimum(buffer.head, capacity_per_lane(buffer)))
    return jnp.minimum(buffer.head, capacity_per_lane(buffer)) * buffer.ep_start.shape[0]


def _identity_compose(obs, goal):
    return obs


def relabel_goals(buffer: ReplayBuffer, key: jax.Array, lane: jax.Array, t: jax.Array,
                  her: HERConfig) -> tuple[jax.Array, jax.Array]:
    """(goals, relabeled) for the samples at absolute lane indices ``t`` of lanes ``lane``."""
    cap = capacity_per_lane(buffer)
    d = buffer.data
    slot = t % cap
    head = lane_head(buffer, lane)
    oldest = jnp.maximum(head - cap, 0)
    start = jnp.maximum(buffer.ep_start[lane, slot], oldest)
    stored_end = buffer.ep_end[lane, slot]
    finished = stored_end != UNFINISHED
    end = jnp.where(finished, stored_end, head - 1)
    k_which, k_strategy, k_future, k_episode = jax.random.split(key, 4)
    n = t.shape[0]
    u_future = jax.random.uniform(k_future, (n,))
    u_episode = jax.random.uniform(k_episode, (n,))
    future = t + jnp.floor(u_future * (end - t + 1)).astype(jnp.int32)
    future = jnp.minimum(future, end)
    anywhere = start + jnp.floor(u_episode * (end - start + 1)).astype(jnp.int32)
    anywhere = jnp.minimum(anywhere, end)
    end_slot = end % cap
    failed = finished & ((d.terminated[lane, end_slot] & ~d.success[lane, end_slot])
                         | d.truncated[lane, end_slot])
    # index of the goal source per strategy, and whether the strategy applies to the sample
    sources = {
        "future": (future, jnp.ones(n, bool)),
        "final": (end, finished),
        "episode": (anywhere, jnp.ones(n, bool)),
        "failure": (end, failed),
    }
    choice = jax.random.randint(k_strategy, (n,), 0, len(her.strategies))
    source = jnp.zeros(n, jnp.int32)
    applies = jnp.zeros(n, bool)
    for i, name in enumerate(her.strategies):
        index, ok = sources[name]
        source = jnp.where(choice == i, index, source)
        applies = jnp.where(choice == i, ok, applies)
    relabeled = applies & (jax.random.uniform(k_which, (n,)) < her.relabel_prob)
    new_goal = d.achieved_goal[lane, source % cap]
    goals = jnp.where(relabeled[:, None], new_goal, d.goal[lane, slot])
    return goals, relabeled


def sample_rows(buffer: ReplayBuffer, key: jax.Array, batch_size: int,
                her: HERConfig | None = None) -> tuple[Transition, jax.Array, jax.Array | None]:
    """(rows, goals, relabeled) of a uniform batch: the stored transitions, their goals
    (relabeled where ``her`` says; ``relabeled`` is None without it). Only reads and integer
    work, behind a fence (:func:`fenced_read`); the rewards are the caller's."""

    def read(buffer, key):
        cap = capacity_per_lane(buffer)
        n_lanes = buffer.ep_start.shape[0]
        k_lane, k_t, k_her = jax.random.split(key, 3)
        if n_lanes == 1:  # the same zeros randint would give, without hashing for them
            lane = jnp.zeros(batch_size, jnp.int32)
        else:
            lane = jax.random.randint(k_lane, (batch_size,), 0, n_lanes)
        head = lane_head(buffer, lane)
        t = jax.random.randint(k_t, (batch_size,), jnp.maximum(head - cap, 0),
                               jnp.maximum(head, 1))
        rows = jax.tree_util.tree_map(lambda x: x[lane, t % cap], buffer.data)
        if her is None:
            return rows, rows.goal, None
        goal, relabeled = relabel_goals(buffer, k_her, lane, t, her)
        return rows, goal, relabeled

    return fenced_read(read, buffer, key)


def fenced_read(read, buffer, *args):
    """``read(buffer, *args)`` behind a ``lax.cond`` on the buffer holding anything.

    Why: a step that writes to a loop-carried buffer and then samples from it, with no
    ``cond`` around the sampling (:class:`eahrl.rl.loop.ChunkedLoop`'s fast blocks), lets
    XLA's CPU compiler fuse the write into the gather; the fused gather then reads the buffer
    as it was before the write, so the in-place write needs a copy of every buffer it
    touches, every step (a 1,000,000-row buffer: some 50 ms). A ``cond`` is a fusion boundary
    (an optimisation barrier is not: the CPU pipeline removes them before fusing); its
    operands are only read, so nothing is copied. Keep float arithmetic out of ``read``:
    computed inside the fence it fuses differently, and its results change in the last bit.
    An empty buffer reads zeros, which no caller samples. Several seeds vmapped keep the fence
    a ``cond`` (:func:`~eahrl.rl.seed_axis.seed_cond`): as a select it fences nothing.
    """
    def empty(buffer, *args):
        return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                      jax.eval_shape(read, buffer, *args))

    return seed_cond(jnp.sum(buffer.head) > 0, read, empty, buffer, *args)


def buffer_sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int,
                  her: HERConfig | None = None,
                  reward_fn: Callable[[jax.Array, jax.Array, Any], jax.Array] | None = None,
                  compose: Callable[[jax.Array, jax.Array], jax.Array] = _identity_compose,
                  mask_fn: Callable[[Any], tuple[jax.Array, jax.Array]] | None = None,
                  ) -> Batch:
    """A uniform batch of stored transitions, goals relabeled when ``her`` is given.

    ``compose(obs, goal)`` builds the network input from the goal-free observation and the
    (possibly relabeled) goal; ``reward_fn(achieved_goal, goal, extras)`` recomputes the
    reward of relabeled samples; ``mask_fn(extras) -> (mask, next_mask)`` hands action
    masks to a categorical head.
    """
    if her is not None and reward_fn is None:
        raise ValueError("hindsight relabeling needs the environment's reward_fn")
    sample, goal, relabeled = sample_rows(buffer, key, batch_size, her)
    reward = sample.reward
    if her is not None:
        recomputed = reward_fn(sample.achieved_goal, goal, sample.extras)
        reward = jnp.where(relabeled, recomputed, reward)
    mask = next_mask = None
    if mask_fn is not None:
        mask, next_mask = mask_fn(sample.extras)
    return Batch(obs=compose(sample.obs, goal), action=sample.action, reward=reward,
                 next_obs=compose(sample.next_obs, goal),
                 terminated=sample.terminated.astype(jnp.float32), mask=mask,
                 next_mask=next_mask)


# ---------------------------------------------------------------------------------------------
# A plain uniform ring, for transitions that need no episode bookkeeping (option-level ones)


@struct.dataclass
class Ring:
    """A uniform replay ring that only takes the lanes whose ``write`` flag is set."""

    data: Any  # a pytree of transitions, leaves [C, ...]
    head: jax.Array  # transitions written so far


def _ring_capacity(ring: Ring) -> int:
    return jax.tree_util.tree_leaves(ring.data)[0].shape[0]


def ring_init(capacity: int, example: Any) -> Ring:
    return Ring(data=jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example),
        head=jnp.int32(0))


def ring_add(ring: Ring, items: Any, write: jax.Array) -> Ring:
    capacity = _ring_capacity(ring)
    position = ring.head + jnp.cumsum(write) - 1
    index = jnp.where(write, position % capacity, capacity)  # out of range: dropped
    data = jax.tree_util.tree_map(lambda d, x: d.at[index].set(x, mode="drop"), ring.data, items)
    return Ring(data=data, head=ring.head + jnp.sum(write).astype(jnp.int32))


def ring_sample(ring: Ring, key, batch_size: int) -> Any:
    capacity = _ring_capacity(ring)
    index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(
        jnp.minimum(ring.head, capacity), 1))
    return jax.tree_util.tree_map(lambda x: x[index], ring.data)
