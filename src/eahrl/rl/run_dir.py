"""Which folders a run may write, and one writer at a time.

A folder is a run's when it holds ``OUT/eahrl-run.json`` (:data:`MARKER_FILE`): the first file
a fresh run writes, naming the files the run writes. A fresh run goes into a missing or empty
folder, or into one of its own runs (``overwrite`` clears exactly the files the marker names);
any other folder is refused, and so is a folder inside the installed package (a shipped agent,
perhaps behind a symlink). ``OUT/run.lock`` holds the one process writing the run.

Standard library only: the lock is taken by processes that must not pay for JAX to start.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import sys
import time
import uuid
from pathlib import Path

from eahrl.io import process_alive

RUN_FILES = ("config.json", "metrics.csv", "summary.json", "timing.json", "checkpoints",
             "tensorboard")
"""What a run directory holds (besides its marker and lock): what ``overwrite`` clears."""
LOCK_FILE = "run.lock"
MARKER_FILE = "eahrl-run.json"
MARKER_FORMAT = "eahrl-run"
MARKER_VERSION = 1
COMPANION_FILES = ("unit.json",)
"""Files other eahrl commands keep beside a run (a reproduction's description of its unit,
written before the run starts): neither foreign nor the run's, so never cleared."""
LEGACY_KEYS = ("algo", "build", "fingerprint")
"""What a ``config.json`` of ours holds: how a run made before the marker is recognised."""
UNREADABLE_GRACE_S = 5.0
"""How long an unreadable lock counts as held: a writer that creates the file before its
content (an older eahrl, a filesystem without hard links) leaves it empty for a moment."""
LOCK_POLL_S = 0.005
"""Between two looks of a waiting writer: each look takes a fraction of a millisecond, and
looking much more often, a few waiters keep the holder off the CPU it needs to finish."""

_LOCK_TEMP = f".{LOCK_FILE}."
_MARKER_TEMP = f".{MARKER_FILE}."
_PACKAGE_DIR = Path(__file__).resolve().parents[1]
_HELD: set[str] = set()  # tokens of the locks this process holds
_NO_HARD_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK,
                  errno.ENOSYS}


class RunDirError(ValueError):
    """A run directory that this run may not write (printed as one line by the CLI)."""


# --- ownership --------------------------------------------------------------------------------


def _protected_dirs() -> list[Path]:
    dirs = [_PACKAGE_DIR]
    # the agents' loader is not imported for this (it starts JAX); where it has been, its
    # folder counts too, wherever it was pointed
    loading = sys.modules.get("eahrl.agents.loading")
    if loading is not None and getattr(loading, "AGENTS_DIR", None) is not None:
        dirs.append(Path(loading.AGENTS_DIR).resolve())
    return dirs


def refuse_protected(out: Path) -> None:
    """Refuse an ``out`` that is, or lies in, the installed package (its shipped agents),
    symlinks followed: a run there would replace shipped files."""
    resolved = Path(out).resolve()
    for root in _protected_dirs():
        if resolved == root or root in resolved.parents:
            raise RunDirError(f"--out {out}: resolves to {resolved}, inside the installed eahrl "
                              f"package ({root}) whose files a run would replace; give a "
                              "folder of your own")


def holds_run(out: Path) -> list[str]:
    """The run files in ``out`` (empty: no run there). A ``config.json`` alone is a start that
    failed before its first chunk, not a run: a fresh start in the same folder replaces it."""
    return [name for name in RUN_FILES if (Path(out) / name).exists()
            and name not in ("config.json", "timing.json")]


