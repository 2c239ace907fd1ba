"""JAX's persistent compilation cache, on by default: a program compiled once is loaded, not
recompiled, by every later process (the CLI, a script, a test, each process of a sweep).

Where: ``$JAX_COMPILATION_CACHE_DIR`` when set (JAX's own variable), else
``$XDG_CACHE_HOME/blfdsc_jax/jax/<machine>`` (``~/.cache/blfdsc_jax/jax/<machine>``), where
``<machine>`` is a short hash of the CPU model and instruction-set flags: XLA compiles for the host's
instruction set, so a cache shared by different machines (a cluster's login and compute nodes) is
split instead of having its entries rejected.  ``BLFDSC_NO_CACHE=1`` turns it off.  Clearing it is
deleting that directory.  The cache is bounded (:data:`MAX_BYTES`, least recently used entries
evicted) and every read and write holds a file lock, so several processes may share it safely.

Imports nothing from the package; :mod:`blfdsc_jax` calls :func:`enable` when imported.
"""

from __future__ import annotations

import hashlib
import os
import platform

MAX_BYTES = 4 * 2 ** 30
"""Largest size of the cache directory (bytes); older entries are evicted beyond it."""
MIN_COMPILE_S = 0.2
"""Programs that compile faster than this are not worth a disk entry."""


def machine_key() -> str:
    """A short hash of what XLA's CPU code depends on: architecture, CPU model, ISA flags."""
    text = platform.machine() + platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("model name", "flags", "Features", "CPU part")):
                    text += line
                if line.strip() == "":  # the first processor is enough
                    break
    except OSError:
        pass
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def default_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "blfdsc_jax", "jax", machine_key())


def enable() -> str | None:
    """Switch the persistent cache on (unless ``BLFDSC_NO_CACHE=1``); returns its directory or None.

    Must run before JAX compiles anything in this process (it is called when :mod:`blfdsc_jax` is
    imported).  A directory the user already gave JAX (``JAX_COMPILATION_CACHE_DIR`` or
    ``jax.config``) is kept.
    """
    import jax

    if os.environ.get("BLFDSC_NO_CACHE", "").strip() not in ("", "0"):
        jax.config.update("jax_enable_compilation_cache", False)  # JAX_COMPILATION_CACHE_DIR would still enable it
        return None
    path = jax.config.jax_compilation_cache_dir or default_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:  # read-only home, say: run without the cache rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    try:
        import filelock  # noqa: F401  (JAX locks the cache with it when a size bound is set)
    except ImportError:
        return path
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return path


def directory() -> str | None:
    """The cache directory in use, or None when the cache is off."""
    import jax

    return jax.config.jax_compilation_cache_dir or None
