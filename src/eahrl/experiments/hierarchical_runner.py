"""The host side of an ``eahrl`` run: seeds vmapped, metrics.csv, evaluations, checkpoints.

    summary = run_eahrl(scenario, EAHRLConfig(), RunSpec(algo="eahrl", episodes=2000), out,
                        n_envs=1, chunk_steps=1000)

It follows the flat driver (:mod:`eahrl.experiments.runner`): the same :class:`RunSpec`, one
row per seed and chunk in ``OUT/metrics.csv`` (``charts/...``, ``losses/...``, plus the HLC's
decisions, infeasible picks, the switch episode and the margin), evaluations at the
``eval_at`` episode counts and at the end through :func:`eahrl.evaluation.evaluate` (the same
figures as the planner's), orbax checkpoints of the whole training state, ``summary.json``
and ``OUT/config.json`` (scenario and agent configuration, so :func:`load_policy` can rebuild
the agent from the directory alone). It is a separate driver because the hierarchical state
(two levels, two buffers, the switch) is not the flat :class:`RunnerState`.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eahrl import io
from eahrl.experiments import hac
from eahrl.experiments.checkpoint import latest_step, restore_checkpoint, save_checkpoint
from eahrl.experiments.hac import HACConfig, HACTrainer
from eahrl.experiments.hierarchical import LOSS_KEYS, HierarchicalTrainer
from eahrl.experiments.programs import compile_seed_programs, seed_slice
from eahrl.experiments.runner import RunSpec, across_seeds, start_or_resume
from eahrl.hrl.rewards import HRLRewardConfig
from eahrl.policies import Policy
from eahrl.rl.algos.eahrl import EAHRLConfig
from eahrl.rl.sac import SACConfig
from eahrl.sim.scenarios import Scenario, from_dict

COLUMNS = ("chunk", "seed", "global_step", "episodes", "charts/episodes_in_chunk",
           "charts/episodic_return", "charts/episodic_length", "charts/success_rate",
           "charts/collision_rate", "charts/depletion_rate", "charts/hlc_decisions",
           "charts/hlc_infeasible_picks", "charts/switched", "charts/switch_episode",
           "charts/margin", "charts/hac_windows", "charts/hac_failed_tests",
           "charts/llc_updates", "charts/hlc_updates", *LOSS_KEYS, *hac.LOSS_KEYS,
           "charts/steps_per_s")


def config_to_dict(config: EAHRLConfig) -> dict:
    return io.json_safe(asdict(config))


def config_from_dict(data: dict, algo: str = "eahrl") -> EAHRLConfig | HACConfig:
    def sac(d):
        return SACConfig(**dict(d, hidden=tuple(d["hidden"])))

    data = dict(data)
    if algo == "hac":
        return HACConfig(**dict(data, low=sac(data["low"]), high=sac(data["high"]),
                                rewards=HRLRewardConfig(**data["rewards"])))
    return EAHRLConfig(**dict(data, llc=sac(data["llc"]), hlc=sac(data["hlc"]),
                              rewards=HRLRewardConfig(**data["rewards"]),
                              her_strategies=tuple(data["her_strategies"])))


def evaluate_seed(trainer, rs, scenario: Scenario,
                  episodes: int, seed: int) -> dict:
    from eahrl.evaluation import evaluate, mission_keys

    policy = trainer.policy(rs)
    result = evaluate(policy, scenario, episodes=episodes, seed=seed)
    if isinstance(trainer, HierarchicalTrainer):
        result.update(hlc_pick_stats(policy, scenario.to_params(), mission_keys(seed, episodes)))
    return result


def make_trainer(algo: str, scenario: Scenario, config, n_envs: int, chunk_steps: int):
    if algo == "eahrl":
        return HierarchicalTrainer(config, scenario.to_params(), n_envs=n_envs,
                                   chunk_steps=chunk_steps)
    if algo == "hac":
        return HACTrainer(config, scenario.to_params(), n_envs=n_envs, chunk_steps=chunk_steps)
    raise ValueError(f"hierarchical driver: unknown algo {algo!r} (eahrl, hac)")


def run_eahrl(scenario: Scenario, config: EAHRLConfig | HACConfig, spec: RunSpec, out: Path,
              n_envs: int = 1, chunk_steps: int = 1000, eval_episodes: int = 200,
              eval_seed: int = 0, resume: bool = False,
              on_chunk: Callable[[dict], None] | None = None) -> dict:
    """Train ``spec.algo`` (``eahrl`` or ``hac``) with ``config``; see the module docstring."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir, metrics_path = out / "checkpoints", out / "metrics.csv"
    trainer = make_trainer(spec.algo, scenario, config, n_envs, chunk_steps)
    describe = {"algo": spec.algo, "scenario": scenario.to_dict(),
                "config": config_to_dict(config), "n_envs": n_envs, "chunk_steps": chunk_steps,
                "eval_episodes": eval_episodes, "eval_seed": eval_seed}
    fingerprint = json.dumps(io.json_safe(dict(describe, episodes=spec.episodes,
                                         total_steps=spec.total_steps, seeds=list(spec.seeds),
                                         eval_at=list(spec.eval_at))), sort_keys=True)
    io.write_json(out / "config.json", dict(describe, fingerprint=fingerprint,
                                            seeds=list(spec.seeds)))
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in spec.seeds])
    host = {"chunk": 0, "rows": 0, "checkpoint": 0, "evaluations": {}, "finals": {},
            "last_checkpoint_episodes": 0}
    init, chunk_fn = compile_seed_programs(trainer, keys)
    state, host = start_or_resume(init(keys), host, resume, ckpt_dir, fingerprint, metrics_path)

    started = time.perf_counter()
    n_seeds = len(spec.seeds)
    while len(host["finals"]) < n_seeds:
        t0 = time.perf_counter()
        state = chunk_fn(state)
        episodes = np.asarray(jax.device_get(state.episodes))
        steps = np.asarray(jax.device_get(state.steps))
        chunk = jax.device_get(state.chunk)
        sps = chunk_steps * n_envs / (time.perf_counter() - t0)
        host["chunk"] += 1
        rows = []
        for i, seed in enumerate(spec.seeds):
            if str(seed) in host["finals"]:
                continue
            row = {"chunk": host["chunk"], "seed": seed, "global_step": int(steps[i]) * n_envs,
                   "episodes": int(episodes[i]), "charts/steps_per_s": sps}
            row.update(trainer.host_row(state, i, seed_slice(chunk, i)))
            rows.append(row)
            _evaluate_due(trainer, state, i, seed, int(episodes[i]), int(steps[i]) * n_envs,
                          spec, host, scenario, eval_episodes, eval_seed)
        _append(metrics_path, rows)
        host["rows"] += len(rows)
        if on_chunk:
            done = [r for r in rows if r["charts/episodes_in_chunk"]]
            on_chunk({"episodes": int(np.min(episodes)), "steps": int(steps[0]) * n_envs,
                      "steps_per_s": sps * n_seeds,
                      "success_rate": (float(np.mean([r["charts/success_rate"] for r in done]))
                                       if done else float("nan")),
                      "episodic_return": (float(np.mean([r["charts/episodic_return"]
                                                         for r in done]))
                                          if done else float("nan"))})
        _checkpoint_if_due(ckpt_dir, state, host, spec, int(np.min(episodes)),
                           len(host["finals"]) == n_seeds, fingerprint)

    per_seed = {}
    for seed in spec.seeds:
        final = host["finals"][str(seed)]
        per_seed[str(seed)] = {"final": final["metrics"], "episodes": final["episodes"],
                               "steps": final["steps"],
                               "switch_episode": final.get("switch_episode"),
                               "evaluations": host["evaluations"].get(str(seed), [])}
    summary = io.json_safe({"algo": spec.algo, "task": f"eahrl/{scenario.name}",
                      "task_config": describe, "seeds": list(spec.seeds),
                      "episodes": spec.episodes, "total_steps": spec.total_steps,
                      "per_seed": per_seed,
                      "across_seeds": across_seeds([host["finals"][str(s)]["metrics"]
                                                    for s in spec.seeds])})
    io.write_json(out / "summary.json", summary)
    io.write_json(out / "timing.json", {"wall_s": time.perf_counter() - started,
                                        "resumed": resume})
    return summary


