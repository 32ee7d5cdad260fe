"""The Bi-LSTM battery predictor (paper section 4.1, Fig. 2, Table 1) and its model file.

Architecture as the paper gives it: two bidirectional LSTM layers of 128 units (the second
returns its final states, forward and backward, concatenated), dropout, a dense layer of 128
with ReLU, a linear output. Two choices the paper leaves open:

* The linear output predicts the *change* of the battery reading over the step, added to the
  last reading (a skip connection around the network), in units of the training set's
  step-change spread. A battery signal moves little per step compared with its range across
  flights (voltage above all), so learning the change is far better conditioned than learning
  the level; the output layer itself is still the paper's linear one.
* Dropout is applied with the mask drawn from an explicit key and a traced rate, so that the
  settings of the hyperparameter grid run as one vmapped, jitted program (flax's ``Dropout``
  takes its rate as a static Python float).

The model file is a flax msgpack (``flax.serialization``) of ``{"config", "norm", "params"}``
written atomically; it holds no code, loads without network, and is a few MB. It also holds the
sha256 of its contents (``sha256``, :func:`_digest`), checked when it loads; a file written
before the checksum loads after its weights are checked to be finite.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct, traverse_util

from eahrl.battery.features import DERIVED, FEATURES, INPUTS, N_FEATURES, SIGNAL, derived_channels
from eahrl.io import atomic_path

#: 2 added the derived flight-state channels, the input configuration's name, the CV stride and
#: the selection record; files of version 1 load unchanged (what they lack has its old meaning).
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)


class BiLSTM(nn.Module):
    """Window (B, W, F) of normalised rows -> normalised step change (B,)."""

    hidden: int = 128
    dense: int = 128

    @nn.compact
    def __call__(self, x, dropout_rate=0.0, key=None):
        fwd = nn.RNN(nn.OptimizedLSTMCell(self.hidden), name="l1_fwd")(x)
        bwd = nn.RNN(
            nn.OptimizedLSTMCell(self.hidden), reverse=True, keep_order=True, name="l1_bwd"
        )(x)
        x = jnp.concatenate([fwd, bwd], axis=-1)
        (_, h_f), _ = nn.RNN(nn.OptimizedLSTMCell(self.hidden), return_carry=True, name="l2_fwd")(x)
        (_, h_b), _ = nn.RNN(
            nn.OptimizedLSTMCell(self.hidden),
            return_carry=True,
            reverse=True,
            keep_order=True,
            name="l2_bwd",
        )(x)
        h = jnp.concatenate([h_f, h_b], axis=-1)
        if key is not None:
            keep = 1.0 - dropout_rate
            mask = jax.random.bernoulli(key, keep, h.shape)
            h = jnp.where(mask, h / keep, 0.0)
        h = nn.relu(nn.Dense(self.dense, name="dense")(h))
        return nn.Dense(1, name="out")(h)[..., 0]


@struct.dataclass
class Norm:
    """Input standardisation and the output's reference and scale, fitted on training windows.

    The network's linear output ``o`` maps to a prediction ``ref + o * scale``, where ``ref`` is
    the last battery reading (``residual = 1``: predict the change) or the training mean of the
    signal (``residual = 0``: predict the level), and ``scale`` the spread of the target around
    ``ref``. Two input options, for data whose per-step changes are tiny next to the level's
    spread across flights (the Crazyflie voltage: ~0.03 V steps on a 3.5-4.2 V range):
    ``relative = 1`` gives the battery channel of every row but the last as its difference from
    the last reading, in units of ``rel_scale`` (the level itself stays in the last row), so a
    trend over the window is an O(1) input and not a 0.1-sigma ripple on the level; ``keep``
    multiplies the standardised inputs (0 drops a feature, e.g. positions, which identify a
    flight and let the network memorise it). All are pytree leaves, so one compiled program
    serves every choice; model files written before these options load with ``keep = 1``,
    ``relative = 0`` (what they were trained with).

    Derived flight-state channels (:data:`eahrl.battery.features.DERIVED`: acceleration, turn
    rate) are appended to the inputs when ``keep`` is longer than the raw rows (a static shape,
    so the switch costs nothing under ``jit``); ``dmean``/``dstd`` standardise them. Models
    fitted before they existed have a ``keep`` of the raw width and see the raw rows only.
    """

    mean: jax.Array  # (F,)
    std: jax.Array  # (F,)
    residual: jax.Array  # () 1.0: reference is the last reading; 0.0: the training mean
    base: jax.Array  # () training mean of the signal
    scale: jax.Array  # () spread of the target around the reference
    keep: jax.Array = struct.field(default_factory=lambda: jnp.ones(N_FEATURES, jnp.float32))
    relative: jax.Array = struct.field(default_factory=lambda: jnp.float32(0.0))
    rel_scale: jax.Array = struct.field(default_factory=lambda: jnp.float32(1.0))
    dmean: jax.Array = struct.field(default_factory=lambda: jnp.zeros(len(DERIVED), jnp.float32))
    dstd: jax.Array = struct.field(default_factory=lambda: jnp.ones(len(DERIVED), jnp.float32))

    @classmethod
    def fit(
        cls,
        x: np.ndarray,
        y: np.ndarray,
        residual: bool,
        relative: bool = False,
        drop: tuple[str, ...] = (),
        derived: bool = False,
    ) -> Norm:
        flat = x.reshape(-1, x.shape[-1]).astype(np.float64)
        mean = flat.mean(0)
        std = flat.std(0)
        std = np.where(std > 1e-6 * np.maximum(np.abs(mean), 1.0), std, 1.0)
        names = INPUTS if derived else FEATURES
        if derived:
            dflat = np.asarray(derived_channels(x), np.float64).reshape(-1, len(DERIVED))
            dmean, dstd = dflat.mean(0), dflat.std(0)
            dstd = np.where(dstd > 1e-6, dstd, 1.0)
        else:
            dmean, dstd = np.zeros(len(DERIVED)), np.ones(len(DERIVED))
        base = float(np.mean(y))
        ref = x[:, -1, SIGNAL] if residual else base
        scale = max(float(np.sqrt(np.mean((y.astype(np.float64) - ref) ** 2))), 1e-6)
        dev = x[:, :-1, SIGNAL].astype(np.float64) - x[:, -1:, SIGNAL]
        rel_scale = max(float(np.sqrt(np.mean(dev**2))), 1e-6) if dev.size else 1.0
        keep = np.array([0.0 if f in drop else 1.0 for f in names])
        f32 = jnp.float32
        return cls(
            jnp.asarray(mean, f32),
            jnp.asarray(std, f32),
            f32(float(residual)),
            f32(base),
            f32(scale),
            jnp.asarray(keep, f32),
            f32(float(relative)),
            f32(rel_scale),
            jnp.asarray(dmean, f32),
            jnp.asarray(dstd, f32),
        )

    def inputs(self, x_raw):
        """The network's input for raw windows (..., W, F)."""
        xn = (x_raw - self.mean) / self.std
        sig = x_raw[..., SIGNAL]
        rel = (sig - sig[..., -1:]) / self.rel_scale
        earlier = jnp.arange(x_raw.shape[-2]) < x_raw.shape[-2] - 1
        ch = jnp.where(
            earlier, self.relative * rel + (1.0 - self.relative) * xn[..., SIGNAL], xn[..., SIGNAL]
        )
        xn = xn.at[..., SIGNAL].set(ch)
        if self.keep.shape[-1] > N_FEATURES:  # static: the model was fitted with derived inputs
            dn = (derived_channels(x_raw) - self.dmean) / self.dstd
            xn = jnp.concatenate([xn, dn], axis=-1)
        return xn * self.keep

    def reference(self, x_raw):
        return self.residual * x_raw[..., -1, SIGNAL] + (1.0 - self.residual) * self.base

    def target(self, x_raw, y):
        """Training target of the linear output for windows ``x_raw`` and readings ``y``."""
        return (y - self.reference(x_raw)) / self.scale


