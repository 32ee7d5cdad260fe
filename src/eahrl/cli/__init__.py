"""The `eahrl` command line. Each command group lives in its own module of this package."""

from __future__ import annotations

import signal
import sys

import typer
import typer.core

from eahrl.cli import battery, energy, reproduce, sim_commands, train
from eahrl.cli.common import os_error_line

try:  # typer >= 0.2x carries its own click
    from typer._click.exceptions import BadParameter, ClickException, UsageError
except ImportError:  # pragma: no cover - older typer on click
    from click.exceptions import BadParameter, ClickException, UsageError


def _given_value(args: list[str], opts: list[str]) -> str | None:
    """What the command line gave an option (``--opt VALUE`` or ``--opt=VALUE``), if found."""
    for i, arg in enumerate(args):
        for opt in opts:
            if arg == opt and i + 1 < len(args):
                return args[i + 1]
            if arg.startswith(opt + "="):
                return arg[len(opt) + 1:]
    return None


def usage_error_line(exc: ClickException, args: list[str]) -> str:
    """One line for an error the command-line parser found (a wrong flag, a value that is not
    a number, a missing option): the option, the value given and the problem, then where the
    help is."""
    message = " ".join(exc.format_message().split())
    param = getattr(exc, "param", None)
    if isinstance(exc, BadParameter) and param is not None and exc.param_hint is None:
        opts = list(getattr(param, "opts", []))
        value = _given_value(args, opts)
        if opts and value is not None:
            message = f"{opts[0]} {value!r}: {' '.join(str(exc.message).split())}"
    ctx = getattr(exc, "ctx", None)
    if ctx is not None and ctx.command.get_help_option(ctx) is not None:
        message = message.rstrip(".") + f" (see `{ctx.command_path} {ctx.help_option_names[0]}`)"
    return f"error: {message}"


OS_ERROR_EXIT = 2
"""The exit status of a command stopped by an OS error (the status of every one-line error)."""


class OneLineErrors(typer.core.TyperGroup):
    """The top command group: errors of the command-line parser are printed as one line
    ``error: ...`` on stderr with exit status 2, like every other input error of the commands
    (typer would draw a box of several lines with the usage above it). So is an OS error that
    no command caught (a full disk, a file-size limit, a folder not writable): the path and
    the cause, no traceback; a broken pipe stays typer's (exit status 1, nothing printed)."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True,
             **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        args = list(sys.argv[1:] if args is None else args)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except ClickException as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # a bare group: its help, as before
                if not (typer.core.HAS_RICH and self.rich_markup_mode is not None):
                    exc.show()
                sys.exit(exc.exit_code)
            typer.echo(usage_error_line(exc, args) if isinstance(exc, UsageError)
                       else f"error: {' '.join(exc.format_message().split())}", err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        except OSError as exc:  # a full disk, a file-size limit, a folder not writable
            typer.echo(os_error_line(exc), err=True)
            sys.exit(OS_ERROR_EXIT)
        # without standalone mode typer returns a typer.Exit's code, or the command's value
        # (None for every command here)
        sys.exit(rv if isinstance(rv, int) else 0)

app = typer.Typer(
    name="eahrl",
    help="Energy-aware hierarchical RL for search-and-rescue delivery drones.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    cls=OneLineErrors,
)


def _print_version(value: bool) -> None:
    if value:  # the installed distribution's, which pyproject.toml and eahrl.__version__ share
        from importlib.metadata import version

        typer.echo(f"eahrl {version('eahrl')}")
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """Energy-aware hierarchical RL for search-and-rescue delivery drones."""


sim_commands.register(app)
train.register(app)
reproduce.register(app)
app.add_typer(energy.app, name="energy", help="Calibrate and check the power model on flight logs.")
app.add_typer(battery.app, name="battery", help="Fit and evaluate the Bi-LSTM battery predictor.")


def main() -> None:
    from eahrl.rl.compile_cache import enable_compile_cache

    # here, not in the app: in-process callers (the tests' CliRunner) keep their own cache
    enable_compile_cache()
    # past a file-size limit (ulimit -f) the kernel's SIGXFSZ would kill the process midway;
    # ignored, the write fails with EFBIG, which is reported like a full disk
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    app(prog_name="eahrl")  # also when started as `python -c` or `python -m`
