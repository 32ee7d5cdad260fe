"""The single-level training loop: rollout and SAC updates fused in ``jit``, chunks by ``lax.scan``.

    trainer = make_train(TrainConfig(sac=SACConfig()), task)   # any Task: sac, sac_her, toys
    state = trainer.init(key)                  # one seed; jax.vmap(trainer.init) for many
    state = trainer.run_chunk(state)           # chunk_steps environment steps + updates
    state = trainer.train(key)                 # PureJaxRL style: the whole run in one jit

Each step of a chunk: observe every lane, act (uniform random before ``learning_starts``,
then a sample of the squashed Gaussian), step the environments, write the transitions to
the replay buffer (``terminated`` and ``truncated`` apart), reset the lanes that finished,
and run ``updates_per_step`` SAC updates on batches sampled (and hindsight-relabeled, when
the task has an HER config) from the buffer. Everything a run is made of lives in one
:class:`RunnerState` pytree (agent, buffer, environments, RNG key, counters, the chunk's
metric sums), so seeds are a ``vmap`` away and a checkpoint of that pytree resumes exactly.

:class:`Trainer` is also what :func:`eahrl.rl.driver.run_training` drives (the driver's
``Trainer`` protocol); :class:`ChunkedLoop` is the chunk skeleton every algorithm's loop
shares (the hierarchical agents' loops included).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.policies import Policy
from eahrl.rl.buffer import ReplayBuffer, Transition, buffer_add, buffer_init, buffer_sample
from eahrl.rl.sac import SAC, SACConfig, SACState
from eahrl.rl.task import Task

LOSS_KEYS = ("losses/qf_loss", "losses/qf_values", "losses/actor_loss", "losses/alpha_loss",
             "losses/alpha", "losses/entropy")


@dataclass(frozen=True)
class TrainConfig:
    """How a run is driven; the agent's hyperparameters are in ``sac``."""

    sac: SACConfig = field(default_factory=SACConfig)
    """SAC hyperparameters (paper Table 2 defaults)."""
    n_envs: int = 1
    """Environments stepped together per seed (lanes); one update per step is per seed."""
    chunk_steps: int = 1000
    """Environment steps per jitted chunk; metrics, evaluations and checkpoints happen between."""

    def __post_init__(self):
        if self.n_envs < 1 or self.chunk_steps < 1:
            raise ValueError("n_envs and chunk_steps must be at least 1")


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
    # distinct arrays, not one shared zero: a donated state must not hold a buffer twice
    return ChunkMetrics(episodes=jnp.int32(0), successes=jnp.int32(0),
                        return_sum=jnp.zeros((), jnp.float32),
                        length_sum=jnp.zeros((), jnp.float32), updates=jnp.int32(0),
                        losses={k: jnp.zeros((), jnp.float32) for k in LOSS_KEYS})


@struct.dataclass
class MissionCounts:
    """A chunk's sums over the missions that ended in it (the hierarchies' loops)."""

    episodes: jax.Array
    successes: jax.Array
    collisions: jax.Array
    depletions: jax.Array
    return_sum: jax.Array
    length_sum: jax.Array

    @staticmethod
    def zero() -> MissionCounts:
        z = lambda: jnp.zeros((), jnp.int32)  # noqa: E731 - distinct arrays (donation-safe)
        return MissionCounts(episodes=z(), successes=z(), collisions=z(), depletions=z(),
                             return_sum=jnp.zeros((), jnp.float32),
                             length_sum=jnp.zeros((), jnp.float32))

    def add(self, episodes, successes, collisions, depletions, returns, lengths):
        """The counts with one step's increments added."""
        return MissionCounts(episodes=self.episodes + episodes,
                             successes=self.successes + successes,
                             collisions=self.collisions + collisions,
                             depletions=self.depletions + depletions,
                             return_sum=self.return_sum + returns,
                             length_sum=self.length_sum + lengths)


def zero_sums(cls, loss_keys, *counters: str):
    """A hierarchy's chunk sums ``cls`` at zero: its ``missions``, the named int counters and
    a ``losses`` dict (distinct arrays, not one shared zero: a donated state must not hold a
    buffer twice)."""
    return cls(missions=MissionCounts.zero(),
               losses={k: jnp.zeros((), jnp.float32) for k in loss_keys},
               **{name: jnp.zeros((), jnp.int32) for name in counters})


