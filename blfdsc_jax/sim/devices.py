"""Which JAX devices the lanes of a rollout are spread over.

A rollout's lanes are independent, so the batch is split evenly over the local devices of the
default backend (:func:`lane_devices`), one ``shard_map`` shard each (:mod:`blfdsc_jax.sim.schemes`).
On a GPU machine that is every local GPU.  On a CPU, XLA runs one computation on one core, so a
2-core machine is used fully only as two *host devices*: :func:`use_cpu_devices` asks for them
(``jax_num_cpu_devices``) and must run before JAX executes anything.  ``import blfdsc_jax`` does
that itself (:func:`claim_cores`: one device per core this process may run on, unless
``BLFDSC_CPU_DEVICES`` says otherwise), so ``bj.rollout`` and ``bj.run_study`` use the whole
machine by default; where JAX was already running when the package was imported, the first rollout
warns once (:func:`warn_if_cores_idle`) and says how to get the cores.

Across several processes or hosts a sweep runs on a Dask cluster (:mod:`blfdsc_jax.study.cluster`):
each worker splits its chunks over its own local devices, one host device per core it is given.
"""

from __future__ import annotations

import os
import sys

import jax

import numpy as np

from ..model.params import ParameterError


def cpu_cores() -> int:
    """Cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def use_cpu_devices(n="auto") -> int:
    """Ask JAX for ``n`` CPU (host) devices; ``"auto"`` means :func:`cpu_cores`.  Returns the count
    JAX will use.

    Must run before the first JAX computation of the process (JAX fixes its devices then).  With
    ``"auto"`` it is a no-op when that moment has passed, or when ``XLA_FLAGS`` already sets
    ``--xla_force_host_platform_device_count``; an explicit ``n`` that cannot be honoured raises
    :class:`ParameterError`, as does a bad ``n``.  With ``n > 1`` it also sets
    ``OPENBLAS_NUM_THREADS=1`` unless the variable is set (each device is one core already).
    """
    auto = n == "auto"
    if auto:
        if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
            return jax.local_device_count("cpu")
        n = cpu_cores()
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError(f"devices must be a positive integer or 'auto', got {n!r}")
    if n > 1 and "OPENBLAS_NUM_THREADS" not in os.environ and "scipy.linalg" not in sys.modules:
        # The certificate's LAPACK calls (jaxlib -> scipy's OpenBLAS, loaded at the first one) run
        # inside each device's thread: letting OpenBLAS add its own threads oversubscribes the cores
        # (10-s paper case, 512 lanes, dt auto, 2 devices: 41 s with 2 OpenBLAS threads, 27.7 s with 1).
        os.environ["OPENBLAS_NUM_THREADS"] = "1"
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError as e:  # backends already initialised
        have = jax.local_device_count("cpu")
        if auto or have == n:
            return have
        raise ParameterError(f"devices: JAX already runs on {have} CPU device(s), cannot switch to {n}; "
                             "call use_cpu_devices before any JAX computation") from e
    return n


ENV = "BLFDSC_CPU_DEVICES"
"""Host devices ``import blfdsc_jax`` asks JAX for: ``auto`` (the default: one per core), a count
(``1`` keeps JAX's single CPU device, the opt-out), or ``off`` (leave JAX's settings alone)."""
_claim = {"late": False, "warned": False}


def claim_cores() -> int | None:
    """At ``import blfdsc_jax``: one host device per core (:func:`use_cpu_devices`), as the CLI does,
    unless :data:`ENV` says otherwise, or the device count was already chosen (``XLA_FLAGS``'
    ``--xla_force_host_platform_device_count``, or ``jax_num_cpu_devices`` set by the caller): then
    nothing changes.  Returns the count asked for, None where nothing was asked.  If JAX is already
    running (it fixed its devices before this import), nothing can change: the first rollout on
    fewer devices than cores then warns (:func:`warn_if_cores_idle`)."""
    want = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if want == "off" or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    if jax.config.jax_num_cpu_devices != -1:  # the caller chose already
        return None
    if want == "auto":
        n = cpu_cores()
    else:
        try:
            n = int(want)
        except ValueError:
            n = 0
        if n < 1:
            import warnings

            warnings.warn(f"blfdsc_jax: {ENV}={want!r} is not 'auto', 'off' or a positive integer; "
                          "leaving JAX's CPU devices as they are", stacklevel=3)
            return None
    if n == 1:
        return 1  # JAX's own default: nothing to ask
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # JAX is running already: its devices are fixed
        _claim["late"] = True
        return None
    if n > 1 and "OPENBLAS_NUM_THREADS" not in os.environ and "scipy.linalg" not in sys.modules:
        os.environ["OPENBLAS_NUM_THREADS"] = "1"  # as use_cpu_devices: each device is one core already
    return n


def warn_if_cores_idle(devs) -> None:
    """Once per process: a warning when lanes run on fewer CPU devices than cores because JAX was
    running before ``import blfdsc_jax`` (:func:`claim_cores` could not ask for the cores)."""
    if not _claim["late"] or _claim["warned"] or not devs or devs[0].platform != "cpu":
        return
    cores = cpu_cores()
    if len(devs) >= cores:
        return
    import warnings

    _claim["warned"] = True
    warnings.warn(f"blfdsc_jax: lanes run on {len(devs)} CPU device(s) of {cores} cores: JAX was already running "
                  "when blfdsc_jax was imported; import blfdsc_jax (or call blfdsc_jax.use_cpu_devices()) before "
                  f"any JAX computation to use every core, or set {ENV}=1 to keep one device quietly",
                  stacklevel=4)  # the caller of bj.rollout


def lane_devices(n=None) -> tuple:
    """The devices to split lanes over: ``n`` itself when it is a sequence of devices, else the
    first ``n`` (default: all) local devices of the default backend."""
    if n is not None and not isinstance(n, int):
        return tuple(n)
    devs = tuple(jax.local_devices())
    if n is None:
        return devs
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= len(devs):
        raise ParameterError(f"devices must be an integer from 1 to {len(devs)} (local devices), got {n!r}")
    return devs[:n]


def mesh(devices):
    """A one-axis device mesh named ``lanes``."""
    from jax.sharding import Mesh

    return Mesh(np.array(devices), ("lanes",))


def lane_sharding(devices):
    """The sharding of a lane-major array split over ``devices`` (leading axis)."""
    from jax.sharding import NamedSharding, PartitionSpec as PS

    return NamedSharding(mesh(devices), PS("lanes"))


MIN_LANES_PER_DEVICE = 8
"""A second device is used only when each gets at least this many lanes: a step of a few lanes is
dispatch-bound (17.1, 21.3, 19.4, 24.6 µs per step for 1, 2, 4, 8 lanes, measured on the paper
case), so splitting a small batch buys little and costs a second compilation."""
BUCKET_POW2_UP_TO = 1024
"""Lanes per device are padded to a power of two up to this, to a multiple of it above: a few
program sizes serve every batch (one compilation each, then the persistent cache).  A single lane
is not padded: it runs 44% faster per step than 8 lanes (17.1 vs 24.6 µs, paper case, measured)."""
BUCKET_MIN = 8
"""Smallest padded batch: 2 to 8 lanes all run as 8, one compiled program instead of three (each
8-20 s to compile cold); a step of so few lanes is dispatch-bound, 2 lanes cost 0.87x of 8."""


def bucket(n: int) -> int:
    """The padded lane count of a device for ``n`` lanes (see :data:`BUCKET_POW2_UP_TO`,
    :data:`BUCKET_MIN`)."""
    n = max(1, int(n))
    if n == 1:
        return 1
    if n <= BUCKET_MIN:
        return BUCKET_MIN
    if n <= BUCKET_POW2_UP_TO:
        return 1 << (n - 1).bit_length()
    return -(-n // BUCKET_POW2_UP_TO) * BUCKET_POW2_UP_TO


def split_plan(n_lanes: int, n_devices: int) -> tuple[int, int]:
    """(devices used, lanes per device) for ``n_lanes`` lanes on up to ``n_devices`` devices.

    Padding changes a lane's numbers by round-off only (XLA vectorises a lane axis of 4 differently
    from one of 512: ~1e-15 of each quantity; ``tests/test_rollout.py`` holds them to 1e-12).
    """
    used = max(1, min(n_devices, n_lanes // MIN_LANES_PER_DEVICE))
    return used, bucket(-(-n_lanes // used))
