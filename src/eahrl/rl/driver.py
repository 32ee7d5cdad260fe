"""The host side of every training run: seeds in one program, metrics, evaluations, checkpoints.

    algo = get_algorithm("eahrl")                              # eahrl.agents.registry
    trainer = algo.make_trainer(algo.build_config(), "train", LoopConfig(n_envs=4))
    summary = run_training(trainer, RunSpec(episodes=10000, seeds=(0, 1)), out=Path("runs/x"))

Any algorithm whose trainer follows :class:`Trainer` is driven here; none is named. Between
two jitted chunks the driver appends one row per seed to ``OUT/metrics.csv``, evaluates a
seed when its episode count first reaches an evaluation point (by default the paper's 2000,
5000 and 10000; at the first chunk boundary at or after it) and when it has finished
(``episodes`` reached), and every ``checkpoint_every`` episodes writes a checkpoint of the
whole training state and of its own bookkeeping (chunk counter, rows written, evaluations).
A finished seed's result is its evaluation at that boundary; a vmapped program goes on stepping
it with the others (its later steps are not reported), seeds run in turn leave it as it
finished (:mod:`eahrl.rl.programs`). In turn, each seed's numbers are those of a run of that
seed alone, bit for bit; vmapped, the same computation whose batched kernels round otherwise
in the last bits, which a long run amplifies into other missions and other numbers.
``resume`` restores the latest checkpoint, cuts ``metrics.csv`` back to the rows it had then,
and goes on: the chunks that follow are the same computation, so the run ends with the same
``summary.json``.

``OUT/config.json`` holds the trainer's description (:meth:`Trainer.describe`, in the one
format of :func:`describe_run` for every algorithm), from which :mod:`eahrl.agents.loading`
rebuilds the agent. ``summary.json`` holds only what the
computation determines (no wall times: those go to ``OUT/timing.json``), so the same seed on
the same machine gives the same file.
"""

from __future__ import annotations

import csv
import json
import time
import types
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

import jax
import numpy as np

from eahrl import io
from eahrl.policies import Policy
from eahrl.rl.checkpoint import (
    CheckpointError,
    latest_step,
    restore_checkpoint,
    save_checkpoint,
)
from eahrl.rl.cpu_threads import available_cores
from eahrl.rl.programs import (
    SEED_LAYOUTS,
    VMAPPED,
    SeedsInTurn,
    compile_seed_programs,
    device_seed_layout,
    seed_programs,
    seed_slice,
    seed_view,
    split_seeds,
    state_shapes,
)
from eahrl.rl.run_dir import check_run_dir, claim_run_dir, run_lock
from eahrl.sim.core import SEED_LIMIT

PAPER_EVAL_POINTS = (2000, 5000, 10000)  # paper Table 5
COUNT_LIMIT = 2**31 - 1  # episodes and steps are int32 counters in the training state
ROW_HEAD = ("chunk", "seed", "global_step", "episodes")
ROW_TAIL = ("charts/steps_per_s",)
RENAMED_COLUMNS = {f"losses/{old}_{loss}": f"losses/{new}_{loss}"
                   for old, new in (("low", "llc"), ("high", "hlc"))
                   for loss in ("qf_loss", "actor_loss")}
"""metrics.csv columns by their older names (the two levels were once also named low and
high): a run resumed from a file written then goes on under the current names."""


@dataclass(frozen=True)
class LoopConfig:
    """How any algorithm's loop is laid out; the agent's own settings are in its config."""

    n_envs: int = 1
    """Environments stepped together per seed (lanes)."""
    chunk_steps: int = 1000
    """Environment steps per jitted chunk; metrics, evaluations and checkpoints happen between."""
    eval_episodes: int = 200
    """Seeded missions per evaluation during training."""
    eval_seed: int = 0
    """Seed of the first evaluation mission."""

    def __post_init__(self):
        for name, low, high in (("n_envs", 1, 65_536), ("chunk_steps", 1, 1_000_000),
                                ("eval_episodes", 1, 1_000_000)):
            value = getattr(self, name)
            if not low <= value <= high:
                raise ValueError(f"--{name.replace('_', '-')}: must be between {low} and "
                                 f"{high:,}, got {value}")
        if not (0 <= self.eval_seed and self.eval_seed + self.eval_episodes <= SEED_LIMIT):
            raise ValueError(f"--eval-seed: missions {self.eval_seed} .. "
                             f"{self.eval_seed + self.eval_episodes - 1} must lie in [0, 2^32)")


