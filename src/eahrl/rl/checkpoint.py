"""Checkpoints that resume exactly: the whole runner pytree plus the driver's host state.

Written with orbax-checkpoint (which writes into a temporary directory and renames it when
complete, so a run killed mid-write leaves the previous checkpoint intact). The runner state
is saved as its flat list of leaves, with a description of the tree and a SHA-256 digest of
every leaf's bytes in the JSON metadata beside it, so that restoring

- into a run of another configuration (the fingerprint differs), or
- into a tree of another shape (the structure differs), or
- from files damaged on disk (the digest differs, or orbax cannot read them)

is refused with one line naming the checkpoint and the reason.

A leaf of at least :data:`TRIM_BYTES` is stored without its tail of rows (along its longest
axis) that repeat its last row, with that row beside it: a replay buffer is allocated whole
and filled from the front, so a write costs what it holds, not its capacity. The digest
covers what is stored (the kept rows, the tail row and their shapes), and restoring rebuilds
the leaf exactly. A checkpoint without ``tails`` in its metadata (written before the tails
were trimmed) stores its leaves whole and restores them whole.

Seeds run in turn (:class:`eahrl.rl.programs.SeedsInTurn`) are stored as their stacked state,
the one a vmapped run has, array for array: each leaf's parts are stacked only over the rows
it keeps, so a write holds no second copy of the seeds' replay buffers.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import jax
import numpy as np

from eahrl.rl.programs import SeedsInTurn

FORMAT = "eahrl-train-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from (printed as one line by the CLI)."""


def _leaves(state) -> tuple[list, str]:
    """The state's leaves (numpy) and structure; of seeds run in turn, each leaf as the list
    of every seed's part (seed axis 1), stacked only when stored (:func:`_trim_parts`)."""
    if isinstance(state, SeedsInTurn):
        per_seed = [_leaves(s)[0] for s in state.states]
        return [list(parts) for parts in zip(*per_seed, strict=True)], _leaves(state.states[0])[1]
    leaves, treedef = jax.tree_util.tree_flatten(state)
    return [np.asarray(x) for x in jax.device_get(leaves)], str(treedef)


def _trim_parts(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray | None, int]:
    """:func:`_trim` of the seeds' parts stacked on axis 0, stacking only the rows it keeps:
    the arrays stored are those of the stacked leaf, without a copy of its unfilled tail."""
    shape = (sum(p.shape[0] for p in parts), *parts[0].shape[1:])
    nbytes = sum(p.nbytes for p in parts)
    axis = int(np.argmax(shape)) if len(shape) else 0
    if nbytes < TRIM_BYTES or len(shape) == 0 or axis == 0:
        return _trim(np.concatenate(parts))
    # rows past a part's own last differing row equal its last row, so past the last of all
    # parts' the stacked rows equal the stacked last row
    kept = max(_kept_rows(np.moveaxis(p, axis, 0)) for p in parts)
    stacked = np.concatenate([np.take(p, np.arange(kept), axis=axis) for p in parts])
    tail = np.concatenate([np.take(p, -1, axis=axis) for p in parts])
    return stacked, tail, axis


TRIM_BYTES = 1 << 20
"""Leaves smaller than this are stored whole (trimming them saves nothing measurable)."""


def _trim(x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, int]:
    """(kept rows, the repeated tail row or None, the axis): ``x`` along its longest axis
    without the rows after the last one that differs from its final row."""
    if x.nbytes < TRIM_BYTES or x.ndim == 0:
        return x, None, 0
    axis = int(np.argmax(x.shape))
    rows = np.moveaxis(x, axis, 0)
    return np.moveaxis(rows[:_kept_rows(rows)], 0, axis), np.array(rows[-1]), axis


