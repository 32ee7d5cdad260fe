"""`battery fit` with its defaults beats the naive baselines on flights it never saw;
progress is reported off a terminal; the model file records how it was chosen; derived
flight-state inputs are right and differentiable; old and foreign model files."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import serialization

from eahrl.battery import FEATURES, load, save
from eahrl.battery.features import DERIVED, derived_channels
from eahrl.battery.model import selection
from eahrl.telemetry import PHASES, Flight

NOISE_W = 1.0  # measurement noise of the synthetic power


def step_flight(fid: str, n: int, seed: int) -> Flight:
    """A flight whose answer is known: power = 100 + 2 v^2 + noise (sd NOISE_W), the speed v
    piecewise constant, jumping every 3-8 s. The step's own speed is in the last row of its
    window, so the best predictor's error is the noise; persistence and the linear trend err by
    the jumps (about 2 * d(v^2), tens of W)."""
    rng = np.random.default_rng(seed)
    speed = np.empty(n)
    i = 0
    while i < n:
        run = int(rng.integers(3, 9))
        speed[i : i + run] = rng.uniform(2.0, 12.0)
        i += run
    heading = np.cumsum(rng.normal(0, 0.05, n))
    vel = np.stack([speed * np.cos(heading), speed * np.sin(heading), np.zeros(n)], 1)
    pos = np.cumsum(vel, 0)
    power = 100 + 2 * speed**2 + rng.normal(0, NOISE_W, n)
    return Flight(
        fid,
        np.arange(n, dtype=float),
        pos,
        vel,
        np.full(n, 0.1),
        power,
        "power",
        phase=np.full(n, PHASES.index("cruise")),
    )


@pytest.mark.slow  # a learning check: fits predictors on the real flights (75-105 s)
def test_default_fit_beats_both_baselines_on_held_out_flights(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from eahrl.cli.battery import app
    from eahrl.telemetry import write_csv

    write_csv([step_flight(f"f{i}", 90, i) for i in range(10)], tmp_path / "fit" / "a.csv")
    write_csv([step_flight(f"t{i}", 90, 100 + i) for i in range(4)], tmp_path / "test" / "a.csv")
    out = tmp_path / "m.msgpack"
    runner = CliRunner()
    # Defaults throughout (inputs chosen by CV, paper setting, early stopping, automatic
    # stride) except a narrower network, for the test's time.
    res = runner.invoke(
        app,
        [
            "fit",
            "--data",
            str(tmp_path / "fit"),
            "--format",
            "sim",
            "--hidden",
            "16",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    # Progress off a terminal (CliRunner is not one): plain lines, folds, epochs, expected time.
    assert "expected about" in res.output and "at most" in res.output
    assert "cv epoch 1/50" in res.output and "ETA" in res.output
    assert "cv fold 1 of 5" in res.output and "cv fold 5 of 5" in res.output
    doc = json.loads(res.output[res.output.index("\n{") + 1 :])
    assert {r["inputs"] for r in doc["selection"]} == {"paper", "relative", "relative+state"}
    # The model file records the choice and the table it was made from.
    rec = selection(load(out).config)
    assert rec["chosen"]["inputs"] == doc["chosen"]["inputs"] == load(out).config.inputs
    assert len(rec["table"]) == 3 and rec["chosen"]["best_epoch"] == load(out).config.epochs
    res = runner.invoke(
        app,
        [
            "evaluate",
            "--data",
            str(tmp_path / "test"),
            "--format",
            "sim",
            "--model",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    ev = json.loads(res.output)
    base = min(b["next_step_rmse"] for b in ev["baselines"].values())
    assert base > 10 * NOISE_W  # the baselines really are bad here
    assert ev["beats_baselines"]
    assert ev["next_step_rmse"] < 0.5 * base, (ev["next_step_rmse"], base)


def test_derived_channels_are_exact_and_differentiable() -> None:
    x = np.zeros((1, 5, len(FEATURES)), np.float32)
    i = {f: k for k, f in enumerate(FEATURES)}
    x[0, :, i["dt"]] = 1.0
    x[0, :, i["speed"]] = [1.0, 2.0, 4.0, 4.0, 4.0]
    # displacements of rows 1..4: east, east, north, north (a 90 degree left turn at row 3)
    x[0, :, i["x"]] = [0.0, 1.0, 2.0, 2.0, 2.0]
    x[0, :, i["y"]] = [0.0, 0.0, 0.0, 1.0, 2.0]
    # Jitted whole: eager, the channels and their gradient compile dozens of one-op programs.
    d = np.asarray(jax.jit(derived_channels)(x))
    assert d.shape == (1, 5, len(DERIVED))
    np.testing.assert_allclose(d[0, :, 0], [0.0, 1.0, 2.0, 0.0, 0.0])
    np.testing.assert_allclose(d[0, :, 1], [0.0, 0.0, 0.0, np.pi / 2, 0.0], atol=1e-6)
    # Standing still (the agents' start history): turn 0 and a finite gradient, not NaN.
    still = jnp.zeros((1, 4, len(FEATURES))).at[..., i["dt"]].set(1.0)
    g = jax.jit(jax.grad(lambda z: derived_channels(z).sum()))(still)
    assert np.all(np.isfinite(np.asarray(g)))


def test_old_and_foreign_model_files(tmp_path: Path) -> None:
    from eahrl.battery import load_shipped
    from eahrl.battery.model import shipped_path

    # The shipped files are format version 1 (before derived inputs): they load unchanged.
    doc = serialization.msgpack_restore(shipped_path("power-m100").read_bytes())
    assert doc["format_version"] == 1
    p = load_shipped("power-m100")
    assert not p.config.derived_inputs and p.config.n_inputs == len(FEATURES)
    assert selection(p.config) is None
    # A newer version than this code reads: one clear line.
    doc["format_version"] = 99
    (tmp_path / "new.msgpack").write_bytes(serialization.msgpack_serialize(doc))
    with pytest.raises(ValueError, match="format version 99, this code reads versions 1, 2"):
        load(tmp_path / "new.msgpack")
    # Round trip of a version 2 file keeps the new fields.
    save(p, tmp_path / "again.msgpack")
    assert load(tmp_path / "again.msgpack").config == p.config


def test_agent_functions_work_with_derived_inputs() -> None:
    """The agents' calls (jit, vmap, grad in the action) on a model with derived channels."""
    from eahrl.battery import agent as ag
    from eahrl.battery import prepare
    from eahrl.battery.model import Config, Norm, Predictor, init_params
    from eahrl.sim import reset
    from eahrl.sim.scenarios import load_scenario

    w = prepare([step_flight("a", 60, 0)])
    cfg = Config(
        hidden=8,
        dense=8,
        derived_inputs=True,
        relative_history=True,
        dropped=("x", "y"),
        inputs="relative+state",
    )
    norm = Norm.fit(w.x, w.y, True, relative=True, drop=("x", "y"), derived=True)
    pred = Predictor(params=init_params(cfg, jax.random.key(0)), norm=norm, config=cfg)
    params = load_scenario("train").to_params()
    # Each call jitted whole: eager, they compile a program per operation.
    _, state = jax.jit(lambda key: reset(key, params))(jax.random.key(0))
    hist = jax.jit(lambda origin: ag.start_history(pred, origin, 150.0, 0.1))(state.position)

    def cost(a):
        return ag.step_energy_wh(pred, hist, state.replace(speed=jnp.float32(8.0)), a, params)

    e, g = jax.jit(jax.vmap(jax.value_and_grad(cost)))(jnp.array([[0.3, -0.2], [0.0, 0.0]]))
    assert np.all(np.isfinite(np.asarray(e))) and np.all(np.isfinite(np.asarray(g)))
    need = jax.jit(
        lambda hist: ag.battery_needed_wh(
            pred,
            hist,
            jnp.zeros(2),
            jnp.array([[100.0, 0.0]]),
            jnp.zeros(2),
            0.1,
            jnp.array([0.05]),
            10.0,
            0.0,
        )
    )(hist)
    assert need.shape == (1,) and float(need[0]) > 0


