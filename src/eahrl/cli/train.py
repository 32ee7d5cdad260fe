"""`eahrl train`: train an agent on a scenario, several seeds at once, resumable."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from eahrl.agents.algorithm import SHARED_OPTIONS as SHARED
from eahrl.cli.common import RegistryHelp, echo_json, fail_cleanly

MAX_SEEDS = 256  # seeds trained at once, each with its own replay buffer in memory


CPU_THREADS_HELP = ("Cores for this process (XLA's CPU threads), set before JAX starts; results "
                    "depend on the count, so `eahrl reproduce` gives each unit 1 (default: all "
                    "the process may use).")


def _describe_progress(info: dict, unit: str, total: int) -> tuple[str, int | None, str]:
    """(phase text, completed count or None, stats) of one progress event of the driver."""
    phase = info.get("phase")
    if phase == "compiling":
        return "compiling the training program", None, ""
    if phase == "evaluating":
        what = "final evaluation" if info["final"] else "evaluation"
        return f"{what}, seed {info['seed']}", None, ""
    if phase == "done":
        return "done", total, "episodes per seed " + ", ".join(map(str, info["episodes"]))
    success = info["success_rate"]
    stats = (f"episodes {info['episodes']}  success "
             f"{'-' if success != success else f'{success:.0%}'}  "
             f"return {info['episodic_return']:.1f}  {info['steps_per_s']:.0f} steps/s")
    done = info["episodes" if unit == "episodes" else "steps"]
    return f"training ({unit})", min(done, total), stats


@contextlib.contextmanager
def _progress(total: int, unit: str, quiet: bool):
    """Progress on stderr: a rich bar on a terminal, plain lines otherwise (a log file);
    nothing with ``quiet``. Phases (compiling, training, evaluations) are named; the count
    stops at the asked total (the run ends at the first chunk boundary past it)."""
    if quiet:
        yield lambda info: None
        return
    if not sys.stderr.isatty():
        def line(info: dict) -> None:
            phase, done, stats = _describe_progress(info, unit, total)
            count = "" if done is None else f" {done}/{total}"
            print(f"[train] {phase}{count} {stats}".rstrip(), file=sys.stderr, flush=True)

        yield line
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), "{task.fields[stats]}", console=Console(stderr=True),
                  transient=True) as progress:
        task = progress.add_task("compiling the training program", total=total, stats="")

        def update(info: dict) -> None:
            phase, done, stats = _describe_progress(info, unit, total)
            fields = {"description": phase}
            if done is not None:
                fields["completed"] = done
            if stats or info.get("phase") == "training":
                fields["stats"] = stats
            progress.update(task, **fields)

        yield update


@contextlib.contextmanager
def _tensorboard(out: Path, enabled: bool):
    """A sink for metrics rows: TensorBoard scalars per seed under OUT/tensorboard/seed_S."""
    if not enabled:
        yield None
        return
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        raise ValueError("--tensorboard needs tensorboardX: pip install tensorboardX") from None
    writers: dict[int, SummaryWriter] = {}

    def write(rows: list[dict]) -> None:
        for row in rows:
            seed = row["seed"]
            if seed not in writers:
                writers[seed] = SummaryWriter(str(out / "tensorboard" / f"seed_{seed}"))
            for key, value in row.items():
                if "/" in key and value == value:  # namespaced figures; NaN means none
                    writers[seed].add_scalar(key, value, row["global_step"])

    try:
        yield write
    finally:
        for w in writers.values():
            w.close()


EXIT_INTERRUPTED = 130  # 128 + SIGINT: what a shell reports for a Ctrl-C
EXIT_TERMINATED = 143  # 128 + SIGTERM: what a scheduler or supervisor that sent it expects


@contextlib.contextmanager
def _sigterm_as_ctrl_c() -> Iterator[list[int]]:
    """While the block runs, SIGTERM (`kill`, a batch scheduler's or a container's stop)
    stops the run as Ctrl-C does; yields the SIGTERMs caught, which set the exit status."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught  # only the main thread may set handlers: SIGTERM keeps its own
        return

    def on_sigterm(signum, frame):
        caught.append(signum)
        # whatever Ctrl-C does at this moment, so a SIGTERM during a checkpoint write is held
        # back until the write is whole, as a Ctrl-C is (eahrl.rl.checkpoint)
        handler = signal.getsignal(signal.SIGINT)
        if callable(handler):
            handler(signal.SIGINT, frame)
        else:  # Ctrl-C ignored (a background job) or left to the system: stop all the same
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield caught
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)


