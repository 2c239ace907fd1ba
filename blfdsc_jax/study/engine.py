"""The sweep engine: a study's grid → chunks → one compiled vmapped call each → results.nc.

Cells are flattened, split into chunks of ``chunk`` lanes (the last padded), and each chunk runs
through the same compiled program (:func:`blfdsc_jax.sim.schemes.compiled`).  Completed chunks are
persisted atomically under ``OUT/chunks``; rerunning the same study resumes, and the assembled
dataset (:mod:`blfdsc_jax.study.dataset`) is bit-identical to an uninterrupted run.  Several
processes (``jax.distributed``) may share one output directory, each running its share of chunks.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time
from typing import Mapping

import numpy as np

from ..sim import rollout as R
from ..sim.devices import lane_devices
from .dataset import assemble
from .progress import Progress, cells_speed, lane_steps_speed
from .spec import Study, StudyError, check_study, grid_values, invalid_reasons


def _atomic_npz(path: str, arrays: Mapping[str, np.ndarray]) -> None:
    tmp = f"{path}.tmp{os.getpid()}"  # per process: several may share the directory (jax.distributed)
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _atomic_text(path: str, text: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


OUR_FILES = ("study.json", "results.nc", "chunks", "heatmaps", "README.txt", "order.npy")


def prepare_out_dir(st: Study, out_dir: str, force: bool) -> str:
    """Create or reuse the output directory; refuse another study's directory unless ``force``."""
    fp = json.dumps(st.config_json(), sort_keys=True)
    path = os.path.join(out_dir, "study.json")
    if os.path.isdir(out_dir) and os.listdir(out_dir):
        existing = None
        if os.path.exists(path):
            with open(path) as fh:
                try:
                    existing = json.dumps(json.load(fh)["config"], sort_keys=True)
                except (ValueError, KeyError):
                    existing = None
        if existing != fp:
            if not force:
                what = "a different study" if existing is not None else "files that are not a blfdsc sweep"
                raise StudyError(f"output directory {out_dir!r} holds {what}; use --force to overwrite it "
                                 "or --out to choose another")
            for name in os.listdir(out_dir):
                full = os.path.join(out_dir, name)
                if os.path.isdir(full) and not os.path.islink(full):
                    shutil.rmtree(full)
                else:
                    os.remove(full)
    os.makedirs(os.path.join(out_dir, "chunks"), exist_ok=True)
    if not os.path.exists(path):
        _atomic_text(path, json.dumps({"config": st.config_json(), "name": st.name, "title": st.title,
                                       "fingerprint": hashlib.sha256(fp.encode()).hexdigest()}, indent=1))
    return fp


def cell_order(st: Study, flat, cfg, out_dir: str) -> np.ndarray:
    """The order in which cells are packed into chunks: the grid's (C order) with a fixed ``dt``;
    with ``dt = "auto"`` the cells sorted by their stable step at t = 0 (largest first), so that
    a chunk, which shares one time grid, holds lanes that need about the same step.  Saved as
    ``order.npy`` (resuming reuses it)."""
    n = st.n_cells
    if not cfg.auto:
        return np.arange(n)
    path = os.path.join(out_dir, "order.npy")
    if os.path.exists(path):
        order = np.load(path)
        if order.shape == (n,):
            return order
    h0 = R.initial_stable_step(flat, st.reference, st.dtype)
    order = np.argsort(-np.where(np.isfinite(h0), h0, -np.inf), kind="stable")
    tmp = f"{path}.tmp{os.getpid()}.npy"
    np.save(tmp, order)
    os.replace(tmp, path)
    return order


