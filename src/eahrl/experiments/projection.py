"""The expected wall time of a reproduction plan, from `eahrl bench train` figures:
what `eahrl reproduce --dry-run` prints.

    plan = make_plan("paper", seeds=None, ablations=False)
    result = project(plan, load_bench(Path("bench"), plan), default_reference_dir(), jobs=2)
    print(format_projection(result))

A training unit costs its compile (the bench's ``compile_s``), its environment steps at the
bench's environment steps per second, its evaluations during training (the budget's points
and the final one, ``train_eval_missions`` each) and its checkpoint writes (one each time the
episode count crosses a multiple of ``checkpoint_every``, and the last), both at the bench's
seconds. Its steps are episodes x steps per episode, which depend on how well the agent
flies, so they come from a reference reproduction's ``metrics.csv`` (the committed small
budget's by default): its own cumulative steps up to its last episode count, then the steps
per episode of its last 20 % of chunks, averaged over its seeds; an ablation or variant takes
its base algorithm's. Without a reference every episode is charged the scenario's
``max_steps`` (an upper bound). An evaluation unit costs one compile of the agent's rollout
and its missions of every test environment at the bench's seconds per mission; the planner
has no bench figure and is left out of the totals (said in the notes).

The update-bound limit (:mod:`eahrl.experiments.update_bound`): the gradient updates of every
training unit (after its warm-up, at its algorithm's updates per environment step) at the
bench's bare update rate of each level, divided by the CPUs; the limit over the expected wall
time is the projected efficiency.

Training units start longest-first, and each evaluation unit as soon as its agent is trained
(:meth:`eahrl.experiments.reproduce.Plan.tasks`). The projection places the evaluations after
the trainings instead, a list schedule onto ``jobs`` workers with the same total work; its
"evaluation" is what the evaluations add after the last training ends. With more workers
than cores each runs at cores/jobs of one core (the bench figures are for one process on its
own core: ``eahrl bench train --cpu-threads 1``, as a unit of the ``paper`` budget runs).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from eahrl.experiments.protocol import LOOP_SETTINGS, Budget, base_algo, data_protocol, run_dir
from eahrl.experiments.reproduce import Plan
from eahrl.experiments.update_bound import (
    format_update_bound,
    unit_updates,
    update_bound,
    update_seconds,
)

TAIL_FRACTION = 0.2
"""Share of a reference run's last chunks whose steps per episode extrapolate beyond it."""
MEASURE_CHUNKS = 3
"""Chunks per algorithm when the dry run measures the bench figures itself: enough to be past
the random warm-up at every budget, short enough for minutes per algorithm."""
BENCH_KEYS = ("algo", "n_envs", "env_steps_per_s", "compile_s", "checkpoint_s", "eval_missions",
              "evaluation_s")


@dataclass(frozen=True)
class BenchFigures:
    """What the projection takes from one `eahrl bench train --json` output."""

    algo: str
    source: str
    """The file it was read from, or "measured" (this dry run ran it)."""
    n_envs: int
    env_steps_per_s: float
    compile_s: float
    checkpoint_s: float
    eval_missions: int
    evaluation_s: float
    evaluation_compile_s: float
    """The part of ``evaluation_s`` that compiles: paid again at every evaluation during
    training (a learned policy's weights are constants of its rollout), whatever the number of
    missions."""
    scenario: str = "train"
    buffer_size: int | None = None
    load: tuple[float, float] | None = None
    cpu_threads: int | None = None
    """Cores the bench's process had (None: an older bench that did not say)."""
    bare_updates_per_s: dict[str, float] | None = None
    """Each level's bare updates per second (the bench's ``levels``; None: not in the file)."""

    @classmethod
    def from_json(cls, data: object, source: str) -> BenchFigures:
        if not isinstance(data, dict):
            raise ValueError(f"{source}: not an `eahrl bench train --json` output (no object)")
        missing = [k for k in BENCH_KEYS if data.get(k) is None]
        if missing:
            raise ValueError(f"{source}: not an `eahrl bench train --json` output with an "
                             f"evaluation (no {', '.join(missing)})")
        try:
            figures = cls(algo=str(data["algo"]), source=source, n_envs=int(data["n_envs"]),
                          env_steps_per_s=float(data["env_steps_per_s"]),
                          compile_s=float(data["compile_s"]),
                          checkpoint_s=float(data["checkpoint_s"]),
                          eval_missions=int(data["eval_missions"]),
                          evaluation_s=float(data["evaluation_s"]),
                          evaluation_compile_s=min(float(data.get("evaluation_compile_s_jax")
                                                         or 0.0), float(data["evaluation_s"])),
                          scenario=str(data.get("scenario", "train")),
                          buffer_size=data.get("buffer_size"),
                          load=tuple(data["load_average_start_end"])
                          if data.get("load_average_start_end") else None,
                          cpu_threads=None if data.get("cpu_threads") is None
                          else int(data["cpu_threads"]),
                          bare_updates_per_s=_bare_rates(data.get("levels")))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: a figure is not a number ({exc})") from None
        if figures.env_steps_per_s <= 0 or figures.eval_missions < 1 or min(
                figures.compile_s, figures.checkpoint_s, figures.evaluation_s) < 0:
            raise ValueError(f"{source}: env_steps_per_s and eval_missions must be positive and "
                             "the seconds not negative")
        return figures

    def mission_s(self) -> float:
        """Seconds of one evaluation mission, compilation apart."""
        return (self.evaluation_s - self.evaluation_compile_s) / self.eval_missions

    def evaluation_seconds(self, missions: int) -> float:
        return self.evaluation_compile_s + missions * self.mission_s()