def _command_words(ctx, leave_out: tuple[str, ...]) -> list[str]:
    """`eahrl train` with the options given on its command line, rebuilt from what the parser
    read (an in-process call's sys.argv is another program's), less those in ``leave_out``."""
    words = ["eahrl", ctx.info_name]
    for param in ctx.command.params:
        source = ctx.get_parameter_source(param.name)
        if param.name in leave_out or getattr(source, "name", None) != "COMMANDLINE":
            continue
        value, option = ctx.params[param.name], max(param.opts, key=len)
        if getattr(param, "is_flag", False):
            if value:
                words.append(option)
            elif param.secondary_opts:
                words.append(max(param.secondary_opts, key=len))
        elif param.multiple:
            for v in value:
                words += [option, str(v)]
        else:
            words += [option, str(value)]
    return words


def _seeds_note(spec) -> str | None:
    """One line where several seeds in this process cannot pay on this machine: on a CPU
    they share the process's cores (in turn: one seed at a time on all of them; vmapped: one
    program), where separate processes of one core each use every core."""
    import jax

    from eahrl.rl.cpu_threads import available_cores

    layout, cores = spec.layout(), len(available_cores())
    if layout is None or jax.default_backend() != "cpu":
        return None
    if cores > 1:
        return (f"note: {len(spec.seeds)} seeds {layout} in one process on {cores} CPU cores; "
                f"one process per seed with --cpu-threads 1 uses the cores better (as `eahrl "
                f"reproduce --jobs {min(cores, len(spec.seeds))}` runs its units)")
    if layout == "vmapped":
        return ("note: vmapped seeds on a CPU compile longer than seeds in turn and end "
                "elsewhere than their --seeds 1 runs; --seed-layout in-turn is the CPU's")
    return None


def _algorithms_help() -> str:
    """Every registered algorithm with its settings (read when --help is printed)."""
    from eahrl.agents import settings
    from eahrl.agents.algorithm import SHARED_OPTIONS
    from eahrl.agents.registry import ALGORITHMS

    lines = ["Algorithms and their settings (any of them with --set FIELD=VALUE; "
             "`--algo A --list-settings` prints each with its default and meaning):", ""]
    for algo in ALGORITHMS.values():
        options = ", ".join("--" + o.replace("_", "-") for o in algo.options
                            if o in SHARED_OPTIONS)
        lines.append(f"{algo.name}: {algo.summary}. Settings: "
                     f"{', '.join(settings.groups(algo.config_type))}. Options: {options}.")
        lines.append("")
    return "\n".join(lines)


class _TrainCommand(RegistryHelp):
    """Its epilog lists the registry's algorithms, built only when help is asked for (the
    registry imports JAX and every agent)."""

    def format_help(self, ctx, formatter):
        self.epilog = _algorithms_help()
        return super().format_help(ctx, formatter)


def _list_settings(algo_name: str, config) -> None:
    from eahrl.agents import settings

    for path, value, doc in settings.settings(type(config), config):
        shown = ",".join(map(str, value)) if isinstance(value, tuple) else value
        typer.echo(f"{path} = {shown}" + (f"    # {doc}" if doc else ""))


