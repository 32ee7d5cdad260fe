"""The persistent compilation cache repairs an entry it cannot read back (cut short by a full
disk or a file-size limit): the entry is deleted and written whole at the next compilation,
and nothing is printed about it."""

from __future__ import annotations

import os
import subprocess
import sys
import types
import zlib

import pytest

from eahrl.rl import compile_cache
from eahrl.rl.compile_cache import ENTRY_SUFFIX, RepairingCache

# One process, a cold JAX: compile, cut the entries short, compile again (the in-memory caches
# cleared, so the entries are read), and report which entries could not be decompressed.
REPAIR_SCRIPT = """
import sys
from pathlib import Path
from eahrl.rl.compile_cache import enable_compile_cache
folder = Path(enable_compile_cache())
import jax, jax.numpy as jnp
from jax._src import compilation_cache as cc
f = jax.jit(lambda x: jnp.sin(x) * 2.0 + 1.0)
f(jnp.ones(3)).block_until_ready()
entries = sorted(folder.glob("*-cache"))
assert entries, "nothing was written"
for entry in entries:
    entry.write_bytes(entry.read_bytes()[:40])
jax.clear_caches()
f(jnp.ones(3)).block_until_ready()
bad = []
for entry in entries:
    try:
        cc.decompress_executable(entry.read_bytes())
    except Exception:
        bad.append(entry.name)
print(len(entries), bad)
"""


def test_a_truncated_entry_is_rewritten_and_nothing_is_printed(tmp_path):
    env = dict(os.environ, EAHRL_COMPILE_CACHE=str(tmp_path / "cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    done = subprocess.run([sys.executable, "-c", REPAIR_SCRIPT], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    count, bad = done.stdout.split(maxsplit=1)
    assert int(count) > 0 and bad.strip() == "[]", done.stdout
    assert "persistent compilation cache" not in done.stderr, done.stderr


# --- the wrapper alone, around JAX's own file cache -------------------------------------------


@pytest.fixture
def cache(tmp_path):
    from jax._src.lru_cache import LRUCache

    return RepairingCache(LRUCache(str(tmp_path), max_size=-1), zlib.decompress)


def test_an_entry_that_does_not_decompress_is_deleted_and_read_as_missing(cache, tmp_path):
    entry = tmp_path / f"k{ENTRY_SUFFIX}"
    entry.write_bytes(zlib.compress(b"program" * 100)[:20])
    assert cache.get("k") is None
    assert not entry.exists()
    cache.put("k", zlib.compress(b"program"))  # JAX's put keeps a file that exists
    assert zlib.decompress(cache.get("k")) == b"program"


def test_a_write_that_fails_leaves_no_entry(tmp_path):
    class FullDisk:
        _path = tmp_path

        def put(self, key, value):
            (tmp_path / f"{key}{ENTRY_SUFFIX}").write_bytes(value[:3])
            raise OSError(28, "No space left on device")

    RepairingCache(FullDisk(), zlib.decompress).put("k", b"0123456789")
    assert list(tmp_path.iterdir()) == []


def test_a_jax_without_the_expected_internals_is_left_alone():
    module = types.ModuleType("not_jax")
    module.get_file_cache = lambda path: None
    assert compile_cache._wrap_caches(module) is False
    assert not hasattr(module.get_file_cache, "repairs_entries")


def test_the_wrapper_goes_around_every_cache_made_and_once():
    module = types.ModuleType("like_jax")
    module.get_file_cache = lambda path: ("base", path)
    module.decompress_executable = zlib.decompress
    module._cache = None
    assert compile_cache._wrap_caches(module) and compile_cache._wrap_caches(module)
    made, where = module.get_file_cache("/some/folder")
    assert isinstance(made, RepairingCache) and made._base == "base"
    assert where == "/some/folder"


def test_the_installed_jax_has_what_the_wrapper_needs():
    # a JAX without these still runs, unrepaired: this says when that happens
    from jax._src import compilation_cache as jax_cache
    from jax._src import lru_cache

    assert all(hasattr(jax_cache, name)
               for name in ("get_file_cache", "decompress_executable", "_cache"))
    assert lru_cache._CACHE_SUFFIX == ENTRY_SUFFIX