def _bare_rates(levels: object) -> dict[str, float] | None:
    """{level: bare updates per second} of a bench's ``levels`` (None without them)."""
    if not isinstance(levels, dict) or not levels:
        return None
    rates = {str(name): float(level["bare_updates_per_s"]) for name, level in levels.items()}
    if min(rates.values()) <= 0:
        raise ValueError("a level's bare_updates_per_s is not positive")
    return rates


def base_algos(plan: Plan) -> tuple[str, ...]:
    return tuple(dict.fromkeys(base_algo(a) for a in plan.algos))


def load_bench(folder: Path, plan: Plan) -> dict[str, BenchFigures]:
    """``folder/<algo>.json`` for every base algorithm of the plan."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"--bench {folder}: no such folder")
    bench = {}
    for algo in base_algos(plan):
        path = folder / f"{algo}.json"
        if not path.is_file():
            raise FileNotFoundError(f"--bench {folder}: no {algo}.json (write it with `eahrl "
                                    f"bench train --algo {algo} --scenario train --json > "
                                    f"{path}`)")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"--bench {path}: not JSON ({exc})") from None
        try:
            bench[algo] = BenchFigures.from_json(data, str(path))
        except ValueError as exc:
            raise ValueError(f"--bench {exc}") from None
        if bench[algo].algo != algo:
            raise ValueError(f"--bench {path}: holds the figures of {bench[algo].algo!r}, "
                             f"not {algo!r}")
    return bench


def measure_bench(plan: Plan, log: Callable[[str], None] = lambda line: None,
                  chunks: int = MEASURE_CHUNKS) -> dict[str, BenchFigures]:
    """Run a short `eahrl bench train` of every base algorithm at the budget's own settings
    (lanes, chunk length, buffer, missions per evaluation), so no figure needs scaling."""
    from eahrl.bench.train import run_train_benchmark

    bench = {}
    for algo in base_algos(plan):
        s = plan.budget.settings(algo)
        options = {k: v for k, v in s.items() if k not in LOOP_SETTINGS}
        log(f"measuring {algo}: {chunks} chunks x {s['chunk_steps']} steps x {s['n_envs']} "
            f"env(s), one checkpoint, one evaluation of {s['eval_episodes']} missions")
        result = run_train_benchmark(algo, "train", n_envs=s["n_envs"], chunks=chunks,
                                     chunk_steps=s["chunk_steps"],
                                     eval_missions=s["eval_episodes"], options=options,
                                     progress=lambda line, a=algo: log(f"{a}: {line}"))
        bench[algo] = BenchFigures.from_json(dict(result, buffer_size=s["buffer_size"]),
                                             "measured")
    return bench


# --- steps per training unit -----------------------------------------------------------------


def default_reference_dir() -> Path | None:
    """The committed small-budget reproduction's runs beside the package's source, if any."""
    folder = Path(__file__).resolve().parents[3] / "results" / "small_budget" / "runs"
    return folder if folder.is_dir() else None


def read_reference(folder: Path, algo: str) -> list[list[tuple[int, int]]]:
    """(episodes, global_step) after every chunk of each reference seed of ``algo``."""
    runs = []
    for path in sorted((Path(folder) / algo).glob("seed*/metrics.csv")):
        with path.open(newline="") as f:
            try:
                rows = [(int(r["episodes"]), int(r["global_step"])) for r in csv.DictReader(f)]
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"--reference {path}: no integer episodes and global_step "
                                 f"columns ({exc})") from None
        if rows:
            runs.append(rows)
    return runs


def steps_for_episodes(rows: Sequence[tuple[int, int]], episodes: int) -> tuple[float, float]:
    """Environment steps one reference run needs for ``episodes``, and the steps per episode of
    its last chunks (what extrapolates beyond its end).

    Up to the run's last episode count its own cumulative steps (linear between chunk
    boundaries); beyond it, the last ``TAIL_FRACTION`` of its chunks' steps per episode: an
    agent that learned to fly flies longer episodes than the random warm-up did."""
    points = [(0, 0), *rows]
    k = max(1, math.ceil(TAIL_FRACTION * len(rows)))
    (e0, g0), (e1, g1) = points[-1 - k], points[-1]
    tail = (g1 - g0) / (e1 - e0) if e1 > e0 else g1 / max(e1, 1)
    if episodes >= e1:
        return g1 + (episodes - e1) * tail, tail
    for (ea, ga), (eb, gb) in zip(points, points[1:], strict=False):
        if eb >= episodes:
            return ga + (gb - ga) * (episodes - ea) / max(eb - ea, 1), tail
    raise AssertionError("unreachable: episodes < the last count")


@dataclass(frozen=True)
class StepsEstimate:
    steps: int
    """Environment steps (all lanes), rounded up to whole chunks: a run ends at a chunk's end."""
    steps_per_episode: float
    """The tail's steps per episode (the reference's mean), or the upper bound."""
    source: str