@dataclass(frozen=True)
class Config:
    """What a model file needs besides weights to be used correctly."""

    window: int = 20
    dt: float = 1.0
    signal_kind: str = "power"
    unit: str = "W"
    hidden: int = 128
    dense: int = 128
    dropout: float = 0.5
    learning_rate: float = 1e-3
    residual: bool = True  # output predicts the change from the last reading (see Norm)
    relative_history: bool = False  # battery history as differences from the last reading
    dropped: tuple[str, ...] = ()  # features zeroed at the input (see Norm.keep)
    derived_inputs: bool = False  # derived flight-state channels appended (see Norm)
    inputs: str = ""  # name of the input configuration (features.INPUT_CONFIGS), "" if custom/old
    cv_stride: int = 1  # every n-th window trained on (the final model too since version 2)
    batch_size: int = 128
    epochs: int = 50
    features: tuple[str, ...] = FEATURES
    trained_on: str = ""
    command: str = ""
    #: JSON text: how the inputs, setting and epoch count were chosen (the grouped-CV table,
    #: the baselines, the choice); "" when nothing was chosen by CV. See :func:`selection`.
    selection: str = ""

    @property
    def n_inputs(self) -> int:
        return len(INPUTS) if self.derived_inputs else N_FEATURES

    def module(self) -> BiLSTM:
        return BiLSTM(self.hidden, self.dense)


