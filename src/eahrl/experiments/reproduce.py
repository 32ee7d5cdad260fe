"""`eahrl reproduce`: the paper's comparison (Tables 5 and 6, Figs. 5-11) from one command.

    run_reproduce("smoke", Path("repro"), seeds=None, ablations=False, backend="local")

The unit of work is one training run per (algorithm, seed) on the ``train`` scenario, in
``OUT/runs/<algo>/seed<k>/`` — an ordinary ``eahrl train --seeds 1 --seed k`` run directory
(``unit.json`` beside it holds the equivalent command) — then one evaluation unit per trained
agent, which flies the same seeded missions of the plan's test environments (E1-E4) and
``recharge`` (``OUT/eval/<algo>/seed<k>/<env>.json``), and the planner once per environment
(``OUT/eval/planner/<env>.json``). Units (:class:`Unit`) are independent, so they run one after
the other in this process, in ``--jobs N`` processes, or as Ray tasks;
trainings start longest first, each evaluation once its agent is trained. A unit's result
depends only on its (algorithm, seed, budget) and on the number of cores its process had,
which a budget with ``cpu_threads`` fixes by pinning each local worker to cores of its own
(Ray's workers are not pinned), so the local backends write the same files whatever
``--jobs`` is. Finished work is kept: a run with ``summary.json`` (same settings) is skipped, an
interrupted one resumes from its checkpoint, an evaluation file that exists is kept. Tables,
figures and ``report.md`` are then rebuilt from the files (:mod:`eahrl.experiments.report`).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from eahrl import io
from eahrl.experiments.protocol import (
    ABLATIONS,
    BEYOND_PAPER_ENVS,
    LAYOUTS,
    LOOP_SETTINGS,
    TEST_ENVS,
    TEST_SEED,
    TRAIN_COST,
    TRAIN_EVAL_SEED,
    VARIANTS,
    Budget,
    ablation_sets,
    bare_updates_path,
    base_algo,
    device_layout,
    eval_dir,
    get_budget,
    protocol_algos,
    run_dir,
    seed_run,
    seeds_run_dir,
    seeds_settings,
    seeds_train_command,
    train_command,
)
from eahrl.rl.compile_cache import enable_compile_cache

# --- the units -------------------------------------------------------------------------------


def make_unit_trainer(algo: str, budget: Budget):
    """The trainer of ``algo`` (or an ablation) exactly as its :func:`train_command` builds
    it, so ``eahrl train ... --resume`` continues a reproduction's run."""
    from eahrl.agents.registry import get_algorithm
    from eahrl.rl.driver import LoopConfig

    s = budget.settings(algo)
    algorithm = get_algorithm(base_algo(algo))
    options = {k: v for k, v in s.items() if k not in LOOP_SETTINGS}
    config = algorithm.build_config(options, ablation_sets(algo))
    loop = LoopConfig(n_envs=s["n_envs"], chunk_steps=s["chunk_steps"],
                      eval_episodes=s["eval_episodes"], eval_seed=TRAIN_EVAL_SEED)
    return algorithm.make_trainer(config, "train", loop)


def train_unit(out: str, algo: str, seed: int, budget_name: str) -> dict:
    """Train ``algo`` with ``seed`` under the budget into its run directory (or skip/resume)."""
    budget = get_budget(budget_name)
    unit = {"budget": budget_name, "algo": algo, "seed": seed,
            "settings": budget.settings(algo),
            "command": train_command(algo, seed, budget, Path(out))}
    return _train(Path(out), algo, (seed,), budget_name, run_dir(out, algo, seed), unit,
                  _train_name(algo, seed))


def train_seeds_unit(out: str, algo: str, seeds: tuple[int, ...], budget_name: str) -> dict:
    """Train ``algo``'s ``seeds`` as one vmapped program (the ``one_program`` layout) into one
    run directory, ``OUT/runs/<algo>/seeds<a>-<b>`` (or skip/resume)."""
    budget, seeds = get_budget(budget_name), tuple(seeds)
    unit = {"budget": budget_name, "algo": algo, "seeds": list(seeds),
            "settings": seeds_settings(algo, budget),
            "command": seeds_train_command(algo, seeds, budget, Path(out))}
    return _train(Path(out), algo, seeds, budget_name, seeds_run_dir(out, algo, seeds), unit,
                  _seeds_train_name(algo, seeds))