def register(app: typer.Typer) -> None:
    @app.command("train", cls=_TrainCommand)
    @fail_cleanly
    def train(
        ctx: typer.Context,
        algo: Annotated[str, typer.Option(
            help="Algorithm from the registry (listed below): {algorithms}.")]
        = "sac",
        scenario: Annotated[str, typer.Option(
            "--scenario", "-s",
            help="Preset ({presets}), a TOML scenario file, or a toy: pendulum, pointgoal."
        )] = "train",
        episodes: Annotated[int | None, typer.Option(help="Episodes per seed.")] = None,
        steps: Annotated[int | None, typer.Option(
            help="Environment steps per seed (instead of, or besides, --episodes).")] = None,
        seeds: Annotated[int, typer.Option(
            help="Seeds trained in one process (see --seed-layout).")] = 1,
        seed: Annotated[int, typer.Option(help="First seed: seeds are SEED .. SEED+S-1.")] = 0,
        seed_layout: Annotated[str, typer.Option(
            help="How several seeds run: vmapped (one program: an accelerator's layout), "
                 "in-turn (the one-seed program on each, the same bits as --seeds 1 runs: the "
                 "CPU's), or auto (by the JAX backend).")] = "auto",
        out: Annotated[Path, typer.Option(help="Run directory: metrics, checkpoints, summary.")]
        = Path("runs/train"),
        resume: Annotated[Path | None, typer.Option(
            help="Continue the run whose checkpoints are in this directory (same as --out).")]
        = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Start afresh in an --out that holds a run, clearing that run "
                                "(without it such an --out is refused).")] = False,
        eval_at: Annotated[str, typer.Option(
            help="Comma-separated episode counts to evaluate at (besides the end).")]
        = "2000,5000,10000",
        eval_episodes: Annotated[int, typer.Option(help="Seeded missions per evaluation.")]
        = 200,
        eval_seed: Annotated[int, typer.Option(help="Seed of the first evaluation mission.")]
        = 0,
        checkpoint_every: Annotated[int, typer.Option(
            help="Episodes between checkpoints (0: only at the end).")] = 500,
        chunk_steps: Annotated[int, typer.Option(
            help="Environment steps per jitted chunk (metrics stream between chunks).")] = 1000,
        n_envs: Annotated[int, typer.Option(help="Environments per seed.")] = 1,
        hidden: Annotated[str | None, typer.Option(help=SHARED["hidden"])] = None,
        buffer_size: Annotated[int | None, typer.Option(help=SHARED["buffer_size"])] = None,
        batch_size: Annotated[int | None, typer.Option(help=SHARED["batch_size"])] = None,
        learning_rate: Annotated[float | None, typer.Option(help=SHARED["learning_rate"])]
        = None,
        learning_starts: Annotated[int | None, typer.Option(help=SHARED["learning_starts"])]
        = None,
        her_strategy: Annotated[str | None, typer.Option(help=SHARED["her_strategy"])] = None,
        n_sampled_goal: Annotated[int | None, typer.Option(help=SHARED["n_sampled_goal"])]
        = None,
        no_predictor: Annotated[bool, typer.Option(
            "--no-predictor", help=SHARED["no_predictor"])] = False,
        no_her: Annotated[bool, typer.Option("--no-her", help=SHARED["no_her"])] = False,
        switch: Annotated[str | None, typer.Option(help=SHARED["switch"])] = None,
        switch_min_episodes: Annotated[int | None, typer.Option(
            help=SHARED["switch_min_episodes"])] = None,
        set_: Annotated[list[str] | None, typer.Option(
            "--set", help="FIELD=VALUE: any setting of the algorithm's config, dotted for "
                          "nested ones (llc.learning_rate=1e-4, horizon=10, "
                          "rewards.r_l5=30); repeatable, applied after the options above.")]
        = None,
        list_settings: Annotated[bool, typer.Option(
            "--list-settings", help="Print every setting of --algo (after the options and "
                                    "--set given) with its meaning, and exit.")] = False,
        tensorboard: Annotated[bool, typer.Option(
            help="Also write the metrics as TensorBoard events to OUT/tensorboard "
                 "(needs tensorboardX).")] = False,
        cpu_threads: Annotated[int | None, typer.Option(help=CPU_THREADS_HELP)] = None,
        quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
    ) -> None:
        """Train any registered algorithm; write OUT/config.json, metrics.csv, checkpoints and
        summary.json.

        Ctrl-C or SIGTERM stops the run (a checkpoint being written is finished
        first), keeps its last checkpoint and prints the command that continues it;
        the exit status is 130 after Ctrl-C, 143 after SIGTERM.
        """

        from eahrl.rl.cpu_threads import apply_cpu_threads

        apply_cpu_threads(cpu_threads)  # first: before anything starts JAX

        from eahrl.agents.registry import get_algorithm
        from eahrl.rl.driver import LoopConfig, RunSpec, run_training

        algorithm = get_algorithm(algo)
        options = {"hidden": hidden, "buffer_size": buffer_size, "batch_size": batch_size,
                   "learning_rate": learning_rate, "learning_starts": learning_starts,
                   "her_strategy": her_strategy, "n_sampled_goal": n_sampled_goal,
                   "no_predictor": no_predictor or None, "no_her": no_her or None,
                   "switch": switch, "switch_min_episodes": switch_min_episodes}
        config = algorithm.build_config(options, set_ or [])
        if list_settings:
            _list_settings(algo, config)
            return
        if episodes is None and steps is None:
            raise ValueError("give --episodes N (or --steps N)")
        if seeds < 1:
            raise ValueError(f"--seeds: must be at least 1, got {seeds}")
        if algorithm.max_envs is not None and n_envs > algorithm.max_envs:
            raise ValueError(f"--n-envs: {algo} trains at most {algorithm.max_envs} "
                             f"environment(s) per seed, got {n_envs} (use --seeds for more)")
        if resume is not None and resume.resolve() != out.resolve():
            if out != Path("runs/train"):
                raise ValueError("--resume DIR continues in DIR; give the same --out or none")
            out = resume
        if resume is not None and not resume.is_dir():
            raise ValueError(f"--resume {resume}: no such run directory")
        if out.resolve() == Path.cwd().resolve():
            raise ValueError("--out: give a folder for the run, not the current directory")
        if resume is not None:  # refused before the trainer is built (run_training checks again)
            from eahrl.rl.run_dir import check_run_dir

            check_run_dir(out, resume=True, overwrite=overwrite)
        try:
            eval_points = tuple(int(x) for x in eval_at.split(",") if x.strip())
        except ValueError:
            raise ValueError("--eval-at takes comma-separated integers") from None
        loop = LoopConfig(n_envs=n_envs, chunk_steps=chunk_steps, eval_episodes=eval_episodes,
                          eval_seed=eval_seed)
        if seeds > MAX_SEEDS:
            raise ValueError(f"--seeds: at most {MAX_SEEDS} at once, got {seeds}")
        spec = RunSpec(episodes=episodes, total_steps=steps,
                       seeds=tuple(range(seed, seed + seeds)), eval_at=eval_points,
                       checkpoint_every=checkpoint_every, seed_layout=seed_layout)
        from eahrl.cli.paths import check_dir_creatable

        # creates nothing: a scenario refused next leaves no empty --out behind (the driver
        # creates the folder when the run starts)
        check_dir_creatable(out, "--out")
        trainer = algorithm.make_trainer(config, scenario, loop)
        unit = "episodes" if episodes is not None else "steps"
        if not quiet and (note := _seeds_note(spec)):
            typer.echo(note, err=True)
        if not quiet:
            typer.echo(f"work goes in chunks of {chunk_steps} steps x {n_envs} environment(s) "
                       f"per seed: the run stops at the first chunk end past the asked "
                       f"{unit}, and summary.json records the true counts", err=True)
        terminated: list[int] = []
        try:
            with _progress(episodes if episodes is not None else steps, unit, quiet) as update, \
                    _tensorboard(out, tensorboard) as on_rows, \
                    _sigterm_as_ctrl_c() as terminated:
                summary = run_training(trainer, spec, out, resume=resume is not None,
                                       on_chunk=update, on_rows=on_rows, overwrite=overwrite)
        except KeyboardInterrupt:
            import shlex

            from eahrl.rl.checkpoint import latest_step

            again = _command_words(ctx, leave_out=("out", "resume", "overwrite"))
            if latest_step(out / "checkpoints") is None:
                typer.echo(f"interrupted before the first checkpoint; start again with: "
                           f"{shlex.join([*again, '--out', str(out), '--overwrite'])}",
                           err=True)
            else:
                typer.echo(f"interrupted: {out} keeps its last checkpoint; continue with: "
                           f"{shlex.join([*again, '--resume', str(out)])}", err=True)
            raise typer.Exit(code=EXIT_TERMINATED if terminated else EXIT_INTERRUPTED) from None
        echo_json({"out": str(out), "across_seeds": summary["across_seeds"]})