def _entries(out: Path) -> list[str]:
    """What ``out`` holds that says whose it is: not the lock (nor a contender's temporary
    lock), nor the companions of other eahrl commands."""
    try:
        names = sorted(p.name for p in Path(out).iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return []
    # a marker's temporary file is left only by a start killed while writing it
    return [n for n in names if n != LOCK_FILE and not n.startswith((_LOCK_TEMP, _MARKER_TEMP))
            and n not in COMPANION_FILES]


def _is_leftover(name: str, files: tuple[str, ...]) -> bool:
    # eahrl.io writes each file through ".NAME.<random>" beside it; a process killed
    # mid-write leaves that behind, and it is still the run's
    return any(name.startswith(f".{f}.") for f in files)


def _plain_name(name) -> bool:
    return (isinstance(name, str) and name not in ("", ".", "..", MARKER_FILE, LOCK_FILE)
            and "/" not in name and os.sep not in name and "\0" not in name)


def read_marker(out: Path) -> tuple[str, ...] | None:
    """The files the marker of ``out`` names, or None where there is no marker."""
    path = Path(out) / MARKER_FILE
    if not path.exists() and not path.is_symlink():
        return None
    try:
        marker = json.loads(path.read_text())
        ok = (isinstance(marker, dict) and marker.get("format") == MARKER_FORMAT
              and isinstance(marker.get("version"), int) and isinstance(marker.get("files"),
                                                                        list))
        files = marker["files"] if ok else []
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise RunDirError(f"--out {out}: {path} is not readable ({why}); give another --out, or "
                          "delete the marker if the folder is yours to reuse") from None
    if not ok or not all(_plain_name(f) for f in files):
        raise RunDirError(f"--out {out}: {path} is not an eahrl run marker; give another --out, "
                          "or delete the file if the folder is yours to reuse")
    return tuple(files)


def _legacy_run(out: Path) -> bool:
    """A run made before the marker existed: its ``config.json`` is one of ours."""
    try:
        config = json.loads((Path(out) / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(config, dict) and all(k in config for k in LEGACY_KEYS)


def _run_files(out: Path) -> tuple[str, ...] | None:
    """The files of the run in ``out`` (None: no run there, by marker or by config.json)."""
    files = read_marker(out)
    if files is None and _legacy_run(out):
        # a run made before the marker existed: ours by its config.json (algo, build and
        # fingerprint, which only a run writes), so it resumes; but only the names a run has
        # always written are taken for its files, so overwrite clears those alone and any
        # other file counts as foreign. A resume adds no marker (a refused one must leave the
        # folder as it was); a fresh start or an overwrite marks the folder.
        files = RUN_FILES
    return files


def _foreign(files: tuple[str, ...] | None, entries: list[str]) -> list[str]:
    if files is None:
        return entries
    return [n for n in entries if n != MARKER_FILE and n not in files
            and not _is_leftover(n, files)]


def foreign_files(out: Path) -> list[str]:
    """What ``out`` holds that is not its run's (everything, where no run is there), besides
    the lock and the companions: the files a fresh start there with ``overwrite`` refuses."""
    return _foreign(_run_files(out), _entries(out))


def run_entries(out: Path) -> list[str]:
    """What in ``out`` shows a run there: its marker (or the ``config.json`` of a run made
    before the marker), the run's files present, and the lock. Empty: no run's folder."""
    out = Path(out)
    files = _run_files(out)
    lock = [LOCK_FILE] if (out / LOCK_FILE).exists() else []
    if files is None:
        return lock
    marker = [MARKER_FILE] if (out / MARKER_FILE).exists() else []
    return marker + [n for n in files if (out / n).exists()] + lock


def _ownership(out: Path) -> tuple[tuple[str, ...] | None, list[str]]:
    """(the run's files, the foreign entries) of ``out``; (None, []) for a missing or empty
    folder. Refuses a non-empty folder that is not a run of ours."""
    entries = _entries(out)
    files = _run_files(out)
    if files is None:
        if entries:
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise RunDirError(f"--out {out}: the folder holds files that are not an eahrl run "
                              f"({shown}); give an empty or new folder (--overwrite clears only "
                              "eahrl runs)")
        return None, []
    return files, _foreign(files, entries)


def check_run_dir(out: Path, resume: bool, overwrite: bool) -> tuple[str, ...] | None:
    """Refuse, writing nothing, what :func:`claim_run_dir` would refuse; the run's files (None:
    a missing or empty folder)."""
    if resume and overwrite:
        raise RunDirError("--resume and --overwrite: choose one")
    refuse_protected(out)
    files, foreign = _ownership(out)
    if resume:
        _refuse_nothing_to_resume(Path(out))
        return files
    if files is None:
        return files
    found = holds_run(out)
    if found and not overwrite:
        raise RunDirError(f"--out {out} holds a run ({', '.join(found)}); continue it with "
                          f"--resume {out}, or start again with --overwrite (clears it)")
    if foreign and overwrite:
        # refused rather than kept beside the new run: a file the run did not write, in a
        # folder about to be cleared, says the folder may not be what the user thinks, and
        # a refusal loses nothing
        raise RunDirError(f"--out {out}: holds files that are not the run's "
                          f"({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}); "
                          "move them out before --overwrite, or give another --out")
    return files


def _refuse_nothing_to_resume(out: Path) -> None:
    """Refuse --resume of a folder with no checkpoint, saying how to start it (a fresh start
    over what a run left is refused without --overwrite, so each refusal names the way out of
    both). A checkpoint is a step-numbered folder in ``checkpoints`` (eahrl.rl.checkpoint)."""
    ckpts = out / "checkpoints"
    if ckpts.is_dir() and any(p.name.isdigit() and p.is_dir() for p in ckpts.iterdir()):
        return
    # a run writes its config.json before any other file: without one, the files are not a
    # run of ours, and --overwrite is no advice to give about them
    found = holds_run(out) if (out / "config.json").is_file() else []
    if found:
        raise RunDirError(f"--resume {out}: the run stopped before its first checkpoint, so "
                          f"there is nothing to continue; start it again with --out {out} "
                          f"--overwrite in place of --resume (clears {', '.join(found)})")
    raise RunDirError(f"--resume {out}: holds no run to continue (no checkpoint); start it "
                      f"with --out {out}, without --resume")


def write_marker(out: Path) -> None:
    """Mark ``out`` as a run's (atomically: a reader sees no marker or a whole one)."""
    path = Path(out) / MARKER_FILE
    tmp = Path(out) / f"{_MARKER_TEMP}{uuid.uuid4().hex}"
    text = json.dumps({"format": MARKER_FORMAT, "version": MARKER_VERSION,
                       "files": list(RUN_FILES)}, indent=2) + "\n"
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _remove(target: Path) -> None:
    if target.is_symlink() or not target.is_dir():  # a link goes, never what it points to
        target.unlink(missing_ok=True)
    else:
        shutil.rmtree(target)


def claim_run_dir(out: Path, resume: bool, overwrite: bool) -> None:
    """Make ``out`` this run's: refuse another run there unless ``overwrite`` (which clears
    the files its marker names and nothing else), refuse a folder that is not a run of ours,
    and write the marker before anything else of a fresh run. ``resume`` continues the run
    that is there and writes nothing here (a refused resume leaves the folder as it was)."""
    out = Path(out)
    files = check_run_dir(out, resume, overwrite)
    if resume:
        return
    if overwrite and files is not None:
        for name in sorted(p.name for p in out.iterdir()):
            if name in files or _is_leftover(name, files):
                _remove(out / name)
    write_marker(out)


# --- the lock ---------------------------------------------------------------------------------


_GONE = object()


def _read_lock(path: Path):
    """The holder's record, None where the file cannot be read as one, _GONE where it is
    not there."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return _GONE
    except OSError:
        return None
    try:
        holder = json.loads(text)
        if not isinstance(holder, dict) or not 0 < int(holder["pid"]) < 2**31:
            return None
    except (ValueError, KeyError, TypeError):
        return None
    return holder


@contextlib.contextmanager
def _guard(out: Path):
    """Serialises looking at a lock and removing it (a stale one, or one's own): between a
    look and a removal, another process could otherwise put a live lock in the place of the
    one looked at. A kernel lock on the folder itself, released when its process dies, so the
    guard never goes stale; where the platform or filesystem has none, nothing is held."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    try:
        fd = os.open(out, os.O_RDONLY)
    except OSError:
        yield
        return
    try:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _refusal_or_break(out: Path, path: Path, me: dict) -> str | None:
    """Why the lock at ``path`` is held (one line), or None after removing a stale lock or
    finding none: then it may be taken."""
    with _guard(out):
        holder = _read_lock(path)
        if holder is _GONE:
            return None
        if holder is None:
            try:
                age = time.time() - path.stat().st_mtime
            except FileNotFoundError:
                return None
            if age < UNREADABLE_GRACE_S:
                return (f"--out {out}: another process is taking {path}; try again in a few "
                        "seconds")
        else:
            pid, host = int(holder["pid"]), holder.get("host")
            if host not in (None, me["host"]):
                return (f"--out {out}: locked by process {pid} on {host}; if it no longer runs, "
                        f"delete {path}")
            if pid == me["pid"] and holder.get("token") in _HELD:
                return (f"--out {out}: this process is already writing this run; use another "
                        "--out")
            if pid != me["pid"] and process_alive(pid):
                return (f"--out {out}: process {pid} is writing this run; wait for it to "
                        "finish or use another --out")
            # else: its process is gone (our own pid on a lock we do not hold: an earlier
            # process that had this pid)
        path.unlink(missing_ok=True)
        return None


def writer_of(out: Path) -> str | None:
    """Who is writing the run in ``out`` (``"process PID"``, ``"process PID on HOST"``), or
    None where no live process holds its lock. Only looks: a stale lock is left for the next
    writer to take over, so a reader needs no write access to the run."""
    path = Path(out) / LOCK_FILE
    holder = _read_lock(path)
    if holder is _GONE:
        return None
    if holder is None:
        try:
            young = time.time() - path.stat().st_mtime < UNREADABLE_GRACE_S
        except FileNotFoundError:
            return None
        return "a process starting now" if young else None
    pid, host = int(holder["pid"]), holder.get("host")
    if host not in (None, socket.gethostname()):
        return f"process {pid} on {host}"  # its process cannot be checked from here
    if pid == os.getpid():
        return "this process" if holder.get("token") in _HELD else None
    return f"process {pid}" if process_alive(pid) else None


def _create_exclusive(path: Path, text: str) -> None:
    fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def acquire_run_lock(out: Path, wait_s: float = 0.0) -> dict:
    """Take ``OUT/run.lock`` (waiting up to ``wait_s`` for its holder); the lock's record.

    The lock is a hard link to a complete temporary file, so it never exists without its
    content: a reader sees no lock or a whole one. A lock whose process no longer runs on this
    host is taken over; one of another host is refused (its process cannot be checked).
    """
    out = Path(out)
    path = out / LOCK_FILE
    me = {"pid": os.getpid(), "host": socket.gethostname(), "token": uuid.uuid4().hex,
          "started": time.time()}
    text = json.dumps(me)
    tmp = out / f"{_LOCK_TEMP}{me['token']}"
    deadline = time.monotonic() + wait_s
    _create_exclusive(tmp, text)
    try:
        while True:
            try:
                os.link(tmp, path)
                break
            except FileExistsError:
                pass
            except OSError as exc:
                if exc.errno not in _NO_HARD_LINKS:
                    raise
                try:  # no hard links here: the readers' grace covers the empty moment
                    _create_exclusive(path, text)
                    break
                except FileExistsError:
                    pass
            refusal = _refusal_or_break(out, path, me)
            if refusal is None:
                continue
            if time.monotonic() >= deadline:
                raise RunDirError(refusal)
            time.sleep(LOCK_POLL_S)
    finally:
        tmp.unlink(missing_ok=True)
    _HELD.add(me["token"])
    return me


def release_run_lock(out: Path, record: dict) -> None:
    """Remove ``OUT/run.lock`` if it is still the one ``record`` took (never another's)."""
    path = Path(out) / LOCK_FILE
    try:
        with _guard(Path(out)):
            holder = _read_lock(path)
            if isinstance(holder, dict) and holder.get("token") == record["token"]:
                path.unlink(missing_ok=True)
    finally:
        _HELD.discard(record["token"])


@contextlib.contextmanager
def run_lock(out: Path, wait_s: float = 0.0):
    """Hold ``OUT/run.lock`` while this process writes the run: a second writer is refused
    (after ``wait_s``), the lock of a process that no longer runs (killed) is taken over."""
    record = acquire_run_lock(out, wait_s)
    try:
        yield record
    finally:
        release_run_lock(out, record)
