"""Shared fixtures: small constructed missions for the physics tests.

The suite shares JAX's persistent compilation cache (one folder for both pytest workers and
the CLI subprocesses they start): many tests compile the same programs, and compilation is
most of the suite's time. Set JAX_COMPILATION_CACHE_DIR to use another folder. The `eahrl`
processes the tests start use it too, never the user's cache folder.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                      str(Path(tempfile.gettempdir()) / "eahrl-tests-jax-cache"))
# Every program goes to the cache, however fast it compiled (the CLI's own floor is 0.5 s):
# the two workers and the subprocesses compile many of the same small programs.
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# LLVM's optimisation passes are most of a compilation on the CPU, and the tests' programs run
# for moments: without them the suite compiles in half the time. XLA's own rewrites still run;
# the last bits of a result can differ from an optimised build's, which no test depends on:
# the tests that compare runs bit for bit compare two programs built the same way here.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_backend_optimization_level=0").strip()
# "on" defers to JAX_COMPILATION_CACHE_DIR (eahrl.rl.compile_cache), always set here: every
# `eahrl` process a test starts uses this folder or the one the test gives, never the user's
os.environ["EAHRL_COMPILE_CACHE"] = "on"

import jax  # noqa: E402  (after the cache folder is set)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from eahrl import sim  # noqa: E402
from eahrl.sim.mission import FAR_AWAY  # noqa: E402
from eahrl.sim.types import MAX_OBSTACLES, MAX_TARGETS  # noqa: E402

_jit_reset = jax.jit(sim.reset)


def constructed_state(params, *, position=(50.0, 50.0), heading=0.0, speed=0.0,
                      obstacles=(), targets=((350.0, 350.0),), payloads_kg=None,
                      battery_wh=None, station=None, served=None):
    """A mission with exactly the given layout (everything else from a reset).

    The arrays are built in NumPy and the reset is one jitted program: built from eager JAX
    operations, each new count of obstacles or targets compiled programs of its own."""
    _, state = _jit_reset(jax.random.PRNGKey(0), params)
    obs = np.full((MAX_OBSTACLES, 2), FAR_AWAY, np.float32)
    obs[: len(obstacles)] = np.asarray(obstacles, np.float32).reshape(-1, 2)
    tgt = np.zeros((MAX_TARGETS, 2), np.float32)
    tgt[: len(targets)] = np.asarray(targets, np.float32).reshape(-1, 2)
    n_t = len(targets)
    payloads = np.zeros(MAX_TARGETS, np.float32)
    payloads[:n_t] = payloads_kg if payloads_kg is not None else [0.025] * n_t
    served_arr = np.zeros(MAX_TARGETS, bool)
    if served is not None:
        served_arr[: len(served)] = served
    pos = np.asarray(position, np.float32)
    return state.replace(
        position=jnp.asarray(pos), heading=jnp.float32(heading), speed=jnp.float32(speed),
        obstacles=jnp.asarray(obs),
        obstacle_mask=jnp.asarray(np.arange(MAX_OBSTACLES) < len(obstacles)),
        targets=jnp.asarray(tgt), target_mask=jnp.asarray(np.arange(MAX_TARGETS) < n_t),
        payloads_kg=jnp.asarray(payloads), served=jnp.asarray(served_arr),
        goal_index=jnp.int32(0),
        battery_wh=jnp.float32(params.battery_wh if battery_wh is None else battery_wh),
        station=jnp.asarray(np.asarray(station if station is not None else position,
                                       np.float32)),
        at_station=jnp.array(station is None),
    )


# EAHRL_TEST_COMPILE_LOG=PREFIX counts XLA compilations per test (fixture setup included) in
# this process, and writes PREFIX.<worker>.json at the end; tests/compile_report.py sums them
# per file. Compilations in the `eahrl` subprocesses a test starts are not seen here.
_COMPILE_LOG = os.environ.get("EAHRL_TEST_COMPILE_LOG")
_compiles = {"n": 0, "s": 0.0}
_per_test: dict[str, list[float]] = {}

if _COMPILE_LOG:
    from jax import monitoring

    def _count_compile(event: str, duration: float, **_) -> None:
        if event == "/jax/core/compile/backend_compile_duration":
            _compiles["n"] += 1
            _compiles["s"] += duration

    monitoring.register_event_duration_secs_listener(_count_compile)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        n0, s0 = _compiles["n"], _compiles["s"]
        yield
        _per_test[item.nodeid] = [_compiles["n"] - n0, round(_compiles["s"] - s0, 3)]

    def pytest_sessionfinish(session):
        import json

        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        Path(f"{_COMPILE_LOG}.{worker}.json").write_text(json.dumps(_per_test, indent=1))


@pytest.fixture(scope="session")
def params():
    from eahrl.sim.scenarios import load_scenario

    return load_scenario("train").to_params()


@pytest.fixture(scope="session")
def jit_step():
    return jax.jit(sim.step)


@pytest.fixture
def sim_logs(tmp_path):
    """Five short simulator-format flights (enough for 2-fold CV with tiny networks); the
    input-check tests of the battery and energy commands share them."""
    from test_input_checks import power_flight

    from eahrl.telemetry import write_csv

    write_csv([power_flight(str(i), 40 + 4 * i, i) for i in range(5)], tmp_path / "logs" / "a.csv")
    return tmp_path / "logs"


VECTOR_LANES = 4
"""The lanes of every test's Gymnasium vector env: one vmapped program per lane count, shared
through the compilation cache by every file that steps a vector env (the scenario is an
argument of the program, not part of it)."""


TINY_TRAIN = ["train", "--algo", "sac", "--scenario", "E1", "--steps", "200", "--chunk-steps",
              "100", "--hidden", "8", "--buffer-size", "500", "--learning-starts", "50",
              "--eval-episodes", "2", "--checkpoint-every", "0", "--quiet"]
"""The smallest `eahrl train` of a mission agent (it can be exported): two chunks, one
checkpoint at the end. Every test file that trains through the CLI uses these options, so its
programs come from the compilation cache after the first file that compiled them (the flat SAC
run of `test_bench_train.py` is the same)."""


TINY_TRAIN_PENDULUM = [a if a != "E1" else "pendulum" for a in TINY_TRAIN]
"""The same on the pendulum toy task, for the `eahrl train` processes that tests start: its
episodes end every 200 steps, so the first checkpoint a signal test waits for comes soon, and
it is the quickest run on one core."""


@pytest.fixture(scope="session")
def finished_tiny_run(tmp_path_factory):
    """One finished TINY_TRAIN run for the whole session, both workers: the first to ask
    trains it, under a file lock, in the folder the workers' temporary folders share. A test
    that damages or extends it works on a copy (``shutil.copytree``), never on this folder."""
    import fcntl

    from typer.testing import CliRunner

    from eahrl.cli import app

    base = tmp_path_factory.getbasetemp()
    shared = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    out = shared / "finished-tiny-run"
    with open(shared / "finished-tiny-run.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (out / "summary.json").exists():  # the last file a run writes but timing.json
            result = CliRunner().invoke(app, [*TINY_TRAIN, "--out", str(out), "--overwrite"])
            assert result.exit_code == 0, result.output
    return out


@contextlib.contextmanager
def lock_held_by_a_live_process(folder: Path):
    """``folder/run.lock`` naming a live process of this machine (its pid is yielded), which
    dies on leaving: a run being written by another process, then a stale lock."""
    import json
    import subprocess
    import sys

    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (folder / "run.lock").write_text(json.dumps({"pid": holder.pid,
                                                     "host": os.uname().nodename}))
        yield holder.pid
    finally:
        holder.kill()
        holder.wait()


# The files that take longest start first: two workers take whole files (--dist loadfile) in
# collection order, and a long file left to the end keeps one worker busy while the other
# idles. The list is a hint, not a contract: a file not named keeps its place after these.
LONGEST_FIRST = ("test_reproduce_smoke.py", "test_every_algorithm_learns.py",
                 "test_sigkill_resume.py", "test_fast_blocks.py", "test_kill_at_each_write.py",
                 "test_run_safety.py", "test_eahrl_agent.py", "test_bench_train.py",
                 "test_planner.py", "test_train.py", "test_mission_ends.py", "test_cli.py",
                 "test_hac.py", "test_battery.py", "test_energy_bookkeeping.py",
                 "test_cpu_threads.py", "test_env_contract.py", "test_fly_with.py")


def pytest_collection_modifyitems(session, config, items):
    def rank(item) -> int:
        name = item.path.name
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: the order within a file, and of the rest, is kept
