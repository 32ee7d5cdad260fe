"""The skeleton both hierarchies share: two levels of SAC over lanes of missions, one chunked loop.

    class HACTrainer(TwoLevelTrainer): ...            # agents/hac.py
    class HierarchicalTrainer(TwoLevelTrainer): ...   # agents/eahrl/trainer.py
    trainer = HACTrainer(HACConfig(), load_scenario("train"), LoopConfig(n_envs=4))

A hierarchy gives its lanes' step (``_env_step``: every lane's low-level action, the
simulator's step, the transitions of both levels, the next option or window where one ended,
fresh missions where one ended) and its two :class:`~eahrl.rl.loop.Update` declarations, the
low level's (``llc``, every step after its warm-up) and the high level's (``hlc``, every few
steps once its buffer holds a batch). The skeleton gives the rest: the state's counters and
chunk sums (missions, the levels' update counts, their losses), fresh lanes where they
finished (:func:`where_done`), the metrics rows, the host side of the driver's
:class:`~eahrl.rl.driver.Trainer` protocol (evaluation, description, summary) and the registry
record (:func:`hierarchy_algorithm`); every algorithm's run description is read back by
:func:`run_from_description`. Both levels are named ``llc`` and ``hlc`` in metrics
columns and loss names, for every hierarchy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from eahrl.agents.algorithm import Algorithm
from eahrl.agents.settings import check_fields
from eahrl.policies import Policy
from eahrl.rl.driver import RUN_DESCRIPTION, LoopConfig, describe_run, select_parts
from eahrl.rl.loop import ChunkedLoop, update_means, zero_losses
from eahrl.rl.seed_axis import seed_cond
from eahrl.sim.batch import where_lanes
from eahrl.sim.core import reset
from eahrl.sim.scenarios import Scenario, from_dict, load_scenario

MISSION_COLUMNS = ("charts/episodes_in_chunk", "charts/episodic_return",
                   "charts/episodic_length", "charts/success_rate", "charts/collision_rate",
                   "charts/depletion_rate")
UPDATE_COLUMNS = ("charts/llc_updates", "charts/hlc_updates")


@struct.dataclass
class MissionCounts:
    """A chunk's sums over the missions that ended in it."""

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


def where_done(done: jax.Array, fresh, lanes):
    """``fresh(lanes)`` in the lanes where ``done``, ``lanes`` elsewhere. Inside the lane
    ``vmap`` a ``cond`` on one lane's flag runs both branches, so a mission generator or an
    upper actor would run every step in every lane; here it runs, for all lanes, only on the
    steps where some lane needs it (several seeds vmapped: some lane of some seed,
    :func:`~eahrl.rl.seed_axis.seed_cond`)."""
    return seed_cond(jnp.any(done), lambda lanes: where_lanes(done, fresh(lanes), lanes),
                     lambda lanes: lanes, lanes)