def mission_row(counts: MissionCounts) -> dict:
    """Per-episode means of a chunk's mission counts (host values)."""
    episodes = int(counts.episodes)

    def per_episode(x):
        return float(x) / episodes if episodes else float("nan")

    return {"charts/episodes_in_chunk": episodes,
            "charts/episodic_return": per_episode(counts.return_sum),
            "charts/episodic_length": per_episode(counts.length_sum),
            "charts/success_rate": per_episode(counts.successes),
            "charts/collision_rate": per_episode(counts.collisions),
            "charts/depletion_rate": per_episode(counts.depletions)}


class ChunkedLoop:
    """The chunk skeleton of every loop: ``chunk_steps`` steps, the chunk's metric sums
    restarted from ``_zero_chunk()``.

    A loop gives ``_advance(rs, learning)``: one vector step up to and including its
    every-step updates, and the key of the step; and ``_periodic_update(rs, key, due)``: the
    update of its least frequent level, every ``fast_block_steps`` steps (none by default).
    With ``learning=None`` / ``due=None`` each update sits behind a ``lax.cond`` on its
    schedule (the warm-up, a full enough buffer, every k-th step): that is ``_step``. On the
    CPU a ``cond`` whose branch holds an update costs about a fifth of the update itself,
    taken or not: its operands, the level's parameters and optimiser state, are copied in and
    out. Every gate opens once and stays open (steps and buffer heads only grow), so a loop
    with ``fast_block_steps`` also gives ``_fast_ready(rs)``: whether every gate is open for
    the next block's steps, given that ``rs.steps`` is a multiple of the block. The chunk then
    runs ``_step`` until the fast block may run, whole ``_fast_block``s after it (every
    update unconditional, ``learning=True`` / ``due=True``), and ``_step`` for the steps left
    over. Both paths compute the same updates in the same order, so a run's results are the
    same bit for bit (tests/test_fast_blocks.py).
    """

    fast_block_steps: int = 0

    def _periodic_update(self, rs, key, due: bool | None):
        return rs

    def _step(self, rs, _):
        """One vector step, each update behind a ``cond`` on its schedule."""
        rs, key = self._advance(rs, learning=None)
        return self._periodic_update(rs, key, due=None), None

    def _fast_block(self, rs):
        """``fast_block_steps`` steps, every update unconditional, the periodic one at the
        last. The last step is written out, not scanned, so that its every-step updates and
        the periodic one share one computation and XLA runs them side by side (eahrl: ~3 %
        of a chunk on 2 cores)."""
        if self.fast_block_steps > 1:
            rs, _ = jax.lax.scan(lambda rs, _: self._advance(rs, learning=True), rs, None,
                                 length=self.fast_block_steps - 1)
        rs, key = self._advance(rs, learning=True)
        return self._periodic_update(rs, key, due=True)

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
            return (rs.steps % block == 0) & self._fast_ready(rs)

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


COLUMNS = ("charts/episodes_in_chunk", "charts/episodic_return", "charts/episodic_length",
           "charts/success_rate", "charts/updates_in_chunk", *LOSS_KEYS)


