"""The host side of a training run: seeds in one vmapped program, metrics, evaluations, checkpoints.

    summary = run_training(task, TrainConfig(), RunSpec(algo="sac", episodes=10000, seeds=(0, 1)),
                           out=Path("runs/sac"))

Between two jitted chunks the driver appends one row per seed to ``OUT/metrics.csv``,
evaluates a seed when its episode count first reaches an evaluation point (by default the
paper's 2000, 5000 and 10000; at the first chunk boundary at or after it) and when it has
finished (``episodes`` reached), and every ``checkpoint_every`` episodes writes a checkpoint
of the whole runner state and of its own state (chunk counter, rows written, evaluations).
A finished seed's result is its evaluation at that boundary; the program goes on stepping it
with the others (its later steps are not reported), so each seed's numbers are the same as
in a run of that seed alone. ``--resume`` restores the latest checkpoint, cuts
``metrics.csv`` back to the rows it had then, and goes on: the chunks that follow are the
same computation, so the run ends with the same ``summary.json``.

``summary.json`` holds only what the computation determines (no wall times: those go to
``OUT/timing.json``), so the same seed on the same machine gives the same file.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import numpy as np

from eahrl import io
from eahrl.experiments.checkpoint import (
    CheckpointError,
    latest_step,
    restore_checkpoint,
    save_checkpoint,
)
from eahrl.experiments.programs import compile_seed_programs, seed_slice
from eahrl.experiments.task import Task
from eahrl.experiments.train import (
    LOSS_KEYS,
    TrainConfig,
    chunk_metrics_row,
    make_train,
)

PAPER_EVAL_POINTS = (2000, 5000, 10000)  # paper Table 5
METRIC_COLUMNS = ("chunk", "seed", "global_step", "episodes", "charts/episodes_in_chunk",
                  "charts/episodic_return", "charts/episodic_length", "charts/success_rate",
                  "charts/updates_in_chunk", *LOSS_KEYS, "charts/steps_per_s")


@dataclass(frozen=True)
class RunSpec:
    """What to run: which algorithm, how long, which seeds, when to evaluate and checkpoint."""

    algo: str
    episodes: int | None = None
    """Episodes per seed (the run ends when every seed has finished this many)."""
    total_steps: int | None = None
    """Environment steps per seed instead of (or besides) episodes."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds; seed s trains from PRNGKey(s), alone or beside others."""
    eval_at: tuple[int, ...] = PAPER_EVAL_POINTS
    """Episode counts at which to evaluate (those below ``episodes``), besides the end."""
    checkpoint_every: int = 500
    """Episodes (of the slowest seed) between checkpoints; 0 disables them."""

    def __post_init__(self):
        if self.episodes is None and self.total_steps is None:
            raise ValueError("give episodes or total_steps")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError("seeds must be distinct and at least one")

    def finished(self, episodes: int, steps: int) -> bool:
        return ((self.episodes is not None and episodes >= self.episodes)
                or (self.total_steps is not None and steps >= self.total_steps))


def fingerprint(task: Task, config: TrainConfig, spec: RunSpec) -> str:
    """What must match for a checkpoint to be resumed by this run."""
    return json.dumps(io.json_safe({
        "algo": spec.algo, "task": task.name, "task_config": task.describe,
        "train_config": asdict(config), "episodes": spec.episodes,
        "total_steps": spec.total_steps, "seeds": list(spec.seeds), "eval_at": list(spec.eval_at),
        "checkpoint_every": spec.checkpoint_every}), sort_keys=True)


def across_seeds(finals: list[dict]) -> dict:
    out = {}
    for key in finals[0]:
        values = [f[key] for f in finals]
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            arr = np.asarray(values, np.float64)
            out[key] = {"mean": float(np.mean(arr)), "std": float(np.std(arr)),
                        "min": float(np.min(arr)), "max": float(np.max(arr))}
    return out


def truncate_csv(path: Path, rows: int) -> None:
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    io.write_text(path, "".join(lines[: rows + 1]))


def start_or_resume(fresh, host: dict, resume: bool, ckpt_dir: Path, fingerprint_: str,
                    metrics_path: Path):
    """(state, host bookkeeping) to start from: the fresh state, or the latest checkpoint
    (refused unless its fingerprint matches) with the metrics rows written after it dropped."""
    if not resume:
        if metrics_path.exists():
            metrics_path.unlink()
        return fresh, host
    state, meta = restore_checkpoint(ckpt_dir, jax.device_get(fresh), fingerprint_)
    truncate_csv(metrics_path, meta["host"]["rows"])
    return jax.device_put(state), meta["host"]


