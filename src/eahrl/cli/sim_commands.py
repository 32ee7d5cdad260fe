"""Commands that fly missions: `demo`, `render`, `evaluate`, `bench env`."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from eahrl.agents.settings import flight_settings_text
from eahrl.cli.common import RegistryHelp, check_between, echo_json, fail_cleanly, progress_bar

ScenarioOpt = Annotated[str, typer.Option(
    "--scenario", "-s", help="Preset ({presets}) or a TOML scenario file.")]
PolicyOpt = Annotated[str, typer.Option(
    "--policy", "-p", help="Who flies: planner (classical reference) or random.")]


FamilyOpt = Annotated[str | None, typer.Option(
    help="Fly missions drawn from a family instead of one scenario: a preset ({families}) "
         "or a TOML family file (ranges of obstacles, radii, survivors, payloads, charge).")]


def family_lines(result: dict) -> str:
    """The text report of ``evaluate --family``: overall, then one line per cell."""
    def pct(x):
        return f"{100 * x:5.1f}"

    lines = [f"{result['policy']} on {result['family']}, {result['episodes']} missions from "
             f"seed {result['seed']}: success {pct(result['success_rate'])} %, collisions "
             f"{pct(result['collision_rate'])} %, depletions {pct(result['depletion_rate'])} %, "
             f"timeouts {pct(result['timeout_rate'])} %, "
             f"{result['energy_per_delivery_wh']:.3f} Wh per delivery"
             + (f" ({result['energy_ratio']:.2f} x the planner's)" if "planner" in result else "")]
    lines.append("obstacles targets charge     missions success collisions depletions "
                 "energy/planner")
    for c in result["cells"]:
        ratio = f"{c['energy_ratio']:.2f}" if "energy_ratio" in c else "-"
        lines.append(f"{c['obstacles']:>9} {c['targets']:>7} {c['initial_charge']:>10} "
                     f"{c['episodes']:8d} {pct(c['success_rate'])}   {pct(c['collision_rate'])}"
                     f"      {pct(c['depletion_rate'])}      {ratio:>6}")
    depleted = result.get("diagnosis", {}).get("depletions")
    if depleted:
        lines.append(f"depletions: the station chosen in time in {depleted['station_in_time']}, "
                     f"too late in {depleted['station_too_late']}, never in "
                     f"{depleted['station_never']} (each with its decisions in --json)")
    return "\n".join(lines)


MAX_BATCH = 65_536
"""Largest batch of `bench env`: the most environments the training loop steps per seed
(``LoopConfig.n_envs``); each holds a whole mission state in memory."""
MAX_SCAN_STEPS = 1_000_000  # the training loop's longest chunk (``LoopConfig.chunk_steps``)
MAX_GYM_STEPS = 10_000_000  # hours of the Python loop (about 1,100 steps/s on a CPU)


PretrainedOpt = Annotated[str | None, typer.Option(
    help="A shipped trained agent by name (e.g. eahrl), or an `eahrl export-agent` folder, "
         "instead of --policy.")]


def _policy(name: str):
    from eahrl.policies import get_policy

    return get_policy(name)


FlyWithOpt = Annotated[list[str] | None, typer.Option(
    "--fly-with", help="FIELD=VALUE: fly the --pretrained agent with another flight setting "
                       f"than its own ({flight_settings_text()}; repeatable).")]


def _agent(policy_name: str, checkpoint: Path | None, pretrained: str | None,
           fly_with: list[str] | None = None):
    """Who flies: a training run's agent, a shipped agent, or a named policy."""
    if checkpoint is not None and pretrained is not None:
        raise ValueError("give --checkpoint or --pretrained, not both")
    if fly_with and pretrained is None:
        raise ValueError("--fly-with: only with --pretrained")
    if checkpoint is not None:
        from eahrl.agents.loading import load_run_policy
        from eahrl.rl.checkpoint import quiet_absl

        with quiet_absl():  # a damaged checkpoint gets our one line, not orbax's log lines
            return load_run_policy(checkpoint)[0]
    if pretrained is not None:
        from eahrl.agents.loading import load_pretrained

        return load_pretrained(pretrained, fly_with=tuple(fly_with or ()))[0]
    return _policy(policy_name)


