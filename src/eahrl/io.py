"""Atomic file writes (a crash mid-write never leaves a half-written file in place), atomic
folder writes (:func:`write_folder`: the files of a folder replaced together) and the
strict-JSON rule every results file follows."""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import shutil
import tempfile
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path

_STRAY = re.compile(r"\.(?P<name>.+)\.(?P<kind>new|old)-(?P<pid>\d+)-[0-9a-f]{12}")
"""A temporary sibling of :func:`write_folder`: ``.NAME.new-PID-HEX`` (the folder being
written) or ``.NAME.old-PID-HEX`` (the folder it replaces, on its way out)."""
_WRITING: set[str] = set()  # this process's temporary siblings, not strays while it runs


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename.
    On failure the temporary file is removed, and an OS error names ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
        os.close(fd)
        yield Path(tmp)
        # mkstemp makes the file private (0600); give it the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except OSError as exc:
        if not _names_no_target(exc, path):
            raise
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def _sibling(path: Path, kind: str) -> Path:
    return path.parent / f".{path.name}.{kind}-{os.getpid()}-{uuid.uuid4().hex[:12]}"


def _write_synced(path: Path, data: bytes) -> None:
    # synced before the rename: a rename that outlives a power cut must not name empty files
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (the owner of a lock or a temp folder)."""
    try:
        os.kill(pid, 0)
    except PermissionError:  # someone else's live process
        return True
    except (ProcessLookupError, OverflowError, ValueError):
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    # a killed process that its parent has not reaped yet still answers the signal
    return stat.rpartition(")")[2].split()[:1] != ["Z"]


def _is_stray(match: re.Match) -> bool:
    pid = int(match["pid"])
    if pid == os.getpid():
        return match[0] not in _WRITING
    return not process_alive(pid)


def remove_strays(parent: str | Path) -> list[str]:
    """Remove what an interrupted :func:`write_folder` left in ``parent`` (the names it
    removed): temporary folders of processes that no longer run. A replaced folder moved aside
    whose place is empty (the writer died between its two renames) is put back instead."""
    parent = Path(parent)
    try:
        names = sorted(p.name for p in parent.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return []
    removed = []
    for name in names:
        match = _STRAY.fullmatch(name)
        stray = parent / name
        # a link is a replaced folder that was itself a link: it goes, never what it points to
        ours = stray.is_dir() or stray.is_symlink()
        if match is None or not ours or not _is_stray(match):
            continue
        home = parent / match["name"]
        if match["kind"] == "old" and not home.exists() and not home.is_symlink():
            os.rename(stray, home)
        else:
            _remove(stray)
        removed.append(name)
    return removed


def write_folder(path: str | Path, files: Mapping[str, bytes]) -> Path:
    """Put a folder holding exactly ``files`` (name: content) at ``path``, replacing the one
    there. It is written whole beside ``path`` and renamed into place, so a crash at any point
    leaves the old folder or the new one whole, never a mix; a crash between the two renames
    of a replacement leaves the old one aside, which :func:`remove_strays` puts back."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    new = _sibling(path, "new")
    _WRITING.add(new.name)
    try:
        new.mkdir()
        for name, data in files.items():
            _write_synced(new / name, data)
        _swap_in(new, path)
    finally:
        _WRITING.discard(new.name)
        if new.exists():
            shutil.rmtree(new)
    return path


def _swap_in(new: Path, path: Path) -> None:
    if not path.exists() and not path.is_symlink():
        os.rename(new, path)
        return
    old = _sibling(path, "old")
    _WRITING.add(old.name)
    try:
        os.rename(path, old)
        try:
            os.rename(new, path)
        except BaseException:
            os.rename(old, path)  # a failed rename (not a crash) keeps the old folder in place
            raise
        _remove(old)
    finally:
        _WRITING.discard(old.name)


def _remove(target: Path) -> None:
    if target.is_symlink() or not target.is_dir():  # a link goes, never what it points to
        target.unlink()
    else:
        shutil.rmtree(target)


def _names_no_target(exc: OSError, path: Path) -> bool:
    """Whether ``exc`` names the hidden temporary file beside ``path``, or no file (a write
    through a file object): then it is reported on ``path``, the file the user asked for."""
    if exc.errno is None:
        return False
    if exc.filename is None:
        return True
    name = Path(os.fsdecode(exc.filename)) if isinstance(exc.filename, str | bytes) else None
    return name is not None and name.parent == path.parent and name.name.startswith(
        f".{path.name}.")


def write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def json_text(data) -> str:
    """The text of every JSON file eahrl writes: indented, keys sorted, one final newline."""
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def write_json(path: str | Path, data) -> Path:
    return write_text(path, json_text(data))


def json_safe(value):
    """Strict JSON: NaN and inf become null, NumPy scalars plain numbers, tuples lists."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and getattr(value, "shape", None) == ():  # NumPy / JAX scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
