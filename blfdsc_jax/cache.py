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

import contextlib
import hashlib
import logging
import os
import platform
import threading
from typing import Callable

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


COMPILE_NOTICE_S = 1.0
"""A compile is said (:func:`compile_notice`) once it has run this long.  Every run, warm ones too,
compiles a few tiny programs the cache does not keep (dtype conversions, the initial-pitch check:
0.01-0.1 s each, under :data:`MIN_COMPILE_S`); the rollout programs a cold run compiles take
2-30 s; and a warm run's loads from the cache are not compiles at all."""
_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"  # jax._src.dispatch.BACKEND_COMPILE_EVENT
_MISS = "PERSISTENT COMPILATION CACHE MISS"  # jax._src.compiler.log_persistent_cache_miss


_WAIT_LISTENERS: list = []
"""Called (no arguments) when this process starts waiting for another compiling the same program."""


def waiting() -> None:
    """This process waits for another one compiling the program it needs
    (:mod:`blfdsc_jax.sim.store`'s compile lock): told to every :func:`compile_notice` running."""
    for listener in list(_WAIT_LISTENERS):
        listener()


@contextlib.contextmanager
def compile_notice(say: Callable[[], None], after_s: float = COMPILE_NOTICE_S):
    """While the block runs, call ``say()`` (once, from a timer thread) when XLA has been compiling
    one program for ``after_s`` seconds: a program the persistent cache did not hold, or any program
    with the cache off; or when it has waited that long for another process compiling the program
    it needs (:func:`waiting`).  Loading a program from the cache never calls it.

    JAX tells when a compile ends (its duration event) and when it starts (a scalar event, for
    loads from the cache too); which of them compile is in its compiler's log record of a cache
    miss (emitted at DEBUG level just before it compiles), read here by a filter on that logger
    that passes every other record on exactly as before.  Without those hooks (another JAX) it
    calls ``say()`` at once, as a notice that the run may compile."""
    try:
        from jax import monitoring
    except ImportError:  # pragma: no cover
        monitoring = None
    hooks = ("register_scalar_listener", "unregister_scalar_listener", "register_event_duration_secs_listener",
             "unregister_event_duration_listener")
    if monitoring is None or not all(hasattr(monitoring, h) for h in hooks):
        say()
        yield
        return
    lock, state = threading.Lock(), {"timer": None, "said": False}
    cached = directory() is not None

    def fire():
        with lock:
            if state["said"]:
                return
            state["said"] = True
        say()

    def start():  # a compile begins: say it if it is still running after after_s
        with lock:
            if state["said"] or state["timer"] is not None:
                return
            timer = state["timer"] = threading.Timer(after_s, fire)
        timer.daemon = True
        timer.start()  # outside the lock, which fire() takes (a cancel before the start still holds)

    def stop():
        with lock:
            if state["timer"] is not None:
                state["timer"].cancel()
                state["timer"] = None

    def on_scalar(event, value, **kwargs):
        if event == _COMPILE_EVENT and not cached:  # with the cache off every start is a compile
            start()

    def on_duration(event, duration, **kwargs):
        if event == _COMPILE_EVENT:
            stop()

    logger = logging.getLogger("jax._src.compiler")
    level = logger.getEffectiveLevel()

    class _Misses(logging.Filter):
        def filter(self, record):
            if record.getMessage().startswith(_MISS):
                start()
            return record.levelno >= level  # what the logger let through before

    misses = _Misses()
    own_level = logger.level
    logger.addFilter(misses)
    logger.setLevel(min(level, logging.DEBUG))
    monitoring.register_scalar_listener(on_scalar)
    monitoring.register_event_duration_secs_listener(on_duration)
    _WAIT_LISTENERS.append(start)  # the wait ends with the load from the cache: its duration stops it
    try:
        yield
    finally:
        _WAIT_LISTENERS.remove(start)
        monitoring.unregister_scalar_listener(on_scalar)
        monitoring.unregister_event_duration_listener(on_duration)
        logger.removeFilter(misses)
        logger.setLevel(own_level)
        stop()