def register(app: typer.Typer) -> None:
    bench = typer.Typer(no_args_is_help=True, help="Throughput benchmarks.")
    app.add_typer(bench, name="bench")
    from eahrl.cli.train import register_bench

    register_bench(bench)  # `bench sac` lives with the training commands

    @app.command(cls=RegistryHelp)
    @fail_cleanly
    def demo(
        out: Annotated[Path, typer.Option(help="Folder for the figure and metrics.")] = Path(
            "demo_out"),
        scenario: ScenarioOpt = "E1",
        seed: Annotated[int | None, typer.Option(
            help="Mission seed (default: a freshly drawn one, printed and saved).")] = None,
        pretrained: Annotated[str | None, typer.Option(
            help="Agent that flies: a shipped or exported agent's name, or an exported folder "
                 "(default: the shipped eahrl agent, else the planner).")] = None,
    ) -> None:
        """Fly the shipped proposed agent through a freshly drawn mission of a test
        environment and write the mission figure and its metrics.

        If no such agent is shipped, the classical planner flies instead (shortest
        obstacle-free paths, energy-optimal order) and the demo says so.
        """
        import secrets

        from eahrl.agents.loading import resolve_pretrained
        from eahrl.cli.paths import check_dir_creatable
        from eahrl.io import json_safe, write_json

        start = time.perf_counter()
        check_dir_creatable(out, "--out")  # created when the figure is written
        if seed is None:
            seed = secrets.randbelow(2**31)  # a new mission each time; --seed replays it
        if pretrained is not None:  # asked for by name: it flies, or the demo is refused
            policy = _agent("planner", None, str(resolve_pretrained(pretrained)))
        else:
            pretrained = "eahrl"
            try:
                policy = _agent("planner", None, str(resolve_pretrained(pretrained)))
            except ValueError as exc:
                typer.echo(f"{exc}; the planner flies instead", err=True)
                policy = _policy("planner")
        from eahrl.viz.flight import fly_and_draw

        summary = fly_and_draw(scenario, seed, policy.name, out / "mission.png", policy=policy)
        summary["wall_time_s"] = round(time.perf_counter() - start, 2)
        summary["pretrained"] = pretrained if policy.name != "planner" else None
        write_json(out / "metrics.json", json_safe(summary))
        typer.echo(f"{summary['scenario']} seed {seed}, {policy.name}: {summary['outcome']}, "
                   f"{summary['mean_energy_wh']:.2f} Wh, {summary['mean_path_length_m']:.0f} m; "
                   f"wrote {out / 'mission.png'} and {out / 'metrics.json'}")

    @app.command(cls=RegistryHelp)
    @fail_cleanly
    def render(
        scenario: ScenarioOpt = "E1",
        family: FamilyOpt = None,
        seed: Annotated[int, typer.Option(help="Mission seed.")] = 0,
        policy: PolicyOpt = "planner",
        out: Annotated[Path, typer.Option(
            help="Figure to write (.png; or .pdf, .svg, ...).")] = Path("mission.png"),
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
        checkpoint: Annotated[Path | None, typer.Option(
            help="A trained agent instead of --policy (an `eahrl train` --out directory; "
                 "eahrl and hac agents get their upper level's choices marked).")] = None,
        pretrained: PretrainedOpt = None,
    ) -> None:
        """Draw one flown mission: obstacles, targets, station, the path coloured by battery,
        and the battery-over-time curve beside it."""
        from eahrl.cli.paths import check_figure
        from eahrl.viz.flight import fly_and_draw

        check_figure(out, "--out")
        pilot = _agent(policy, checkpoint, pretrained)
        if family is not None:  # mission `seed` of the family: its own scenario, then layout
            from eahrl.sim.family import load_family

            scenario = load_family(family).draw(seed)
        summary = fly_and_draw(scenario, seed, pilot.name, out, policy=pilot)
        if as_json:
            echo_json(summary)
        else:
            infeasible = summary.get("plan_fits_battery") is False
            typer.echo(f"{summary['outcome']}; wrote {out}" + (
                "; the plan does not fit the battery (no order with recharges does): the "
                "mission is infeasible, and the planner flies its best order anyway"
                if infeasible else ""))

    @app.command(cls=RegistryHelp)
    @fail_cleanly
    def evaluate(
        policy: PolicyOpt = "planner",
        scenario: Annotated[str | None, typer.Option(
            "--scenario", "-s", help="Preset ({presets}) or a TOML scenario file "
                                     "(default: E1).")] = None,
        family: FamilyOpt = None,
        figure: Annotated[Path | None, typer.Option(
            help="With --family: write the heat map of success per cell here (.png, .pdf, "
                 "...).")] = None,
        episodes: Annotated[int, typer.Option(help="Number of seeded missions.")] = 200,
        seed: Annotated[int, typer.Option(help="Seed of the first mission.")] = 0,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
        checkpoint: Annotated[Path | None, typer.Option(
            help="A trained agent instead of --policy: an `eahrl train` --out directory of "
                 "any algorithm (its latest checkpoint, first seed).")] = None,
        pretrained: PretrainedOpt = None,
        fly_with: FlyWithOpt = None,
    ) -> None:
        """Fly a fixed set of seeded missions and report success, collision, depletion,
        reward, energy per delivery, path length and mission time, and why each mission ended
        (success, obstacle, boundary, depletion, timeout), at which leg and what speed. With
        --family, the missions are drawn from a family of missions (a scenario each), the
        planner flies them too, and the report adds the energy against the planner's and
        every cell of a grid of obstacle count × survivor count × initial charge."""
        from eahrl.evaluation import evaluate as run_evaluation
        from eahrl.sim.scenarios import load_scenario

        if family is not None:
            if scenario is not None:
                raise ValueError("give --scenario or --family, not both")
            _evaluate_family(family, figure, episodes, seed, as_json,
                             _agent(policy, checkpoint, pretrained, fly_with))
            return
        if figure is not None:
            raise ValueError("--figure: only with --family")
        scen = load_scenario(scenario or "E1")
        pol = _agent(policy, checkpoint, pretrained, fly_with)
        policy = pol.name
        with progress_bar(f"{policy} on {scen.name}", episodes, quiet=as_json) as advance:
            result = run_evaluation(pol, scen, episodes, seed, progress=advance)
        if pol.diagnostics is not None:  # the policy's own extra figures, if it has any
            from eahrl.evaluation import mission_keys

            result.update(pol.diagnostics(scen.to_params(), mission_keys(seed, episodes)))
        if as_json:
            echo_json(result)
        else:
            from rich.console import Console
            from rich.table import Table

            table = Table(title=f"{policy} on {scen.name}, {episodes} missions from seed {seed}")
            table.add_column("metric")
            table.add_column("value", justify="right")
            from eahrl.evaluation import END_KEYS, describe_ends

            for k, v in result.items():
                if k == "ci95" or k in END_KEYS:  # the end causes: the lines below
                    continue
                text = f"{v:.4g}" if isinstance(v, float) else str(v)
                if k in result["ci95"]:
                    low, high = result["ci95"][k]
                    text += f"  [{low:.4g}, {high:.4g}]"
                table.add_row(k, text)
            Console().print(table)
            for line in describe_ends(result):
                typer.echo(line)

    def _evaluate_family(name: str, figure: Path | None, episodes: int, seed: int,
                         as_json: bool, pol) -> None:
        from eahrl.cli.paths import check_figure
        from eahrl.evaluation import check_episodes
        from eahrl.family_evaluation import evaluate_family
        from eahrl.policies import get_policy
        from eahrl.sim.family import load_family

        fam = load_family(name)
        check_episodes(episodes)  # before the figure's folder is checked and the planner loads
        if figure is not None:
            check_figure(figure, "--figure")
        planner = get_policy("planner")
        label = f"{pol.name} and the planner on {fam.name}"
        with progress_bar(label, episodes, quiet=as_json) as advance:
            result = evaluate_family(pol, fam, episodes, seed, progress=advance,
                                     planner=None if pol.name == "planner" else planner)
        if figure is not None:
            from eahrl.viz.family_heatmap import family_heatmap
            from eahrl.viz.mission_plot import save_figure

            save_figure(family_heatmap(result), figure)
        if as_json:
            echo_json(result)
            return
        typer.echo(family_lines(result))
        if figure is not None:
            typer.echo(f"wrote {figure}")

    @bench.command("env", cls=RegistryHelp)
    @fail_cleanly
    def bench_env(
        scenario: ScenarioOpt = "train",
        batch_sizes: Annotated[str, typer.Option(
            help=f"Comma-separated batch sizes to sweep (each 1 to {MAX_BATCH:,}, the "
                 "largest --n-envs of `eahrl train`).")] = "64,256,1024,4096",
        scan_steps: Annotated[int, typer.Option(
            help=f"Steps per timed scan (1 to {MAX_SCAN_STEPS:,}).")] = 200,
        gym_steps: Annotated[int, typer.Option(
            help=f"Steps of the Gymnasium loop (1 to {MAX_GYM_STEPS:,}).")] = 2000,
        wind: Annotated[bool, typer.Option(
            "--wind", help="Also fly the scenario in the windy preset's wind, alternating with "
                           "still air at each batch size, and report the ratio.")] = False,
        as_json: Annotated[bool, typer.Option("--json", help="Print the figures as JSON.")] = False,
    ) -> None:
        """Steps per second of the batched JAX core (vmapped, in a jitted scan, random actions)
        against one Gymnasium env stepped from Python."""
        from eahrl.bench.env import run_env_benchmark

        try:
            sizes = [int(b) for b in batch_sizes.split(",") if b.strip()]
        except ValueError:
            raise ValueError(
                f"--batch-sizes: expected integers like 64,256, got {batch_sizes!r}") from None
        if not sizes or min(sizes) < 1:
            raise ValueError(f"--batch-sizes: expected positive integers, got {batch_sizes!r}")
        check_between("--batch-sizes", max(sizes), 1, MAX_BATCH,
                      "the largest --n-envs of eahrl train")
        check_between("--scan-steps", scan_steps, 1, MAX_SCAN_STEPS)
        check_between("--gym-steps", gym_steps, 1, MAX_GYM_STEPS)
        report = None if as_json else typer.echo
        result = run_env_benchmark(scenario, sizes, scan_steps, gym_steps, progress=report,
                                   wind=wind)
        if as_json:
            echo_json(result)
        else:
            typer.echo(f"batched core: {result['batched_steps_per_s']:,.0f} steps/s at batch "
                       f"{result['batch_size']}; gym loop: {result['gym_steps_per_s']:,.0f} "
                       f"steps/s; speed-up {result['speedup']:.0f}x ({result['device']})")
            if wind:
                typer.echo(f"in wind: {result['wind']['batched_steps_per_s']:,.0f} steps/s, "
                           f"{result['wind']['ratio_to_still_air']:.2f} of still air")
