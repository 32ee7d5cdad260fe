"""`eahrl reproduce`: the paper's comparison (Tables 5 and 6, Figs. 5-11) from one command.

    run_reproduce("smoke", Path("repro"), seeds=None, ablations=False, backend="local")

The unit of work is one training run per (algorithm, seed) on the ``train`` scenario, in
``OUT/runs/<algo>/seed<k>/`` — an ordinary ``eahrl train --seeds 1 --seed k`` run directory
(``unit.json`` beside it holds the equivalent command) — then one evaluation unit per trained
agent, which flies the same seeded missions of E1-E4 (``OUT/eval/<algo>/seed<k>/<env>.json``),
and the planner once per environment (``OUT/eval/planner/<env>.json``). Units are independent,
so they run one after the other in this process, in ``--jobs N`` processes, or as Ray tasks;
each unit's result depends only on its (algorithm, seed, budget), so every backend writes the
same files. Finished work is kept: a run with ``summary.json`` (same settings) is skipped, an
interrupted one resumes from its checkpoint, an evaluation file that exists is kept. Tables,
figures and ``report.md`` are then rebuilt from the files (:mod:`eahrl.experiments.report`).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from eahrl import io

ALGOS = ("eahrl", "hac", "sac", "sac_her")
"""The paper's four algorithms: the proposed EA-HRL, HAC + SAC, flat SAC, SAC + HER."""
ABLATIONS = {
    "eahrl_no_predictor": ("--no-predictor",),
    "eahrl_no_her": ("--no-her",),
    "eahrl_no_switch": ("--switch", "never"),
}
"""``--ablations``: the proposed method without one of its parts (``eahrl train`` flags)."""
TEST_ENVS = ("E1", "E2", "E3", "E4")
TEST_SEED = 0
"""Seed of the first test mission: every agent and the planner fly the same missions, and
``eahrl evaluate --scenario E1 --episodes N --seed 0`` flies them again."""
TRAIN_EVAL_SEED = 0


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
    """Seeded missions per test environment E1-E4 (Table 6; the issue asks for >= 500)."""
    seeds: int
    """Default number of seeds (paper: 3)."""
    learning_starts: int = 100
    buffer_size: int = 1_000_000
    chunk_steps: int = 1000
    checkpoint_every: int = 500
    switch_min_episodes: int = 1000
    """eahrl: episodes before the adaptive switch may happen (paper: after 1000)."""
    n_envs: int = 1
    """Environments per seed (one SAC update per vector step): on a CPU, where the updates
    dominate, 4 lanes give about 4x the episodes per wall-second for the same updates. HAC's
    loop has one environment per seed and ignores it."""
    per_algo: dict = field(default_factory=dict)
    """Extra ``eahrl train`` options per algorithm, e.g. {"hac": {"learning_starts": 500}}."""

    def settings(self, algo: str) -> dict:
        """The training options of ``algo`` under this budget (``eahrl train`` names)."""
        base = {"episodes": self.episodes, "eval_at": list(self.eval_at),
                "eval_episodes": self.train_eval_missions, "learning_starts":
                self.learning_starts, "buffer_size": self.buffer_size,
                "chunk_steps": self.chunk_steps, "checkpoint_every": self.checkpoint_every,
                "n_envs": 1 if base_algo(algo) == "hac" else self.n_envs}
        if base_algo(algo) == "eahrl":
            base["switch_min_episodes"] = self.switch_min_episodes
        base.update(self.per_algo.get(algo, {}))
        return base


BUDGETS: dict[str, Budget] = {
    # CI and the tests: compile time dominates; every file gets written, nothing is learned.
    "smoke": Budget(episodes=2, eval_at=(1,), train_eval_missions=10, test_missions=10,
                    seeds=2, learning_starts=100, buffer_size=5_000, chunk_steps=250,
                    checkpoint_every=1, switch_min_episodes=1),
    # What fitted this project's 2-core CPU in one session (about 1.5 h for everything): 1500
    # episodes per run (HAC 500: its one-environment loop is about 4x slower per episode), the
    # Table 5 points scaled to 20 % and 50 % of the run, 500 test missions per environment.
    "small": Budget(episodes=1500, eval_at=(300, 750), train_eval_missions=100,
                    test_missions=500, seeds=3, learning_starts=1000, buffer_size=300_000,
                    checkpoint_every=100, switch_min_episodes=300, n_envs=4,
                    per_algo={"hac": {"episodes": 500, "eval_at": [100, 250]}}),
    # The paper's protocol (section 5.3, Table 2): 10,000 episodes, Table 5 points, 3 seeds.
    "paper": Budget(episodes=10_000, eval_at=(2000, 5000), train_eval_missions=200,
                    test_missions=500, seeds=3),
}
PAPER_POINTS = (2000, 5000, 10_000)  # Table 5's columns