class TwoLevelTrainer(ChunkedLoop):
    """The loop and host side of a two-level hierarchy on a simulator scenario.

    A subclass sets ``algo``, ``policy_parts``, ``chunk_type`` (its chunk sums: ``missions``,
    ``losses`` and the int counters ``chunk_counters``), ``loss_keys`` and
    ``level_columns`` (its own metrics beside the missions', filled by :meth:`level_row`), and
    in its ``__init__`` its networks and its ``schedule`` (the ``llc`` update, then the
    ``hlc`` one). Its state has ``key``, ``steps``, ``episodes``, ``successes`` and ``chunk``.
    """

    chunk_type: type
    chunk_counters: tuple[str, ...]
    loss_keys: tuple[str, ...]
    level_columns: tuple[str, ...] = ()

    def __init__(self, config, scenario: Scenario, loop: LoopConfig | None = None):
        super().__init__()
        loop = loop or LoopConfig()
        self.config, self.scenario, self.loop = config, scenario, loop
        self.params = scenario.to_params()
        self.n_envs, self.chunk_steps = loop.n_envs, loop.chunk_steps

    @property
    def columns(self) -> tuple[str, ...]:
        return (*MISSION_COLUMNS, *self.level_columns, *UPDATE_COLUMNS, *self.loss_keys)

    # -- state ----------------------------------------------------------------------------

    def _zero_chunk(self):
        return self.chunk_type(missions=MissionCounts.zero(), losses=zero_losses(self.loss_keys),
                               **{name: jnp.zeros((), jnp.int32) for name in self.chunk_counters})

    def _fresh_counters(self) -> dict:
        """The state's counters at the start of a run."""
        return {"steps": jnp.int32(0), "episodes": jnp.int32(0), "successes": jnp.int32(0),
                "chunk": self._zero_chunk()}

    def _fresh_envs(self, keys: jax.Array):
        """A fresh mission per key (one lane each)."""
        return jax.vmap(lambda k: reset(k, self.params)[1])(keys)

    @staticmethod
    def _count_missions(rs, done, won, collision, depletion, ep_return, ep_length):
        """``rs`` with the missions that ended at this step (``done``, per lane) counted in its
        totals and its chunk sums; ``won``: the lanes whose mission ended in success."""
        chunk = rs.chunk
        finished = jnp.sum(done).astype(jnp.int32)
        wins = jnp.sum(won).astype(jnp.int32)
        missions = chunk.missions.add(
            finished, wins, jnp.sum(collision), jnp.sum(depletion),
            jnp.sum(jnp.where(done, ep_return, 0.0)), jnp.sum(jnp.where(done, ep_length, 0.0)))
        return rs.replace(episodes=rs.episodes + finished, successes=rs.successes + wins,
                          chunk=chunk.replace(missions=missions))

    # -- the host side (rl/driver.py's Trainer protocol) ----------------------------------

    def level_row(self, state, i: int, chunk) -> dict:
        """The hierarchy's own metrics of seed ``i`` for a chunk (its ``level_columns``)."""
        return {}

    def metrics_row(self, state, i: int, chunk) -> dict:
        """Seed ``i``'s metrics.csv row for a chunk (``state`` batched over seeds; only its
        small leaves are read, never the buffers)."""
        counts = {u.level: int(getattr(chunk, u.counter)) for u in self.schedule}
        row = mission_row(chunk.missions)
        row.update(self.level_row(state, i, chunk))
        row.update({f"charts/{level}_updates": n for level, n in counts.items()})
        row.update(update_means(chunk.losses, self.schedule, counts))
        return row

    def evaluate(self, state, i: int) -> dict:
        return evaluate_policy(self.policy(select_parts(state, self.policy_parts, i)),
                               self.scenario, self.loop)

    def describe(self) -> dict:
        return describe_run(self.algo, self.scenario.to_dict(), self.config, self.loop)

    def summary_header(self) -> dict:
        return {"task": f"{self.algo}/{self.scenario.name}", "task_config": self.describe()}


def evaluate_policy(policy: Policy, scenario: Scenario, loop: LoopConfig) -> dict:
    """The evaluation every hierarchy reports: the mission metrics of ``loop``'s seeded
    missions, and the policy's own diagnostics on the same missions."""
    from eahrl.evaluation import evaluate, mission_keys

    result = evaluate(policy, scenario, episodes=loop.eval_episodes, seed=loop.eval_seed)
    if policy.diagnostics is not None:
        result.update(policy.diagnostics(scenario.to_params(),
                                         mission_keys(loop.eval_seed, loop.eval_episodes)))
    return result


def run_from_description(build: dict) -> tuple[Scenario, LoopConfig]:
    """The scenario and loop of a run's description (:func:`eahrl.rl.driver.describe_run`),
    every field checked; refused in one line for a toy task (no scenario)."""
    if build.get("scenario", {}) is None:
        raise ValueError(f"{build.get('algo')} run: not a simulator task, so not an agent "
                         "that flies missions")
    fields = check_fields(build, RUN_DESCRIPTION)
    scenario = from_dict(fields["scenario"], source="scenario")
    return scenario, LoopConfig(n_envs=fields["n_envs"], chunk_steps=fields["chunk_steps"],
                                eval_episodes=fields["eval_episodes"],
                                eval_seed=fields["eval_seed"])


def hierarchy_algorithm(trainer_cls, check=None, **record) -> Algorithm:
    """The registry record of a hierarchy whose trainer is ``trainer_cls(config, scenario,
    loop)``: built from a scenario name, or rebuilt from its description
    (:func:`run_from_description`; ``check(build)`` first refuses descriptions the trainer
    can no longer rebuild, or returns the description completed with what an older run
    did)."""
    def make_trainer(config, scenario: str, loop: LoopConfig):
        return trainer_cls(config, load_scenario(scenario), loop)

    def from_description(build: dict):
        if check is not None:
            build = check(build) or build
        scenario, loop = run_from_description(build)
        return trainer_cls(algorithm.config_from_dict(build["config"], "config."), scenario,
                           loop)

    algorithm = Algorithm(make_trainer=make_trainer, from_description=from_description,
                          **record)
    return algorithm
