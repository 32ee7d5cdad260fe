"""`eahrl reproduce` (the paper's tables and figures) and `eahrl export-agent`."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from eahrl.agents.settings import flight_settings_text
from eahrl.cli.common import echo_json, fail_cleanly


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    @fail_cleanly
    def reproduce(
        budget: Annotated[str, typer.Option(
            help="smoke (minutes, CI), small (a CPU-sized run) or paper (10,000 episodes, "
                 "the paper's protocol).")] = "smoke",
        out: Annotated[Path, typer.Option(help="Output folder (runs, evaluations, tables, "
                                               "figures, report.md).")] = Path("results"),
        seeds: Annotated[int | None, typer.Option(
            help="Seeds per algorithm (default: the budget's, 3 for small and paper).")] = None,
        ablations: Annotated[bool, typer.Option(
            "--ablations", help="Also train the proposed method without its predictor, HER, "
                                "switching or safety margin, and with the governor alone "
                                "(the governor row is always trained).")]
        = False,
        only: Annotated[str | None, typer.Option(
            help="Comma-separated rows to train instead of the whole plan, e.g. the ablation "
                 "study: eahrl,eahrl_no_predictor,eahrl_no_her,eahrl_no_switch,"
                 "eahrl_no_margin,eahrl_plus_governor.")] = None,
        test_missions: Annotated[int | None, typer.Option(
            help="Seeded missions per test environment instead of the budget's (500 for "
                 "small and paper).")] = None,
        backend: Annotated[str, typer.Option(
            help="local (this machine) or ray (Ray tasks; needs `pip install eahrl[ray]`).")]
        = "local",
        address: Annotated[str | None, typer.Option(
            help="Ray cluster address (default: start a local Ray instance).")] = None,
        jobs: Annotated[int, typer.Option(
            help="Independent runs at once (processes, or CPUs of a local Ray instance); on "
                 "an accelerator each row's seeds train as one program, one at a time.")]
        = 1,
        dry_run: Annotated[bool, typer.Option(
            "--dry-run", help="Train nothing, write nothing: print each unit's expected "
                              "seconds from `eahrl bench train` figures, the CPU total and "
                              "the wall time with --jobs.")] = False,
        bench: Annotated[Path | None, typer.Option(
            help="With --dry-run: a folder of `eahrl bench train --json` outputs named "
                 "<algo>.json (default: measure each algorithm now, a few minutes each).")]
        = None,
        reference: Annotated[Path | None, typer.Option(
            help="With --dry-run: a reproduction's runs folder whose metrics.csv give the "
                 "steps per episode (default: the committed results/small_budget/runs; "
                 "without one, the scenario's max_steps).")] = None,
        as_json: Annotated[bool, typer.Option(
            "--json", help="With --dry-run: print the projection as JSON (a run always "
                           "prints JSON).")] = False,
    ) -> None:
        """Train the protocol's algorithms (the paper's four) and the governor row on the
        `train` scenario, evaluate every final agent and the planner on E1-E4, and write
        Tables 5 and 6, the figures and report.md (with the update-bound limit: the
        trainings' updates alone at the bare update rate, over the cores).

        Resumable: run the same command again after an interruption; finished runs and
        evaluations are kept.
        """

        rows = None if only is None else tuple(r.strip() for r in only.split(",") if r.strip())
        if dry_run:
            _dry_run(budget, out, seeds, ablations, backend, address, jobs, bench, reference,
                     as_json, rows, test_missions)
            return
        for flag, value in (("--bench", bench), ("--reference", reference),
                            ("--json", as_json or None)):
            if value is not None:
                raise ValueError(f"{flag} is for --dry-run")
        from eahrl.cli.paths import check_writable_dir
        from eahrl.experiments.reproduce import check_out_dir, run_reproduce

        check_out_dir(out)
        check_writable_dir(out, "--out")

        command = shlex.join(["eahrl", *sys.argv[1:]]) if sys.argv[1:2] == ["reproduce"] \
            else None
        result = run_reproduce(budget, out, seeds=seeds, ablations=ablations, backend=backend,
                               address=address, jobs=jobs, command=command, only=rows,
                               test_missions=test_missions,
                               log=lambda line: typer.echo(line, err=True))
        echo_json({"out": result["out"], "wall_s": round(result["wall_s"], 1),
                   "layout": result["layout"], "device": result["device"],
                   "written": result["written"]})

    @app.command("export-agent")
    @fail_cleanly
    def export_agent(
        name: Annotated[str | None, typer.Option(
            help="Name to load it by (--pretrained NAME); with --format onnx, the folder's "
                 "default name (NAME-onnx).")] = None,
        checkpoint: Annotated[Path | None, typer.Option(
            help="A training run directory (`eahrl train --out`, any algorithm).")] = None,
        pretrained: Annotated[str | None, typer.Option(
            help="Instead of --checkpoint: an agent already exported or shipped, written "
                 "again (with --fly-with: other flight settings, the same parameters).")]
        = None,
        seed_index: Annotated[int, typer.Option(help="Which of the run's seeds.")] = 0,
        agents_dir: Annotated[Path | None, typer.Option(
            help="Where to write (default: $EAHRL_AGENTS_DIR, else "
                 "~/.local/share/eahrl/agents, where --pretrained NAME also looks).")] = None,
        overwrite: Annotated[bool, typer.Option(
            "--overwrite", help="Replace an agent of that name already there.")] = False,
        into_package: Annotated[bool, typer.Option(
            "--into-package", help="Write among the package's shipped agents "
                                   "(src/eahrl/data/agents): for maintainers shipping one.")]
        = False,
        fly_with: Annotated[list[str] | None, typer.Option(
            "--fly-with", help="FIELD=VALUE: a flight setting other than the one trained with, "
                               f"recorded in config.json ({flight_settings_text()}; "
                               "repeatable).")] = None,
        format_: Annotated[str, typer.Option(
            "--format", help="agent: an agent folder that --pretrained loads; onnx: ONNX "
                             "graphs of the whole decision and a runner that needs only NumPy "
                             "and onnxruntime (docs/deploy.md).")] = "agent",
        scenario: Annotated[str, typer.Option(
            help="With --format onnx: the scenario the graphs are made for (a preset or a "
                 ".toml); its pack, airframe and area become constants of the graphs.")]
        = "train",
        out: Annotated[Path | None, typer.Option(
            help="With --format onnx: the folder to write (default: NAME-onnx, or the "
                 "agent's name with -onnx, here).")] = None,
    ) -> None:
        """Write the acting part of a trained agent (actor parameters and config, no replay
        buffer) so that `--pretrained NAME` loads it with no training run around; or write an
        exported agent again (--pretrained) with other flight settings (--fly-with); or, with
        --format onnx, write it as ONNX graphs for onnxruntime."""
        import os

        from eahrl.agents.loading import export_agent as export
        from eahrl.agents.loading import reexport_agent, user_agents_dir
        from eahrl.cli.paths import check_dir_creatable
        from eahrl.rl.checkpoint import quiet_absl

        if (checkpoint is None) == (pretrained is None):
            raise ValueError("give --checkpoint or --pretrained (one of them)")
        if format_ not in ("agent", "onnx"):
            raise ValueError(f"--format: expected agent or onnx, got {format_!r}")
        if format_ == "onnx":
            _export_onnx(checkpoint or pretrained, name, scenario, out, tuple(fly_with or ()))
            return
        if out is not None or scenario != "train":
            raise ValueError("--out and --scenario apply to --format onnx")
        if name is None:
            raise ValueError("--name: required (the name to load the agent by)")
        if agents_dir is not None:  # checked before the run is read (created when written)
            check_dir_creatable(agents_dir, "--agents-dir")
        elif not into_package:
            check_dir_creatable(user_agents_dir(), "$EAHRL_AGENTS_DIR" if os.environ.get(
                "EAHRL_AGENTS_DIR") else "the agents folder")
        settings = tuple(fly_with or ())
        if pretrained is not None:
            folder = reexport_agent(pretrained, name, settings, agents_dir, overwrite=overwrite,
                                    into_package=into_package)
        else:
            with quiet_absl():
                folder = export(checkpoint, name, seed_index, agents_dir, overwrite=overwrite,
                                into_package=into_package, fly_with=settings)
        size = sum(p.stat().st_size for p in folder.iterdir())
        typer.echo(f"wrote {folder} ({size / 1024:.0f} KiB)")


def _export_onnx(source, name: str | None, scenario: str, out: Path | None,
                 fly_with: tuple[str, ...]) -> None:
    from eahrl.agents.deployed import load_agent
    from eahrl.agents.onnx_export import export_onnx
    from eahrl.cli.paths import check_dir_creatable
    from eahrl.rl.checkpoint import quiet_absl

    with quiet_absl():
        agent = load_agent(source, scenario=scenario, fly_with=fly_with)
    out = out if out is not None else Path(f"{name or agent.name}-onnx")
    check_dir_creatable(out, "--out")
    if out.is_dir() and any(out.iterdir()) and not (out / "agent.json").is_file():
        raise ValueError(f"--out {out}: a folder that is not an ONNX export; give another "
                         "(an export there is replaced whole)")
    typer.echo(f"converting {agent.name} for {scenario} (about a minute)", err=True)
    folder = export_onnx(agent, out, scenario_name=scenario)
    size = sum(p.stat().st_size for p in folder.iterdir())
    typer.echo(f"wrote {folder} ({size / 1024:.0f} KiB)")


def _dry_run(budget: str, out: Path, seeds: int | None, ablations: bool, backend: str,
             address: str | None, jobs: int, bench: Path | None, reference: Path | None,
             as_json: bool, only: tuple[str, ...] | None,
             test_missions: int | None) -> None:
    # reads --out (units a rerun would keep) but never creates or writes it
    from eahrl.experiments import projection
    from eahrl.experiments.reproduce import check_out_dir, check_run_options, make_plan

    check_run_options(backend, address, jobs)
    plan = make_plan(budget, seeds, ablations, only, test_missions)
    check_out_dir(out, plan)
    if reference is not None and not reference.is_dir():
        raise FileNotFoundError(f"--reference {reference}: no such folder")
    if bench is not None:
        figures = projection.load_bench(bench, plan)
    else:
        typer.echo("[dry run] no --bench: measuring each algorithm now", err=True)
        figures = projection.measure_bench(
            plan, log=lambda line: typer.echo(f"[dry run] {line}", err=True))
    result = projection.project(plan, figures, reference or
                                projection.default_reference_dir(), jobs, out=out)
    if address is not None:
        result["notes"].append(f"--address {address}: the wall time assumes this "
                               "machine's CPUs, not the cluster's")
    import jax

    device = jax.default_backend()
    if device != "cpu" and backend == "local":
        result["notes"].append(f"layout: the projection is of separate processes; on this "
                               f"{device} backend the reproduction trains each row's seeds as "
                               "one program")
    if as_json:
        echo_json(result)
    else:
        typer.echo(projection.format_projection(result))