def _train(out: Path, algo: str, seeds: tuple[int, ...], budget_name: str, directory: Path,
           unit: dict, name: str) -> dict:
    from eahrl.rl.driver import RunSpec, run_training

    enable_compile_cache()  # also for workers that did not start from the CLI (Ray)
    budget = get_budget(budget_name)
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
            return {"unit": name, "status": "kept"}
    from eahrl.rl.checkpoint import latest_step

    resume = unit_path.exists() and latest_step(directory / "checkpoints") is not None
    io.write_json(unit_path, unit)
    s = budget.settings(algo)
    spec = RunSpec(episodes=s["episodes"], seeds=seeds, eval_at=tuple(s["eval_at"]),
                   checkpoint_every=s["checkpoint_every"],
                   seed_layout=unit["settings"].get("seed_layout", "auto"))
    started = time.perf_counter()
    # the unit owns its directory: a start that never reached a checkpoint starts again
    run_training(make_unit_trainer(algo, budget), spec, directory, resume=resume,
                 overwrite=not resume)
    return {"unit": name, "status": "resumed" if resume else "trained",
            "wall_s": time.perf_counter() - started}


def bare_updates_unit(out: str, budget_name: str, algos: tuple[str, ...]) -> dict:
    """Time ``budget.bare_updates`` updates of every level of each algorithm's networks
    alone (:func:`eahrl.bench.updates.bare_update_rates`), in a process like the trainings'
    (pinned to the budget's cores on a CPU): the rates of the report's update-bound limit,
    in ``OUT/bare_updates.json``. Kept when that file holds the same algorithms and count."""
    import jax

    from eahrl.agents.registry import get_algorithm
    from eahrl.bench.updates import bare_update_rates
    from eahrl.rl.cpu_threads import available_cores

    path = bare_updates_path(out)
    budget = get_budget(budget_name)
    bases = tuple(dict.fromkeys(base_algo(a) for a in algos))
    if path.is_file():
        previous = json.loads(path.read_text())
        if (sorted(previous.get("rates", {})) == sorted(bases)
                and previous.get("updates") == budget.bare_updates):
            return {"unit": BARE_UPDATES_NAME, "status": "kept"}
    enable_compile_cache()
    started, load = time.perf_counter(), os.getloadavg()[0]
    rates = {algo: bare_update_rates(get_algorithm(algo).update_levels(
        make_unit_trainer(algo, budget)), budget.bare_updates) for algo in bases}
    io.write_json(path, {"rates": rates, "updates": budget.bare_updates,
                         "cpu_threads": len(available_cores()),
                         "backend": jax.default_backend(),
                         "load_average_start_end": [load, os.getloadavg()[0]]})
    return {"unit": BARE_UPDATES_NAME, "status": "measured",
            "wall_s": time.perf_counter() - started}


def eval_unit(out: str, algo: str, seed: int | None, budget_name: str, envs: tuple[str, ...],
              missions: int) -> dict:
    """Fly ``missions`` seeded missions (the plan's: the budget's or ``--test-missions``) of
    each of ``envs`` (the plan's: E1-E4, ``recharge`` and ``family``) with a trained agent
    (or the planner)."""
    from eahrl.family_evaluation import evaluate_named

    out = Path(out)
    name = _eval_name(algo, seed)
    folder = eval_dir(out, algo, seed)
    todo = []
    for env in envs:
        path = folder / f"{env}.json"
        if path.exists():
            if json.loads(path.read_text()).get("episodes") != missions:
                raise ValueError(f"{path} has another number of missions than {missions} "
                                 f"(budget {budget_name!r}); use a fresh --out")
        else:
            todo.append(env)
    if not todo:
        return {"unit": name, "status": "kept"}
    enable_compile_cache()
    started = time.perf_counter()
    if algo == "planner":
        from eahrl.policies import get_policy

        policy, source = get_policy("planner"), None
    else:
        from eahrl.agents.loading import load_run_policy

        source, index = seed_run(out, algo, seed)
        policy, _ = load_run_policy(source, index)
    for env in todo:
        result = evaluate_named(policy, env, missions, seed=TEST_SEED)
        result.update(algo=algo, train_seed=seed, run_dir=None if source is None
                      else str(source.relative_to(out)))
        io.write_json(folder / f"{env}.json", io.json_safe(result))
    return {"unit": name, "status": "evaluated", "wall_s": time.perf_counter() - started}


