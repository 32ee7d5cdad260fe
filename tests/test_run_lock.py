"""One writer per run directory: ``OUT/run.lock`` is exclusive under contention, never seen
without its content, taken over only from a process that is gone, and released only by its
holder. The contending processes load only :mod:`eahrl.rl.run_dir` (no JAX), so they start
fast."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eahrl.rl import run_dir
from eahrl.rl.run_dir import (
    LOCK_FILE,
    RunDirError,
    acquire_run_lock,
    release_run_lock,
    run_lock,
)

PROCESSES = 10
ROUNDS = 1000
"""Rounds per process that the lock must hold through (the slow test runs them all)."""
FAST_ROUNDS = int(os.environ.get("EAHRL_LOCK_ROUNDS", "100"))
"""Rounds per process in the default run: a few seconds on two cores. The full ROUNDS run
under ``pytest -m slow`` (or with EAHRL_LOCK_ROUNDS=1000)."""

WORKER = r"""
import importlib.util, os, sys, time
from pathlib import Path

# the module alone, from its file: ten interpreters importing the package (and Gymnasium,
# which it registers with) would take seconds on two cores before the first round
spec = importlib.util.spec_from_file_location("run_dir", sys.argv[6])
run_dir = importlib.util.module_from_spec(spec)
spec.loader.exec_module(run_dir)
acquire_run_lock, release_run_lock = run_dir.acquire_run_lock, run_dir.release_run_lock

out, log, go = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
rounds, crash_at = int(sys.argv[4]), int(sys.argv[5])
fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
me = os.getpid()


def note(word):
    os.write(fd, f"{word} {me}\n".encode())  # one append: lines of two holders never mix


while not go.exists():  # all start together: the most contention
    time.sleep(0.001)
for i in range(rounds):
    lock = acquire_run_lock(out, wait_s=300)
    note("enter")
    if i == crash_at:  # die holding the lock: the others must take it over, one of them
        note("crash")
        os._exit(3)
    time.sleep(0)
    note("exit")
    release_run_lock(out, lock)
