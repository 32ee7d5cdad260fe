"""Every loop's chunk skeleton and its update schedule; the single-level loop (rollout and SAC
updates fused in ``jit``, chunks by ``lax.scan``).

    trainer = make_train(SingleLevelConfig(SACConfig()), task, LoopConfig(n_envs=4))  # any Task
    state = trainer.init(key)                  # one seed; jax.vmap(trainer.init) for many
    state = trainer.run_chunk(state)           # chunk_steps environment steps + updates
    state = trainer.train(key, n_chunks)       # PureJaxRL style: the whole run in one jit

Each step of a chunk: observe every lane, act (uniform random before ``learning_starts``,
then a sample of the squashed Gaussian), step the environments, write the transitions to
the replay buffer (``terminated`` and ``truncated`` apart), reset the lanes that finished,
and run ``updates_per_step`` SAC updates on batches sampled (and hindsight-relabeled, when
the task has an HER config) from the buffer. Everything a run is made of lives in one
:class:`RunnerState` pytree (agent, buffer, environments, RNG key, counters, the chunk's
metric sums), so seeds are a ``vmap`` away and a checkpoint of that pytree resumes exactly.

:class:`ChunkedLoop` is the skeleton every algorithm's loop shares (the hierarchies' included:
:mod:`eahrl.agents.two_level`): an algorithm gives one environment step and declares its
:class:`Update` schedule; the loop gates, fuses and counts the updates.
:class:`SingleLevelTrainer` follows the driver's :class:`~eahrl.rl.driver.Trainer` protocol.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.policies import Policy
from eahrl.rl.buffer import ReplayBuffer, Transition, buffer_add, buffer_init, buffer_sample
from eahrl.rl.driver import LoopConfig, describe_run
from eahrl.rl.sac import SAC, SACConfig, SACState
from eahrl.rl.seed_axis import all_seeds, seed_cond
from eahrl.rl.task import Task
from eahrl.rl.xla_cpu import use_fixed_carry_threefry

LOSS_KEYS = ("losses/qf_loss", "losses/qf_values", "losses/actor_loss", "losses/alpha_loss",
             "losses/alpha", "losses/entropy")


@dataclass(frozen=True)
class Update:
    """One level's updates in a loop's schedule.

    The loop runs ``run(parts, state, key)`` on the state after an environment step, with
    ``parts`` the state's fields named in ``parts`` (what the update trains; the rest of the
    state is read only), and gets back the new parts and one value per name in ``losses``
    (summed into the chunk's ``losses``); ``counter`` is the field of the chunk sums that
    counts the level's updates (``repeats`` per run). The update runs once ``ready(state)``:
    the warm-up gate. A gate reads only what never decreases (steps, buffer heads), so it
    opens once and stays open; the loop relies on that. ``every=None``: at every vector step;
    a number: a periodic level, updated at the steps that are multiples of it (the loop's
    fast blocks are that long, the update at their last step).
    """

    level: str
    parts: tuple[str, ...]
    run: Callable[[tuple, Any, jax.Array], tuple[tuple, tuple]]
    losses: tuple[str, ...]
    counter: str
    ready: Callable[[Any], jax.Array]
    every: int | None = None
    repeats: int = 1


def after_warm_up(learning_starts: int, n_envs: int) -> Callable[[Any], jax.Array]:
    """The gate of a level that learns once ``learning_starts`` environment steps (all lanes)
    were taken: the same warm-up for every algorithm."""
    return lambda rs: rs.steps * n_envs >= learning_starts


class ChunkedLoop:
    """The chunk skeleton of every loop: ``chunk_steps`` steps, the chunk's metric sums
    restarted from ``_zero_chunk()``.

    A loop gives ``_env_step(rs)``: one vector step with every counter advanced but no update,
    and the keys of the step's updates, one per entry of its ``schedule`` (a tuple of
    :class:`Update`). The loop builds two ways to run the schedule. On the gated path each
    update sits behind a ``lax.cond`` on its gate and its period: that is ``_step``. On the
    CPU a ``cond`` whose branch holds an update costs about a fifth of the update itself,
    taken or not: its operands, the level's parameters and optimiser state, are copied in and
    out. Every gate opens once and stays open, so once every gate is open for the next
    ``fast_block_steps`` (the period of the periodic updates; 1 without) steps, and
    ``rs.steps`` is a multiple of that block, the chunk runs whole ``_fast_block``s: every
    update unconditional, the every-step ones at every step, the periodic ones at the block's
    last. It runs ``_step`` before the first
    such block and for the steps left over. Both paths compute the same updates in the same
    order, so a run's results are the same bit for bit (tests/test_fast_blocks.py).

    Several seeds vmapped (:func:`eahrl.rl.seed_axis.over_seeds`): a gate's ``cond`` runs its
    update once some seed's gate is open (the others keep their parts), and the chunk leaves
    the gated steps once every seed is ready for a block, so each ``while_loop``'s predicate is
    the same for all seeds and the loop stays a loop. A gate that reads per-seed counts
    (eahrl's and hac's upper buffers) thus opens at each seed's own step, as alone.

    The last step of a block is written out, not scanned, so that its every-step updates and
    the periodic ones share one computation and XLA runs them side by side (eahrl: ~3 % of a
    chunk on 2 cores). A loop with ``scan_whole_block`` scans every step of the block instead
    and runs the periodic updates after the scan (hac: with its upper update fused into the
    last step its runs with a period above 1 came out other in the last bits than its gated
    steps).
    """

    schedule: tuple[Update, ...] = ()
    scan_whole_block: bool = False
    fast_blocks: bool = True
    """False: every step behind its gates (the reference the fast blocks are checked on)."""

    def __init__(self):
        # the runtime's choice for every training program: JAX's Threefry on CPU without the
        # carry copies of its loop lowering, the same random bits (eahrl.rl.xla_cpu)
        use_fixed_carry_threefry()

    @property
    def fast_block_steps(self) -> int:
        if not self.fast_blocks or not self.schedule:
            return 0
        periods = {u.every for u in self.schedule if u.every is not None}
        if len(periods) > 1:
            raise ValueError(f"periodic updates of one loop share their period, got {periods}")
        return periods.pop() if periods else 1

    def _fast_ready(self, rs) -> jax.Array:
        """Every gate is open for the next block's steps (given ``rs.steps`` at its start)."""
        after = rs.replace(steps=rs.steps + 1)
        ready = jnp.array(True)
        for u in self.schedule:
            ready = ready & u.ready(after)
        return ready

    def _update(self, rs, u: Update, key, gated: bool):
        parts = tuple(getattr(rs, name) for name in u.parts)

        def run(parts):
            return u.run(parts, rs, key)

        if gated:
            on = u.ready(rs)
            if u.every is not None:
                on = on & (rs.steps % u.every == 0)
            zeros = tuple(jnp.float32(0.0) for _ in u.losses)
            parts, values = seed_cond(on, run, lambda parts: (parts, zeros), parts)
        else:
            parts, values = run(parts)
            on = jnp.array(True)
        sums = dict(rs.chunk.losses)
        for name, v in zip(u.losses, values, strict=True):
            sums[name] = sums[name] + v
        counted = getattr(rs.chunk, u.counter) + on.astype(jnp.int32) * u.repeats
        chunk = rs.chunk.replace(losses=sums, **{u.counter: counted})
        return rs.replace(chunk=chunk, **dict(zip(u.parts, parts, strict=True)))

    def _updates(self, rs, keys, gated: bool, every_step: bool = True, periodic: bool = True):
        """The schedule's updates after a step (those of every step, the periodic ones)."""
        for u, key in zip(self.schedule, keys, strict=True):
            if (every_step if u.every is None else periodic):
                rs = self._update(rs, u, key, gated)
        return rs

    def _step(self, rs, _):
        """One vector step, each update behind a ``cond`` on its schedule."""
        rs, keys = self._env_step(rs)
        return self._updates(rs, keys, gated=True), None

    def _fast_step(self, rs, _):
        """One vector step of a fast block, its every-step updates unconditional; also the
        keys of its periodic updates."""
        rs, keys = self._env_step(rs)
        periodic = tuple(k for u, k in zip(self.schedule, keys, strict=True)
                         if u.every is not None)
        return self._updates(rs, keys, gated=False, periodic=False), periodic

    def _fast_block(self, rs):
        """``fast_block_steps`` steps, every update unconditional, the periodic ones at the
        last."""
        block = self.fast_block_steps
        if self.scan_whole_block:
            rs, keys = jax.lax.scan(self._fast_step, rs, None, length=block)
            last = iter(k[-1] for k in keys)
            keys = tuple(None if u.every is None else next(last) for u in self.schedule)
            return self._updates(rs, keys, gated=False, every_step=False)
        if block > 1:
            rs, _ = jax.lax.scan(self._fast_step, rs, None, length=block - 1)
        rs, keys = self._env_step(rs)
        return self._updates(rs, keys, gated=False)

    def run_chunk(self, rs):
        """``chunk_steps`` steps; the chunk's metric sums start from zero."""
        rs = rs.replace(chunk=self._zero_chunk())
        total, block = self.chunk_steps, self.fast_block_steps
        if not block:
            rs, _ = jax.lax.scan(self._step, rs, None, length=total)
            return rs

        def one_step(carry):
            i, rs = carry
            return i + 1, self._step(rs, None)[0]

        def ready(rs):
            return all_seeds((rs.steps % block == 0) & self._fast_ready(rs))

        carry = jax.lax.while_loop(lambda c: (c[0] < total) & ~ready(c[1]), one_step,
                                   (jnp.int32(0), rs))
        carry = jax.lax.while_loop(lambda c: c[0] + block <= total,
                                   lambda c: (c[0] + block, self._fast_block(c[1])), carry)
        if total % block:  # a chunk that is not whole blocks ends one step at a time
            carry = jax.lax.while_loop(lambda c: c[0] < total, one_step, carry)
        return carry[1]

    def run_chunks(self, rs, n_chunks: int):
        """``n_chunks`` chunks from ``rs`` in one program (no metrics streamed)."""
        return jax.lax.fori_loop(0, n_chunks, lambda _, s: self.run_chunk(s), rs)

    def train(self, key: jax.Array, n_chunks: int):
        """The whole run in one program (no metrics streamed): for benchmarks and tests."""
        return self.run_chunks(self.init(key), n_chunks)