def get_budget(name: str) -> Budget:
    if name not in BUDGETS:
        raise ValueError(f"--budget: unknown budget {name!r} (known: {', '.join(BUDGETS)})")
    return BUDGETS[name]


def base_algo(algo: str) -> str:
    return "eahrl" if algo in ABLATIONS else algo


def paper_point(point: int, episodes: int) -> int:
    """The paper's Table 5 column nearest to ``point`` as a fraction of the training run."""
    return min(PAPER_POINTS, key=lambda p: abs(p / PAPER_POINTS[-1] - point / episodes))


def run_dir(out: Path, algo: str, seed: int) -> Path:
    return Path(out) / "runs" / algo / f"seed{seed}"


def eval_dir(out: Path, algo: str, seed: int | None) -> Path:
    return Path(out) / "eval" / algo if seed is None else Path(out) / "eval" / algo / f"seed{seed}"


def train_command(algo: str, seed: int, budget: Budget, out: Path) -> list[str]:
    """The ``eahrl train`` command line that makes the same run directory."""
    s = budget.settings(algo)
    args = ["eahrl", "train", "--algo", base_algo(algo), "--scenario", "train",
            "--seeds", "1", "--seed", str(seed), "--out", str(run_dir(out, algo, seed))]
    for key, value in s.items():
        value = ",".join(map(str, value)) if isinstance(value, list) else str(value)
        args += [f"--{key.replace('_', '-')}", value]
    return args + list(ABLATIONS.get(algo, ())) + ["--quiet"]


# --- the units -------------------------------------------------------------------------------