def run_training(task: Task, config: TrainConfig, spec: RunSpec, out: Path,
                 resume: bool = False, on_chunk: Callable[[dict], None] | None = None,
                 on_rows: Callable[[list[dict]], None] | None = None) -> dict:
    """Train ``spec.seeds`` together; write metrics, checkpoints and ``summary.json`` to out.

    ``on_chunk`` gets a dict of progress figures after each chunk, ``on_rows`` the chunk's
    new metrics rows (one per seed still running), e.g. for TensorBoard.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out / "checkpoints"
    metrics_path = out / "metrics.csv"
    trainer = make_train(config, task)
    n_seeds = len(spec.seeds)
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in spec.seeds])
    print_ = fingerprint(task, config, spec)

    if resume and latest_step(ckpt_dir) is None:  # before any compilation
        raise CheckpointError(f"no checkpoint to resume from in {ckpt_dir}")
    host = {"chunk": 0, "rows": 0, "checkpoint": 0, "evaluations": {}, "finals": {},
            "last_checkpoint_episodes": 0}
    init, chunk_fn = compile_seed_programs(trainer, keys)
    state, host = start_or_resume(init(keys), host, resume, ckpt_dir, print_, metrics_path)

    started = time.perf_counter()
    steps = np.asarray(jax.device_get(state.steps))
    steps_at_start = int(steps[0])
    while len(host["finals"]) < n_seeds:
        t0 = time.perf_counter()
        state = chunk_fn(state)
        chunk = jax.device_get(state.chunk)
        episodes = np.asarray(jax.device_get(state.episodes))
        steps = np.asarray(jax.device_get(state.steps))
        elapsed = time.perf_counter() - t0
        host["chunk"] += 1
        sps = config.chunk_steps * config.n_envs / elapsed
        new_rows = []
        for i, seed in enumerate(spec.seeds):
            if str(seed) in host["finals"]:
                continue
            row = {"chunk": host["chunk"], "seed": seed,
                   "global_step": int(steps[i]) * config.n_envs, "episodes": int(episodes[i])}
            row.update(chunk_metrics_row(seed_slice(chunk, i)))
            row["charts/steps_per_s"] = sps
            new_rows.append(row)
            _evaluate_due(task, trainer, state, i, seed, int(episodes[i]), int(steps[i]),
                          spec, host, config)
        _append_rows(metrics_path, new_rows)
        if on_rows:
            on_rows(new_rows)
        host["rows"] += len(new_rows)
        if on_chunk:
            done = [r for r in new_rows if r["charts/episodes_in_chunk"]]
            on_chunk({"episodes": int(np.min(episodes)), "steps": int(steps[0]) * config.n_envs,
                      "steps_per_s": sps * n_seeds,
                      "success_rate": (float(np.mean([r["charts/success_rate"] for r in done]))
                                       if done else float("nan")),
                      "episodic_return": (float(np.mean([r["charts/episodic_return"]
                                                         for r in done])) if done else
                                          float("nan"))})
        all_done = len(host["finals"]) == n_seeds
        slowest = int(np.min(episodes))
        due = (spec.checkpoint_every and
               slowest // spec.checkpoint_every > host["last_checkpoint_episodes"]
               // spec.checkpoint_every)
        if due or all_done:
            host["checkpoint"] += 1
            host["last_checkpoint_episodes"] = slowest
            save_checkpoint(ckpt_dir, host["checkpoint"], state,
                            {"fingerprint": print_, "host": host})

    per_seed = {}
    for seed in spec.seeds:
        final = host["finals"][str(seed)]
        per_seed[str(seed)] = {"final": final["metrics"], "episodes": final["episodes"],
                               "steps": final["steps"],
                               "evaluations": host["evaluations"].get(str(seed), [])}
    summary = io.json_safe({
        "algo": spec.algo, "task": task.name, "task_config": task.describe,
        "seeds": list(spec.seeds), "episodes": spec.episodes, "total_steps": spec.total_steps,
        "train_config": asdict(config), "per_seed": per_seed,
        "across_seeds": across_seeds([host["finals"][str(s)]["metrics"] for s in spec.seeds]),
    })
    io.write_json(out / "summary.json", summary)
    wall = time.perf_counter() - started
    io.write_json(out / "timing.json", {"wall_s": wall, "resumed": resume,
                                        "steps_this_process": int(steps[0]) - steps_at_start})
    return summary


def _evaluate_due(task: Task, trainer, state, i: int, seed: int, episodes: int, steps: int,
                  spec: RunSpec, host: dict, config: TrainConfig) -> None:
    done_points = {e["at_episodes"] for e in host["evaluations"].get(str(seed), [])}
    finished = spec.finished(episodes, steps)
    due = [p for p in spec.eval_at if p <= episodes and p not in done_points
           and (spec.episodes is None or p < spec.episodes)]
    if not due and not finished:
        return
    if task.evaluate is None:
        metrics = {}
    else:
        actor = jax.tree_util.tree_map(lambda x: x[i], state.agent.actor_params)
        metrics = task.evaluate(trainer.sac, actor)
    for point in due:
        host["evaluations"].setdefault(str(seed), []).append(
            {"at_episodes": point, "episodes": episodes, "steps": steps * config.n_envs,
             "metrics": io.json_safe(metrics)})
    if finished:
        host["finals"][str(seed)] = {"episodes": episodes, "steps": steps * config.n_envs,
                                     "metrics": io.json_safe(metrics)}


def _append_rows(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(METRIC_COLUMNS))
        if new:
            writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k) for k in METRIC_COLUMNS})
