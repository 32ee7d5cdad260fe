"""Bounded memory for resampling and windowing: a jump in the timestamps, or a step far finer
than the data, is refused with one line before anything the size of the span is allocated.

The refusals of the commands run in one child process whose address space is capped at what it
holds after its imports plus 1 GiB: resampling a 10^9 s span at 1 s needs 8 GB for its time grid
alone, so a check that came after the allocation would fail there with a MemoryError, not with
the refusal. The library checks run here on inputs small enough to be harmless if a check were
missing, or against limits lowered for the test.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_input_checks import M100_HEADER, m100_rows, power_flight, write

from eahrl.battery import features, prepare
from eahrl.telemetry import (
    PHASES,
    Flight,
    TelemetryError,
    load_csv,
    load_m100,
    parse_mapping,
    resample,
    resampled_steps,
    schema,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_M100 = ROOT / "data" / "m100"
JUMP_S = 1e9
#: A jump the adapters load (a flight of under a day: schema.check_flight_extent refuses
#: longer ones at load), which resampling at a millisecond step still refuses.
LOADED_JUMP_S = 2e4


def m100_logs(root: Path, landing_shift: float = 0.0) -> Path:
    """Two M100-layout flights (take-off, cruise on lines 2-101 for flight 1, landing); the
    landing of flight 1 shifted by ``landing_shift`` seconds."""
    write(root / "telemetry_takeoff.csv", M100_HEADER, m100_rows(1, 0.0, 5) + m100_rows(2, 0.0, 5))
    write(
        root / "telemetry_cruise.csv",
        M100_HEADER,
        m100_rows(1, 1.0, 100) + m100_rows(2, 1.0, 100),
    )
    write(
        root / "telemetry_landing.csv",
        M100_HEADER,
        m100_rows(1, 11.0 + landing_shift, 5) + m100_rows(2, 11.0, 5),
    )
    return root


def shifted(flight: Flight, at: int, by: float) -> Flight:
    """``flight`` with every sample from ``at`` on moved ``by`` seconds later."""
    time = flight.time.copy()
    time[at:] += by
    return Flight(
        flight.flight_id,
        time,
        flight.position,
        flight.velocity,
        flight.payload_kg,
        flight.signal,
        flight.signal_kind,
        phase=flight.phase,
    )


# ---------------------------------------------------------------------------------------------
# The commands, in a child process with a capped address space
# ---------------------------------------------------------------------------------------------

CHILD = r"""
import json, resource, sys, time

import jax
from typer.testing import CliRunner

import eahrl.battery.train  # noqa: F401  (what the commands import, before the cap)
import eahrl.energy.calibration  # noqa: F401
from eahrl.battery import load_shipped
from eahrl.cli import app

jax.devices()
load_shipped("power-m100")


def address_space() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmSize")


cap = address_space() + int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_AS, (cap, resource.getrlimit(resource.RLIMIT_AS)[1]))
runner = CliRunner()
results = []
for args in json.loads(sys.argv[2]):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    r = runner.invoke(app, args)
    results.append({
        "exit": r.exit_code,
        "output": r.output,
        "exception": repr(r.exception),
        "seconds": time.perf_counter() - start,
        "maxrss_growth_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before,
    })
