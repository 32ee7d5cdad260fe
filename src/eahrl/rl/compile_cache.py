"""JAX's persistent compilation cache, on for every ``eahrl`` command: compiled XLA programs
are kept on disk, so a second run of the same programs (the next seed, a resumed run, the
same benchmark again) loads them instead of compiling them.

    EAHRL_COMPILE_CACHE unset, 1, on   $JAX_COMPILATION_CACHE_DIR if set, else
                                       $XDG_CACHE_HOME/eahrl/jax, else ~/.cache/eahrl/jax
    EAHRL_COMPILE_CACHE=0, off         no persistent cache
    EAHRL_COMPILE_CACHE=/some/dir      that folder

:func:`enable_compile_cache` writes the choice into JAX's own environment variables, which
JAX reads when it is imported: the CLI sets it at startup without importing JAX (``--help``
stays fast), and the processes a command starts (``eahrl reproduce --jobs``) inherit it. If
JAX is already imported, ``jax.config`` is updated too; a process that has already compiled
something keeps the folder it started with (JAX opens its cache once).

Only programs that took at least :data:`MIN_COMPILE_TIME_S` to compile are written: every
training program and evaluation rollout is above it, and the many small helpers that compile
in milliseconds would only fill the folder. The folder has no size bound: JAX's bound
(``jax_compilation_cache_max_size``) fails the writes into a folder that a process without
the bound has written to (it wants an access-time file beside each entry), as the tests and
plain JAX scripts do. Evaluations take the actor's weights as an argument, so one entry
serves every evaluation of an agent of that shape; deleting the folder is always safe.

An entry that cannot be read back (cut short when the disk filled up, or by a file-size limit)
is deleted where JAX reads it, so the program is compiled once more and written whole, instead
of JAX warning about it and compiling it again on every run; a write that fails is removed
too, and leaves no warning (the cache is only a saving). This wraps JAX's private cache
object (:func:`repair_unreadable_entries`); where JAX's internals differ, nothing is wrapped
and JAX behaves as it does by itself.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import os
import sys
from collections.abc import Callable, Mapping
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

ENV = "EAHRL_COMPILE_CACHE"
MIN_COMPILE_TIME_S = 0.5
OFF = ("0", "off", "false", "no")
ON = ("", "1", "on", "true", "yes")
JAX_CACHE_MODULE = "jax._src.compilation_cache"
ENTRY_SUFFIX = "-cache"  # jax._src.lru_cache: entry KEY is the file KEY-cache


def compile_cache_dir(environ: Mapping[str, str] | None = None) -> Path | None:
    """The folder the cache goes to under ``environ`` (default: this process's); None: off."""
    env = os.environ if environ is None else environ
    choice = env.get(ENV, "").strip()
    if choice.lower() in OFF:
        return None
    if choice.lower() not in ON:
        return Path(choice).expanduser()
    if env.get("JAX_COMPILATION_CACHE_DIR"):  # the user's own JAX setting (the test suite's)
        return Path(env["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    xdg = env.get("XDG_CACHE_HOME", "")
    # the XDG spec: a relative XDG_CACHE_HOME is invalid and must be ignored
    base = Path(xdg) if xdg and Path(xdg).is_absolute() else Path.home() / ".cache"
    return base / "eahrl" / "jax"


def enable_compile_cache() -> Path | None:
    """Turn the cache on in :func:`compile_cache_dir`'s folder (or off); returns the folder."""
    path = compile_cache_dir()
    if path is None:
        os.environ["JAX_ENABLE_COMPILATION_CACHE"] = "false"
        updates = {"jax_enable_compilation_cache": False}
    else:
        path = path.absolute()
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
        # a value the user gave JAX directly is kept
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
                              str(MIN_COMPILE_TIME_S))
        updates = {"jax_compilation_cache_dir": str(path),
                   "jax_persistent_cache_min_compile_time_secs":
                       float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])}
    jax = sys.modules.get("jax")
    if jax is not None:
        for name, value in updates.items():
            jax.config.update(name, value)
    if path is not None:
        repair_unreadable_entries()
    return path