"""


def _dead_pid() -> int:
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    done.wait()
    return done.pid


def _contend(tmp_path: Path, rounds: int, crashers: int = 0, timeout: float = 600) -> None:
    """PROCESSES processes each take the lock ``rounds`` times (the first ``crashers`` die
    holding it halfway); the shared log must show one holder at a time."""
    out, log, go = tmp_path / "run", tmp_path / "log", tmp_path / "go"
    out.mkdir()
    # a lock left by a killed run: taken over by exactly one of the contenders
    (out / LOCK_FILE).write_text(json.dumps({"pid": _dead_pid(), "host": socket.gethostname(),
                                             "token": "gone"}))
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, str(out), str(log), str(go),
                               str(rounds), str(rounds // 2 if i < crashers else -1),
                               run_dir.__file__],
                              stderr=subprocess.PIPE)
             for i in range(PROCESSES)]
    go.touch()
    deadline = time.monotonic() + timeout
    try:
        # polled, not waited one by one: a dead holder is reaped at once (until then its pid
        # is a zombie's, which the lock also counts as gone)
        while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
    for i, p in enumerate(procs):
        assert p.returncode == (3 if i < crashers else 0), p.stderr.read().decode()
        p.stderr.close()

    holder, entered = None, {}
    lines = log.read_text().splitlines()
    for n, line in enumerate(lines):
        word, pid = line.split()
        if word == "enter":
            assert holder is None, f"line {n}: {pid} entered while {holder} held the lock"
            holder = pid
            entered[pid] = entered.get(pid, 0) + 1
        else:
            assert holder == pid, f"line {n}: {word} {pid} while {holder} held the lock"
            holder = None
    expected = sorted([rounds // 2 + 1] * crashers + [rounds] * (PROCESSES - crashers))
    assert sorted(entered.values()) == expected
    if lines[-1].startswith("crash"):
        # the last holder died holding it: the lock stays until the next writer takes it over
        run_dir.release_run_lock(out, run_dir.acquire_run_lock(out))
    assert not (out / LOCK_FILE).exists()  # the last holder released it
    assert sorted(p.name for p in out.iterdir()) == []  # and no temporary lock was left


def test_ten_processes_never_hold_the_lock_at_once(tmp_path):
    _contend(tmp_path, FAST_ROUNDS, timeout=120)


def test_locks_of_killed_holders_are_taken_over_by_one_contender_at_a_time(tmp_path):
    _contend(tmp_path, 40, crashers=4, timeout=120)


@pytest.mark.slow
def test_ten_processes_never_hold_the_lock_at_once_through_all_rounds(tmp_path):
    _contend(tmp_path, ROUNDS)


def test_the_lock_module_starts_no_jax():
    # what lets a process check or take a run's lock without paying for JAX to start
    done = subprocess.run([sys.executable, "-c", "import sys, eahrl.rl.run_dir; "
                           "print('jax' in sys.modules)"], capture_output=True, text=True,
                          timeout=60)
    assert done.stdout.strip() == "False", done.stderr


def test_the_lock_is_whole_from_its_first_moment_and_released_by_its_holder(tmp_path):
    with run_lock(tmp_path) as me:
        holder = json.loads((tmp_path / LOCK_FILE).read_text())
        assert holder["pid"] == os.getpid() and holder["token"] == me["token"]
        assert [p.name for p in tmp_path.iterdir()] == [LOCK_FILE]  # no temporary left
        line = str(pytest.raises(RunDirError, acquire_run_lock, tmp_path).value)
        assert line == (f"--out {tmp_path}: this process is already writing this run; use "
                        "another --out")
    assert not (tmp_path / LOCK_FILE).exists()


def test_a_release_leaves_a_lock_that_is_no_longer_its_own(tmp_path):
    lock = acquire_run_lock(tmp_path)
    theirs = json.dumps({"pid": os.getppid(), "host": socket.gethostname(), "token": "theirs"})
    (tmp_path / LOCK_FILE).write_text(theirs)  # e.g. taken over while this one was stopped
    release_run_lock(tmp_path, lock)
    assert (tmp_path / LOCK_FILE).read_text() == theirs


def test_an_unreadable_lock_is_held_until_it_is_old(tmp_path):
    path = tmp_path / LOCK_FILE
    path.write_text("")  # what a writer that creates before it writes shows for a moment
    line = str(pytest.raises(RunDirError, acquire_run_lock, tmp_path).value)
    assert line == f"--out {tmp_path}: another process is taking {path}; try again in a few seconds"
    assert path.read_text() == ""
    old = time.time() - run_dir.UNREADABLE_GRACE_S - 1
    os.utime(path, (old, old))  # a crash cut it short: taken over
    with run_lock(tmp_path) as me:
        assert json.loads(path.read_text())["token"] == me["token"]


def test_a_lock_of_a_live_process_is_refused_and_one_of_a_dead_one_taken_over(tmp_path):
    path = tmp_path / LOCK_FILE
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        path.write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname()}))
        line = str(pytest.raises(RunDirError, acquire_run_lock, tmp_path, 0.05).value)
        assert line == (f"--out {tmp_path}: process {holder.pid} is writing this run; wait for "
                        "it to finish or use another --out")
        holder.kill()
        time.sleep(0.2)
        if not Path("/proc/self/stat").exists():  # no zombie to tell apart: reap it
            holder.wait()
        # not reaped yet: a zombie's pid still answers signals, and counts as gone
        with run_lock(tmp_path) as me:
            assert json.loads(path.read_text())["token"] == me["token"]
    finally:
        holder.kill()
        holder.wait()


def test_a_lock_of_another_host_is_refused_and_names_the_file(tmp_path):
    path = tmp_path / LOCK_FILE
    path.write_text(json.dumps({"pid": 1, "host": "elsewhere.invalid"}))
    line = str(pytest.raises(RunDirError, acquire_run_lock, tmp_path).value)
    assert line == (f"--out {tmp_path}: locked by process 1 on elsewhere.invalid; if it no "
                    f"longer runs, delete {path}")