print(json.dumps(results))
"""

HEADROOM = 2**30


@pytest.fixture(scope="module")
def refusals(tmp_path_factory) -> tuple[dict[str, dict], Path]:
    """What each command printed in the capped child process, and the folder of the logs with
    the jump."""
    if not Path("/proc/self/status").exists():
        pytest.skip("needs Linux (/proc) to cap the address space")
    tmp = tmp_path_factory.mktemp("bounded")
    jumped = m100_logs(tmp / "jumped", landing_shift=JUMP_S)
    plain = m100_logs(tmp / "plain")
    out = str(tmp / "out.json")
    model = str(tmp / "m.msgpack")
    commands = {
        "energy calibrate": ["energy", "calibrate", "--data", str(jumped), "--out", out],
        "energy evaluate": ["energy", "evaluate", "--data", str(jumped)],
        "battery evaluate": ["battery", "evaluate", "--data", str(jumped)],
        "battery fit": ["battery", "fit", "--data", str(jumped), "--out", model],
        "battery fit shipped --dt 1e-5": [
            "battery", "fit", "--data", str(SHIPPED_M100), "--out", model, "--dt", "0.00001",
        ],
        "battery fit windows --dt 1e-5": [
            "battery", "fit", "--data", str(plain), "--out", model, "--dt", "0.00001",
        ],
    }
    # CPU only: a GPU client would reserve its memory inside the capped address space.
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MALLOC_ARENA_MAX": "2"}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(HEADROOM), json.dumps(list(commands.values()))],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not (tmp / "out.json").exists() and not (tmp / "m.msgpack").exists()
    return dict(zip(commands, results, strict=True)), jumped


def refusal_line(result: dict) -> str:
    """The one `error: ...` line of a command refused with exit status 2, quickly and within
    the capped memory."""
    assert result["exit"] == 2, result
    lines = [line for line in result["output"].splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, result["output"]
    assert "Traceback" not in result["output"] and "MemoryError" not in result["output"]
    assert result["seconds"] < 5, result
    assert result["maxrss_growth_kib"] * 1024 < HEADROOM, result
    return lines[0]


@pytest.mark.parametrize(
    "command", ["energy calibrate", "energy evaluate", "battery evaluate", "battery fit"]
)
def test_a_jump_of_1e9_s_is_refused_naming_the_gap(refusals, command) -> None:
    results, jumped = refusals
    line = refusal_line(results[command])
    # Refused at load (the flight lasts over a day), before any resampling could allocate.
    assert line == (
        f"error: {jumped}: flight 1 lasts 277777.8 h, more than 24 h: a time gap of 1e+09 s "
        "between row 101 of telemetry_cruise.csv and row 2 of telemetry_landing.csv "
        "(t = 10.9 s and 1e+09 s): the timestamps jump"
    )


def test_a_step_far_finer_than_the_shipped_data_is_refused(refusals) -> None:
    line = refusal_line(refusals[0]["battery fit shipped --dt 1e-5"])
    assert line.startswith(f"error: {SHIPPED_M100}: flight ")
    assert "at a 1e-05 s step needs" in line and "over the limit of 10,000,000 a flight" in line
    assert "the step is too small for a flight this long (a step of at least" in line


def test_windows_over_their_budget_are_refused_before_resampling(refusals) -> None:
    results, jumped = refusals
    line = refusal_line(results["battery fit windows --dt 1e-5"])
    # Two flights of about 10.5 s of cruise each: 1.05 million steps each at 1e-5 s.
    assert line == (
        f"error: {jumped.parent / 'plain'}: 2,099,960 windows of 20 steps at step dt 1e-05 s "
        "would take 1.1 GiB, over the limit of 1 GiB: the step is too small for these flights "
        "(a step of at least 1.1e-05 s fits)"
    )


# ---------------------------------------------------------------------------------------------
# The library checks
# ---------------------------------------------------------------------------------------------


def test_resampled_steps_names_the_rows_of_the_jump(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    times = [f"{t:.1f}" for t in np.arange(60.0) + LOADED_JUMP_S * (np.arange(60) >= 30)]
    write(path, "t,x,y,vx,vy,P", [f"{t},{i},0,1,0,300" for i, t in enumerate(times)])
    (flight,) = load_csv(path, parse_mapping("time=t,x=x,y=y,vx=vx,vy=vy,power=P"))
    with pytest.raises(TelemetryError) as err:
        resampled_steps(flight, 1e-3)
    assert str(err.value) == (
        f"{path}: flight log: resampling its 20059 s at a 0.001 s step needs 2.01e+07 steps, "
        "over the limit of 10,000,000 a flight: a time gap of 20001 s between rows 31 and 32 "
        "(t = 29 s and 20030 s): the timestamps jump"
    )
    # Selecting samples keeps where they were read.
    assert flight.select(np.arange(60) >= 29).largest_gap()[1].startswith("rows 31 and 32 ")


def test_m100_rows_name_their_files(tmp_path: Path) -> None:
    flights = load_m100(m100_logs(tmp_path, landing_shift=LOADED_JUMP_S))
    gap, at = flights[0].largest_gap()
    assert gap == pytest.approx(LOADED_JUMP_S, abs=1.0)
    assert at.startswith("row 101 of telemetry_cruise.csv and row 2 of telemetry_landing.csv")
    gap, at = flights[1].largest_gap()  # between take-off and cruise: not a jump
    assert gap == pytest.approx(0.6) and "telemetry_takeoff.csv" in at
    assert resampled_steps(flights[1], 1.0) == 11


@pytest.mark.parametrize("dt", [1e-6, 5e-324])
def test_a_step_too_small_is_refused_with_the_step_that_fits(dt) -> None:
    f = power_flight("7", 40, 0)  # 39 s, no gap
    with pytest.raises(TelemetryError) as err:
        resampled_steps(f, dt)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"7: flight 7: resampling its 39 s at a {dt:g} s step needs ")
    assert text.endswith(
        "the step is too small for a flight this long (a step of at least 3.9e-06 s fits)"
    )
    assert resampled_steps(f, 3.9e-6) <= schema.MAX_RESAMPLED_STEPS


def test_resample_checks_before_it_allocates(monkeypatch) -> None:
    monkeypatch.setattr(schema, "MAX_RESAMPLED_STEPS", 1000)
    f = shifted(power_flight("3", 40, 0), 20, 5000.0)
    with pytest.raises(TelemetryError, match=r"over the limit of 1,000 a flight: a time gap of "
                       r"5001 s between samples 20 and 21 \(t = 19 s and 5020 s\)"):
        resample(f, 1.0)
    # On its grid already, a flight is returned as it is: nothing to allocate, nothing refused.
    long = power_flight("4", 1500, 0)
    assert resample(long, 1.0) is long and resampled_steps(long, 1.0) == 1500


@pytest.mark.parametrize("dt", [0.05, 0.3, 1.0, 2.5])
def test_phase_counts_match_the_resampled_flight(dt) -> None:
    rng = np.random.default_rng(int(dt * 100))
    n = 400
    time = np.cumsum(rng.uniform(0.02, 0.4, n))
    time[200:] += 7.3  # a logging gap
    phase = np.repeat([1, 2, 2, 3], n // 4)
    f = Flight("p", time, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.full(n, 300.0),
               "power", phase=phase)
    counted = schema.resampled_phase_steps(f, dt)
    actual = np.bincount(resample(f, dt).phase, minlength=len(PHASES))
    assert counted.sum() == actual.sum()
    assert np.abs(counted - actual).max() <= 1


def test_the_step_suggested_fits_every_flight_and_the_windows() -> None:
    """The flight named is the one that needs the most steps, and the step suggested meets the
    windows' limit too, so that the step it names is not refused in turn."""
    flights = load_m100(SHIPPED_M100)
    with pytest.raises(TelemetryError) as err:
        prepare(flights, dt=1e-5)
    text = str(err.value)
    longest = max(flights, key=lambda f: f.time[-1] - f.time[0])
    assert text.startswith(f"{SHIPPED_M100}: flight {longest.flight_id}: resampling its ")
    suggested = float(re.search(r"a step of at least (\S+) s fits\)$", text).group(1))
    assert suggested > max(f.time[-1] - f.time[0] for f in flights) / schema.MAX_RESAMPLED_STEPS
    schema.check_resampling(flights, suggested)
    assert features.check_window_bytes(flights, suggested, 20) <= features.MAX_WINDOW_BYTES