def expected_steps(algo: str, budget: Budget, reference: Path | None,
                   max_steps: int) -> StepsEstimate:
    s = budget.settings(algo)
    per_chunk = s["chunk_steps"] * s["n_envs"]
    runs = read_reference(reference, base_algo(algo)) if reference is not None else []
    if runs:
        estimates = [steps_for_episodes(rows, s["episodes"]) for rows in runs]
        steps = sum(e[0] for e in estimates) / len(runs)
        tail = sum(e[1] for e in estimates) / len(runs)
        source = f"reference {base_algo(algo)} ({len(runs)} seeds)"
    else:
        steps, tail, source = s["episodes"] * max_steps, float(max_steps), "upper bound"
    return StepsEstimate(math.ceil(steps / per_chunk) * per_chunk, tail, source)


# --- units and schedule ----------------------------------------------------------------------


def schedule(seconds: Iterable[float], workers: int, in_order: bool = False) -> float:
    """Makespan of ``seconds`` placed longest-first (or ``in_order``), each on the worker free
    first."""
    loads = [0.0] * max(1, workers)
    for s in (seconds if in_order else sorted(seconds, reverse=True)):
        loads[loads.index(min(loads))] += s
    return max(loads)


def core_share(jobs: int, cpus: int) -> float:
    return min(1.0, cpus / jobs)


def train_row(algo: str, seed: int, budget: Budget, bench: BenchFigures,
              steps: StepsEstimate, updates_per_env_step: dict[str, float] | None = None
              ) -> dict:
    s = budget.settings(algo)
    episodes, every = s["episodes"], s["checkpoint_every"]
    chunks = steps.steps // (s["chunk_steps"] * s["n_envs"])
    # one evaluation per point below the end, and the final; points inside one chunk share one
    evaluations = min(len({p for p in s["eval_at"] if p < episodes}) + 1, chunks)
    checkpoints = min(math.ceil(episodes / every), chunks) if every else 1
    train_s = steps.steps / bench.env_steps_per_s
    evaluation_s = evaluations * bench.evaluation_seconds(s["eval_episodes"])
    checkpoint_s = checkpoints * bench.checkpoint_s
    updates = unit_updates(steps.steps, s["learning_starts"], updates_per_env_step or {})
    return {"kind": "train", "unit": f"train {algo} seed {seed}", "algo": algo, "seed": seed,
            "episodes": episodes, "steps": steps.steps,
            "steps_per_episode": steps.steps_per_episode, "steps_source": steps.source,
            "train_s": train_s, "evaluations": evaluations, "evaluation_s": evaluation_s,
            "checkpoints": checkpoints, "checkpoint_s": checkpoint_s,
            "compile_s": bench.compile_s,
            "seconds": bench.compile_s + train_s + evaluation_s + checkpoint_s,
            "updates": updates, "update_s": update_seconds(updates, bench.bare_updates_per_s),
            "status": "to run"}