def describe_run(algo: str, scenario: dict | None, config, loop: LoopConfig) -> dict:
    """The description every algorithm gives of a run (``config.json``, shipped agents): the
    algorithm, its scenario (None: a toy task, not rebuilt), its settings (a frozen
    dataclass) and how the run was driven. Its fields are :data:`RUN_DESCRIPTION`."""
    return {"algo": algo, "scenario": scenario, "config": io.json_safe(asdict(config)),
            "n_envs": loop.n_envs, "chunk_steps": loop.chunk_steps,
            "eval_episodes": loop.eval_episodes, "eval_seed": loop.eval_seed}


RUN_DESCRIPTION = {"scenario": dict, "config": dict, "n_envs": int, "chunk_steps": int,
                   "eval_episodes": int, "eval_seed": int}
"""What :func:`describe_run` writes beside ``algo``, every field required."""


class Trainer(Protocol):
    """What an algorithm gives the driver. ``init`` and ``run_chunk`` are traced into the two
    compiled programs (:mod:`eahrl.rl.programs`); the rest runs on the host between chunks.
    The state has ``episodes``, ``steps`` (vector steps) and ``chunk`` (the chunk's sums)."""

    algo: str
    n_envs: int
    chunk_steps: int
    columns: tuple[str, ...]
    """The algorithm's own metrics.csv columns (``charts/...``, ``losses/...``)."""
    policy_parts: tuple[str, ...]
    """Attribute paths of the state that :meth:`policy` reads: all a shipped agent stores."""

    def init(self, key: jax.Array) -> Any: ...
    def run_chunk(self, state: Any) -> Any: ...
    def metrics_row(self, state: Any, i: int, chunk: Any) -> dict:
        """Seed ``i``'s row for a chunk (``state`` batched over seeds; small leaves only)."""
    def evaluate(self, state: Any, i: int) -> dict:
        """Seed ``i``'s evaluation (host; may compile)."""
    def final_extras(self, state: Any, i: int) -> dict:
        """What a finished seed reports beside its evaluation (e.g. the switch episode)."""
    def describe(self) -> dict:
        """Everything that rebuilds this trainer (``config.json``, shipped agents)."""
    def summary_header(self) -> dict:
        """What identifies the run in ``summary.json`` and in its checkpoints."""
    def policy(self, parts: Any) -> Policy:
        """The deterministic agent of one seed from the state's :attr:`policy_parts`."""


