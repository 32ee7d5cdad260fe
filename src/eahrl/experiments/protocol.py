"""The paper's protocol as data: which algorithms and ablations, which budgets, which missions,
where each unit's files go, and the ``eahrl train`` command that makes each run.

Both :mod:`~eahrl.experiments.reproduce` (which runs the units) and
:mod:`~eahrl.experiments.report` (which reads their files) take it from here. Algorithms come
from the registry (:mod:`eahrl.agents.registry`: its records with ``in_protocol``, read when a
plan is made); an ablation is a registered algorithm with config overrides (``--set``
assignments), a budget is loop settings plus shared options.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from eahrl.agents.registry import ALGORITHMS, get_algorithm


def protocol_algos() -> tuple[str, ...]:
    """The protocol's algorithms: the registry's records with ``in_protocol``, in its order
    (the paper's four: the proposed EA-HRL, HAC + SAC, flat SAC, SAC + HER)."""
    return tuple(name for name, algorithm in ALGORITHMS.items() if algorithm.in_protocol)


@dataclass(frozen=True)
class Ablation:
    """A registered algorithm without one of its parts."""

    algo: str
    """The registered algorithm it changes."""
    sets: tuple[str, ...]
    """Config overrides, as ``eahrl train --set`` takes them."""
    label: str
    """Name in tables and figures."""


ABLATIONS = {
    "eahrl_no_predictor": Ablation("eahrl", ("use_predictor=false",), "HRL w/o predictor"),
    "eahrl_no_her": Ablation("eahrl", ("use_her=false",), "HRL w/o HER"),
    "eahrl_no_switch": Ablation("eahrl", ("switch_mode=never",), "HRL w/o switching"),
    "eahrl_no_margin": Ablation("eahrl", ("margin_floor=0", "adaptive_margin=false"),
                                "HRL w/o safety margin"),
    "eahrl_plus_governor": Ablation("eahrl", ("governor=true",), "HRL + governor alone"),
}
"""``--ablations``: the proposed method without one of its parts, and with the lidar speed
governor as its one addition (the governor row, :data:`VARIANTS`, adds four settings at once,
so it cannot say what the governor alone buys)."""
GOVERNOR_RECIPE = ("governor=true", "energy_price=per_metre", "adaptive_margin=false",
                   "tour_prune=0.02", "turn_cap=true")
"""The shipped governor agent's settings (README): the lidar speed governor with its
turn cap, λ per metre, the fixed margin and the pruned delivery order."""
VARIANTS = {
    "eahrl_governor": Ablation("eahrl", GOVERNOR_RECIPE, "Proposed HRL + governor"),
}
"""Beyond the paper: the proposed method as the governor agent is trained, its own
row in every reproduction beside the four algorithms (on the same ``train`` scenario)."""
EXTENSIONS = {**ABLATIONS, **VARIANTS}
TEST_ENVS = ("E1", "E2", "E3", "E4")
"""The paper's test environments: a plan's own (``Plan.test_envs``) unless it names others."""
BEYOND_PAPER_ENVS = ("recharge", "family", "windy", "gale")
"""Evaluated beside E1-E4, which the paper's tests never do: missions that need a recharge
(5 x 75 g, half charge), the ``family`` of missions (:mod:`eahrl.sim.family`: 10-64
obstacles, 1-8 survivors, 40-100 % charge), and E3's missions in wind (:mod:`eahrl.sim.wind`:
``windy``, 4-8 m/s, and ``gale``, 8-12 m/s on a 16 Wh pack). Their own table; no paper
figures."""
TEST_SEED = 0
"""Seed of the first test mission: every agent and the planner fly the same missions, and
``eahrl evaluate --scenario E1 --episodes N --seed 0`` flies them again."""
TRAIN_EVAL_SEED = 0
PAPER_POINTS = (2000, 5000, 10_000)  # Table 5's columns
LOOP_SETTINGS = ("episodes", "eval_at", "eval_episodes", "chunk_steps", "checkpoint_every",
                 "n_envs", "cpu_threads", "seed_layout")
"""The settings of :meth:`Budget.settings` that shape the loop or its process; the others are
shared options of the algorithms' configs (:data:`eahrl.agents.algorithm.SHARED_OPTIONS`)."""
TRAIN_COST = {"eahrl": 1.0, "hac": 0.95, "sac": 0.6, "sac_her": 0.4}
"""Relative wall time of one training unit per algorithm, from the paper-scale reproduction
(results/paper/runs/*/seed*/timing.json, steps per unit times seconds per step). Only the order
of the units depends on it: the longest start first, so no worker idles at the end while
another finishes a long one."""


@dataclass(frozen=True)
class Budget:
    """How much a reproduction trains and evaluates; one row of :data:`BUDGETS`."""

    episodes: int
    """Training episodes per (algorithm, seed) (paper: 10,000)."""
    eval_at: tuple[int, ...]
    """Episode counts of the evaluations during training, besides the final one (Table 5)."""
    train_eval_missions: int
    """Seeded missions of the ``train`` scenario per evaluation during training."""
    test_missions: int
    """Seeded missions per test environment E1-E4 (Table 6)."""
    seeds: int
    """Default number of seeds (paper: 3)."""
    learning_starts: int = 100
    """Environment steps (all lanes of a seed) with random actions before updates start
    (shared option)."""
    buffer_size: int = 1_000_000
    """Replay capacity per seed (shared option)."""
    chunk_steps: int = 1000
    """Environment steps per jitted chunk."""
    checkpoint_every: int = 500
    """Episodes between checkpoints."""
    switch_min_episodes: int = 1000
    """Episodes before the adaptive switch may happen (paper: after 1000; shared option of
    the algorithms that have a switch)."""
    n_envs: int = 1
    """Environments per seed (one update per vector step): on a CPU, where the updates
    dominate, 4 lanes give about 4x the episodes per wall-second for the same updates. An
    algorithm whose loop takes fewer (``Algorithm.max_envs``) gets its maximum."""
    cpu_threads: int | None = None
    """Cores per unit (``eahrl train --cpu-threads``); None: the process's own. The compiled
    programs, so the bits of a result, depend on it (:mod:`eahrl.rl.cpu_threads`): fixed, a
    unit's result is the same with any ``--jobs`` and on any machine with that many cores."""
    per_algo: dict = field(default_factory=dict)
    """Extra settings per algorithm, e.g. {"hac": {"learning_starts": 500}}."""
    bare_updates: int = 1000
    """Updates of each level timed alone for the report's update-bound limit (0: not
    measured)."""

    def settings(self, algo: str) -> dict:
        """The training settings of ``algo`` (or an ablation) under this budget, by their
        ``eahrl train`` option names."""
        algorithm = get_algorithm(base_algo(algo))
        n_envs = self.n_envs if algorithm.max_envs is None else min(self.n_envs,
                                                                     algorithm.max_envs)
        base = {"episodes": self.episodes, "eval_at": list(self.eval_at),
                "eval_episodes": self.train_eval_missions, "learning_starts":
                self.learning_starts, "buffer_size": self.buffer_size,
                "chunk_steps": self.chunk_steps, "checkpoint_every": self.checkpoint_every,
                "n_envs": n_envs}
        if "switch_min_episodes" in algorithm.options:
            base["switch_min_episodes"] = self.switch_min_episodes
        if self.cpu_threads is not None:
            base["cpu_threads"] = self.cpu_threads
        base.update(self.per_algo.get(algo, {}))
        return base


BUDGETS: dict[str, Budget] = {
    # CI and the tests: compile time dominates; every file gets written, nothing is learned.
    "smoke": Budget(episodes=2, eval_at=(1,), train_eval_missions=10, test_missions=10,
                    seeds=2, learning_starts=100, buffer_size=5_000, chunk_steps=250,
                    checkpoint_every=1, switch_min_episodes=1, bare_updates=0),
    # Sized for a 2-core CPU: 1500 episodes per run for all four on one data protocol (same
    # episodes, 4 lanes, one update per vector step, warm-up in environment steps), the
    # Table 5 points scaled to 20 % and 50 % of the run, 500 test missions per environment.
    "small": Budget(episodes=1500, eval_at=(300, 750), train_eval_missions=100,
                    test_missions=500, seeds=3, learning_starts=1000, buffer_size=300_000,
                    checkpoint_every=100, switch_min_episodes=300, n_envs=4),
    # The paper's protocol (section 5.3, Table 2): 10,000 episodes, Table 5 points, 3 seeds,
    # on the same data protocol as `small`: 4 lanes per seed, one update per vector step, a
    # warm-up of 1,000 environment steps. One core per unit: the same bits with any --jobs,
    # and two units pinned one core each train 6-9 % faster per chunk than two that share
    # both (docs/rl.md, "One core per unit").
    "paper": Budget(episodes=10_000, eval_at=(2000, 5000), train_eval_missions=200,
                    test_missions=500, seeds=3, learning_starts=1000, n_envs=4,
                    cpu_threads=1),
}


def data_protocol(budget: Budget, algos: tuple[str, ...] | None = None) -> list[dict]:
    """What each algorithm (default: :func:`protocol_algos`) trains on under ``budget``:
    episodes, environments per seed, gradient updates per environment step of each level, and
    the random warm-up in environment steps (the table of docs/reproduce.md, printed in the
    report)."""
    rows = []
    for algo in protocol_algos() if algos is None else algos:
        settings = budget.settings(algo)
        algorithm = get_algorithm(base_algo(algo))
        config = algorithm.build_config({"learning_starts": settings["learning_starts"]},
                                        ablation_sets(algo))
        n_envs = settings["n_envs"]
        updates = algorithm.updates_per_vector_step(config)
        rows.append({"algo": algo, "episodes": settings["episodes"], "n_envs": n_envs,
                     "updates_per_env_step": {k: v / n_envs for k, v in updates.items()},
                     "warmup_env_steps": settings["learning_starts"]})
    return rows


def get_budget(name: str) -> Budget:
    if name not in BUDGETS:
        raise ValueError(f"--budget: unknown budget {name!r} (known: {', '.join(BUDGETS)})")
    return BUDGETS[name]


def base_algo(algo: str) -> str:
    """The registered algorithm of ``algo`` (itself, or the one an ablation or variant
    changes)."""
    return EXTENSIONS[algo].algo if algo in EXTENSIONS else algo


def ablation_sets(algo: str) -> tuple[str, ...]:
    return EXTENSIONS[algo].sets if algo in EXTENSIONS else ()


def label(algo: str) -> str:
    """Name of an algorithm, ablation or the planner in tables and figures."""
    if algo in EXTENSIONS:
        return EXTENSIONS[algo].label
    if algo in ALGORITHMS:
        return ALGORITHMS[algo].label
    return algo.capitalize()


def paper_point(point: int, episodes: int) -> int:
    """The paper's Table 5 column nearest to ``point`` as a fraction of the training run."""
    return min(PAPER_POINTS, key=lambda p: abs(p / PAPER_POINTS[-1] - point / episodes))


LAYOUTS = {
    "processes": "each (algorithm, seed) its own `eahrl train --seeds 1` process, pinned to the "
                 "budget's cores on a CPU",
    "one_program": "each algorithm's seeds as one vmapped `eahrl train --seeds N` program, one "
                   "program at a time",
}
"""How a reproduction lays out its trainings. On a CPU, separate pinned processes use every
core (one XLA CPU program gains little from a second core: docs/rl.md); an accelerator runs
one program at a time, and a row's seeds vmapped fill it better than one seed."""


def device_layout(backend: str) -> str:
    """The layout for a JAX backend (``jax.default_backend()``): ``processes`` on the CPU,
    ``one_program`` on an accelerator."""
    return "processes" if backend == "cpu" else "one_program"


def run_dir(out: Path, algo: str, seed: int) -> Path:
    return Path(out) / "runs" / algo / f"seed{seed}"


def bare_updates_path(out: Path) -> Path:
    """The bare update rates a reproduction measured for its update-bound limit."""
    return Path(out) / "bare_updates.json"


def seeds_run_dir(out: Path, algo: str, seeds: tuple[int, ...]) -> Path:
    """The run folder of ``algo``'s ``seeds`` trained as one program (``one_program``)."""
    return Path(out) / "runs" / algo / f"seeds{seeds[0]}-{seeds[-1]}"


def seed_run(out: Path, algo: str, seed: int) -> tuple[Path, int]:
    """(run folder, seed index in it) of ``algo``'s ``seed``: its own run, or a run of several
    seeds (``seeds<a>-<b>``, whose ``unit.json`` lists them) that holds it; its own folder when
    neither exists yet."""
    own = run_dir(out, algo, seed)
    if own.is_dir():
        return own, 0
    for folder in sorted((Path(out) / "runs" / algo).glob("seeds*-*")):
        try:
            seeds = json.loads((folder / "unit.json").read_text())["seeds"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if isinstance(seeds, list) and seed in seeds:
            return folder, seeds.index(seed)
    return own, 0


def eval_dir(out: Path, algo: str, seed: int | None) -> Path:
    return Path(out) / "eval" / algo if seed is None else Path(out) / "eval" / algo / f"seed{seed}"


def train_command(algo: str, seed: int, budget: Budget, out: Path) -> list[str]:
    """The ``eahrl train`` command line that makes the same run directory."""
    return _train_args(algo, (seed,), budget.settings(algo), run_dir(out, algo, seed))


def seeds_settings(algo: str, budget: Budget) -> dict:
    """The settings of ``algo``'s seeds trained as one vmapped program: the budget's, but for
    its cores per process (a CPU pinning; that layout is for accelerators)."""
    settings = {k: v for k, v in budget.settings(algo).items() if k != "cpu_threads"}
    return dict(settings, seed_layout="vmapped")


def seeds_train_command(algo: str, seeds: tuple[int, ...], budget: Budget,
                        out: Path) -> list[str]:
    """The ``eahrl train --seeds N`` command line of ``algo``'s ``seeds`` (consecutive) as one
    program."""
    return _train_args(algo, seeds, seeds_settings(algo, budget),
                       seeds_run_dir(out, algo, seeds))


def _train_args(algo: str, seeds: tuple[int, ...], settings: dict, out: Path) -> list[str]:
    args = ["eahrl", "train", "--algo", base_algo(algo), "--scenario", "train",
            "--seeds", str(len(seeds)), "--seed", str(seeds[0]), "--out", str(out)]
    for key, value in settings.items():
        value = ",".join(map(str, value)) if isinstance(value, list) else str(value)
        args += [f"--{key.replace('_', '-')}", value]
    for assignment in ablation_sets(algo):
        args += ["--set", assignment]
    return args + ["--quiet"]