def eval_row(algo: str, seed: int | None, budget: Budget, bench: BenchFigures | None,
             envs: Sequence[str]) -> dict:
    """The evaluation unit of ``algo`` flying ``envs`` (those whose files are missing)."""
    missions = budget.test_missions
    # the rollout compiles once per agent: the environments differ in values, not shapes
    seconds = None if bench is None else (bench.evaluation_compile_s * bool(envs)
                                          + len(envs) * missions * bench.mission_s())
    return {"kind": "eval", "unit": f"eval {algo}" + ("" if seed is None else f" seed {seed}"),
            "algo": algo, "seed": seed, "envs": list(envs), "missions": missions,
            "seconds": seconds, "status": "to run" if envs else "kept"}


def _eval_todo(plan: Plan, out: Path | None, algo: str, seed: int | None) -> tuple[str, ...]:
    """The environments of ``plan`` that ``eahrl reproduce`` would still fly for this unit
    (read only)."""
    if out is None:
        return plan.eval_envs
    folder = Path(out) / "eval" / algo
    folder = folder if seed is None else folder / f"seed{seed}"
    return tuple(env for env in plan.eval_envs if not (folder / f"{env}.json").is_file())


def project(plan: Plan, bench: dict[str, BenchFigures], reference: Path | None, jobs: int,
            cpus: int | None = None, out: Path | None = None,
            max_steps: int | None = None) -> dict:
    """Every unit of ``plan`` with its expected seconds, the totals and the wall time with
    ``jobs`` workers on ``cpus`` cores (default: this machine's). Units whose files ``out``
    already holds are kept by a rerun, so they count 0 s."""
    if jobs < 1:
        raise ValueError(f"--jobs: must be at least 1, got {jobs}")
    if max_steps is None:
        from eahrl.sim.scenarios import load_scenario

        max_steps = int(load_scenario("train").max_steps)
    cpus = cpus or os.cpu_count() or 1
    budget, notes = plan.budget, []
    for algo, figures in bench.items():
        n_envs = budget.settings(algo)["n_envs"]
        if figures.n_envs != n_envs:
            notes.append(f"{algo}: the bench ran {figures.n_envs} env(s) per seed, the budget "
                         f"trains {n_envs}: its env steps/s is not the run's (`eahrl bench "
                         f"train --algo {algo} --n-envs {n_envs} --json`)")
        if budget.cpu_threads is not None and figures.cpu_threads != budget.cpu_threads:
            had = "an unknown number of" if figures.cpu_threads is None else figures.cpu_threads
            notes.append(f"{algo}: the bench ran on {had} core(s), each unit runs on "
                         f"{budget.cpu_threads} (`eahrl bench train --algo {algo} "
                         f"--cpu-threads {budget.cpu_threads} --json`)")
        if figures.scenario != "train":
            notes.append(f"{algo}: the bench ran on {figures.scenario!r}, the units on 'train'")
        if figures.buffer_size not in (None, budget.buffer_size):
            notes.append(f"{algo}: the bench's buffer holds {figures.buffer_size:,} "
                         f"transitions, the budget's {budget.buffer_size:,}: a checkpoint's "
                         "seconds follow the buffer's size")
    steps = {a: expected_steps(a, budget, reference, max_steps) for a in plan.algos}
    rates = {r["algo"]: r["updates_per_env_step"] for r in data_protocol(budget, plan.algos)}
    if any(e.source == "upper bound" for e in steps.values()):
        where = "no reference folder" if reference is None else f"no runs in {reference}"
        notes.append(f"steps: {where} for " + ", ".join(
            a for a, e in steps.items() if e.source == "upper bound")
            + f"; every episode charged the scenario's max_steps ({max_steps}), an upper bound")
    units = []
    for s in plan.seeds:
        for a in plan.algos:
            row = train_row(a, s, budget, bench[base_algo(a)], steps[a], rates[a])
            kept = out is not None and (run_dir(out, a, s) / "summary.json").is_file()
            units.append(dict(row, status="kept", seconds=0.0, update_s=0.0) if kept else row)
    units += [eval_row(a, s, budget, bench[base_algo(a)], _eval_todo(plan, out, a, s))
              for a in plan.algos for s in plan.seeds]
    units.append(eval_row("planner", None, budget, None,
                          _eval_todo(plan, out, "planner", None)))
    notes.append("planner: no bench figure; its evaluation unit is not in the totals")

    def phase(kind: str) -> list[float]:
        return [u["seconds"] for u in units if u["kind"] == kind and u["seconds"] is not None]

    share = core_share(jobs, cpus)
    # the trainings longest first, then each evaluation as a worker frees up (the evaluations
    # of the first agents trained overlap the last trainings; this ignores that an evaluation
    # waits for its own training, which matters only when the evaluations outlast it)
    train_wall = schedule(phase("train"), jobs) / share
    wall = schedule(sorted(phase("train"), reverse=True) + sorted(phase("eval"), reverse=True),
                    jobs, in_order=True) / share
    eval_wall = wall - train_wall
    update_s = [u["update_s"] for u in units if u["kind"] == "train"]
    if any(s is None for s in update_s):
        notes.append("update-bound limit: not computed, a bench file holds no bare update "
                     "rates (`levels`; `eahrl bench train --json` writes them)")
    bound = update_bound(None if any(s is None for s in update_s) else sum(update_s), cpus,
                         train_wall + eval_wall)
    return {"budget": plan.budget_name, "algos": list(plan.algos), "seeds": list(plan.seeds),
            "episodes": budget.episodes, "jobs": jobs, "cpus": cpus, "core_share": share,
            "reference": None if reference is None else str(reference),
            "bench": {a: asdict(f) for a, f in bench.items()}, "units": units,
            "train_cpu_s": sum(phase("train")), "eval_cpu_s": sum(phase("eval")),
            "total_cpu_s": sum(phase("train")) + sum(phase("eval")),
            "train_wall_s": train_wall, "eval_wall_s": eval_wall,
            "wall_s": train_wall + eval_wall, **bound, "notes": notes}