@pytest.mark.slow  # a learning check: fits predictors on the real flights (75-105 s)
def test_grid_runs_on_the_inputs_cv_chose(tmp_path: Path) -> None:
    """`--grid` (the default): inputs chosen first at the paper's setting, then the other five
    Table 4 settings on those inputs; every row is in the report, the choice in the model."""
    from typer.testing import CliRunner

    from eahrl.battery.train import GRID
    from eahrl.cli.battery import app
    from eahrl.telemetry import write_csv

    write_csv([step_flight(f"f{i}", 50, i) for i in range(4)], tmp_path / "fit" / "a.csv")
    out = tmp_path / "m.msgpack"
    res = CliRunner().invoke(
        app,
        [
            "fit",
            "--data",
            str(tmp_path / "fit"),
            "--format",
            "sim",
            "--hidden",
            "4",
            "--epochs",
            "2",
            "--folds",
            "2",
            "--grid",
            "--out",
            str(out),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("\n{") + 1 :])
    assert len(doc["grid"]) == len(GRID) and len(doc["selection"]) == 3 + len(GRID) - 1
    chosen_inputs = {r["inputs"] for r in doc["grid"]}
    assert len(chosen_inputs) == 1 and doc["chosen"]["inputs"] in chosen_inputs
    best = min(doc["grid"], key=lambda r: r["mean_mse"])
    assert (doc["chosen"]["dropout"], doc["chosen"]["learning_rate"]) == (
        best["dropout"],
        best["learning_rate"],
    )
    assert selection(load(out).config)["chosen"]["learning_rate"] == best["learning_rate"]