def test_prepare_refuses_windows_over_the_budget_before_resampling(monkeypatch) -> None:
    flights = [power_flight(str(i), 40, i) for i in range(3)]
    monkeypatch.setattr(features, "MAX_WINDOW_BYTES", 2**20)

    def boom(*args, **kwargs):
        raise AssertionError("resampled before the windows were sized")

    with monkeypatch.context() as m:
        m.setattr(features, "resample", boom)
        with pytest.raises(ValueError) as err:
            prepare(flights, dt=0.01)
    text = str(err.value)
    assert text == (
        "11,640 windows of 20 steps at step dt 0.01 s would take 6.22 MiB, over the limit of "
        "1 MiB: the step is too small for these flights (a step of at least 0.0622 s fits)"
    )
    w = prepare(flights, dt=0.0622)  # the step it names fits
    assert w.x.nbytes <= features.MAX_WINDOW_BYTES


def test_prepare_names_a_jump_that_makes_the_windows_too_many(monkeypatch) -> None:
    monkeypatch.setattr(features, "MAX_WINDOW_BYTES", 2**20)
    flights = [shifted(power_flight("0", 40, 0), 20, 10_000.0), power_flight("1", 40, 1)]
    with pytest.raises(ValueError) as err:
        prepare(flights, dt=1.0)
    assert str(err.value).endswith(
        "flight 0 has a time gap of 10001 s between samples 20 and 21 "
        "(t = 19 s and 10020 s): the timestamps jump"
    )


def test_valid_data_is_prepared_as_before() -> None:
    """The guard only refuses: what it lets through is resampled and windowed unchanged."""
    flights = load_m100(SHIPPED_M100)
    w = prepare(flights, dt=1.0)
    assert len(w) == 695  # the shipped figure (results/battery/grid.json)
    assert features.check_window_bytes(flights, 1.0, 20) == w.x.nbytes
