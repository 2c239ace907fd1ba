"""A sweep's chunk files: one ``.npz`` per chunk of cells, with a checksum and the identity of what
computed it, so that a resume never trusts a damaged file or mixes code versions.

Each file holds the chunk's metric arrays plus one metadata entry (``__blfdsc__``, JSON): the
format, the computing identity (:func:`blfdsc_jax.provenance.identity`: package version, source
hash, JAX/jaxlib, dtype, device kind), the study's fingerprint, the chunk number, a hash of the
grid cells it holds (in packing order) and a sha256 over the arrays (names, dtypes, shapes,
bytes).  :meth:`ChunkStore.load` returns the arrays only when all of these match; otherwise it
says why, and the engine recomputes the chunk.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from typing import Mapping

import numpy as np

from .outdir import atomic_write, differences

META = "__blfdsc__"
CHUNK_FORMAT = 1


def checksum(arrays: Mapping[str, np.ndarray]) -> str:
    """sha256 over the arrays' names, dtypes, shapes and bytes (sorted by name)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"{k}\0{a.dtype.str}\0{a.shape}\0".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def cells_hash(cells: np.ndarray) -> str:
    """Short hash of the grid-cell indices a chunk holds (in packing order)."""
    return hashlib.sha256(np.asarray(cells, dtype=np.int64).tobytes()).hexdigest()[:16]


class ChunkStore:
    """The chunk files of one sweep in ``chunk_dir``, expected to carry ``identity`` and ``study``;
    ``manifest``: the output directory's record of its files (:class:`~.outdir.Manifest`), where
    each chunk written is recorded."""

    def __init__(self, chunk_dir: str, identity: Mapping, study: str, manifest=None):
        self.dir, self.identity, self.study, self.manifest = chunk_dir, dict(identity), study, manifest

    def path(self, c: int) -> str:
        return os.path.join(self.dir, f"chunk_{c:05d}.npz")

    def exists(self, c: int) -> bool:
        return os.path.exists(self.path(c))

    def save(self, c: int, cells: np.ndarray, arrays: Mapping[str, np.ndarray]) -> None:
        """Write chunk ``c`` (grid cells ``cells``) atomically."""
        meta = {"format": CHUNK_FORMAT, "identity": self.identity, "study": self.study, "chunk": int(c),
                "cells": cells_hash(cells), "checksum": checksum(arrays)}
        buf = io.BytesIO()
        np.savez(buf, **arrays, **{META: np.array(json.dumps(meta, sort_keys=True))})
        atomic_write(self.path(c), buf.getvalue(), record=self.manifest)

    def load(self, c: int, cells: np.ndarray) -> tuple[dict | None, str]:
        """(arrays, "") for a sound chunk ``c`` holding ``cells``, else (None, why it cannot be used)."""
        try:
            with np.load(self.path(c), allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            return None, "missing"
        except Exception as e:  # noqa: BLE001 - any unreadable file (truncated zip, garbage, pickle) is recomputed
            return None, f"unreadable ({type(e).__name__})"
        if META not in arrays:
            return None, "has no checksum (written by an older blfdsc)"
        try:
            meta = json.loads(str(arrays.pop(META)))
        except ValueError:
            return None, "has unreadable metadata"
        if not isinstance(meta, dict) or meta.get("format") != CHUNK_FORMAT:
            return None, f"has chunk format {meta.get('format') if isinstance(meta, dict) else '?'}, not {CHUNK_FORMAT}"
        if meta.get("checksum") != checksum(arrays):
            return None, "fails its checksum (damaged)"
        if meta.get("identity") != self.identity:
            return None, f"was computed by other code ({differences(meta.get('identity'), self.identity)})"
        if meta.get("study") != self.study or meta.get("chunk") != c or meta.get("cells") != cells_hash(cells):
            return None, "holds other cells (another study or packing order)"
        return arrays, ""

