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
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path

ENV = "EAHRL_COMPILE_CACHE"
MIN_COMPILE_TIME_S = 0.5
OFF = ("0", "off", "false", "no")
ON = ("", "1", "on", "true", "yes")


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
    return path
