"""Battery predictor: windows, folds, shapes, training, save/load, agent-facing functions, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eahrl.battery import FEATURES, load, prepare, save
from eahrl.battery import agent as ag
from eahrl.battery import train as tr
from eahrl.battery.features import grouped_folds
from eahrl.battery.model import Config, Predictor, init_params
from eahrl.battery.model import Norm as _Norm
from eahrl.telemetry import PHASES, Flight

TINY = 8  # hidden units in tests: the paper's 128 would make the suite slow on 2 cores


def power_flight(fid: str, n: int, seed: int, signal_kind: str = "power") -> Flight:
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    speed = np.clip(6 + 4 * np.sin(t / 15 + seed) + rng.normal(0, 0.2, n), 0, 20)
    heading = 0.02 * t
    vel = np.stack([speed * np.cos(heading), speed * np.sin(heading), np.zeros(n)], 1)
    pos = np.cumsum(vel, 0)
    payload = np.where(t < n / 2, 0.1, 0.05)
    if signal_kind == "power":
        signal = 120 + 0.8 * speed**2 + 200 * payload + rng.normal(0, 2, n)
    else:
        signal = 4.1 - 0.002 * t - 0.01 * speed + rng.normal(0, 0.002, n)
    return Flight(
        fid, t, pos, vel, payload, signal, signal_kind, phase=np.full(n, PHASES.index("cruise"))
    )


def test_windows_align_rows_and_targets() -> None:
    f = power_flight("a", 60, 0)
    w = prepare([f], dt=1.0, window=20)
    assert w.x.shape == (60 - 1 - 19, 20, len(FEATURES))
    # Row k holds the previous reading and the motion of step k; its target is reading k.
    np.testing.assert_allclose(w.x[0, -1, 0], f.signal[19], rtol=1e-6)
    np.testing.assert_allclose(w.y[0], f.signal[20], rtol=1e-6)
    np.testing.assert_allclose(w.x[0, -1, 1], f.speed[20], rtol=1e-5)
    np.testing.assert_allclose(w.x[1, :-1], w.x[0, 1:])


def test_grouped_folds_are_disjoint_and_cover() -> None:
    groups = np.repeat(np.arange(11), np.arange(1, 12) * 10)
    folds = grouped_folds(groups, 5, seed=3)
    flat = np.concatenate(folds)
    assert sorted(flat.tolist()) == list(range(11))
    sizes = [np.isin(groups, f).sum() for f in folds]
    assert max(sizes) - min(sizes) <= 40
    with pytest.raises(ValueError, match="cannot make 5 grouped folds"):
        grouped_folds(np.arange(3), 5)


def test_baselines_on_exact_signals() -> None:
    x = np.zeros((2, 20, len(FEATURES)), np.float32)
    x[0, :, 0] = np.arange(20) * 2.0 + 1
    x[1, :, 0] = 7.0
    b = tr.baseline_next(x)
    np.testing.assert_allclose(b["linear_trend"], [41.0, 7.0], rtol=1e-6)
    np.testing.assert_allclose(b["persistence"], [39.0, 7.0])


def _tiny_predictor(seed: int = 0) -> Predictor:
    cfg = Config(hidden=TINY, dense=TINY)
    params = init_params(cfg, jax.random.key(seed))
    x = (
        np.random.default_rng(seed).normal(size=(64, 20, len(FEATURES))).astype(np.float32) * 10
        + 100
    )
    y = x[:, -1, 0] + 1.0
    return Predictor(params=params, norm=_Norm.fit(x, y, True), config=cfg)


def test_predictor_shapes_and_jit() -> None:
    p = _tiny_predictor()
    x = jnp.ones((3, 5, 20, len(FEATURES)))
    assert p(x).shape == (3, 5)
    grad = jax.jit(jax.grad(lambda xx: p(xx).sum()))(x)
    assert grad.shape == x.shape and np.all(np.isfinite(np.asarray(grad)))


def test_save_load_round_trip(tmp_path: Path) -> None:
    pred = _tiny_predictor(4)
    w = prepare([power_flight("a", 60, 0)])
    path = tmp_path / "m.msgpack"
    save(pred, path)
    back = load(path)
    assert back.config == pred.config
    np.testing.assert_array_equal(np.asarray(back(w.x[:17])), np.asarray(pred(w.x[:17])))
    (tmp_path / "bad.msgpack").write_bytes(b"\x00\x01garbage")
    with pytest.raises(ValueError, match="not a battery model file"):
        load(tmp_path / "bad.msgpack")


def test_relative_history_and_dropped_features_inputs(tmp_path: Path) -> None:
    w = prepare([power_flight("a", 60, 0)])
    x = w.x[:5]
    norm = _Norm.fit(w.x, w.y, True, relative=True, drop=("x", "y"))
    got = np.asarray(norm.inputs(jnp.asarray(x)))
    # Earlier rows: battery as the difference from the last reading, in rel_scale units.
    want = (x[:, :-1, 0] - x[:, -1:, 0]) / float(norm.rel_scale)
    np.testing.assert_allclose(got[:, :-1, 0], want, rtol=1e-5, atol=1e-6)
    # The last row keeps the standardised level, so the network still sees it.
    lvl = (x[:, -1, 0] - float(norm.mean[0])) / float(norm.std[0])
    np.testing.assert_allclose(got[:, -1, 0], lvl, rtol=1e-5, atol=1e-6)
    drop = [FEATURES.index("x"), FEATURES.index("y")]
    assert np.all(got[..., drop] == 0) and np.all(got[..., FEATURES.index("speed")] != 0)
    # The default (what older model files were trained with) is plain standardisation.
    plain = _Norm.fit(w.x, w.y, True)
    np.testing.assert_allclose(
        np.asarray(plain.inputs(jnp.asarray(x))),
        (x - np.asarray(plain.mean)) / np.asarray(plain.std),
        rtol=1e-5,
        atol=1e-6,
    )
    cfg = Config(hidden=TINY, dense=TINY, relative_history=True, dropped=("x", "y"))
    pred = Predictor(params=init_params(cfg, jax.random.key(0)), norm=norm, config=cfg)
    save(pred, tmp_path / "rel.msgpack")
    back = load(tmp_path / "rel.msgpack")
    assert back.config == cfg and float(back.norm.relative) == 1.0
    np.testing.assert_array_equal(np.asarray(back(x)), np.asarray(pred(x)))


def test_shipped_models_load_and_predict() -> None:
    from eahrl.battery import load_shipped

    w = prepare([power_flight("a", 60, 0)])
    for name in ("power-sim", "power-m100"):
        p = load_shipped(name)
        assert p.config.features == FEATURES and float(p.norm.relative) == 0.0
        pred = np.asarray(p(w.x[:8]))
        assert pred.shape == (8,) and np.all(np.isfinite(pred))


@pytest.mark.learning  # a fit that must learn
def test_training_learns_a_clear_signal() -> None:
    flights = [power_flight(str(i), 90, i) for i in range(4)]
    w = prepare(flights)
    train = np.ones((1, len(w)), bool)
    fits = tr.train_many(
        w, train, ~train, 2e-2, 0.0, epochs=10, batch_size=32, hidden=TINY, residual=False
    )
    assert fits.train_loss[0, -1] < 0.5 * fits.train_loss[0, 0]


def _sim():
    from eahrl.sim import reset
    from eahrl.sim.scenarios import load_scenario

    params = load_scenario("train").to_params()
    _, state = jax.jit(reset)(jax.random.key(0), params)  # one program, not an op at a time
    return params, state


def test_step_energy_is_differentiable_in_the_action() -> None:
    params, state = _sim()
    p = _tiny_predictor(1)
    hist = jax.jit(lambda p, xy: ag.push(ag.start_history(p, xy, 150.0, 0.1), 160.0, 5.0, 5.0,
                                         1.0, xy + 5.0, 0.1))(p, state.position)

    def cost(a):
        return ag.step_energy_wh(p, hist, state.replace(speed=jnp.float32(8.0)), a, params)

    actions = jnp.array([[0.3, -0.2], [-0.3, 0.2], [0.0, 0.0]])
    e, g = jax.jit(jax.vmap(jax.value_and_grad(cost)))(actions)
    assert e.shape == (3,) and np.all(np.isfinite(np.asarray(e)))
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g[0, 0])) > 0


def test_battery_needed_for_all_targets() -> None:
    p = _tiny_predictor(2)
    hist = ag.start_history(p, jnp.zeros(2), 150.0, 0.2)
    targets = jnp.array([[100.0, 0.0], [200.0, 50.0], [0.0, 0.0]])
    fn = jax.jit(ag.battery_needed_wh, static_argnames=("n_iter",))
    need = fn(
        p, hist, jnp.zeros(2), targets, jnp.zeros(2), 0.2, jnp.array([0.15, 0.1, 0.2]), 10.0, 0.0
    )
    assert need.shape == (3,)
    assert float(need[1]) > float(need[0]) > 0 and float(need[2]) == pytest.approx(0.0, abs=1e-6)
    more = fn(
        p, hist, jnp.zeros(2), targets, jnp.zeros(2), 0.2, jnp.array([0.15, 0.1, 0.2]), 10.0, 0.5
    )
    np.testing.assert_allclose(more, need * 1.5, rtol=1e-5)


def test_agent_functions_refuse_voltage_predictors() -> None:
    p = _tiny_predictor()
    p = p.replace(config=Config(hidden=TINY, dense=TINY, signal_kind="voltage", unit="V"))
    hist = ag.start_history(p, jnp.zeros(2), 4.0, 0.0)
    with pytest.raises(ValueError, match="need a power predictor"):
        ag.battery_needed_wh(p, hist, jnp.zeros(2), jnp.ones((1, 2)), jnp.zeros(2), 0.0, 0.0)


@pytest.mark.learning  # the whole fit: the inputs chosen by cross-validation, then trained
def test_cli_fit_and_evaluate(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from eahrl.cli.battery import app
    from eahrl.telemetry import write_csv

    write_csv([power_flight(str(i), 45 + 5 * i, i) for i in range(5)], tmp_path / "logs" / "a.csv")
    runner = CliRunner()
    out = tmp_path / "model.msgpack"
    args = ["fit", "--data", str(tmp_path / "logs"), "--format", "sim", "--out", str(out)]
    res = runner.invoke(
        app, [*args, "--no-grid", "--epochs", "1", "--folds", "2", "--hidden", str(TINY), "--json"]
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("{") :])
    assert {k: doc["chosen"][k] for k in ("dropout", "learning_rate")} == {
        "dropout": 0.5,
        "learning_rate": 0.001,
    }
    assert doc["chosen"]["inputs"] in {"paper", "relative", "relative+state"}
    assert "next_step_rmse" in doc["cv"] and out.exists() and out.with_suffix(".json").exists()
    cv = doc["cv"]
    assert cv["unit"] == "W" and cv["horizon_steps"] == 20 and len(doc["grid"][0]["fold_rmse"]) == 2
    assert set(cv["baselines"]) == {"persistence", "linear_trend"}
    assert cv["horizon_energy_rel_error"] is not None
    assert load(out).config.hidden == TINY
    res = runner.invoke(
        app,
        [
            "evaluate",
            "--data",
            str(tmp_path / "logs"),
            "--format",
            "sim",
            "--model",
            str(out),
            "--json",
            "--plot",
            str(tmp_path / "fig4.png"),
        ],
    )
    assert res.exit_code == 0, res.output
    ev = json.loads(res.output)
    assert ev["unit"] == "W" and ev["horizon_steps"] == 20
    assert {"persistence", "linear_trend"} == set(ev["baselines"])
    assert (tmp_path / "fig4.png").exists()
    res = runner.invoke(
        app, ["evaluate", "--data", str(tmp_path / "nope"), "--format", "crazyflie"]
    )
    assert res.exit_code == 2 and "not a directory" in res.output
    _library_fit_writes_what_the_command_wrote(tmp_path / "logs", out)


def _library_fit_writes_what_the_command_wrote(logs: Path, model: Path) -> None:
    """`eahrl.battery.fit` without the command line, on the options the command ran with: the
    same model file, bit for bit, and the same report but for its times."""
    from eahrl.battery.fit import FitOptions, fit_predictor, write_fit
    from eahrl.cli.energy import command_line
    from eahrl.telemetry import load as load_flights

    w = prepare(load_flights(logs, "sim"), dt=1.0)
    fit = fit_predictor(w, FitOptions(epochs=1, folds=2, hidden=TINY), data=logs, fmt="sim",
                        command=command_line())
    assert fit.predictor is not None and fit.best["inputs"] in fit.report["inputs_tried"]
    lib = model.parent / "lib"
    lib.mkdir()
    write_fit(fit, lib / "model.json", model=lib / "model.msgpack",
              plot=lib / "model_curves.png", cv_plot=lib / "model_cv_fig4.png")
    assert (lib / "model.msgpack").read_bytes() == model.read_bytes()
    cli_doc, lib_doc = (json.loads(p.read_text()) for p in (model.with_suffix(".json"),
                                                             lib / "model.json"))
    assert lib_doc.pop("model") == str(lib / "model.msgpack")
    assert cli_doc.pop("model") == str(model)
    assert _without_times(lib_doc) == _without_times(cli_doc)
    assert (lib / "model_curves.png").exists() and (lib / "model_cv_fig4.png").exists()


TIMES = {"seconds", "cv_seconds", "grid_seconds", "timing"}


def _without_times(doc):
    if isinstance(doc, dict):
        return {k: _without_times(v) for k, v in doc.items() if k not in TIMES}
    if isinstance(doc, list):
        return [_without_times(v) for v in doc]
    return doc


