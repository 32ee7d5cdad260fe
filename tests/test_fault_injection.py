"""Faults of the machine met as one line: a full disk, a file-size limit and a folder not
writable stop a command with `error: PATH: cause (ECODE)` and exit status 2, no traceback, and
leave no half-written file and no temporary file beside the one asked for.

The file-size limit is a real one (RLIMIT_FSIZE in the process of the command); the full disk
and the refused write are raised in-process by the writer, where a real one cannot be made
without privileges.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from test_input_checks_more import cli, one_line_error

from eahrl import io
from eahrl.cli import common, energy

REPO = Path(__file__).resolve().parents[1]
M100 = REPO / "data" / "m100"


def _cli_with_file_size_limit(limit_bytes: int, *args: str) -> list[str]:
    # the limit is set by the child itself, before it imports anything: a preexec_fn would run
    # Python between fork and exec of this process, which JAX's threads make unsafe
    start = (f"import resource; resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, "
             f"{limit_bytes})); from eahrl.cli import main; main()")
    return [sys.executable, "-c", start, *args]


@pytest.fixture
def no_fit(monkeypatch):
    """`energy calibrate` without reading the flights or fitting: only its writes are run."""
    from eahrl.energy import calibration

    monkeypatch.setattr(energy, "load_flights", lambda *a: ([], "m100"))
    monkeypatch.setattr(calibration, "calibrate", lambda *a, **k: {"coefficients": {}})


def _fail_writes_after(monkeypatch, n_bytes: int, code: int) -> None:
    """Every Path.write_text writes ``n_bytes`` of its text, then fails as the OS would."""
    def write_text(self, text, *args, **kwargs):
        with open(self, "w") as f:
            f.write(text[:n_bytes])
        raise OSError(code, os.strerror(code))
    monkeypatch.setattr(Path, "write_text", write_text)


# --- the file-size limit, for real ------------------------------------------------------------


def test_a_file_size_limit_is_one_line_and_leaves_no_partial_figure(tmp_path):
    out, plot = tmp_path / "c.json", tmp_path / "p.png"
    # the coefficients (about 1 KiB) fit under the limit, the figure (about 80 KiB) does not
    done = subprocess.run(_cli_with_file_size_limit(32 * 1024, "energy", "calibrate", "--data",
                                                    str(M100), "--out", str(out), "--plot",
                                                    str(plot)),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [f"error: {plot}: file too large (EFBIG)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]  # no .p.png.* left
    assert out.read_text().rstrip().endswith("}")


def test_main_ignores_sigxfsz_so_a_write_past_the_limit_fails_instead_of_killing(
        monkeypatch):
    import eahrl.cli as cli_module
    from eahrl.rl import compile_cache

    calls = []
    monkeypatch.setattr(compile_cache, "enable_compile_cache", lambda: None)
    monkeypatch.setattr(cli_module, "app", lambda **kwargs: None)
    monkeypatch.setattr(signal, "signal", lambda sig, handler: calls.append((sig, handler)))
    cli_module.main()
    assert (signal.SIGXFSZ, signal.SIG_IGN) in calls


# --- a full disk and a refused write, raised by the writer ------------------------------------


def test_a_full_disk_is_one_line_naming_the_file_and_keeps_the_old_one(tmp_path, no_fit,
                                                                       monkeypatch):
    out = tmp_path / "c.json"
    out.write_text("the previous coefficients\n")
    _fail_writes_after(monkeypatch, 10, errno.ENOSPC)
    line = one_line_error(cli("energy", "calibrate", "--data", str(M100), "--out", str(out)))
    monkeypatch.undo()
    assert line == f"error: {out}: no space left on device (ENOSPC)"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"]
    assert out.read_text() == "the previous coefficients\n"


def test_a_refused_rename_is_one_line_naming_the_file(tmp_path, no_fit, monkeypatch):
    out = tmp_path / "c.json"

    def refuse(src, dst):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), src, dst)
    monkeypatch.setattr(io.os, "replace", refuse)
    line = one_line_error(cli("energy", "calibrate", "--data", str(M100), "--out", str(out)))
    monkeypatch.undo()
    assert line == f"error: {out}: permission denied (EACCES)"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_an_out_folder_not_writable_is_one_line(tmp_path, no_fit):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        line = one_line_error(cli("energy", "calibrate", "--data", str(M100), "--out",
                                  str(folder / "c.json")))
    finally:
        folder.chmod(0o700)
    assert str(folder) in line
    assert list(folder.iterdir()) == []


@pytest.mark.parametrize(("code", "cause"), [
    (errno.ENOSPC, "no space left on device (ENOSPC)"),
    (errno.EFBIG, "file too large (EFBIG)"),
    (errno.EROFS, "read-only file system (EROFS)"),
    (errno.EPERM, "operation not permitted (EPERM)"),
])
def test_the_line_of_an_os_error(code, cause):
    assert common.os_error_line(OSError(code, os.strerror(code), "/x/y.png")) == \
        f"error: /x/y.png: {cause}"


# --- the atomic writer ------------------------------------------------------------------------


def test_the_atomic_writer_removes_its_temporary_file_when_the_write_fails(tmp_path,
                                                                           monkeypatch):
    target = tmp_path / "summary.json"
    target.write_text("{}\n")
    _fail_writes_after(monkeypatch, 3, errno.ENOSPC)
    with pytest.raises(OSError) as raised:
        io.write_json(target, {"a": 1})
    monkeypatch.undo()
    assert raised.value.errno == errno.ENOSPC
    assert raised.value.filename == str(target)  # the file asked for, not the temporary one
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    assert target.read_text() == "{}\n"


def test_the_atomic_writer_removes_its_temporary_file_on_any_error(tmp_path):
    target = tmp_path / "fig.png"
    with pytest.raises(KeyboardInterrupt), io.atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