def enable_compile_cache(out: Path) -> None:
    """Share compiled XLA programs between units, processes and resumed runs (on disk under
    ``OUT/cache/jax``): a second seed then skips the compilation the first one paid for."""
    import jax

    if jax.config.jax_compilation_cache_dir is None and not os.environ.get(
            "JAX_COMPILATION_CACHE_DIR"):
        jax.config.update("jax_compilation_cache_dir", str((Path(out) / "cache" / "jax")
                                                           .resolve()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def _train_config(algo: str, budget: Budget):
    """The agent/loop configuration exactly as ``eahrl train`` builds it for these options
    (so ``eahrl train ... --resume`` continues a reproduction's run)."""
    from eahrl.rl.sac import SACConfig

    s = budget.settings(algo)
    low = SACConfig(buffer_size=s["buffer_size"], learning_starts=s["learning_starts"])
    flags = ABLATIONS.get(algo, ())
    if base_algo(algo) in ("eahrl", "hac"):
        from eahrl.experiments.hac import HACConfig
        from eahrl.rl.algos.eahrl import EAHRLConfig

        if algo == "hac":
            return HACConfig(low=low, high=replace(low, learning_starts=0))
        return EAHRLConfig(
            llc=low, hlc=EAHRLConfig().hlc, use_predictor="--no-predictor" not in flags,
            use_her="--no-her" not in flags,
            switch_mode="never" if "--switch" in flags else "adaptive",
            switch_min_episodes=s["switch_min_episodes"],
            her_strategies=("future", "failure"))
    from eahrl.experiments.train import TrainConfig

    return TrainConfig(sac=low, n_envs=s["n_envs"], chunk_steps=s["chunk_steps"])


def train_unit(out: str, algo: str, seed: int, budget_name: str) -> dict:
    """Train ``algo`` with ``seed`` under the budget into its run directory (or skip/resume)."""
    from eahrl.experiments.runner import RunSpec

    out = Path(out)
    enable_compile_cache(out)
    budget = get_budget(budget_name)
    directory = run_dir(out, algo, seed)
    unit = {"budget": budget_name, "algo": algo, "seed": seed,
            "settings": budget.settings(algo), "command": train_command(algo, seed, budget, out)}
    unit_path = directory / "unit.json"
    if unit_path.exists():
        previous = json.loads(unit_path.read_text())
        theirs = dict(previous.get("settings") or {}, budget=previous.get("budget"))
        ours = dict(unit["settings"], budget=budget_name)
        differ = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        if differ:
            raise ValueError(f"{directory} was made with other settings ({', '.join(differ)} "
                             f"differ); use a fresh --out or the same budget")
        if (directory / "summary.json").exists():
            return {"unit": f"train {algo} seed {seed}", "status": "kept"}
    from eahrl.experiments.checkpoint import latest_step

    resume = unit_path.exists() and latest_step(directory / "checkpoints") is not None
    io.write_json(unit_path, unit)
    s = budget.settings(algo)
    spec = RunSpec(algo=base_algo(algo), episodes=s["episodes"], seeds=(seed,),
                   eval_at=tuple(s["eval_at"]), checkpoint_every=s["checkpoint_every"])
    started = time.perf_counter()
    config = _train_config(algo, budget)
    if base_algo(algo) in ("eahrl", "hac"):
        from eahrl.experiments.hierarchical_runner import run_eahrl
        from eahrl.sim.scenarios import load_scenario

        run_eahrl(load_scenario("train"), config, spec, directory, n_envs=s["n_envs"],
                  chunk_steps=s["chunk_steps"], eval_episodes=s["eval_episodes"],
                  eval_seed=TRAIN_EVAL_SEED, resume=resume)
    else:
        from eahrl.experiments.runner import run_training
        from eahrl.rl.algos import build_task

        task = build_task(algo, "train", eval_episodes=s["eval_episodes"],
                          eval_seed=TRAIN_EVAL_SEED)
        run_training(task, config, spec, directory, resume=resume)
    return {"unit": f"train {algo} seed {seed}", "status": "resumed" if resume else "trained",
            "wall_s": time.perf_counter() - started}


def eval_unit(out: str, algo: str, seed: int | None, budget_name: str) -> dict:
    """Fly the budget's test missions of E1-E4 with a trained agent (or the planner)."""
    from eahrl.evaluation import evaluate
    from eahrl.sim.scenarios import load_scenario

    out = Path(out)
    budget = get_budget(budget_name)
    name = f"eval {algo}" + ("" if seed is None else f" seed {seed}")
    folder = eval_dir(out, algo, seed)
    todo = []
    for env in TEST_ENVS:
        path = folder / f"{env}.json"
        if path.exists():
            if json.loads(path.read_text()).get("episodes") != budget.test_missions:
                raise ValueError(f"{path} has another number of missions than budget "
                                 f"{budget_name!r}; use a fresh --out")
        else:
            todo.append(env)
    if not todo:
        return {"unit": name, "status": "kept"}
    enable_compile_cache(out)
    started = time.perf_counter()
    if algo == "planner":
        from eahrl.policies import get_policy

        policy, source = get_policy("planner"), None
    else:
        from eahrl.experiments.agents import load_agent

        source = run_dir(out, algo, seed)
        policy, _ = load_agent(source)
    for env in todo:
        result = evaluate(policy, load_scenario(env), budget.test_missions, seed=TEST_SEED)
        result.update(algo=algo, train_seed=seed, run_dir=None if source is None
                      else str(source.relative_to(out)))
        io.write_json(folder / f"{env}.json", io.json_safe(result))
    return {"unit": name, "status": "evaluated", "wall_s": time.perf_counter() - started}


# --- backends --------------------------------------------------------------------------------


def _run_local(calls: list[tuple[Callable, tuple]], jobs: int, log) -> list[dict]:
    results = []
    if jobs == 1:
        for i, (fn, args) in enumerate(calls, 1):
            results.append(fn(*args))
            _log_result(log, i, len(calls), results[-1])
        return results
    import concurrent.futures as cf
    import multiprocessing

    # spawn, not fork: a forked JAX runtime deadlocks; each worker is a fresh interpreter
    with cf.ProcessPoolExecutor(max_workers=jobs,
                                mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(fn, *args) for fn, args in calls]
        for i, future in enumerate(cf.as_completed(futures), 1):
            results.append(future.result())
            _log_result(log, i, len(calls), results[-1])
    return results


def _run_ray(calls: list[tuple[Callable, tuple]], log) -> list[dict]:
    import ray

    remotes = {fn: ray.remote(num_cpus=1)(fn) for fn, _ in calls}
    pending = [remotes[fn].remote(*args) for fn, args in calls]
    results = []
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        results.append(ray.get(done[0]))
        _log_result(log, len(results), len(calls), results[-1])
    return results


def _log_result(log, i: int, n: int, result: dict) -> None:
    wall = f" in {result['wall_s']:.0f} s" if "wall_s" in result else ""
    log(f"[{i}/{n}] {result['unit']}: {result['status']}{wall}")


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    import socket

    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address: expected HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ValueError(f"--address {address}: no Ray cluster reachable "
                         f"({exc.strerror or type(exc).__name__})") from None


def start_ray(address: str | None, jobs: int) -> None:
    """``ray.init`` on a local instance (address None) or an existing cluster; one-line
    errors for a missing ray or an unreachable address."""
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'eahrl[ray]'") from None
    if address not in (None, "auto", "local"):
        _check_reachable(address)  # ray.init itself retries an unreachable address for minutes
    kwargs = {"include_dashboard": False, "log_to_driver": False}
    if address is None:
        kwargs["num_cpus"] = jobs if jobs > 1 else None
    try:
        ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"--address {address}: no Ray cluster reachable ({first})") from None


@dataclass
class Plan:
    budget_name: str
    budget: Budget
    algos: tuple[str, ...]
    seeds: tuple[int, ...]

    def train_calls(self, out: Path):
        # every algorithm's first seed before any second one: with --jobs N the later seeds
        # then find the first one's programs in the compilation cache
        return [(train_unit, (str(out), a, s, self.budget_name))
                for s in self.seeds for a in self.algos]

    def eval_calls(self, out: Path):
        return ([(eval_unit, (str(out), a, s, self.budget_name))
                 for a in self.algos for s in self.seeds]
                + [(eval_unit, (str(out), "planner", None, self.budget_name))])


def make_plan(budget_name: str, seeds: int | None, ablations: bool) -> Plan:
    budget = get_budget(budget_name)
    n = budget.seeds if seeds is None else seeds
    if n < 1:
        raise ValueError(f"--seeds: must be at least 1, got {n}")
    algos = ALGOS + (tuple(ABLATIONS) if ablations else ())
    return Plan(budget_name, budget, algos, tuple(range(n)))


def run_reproduce(budget_name: str, out: Path, seeds: int | None = None,
                  ablations: bool = False, backend: str = "local", address: str | None = None,
                  jobs: int = 1, command: str | None = None,
                  log: Callable[[str], None] | None = None) -> dict:
    """Train, evaluate, and write the tables, figures and report; see the module docstring."""
    from eahrl.experiments import report

    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    if backend not in ("local", "ray"):
        raise ValueError(f"--backend: unknown backend {backend!r} (local, ray)")
    if jobs < 1:
        raise ValueError(f"--jobs: must be at least 1, got {jobs}")
    if address is not None and backend != "ray":
        raise ValueError("--address is for --backend ray")
    plan = make_plan(budget_name, seeds, ablations)
    started = time.perf_counter()
    if backend == "ray":
        start_ray(address, jobs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    def run(calls):
        return _run_ray(calls, log) if backend == "ray" else _run_local(calls, jobs, log)

    log(f"reproduce --budget {budget_name}: {len(plan.algos)} algorithms x "
        f"{len(plan.seeds)} seeds, {plan.budget.episodes} episodes each, then "
        f"{plan.budget.test_missions} missions of each of {', '.join(TEST_ENVS)}; "
        f"output in {out}")
    units = run(plan.train_calls(out)) + run(plan.eval_calls(out))
    if backend == "ray":
        import ray

        ray.shutdown()
    enable_compile_cache(out)
    log("tables, figures and report ...")
    wall = time.perf_counter() - started
    written = report.write_all(out, plan, units, command=command, backend=backend, jobs=jobs,
                               wall_s=wall, log=log)
    return {"out": str(out), "budget": budget_name, "budget_settings": asdict(plan.budget),
            "wall_s": time.perf_counter() - started, "written": written}