def zero_losses(keys) -> dict:
    # distinct arrays, not one shared zero: a donated state must not hold a buffer twice
    return {k: jnp.zeros((), jnp.float32) for k in keys}


def update_means(losses: dict, schedule: tuple[Update, ...], counts: dict[str, int]) -> dict:
    """Each level's chunk sums of losses over its number of updates (``counts``: by level)."""
    return {k: float(losses[k]) / counts[u.level] if counts[u.level] else float("nan")
            for u in schedule for k in u.losses}


# -- the single-level loop ----------------------------------------------------------------


@struct.dataclass
class ChunkMetrics:
    episodes: jax.Array
    successes: jax.Array
    return_sum: jax.Array
    length_sum: jax.Array
    updates: jax.Array
    losses: dict


@struct.dataclass
class RunnerState:
    agent: SACState
    buffer: ReplayBuffer
    env_state: Any
    key: jax.Array
    steps: jax.Array  # vectorised environment steps taken
    episodes: jax.Array  # episodes finished, all lanes
    successes: jax.Array
    ep_return: jax.Array  # [L] running return of each lane's episode
    ep_length: jax.Array  # [L]
    chunk: ChunkMetrics  # sums over the current chunk


def _zero_metrics() -> ChunkMetrics:
    return ChunkMetrics(episodes=jnp.int32(0), successes=jnp.int32(0),
                        return_sum=jnp.zeros((), jnp.float32),
                        length_sum=jnp.zeros((), jnp.float32), updates=jnp.int32(0),
                        losses=zero_losses(LOSS_KEYS))