def selection(config: Config) -> dict | None:
    """The selection record a model file holds (parsed), or None."""
    import json

    return json.loads(config.selection) if config.selection else None


def apply(module: BiLSTM, params, norm: Norm, x_raw, dropout_rate=0.0, key=None):
    """Predicted battery reading of each window's last step, in signal units."""
    out = module.apply(params, norm.inputs(x_raw), dropout_rate, key)
    return norm.reference(x_raw) + out * norm.scale


@functools.partial(jax.jit, static_argnums=(0, 1))
def _apply_jit(hidden: int, dense: int, params, norm: Norm, x_raw):
    # Keyed on the layer sizes only, not on the whole Config: the grid's settings differ in
    # dropout and learning rate, which do not change the program, and must not recompile it.
    return apply(BiLSTM(hidden, dense), params, norm, x_raw)


@struct.dataclass
class Predictor:
    """A trained predictor: weights, normalisation and (static) config. A pytree, jit-friendly."""

    params: dict
    norm: Norm
    config: Config = struct.field(pytree_node=False)

    def __call__(self, x_raw):
        """Next battery reading for windows ``x_raw`` (..., W, F) in signal units."""
        x_raw = jnp.asarray(x_raw, jnp.float32)
        lead = x_raw.shape[:-2]
        flat = x_raw.reshape((-1, *x_raw.shape[-2:]))
        if isinstance(flat, jax.core.Tracer):  # already inside someone's jit/grad/vmap
            out = apply(self.config.module(), self.params, self.norm, flat)
        else:
            # Pad the batch to a power of two so varying batch sizes reuse few compilations.
            n = flat.shape[0]
            size = max(8, 1 << max(n - 1, 0).bit_length())
            padded = jnp.concatenate(
                [flat, jnp.broadcast_to(flat[:1], (size - n, *flat.shape[1:]))]
            )
            cfg = self.config
            out = _apply_jit(cfg.hidden, cfg.dense, self.params, self.norm, padded)[:n]
        return out.reshape(lead)


def init_params(config: Config, key) -> dict:
    return _init_one(config.window, config.hidden, config.dense, config.n_inputs, key)


@functools.partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _init_one(window: int, hidden: int, dense: int, n_inputs: int, key) -> dict:
    # Jitted: flax's eager init of an RNN traces and compiles its scans on every call (seconds
    # each), which for the grid's 30 models was minutes of CPU. Not vmapped over keys: the
    # batched QR of the orthogonal recurrent initialiser hangs on XLA CPU at 128 units.
    x = jnp.zeros((1, window, n_inputs), jnp.float32)
    return BiLSTM(hidden, dense).init(key, x)


def init_params_many(config: Config, keys) -> dict:
    """Initial weights of ``len(keys)`` models, stacked on a leading axis (one compile)."""
    trees = [init_params(config, k) for k in keys]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _arrays(doc: dict) -> list[tuple[str, np.ndarray]]:
    """The weights and normalisation of a model file, each under its path, in path order."""
    flat = traverse_util.flatten_dict({"norm": doc["norm"], "params": doc["params"]}, sep="/")
    return sorted((k, np.asarray(v)) for k, v in flat.items())


