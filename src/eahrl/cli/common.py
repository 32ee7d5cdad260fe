"""What every command shares: one-line errors for bad input, progress bars, and help that
names what the registries hold."""

from __future__ import annotations

import contextlib
import errno
import functools
import sys
from collections.abc import Callable, Iterator

import typer
import typer.core


def registry_names() -> dict[str, str]:
    """What a command's help names from the registries: ``algorithms`` (the algorithm registry,
    :mod:`eahrl.agents.registry`), ``presets`` (the scenario presets,
    :data:`eahrl.sim.scenarios.PRESETS`) and ``families`` (the family presets,
    :data:`eahrl.sim.family.FAMILIES`), each comma-separated."""
    from eahrl.agents.registry import ALGORITHMS
    from eahrl.sim.family import FAMILIES
    from eahrl.sim.scenarios import PRESETS

    return {"algorithms": ", ".join(ALGORITHMS), "presets": ", ".join(PRESETS),
            "families": ", ".join(FAMILIES)}


class RegistryHelp(typer.core.TyperCommand):
    """A command whose options' help says ``{algorithms}``, ``{presets}`` or ``{families}``,
    filled in from :func:`registry_names` when the help is printed: the registries import JAX
    and every agent, which no other use of the command line should wait for."""

    def format_help(self, ctx, formatter):
        if not hasattr(self, "_templates"):  # kept: the registries may grow between two helps
            self._templates = {param.name: getattr(param, "help", None) for param in self.params}
        names = registry_names()
        for param in self.params:
            text = self._templates[param.name]
            if text:
                for key, value in names.items():
                    text = text.replace("{" + key + "}", value)
                param.help = text
        return super().format_help(ctx, formatter)


def echo_json(data) -> None:
    """Print ``data`` as strict JSON (NaN and infinities as null, NumPy scalars as numbers):
    what every ``--json`` output is, so any JSON parser reads it."""
    import json

    from eahrl.io import json_safe

    typer.echo(json.dumps(json_safe(data), indent=2, allow_nan=False))


class UserError(ValueError):
    """Bad input from the user: printed as one line, exit status 2."""


def check_between(option: str, value: int, low: int, high: int, why: str = "") -> int:
    """Refuse (:class:`UserError`, one line naming ``option``) a count outside [low, high];
    ``why`` says where the upper bound comes from."""
    if not low <= value <= high:
        raise UserError(f"{option}: must be between {low:,} and {high:,}"
                        f"{f' ({why})' if why else ''}, got {value}")
    return value


def fail_cleanly(command: Callable) -> Callable:
    """Turn the errors that bad input raises into `error: <one line>` and exit status 2.

    Programming errors (anything else) keep their traceback: they are bugs to report.
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        try:
            return command(*args, **kwargs)
        except (ValueError, FileNotFoundError, IsADirectoryError, PermissionError) as exc:
            typer.echo(error_line(exc), err=True)
            raise typer.Exit(code=2) from None

    return wrapper


def error_line(exc: Exception) -> str:
    """``error: <one line>``: an OS error as its path and cause, anything else its message."""
    if isinstance(exc, OSError) and exc.errno is not None and exc.strerror:
        return os_error_line(exc)
    message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return f"error: {message}"


def os_error_line(exc: OSError) -> str:
    """``error: PATH: cause (ECODE)`` for an OS error (a full disk, a file-size limit, a
    folder not writable), without Python's ``[Errno N]``: what a user can act on."""
    cause = exc.strerror or type(exc).__name__
    cause = cause[:1].lower() + cause[1:]
    code = errno.errorcode.get(exc.errno) if isinstance(exc.errno, int) else None
    if code is not None:
        cause += f" ({code})"
    paths = [str(p) for p in (exc.filename, exc.filename2) if p is not None]
    where = " -> ".join(paths)
    return f"error: {where}: {cause}" if where else f"error: {cause}"


@contextlib.contextmanager
def progress_bar(description: str, total: int, quiet: bool = False) -> Iterator[Callable]:
    """A rich progress bar on stderr; yields ``advance(n)``. Silent when quiet or not a TTY."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    console = Console(stderr=True)
    if quiet or not sys.stderr.isatty():
        yield lambda n=1: None
        return
    with Progress("[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console, transient=True) as progress:
        task = progress.add_task(description, total=total)
        yield lambda n=1: progress.advance(task, n)