COLUMNS = ("charts/episodes_in_chunk", "charts/episodic_return", "charts/episodic_length",
           "charts/success_rate", "charts/updates_in_chunk", *LOSS_KEYS)


@dataclass(frozen=True)
class SingleLevelConfig:
    """A single-level agent's settings: its SAC's hyperparameters (what a run is driven by
    is the :class:`~eahrl.rl.driver.LoopConfig`)."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyperparameters (paper Table 2 defaults)."""


class SingleLevelTrainer(ChunkedLoop):
    """One SAC agent on a :class:`~eahrl.rl.task.Task`, driven by ``loop``; ``config`` is the
    algorithm's settings (a :class:`SingleLevelConfig` or any with its SAC's in ``sac``)."""

    columns = COLUMNS
    policy_parts = ("agent.actor_params",)

    def __init__(self, config, task: Task, loop: LoopConfig | None = None,
                 algo: str | None = None):
        super().__init__()
        loop = loop or LoopConfig()
        self.config, self.task, self.loop = config, task, loop
        self.algo = algo or task.name.split("/", 1)[0]
        self.n_envs, self.chunk_steps = loop.n_envs, loop.chunk_steps
        sac_config = self.sac_config = config.sac
        self.sac = SAC(sac_config, obs_dim=task.obs_dim, action_dim=task.action_dim)
        n_updates = sac_config.updates_per_step
        self.schedule = (Update(
            level="sac", parts=("agent",), run=self._sac_updates, losses=LOSS_KEYS,
            counter="updates", ready=after_warm_up(sac_config.learning_starts, self.n_envs),
            repeats=n_updates),) if n_updates else ()

    @staticmethod
    def _zero_chunk() -> ChunkMetrics:
        return _zero_metrics()

    # -- state ----------------------------------------------------------------------------

    def _example_transition(self, env_state) -> Transition:
        obs, achieved, goal = self.task.observe(env_state)
        action = jnp.zeros(self.task.action_dim)
        example = Transition(obs=obs, action=action, reward=jnp.float32(0), next_obs=obs,
                             terminated=jnp.array(False), truncated=jnp.array(False),
                             success=jnp.array(False), achieved_goal=achieved, goal=goal)
        if self.task.store is None:
            return example
        # a step only for its shapes (the info the hook reads)
        next_state, _, _, _, info = self.task.step(jax.random.PRNGKey(0), env_state, action)
        return self.task.store(example, env_state, next_state, info)

    def init(self, key: jax.Array) -> RunnerState:
        n = self.n_envs
        k_agent, k_env, k_run = jax.random.split(key, 3)
        env_state = jax.vmap(self.task.reset)(jax.random.split(k_env, n))
        one = jax.tree_util.tree_map(lambda x: x[0], env_state)
        buffer = buffer_init(self.sac_config.buffer_size, n, self._example_transition(one))
        return RunnerState(
            agent=self.sac.init(k_agent), buffer=buffer, env_state=env_state, key=k_run,
            steps=jnp.int32(0), episodes=jnp.int32(0), successes=jnp.int32(0),
            ep_return=jnp.zeros(n, jnp.float32), ep_length=jnp.zeros(n, jnp.int32),
            chunk=_zero_metrics())

    # -- one step -------------------------------------------------------------------------

    def _sac_updates(self, parts, rs: RunnerState, key: jax.Array):
        """``updates_per_step`` SAC updates on batches of the buffer; the losses summed."""
        cfg, task, buffer = self.sac_config, self.task, rs.buffer

        def one(agent, key):
            k_sample, k_update = jax.random.split(key)
            if task.sample is not None:
                batch = task.sample(buffer, k_sample, cfg.batch_size)
            else:
                batch = buffer_sample(buffer, k_sample, cfg.batch_size, task.her,
                                      task.reward_fn, task.compose)
            agent, info = self.sac.update(agent, batch, k_update)
            return agent, {k: info[k] for k in LOSS_KEYS}

        agent, infos = jax.lax.scan(one, parts[0], jax.random.split(key, cfg.updates_per_step))
        return (agent,), tuple(jnp.sum(infos[k]) for k in LOSS_KEYS)

    def _env_step(self, rs: RunnerState):
        """One vector step: act, step, store, reset the lanes that finished, count."""
        cfg, task, n = self.sac_config, self.task, self.n_envs
        key, k_act, k_random, k_step, k_reset, k_update = jax.random.split(rs.key, 6)
        obs, _, goal = jax.vmap(task.observe)(rs.env_state)
        policy_action = self.sac.act(rs.agent.actor_params, task.compose(obs, goal), k_act)
        random_action = jax.random.uniform(k_random, (n, task.action_dim), minval=-1.0,
                                           maxval=1.0)
        # The warm-up counts environment steps (all lanes), the same for every algorithm.
        warming_up = rs.steps * n < cfg.learning_starts
        action = jnp.where(warming_up, random_action, policy_action)
        next_state, reward, terminated, truncated, info = jax.vmap(task.step)(
            jax.random.split(k_step, n), rs.env_state, action)
        next_obs, achieved, _ = jax.vmap(task.observe)(next_state)
        success = info["is_success"]
        stored = Transition(
            obs=obs, action=action, reward=reward, next_obs=next_obs, terminated=terminated,
            truncated=truncated, success=success, achieved_goal=achieved, goal=goal)
        if task.store is not None:
            stored = jax.vmap(task.store)(stored, rs.env_state, next_state, info)
        buffer = buffer_add(rs.buffer, stored, task.max_episode_steps,
                            track_episodes=task.her is not None)
        done = terminated | truncated
        env_state = task.autoreset(k_reset, next_state, done)

        ep_return = rs.ep_return + reward
        ep_length = rs.ep_length + 1
        finished = jnp.sum(done).astype(jnp.int32)
        won = jnp.sum(done & success).astype(jnp.int32)
        c = rs.chunk
        chunk = c.replace(
            episodes=c.episodes + finished, successes=c.successes + won,
            return_sum=c.return_sum + jnp.sum(jnp.where(done, ep_return, 0.0)),
            length_sum=c.length_sum + jnp.sum(jnp.where(done, ep_length, 0)).astype(jnp.float32))
        rs = RunnerState(
            agent=rs.agent, buffer=buffer, env_state=env_state, key=key, steps=rs.steps + 1,
            episodes=rs.episodes + finished, successes=rs.successes + won,
            ep_return=jnp.where(done, 0.0, ep_return), ep_length=jnp.where(done, 0, ep_length),
            chunk=chunk)
        return rs, (k_update,) if self.schedule else ()

    # -- the host side (rl/driver.py's Trainer protocol) ----------------------------------

    def metrics_row(self, state: RunnerState, i: int, chunk: ChunkMetrics) -> dict:
        return chunk_metrics_row(chunk)

    def evaluate(self, state: RunnerState, i: int) -> dict:
        if self.task.evaluate is None:
            return {}
        actor = jax.tree_util.tree_map(lambda x: x[i], state.agent.actor_params)
        return self.task.evaluate(self.sac, actor)

    def final_extras(self, state: RunnerState, i: int) -> dict:
        return {}

    def summary_header(self) -> dict:
        # the single-level runs' description of how they were driven (older runs hold it)
        train_config = {"sac": asdict(self.sac_config), "n_envs": self.n_envs,
                        "chunk_steps": self.chunk_steps}
        return {"task": self.task.name, "task_config": self.task.describe,
                "train_config": train_config}

    def describe(self) -> dict:
        scenario = (self.task.describe or {}).get("scenario")
        return describe_run(self.algo, scenario, self.config, self.loop)

    def policy(self, parts) -> Policy:
        if self.task.policy is None:
            raise ValueError(f"{self.task.name}: not a simulator task, so not an agent that "
                             "flies missions")
        return self.task.policy(self.sac, parts.agent.actor_params)


def make_train(config, task: Task, loop: LoopConfig | None = None,
               algo: str | None = None) -> SingleLevelTrainer:
    """The loop of ``task`` (``algo`` defaults to the task's name before its '/')."""
    return SingleLevelTrainer(config, task, loop, algo)


def chunk_metrics_row(chunk: ChunkMetrics) -> dict[str, float]:
    """Means over one chunk of one seed (host values)."""
    episodes = int(chunk.episodes)
    updates = int(chunk.updates)
    row = {
        "charts/episodes_in_chunk": episodes,
        "charts/episodic_return": float(chunk.return_sum) / episodes if episodes else float("nan"),
        "charts/episodic_length": float(chunk.length_sum) / episodes if episodes else float("nan"),
        "charts/success_rate": int(chunk.successes) / episodes if episodes else float("nan"),
        "charts/updates_in_chunk": updates,
    }
    for k in LOSS_KEYS:
        row[k] = float(chunk.losses[k]) / updates if updates else float("nan")
    return row