# --- the table -------------------------------------------------------------------------------


def _hms(seconds: float) -> str:
    return f"{seconds:,.0f} s ({seconds / 3600:.1f} h)"


def format_projection(p: dict) -> str:
    sources = sorted({f["source"] if f["source"] == "measured" else str(Path(f["source"]).parent)
                      for f in p["bench"].values()})
    lines = [f"dry run: eahrl reproduce --budget {p['budget']}: {len(p['algos'])} algorithms x "
             f"{len(p['seeds'])} seeds, {p['episodes']:,} episodes each; nothing trained",
             "bench figures: " + ("measured now (short `eahrl bench train` runs)"
                                  if sources == ["measured"] else
                                  ", ".join(sources) + " (<algo>.json)"),
             f"steps per episode: {p['reference'] or 'upper bound (max_steps)'}", "",
             f"{'unit':<30}{'status':>8}{'episodes':>10}{'steps':>12}{'steps/ep':>10}"
             f"{'train s':>10}{'evals (s)':>14}{'ckpts (s)':>12}{'compile s':>11}"
             f"{'total s':>10}"]
    for u in p["units"]:
        if u["kind"] == "train":
            evals = f"{u['evaluations']} ({u['evaluation_s']:,.0f})"
            ckpts = f"{u['checkpoints']} ({u['checkpoint_s']:,.0f})"
            lines.append(f"{u['unit']:<30}{u['status']:>8}{u['episodes']:>10,}"
                         f"{u['steps']:>12,}{u['steps_per_episode']:>10.1f}"
                         f"{u['train_s']:>10,.0f}{evals:>14}{ckpts:>12}"
                         f"{u['compile_s']:>11,.0f}{u['seconds']:>10,.0f}")
        else:
            what = f"{', '.join(u['envs'])} x {u['missions']} missions"
            seconds = "n/a" if u["seconds"] is None else f"{u['seconds']:,.0f}"
            lines.append(f"{u['unit']:<30}{u['status']:>8}  {what:<87}{seconds:>10}")
    n_train = sum(u["kind"] == "train" for u in p["units"])
    lines += ["", f"CPU time: training {n_train} units {p['train_cpu_s']:,.0f} s + evaluation "
                  f"{len(p['units']) - n_train} units {p['eval_cpu_s']:,.0f} s = "
                  f"{_hms(p['total_cpu_s'])} at one core",
              f"expected wall time with --jobs {p['jobs']} on {p['cpus']} CPUs "
              f"({p['core_share']:.2g} of a core per worker, units longest-first): training "
              f"{p['train_wall_s']:,.0f} s + evaluation after it {p['eval_wall_s']:,.0f} s = "
              f"{_hms(p['wall_s'])} (the tables, figures and report after them not included)"]
    if p.get("update_bound_s") is not None:
        lines.append(format_update_bound(p, p["cpus"], "expected wall time", "projected"))
    return "\n".join(lines + [f"note: {n}" for n in p["notes"]])
