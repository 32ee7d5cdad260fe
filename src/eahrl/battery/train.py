"""Training, grouped cross-validation, the Table 4 grid, and evaluation against baselines.

Speed on a CPU (why it is built this way): the folds of one setting train as one program —
parameters, optimiser states, keys, learning rates and dropout rates are stacked and the whole
epoch (shuffle, every mini-batch step, validation) is one ``jit(vmap(epoch))`` call with
``lax.scan`` over the batches. Every setting has the same shapes, so the grid compiles once.
Training windows may be thinned with a stride (consecutive 1 s windows share 19 of 20 rows, so
a stride of 2 drops little information and halves the cost); validation curves use the same
stride, and every reported metric is computed afterwards on all held-out windows (stride 1).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from eahrl.battery.features import SIGNAL, Windows, grouped_folds
from eahrl.battery.model import BiLSTM, Config, Norm, Predictor, apply, init_params_many

#: The paper's Table 4 grid, completed to the full 2 x 3 product the issue asks for.
GRID = tuple((d, lr) for d in (0.2, 0.5) for lr in (0.01, 0.001, 0.0001))
#: The paper's Table 4 as published (dropout, lr, batch, mean MSE, mean RMSE); 0.2/0.01 absent.
PAPER_TABLE4 = (
    (0.2, 0.001, 128, 5.523, 45.324),
    (0.2, 0.0001, 128, 5.796, 47.256),
    (0.5, 0.001, 128, 5.404, 43.195),
    (0.5, 0.0001, 128, 5.631, 44.237),
    (0.5, 0.01, 128, 6.884, 59.462),
)
HORIZON = 20

Progress = Callable[[int], None]  # called with the number of epochs just finished


def _pad(idx: list[np.ndarray], multiple: int) -> tuple[np.ndarray, np.ndarray]:
    m = max(1, max(len(i) for i in idx))
    m = int(np.ceil(m / multiple) * multiple)
    out = np.zeros((len(idx), m), np.int32)
    w = np.zeros((len(idx), m), np.float32)
    for k, i in enumerate(idx):
        out[k, : len(i)] = i
        w[k, : len(i)] = 1.0
    return out, w


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _make_epoch(module, batch_size: int, n_batches: int):
    adam = optax.scale_by_adam()

    def epoch(params, opt, key, lr, rate, norm, tidx, tw, vidx, vw, x_all, y_all):
        k_perm, k_drop = jax.random.split(key)
        # Shuffle the real windows; padding (weight 0) goes last.
        order = jnp.argsort(jax.random.uniform(k_perm, tw.shape) + 2.0 * (tw == 0))
        tb = tidx[order].reshape(n_batches, batch_size)
        wb = tw[order].reshape(n_batches, batch_size)
        keys = jax.random.split(k_drop, n_batches)

        def step(carry, inp):
            p, o = carry
            idx, w, k = inp
            xb, yb = x_all[idx], y_all[idx]
            target = norm.target(xb, yb)

            def loss_fn(q):
                d = module.apply(q, norm.inputs(xb), rate, k)
                return jnp.sum(w * (d - target) ** 2) / jnp.maximum(jnp.sum(w), 1.0)

            loss, g = jax.value_and_grad(loss_fn)(p)
            u, o = adam.update(g, o)
            live = (jnp.sum(w) > 0).astype(jnp.float32)
            p = jax.tree.map(lambda a, b: a - lr * live * b, p, u)
            return (p, o), (loss * jnp.sum(w), jnp.sum(w))

        (params, opt), (lsum, wsum) = jax.lax.scan(step, (params, opt), (tb, wb, keys))
        train_loss = jnp.sum(lsum) / jnp.maximum(jnp.sum(wsum), 1.0)
        pred = apply(module, params, norm, x_all[vidx])
        err = pred - y_all[vidx]
        val_mse = jnp.sum(vw * err**2) / jnp.maximum(jnp.sum(vw), 1.0)
        return params, opt, train_loss, val_mse

    return jax.jit(jax.vmap(epoch, in_axes=(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None))), adam


@dataclass
class TrainedFits:
    """K models trained together (stacked leading axis), with their curves."""

    params: dict
    norms: Norm
    train_loss: np.ndarray  # (K, epochs), normalised units
    val_mse: np.ndarray  # (K, epochs), signal units^2, on strided validation windows
    seconds: float

    def predictor(self, k: int, config: Config) -> Predictor:
        pick = jax.tree.map(lambda a: a[k], self.params)
        norm = jax.tree.map(lambda a: a[k], self.norms)
        return Predictor(params=pick, norm=norm, config=config)


def train_many(
    w: Windows,
    train_masks: np.ndarray,
    val_masks: np.ndarray,
    learning_rates,
    dropouts,
    epochs: int = 50,
    batch_size: int = 128,
    stride: int = 1,
    seed: int = 0,
    progress: Progress | None = None,
    hidden: int = 128,
    dense: int = 128,
    residual: bool = True,
    relative: bool = False,
    drop: tuple[str, ...] = (),
    _cache: dict = {},  # noqa: B006 - compiled epochs, keyed by shapes
) -> TrainedFits:
    """Train one model per row of ``train_masks`` (bool, (K, N)) at once."""
    t0 = time.perf_counter()
    k = train_masks.shape[0]
    thin = (w.start % stride) == 0 if stride > 1 else np.ones(len(w), bool)
    tidx, tw = _pad([np.nonzero(m & thin)[0] for m in train_masks], batch_size)
    vidx, vw = _pad([np.nonzero(m & thin)[0] for m in val_masks], 1)
    res = np.broadcast_to(residual, (k,))
    norms = _stack(
        [
            Norm.fit(w.x[m], w.y[m], bool(r), relative, drop)
            for m, r in zip(train_masks, res, strict=True)
        ]
    )
    cfg = Config(hidden=hidden, dense=dense)
    module = cfg.module()
    keys = jax.random.split(jax.random.key(seed), 2 * k)
    params = init_params_many(cfg, keys[:k])
    n_batches = tidx.shape[1] // batch_size
    cache_key = (k, tidx.shape, vidx.shape, w.x.shape, batch_size, hidden, dense)
    if cache_key not in _cache:
        _cache.clear()
        _cache[cache_key] = _make_epoch(module, batch_size, n_batches)
    epoch_fn, adam = _cache[cache_key]
    opt = jax.jit(jax.vmap(adam.init))(params)
    x_all, y_all = jnp.asarray(w.x), jnp.asarray(w.y)
    lrs = jnp.asarray(np.broadcast_to(learning_rates, (k,)), jnp.float32)
    rates = jnp.asarray(np.broadcast_to(dropouts, (k,)), jnp.float32)
    args = [jnp.asarray(a) for a in (tidx, tw, vidx, vw)]
    # Every epoch's keys at once (one dispatch instead of an eager vmap per epoch).
    all_keys = jax.vmap(lambda e: jax.vmap(lambda kk: jax.random.fold_in(kk, e))(keys[k:]))(
        jnp.arange(epochs)
    )
    epoch_keys = list(all_keys)
    devices = jax.devices()
    if len(devices) > 1 and k % len(devices) == 0:
        # Several CPU devices (jax_num_cpu_devices): split the stacked fits between them, so
        # each core runs its own share; the windows are replicated.
        mesh = Mesh(np.array(devices), ("fits",))
        split, whole = NamedSharding(mesh, P("fits")), NamedSharding(mesh, P())
        params, opt, norms, lrs, rates, epoch_keys, args = jax.device_put(
            (params, opt, norms, lrs, rates, epoch_keys, args), split
        )
        x_all, y_all = jax.device_put((x_all, y_all), whole)
    tl, vl = [], []
    for e in range(epochs):
        params, opt, loss, vmse = epoch_fn(
            params, opt, epoch_keys[e], lrs, rates, norms, *args, x_all, y_all
        )
        tl.append(np.asarray(loss))
        vl.append(np.asarray(vmse))
        if progress is not None:
            progress(1)
    return TrainedFits(params, norms, np.stack(tl, 1), np.stack(vl, 1), time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# Metrics and baselines
# ---------------------------------------------------------------------------------------------


def baseline_next(x: np.ndarray) -> dict[str, np.ndarray]:
    """Next-step baselines from windows (N, W, F): persistence and least-squares linear trend."""
    hist = x[:, :, SIGNAL].astype(np.float64)
    n = hist.shape[1]
    s = np.arange(n) - (n - 1) / 2
    slope = (hist * s).sum(1) / (s**2).sum()
    return {
        "persistence": hist[:, -1],
        "linear_trend": hist.mean(1) + slope * (n - (n - 1) / 2),
    }


def _errors(pred: np.ndarray, y: np.ndarray) -> dict[str, float]:
    e = np.asarray(pred, np.float64) - y
    return {
        "next_step_rmse": float(np.sqrt(np.mean(e**2))),
        "next_step_mae": float(np.mean(np.abs(e))),
    }


def _horizon_starts(w: Windows, groups, horizon: int) -> list[tuple[int, int]]:
    out = []
    for g in groups:
        n = len(w.targets[g])
        out += [(g, s) for s in range(w.x.shape[1] - 1, n - horizon + 1, horizon)]
    return out


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _rollout(win: int, hidden: int, dense: int, params, norm: Norm, seqs):
    # Static on the sizes only (not the Config), so the grid's settings share one program.
    horizon = seqs.shape[1] - win + 1
    module = BiLSTM(hidden, dense)

    def body(buf, h):
        window = jax.lax.dynamic_slice_in_dim(buf, h, win, axis=1)
        p = apply(module, params, norm, window)
        nxt = jnp.minimum(h + win, buf.shape[1] - 1)
        keep = buf[:, nxt, SIGNAL]
        buf = buf.at[:, nxt, SIGNAL].set(jnp.where(h + win < buf.shape[1], p, keep))
        return buf, p

    _, preds = jax.lax.scan(body, seqs, jnp.arange(horizon))
    return preds.T


def rollout(predictor: Predictor, seqs: np.ndarray) -> np.ndarray:
    """Predict ``H`` steps ahead: seqs (S, W+H-1, F) of true rows; each prediction replaces the
    battery channel of the next row (motion stays the logged one). Returns (S, H)."""
    n = seqs.shape[0]
    size = max(8, 1 << max(n - 1, 0).bit_length())  # few distinct shapes, few compilations
    seqs = np.concatenate([seqs, np.repeat(seqs[:1], size - n, 0)]).astype(np.float32)
    cfg = predictor.config
    out = _rollout(cfg.window, cfg.hidden, cfg.dense, predictor.params, predictor.norm, seqs)
    return np.asarray(out)[:n]


def horizon_metrics(w: Windows, groups, predictor_for_group, horizon: int = HORIZON) -> dict:
    """Relative error of the energy (sum of the signal x dt) over the next ``horizon`` steps,
    for the model and both baselines, over non-overlapping horizons of the given flights."""
    starts = _horizon_starts(w, groups, horizon)
    if not starts:
        return {}
    win = w.x.shape[1]
    by_model: dict[int, list[int]] = {}
    for i, (g, _) in enumerate(starts):
        by_model.setdefault(predictor_for_group(g)[0], []).append(i)
    truth = np.stack([w.targets[g][s : s + horizon] for g, s in starts]).astype(np.float64)
    seqs = np.stack([w.rows[g][s - win + 1 : s + horizon] for g, s in starts])
    model_pred = np.zeros_like(truth)
    for _, idx in by_model.items():
        pred = predictor_for_group(starts[idx[0]][0])[1]
        model_pred[idx] = rollout(pred, seqs[idx])
    hist = seqs[:, :win, SIGNAL].astype(np.float64)
    s = np.arange(win) - (win - 1) / 2
    slope = (hist * s).sum(1) / (s**2).sum()
    ahead = np.arange(horizon) + win - (win - 1) / 2
    preds = {
        "model": model_pred,
        "persistence": np.repeat(hist[:, -1:], horizon, 1),
        "linear_trend": hist.mean(1, keepdims=True) + slope[:, None] * ahead[None, :],
    }
    e_true = truth.sum(1)
    return {
        k: float(np.mean(np.abs(v.sum(1) - e_true) / np.maximum(np.abs(e_true), 1e-9)))
        for k, v in preds.items()
    }


def metrics(w: Windows, mask: np.ndarray, pred: np.ndarray, horizon: dict) -> dict:
    """The evaluation document: model and baselines side by side."""
    y = w.y[mask]
    base = baseline_next(w.x[mask])
    out = {
        "unit": w.unit,
        "signal": w.signal_kind,
        "dt_s": w.dt,
        "n_windows": int(mask.sum()),
        "n_flights": int(len(np.unique(w.group[mask]))),
        "horizon_steps": HORIZON,
        **_errors(pred, y),
        "horizon_energy_rel_error": horizon.get("model"),
        "baselines": {
            name: {**_errors(p, y), "horizon_energy_rel_error": horizon.get(name)}
            for name, p in base.items()
        },
    }
    out["beats_baselines"] = all(
        out["next_step_rmse"] < b["next_step_rmse"] for b in out["baselines"].values()
    )
    return out


def evaluate(predictor: Predictor, w: Windows) -> dict:
    """Metrics of one predictor on every window of ``w``."""
    pred = np.concatenate(
        [np.asarray(predictor(w.x[i : i + 4096])) for i in range(0, len(w), 4096)]
    )
    hz = horizon_metrics(w, range(len(w.flight_ids)), lambda g: (0, predictor))
    return metrics(w, np.ones(len(w), bool), pred, hz) | {"predictions": pred}


# ---------------------------------------------------------------------------------------------
# Cross-validation, grid, final fit
# ---------------------------------------------------------------------------------------------


def fold_masks(w: Windows, n_folds: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    folds = grouped_folds(w.group, n_folds, seed)
    val = np.stack([np.isin(w.group, f) for f in folds])
    return ~val, val


def cross_validate_many(
    w: Windows,
    settings: list[tuple[float, float]],
    n_folds: int = 5,
    epochs: int = 50,
    batch_size: int = 128,
    stride: int = 1,
    seed: int = 0,
    progress: Progress | None = None,
    horizon: bool = True,
    residual: bool = True,
    hidden: int = 128,
    relative: bool = False,
    drop: tuple[str, ...] = (),
) -> list[dict]:
    """Grouped k-fold CV of several (dropout, learning rate) settings, all folds of all of them
    trained as one stacked program. Per setting: per-fold and mean MSE/RMSE, mean validation
    curve, and pooled out-of-fold metrics beside the baselines."""
    train, val = fold_masks(w, n_folds, seed)
    n = len(settings)
    fits = train_many(
        w,
        np.concatenate([train] * n),
        np.concatenate([val] * n),
        np.repeat([lr for _, lr in settings], n_folds),
        np.repeat([d for d, _ in settings], n_folds),
        epochs,
        batch_size,
        stride,
        seed,
        progress,
        hidden=hidden,
        dense=hidden,
        residual=residual,
        relative=relative,
        drop=drop,
    )
    group_fold = {int(g): k for k in range(n_folds) for g in np.unique(w.group[val[k]])}
    rows = []
    for s, (dropout, learning_rate) in enumerate(settings):
        cfg = _config(w, dropout, learning_rate, batch_size, epochs, residual, hidden)
        cfg = replace(cfg, relative_history=relative, dropped=tuple(drop))
        preds = [fits.predictor(s * n_folds + k, cfg) for k in range(n_folds)]
        oof = np.full(len(w), np.nan)
        fold_mse = []
        for k in range(n_folds):
            idx = np.nonzero(val[k])[0]
            oof[idx] = np.asarray(preds[k](w.x[idx]))
            fold_mse.append(float(np.mean((oof[idx] - w.y[idx]) ** 2)))
        hz = (
            horizon_metrics(
                w, range(len(w.flight_ids)), lambda g, p=preds: (group_fold[g], p[group_fold[g]])
            )
            if horizon
            else {}
        )
        sl = slice(s * n_folds, (s + 1) * n_folds)
        rows.append(
            {
                "dropout": float(dropout),
                "learning_rate": float(learning_rate),
                "batch_size": batch_size,
                "mean_mse": float(np.mean(fold_mse)),
                "mean_rmse": float(np.mean(np.sqrt(fold_mse))),
                "fold_mse": fold_mse,
                "fold_rmse": np.sqrt(fold_mse).tolist(),
                "val_curve": fits.val_mse[sl].mean(0).tolist(),
                "train_curve": fits.train_loss[sl].mean(0).tolist(),
                "seconds": fits.seconds / n,
                "cv": metrics(w, np.ones(len(w), bool), oof, hz),
                "oof": oof,  # out-of-fold predictions (numpy; dropped from JSON reports)
            }
        )
    return rows


def cross_validate(w: Windows, dropout: float, learning_rate: float, *args, **kw) -> dict:
    """Grouped k-fold CV of one setting (arguments as :func:`cross_validate_many`)."""
    return cross_validate_many(w, [(dropout, learning_rate)], *args, **kw)[0]


def grid_search(
    w: Windows,
    grid=GRID,
    n_folds: int = 5,
    epochs: int = 50,
    batch_size: int = 128,
    stride: int = 1,
    seed: int = 0,
    progress: Progress | None = None,
    residual: bool = True,
    hidden: int = 128,
    per_run: int | None = None,
    relative: bool = False,
    drop: tuple[str, ...] = (),
) -> dict:
    """The Table 4 grid: CV of every (dropout, learning rate); best = lowest mean MSE.

    Settings train ``per_run`` at a time (default: one per device, so each CPU device gets
    whole settings; see :func:`train_many` for the sharding).
    """
    t0 = time.perf_counter()
    per_run = per_run or len(jax.devices())
    grid = list(grid)
    rows = []
    for i in range(0, len(grid), per_run):
        rows += cross_validate_many(
            w,
            grid[i : i + per_run],
            n_folds,
            epochs,
            batch_size,
            stride,
            seed,
            progress,
            True,
            residual,
            hidden,
            relative,
            drop,
        )
    best = min(range(len(rows)), key=lambda i: rows[i]["mean_mse"])
    return {"rows": rows, "best": best, "seconds": time.perf_counter() - t0}


def fit_final(
    w: Windows,
    dropout: float,
    learning_rate: float,
    epochs: int = 50,
    batch_size: int = 128,
    seed: int = 0,
    progress: Progress | None = None,
    trained_on: str = "",
    command: str = "",
    residual: bool = True,
    hidden: int = 128,
    relative: bool = False,
    drop: tuple[str, ...] = (),
) -> Predictor:
    """Train the model that is written to disk, on every window (stride 1)."""
    train = np.ones((1, len(w)), bool)
    val = np.zeros((1, len(w)), bool)
    fits = train_many(
        w,
        train,
        val,
        learning_rate,
        dropout,
        epochs,
        batch_size,
        1,
        seed,
        progress,
        hidden=hidden,
        dense=hidden,
        residual=residual,
        relative=relative,
        drop=drop,
    )
    cfg = _config(w, dropout, learning_rate, batch_size, epochs, residual, hidden)
    cfg = replace(cfg, relative_history=relative, dropped=tuple(drop))
    return fits.predictor(0, replace(cfg, trained_on=trained_on, command=command))


def _config(w: Windows, dropout, learning_rate, batch_size, epochs, residual, hidden) -> Config:
    return Config(
        window=int(w.x.shape[1]),
        dt=w.dt,
        signal_kind=w.signal_kind,
        unit=w.unit,
        hidden=hidden,
        dense=hidden,
        dropout=float(dropout),
        learning_rate=float(learning_rate),
        batch_size=batch_size,
        epochs=epochs,
        residual=bool(residual),
    )