def _kept_rows(rows: np.ndarray) -> int:
    """Rows of ``rows`` (along axis 0) up to the last one that differs from the final one."""
    flat = rows.reshape(rows.shape[0], -1)
    # Scanned from the end in blocks: the filled front of a buffer is never read.
    block = max(1, (1 << 22) // max(1, flat.shape[1] * flat.itemsize))
    for stop in range(flat.shape[0], 0, -block):
        start = max(0, stop - block)
        differs = np.flatnonzero(np.any(flat[start:stop] != flat[-1], axis=1))
        if differs.size:
            return start + int(differs[-1]) + 1
    return 0


def _untrim(kept: np.ndarray, tail: np.ndarray, axis: int, shape) -> np.ndarray:
    rows = np.moveaxis(kept, axis, 0)
    full = np.empty((shape[axis],) + rows.shape[1:], kept.dtype)
    full[:rows.shape[0]] = rows
    full[rows.shape[0]:] = tail
    return np.moveaxis(full, 0, axis)


def digest(leaves: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for x in leaves:
        h.update(f"{x.dtype}{x.shape}".encode())
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()


@contextlib.contextmanager
def quiet_absl():
    """Hold orbax's absl log lines back during the block (only CRITICAL ones pass): a damaged
    ``_CHECKPOINT_METADATA`` file (orbax's bookkeeping, not read by us) makes orbax log an
    ERROR line per read, before or instead of the one-line error that says all there is."""
    import logging

    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


@contextlib.contextmanager
def _manager(directory: Path):
    import orbax.checkpoint as ocp

    # synchronous: the driver goes on only once the checkpoint is complete on disk
    options = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False)
    with quiet_absl(), ocp.CheckpointManager(directory.resolve(), options=options,
                                             item_names=("state", "meta")) as manager:
        yield manager


@contextlib.contextmanager
def _sigint_deferred():
    """Hold a Ctrl-C back until the block ends: a checkpoint is written whole or not at all,
    and orbax's writer threads are not cut off mid-write (they print tracebacks if they are)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            raise KeyboardInterrupt


def save_checkpoint(directory: Path, step: int, state: Any, meta: dict) -> None:
    """Write checkpoint ``step`` (an increasing counter) of ``state`` with host ``meta``."""
    with _sigint_deferred():
        _save_checkpoint(directory, step, state, meta)


def _save_checkpoint(directory: Path, step: int, state: Any, meta: dict) -> None:
    import orbax.checkpoint as ocp

    leaves, treedef = _leaves(state)
    stored, tails = [], {}
    for i, x in enumerate(leaves):
        kept, tail, axis = _trim_parts(x) if isinstance(x, list) else _trim(x)
        stored.append(kept)
        if tail is not None:
            tails[f"{i}"] = axis
            stored.append(tail)
    meta = dict(meta, format=FORMAT, treedef=treedef, digest=digest(stored),
                shapes=[_dtype_shape(x) for x in leaves],
                tails=tails, stored=[list(x.shape) for x in stored])
    # orbax refuses zero-size arrays (goal-free tasks have [0]-shaped goals, a buffer not
    # written yet keeps no rows): they are described in the metadata and rebuilt on restore
    tree = {f"leaf_{i:05d}": x for i, x in enumerate(stored) if x.size}
    with _manager(directory) as manager:
        manager.save(step, args=ocp.args.Composite(state=ocp.args.StandardSave(tree),
                                                   meta=ocp.args.JsonSave(meta)), force=True)
        manager.wait_until_finished()


def _dtype_shape(x) -> list:
    """[dtype, shape] of a leaf (of the stacked leaf, for the seeds' parts)."""
    if isinstance(x, list):
        return [str(x[0].dtype), [sum(p.shape[0] for p in x), *x[0].shape[1:]]]
    return [str(x.dtype), list(x.shape)]


def latest_step(directory: Path) -> int | None:
    if not directory.is_dir():
        return None
    with _manager(directory) as manager:
        return manager.latest_step()


class _AbandonedReadsFilter(logging.Filter):
    """Drops asyncio's "Task exception was never retrieved" reports: after a restore failed,
    they are the read tasks orbax abandoned, and the one-line error has said it already."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Task exception was never retrieved")


_ABANDONED_READS = _AbandonedReadsFilter()


@contextlib.contextmanager
def _stderr_held(settle_s: float = 1.0):
    """Hold what is written to file descriptor 2 during the block: replayed when it succeeds;
    when the block calls ``failed()``, dropped after ``settle_s``. A damaged checkpoint makes
    orbax close its event loop while tensorstore's reads still complete, and each late
    completion prints an "Event loop is closed" traceback from a C++ thread; the one-line
    error says all there is to say."""
    import tempfile
    import time

    status = {"failed": False}
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield lambda: status.update(failed=True)
        finally:
            if status["failed"]:
                time.sleep(settle_s)  # the late completions print within milliseconds
                # the abandoned read tasks report their errors again when they are collected,
                # which on a loaded machine can be after the settle or at the interpreter's
                # exit: collected here, while the stream is held, and filtered after
                gc.collect()
                logging.getLogger("asyncio").addFilter(_ABANDONED_READS)
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            if not status["failed"]:
                held.seek(0)
                text = held.read().decode(errors="replace")
                if text:
                    sys.stderr.write(text)


def _dtype(leaf) -> np.dtype:
    """The dtype of an array or of an abstract one (``jax.ShapeDtypeStruct``)."""
    return np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.asarray(leaf).dtype


def restore_checkpoint(directory: Path, template: Any, fingerprint: str) -> tuple[Any, dict]:
    """The latest checkpoint in ``directory`` as a tree shaped like ``template`` (arrays, or
    their shapes from ``jax.eval_shape``), and its meta.

    Raises :class:`CheckpointError` (one line) when there is none, when it belongs to another
    run, or when it is damaged.
    """
    import orbax.checkpoint as ocp

    step = latest_step(directory)
    if step is None:
        raise CheckpointError(f"no checkpoint to resume from in {directory}")
    where = f"checkpoint {directory / str(step)}"
    template_leaves, template_def = jax.tree_util.tree_flatten(template)
    try:
        with _manager(directory) as manager:
            meta = manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
            meta = dict(meta["meta"])
    except Exception as exc:  # orbax raises many kinds on damaged files
        raise CheckpointError(f"{where}: unreadable metadata {directory / str(step) / 'meta'} "
                              f"({type(exc).__name__}: {str(exc).splitlines()[0][:80]})") \
            from None
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{where}: not an eahrl training checkpoint")
    if meta.get("fingerprint") != fingerprint:
        theirs = json.loads(meta.get("fingerprint", "{}"))
        ours = json.loads(fingerprint)
        differ = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise CheckpointError(f"{where}: written by a different run ({', '.join(differ)} "
                              f"differ); resume with the same options or use a fresh --out")
    if meta.get("treedef") != str(template_def) or len(meta["shapes"]) != len(template_leaves):
        raise CheckpointError(f"{where}: its state has another structure than this run's")
    for (d, s), t in zip(meta["shapes"], template_leaves, strict=True):
        if tuple(s) != tuple(np.shape(t)) or np.dtype(d) != _dtype(t):
            raise CheckpointError(f"{where}: its arrays have other shapes than this run's")
    tails = {int(i): axis for i, axis in meta.get("tails", {}).items()}
    dtypes = []  # of each stored array: a trimmed leaf is stored as (kept rows, tail row)
    for i, (d, _) in enumerate(meta["shapes"]):
        dtypes += [d, d] if i in tails else [d]
    stored_shapes = meta.get("stored", [s for _, s in meta["shapes"]])
    if len(stored_shapes) != len(dtypes):
        raise CheckpointError(f"{where}: its metadata does not describe its arrays")
    abstract = {f"leaf_{i:05d}": jax.ShapeDtypeStruct(tuple(s), np.dtype(d))
                for i, (d, s) in enumerate(zip(dtypes, stored_shapes, strict=True))
                if int(np.prod(s))}
    with _stderr_held() as failed:
        try:
            with _manager(directory) as manager:
                restored = manager.restore(step, args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract)))["state"]
        except Exception as exc:
            failed()
            raise CheckpointError(f"{where}: unreadable arrays ({type(exc).__name__}); "
                                  "the files are damaged") from None
    stored = [np.asarray(restored[f"leaf_{i:05d}"]) if int(np.prod(s))
              else np.zeros(tuple(s), np.dtype(d))
              for i, (d, s) in enumerate(zip(dtypes, stored_shapes, strict=True))]
    if digest(stored) != meta["digest"]:
        raise CheckpointError(f"{where}: contents do not match their digest; the files are "
                              "damaged")
    leaves, arrays = [], iter(stored)
    for i, (_, s) in enumerate(meta["shapes"]):
        x = next(arrays)
        leaves.append(_untrim(x, next(arrays), tails[i], s) if i in tails else x)
    return jax.tree_util.tree_unflatten(template_def, leaves), meta