# --- backends --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Unit:
    """One unit to run: ``fn(*args)``, once the unit named ``after`` (if any) has finished."""

    name: str
    fn: Callable
    args: tuple
    after: str | None = None


def _take_ready(pending: list[Unit], done: set[str]) -> Unit | None:
    """The first pending unit whose prerequisite is done (the list is in priority order)."""
    for i, unit in enumerate(pending):
        if unit.after is None or unit.after in done:
            return pending.pop(i)
    return None


def _run_local(units: list[Unit], jobs: int, log, cpu_threads: int | None = None) -> list[dict]:
    """Run the units in their order, each as soon as its prerequisite is done and a worker is
    free; with ``cpu_threads``, every unit runs in a worker process pinned to that many cores of
    its own (also with one job: this process has already started JAX on all its cores)."""
    pending, done, results = list(units), set(), []

    def finish(unit: Unit, result: dict) -> None:
        done.add(unit.name)
        results.append(result)
        _log_result(log, len(results), len(units), result)

    if jobs == 1 and cpu_threads is None:
        while (unit := _take_ready(pending, done)) is not None:
            finish(unit, unit.fn(*unit.args))
        return results
    import concurrent.futures as cf
    import multiprocessing

    from eahrl.rl.cpu_threads import available_cores, pin_worker

    # spawn, not fork: a forked JAX runtime deadlocks; each worker is a fresh interpreter
    context = multiprocessing.get_context("spawn")
    pinning = {}
    if cpu_threads is not None:
        slots = context.Queue()
        for k in range(jobs):
            slots.put(k)
        pinning = {"initializer": pin_worker,
                   "initargs": (slots, available_cores(), cpu_threads)}
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=context, **pinning) as pool:
        running = {}
        while pending or running:
            while len(running) < jobs and (unit := _take_ready(pending, done)) is not None:
                running[pool.submit(unit.fn, *unit.args)] = unit
            if not running:
                raise RuntimeError(f"units wait on units that never run: "
                                   f"{', '.join(t.name for t in pending)}")
            finished, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
            for future in finished:
                finish(running.pop(future), future.result())
    return results