def _checkpoint_if_due(ckpt_dir: Path, state, host: dict, spec: RunSpec, slowest: int,
                       finished: bool, fingerprint: str) -> None:
    """Every ``checkpoint_every`` episodes of the slowest seed, and at the end."""
    every = spec.checkpoint_every
    if finished or (every and slowest // every > host["last_checkpoint_episodes"] // every):
        host["checkpoint"] += 1
        host["last_checkpoint_episodes"] = slowest
        save_checkpoint(ckpt_dir, host["checkpoint"], state,
                        {"fingerprint": fingerprint, "host": host})


def _evaluate_due(trainer, state, i, seed, episodes, steps, spec: RunSpec, host, scenario,
                  eval_episodes, eval_seed) -> None:
    done_points = {e["at_episodes"] for e in host["evaluations"].get(str(seed), [])}
    finished = spec.finished(episodes, steps // trainer.n_envs)
    due = [p for p in spec.eval_at if p <= episodes and p not in done_points
           and (spec.episodes is None or p < spec.episodes)]
    if not due and not finished:
        return
    rs = seed_slice(state, i)
    metrics = io.json_safe(evaluate_seed(trainer, rs, scenario, eval_episodes, eval_seed))
    for point in due:
        host["evaluations"].setdefault(str(seed), []).append(
            {"at_episodes": point, "episodes": episodes, "steps": steps, "metrics": metrics})
    if finished:
        host["finals"][str(seed)] = {"episodes": episodes, "steps": steps, "metrics": metrics}
        if hasattr(rs, "switch"):
            host["finals"][str(seed)]["switch_episode"] = int(rs.switch.switch_episode)


def _append(path: Path, rows: list[dict]) -> None:
    header = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(COLUMNS), extrasaction="ignore")
        if header:
            writer.writeheader()
        writer.writerows(rows)


def load_policy(run_dir: Path, seed_index: int = 0) -> tuple[Policy, Scenario]:
    """The trained agent of a run directory (its latest checkpoint) as a Policy, and the
    scenario it was trained on."""
    run_dir = Path(run_dir)
    describe = json.loads((run_dir / "config.json").read_text())
    scenario = from_dict(describe["scenario"], source=str(run_dir / "config.json"))
    algo = describe.get("algo", "eahrl")
    config = config_from_dict(describe["config"], algo)
    trainer = make_trainer(algo, scenario, config, describe["n_envs"], describe["chunk_steps"])
    ckpt_dir = run_dir / "checkpoints"
    step = latest_step(ckpt_dir)
    if step is None:
        raise ValueError(f"{run_dir}: no checkpoint to load")
    fingerprint, n_seeds = describe["fingerprint"], len(describe["seeds"])
    template = jax.eval_shape(jax.vmap(trainer.init),
                              jax.numpy.zeros((n_seeds, 2), jax.numpy.uint32))
    template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
    state, _ = restore_checkpoint(ckpt_dir, template, fingerprint)
    return trainer.policy(seed_slice(state, seed_index)), scenario


def upper_choices(policy: Policy, params, reset_key) -> np.ndarray:
    """The goals the upper level chose while flying one mission, in order ([n, 2] m): the
    HLC's targets and station visits for ``eahrl``, the subgoals for ``hac``. Both policies act
    deterministically, so this is the mission ``rollout`` flies for the same reset key."""
    from eahrl.sim.core import reset, step

    state = reset(reset_key, params)[1]
    ps = jax.jit(policy.init)(reset_key, state, params)
    act, advance = jax.jit(policy.act), jax.jit(step)
    goals = [np.asarray(state.position)]
    for t in range(int(params.max_steps)):
        key = jax.random.PRNGKey(t)
        action, ps = act(key, ps, state, params)
        goal = np.asarray(ps.decision.goal_xy if hasattr(ps, "decision") else ps.subgoal)
        if not np.allclose(goal, goals[-1]):
            goals.append(goal)
        _, state, *_ = advance(key, state, action, params)
        if bool(state.done):
            break
    return np.stack(goals)


def hlc_pick_stats(policy: Policy, params, keys) -> dict:
    """How often the HLC of an ``eahrl`` policy picked an infeasible target, over the missions
    of ``keys`` (steps after a mission's end are not counted)."""
    from eahrl.sim.core import reset, step

    states = jax.vmap(lambda k: reset(k, params)[1])(keys)
    ps = jax.vmap(policy.init, in_axes=(0, 0, None))(keys, states, params)

    @jax.jit
    def fly(ps, states):
        def body(carry, t):
            ps, s = carry
            key = jax.random.PRNGKey(t)
            action, new = jax.vmap(policy.act, in_axes=(None, 0, 0, None))(key, ps, s, params)
            new = jax.tree_util.tree_map(
                lambda a, b: jnp.where(s.done.reshape(s.done.shape + (1,) * (a.ndim - 1)), b, a),
                new, ps)
            s = jax.vmap(step, in_axes=(None, 0, 0, None))(key, s, action, params)[1]
            return (new, s), None

        (ps, _), _ = jax.lax.scan(body, (ps, states), jnp.arange(int(params.max_steps)))
        return ps

    ps = jax.device_get(fly(ps, states))
    decisions, infeasible = int(np.sum(ps.decisions)), int(np.sum(ps.infeasible))
    return {"hlc_decisions": decisions, "hlc_infeasible_picks": infeasible,
            "hlc_infeasible_pick_rate": infeasible / decisions if decisions else float("nan")}