@dataclass(frozen=True, eq=False)
class Trainer(ChunkedLoop):
    config: TrainConfig
    task: Task
    sac: SAC
    algo: str = "sac"

    columns = COLUMNS
    policy_parts = ("agent.actor_params",)

    @property
    def n_envs(self) -> int:
        return self.config.n_envs

    @property
    def chunk_steps(self) -> int:
        return self.config.chunk_steps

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
        n = self.config.n_envs
        k_agent, k_env, k_run = jax.random.split(key, 3)
        env_state = jax.vmap(self.task.reset)(jax.random.split(k_env, n))
        one = jax.tree_util.tree_map(lambda x: x[0], env_state)
        buffer = buffer_init(self.config.sac.buffer_size, n, self._example_transition(one))
        return RunnerState(
            agent=self.sac.init(k_agent), buffer=buffer, env_state=env_state, key=k_run,
            steps=jnp.int32(0), episodes=jnp.int32(0), successes=jnp.int32(0),
            ep_return=jnp.zeros(n, jnp.float32), ep_length=jnp.zeros(n, jnp.int32),
            chunk=_zero_metrics())

    # -- one step -------------------------------------------------------------------------

    def _updates(self, agent: SACState, buffer: ReplayBuffer, key: jax.Array):
        cfg = self.config.sac
        task = self.task

        def one(agent, key):
            k_sample, k_update = jax.random.split(key)
            if task.sample is not None:
                batch = task.sample(buffer, k_sample, cfg.batch_size)
            else:
                batch = buffer_sample(buffer, k_sample, cfg.batch_size, task.her,
                                      task.reward_fn, task.compose)
            agent, info = self.sac.update(agent, batch, k_update)
            return agent, {k: info[k] for k in LOSS_KEYS}

        agent, infos = jax.lax.scan(one, agent, jax.random.split(key, cfg.updates_per_step))
        return agent, {k: jnp.sum(v) for k, v in infos.items()}

    @property
    def fast_block_steps(self) -> int:
        return 1 if self.config.sac.updates_per_step else 0

    def _fast_ready(self, rs: RunnerState) -> jax.Array:
        return (rs.steps + 1) * self.config.n_envs >= self.config.sac.learning_starts

    def _advance(self, rs: RunnerState, learning: bool | None):
        """One vector step; ``learning=True``: the warm-up is known to be over (no ``cond``)."""
        cfg, task, n = self.config.sac, self.task, self.config.n_envs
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
        steps = rs.steps + 1

        n_updates = cfg.updates_per_step if cfg.updates_per_step else 0
        if n_updates:
            if learning:
                agent, losses = self._updates(rs.agent, buffer, k_update)
                did_update = jnp.int32(n_updates)
            else:
                zero_losses = {k: jnp.float32(0.0) for k in LOSS_KEYS}
                learning = steps * n >= cfg.learning_starts
                agent, losses = jax.lax.cond(
                    learning, lambda a: self._updates(a, buffer, k_update),
                    lambda a: (a, zero_losses), rs.agent)
                did_update = learning.astype(jnp.int32) * n_updates
        else:
            agent, losses, did_update = rs.agent, {k: 0.0 for k in LOSS_KEYS}, jnp.int32(0)

        ep_return = rs.ep_return + reward
        ep_length = rs.ep_length + 1
        finished = jnp.sum(done).astype(jnp.int32)
        won = jnp.sum(done & success).astype(jnp.int32)
        c = rs.chunk
        chunk = ChunkMetrics(
            episodes=c.episodes + finished, successes=c.successes + won,
            return_sum=c.return_sum + jnp.sum(jnp.where(done, ep_return, 0.0)),
            length_sum=c.length_sum + jnp.sum(jnp.where(done, ep_length, 0)).astype(jnp.float32),
            updates=c.updates + did_update,
            losses={k: c.losses[k] + losses[k] for k in LOSS_KEYS})
        rs = RunnerState(
            agent=agent, buffer=buffer, env_state=env_state, key=key, steps=steps,
            episodes=rs.episodes + finished, successes=rs.successes + won,
            ep_return=jnp.where(done, 0.0, ep_return), ep_length=jnp.where(done, 0, ep_length),
            chunk=chunk)
        return rs, None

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
        return {"task": self.task.name, "task_config": self.task.describe,
                "train_config": asdict(self.config)}

    def describe(self) -> dict:
        return {"algo": self.algo, **self.summary_header()}

    def policy(self, parts) -> Policy:
        if self.task.policy is None:
            raise ValueError(f"{self.task.name}: not a simulator task, so not an agent that "
                             "flies missions")
        return self.task.policy(self.sac, parts.agent.actor_params)


def make_train(config: TrainConfig, task: Task, algo: str | None = None) -> Trainer:
    """The loop of ``task`` (``algo`` defaults to the task's name before its '/')."""
    sac = SAC(config.sac, obs_dim=task.obs_dim, action_dim=task.action_dim)
    return Trainer(config=config, task=task, sac=sac,
                   algo=algo or task.name.split("/", 1)[0])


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