@dataclass(frozen=True)
class RunSpec:
    """How long to run, which seeds, when to evaluate and checkpoint."""

    episodes: int | None = None
    """Episodes per seed (the run ends when every seed has finished this many)."""
    total_steps: int | None = None
    """Environment steps per seed (all its lanes) instead of (or besides) episodes."""
    seeds: tuple[int, ...] = (0,)
    """Training seeds; seed s trains from PRNGKey(s), alone or beside others."""
    eval_at: tuple[int, ...] = PAPER_EVAL_POINTS
    """Episode counts at which to evaluate (those below ``episodes``), besides the end."""
    checkpoint_every: int = 500
    """Episodes (of the slowest seed) between checkpoints; 0 disables them."""
    seed_layout: str = "auto"
    """How several seeds run (:mod:`eahrl.rl.programs`): ``vmapped`` (one program),
    ``in-turn`` (the one-seed program on each), ``auto``: the device's
    (:func:`~eahrl.rl.programs.device_seed_layout`). A part of the fingerprint: each layout
    has its own bits."""

    def __post_init__(self):
        if self.episodes is None and self.total_steps is None:
            raise ValueError("give episodes or total_steps")
        for name, flag in (("episodes", "--episodes"), ("total_steps", "--steps")):
            value = getattr(self, name)
            if value is not None and not 1 <= value <= COUNT_LIMIT:
                raise ValueError(f"{flag}: must be between 1 and {COUNT_LIMIT:,} (the loop's "
                                 f"32-bit counters), got {value}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError("seeds must be distinct and at least one")
        if any(not 0 <= s < SEED_LIMIT for s in self.seeds):
            raise ValueError(f"--seed: seeds must be in [0, 2^32), got "
                             f"{min(self.seeds)}..{max(self.seeds)}")
        if self.checkpoint_every < 0:
            raise ValueError(f"--checkpoint-every: must be at least 0, got "
                             f"{self.checkpoint_every}")
        if any(p < 1 for p in self.eval_at):
            raise ValueError(f"--eval-at: episode counts must be positive, got "
                             f"{list(self.eval_at)}")
        if self.seed_layout not in ("auto", *SEED_LAYOUTS):
            raise ValueError(f"--seed-layout: unknown {self.seed_layout!r} (known: auto, "
                             f"{', '.join(SEED_LAYOUTS)})")

    def layout(self) -> str | None:
        """The layout of the seeds on this process's JAX backend (None: one seed)."""
        if len(self.seeds) == 1:
            return None
        if self.seed_layout == "auto":
            return device_seed_layout(jax.default_backend())
        return self.seed_layout

    def finished(self, episodes: int, steps: int) -> bool:
        return ((self.episodes is not None and episodes >= self.episodes)
                or (self.total_steps is not None and steps >= self.total_steps))


def fingerprint(trainer: Trainer, spec: RunSpec) -> str:
    """What must match for a checkpoint to be resumed by this run (the seeds' layout too
    where there are several: it changes the last bits of a result)."""
    layout = spec.layout()
    return json.dumps(io.json_safe({
        "algo": trainer.algo, **trainer.summary_header(), "episodes": spec.episodes,
        "total_steps": spec.total_steps, "seeds": list(spec.seeds), "eval_at": list(spec.eval_at),
        "checkpoint_every": spec.checkpoint_every,
        **({} if layout is None else {"seed_layout": layout})}), sort_keys=True)


def across_seeds(finals: list[dict]) -> dict:
    out = {}
    for key in finals[0]:
        values = [f[key] for f in finals]
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            arr = np.asarray(values, np.float64)
            out[key] = {"mean": float(np.mean(arr)), "std": float(np.std(arr)),
                        "min": float(np.min(arr)), "max": float(np.max(arr))}
    return out


def cut_metrics(path: Path, rows: int, columns: tuple[str, ...]) -> None:
    """Cut ``metrics.csv`` back to its header and the ``rows`` rows the checkpoint counts (the
    chunks that follow write the later ones again). Refused in one line naming the file where
    it holds fewer rows, other columns or no text: the resumed run would end with chunks
    missing from its record, and no file holds them to restore."""
    if rows == 0 and not path.exists():
        return
    try:
        lines = path.read_text().splitlines(keepends=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing, and its checkpoint counts {rows} rows in it; "
                              "they cannot be rebuilt (start again with --overwrite)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{path}: not readable as CSV text ({type(exc).__name__})") \
            from None
    kept = lines[: rows + 1]
    parsed = list(csv.reader(kept))
    renamed = bool(parsed) and any(name in RENAMED_COLUMNS for name in parsed[0])
    if renamed:  # a file written before the columns' current names: its header renamed
        parsed[0] = [RENAMED_COLUMNS.get(name, name) for name in parsed[0]]
        ending = kept[0][len(kept[0].rstrip("\r\n")):]
        kept[0] = ",".join(parsed[0]) + ending
    _check_rows(path, parsed, rows, columns)
    if renamed or len(kept) < len(lines):
        io.write_text(path, "".join(kept))


def _check_rows(path: Path, parsed: list[list[str]], rows: int,
                columns: tuple[str, ...]) -> None:
    if not parsed or parsed[0] != list(columns):
        raise CheckpointError(f"{path}: its header is not this run's columns "
                              f"({', '.join(columns[:4])}, ...)")
    if len(parsed) - 1 < rows:
        raise CheckpointError(f"{path}: holds {len(parsed) - 1} of the {rows} rows its "
                              "checkpoint counts; the missing rows cannot be rebuilt (start "
                              "again with --overwrite)")
    short = next((n for n, row in enumerate(parsed) if len(row) != len(columns)), None)
    if short is not None:
        raise CheckpointError(f"{path}: row {short} has {len(parsed[short])} fields, the "
                              f"header {len(columns)}")


def available_memory_bytes() -> int | None:
    """Memory the training state may take: the device's limit on an accelerator, the host's
    available memory on the CPU (None where neither is known)."""
    device = jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        return stats.get("bytes_limit")
    try:
        with open("/proc/meminfo") as f:
            fields = dict(line.split(":", 1) for line in f)
        return int(fields["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        return None


def check_memory(shapes, n_seeds: int) -> None:
    """Refuse, in one line and before any compilation, a run whose training state (every
    seed's replay buffer held whole) alone takes more than the memory there is."""
    need = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize
               for x in jax.tree_util.tree_leaves(shapes))
    have = available_memory_bytes()
    if have is not None and need > have:
        raise ValueError(f"--seeds {n_seeds}: the training state takes {need / 2**30:,.1f} GiB "
                         f"({need / n_seeds / 2**30:,.2f} per seed, its replay buffers held "
                         f"whole), {have / 2**30:,.1f} GiB is available; train fewer seeds at "
                         "once or give a smaller --buffer-size")


def resume_from(template, ckpt_dir: Path, fingerprint_: str, metrics_path: Path,
                columns: tuple[str, ...], layout: str | None = None):
    """(state, host bookkeeping) of the latest checkpoint, shaped like ``template`` (refused
    unless its fingerprint matches and ``metrics_path`` holds every row it counts), with the
    metrics rows written after it dropped (:func:`cut_metrics`); in the seeds' ``layout``."""
    state, meta = restore_checkpoint(ckpt_dir, template, fingerprint_)
    cut_metrics(metrics_path, meta["host"]["rows"], columns)
    return split_seeds(jax.device_put(state), layout or VMAPPED), meta["host"]


def run_training(trainer: Trainer, spec: RunSpec, out: Path, resume: bool = False,
                 on_chunk: Callable[[dict], None] | None = None,
                 on_rows: Callable[[list[dict]], None] | None = None,
                 overwrite: bool = False) -> dict:
    """Train ``spec.seeds`` together; write metrics, checkpoints and ``summary.json`` to out.

    A fresh run refuses an ``out`` that holds another run unless ``overwrite``, and any folder
    that is not a run of ours (:mod:`eahrl.rl.run_dir`); one process at a time writes a run
    (``OUT/run.lock``). ``on_chunk`` gets a dict of progress figures:
    ``{"phase": "compiling"}`` first, then after each chunk (``"training"``), before each
    evaluation (``"evaluating"``, with the seed) and at the end (``"done"``); ``on_rows``
    gets the chunk's new metrics rows (one per seed still running), e.g. for TensorBoard.
    """
    out = Path(out)
    # before the folder or its lock is made: a folder refused is left as it was, and a
    # symlink into the package gets no lock file there
    check_run_dir(out, resume, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    with run_lock(out):
        claim_run_dir(out, resume, overwrite)
        return _run(trainer, spec, out, resume, on_chunk or (lambda info: None), on_rows)


def _run(trainer: Trainer, spec: RunSpec, out: Path, resume: bool, on_chunk, on_rows) -> dict:
    ckpt_dir, metrics_path = out / "checkpoints", out / "metrics.csv"
    columns = ROW_HEAD + tuple(trainer.columns) + ROW_TAIL
    n_seeds, n_envs = len(spec.seeds), trainer.n_envs
    keys = jax.numpy.stack([jax.random.PRNGKey(s) for s in spec.seeds])
    print_ = fingerprint(trainer, spec)
    layout = spec.layout() or VMAPPED

    if resume and latest_step(ckpt_dir) is None:  # before any compilation
        raise CheckpointError(f"no checkpoint to resume from in {ckpt_dir}")
    programs = seed_programs(trainer, n_seeds, layout)
    shapes = state_shapes(keys, programs, layout)
    check_memory(shapes, n_seeds)
    if resume:  # from the state's shapes: a checkpoint of another run, or a damaged one, is
        # refused before anything is written and before the minutes of compilation
        state, host = resume_from(shapes, ckpt_dir, print_, metrics_path, columns, layout)
    else:
        host = {"chunk": 0, "rows": 0, "checkpoint": 0, "evaluations": {}, "finals": {},
                "last_checkpoint_episodes": 0}
        if metrics_path.exists():
            metrics_path.unlink()
    io.write_json(out / "config.json", {"algo": trainer.algo, "build": trainer.describe(),
                                        "fingerprint": print_, "seeds": list(spec.seeds)})
    on_chunk({"phase": "compiling"})
    init, chunk_fn = compile_seed_programs(trainer, keys, programs, layout)
    if not resume:
        state = init(keys)

    started = time.perf_counter()
    steps = np.asarray(jax.device_get(state.steps))
    steps_at_start = int(np.max(steps))
    while len(host["finals"]) < n_seeds:
        t0 = time.perf_counter()
        running = [str(seed) not in host["finals"] for seed in spec.seeds]
        if isinstance(state, SeedsInTurn):  # a finished seed is left as it finished
            state = chunk_fn(state, running)
        else:  # vmapped: a finished seed is stepped with the others, its steps not reported
            state = chunk_fn(state)
            running = [True] * n_seeds
        chunk = jax.device_get(state.chunk)
        episodes = np.asarray(jax.device_get(state.episodes))
        steps = np.asarray(jax.device_get(state.steps))
        sps = trainer.chunk_steps * n_envs / (time.perf_counter() - t0)
        host["chunk"] += 1
        rows = []
        for i, seed in enumerate(spec.seeds):
            if str(seed) in host["finals"]:
                continue
            row = {"chunk": host["chunk"], "seed": seed,
                   "global_step": int(steps[i]) * n_envs, "episodes": int(episodes[i])}
            own, index = seed_view(state, i)
            row.update(trainer.metrics_row(own, index, seed_slice(chunk, i)))
            row["charts/steps_per_s"] = sps
            rows.append(row)
            _evaluate_due(trainer, own, index, seed, int(episodes[i]), int(steps[i]), spec,
                          host, on_chunk)
        _append_rows(metrics_path, rows, columns)
        if on_rows:
            on_rows(rows)
        host["rows"] += len(rows)
        on_chunk(_progress(rows, episodes, steps, n_envs, sps * sum(running)))
        all_done = len(host["finals"]) == n_seeds
        # of the seeds that ran this chunk (a seed left as it finished counts no more)
        slowest = int(np.min(episodes[np.asarray(running)]))
        every = spec.checkpoint_every
        due = every and slowest // every > host["last_checkpoint_episodes"] // every
        if due or all_done:
            host["checkpoint"] += 1
            host["last_checkpoint_episodes"] = slowest
            # seeds in turn are stacked as a vmapped state is, their filled rows only
            save_checkpoint(ckpt_dir, host["checkpoint"], state,
                            {"fingerprint": print_, "host": host})

    per_seed = {}
    for seed in spec.seeds:
        final = host["finals"][str(seed)]
        per_seed[str(seed)] = {"final": final["metrics"], "episodes": final["episodes"],
                               "steps": final["steps"], **final["extras"],
                               "evaluations": host["evaluations"].get(str(seed), [])}
    summary = io.json_safe({
        "algo": trainer.algo, **trainer.summary_header(), "seeds": list(spec.seeds),
        "episodes": spec.episodes, "total_steps": spec.total_steps, "per_seed": per_seed,
        "across_seeds": across_seeds([host["finals"][str(s)]["metrics"] for s in spec.seeds]),
    })
    io.write_json(out / "summary.json", summary)
    on_chunk({"phase": "done", "episodes": [host["finals"][str(s)]["episodes"]
                                            for s in spec.seeds]})
    io.write_json(out / "timing.json", {"wall_s": time.perf_counter() - started,
                                        "resumed": resume,
                                        "steps_this_process": int(np.max(steps))
                                        - steps_at_start,
                                        "cpu_threads": len(available_cores()),
                                        "seed_layout": spec.layout(),
                                        "backend": jax.default_backend()})
    return summary


def _progress(rows: list[dict], episodes, steps, n_envs: int, steps_per_s: float) -> dict:
    done = [r for r in rows if r["charts/episodes_in_chunk"]]

    def mean(key):
        return float(np.mean([r[key] for r in done])) if done else float("nan")

    return {"phase": "training", "episodes": int(np.min(episodes)),
            "steps": int(np.max(steps)) * n_envs,
            "steps_per_s": steps_per_s, "success_rate": mean("charts/success_rate"),
            "episodic_return": mean("charts/episodic_return")}


def _evaluate_due(trainer: Trainer, state, i: int, seed: int, episodes: int, steps: int,
                  spec: RunSpec, host: dict, on_chunk) -> None:
    """Seed ``i``'s evaluations due at this chunk boundary (``steps``: vector steps)."""
    done_points = {e["at_episodes"] for e in host["evaluations"].get(str(seed), [])}
    env_steps = steps * trainer.n_envs
    finished = spec.finished(episodes, env_steps)
    due = [p for p in spec.eval_at if p <= episodes and p not in done_points
           and (spec.episodes is None or p < spec.episodes)]
    if not due and not finished:
        return
    on_chunk({"phase": "evaluating", "seed": seed, "final": finished})
    metrics = io.json_safe(trainer.evaluate(state, i))
    for point in due:
        host["evaluations"].setdefault(str(seed), []).append(
            {"at_episodes": point, "episodes": episodes, "steps": env_steps, "metrics": metrics})
    if finished:
        host["finals"][str(seed)] = {"episodes": episodes, "steps": env_steps,
                                     "metrics": metrics,
                                     "extras": io.json_safe(trainer.final_extras(state, i))}


def _append_rows(path: Path, rows: list[dict], columns: tuple[str, ...]) -> None:
    if not rows:
        return
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="ignore")
        if new:
            writer.writeheader()
        for row in rows:
            writer.writerow({k: row.get(k) for k in columns})


def get_path(tree, path: str):
    """The attribute at dotted ``path`` of ``tree``."""
    for name in path.split("."):
        tree = getattr(tree, name)
    return tree


def parts_namespace(parts: dict):
    """Nested SimpleNamespaces with the given {dotted path: value}: what ``Trainer.policy``
    reads, without the rest of the state."""
    root = types.SimpleNamespace()
    for path, value in parts.items():
        node = root
        *heads, last = path.split(".")
        for name in heads:
            if not hasattr(node, name):
                setattr(node, name, types.SimpleNamespace())
            node = getattr(node, name)
        setattr(node, last, value)
    return root


def select_parts(state, paths: tuple[str, ...], i: int | None = None):
    """The policy parts of a state (seed ``i`` of a state batched over seeds, if given)."""
    def pick(x):
        return x if i is None else x[i]

    return parts_namespace({p: jax.tree_util.tree_map(pick, get_path(state, p))
                            for p in paths})
