"""`eahrl train`: train an agent on a scenario, several seeds at once, resumable."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Annotated

import typer

from eahrl.cli.common import fail_cleanly


@contextlib.contextmanager
def _progress(total: int, unit: str, quiet: bool):
    """A rich bar with episodes, success rate and steps per second; silent when not a TTY."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    if quiet or not sys.stderr.isatty():
        yield lambda info: None
        return
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), "{task.fields[stats]}", console=Console(stderr=True),
                  transient=True) as progress:
        task = progress.add_task(f"training ({unit})", total=total, stats="")

        def update(info: dict) -> None:
            success = info["success_rate"]
            stats = (f"episodes {info['episodes']}  success "
                     f"{'-' if success != success else f'{success:.0%}'}  "
                     f"return {info['episodic_return']:.1f}  {info['steps_per_s']:.0f} steps/s")
            progress.update(task, completed=info["episodes" if unit == "episodes" else "steps"],
                            stats=stats)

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


def register(app: typer.Typer) -> None:
    @app.command("train")
    @fail_cleanly
    def train(
        algo: Annotated[str, typer.Option(
            help="sac (flat SAC), sac_her (SAC + HER), eahrl (the proposed hierarchy) or hac "
                 "(HAC with SAC).")]
        = "sac",
        scenario: Annotated[str, typer.Option(
            "--scenario", "-s",
            help="Preset (train, E1..E4), a TOML scenario file, or a toy: pendulum, pointgoal."
        )] = "train",
        episodes: Annotated[int | None, typer.Option(help="Episodes per seed.")] = None,
        steps: Annotated[int | None, typer.Option(
            help="Environment steps per seed (instead of, or besides, --episodes).")] = None,
        seeds: Annotated[int, typer.Option(help="Seeds trained at once (vmapped).")] = 1,
        seed: Annotated[int, typer.Option(help="First seed: seeds are SEED .. SEED+S-1.")] = 0,
        out: Annotated[Path, typer.Option(help="Run directory: metrics, checkpoints, summary.")]
        = Path("runs/train"),
        resume: Annotated[Path | None, typer.Option(
            help="Continue the run whose checkpoints are in this directory (same as --out).")]
        = None,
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
        hidden: Annotated[str, typer.Option(help="Hidden widths, comma-separated.")] = "256,256",
        buffer_size: Annotated[int, typer.Option(help="Replay capacity per seed.")] = 1_000_000,
        batch_size: Annotated[int, typer.Option(help="Batch per update.")] = 64,
        learning_rate: Annotated[float, typer.Option(help="Adam step size.")] = 3e-4,
        learning_starts: Annotated[int, typer.Option(help="Random steps before updates.")] = 100,
        her_strategy: Annotated[str, typer.Option(
            help="HER strategies, comma-separated: future, final, episode, failure.")]
        = "future",
        n_sampled_goal: Annotated[int, typer.Option(help="HER goals per real one.")] = 4,
        no_predictor: Annotated[bool, typer.Option(
            "--no-predictor", help="eahrl ablation: no B_est, no feasibility help, no λ term.")]
        = False,
        no_her: Annotated[bool, typer.Option(
            "--no-her", help="eahrl ablation: LLC replay without hindsight relabeling.")]
        = False,
        switch: Annotated[str, typer.Option(
            help="eahrl: budget source — never (predictor), always (HLC's ΔB), adaptive.")]
        = "adaptive",
        switch_min_episodes: Annotated[int, typer.Option(
            help="eahrl: episodes before the adaptive switch may happen.")] = 1000,
        tensorboard: Annotated[bool, typer.Option(
            help="Also write the metrics as TensorBoard events to OUT/tensorboard "
                 "(needs tensorboardX).")] = False,
        quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
    ) -> None:
        """Train flat SAC or SAC + HER; write OUT/metrics.csv, checkpoints and summary.json."""
        import json

        from eahrl.experiments.runner import RunSpec, run_training
        from eahrl.experiments.train import TrainConfig
        from eahrl.rl.algos import build_task
        from eahrl.rl.sac import SACConfig

        if episodes is None and steps is None:
            raise ValueError("give --episodes N (or --steps N)")
        if seeds < 1:
            raise ValueError(f"--seeds: must be at least 1, got {seeds}")
        if resume is not None and resume.resolve() != out.resolve():
            if out != Path("runs/train"):
                raise ValueError("--resume DIR continues in DIR; give the same --out or none")
            out = resume
        try:
            eval_points = tuple(int(x) for x in eval_at.split(",") if x.strip())
            widths = tuple(int(x) for x in hidden.split(",") if x.strip())
        except ValueError:
            raise ValueError("--eval-at and --hidden take comma-separated integers") from None
        if algo in ("eahrl", "hac"):
            _train_hierarchical(algo, scenario, episodes, steps, seeds, seed, out, resume,
                                eval_points, eval_episodes, eval_seed, checkpoint_every,
                                chunk_steps, n_envs, widths, buffer_size, batch_size,
                                learning_rate, learning_starts, her_strategy, n_sampled_goal,
                                no_predictor, no_her, switch, switch_min_episodes, quiet)
            return
        task = build_task(algo, scenario, eval_episodes=eval_episodes, eval_seed=eval_seed,
                          her_strategies=tuple(s.strip() for s in her_strategy.split(",")),
                          n_sampled_goal=n_sampled_goal)
        sac = SACConfig(hidden=widths, buffer_size=buffer_size, batch_size=batch_size,
                        learning_rate=learning_rate, learning_starts=learning_starts)
        config = TrainConfig(sac=sac, n_envs=n_envs, chunk_steps=chunk_steps)
        spec = RunSpec(algo=algo, episodes=episodes, total_steps=steps,
                       seeds=tuple(range(seed, seed + seeds)), eval_at=eval_points,
                       checkpoint_every=checkpoint_every)
        unit = "episodes" if episodes is not None else "steps"
        with _progress(episodes if episodes is not None else steps, unit, quiet) as update, \
                _tensorboard(out, tensorboard) as on_rows:
            summary = run_training(task, config, spec, out, resume=resume is not None,
                                   on_chunk=update, on_rows=on_rows)
        typer.echo(json.dumps({"out": str(out), "across_seeds": summary["across_seeds"]},
                              indent=2))