def register_bench(bench: typer.Typer) -> None:
    """`eahrl bench sac` and `eahrl bench train` (added to the `bench` group that
    sim_commands creates)."""

    @bench.command("train", cls=RegistryHelp)
    @fail_cleanly
    def bench_train(
        algo: Annotated[str, typer.Option(
            help="Algorithm from the registry: {algorithms}.")] = "sac",
        scenario: Annotated[str, typer.Option(
            "--scenario", "-s", help="Preset ({presets}), a TOML scenario file, or a toy "
                                     "(pendulum, pointgoal).")] = "train",
        n_envs: Annotated[int, typer.Option(help="Environments per seed (lanes).")] = 4,
        chunks: Annotated[int, typer.Option(
            help="Chunks of the loop to time; a bare-update block of each level follows "
                 "each chunk (more chunks: a steadier figure; docs/rl.md).")] = 8,
        chunk_steps: Annotated[int, typer.Option(
            help="Vector steps per jitted chunk (as `eahrl train --chunk-steps`).")] = 1000,
        eval_missions: Annotated[int, typer.Option(
            help="Seeded missions of the one timed evaluation (0: none).")] = 500,
        seed: Annotated[int, typer.Option(help="Training seed (in [0, 2^32)).")] = 0,
        buffer_size: Annotated[int | None, typer.Option(help=SHARED["buffer_size"])] = None,
        set_: Annotated[list[str] | None, typer.Option(
            "--set", help="FIELD=VALUE: any setting of the algorithm's config, as for `eahrl "
                          "train` (repeatable).")] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")]
        = False,
        cpu_threads: Annotated[int | None, typer.Option(help=CPU_THREADS_HELP)] = None,
        quiet: Annotated[bool, typer.Option(help="No progress lines on stderr.")] = False,
    ) -> None:
        """The training loop of an algorithm on the real task against the bare jitted updates
        of its own networks (every level, at its own batch and size; blocks timed between the
        loop's chunks), and the seconds of one checkpoint write and one evaluation. Figures:
        updates/s (per level, that the loop really ran; compilation excluded and reported
        apart), bare updates/s, loop/bare (the bare seconds the loop's own update counts would
        take, over the loop's seconds), environment steps/s, seconds per checkpoint and per
        evaluation, the load average at the start and the end (docs/rl.md)."""

        from eahrl.rl.cpu_threads import apply_cpu_threads

        apply_cpu_threads(cpu_threads)  # first: before anything starts JAX
        from eahrl.cli.common import check_between
        from eahrl.sim.core import SEED_LIMIT

        check_between("--n-envs", n_envs, 1, 65_536)
        check_between("--chunks", chunks, 1, 10_000)
        check_between("--chunk-steps", chunk_steps, 1, 1_000_000)
        check_between("--eval-missions", eval_missions, 0, 1_000_000)
        check_between("--seed", seed, 0, SEED_LIMIT - 1)
        if buffer_size is not None:
            check_between("--buffer-size", buffer_size, 1, 2**31 - 1)
        from eahrl.bench.train import run_train_benchmark, summary_table

        def say(line: str) -> None:
            if not quiet:
                typer.echo(f"[bench train] {line}", err=True)

        result = run_train_benchmark(algo, scenario, n_envs=n_envs, chunks=chunks,
                                     chunk_steps=chunk_steps, eval_missions=eval_missions,
                                     seed=seed, options={"buffer_size": buffer_size},
                                     sets=set_ or [], progress=say)
        if as_json:
            echo_json(result)
        else:
            typer.echo(summary_table(result))

    @bench.command("sac")
    @fail_cleanly
    def bench_sac(
        env: Annotated[str, typer.Option(help="Benchmark problem: pendulum.")] = "pendulum",
        steps: Annotated[int, typer.Option(help="Environment steps per seed.")] = 20_000,
        seeds: Annotated[int, typer.Option(help="Seeds trained at once (vmapped).")] = 1,
        chunk_steps: Annotated[int, typer.Option(
            help="Steps per jitted chunk (1 to 1,000,000).")] = 1000,
        seed: Annotated[int, typer.Option(
            help="First seed (seeds are seed, seed+1, ...; all in [0, 2^32)).")] = 0,
        target_update_interval: Annotated[int, typer.Option(
            help="Updates between target-critic moves (paper Table 2: 5; SBX and SB3 as "
                 "configured in benchmarks/sac_peers.py move them every update).")] = 5,
        gym_eval_episodes: Annotated[int, typer.Option(
            help="Also score the trained actor on Gymnasium's Pendulum-v1 from reset(seed="
                 "10000 + i), i < N: the peers' evaluation in benchmarks/sac_peers.py; 0 "
                 "skips it.")] = 0,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")]
        = False,
    ) -> None:
        """SAC training throughput (paper hyperparameters, one update per step) and return,
        with the bare jitted update timed between the loop's chunks."""

        from eahrl.bench.sac import pendulum_sac_config, run_sac_benchmark
        from eahrl.cli.common import check_between
        from eahrl.rl.driver import COUNT_LIMIT
        from eahrl.sim.core import SEED_LIMIT

        check_between("--steps", steps, 1, COUNT_LIMIT, "the loop's 32-bit counters")
        check_between("--seeds", seeds, 1, MAX_SEEDS)
        check_between("--chunk-steps", chunk_steps, 1, 1_000_000)
        check_between("--target-update-interval", target_update_interval, 1, COUNT_LIMIT)
        check_between("--gym-eval-episodes", gym_eval_episodes, 0, 1_000_000)
        if not 0 <= seed <= SEED_LIMIT - seeds:
            raise ValueError(f"--seed: seeds {seed} .. {seed + seeds - 1} must lie in "
                             "[0, 2^32)")
        sac = pendulum_sac_config(steps, target_update_interval=target_update_interval)
        result = run_sac_benchmark(env, steps, seeds, chunk_steps, sac=sac, seed=seed,
                                   gym_eval_episodes=gym_eval_episodes)
        if as_json:
            echo_json(result)
        else:
            typer.echo(f"{result['steps_per_s']:,.0f} steps/s "
                       f"({result['steps_per_s_excluding_compile']:,.0f} without the "
                       f"{result['compile_s']:.1f} s compile); bare update "
                       f"{result['bare_updates_per_s']:,.0f}/s, loop at "
                       f"{result['loop_vs_bare_update']:.0%} of it; final return "
                       f"{result['final_return']:.0f} ({result['device']})")
