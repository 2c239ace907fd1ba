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
