"""Output paths checked before a command starts its work, so a bad one costs a second, not the
computation: a model trained for ten minutes and then refused by its folder is lost time.

Each check raises :class:`~eahrl.cli.common.UserError` with one line naming the option, the
path and the problem; the commands turn it into ``error: ...`` and exit status 2.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from eahrl.cli.common import UserError


def _blocking_file(folder: Path) -> Path | None:
    """The nearest of ``folder`` and its ancestors that exists and is not a folder, if any."""
    for p in (folder, *folder.parents):
        if p.exists() or p.is_symlink():
            return None if p.is_dir() else p
    return None


def _make_folder(folder: Path, option: str, path: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        blocker = _blocking_file(folder)
        why = (
            f"{blocker} is a file, not a folder"
            if blocker is not None
            else exc.strerror or type(exc).__name__
        )
        raise UserError(f"{option} {path}: cannot create the folder {folder} ({why})") from None


def _probe(folder: Path, option: str, path: Path) -> None:
    """Create and remove a file in ``folder``: what the atomic writes of :mod:`eahrl.io` need
    (a temporary file beside the target, then a rename), tested for real, which permission bits
    alone do not tell (root, read-only mounts, ACLs)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".probe")
    except OSError as exc:
        raise UserError(
            f"{option} {path}: the folder {folder} is not writable "
            f"({exc.strerror or type(exc).__name__})"
        ) from None
    os.close(fd)
    os.unlink(tmp)


def check_writable(path: str | Path, option: str) -> Path:
    """Check that a file can be written at ``path`` (given as ``option``): it is not a folder,
    its folder exists or can be created (it is created), and a file can be written there."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{option} {path}: is a folder; give a file path")
    if str(path) == "" or path.name in ("", ".", ".."):
        raise UserError(f"{option} {path!s}: not a file path")
    folder = path.parent
    _make_folder(folder, option, path)
    _probe(folder, option, path)
    return path


#: Figure formats the plotting commands write (the file's extension picks one; none: png):
#: what matplotlib saves with no extra software (pgf needs LaTeX, so it is not among them).
FIGURE_FORMATS = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp")


def check_figure(path: str | Path, option: str) -> Path:
    """:func:`check_writable`, and the extension names a format the figure can be saved in
    (:data:`FIGURE_FORMATS`; no extension: png), so a figure written after the work cannot
    fail on its name."""
    path = check_writable(path, option)
    ext = path.suffix.lstrip(".").lower()
    if ext and ext not in FIGURE_FORMATS:
        raise UserError(f"{option} {path}: cannot save a figure as .{ext}; give one of "
                        f"{', '.join('.' + f for f in FIGURE_FORMATS)}")
    return path


def check_writable_dir(path: str | Path, option: str) -> Path:
    """Check that files can be written into the folder ``path`` (given as ``option``): it is a
    folder or can be created as one (it is created), and a file can be written in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{option} {path}: is a file; give a folder")
    _make_folder(path, option, path)
    _probe(path, option, path)
    return path


def check_dir_creatable(path: str | Path, option: str) -> Path:
    """Like :func:`check_writable_dir`, but creates nothing: ``path`` is a folder or can be
    created as one later (its nearest existing ancestor is a writable folder), so a command
    that fails before writing leaves no empty folder behind."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UserError(f"{option} {path}: is a file; give a folder")
    existing = next(p for p in (path, *path.parents) if p.exists())  # "." or "/" at last
    if not existing.is_dir():
        raise UserError(f"{option} {path}: cannot create the folder {path} "
                        f"({existing} is a file, not a folder)")
    _probe(existing, option, path)
    return path


def check_distinct(outputs: dict[str, Path | None]) -> None:
    """Refuse two outputs of one command that name the same file (the second would silently
    overwrite the first). ``outputs`` maps option names to paths (None: not written)."""
    seen: dict[Path, str] = {}
    for option, path in outputs.items():
        if path is None:
            continue
        key = Path(os.path.abspath(path))
        if key in seen:
            raise UserError(f"{option} {path}: the same file as {seen[key]}; give another path")
        seen[key] = option