def _digest(doc: dict) -> str:
    """sha256 of what a model file means (version, config, arrays with dtype and shape), not of
    its msgpack bytes: the same for any encoding of the same contents."""
    h = hashlib.sha256(json.dumps([doc["format_version"], doc["config"]], sort_keys=True)
                       .encode())
    for key, a in _arrays(doc):
        h.update(f"{key}:{a.dtype.str}:{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def save(predictor: Predictor, path: str | Path) -> None:
    """Write a model file atomically (temporary file in the same folder, then os.replace)."""
    path = Path(path)
    cfg = asdict(predictor.config)
    cfg["features"] = list(cfg["features"])
    cfg["dropped"] = list(cfg["dropped"])
    arrays = jax.tree.map(
        np.asarray,
        jax.device_get(
            {"norm": serialization.to_state_dict(predictor.norm), "params": predictor.params}
        ),
    )
    doc = {"format_version": FORMAT_VERSION, "config": cfg, **arrays}
    data = serialization.msgpack_serialize({**doc, "sha256": _digest(doc)})
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _read_doc(path: Path) -> dict:
    try:
        doc = serialization.msgpack_restore(path.read_bytes())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read model file ({exc.strerror or exc})") from exc
    except Exception as exc:  # msgpack raises several types on corrupt input
        raise ValueError(f"{path}: not a battery model file ({type(exc).__name__})") from exc
    if not isinstance(doc, dict) or "format_version" not in doc:
        raise ValueError(f"{path}: not a battery model file (no format version)")
    if doc["format_version"] not in READABLE_VERSIONS:
        raise ValueError(
            f"{path}: battery model file format version {doc['format_version']}, this code "
            f"reads versions {', '.join(map(str, READABLE_VERSIONS))}; upgrade eahrl or refit"
        )
    return doc


def _check_contents(path: Path, doc: dict) -> None:
    """Refuse a damaged file: one whose contents differ from its checksum, or (a file older
    than the checksum) whose weights are not all finite numbers."""
    damaged = f"{path}: damaged battery model file"
    try:
        arrays = _arrays(doc)
        digest = _digest(doc) if "sha256" in doc else None
    except Exception as exc:  # any malformed tree: missing parts, leaves that are no arrays
        raise ValueError(f"{damaged} ({type(exc).__name__} reading its arrays)") from None
    if digest is not None and digest != doc["sha256"]:
        raise ValueError(f"{damaged} (contents differ from its sha256); refit or restore it")
    for key, a in arrays:
        if a.dtype.kind not in "fiub":
            raise ValueError(f"{damaged} ({key} holds {a.dtype} values, not numbers)")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            # a fit that diverged writes these too: its predictions would all be NaN
            raise ValueError(f"{damaged} ({key} holds NaN or inf); refit or restore it")


def load(path: str | Path) -> Predictor:
    """Read a model file written by :func:`save`; one-line ValueError if it is not one, or
    if it is damaged."""
    path = Path(path)
    doc = _read_doc(path)
    _check_contents(path, doc)
    try:
        cfg = dict(doc["config"])
        cfg["features"] = tuple(cfg["features"])
        cfg["dropped"] = tuple(cfg.get("dropped", ()))
        config = Config(**cfg)
    except (TypeError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: damaged battery model file (its config: "
                         f"{type(exc).__name__})") from None
    if config.features != FEATURES:
        raise ValueError(
            f"{path}: model expects features {config.features}, this code has {FEATURES}"
        )
    n = doc["norm"]
    norm = Norm(**{k: jnp.asarray(v) for k, v in n.items() if k in Norm.__dataclass_fields__})
    params = jax.tree.map(jnp.asarray, doc["params"])
    return Predictor(params=params, norm=norm, config=config)


SHIPPED = {
    "power-m100": "battery_m100.msgpack",
    "power-sim": "battery_sim.msgpack",
}


def shipped_path(name: str) -> Path:
    """Path of a model shipped in the package (``power-m100`` or ``power-sim``)."""
    return Path(__file__).resolve().parents[1] / "data" / SHIPPED[name]


def load_shipped(name: str) -> Predictor:
    path = shipped_path(name)
    if not path.exists():
        raise ValueError(f"shipped model {name!r} is not installed ({path.name} missing)")
    return load(path)