def run_study(st: Study, out_dir: str, *, force: bool = False, progress: bool = True, heatmaps: bool = True,
              stream=None, devices=None, process_index: int | None = None, process_count: int | None = None,
              wait_timeout_s: float | None = None):
    """Run (or resume) a study into ``out_dir``; returns the xarray Dataset (also in results.nc).

    Each chunk's lanes are split over ``devices`` (default: every local device, see
    :func:`blfdsc_jax.sim.rollout.run_flat`).  With several JAX processes (``jax.distributed``; or
    ``process_index``/``process_count`` given) sharing ``out_dir`` on one filesystem, process i
    runs the chunks c with c mod count = i, then waits (at most ``wait_timeout_s``, default for
    ever) for the others' chunk files; process 0 writes results.nc and the heatmaps, the others
    return the same dataset without writing.
    """
    import jax

    pi = jax.process_index() if process_index is None else int(process_index)
    pc = jax.process_count() if process_count is None else int(process_count)
    if not 0 <= pi < pc:
        raise StudyError(f"process_index must be in [0, {pc}), got {pi}")

    devs = lane_devices(devices)

    check_study(st)
    cfg = R.make_config(horizon=st.horizon, dt=st.dt, reference=st.reference, dtype=st.dtype,
                             check_every=st.check_every, dt_max=st.dt_max)
    flat = grid_values(st)
    reasons = invalid_reasons(st, flat)
    prepare_out_dir(st, out_dir, force)
    order = cell_order(st, flat, cfg, out_dir)
    n, C = st.n_cells, st.chunk
    n_chunks = math.ceil(n / C)
    lanes = min(C, n)
    chunk_dir = os.path.join(out_dir, "chunks")
    def chunk_path(c):
        return os.path.join(chunk_dir, f"chunk_{c:05d}.npz")

    todo = [c for c in range(n_chunks) if not os.path.exists(chunk_path(c)) and c % pc == pi]
    units = R.progress_units(cfg)  # progress units per chunk
    speed = cells_speed(lanes / units) if cfg.auto else lane_steps_speed(lanes * cfg.n_steps / units)
    bar = Progress(len(todo) * units, speed, enabled=progress, stream=stream)
    if progress and len(todo) < n_chunks:
        print(f"resuming: {n_chunks - len(todo)} of {n_chunks} chunks already done", file=stream or sys.stderr)
    kill_after = int(os.environ.get("BLFDSC_TEST_KILL_AFTER_CHUNKS", "0"))  # test hook: a real kill -9
    for j, c in enumerate(todo):
        lo, hi = c * C, min(n, (c + 1) * C)
        idx = np.arange(lo, lo + lanes)
        idx[idx >= hi] = lo  # pad the last chunk with copies of its first cell (results discarded)
        chunk_vals = {k: v[order[idx]] for k, v in flat.items()}

        def report(done_units, total_units, j=j, c=c):
            bar.update(j * units + done_units, note=f"chunk {c + 1}/{n_chunks} ({hi - lo} cells)")

        out, _ = R.run_flat(chunk_vals, cfg, progress=report, devices=devs)
        _atomic_npz(os.path.join(chunk_dir, f"chunk_{c:05d}.npz"), {k: v[: hi - lo] for k, v in out.items()})
        if kill_after and j + 1 >= kill_after:
            os.kill(os.getpid(), 9)
    if pc > 1:
        _wait_for_chunks([chunk_path(c) for c in range(n_chunks)], wait_timeout_s, progress, stream)
    ds = assemble(st, out_dir, flat, reasons, cfg, devs, order, write=pi == 0)
    if heatmaps and pi == 0:
        from . import heatmaps as H  # matplotlib only when drawing

        H.study_heatmaps(ds, os.path.join(out_dir, "heatmaps"), st)
    return ds


def _wait_for_chunks(paths, timeout_s, progress, stream):
    """Block until every chunk file exists (other processes of a distributed sweep write them)."""
    t0 = time.perf_counter()
    said = False
    while True:
        missing = [p for p in paths if not os.path.exists(p)]
        if not missing:
            return
        if timeout_s is not None and time.perf_counter() - t0 > timeout_s:
            raise StudyError(f"{len(missing)} chunk(s) from other processes did not appear within {timeout_s:g} s "
                             f"(first: {missing[0]})")
        if progress and not said:
            print(f"waiting for {len(missing)} chunk(s) from the other processes", file=stream or sys.stderr)
            said = True
        time.sleep(0.5)
