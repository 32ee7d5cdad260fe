"""Training, grouped cross-validation, the Table 4 grid, and evaluation against baselines.

Speed on a CPU (why it is built this way): the folds of one setting train as one program —
parameters, optimiser states, keys, learning rates and dropout rates are stacked and the whole
epoch (shuffle, every mini-batch step, validation) is one ``jit(vmap(epoch))`` call with
``lax.scan`` over the batches. Every setting has the same shapes, so the grid compiles once.
Training windows may be thinned with a stride (consecutive 1 s windows share 19 of 20 rows, so
a stride of 2 drops little information and halves the cost); the stride's offset rotates from
epoch to epoch, so every window is still trained on; validation curves use offset 0, and every
reported metric is computed afterwards on all held-out windows (stride 1). ``stride="auto"``
(the CLI's default) keeps about :data:`AUTO_STRIDE_WINDOWS` windows a fold and epoch.

Early stopping: the models of one candidate (its folds) form a group; each group keeps the
parameters of the epoch where its mean validation MSE over the folds was lowest, and training
ends once no contender (within :data:`CONTENDER_MARGIN` of the best) has improved by
:data:`MIN_IMPROVEMENT` for :data:`PATIENCE` epochs; candidates far behind the best
(:data:`RACE_MARGIN`) are retired from the stack after :data:`RACE_AFTER` epochs. The chosen epoch
count is a hyperparameter chosen by CV like the others; the final model trains for exactly that
many.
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

from eahrl.battery.features import INPUT_CONFIGS, SIGNAL, Windows, grouped_folds
from eahrl.battery.model import BiLSTM, Config, Norm, Predictor, apply, init_params_many

#: The paper's Table 4 grid, completed to the full 2 x 3 product.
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

#: Called after every epoch with an :class:`EpochInfo` (see :mod:`eahrl.battery.progress`).
Progress = Callable[["EpochInfo"], None]
#: Early stopping: training ends when no model group's mean validation MSE has improved for
#: this many epochs (0: never; train every epoch).
PATIENCE = 3
#: Early stopping's patience counts epochs since the last improvement of the validation RMSE
#: by at least this fraction.
MIN_IMPROVEMENT = 0.01
#: A candidate whose best validation RMSE is more than this fraction above the best one's does
#: not keep the stacked training going (see :func:`train_many`).
CONTENDER_MARGIN = 0.05
#: Racing (``race_after``): a candidate whose best validation RMSE is more than this fraction
#: above the best one's is retired from the stacked training; CV chooses among the others.
RACE_MARGIN = 0.10
#: The epoch from which :func:`select` retires candidates that are far behind, and the fewest
#: optimiser steps (mini-batches) before that happens.
RACE_AFTER = 2
RACE_MIN_STEPS = 30
#: ``stride="auto"``: every n-th window, n chosen so that a fold trains on about this many
#: windows an epoch (the epoch's offset rotates, so over n epochs every window is used).
AUTO_STRIDE_WINDOWS = 1500


@dataclass(frozen=True)
class EpochInfo:
    """What one finished epoch of :func:`train_many` reports."""

    epoch: int  # 1-based; 0: the start event, sent once before the first epoch
    epochs: int  # the most there will be
    n_models: int
    train_loss: float  # mean over models, normalised units
    val_rmse: tuple[float, ...]  # per model group (signal units); () without validation
    best_epoch: tuple[int, ...]  # per model group, 1-based
    seconds: float  # this epoch's wall time
    elapsed: float  # since train_many started
    stopping: bool  # early stopping ends training after this epoch
    stale: int  # epochs since the contenders last improved clearly
    patience: int = 0  # early stopping's patience (0: none)


def auto_stride(n_train_windows: int, target: int = AUTO_STRIDE_WINDOWS) -> int:
    """The training stride that leaves about ``target`` windows a fold (1 for small data)."""
    return max(1, int(round(n_train_windows / target)))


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

    # Several epochs' index sets (the rotating stride offsets) share one program: the index
    # arrays are arguments, padded to one shape.
    return jax.jit(jax.vmap(epoch, in_axes=(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None))), adam


@jax.jit
def _fold_keys(keys, e):
    """Each model's key of epoch ``e`` (one compiled program for every epoch)."""
    return jax.vmap(jax.random.fold_in, in_axes=(0, None))(keys, e)