def _run_ray(units: list[Unit], log) -> list[dict]:
    import ray

    remotes = {u.fn: ray.remote(num_cpus=1)(u.fn) for u in units}
    results = []
    # trainings first, then the evaluations (which read the trained agents)
    for phase in ([u for u in units if u.after is None], [u for u in units if u.after]):
        pending = [remotes[u.fn].remote(*u.args) for u in phase]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            results.append(ray.get(finished[0]))
            _log_result(log, len(results), len(units), results[-1])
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
    test_envs: tuple[str, ...] = TEST_ENVS
    """The test environments of the tables and figures (scenario presets or files)."""
    layout: str = "processes"
    """How the trainings run (:data:`eahrl.experiments.protocol.LAYOUTS`): each seed its own
    process, or each algorithm's seeds as one program."""

    @property
    def eval_envs(self) -> tuple[str, ...]:
        """Every environment each agent and the planner fly: the test ones and ``recharge``."""
        return self.test_envs + BEYOND_PAPER_ENVS

    def train_command(self, algo: str, seed: int, out: Path) -> list[str]:
        """The ``eahrl train`` command of the run that trains ``algo``'s ``seed``."""
        if self.layout == "one_program":
            return seeds_train_command(algo, self.seeds, self.budget, out)
        return train_command(algo, seed, self.budget, out)

    def runs(self) -> list[tuple[str, int]]:
        """Every (algorithm, seed) that is trained."""
        return [(a, s) for a in self.algos for s in self.seeds]

    def training_dirs(self, out: Path) -> list[Path]:
        """The run folder of every training unit."""
        if self.layout == "one_program":
            return [seeds_run_dir(out, a, self.seeds) for a in self.algos]
        return [run_dir(out, a, s) for a, s in self.runs()]

    def _train_unit_name(self, algo: str, seed: int) -> str:
        """The name of the training unit that trains ``algo``'s ``seed``."""
        if self.layout == "one_program":
            return _seeds_train_name(algo, self.seeds)
        return _train_name(algo, seed)

    def train_units(self, out: Path) -> list[Unit]:
        """The training units, longest first (:data:`TRAIN_COST`), so that no worker is left
        with a long unit after the others are done; among equals, every algorithm's first
        seed before any second one, so the later seeds find the first one's programs in the
        compilation cache. With the ``one_program`` layout, one unit per algorithm."""
        if self.layout == "one_program":
            algos = sorted(self.algos, key=lambda a: -TRAIN_COST.get(base_algo(a), 1.0))
            return [Unit(_seeds_train_name(a, self.seeds), train_seeds_unit,
                         (str(out), a, self.seeds, self.budget_name)) for a in algos]
        runs = sorted(self.runs(),
                      key=lambda run: (-TRAIN_COST.get(base_algo(run[0]), 1.0), run[1]))
        return [Unit(_train_name(a, s), train_unit, (str(out), a, s, self.budget_name))
                for a, s in runs]

    def eval_units(self, out: Path) -> list[Unit]:
        """The evaluation units: each agent's after its training, the planner's any time."""
        flown = (self.budget_name, self.eval_envs, self.budget.test_missions)
        return ([Unit(_eval_name(a, s), eval_unit, (str(out), a, s, *flown),
                      after=self._train_unit_name(a, s))
                 for a in self.algos for s in self.seeds]
                + [Unit(_eval_name("planner", None), eval_unit,
                        (str(out), "planner", None, *flown))])

    def units(self, out: Path) -> list[Unit]:
        """Every unit in priority order: the evaluations before the trainings, so that each
        agent is evaluated as soon as it is trained (an evaluation waits for its training).
        A run stopped midway then has every finished agent's evaluation, which needs the
        agent's checkpoint, and results/ keeps no checkpoints. Ray runs them in two phases.
        The bare updates of the update-bound limit come first, timed beside the first
        trainings as the trainings run beside each other."""
        bare = ([Unit(BARE_UPDATES_NAME, bare_updates_unit,
                      (str(out), self.budget_name, self.algos))]
                if self.budget.bare_updates else [])
        return bare + self.eval_units(out) + self.train_units(out)


def _train_name(algo: str, seed: int) -> str:
    return f"train {algo} seed {seed}"


def _seeds_train_name(algo: str, seeds: tuple[int, ...]) -> str:
    return f"train {algo} seeds {seeds[0]}-{seeds[-1]}"


BARE_UPDATES_NAME = "bare updates"


def _eval_name(algo: str, seed: int | None) -> str:
    return f"eval {algo}" + ("" if seed is None else f" seed {seed}")


