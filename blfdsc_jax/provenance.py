"""What computed a result: the package's version and a hash of its source files, and the JAX stack.

Imports nothing from the package (it is read by the sweep engine, the datasets and the benchmarks).
"""

from __future__ import annotations

import hashlib
import os

__version__ = "0.1.0"
"""The package version (pyproject.toml reads it from here)."""

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def source_hash(length: int = 16) -> str:
    """sha256 over every ``*.py`` file of the package (relative path and contents), hex prefix.

    Any edit of the model, a scheme or a metric changes it; comments and docstrings do too (a
    conservative identity: a resumed sweep recomputes rather than risk mixing two simulators).
    Not cached: reading the ~40 files takes about a millisecond, and a long-running process (the
    benchmark driver) must see an edit made while it runs.
    """
    h = hashlib.sha256()
    for root, dirs, files in os.walk(PACKAGE_DIR):
        dirs[:] = sorted(d for d in dirs if not d.startswith((".", "__pycache__")))
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(root, name)
                with open(path, "rb") as fh:
                    h.update(os.path.relpath(path, PACKAGE_DIR).encode() + b"\0" + fh.read() + b"\0")
    return h.hexdigest()[:length]


def identity(dtype: str, device=None) -> dict:
    """What computed a result, as a flat JSON-able dict: the package version and :func:`source_hash`,
    the JAX and jaxlib versions, the dtype and the device kind (``platform:device_kind`` of
    ``device``, default JAX's first local device).

    A sweep's chunk is reused on resume only if its identity equals the running one; the dataset
    records it in its attributes.  The device count is not part of it (it changes results by
    round-off only, ``blfdsc_jax.sim.rollout.run_flat``).
    """
    import jax
    import jaxlib

    if device is None:
        device = jax.local_devices()[0]
    return {"package_version": __version__, "source_hash": source_hash(), "jax_version": jax.__version__,
            "jaxlib_version": jaxlib.__version__, "dtype": str(dtype),
            "device_kind": f"{device.platform}:{getattr(device, 'device_kind', device.platform)}"}