def register_bench(bench: typer.Typer) -> None:
    """`eahrl bench sac` (added to the `bench` group that sim_commands creates)."""

    @bench.command("sac")
    @fail_cleanly
    def bench_sac(
        env: Annotated[str, typer.Option(help="Benchmark problem: pendulum.")] = "pendulum",
        steps: Annotated[int, typer.Option(help="Environment steps per seed.")] = 20_000,
        seeds: Annotated[int, typer.Option(help="Seeds trained at once (vmapped).")] = 1,
        chunk_steps: Annotated[int, typer.Option(help="Steps per jitted chunk.")] = 1000,
        seed: Annotated[int, typer.Option(help="First seed (seeds are seed, seed+1, ...).")]
        = 0,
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
        import json

        from eahrl.rl.bench import pendulum_sac_config, run_sac_benchmark

        if steps < 1 or seeds < 1 or gym_eval_episodes < 0 or target_update_interval < 1:
            raise ValueError("--steps, --seeds and --target-update-interval must be at least 1, "
                             "--gym-eval-episodes >= 0")
        sac = pendulum_sac_config(steps, target_update_interval=target_update_interval)
        result = run_sac_benchmark(env, steps, seeds, chunk_steps, sac=sac, seed=seed,
                                   gym_eval_episodes=gym_eval_episodes)
        if as_json:
            typer.echo(json.dumps(result, indent=2))
        else:
            typer.echo(f"{result['steps_per_s']:,.0f} steps/s "
                       f"({result['steps_per_s_excluding_compile']:,.0f} without the "
                       f"{result['compile_s']:.1f} s compile); bare update "
                       f"{result['bare_updates_per_s']:,.0f}/s, loop at "
                       f"{result['loop_vs_bare_update']:.0%} of it; final return "
                       f"{result['final_return']:.0f} ({result['device']})")


def _train_hierarchical(algo, scenario, episodes, steps, seeds, seed, out, resume,
                        eval_points, eval_episodes, eval_seed, checkpoint_every, chunk_steps,
                        n_envs, widths, buffer_size, batch_size, learning_rate,
                        learning_starts, her_strategy, n_sampled_goal, no_predictor, no_her,
                        switch, switch_min_episodes, quiet) -> None:
    """``--algo eahrl|hac``: the hierarchical driver (experiments/hierarchical_runner.py)."""
    import json
    from dataclasses import replace

    from eahrl.experiments.hac import HACConfig
    from eahrl.experiments.hierarchical_runner import run_eahrl
    from eahrl.experiments.runner import RunSpec
    from eahrl.rl.algos.eahrl import EAHRLConfig
    from eahrl.rl.sac import SACConfig
    from eahrl.sim.scenarios import load_scenario

    strategies = tuple(s.strip() for s in her_strategy.split(",") if s.strip())
    if strategies == ("future",):
        strategies = ("future", "failure")  # the method's default (paper 4.4)
    low = SACConfig(hidden=widths, buffer_size=buffer_size, batch_size=batch_size,
                    learning_rate=learning_rate, learning_starts=learning_starts)
    defaults = EAHRLConfig()
    high = replace(defaults.hlc, hidden=widths, batch_size=batch_size)
    if algo == "hac":
        config = HACConfig(low=low, high=replace(low, learning_starts=0),
                           n_sampled_goal=n_sampled_goal)
        n_envs = 1
    else:
        config = EAHRLConfig(
            llc=low, hlc=high,
            use_predictor=not no_predictor, use_her=not no_her, switch_mode=switch,
            switch_min_episodes=switch_min_episodes, her_strategies=strategies,
            n_sampled_goal=n_sampled_goal)
    spec = RunSpec(algo=algo, episodes=episodes, total_steps=steps,
                   seeds=tuple(range(seed, seed + seeds)), eval_at=eval_points,
                   checkpoint_every=checkpoint_every)
    unit = "episodes" if episodes is not None else "steps"
    with _progress(episodes if episodes is not None else steps, unit, quiet) as update:
        summary = run_eahrl(load_scenario(scenario), config, spec, out, n_envs=n_envs,
                            chunk_steps=chunk_steps, eval_episodes=eval_episodes,
                            eval_seed=eval_seed, resume=resume is not None, on_chunk=update)
    typer.echo(json.dumps({"out": str(out), "across_seeds": summary["across_seeds"]}, indent=2))
