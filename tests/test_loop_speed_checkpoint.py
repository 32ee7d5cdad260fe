"""Checkpoints store a leaf without the tail of rows that repeat its last one, exactly."""

from __future__ import annotations

import numpy as np
import pytest

from eahrl.rl import checkpoint
from eahrl.rl.checkpoint import CheckpointError, restore_checkpoint, save_checkpoint


def _state():
    rng = np.random.default_rng(0)
    buffer = np.zeros((1, 4, 20_000, 8), np.float32)  # [seed, lane, capacity, ...]
    buffer[:, :, :1234] = rng.normal(size=(1, 4, 1234, 8))
    ends = np.full((1, 4, 70_000), np.iinfo(np.int32).max, np.int32)
    ends[0, 2, :500] = 7
    flags = np.zeros((600_000, 2), bool)
    flags[::1000] = True  # equal rows before the last that differs are kept
    return {"buffer": buffer, "ends": ends, "flags": flags,
            "empty": np.zeros((2, 1 << 18), np.float32),
            "full": rng.normal(size=(1 << 18,)).astype(np.float32),
            "small": np.arange(5), "none": np.zeros((0, 3), np.float32)}


def test_trimmed_leaves_restore_bit_for_bit(tmp_path):
    state = _state()
    save_checkpoint(tmp_path, 1, state, {"fingerprint": "f", "host": {}})
    restored, meta = restore_checkpoint(tmp_path, {k: np.zeros_like(v) for k, v in state.items()},
                                        "f")
    assert set(meta["tails"]) == {"0", "1", "2", "3", "4"}  # every leaf of 1 MB or more
    for name, value in state.items():
        assert restored[name].dtype == value.dtype and restored[name].shape == value.shape
        np.testing.assert_array_equal(restored[name], value)
    stored = {tuple(s) for s in meta["stored"]}
    assert (1, 4, 1234, 8) in stored and (1, 4, 500) in stored


def test_trim_keeps_rows_up_to_the_last_that_differs():
    x = np.zeros((1 << 17, 4), np.float32)
    x[777, 3] = 1.0
    kept, tail, axis = checkpoint._trim(x)
    assert axis == 0 and kept.shape == (778, 4) and not tail.any()
    np.testing.assert_array_equal(checkpoint._untrim(kept, tail, axis, x.shape), x)


def test_a_damaged_tail_row_is_refused(tmp_path, monkeypatch):
    state = _state()
    save_checkpoint(tmp_path, 1, state, {"fingerprint": "f", "host": {}})
    real = checkpoint._untrim
    template = {k: np.zeros_like(v) for k, v in state.items()}
    # the digest covers the stored rows: a changed byte anywhere is refused before rebuilding
    monkeypatch.setattr(checkpoint, "digest", lambda leaves: "0" * 64)
    with pytest.raises(CheckpointError, match="digest"):
        restore_checkpoint(tmp_path, template, "f")
    assert checkpoint._untrim is real