# --- unreadable entries -----------------------------------------------------------------------


class RepairingCache:
    """JAX's file cache, but an entry that does not decompress is deleted and read as missing
    (JAX then compiles the program and writes the entry anew: its own cache never replaces a
    file that exists), and a write that fails deletes what it left."""

    def __init__(self, base, decompress: Callable[[bytes], bytes]) -> None:
        self._base = base
        self._decompress = decompress

    def __getattr__(self, name: str):  # everything else is the wrapped cache's
        if name == "_base" or name.startswith("__"):  # not set yet (a copy being made)
            raise AttributeError(name)
        return getattr(self._base, name)

    def _entry(self, key: str) -> Path | None:
        folder = getattr(self._base, "_path", None)
        return None if folder is None else Path(str(folder)) / f"{key}{ENTRY_SUFFIX}"

    def _drop(self, key: str) -> None:
        entry = self._entry(key)
        if entry is not None:
            with contextlib.suppress(OSError):
                entry.unlink(missing_ok=True)

    def get(self, key: str) -> bytes | None:
        value = self._base.get(key)
        if value is None:
            return None
        try:
            self._decompress(value)
        except Exception:  # zstd and zlib raise their own error types
            self._drop(key)
            return None
        return value

    def put(self, key: str, value: bytes) -> None:
        try:
            self._base.put(key, value)
        except OSError:
            self._drop(key)


def _wrap_caches(module: ModuleType) -> bool:
    """Make ``module`` (JAX's compilation-cache module) hand out :class:`RepairingCache`s;
    False, changing nothing, where it is not the module this was written against."""
    make = getattr(module, "get_file_cache", None)
    decompress = getattr(module, "decompress_executable", None)
    if not callable(make) or not callable(decompress) or not hasattr(module, "_cache"):
        return False
    if getattr(make, "repairs_entries", False):
        return True

    def get_file_cache(path: str):
        made = make(path)
        if not isinstance(made, tuple) or len(made) != 2:
            return made
        return RepairingCache(made[0], decompress), made[1]

    get_file_cache.repairs_entries = True
    module.get_file_cache = get_file_cache
    if module._cache is not None and not isinstance(module._cache, RepairingCache):
        module._cache = RepairingCache(module._cache, decompress)
    return True


class _WrapOnImport(importlib.abc.MetaPathFinder):
    """Wraps JAX's cache module as soon as it is imported: the CLI turns the cache on before
    it imports JAX (so that ``--help`` stays fast), and JAX opens its cache at the first
    compilation."""

    def find_spec(self, name: str, path, target=None) -> ModuleSpec | None:
        if name != JAX_CACHE_MODULE:
            return None
        with contextlib.suppress(ValueError):
            sys.meta_path.remove(self)  # once: the module is imported once
        try:
            spec = _spec_without_me(name, path, target)
            run = spec.loader.exec_module
        except Exception:  # an import system unlike CPython's: JAX imports as it would
            return None

        def exec_module(module: ModuleType) -> None:
            run(module)
            if module.__name__ == JAX_CACHE_MODULE:
                with contextlib.suppress(Exception):  # never the reason JAX fails to import
                    _wrap_caches(module)

        spec.loader.exec_module = exec_module
        return spec


def _spec_without_me(name: str, path, target) -> ModuleSpec:
    for finder in sys.meta_path:
        find = getattr(finder, "find_spec", None)
        spec = None if find is None else find(name, path, target)
        if spec is not None:
            return spec
    raise ImportError(name)


def repair_unreadable_entries() -> bool:
    """Delete unreadable cache entries where JAX reads them (see the module docstring): now if
    JAX is imported, else when it is; True when in place now."""
    module = sys.modules.get(JAX_CACHE_MODULE)
    if module is not None:
        return _wrap_caches(module)
    if not any(isinstance(f, _WrapOnImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _WrapOnImport())
    return False