@dataclass
class TrainedFits:
    """K models trained together (stacked leading axis), with their curves.

    With early stopping the parameters are those of each group's best epoch (lowest mean
    validation MSE over the group's models), ``best_epoch[g]`` (1-based) says which.
    """

    params: dict
    norms: Norm
    train_loss: np.ndarray  # (K, epochs run), normalised units
    val_mse: np.ndarray  # (K, epochs run), signal units^2, on strided validation windows
    seconds: float
    best_epoch: np.ndarray | None = None  # (G,) per model group, 1-based
    groups: np.ndarray | None = None  # (K,) group of each model

    def predictor(self, k: int, config: Config) -> Predictor:
        pick = jax.tree.map(lambda a: a[k], self.params)
        norm = jax.tree.map(lambda a: a[k], self.norms)
        return Predictor(params=pick, norm=norm, config=config)


def _thin(w: Windows, stride: int, offset: int) -> np.ndarray:
    return ((w.start - offset) % stride) == 0 if stride > 1 else np.ones(len(w), bool)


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
    relative=False,
    drop=(),
    derived: bool = False,
    groups=None,
    patience: int = 0,
    rotate: bool = True,
    race_after: int = 0,
    _cache: dict = {},  # noqa: B006 - compiled epochs, keyed by shapes
) -> TrainedFits:
    """Train one model per row of ``train_masks`` (bool, (K, N)) at once.

    ``relative`` and ``drop`` may be given per model (a sequence of K), as may the learning
    rates and dropouts; ``derived`` appends the flight-state channels for all. ``groups`` (K,)
    puts models in groups (e.g. the folds of one candidate): with ``patience > 0`` each group
    keeps the parameters of the epoch where its mean validation MSE was lowest, and training
    stops once no contender (a group within :data:`CONTENDER_MARGIN` of the best) has improved
    for ``patience`` epochs. With ``race_after > 0``, from that epoch on a group whose best
    validation RMSE is more than :data:`RACE_MARGIN` above the best group's is retired (its best
    parameters kept, its models taken out of the stack, which is recompiled smaller). With
    ``stride > 1`` an epoch trains on every ``stride``-th window, the offset rotating from epoch
    to epoch (``rotate``) so that all windows are used; validation always uses offset 0.
    """
    t0 = time.perf_counter()
    k = train_masks.shape[0]
    rels = list(relative) if isinstance(relative, list | tuple | np.ndarray) else [relative] * k
    drops = drop if (len(drop) and not isinstance(drop[0], str)) else [tuple(drop)] * k
    if len(rels) != k or len(drops) != k:
        raise ValueError(f"relative/drop given for {len(rels)}/{len(drops)} models, not {k}")
    groups = np.zeros(k, int) if groups is None else np.asarray(groups)
    n_groups = int(groups.max()) + 1
    lrs_all = np.broadcast_to(np.asarray(learning_rates, np.float32), (k,)).copy()
    rates_all = np.broadcast_to(np.asarray(dropouts, np.float32), (k,)).copy()
    offsets = range(stride) if (stride > 1 and rotate) else range(1)
    t_sets = [
        _pad([np.nonzero(m & _thin(w, stride, o))[0] for m in train_masks], batch_size)
        for o in offsets
    ]
    width = max(t[0].shape[1] for t in t_sets)
    t_sets = [
        (np.pad(i, ((0, 0), (0, width - i.shape[1]))), np.pad(x, ((0, 0), (0, width - x.shape[1]))))
        for i, x in t_sets
    ]
    thin0 = _thin(w, stride, 0)
    vidx, vw = _pad([np.nonzero(m & thin0)[0] for m in val_masks], 1)
    has_val = bool(vw.sum() > 0)
    res = np.broadcast_to(residual, (k,))
    norms_all = _stack(
        [
            Norm.fit(w.x[m], w.y[m], bool(r), bool(rel), tuple(d), derived)
            for m, r, rel, d in zip(train_masks, res, rels, drops, strict=True)
        ]
    )
    cfg = Config(hidden=hidden, dense=dense, derived_inputs=derived)
    module = cfg.module()
    keys = jax.random.split(jax.random.key(seed), 2 * k)
    params = init_params_many(cfg, keys[:k])
    drop_keys = keys[k:]
    n_batches = width // batch_size
    x_all, y_all = jnp.asarray(w.x), jnp.asarray(w.y)
    devices = jax.devices()
    n_dev = len(devices)
    if n_dev > 1:
        mesh = Mesh(np.array(devices), ("fits",))
        split, whole = NamedSharding(mesh, P("fits")), NamedSharding(mesh, P())
        x_all, y_all = jax.device_put((x_all, y_all), whole)

    def program(n_models: int):
        key = (n_models, width, vidx.shape[1], w.x.shape, batch_size, hidden, dense, derived)
        if key not in _cache:
            if len(_cache) >= 4:
                _cache.clear()
            _cache[key] = _make_epoch(module, batch_size, n_batches)
        return _cache[key]

    def place(live: np.ndarray, p_live, o_live):
        """The stacked state of the ``live`` models (p_live/o_live aligned with ``live``),
        padded with copies of the last one to a multiple of the devices (one per core) so that
        it splits evenly; the copies' results are ignored."""
        n = len(live)
        pad = (-n) % n_dev if (n_dev > 1 and n > 1) else 0
        pos = np.concatenate([np.arange(n), np.full(pad, n - 1)]).astype(np.int32)
        idx = live[pos]
        st = {
            "params": jax.tree.map(lambda a: a[pos], p_live),
            "opt": jax.tree.map(lambda a: a[pos], o_live),
            "norms": jax.tree.map(lambda a: a[idx], norms_all),
            "lrs": jnp.asarray(lrs_all[idx]),
            "rates": jnp.asarray(rates_all[idx]),
            "t": [[jnp.asarray(ti[idx]), jnp.asarray(tw[idx])] for ti, tw in t_sets],
            "v": [jnp.asarray(vidx[idx]), jnp.asarray(vw[idx])],
            "keys": drop_keys[idx],
        }
        if n_dev > 1 and len(pos) % n_dev == 0 and len(pos) > 1:
            st = jax.device_put(st, split)
        fn, adam = program(len(pos))
        return st, fn, adam

    adam0 = optax.scale_by_adam()
    opt = jax.jit(jax.vmap(adam0.init))(params)
    live = np.arange(k)
    st, epoch_fn, _ = place(live, params, opt)
    early = patience > 0 and has_val
    # Racing starts after race_after epochs and at least RACE_MIN_STEPS optimiser steps (a small
    # data set has few batches an epoch: its candidates need more epochs to show their rank).
    race_from = max(race_after, -(-RACE_MIN_STEPS // max(n_batches, 1)))
    best_np = jax.tree.map(np.array, params) if early else None
    best_mse = np.full(n_groups, np.inf)
    best_epoch = np.zeros(n_groups, int)
    sig_mse = np.full(n_groups, np.inf)
    sig_epoch = np.zeros(n_groups, int)
    retired = np.zeros(n_groups, bool)
    tl = np.full((k, epochs), np.nan)
    vl = np.full((k, epochs), np.nan)
    n_run = 0
    if progress is not None:  # the start event: everything is set up, training begins
        progress(
            EpochInfo(
                0,
                epochs,
                k,
                float("nan"),
                (),
                (),
                0.0,
                time.perf_counter() - t0,
                False,
                0,
                patience if early else 0,
            )
        )
    for e in range(epochs):
        t_e = time.perf_counter()
        n_live = len(live)
        ekeys = _fold_keys(st["keys"], e)
        tidx_e, tw_e = st["t"][e % len(st["t"])]
        p, o, loss, vmse = epoch_fn(
            st["params"],
            st["opt"],
            ekeys,
            st["lrs"],
            st["rates"],
            st["norms"],
            tidx_e,
            tw_e,
            *st["v"],
            x_all,
            y_all,
        )
        st["params"], st["opt"] = p, o
        tl[live, e] = np.asarray(loss)[:n_live]
        vl[live, e] = np.asarray(vmse)[:n_live]
        n_run = e + 1
        gm = np.full(n_groups, np.inf)
        for g in range(n_groups):
            if not retired[g]:
                gm[g] = vl[groups == g, e].mean()
        improved_g = gm < best_mse
        if early and improved_g.any():
            pos = np.nonzero(improved_g[groups[live]])[0]
            host = jax.tree.map(lambda a, i=pos: np.asarray(a)[i], st["params"])
            for b, h in zip(jax.tree.leaves(best_np), jax.tree.leaves(host), strict=True):
                b[live[pos]] = h
        # Patience counts from the last *clear* improvement (RMSE down by MIN_IMPROVEMENT): a
        # curve creeping down by a fraction of a percent an epoch does not keep training going
        # (the best parameters are still the best epoch's, clear or not).
        clear = gm < sig_mse * (1.0 - MIN_IMPROVEMENT) ** 2
        sig_mse = np.where(clear, gm, sig_mse)
        sig_epoch = np.where(clear, e + 1, sig_epoch)
        best_epoch = np.where(improved_g, e + 1, best_epoch)
        best_mse = np.minimum(best_mse, gm)
        stale_g = e + 1 - sig_epoch
        # Contenders: groups within CONTENDER_MARGIN (in RMSE) of the best so far. Training ends
        # once every contender has gone ``patience`` epochs without improving: a group far
        # behind (still creeping down) does not keep the others training.
        contender = ~retired & (best_mse <= best_mse.min() * (1.0 + CONTENDER_MARGIN) ** 2)
        stale = int(stale_g[contender].min())
        stopping = early and stale >= patience
        if progress is not None:
            progress(
                EpochInfo(
                    epoch=e + 1,
                    epochs=epochs,
                    n_models=n_live,
                    train_loss=float(np.nanmean(tl[live, e])),
                    val_rmse=tuple(np.sqrt(np.where(retired, np.nan, gm)).tolist())
                    if has_val
                    else (),
                    best_epoch=tuple(int(b) for b in best_epoch) if has_val else (),
                    seconds=time.perf_counter() - t_e,
                    elapsed=time.perf_counter() - t0,
                    stopping=stopping,
                    stale=stale,
                    patience=patience if early else 0,
                )
            )
        if stopping:
            break
        if early and race_after and e + 1 >= race_from and e + 1 < epochs:
            out = ~retired & (best_mse > best_mse.min() * (1.0 + RACE_MARGIN) ** 2)
            if out.any():
                retired |= out
                keep = np.nonzero(~retired[groups[live]])[0]
                p_live = jax.tree.map(lambda a, i=keep: a[i], st["params"])
                o_live = jax.tree.map(lambda a, i=keep: a[i], st["opt"])
                live = live[keep]
                st, epoch_fn, _ = place(live, p_live, o_live)
    if early:
        final_params = jax.tree.map(jnp.asarray, best_np)
    else:
        final_params = jax.tree.map(lambda a: a[: len(live)], st["params"])
        best_epoch = np.full(n_groups, n_run)
    return TrainedFits(
        final_params,
        norms_all,
        tl[:, :n_run],
        vl[:, :n_run],
        time.perf_counter() - t0,
        best_epoch,
        groups,
    )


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


@dataclass(frozen=True)
class Candidate:
    """One configuration cross-validation may choose: a setting and an input configuration."""

    dropout: float
    learning_rate: float
    inputs: str = "paper"  # a name of features.INPUT_CONFIGS, or "custom"
    relative: bool = False
    drop: tuple[str, ...] = ()

    @classmethod
    def named(cls, dropout: float, learning_rate: float, inputs: str) -> Candidate:
        if inputs not in INPUT_CONFIGS:
            raise ValueError(f"input configuration {inputs!r}: one of {', '.join(INPUT_CONFIGS)}")
        c = INPUT_CONFIGS[inputs]
        return cls(float(dropout), float(learning_rate), inputs, c["relative"], tuple(c["drop"]))

    def describe(self) -> str:
        return f"{self.inputs}, dropout {self.dropout:g}, lr {self.learning_rate:g}"


def resolve_stride(w: Windows, stride, n_folds: int) -> int:
    """``stride`` as given, or for ``"auto"``/None the one :func:`auto_stride` picks for a fold."""
    if stride in (None, "auto", 0):
        return auto_stride(int(round(len(w) * (n_folds - 1) / max(n_folds, 1))))
    return int(stride)


def select(
    w: Windows,
    candidates: list[Candidate],
    n_folds: int = 5,
    epochs: int = 50,
    batch_size: int = 128,
    stride=1,
    seed: int = 0,
    progress: Progress | None = None,
    horizon: bool = True,
    residual: bool = True,
    hidden: int = 128,
    patience: int = PATIENCE,
    race: bool = True,
) -> dict:
    """Grouped k-fold CV of several candidates, all folds of all of them trained as one stacked
    program, each candidate stopped at the epoch of its lowest mean validation MSE. Returns
    ``{"rows", "best", "seconds", "stride"}``; per candidate (row): per-fold and mean MSE/RMSE,
    the chosen epoch, mean validation curve, pooled out-of-fold metrics beside the baselines.
    ``best`` is the lowest mean MSE over the folds. ``race``: retire candidates far behind
    (input configurations at one setting; the grid does not race, a low learning rate starts
    slowly)."""
    t0 = time.perf_counter()
    stride = resolve_stride(w, stride, n_folds)
    train, val = fold_masks(w, n_folds, seed)
    n = len(candidates)
    fits = train_many(
        w,
        np.concatenate([train] * n),
        np.concatenate([val] * n),
        np.repeat([c.learning_rate for c in candidates], n_folds),
        np.repeat([c.dropout for c in candidates], n_folds),
        epochs,
        batch_size,
        stride,
        seed,
        progress,
        hidden=hidden,
        dense=hidden,
        residual=residual,
        relative=[c.relative for c in candidates for _ in range(n_folds)],
        drop=[c.drop for c in candidates for _ in range(n_folds)],
        derived=True,
        groups=np.repeat(np.arange(n), n_folds),
        patience=patience,
        race_after=RACE_AFTER if (race and n > 1) else 0,
    )
    group_fold = {int(g): k for k in range(n_folds) for g in np.unique(w.group[val[k]])}
    rows = []
    for s, c in enumerate(candidates):
        best_epoch = int(fits.best_epoch[s])
        cfg = _config(w, c, batch_size, best_epoch, residual, hidden, stride)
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
                "inputs": c.inputs,
                "relative_history": c.relative,
                "dropped_features": list(c.drop),
                "dropout": float(c.dropout),
                "learning_rate": float(c.learning_rate),
                "batch_size": batch_size,
                "best_epoch": best_epoch,
                "epochs_run": int(fits.val_mse.shape[1]),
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
    best = min(range(len(rows)), key=lambda i: rows[i]["mean_mse"])
    return {
        "rows": rows,
        "best": best,
        "seconds": time.perf_counter() - t0,
        "stride": stride,
        "train_seconds": fits.seconds,
    }


def _candidates(settings, inputs, relative, drop) -> list[Candidate]:
    """Candidates for every (dropout, lr) in ``settings`` and every input configuration:
    ``inputs`` a name or a list of names; ``relative``/``drop`` given: one custom configuration."""
    if relative is not None or drop:
        return [
            Candidate(float(d), float(lr), "custom", bool(relative), tuple(drop or ()))
            for d, lr in settings
        ]
    names = [inputs] if isinstance(inputs, str) else list(inputs)
    return [Candidate.named(d, lr, n) for d, lr in settings for n in names]


def cross_validate_many(w: Windows, settings: list[tuple[float, float]], *,
                        inputs="paper", relative: bool | None = None,
                        drop: tuple[str, ...] = (), race: bool = False, **options) -> list[dict]:
    """Grouped k-fold CV of several (dropout, learning rate) settings on one or several input
    configurations; ``options`` are :func:`select`'s (folds, epochs, stride, progress, ...).
    Returns its rows."""
    cands = _candidates(settings, inputs, relative, drop)
    return select(w, cands, race=race, **options)["rows"]


def cross_validate(w: Windows, dropout: float, learning_rate: float, *, inputs="paper",
                   relative: bool | None = None, drop: tuple[str, ...] = (),
                   **options) -> dict:
    """Grouped k-fold CV of one setting over one or several input configurations (``inputs``: a
    name or a list of names of :data:`~eahrl.battery.features.INPUT_CONFIGS`), trained together
    and raced; the :func:`select` document (``rows``, ``best``). ``options`` are
    :func:`select`'s."""
    cands = _candidates([(dropout, learning_rate)], inputs, relative, drop)
    return select(w, cands, **options)


def grid_search(
    w: Windows,
    grid=GRID,
    n_folds: int = 5,
    epochs: int = 50,
    batch_size: int = 128,
    stride=1,
    seed: int = 0,
    progress: Progress | None = None,
    residual: bool = True,
    hidden: int = 128,
    per_run: int | None = None,
    relative: bool | None = None,
    drop: tuple[str, ...] = (),
    inputs: str = "paper",
    patience: int = PATIENCE,
    done: dict | None = None,
) -> dict:
    """The Table 4 grid on one input configuration: CV of every (dropout, learning rate);
    best = lowest mean MSE. ``done`` maps (dropout, lr) to a row already cross-validated (same
    folds, inputs and options), which is reused rather than trained again.

    Settings train ``per_run`` at a time (default: all together, split across devices).
    """
    t0 = time.perf_counter()
    grid = [(float(d), float(lr)) for d, lr in grid]
    done = dict(done or {})
    todo = [g for g in grid if g not in done]
    per_run = per_run or max(len(todo), 1)
    stride = resolve_stride(w, stride, n_folds)
    found = dict(done)
    for i in range(0, len(todo), per_run):
        chunk = todo[i : i + per_run]
        rows = cross_validate_many(
            w, chunk, inputs=inputs, relative=relative, drop=drop, n_folds=n_folds,
            epochs=epochs, batch_size=batch_size, stride=stride, seed=seed, progress=progress,
            horizon=True, residual=residual, hidden=hidden, patience=patience)
        found.update({(r["dropout"], r["learning_rate"]): r for r in rows})
    rows = [found[g] for g in grid]
    best = min(range(len(rows)), key=lambda i: rows[i]["mean_mse"])
    return {"rows": rows, "best": best, "seconds": time.perf_counter() - t0, "stride": stride}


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
    relative: bool | None = None,
    drop: tuple[str, ...] = (),
    inputs: str = "paper",
    stride=1,
    holdout_folds: int = 0,
    patience: int = PATIENCE,
    selection: str = "",
) -> Predictor:
    """Train the model that is written to disk.

    ``holdout_folds = 0``: on every flight for exactly ``epochs`` epochs (the count CV chose).
    ``holdout_folds = k``: (no CV to choose the epoch count) on all but one grouped fold of
    ``k``, stopped early on that fold's flights (``patience``), for at most ``epochs``; with
    ``patience = 0`` on every flight for ``epochs`` epochs.
    """
    cand = _candidates([(dropout, learning_rate)], inputs, relative, drop)[0]
    if holdout_folds and patience > 0 and len(w.flight_ids) >= 2:
        train, val = fold_masks(w, min(holdout_folds, len(w.flight_ids)), seed)
        train, val = train[:1], val[:1]
    else:
        train, val = np.ones((1, len(w)), bool), np.zeros((1, len(w)), bool)
        patience = 0
    if stride in (None, "auto", 0):
        stride = auto_stride(int(train[0].sum()))
    stride = int(stride)
    fits = train_many(
        w,
        train,
        val,
        cand.learning_rate,
        cand.dropout,
        epochs,
        batch_size,
        stride,
        seed,
        progress,
        hidden=hidden,
        dense=hidden,
        residual=residual,
        relative=cand.relative,
        drop=cand.drop,
        derived=True,
        patience=patience,
    )
    cfg = _config(w, cand, batch_size, int(fits.best_epoch[0]), residual, hidden, stride)
    cfg = replace(cfg, trained_on=trained_on, command=command, selection=selection)
    return fits.predictor(0, cfg)


def _config(w: Windows, cand: Candidate, batch_size, epochs, residual, hidden, stride) -> Config:
    return Config(
        window=int(w.x.shape[1]),
        dt=w.dt,
        signal_kind=w.signal_kind,
        unit=w.unit,
        hidden=hidden,
        dense=hidden,
        dropout=float(cand.dropout),
        learning_rate=float(cand.learning_rate),
        batch_size=batch_size,
        epochs=int(epochs),
        residual=bool(residual),
        relative_history=bool(cand.relative),
        dropped=tuple(cand.drop),
        derived_inputs=True,
        inputs=cand.inputs,
        cv_stride=int(stride),
    )