def make_plan(budget_name: str, seeds: int | None, ablations: bool,
              only: tuple[str, ...] | None = None, test_missions: int | None = None,
              layout: str = "processes") -> Plan:
    """The rows and seeds to train: the protocol's algorithms (:func:`protocol_algos`) and the
    variants, with the ablations if asked; ``only`` picks rows by name instead (the ablation
    study trains ``eahrl`` and its ablations alone), kept in the protocol's order so that the
    proposed method leads.
    ``test_missions`` replaces the budget's missions per test environment; ``layout`` is
    how the trainings run (:data:`~eahrl.experiments.protocol.LAYOUTS`)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout: unknown {layout!r} (known: {', '.join(LAYOUTS)})")
    budget = get_budget(budget_name)
    n = budget.seeds if seeds is None else seeds
    if n < 1:
        raise ValueError(f"--seeds: must be at least 1, got {n}")
    if test_missions is not None:
        if test_missions < 1:
            raise ValueError(f"--test-missions: must be at least 1, got {test_missions}")
        budget = replace(budget, test_missions=test_missions)
    algos = protocol_algos()
    every = algos + tuple(VARIANTS) + tuple(ABLATIONS)
    if only is not None:
        unknown = [name for name in only if name not in every]
        if unknown or not only:
            raise ValueError(f"--only: unknown row(s) {', '.join(unknown) or '(none given)'} "
                             f"(known: {', '.join(every)})")
        algos = tuple(name for name in every if name in only)
    else:
        algos = algos + tuple(VARIANTS) + (tuple(ABLATIONS) if ablations else ())
    return Plan(budget_name, budget, algos, tuple(range(n)), layout=layout)


def check_run_options(backend: str, address: str | None, jobs: int) -> None:
    """The backend, its address and the number of jobs, before any work (the dry run too)."""
    if backend not in ("local", "ray"):
        raise ValueError(f"--backend: unknown backend {backend!r} (local, ray)")
    if jobs < 1:
        raise ValueError(f"--jobs: must be at least 1, got {jobs}")
    if address is not None and backend != "ray":
        raise ValueError("--address is for --backend ray")


def check_out_dir(out: Path, plan: Plan | None = None) -> None:
    """Refuse, writing nothing, an ``out`` that is an ``eahrl train`` run's folder (its marker,
    :mod:`eahrl.rl.run_dir`): a reproduction keeps its runs under ``OUT/runs`` and never
    writes a run's files at the top, so such a folder is a mistake (a reproduction's files
    would be mixed into that run's). With the ``plan``, also refuse now, not hours into the
    work, a unit's run folder that its training would refuse: one holding files that are
    not its run's."""
    from eahrl.rl.run_dir import RunDirError, foreign_files, run_entries

    found = run_entries(Path(out))
    if found:
        raise RunDirError(f"--out {out}: holds an `eahrl train` run ({', '.join(found)}), not a "
                          "reproduction; give a folder of its own (the reproduction's runs go "
                          "in OUT/runs)")
    for directory in () if plan is None else plan.training_dirs(Path(out)):
        if (directory / "summary.json").exists() and (directory / "unit.json").exists():
            continue  # a finished unit is kept as it is, whatever lies beside it
        foreign = foreign_files(directory)
        if foreign:
            shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
            raise RunDirError(f"--out {out}: {directory} holds files that are not its run's "
                              f"({shown}); move them out, or give another --out")


def run_reproduce(budget_name: str, out: Path, seeds: int | None = None,
                  ablations: bool = False, backend: str = "local", address: str | None = None,
                  jobs: int = 1, command: str | None = None, only: tuple[str, ...] | None = None,
                  test_missions: int | None = None,
                  log: Callable[[str], None] | None = None, layout: str | None = None) -> dict:
    """Train, evaluate, and write the tables, figures and report; see the module docstring.
    ``layout`` None: the device's (:func:`~eahrl.experiments.protocol.device_layout` of
    ``jax.default_backend()``; Ray's tasks are processes)."""
    import jax

    from eahrl.experiments import report

    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    check_run_options(backend, address, jobs)
    device = jax.default_backend()
    if layout is None:
        layout = "processes" if backend == "ray" else device_layout(device)
    plan = make_plan(budget_name, seeds, ablations, only, test_missions, layout)
    check_out_dir(out, plan)
    started = time.perf_counter()
    if backend == "ray":
        start_ray(address, jobs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)

    units = plan.units(out)

    log(f"reproduce --budget {budget_name}: {len(plan.algos)} algorithms x "
        f"{len(plan.seeds)} seeds, {plan.budget.episodes} episodes each, then "
        f"{plan.budget.test_missions} missions of each of {', '.join(plan.eval_envs)}; "
        f"output in {out}")
    log(f"layout on the {device} backend: {LAYOUTS[layout]}")
    if backend == "ray":
        results = _run_ray(units, log)
    elif layout == "one_program":
        if jobs > 1:
            log(f"--jobs {jobs}: not used, the {device} runs one program at a time")
        results = _run_local(units, 1, log)  # in this process, which holds the device
    else:
        results = _run_local(units, jobs, log, plan.budget.cpu_threads)
    if backend == "ray":
        import ray

        ray.shutdown()
    enable_compile_cache()
    log("tables, figures and report ...")
    wall = time.perf_counter() - started
    written = report.write_all(out, plan, results, command=command, backend=backend, jobs=jobs,
                               wall_s=wall, log=log, device=device)
    return {"out": str(out), "budget": budget_name, "budget_settings": asdict(plan.budget),
            "layout": layout, "device": device, "wall_s": time.perf_counter() - started,
            "written": written}
