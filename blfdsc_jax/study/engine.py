"""The sweep engine: a study's grid → chunks → one compiled vmapped call each → results.nc.

Cells are flattened, split into chunks of ``chunk`` lanes (the last padded), and each chunk runs
through the same compiled program (:func:`blfdsc_jax.sim.schemes.compiled`).  The output directory
is claimed first (:mod:`.outdir`: ``study.json`` written atomically before anything else; every
file written there is recorded with its sha256 in ``manifest.json``, all that ``--force`` may
delete), then completed chunks are persisted atomically under ``OUT/chunks`` with a checksum and
the identity of what computed them (:mod:`.chunks`).  Rerunning the same study resumes: a chunk that is missing,
unreadable, damaged or computed by other code is recomputed (one warning line each), so the
assembled dataset (:mod:`.dataset`) is bit-identical to an uninterrupted run.  With a ``cluster``
(:mod:`.cluster`) the chunks are the tasks of a Dask cluster instead: the workers compute, this
process alone writes, so all of the above holds unchanged.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..provenance import identity
from ..sim import rollout as R
from ..sim.devices import lane_devices
from . import cluster as C
from .chunks import ChunkStore
from .dataset import assemble
from .outdir import API, Layout, Manifest, Options, OutDirError, claim, read_marker
from .progress import Progress, cells_speed, lane_steps_speed
from .spec import Study, StudyError, check_cells, check_study, grid_values, invalid_reasons, resume_difference



def _sweep_writes(rel: str, marker) -> bool:
    """The exact names a sweep writes: results.nc, order.npy, chunks/chunk_NNNNN.npz, and in
    heatmaps/ the default figures of the directory's axes (its ``[[heatmap]]`` entries are not in
    study.json, so their files cannot be told from yours or ``blfdsc plot``'s)."""
    if rel in ("results.nc", "order.npy"):
        return True
    folder, _, name = rel.partition("/")
    if folder == "chunks":
        return re.fullmatch(r"chunk_\d{5}\.npz", name) is not None
    if folder == "heatmaps":
        axes = (marker.get("config") or {}).get("axes") if isinstance(marker, dict) else None
        return name in _default_heatmaps(json.dumps(axes))
    return False


@functools.lru_cache(maxsize=16)
def _default_heatmaps(axes_json: str) -> frozenset:
    from .views import PlotError, study_plots

    try:
        axes = {a["name"]: np.asarray(a["values"], float) for a in json.loads(axes_json) or ()}
        return frozenset(name for name, _ in study_plots([], axes))
    except (PlotError, KeyError, TypeError, ValueError):
        return frozenset()


SWEEP_LAYOUT = Layout("sweep", "study.json", files=("results.nc", "order.npy"),
                      dirs={"chunks": ("chunk_NNNNN.npz",), "heatmaps": ("*.png",), "plots": ("*.png",)},
                      manifest="manifest.json",
                      writes=_sweep_writes, resume=resume_difference, rewrites=("results.nc",))
"""Everything a sweep writes into its output directory: ``--force`` removes the files it recorded in
manifest.json (in a directory older than that record: the exact names of :func:`_sweep_writes`).
A resume compares the studies by their values (:func:`blfdsc_jax.study.spec.resume_difference`)
and never writes results.nc over a file it did not record."""


@dataclass
class Plan:
    """A checked study, ready to run: its simulation config, flat grid and per-cell invalid reasons."""

    cfg: object
    flat: dict
    reasons: np.ndarray


@dataclass
class RunReport:
    """What a run did with the chunks: reused as they were, computed, and rejected (chunk, why)."""

    chunks: int = 0
    reused: int = 0
    computed: int = 0
    rejected: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)
    """Wall seconds by phase: plan (checks, grid; with a cluster spec also starting or joining it),
    chunks (load or compute; the first computed chunk includes the compile or the cache load), write
    (results.nc), heatmaps."""
    tasks: list = field(default_factory=list)
    """On a cluster, per chunk computed there: its ``meta`` (:meth:`.cluster.Pool.run`: worker,
    devices, seconds on the worker, whether the worker built the program first) with ``chunk``."""


def plan_study(st: Study) -> Plan:
    """Every check a study must pass before anything is written, including that some cell is valid."""
    check_study(st)
    cfg = st.sim_config()
    flat = grid_values(st)
    reasons = invalid_reasons(st, flat)
    check_cells(st, flat, reasons)
    return Plan(cfg, flat, reasons)


@dataclass(frozen=True)
class Claim:
    """An output directory claimed for a study (:func:`claim_out_dir`)."""

    fingerprint: str
    """The study's identity in its chunk files: the directory's own on a resume."""
    chunk: int
    """Lanes per chunk the run uses: on a resume the directory's, so its chunk files are reused."""
    resumed: bool


def claim_out_dir(st: Study, out_dir: str, force: bool, options: Options = API) -> Claim:
    """Claim ``out_dir`` for ``st`` (:func:`blfdsc_jax.study.outdir.claim`).  A directory holding
    the same study is resumed, compared by the values that determine the numbers
    (:func:`blfdsc_jax.study.spec.resume_difference`): the axes' values, not how they were written,
    and a chunk of another size where the numbers do not depend on it; the resume then keeps the
    directory's chunk and its fingerprint (what its chunk files carry).  ``options``: how the
    messages name ``force`` (:data:`~.outdir.API`, :data:`~.outdir.CLI`)."""
    config = st.config_json()
    fp = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
    try:
        created = claim(out_dir, SWEEP_LAYOUT, {"config": config, "name": st.name, "title": st.title,
                                                "fingerprint": fp}, force=force, options=options)
        marker = None if created else read_marker(out_dir, SWEEP_LAYOUT, options)
    except OutDirError as e:
        raise StudyError(str(e)) from None
    if marker is None:
        return Claim(fp, st.chunk, resumed=False)
    return Claim(str(marker.get("fingerprint", fp)), int(marker["config"].get("chunk", st.chunk)), resumed=True)


def chunk_note(st: Study, claimed: Claim) -> str:
    """The line saying that a resume keeps the directory's chunk ('' when it is the one asked for)."""
    if claimed.chunk == st.chunk:
        return ""
    return (f"note: resuming with the directory's chunk of {claimed.chunk} lanes, not {st.chunk}: this study's "
            "numbers do not depend on the chunk, and its chunk files are reused as they are")


def cell_order(st: Study, plan: Plan, out_dir: str, manifest: Manifest | None = None) -> np.ndarray:
    """The order in which cells are packed into chunks: the grid's (C order) with a fixed ``dt``;
    with ``dt = "auto"`` the cells sorted by their stable step at t = 0 (largest first), so that
    a chunk, which shares one time grid, holds lanes that need about the same step.  Saved as
    ``order.npy`` (resuming reuses it; an unreadable one is recomputed, and every chunk records
    the cells it holds, so a changed order can never mix cells), recorded in ``manifest`` (default:
    the directory's)."""
    n = st.n_cells
    if not plan.cfg.auto or plan.cfg.stiff:  # the stiff scheme's lanes step on their own
        return np.arange(n)
    path = os.path.join(out_dir, "order.npy")
    try:
        order = np.load(path, allow_pickle=False)
        if order.shape == (n,) and np.array_equal(np.sort(order), np.arange(n)):
            return order
    except Exception:  # noqa: BLE001 - missing or unreadable: recompute (deterministic)
        pass
    h0 = R.initial_stable_step(plan.flat, st.reference, st.dtype)
    order = np.argsort(-np.where(np.isfinite(h0), h0, -np.inf), kind="stable")
    buf = io.BytesIO()
    np.save(buf, order)
    (manifest or Manifest(out_dir, SWEEP_LAYOUT)).write(path, buf.getvalue())
    return order


def run_study(st: Study, out_dir: str, *, force: bool = False, progress: bool = True, heatmaps: bool = True,
              stream=None, devices=None, cluster=None, plan: Plan | None = None, report: RunReport | None = None,
              claimed: Claim | None = None, options: Options = API):
    """Run (or resume) a study into ``out_dir``; returns the xarray Dataset (also in results.nc).

    Each chunk's lanes are split over ``devices`` (default: every local device, see
    :func:`blfdsc_jax.sim.rollout.run_flat`).  ``cluster``: run the chunks as the tasks of a Dask
    cluster instead (:mod:`.cluster`: ``"local:N"``, ``"tcp://HOST:PORT"``, a scheduler file, or a
    ``distributed.Client``); the workers choose their own devices, and this process alone writes
    the chunk files and results.nc, identical to an in-process run's.  ``plan``: the result of
    :func:`plan_study` if the caller already has it; ``report``: a :class:`RunReport` to fill;
    ``claimed``: the result of :func:`claim_out_dir` if the caller already claimed ``out_dir``
    (``force`` and ``options`` are then not used).  A resume runs with the directory's chunk
    (:class:`Claim`), said on ``stream`` with ``progress``.
    """
    report = report if report is not None else RunReport()
    t = time.perf_counter()
    plan = plan or plan_study(st)
    if cluster is not None and devices is not None:
        raise StudyError("devices: with a cluster each worker splits its chunks over the cores it is given; "
                         "leave devices unset")
    with C.session(cluster) as pool:  # started or joined before anything is written
        if pool is not None and progress and isinstance(cluster, str):
            print(f"cluster: {pool.describe()}", file=stream or sys.stderr, flush=True)
        devs = lane_devices(devices) if pool is None else None
        ident = identity(st.dtype, devs[0]) if pool is None else pool.identity(st.dtype)
        claimed = claimed or claim_out_dir(st, out_dir, force, options)
        if claimed.chunk != st.chunk:
            if progress:
                print(chunk_note(st, claimed), file=stream or sys.stderr)
            st = dataclasses.replace(st, chunk=claimed.chunk)  # the caller's study is left as it was
        manifest = Manifest(out_dir, SWEEP_LAYOUT, options)  # every file written below is recorded there
        try:
            order = cell_order(st, plan, out_dir, manifest)
        except OutDirError as e:  # an order.npy there that blfdsc did not write
            raise StudyError(str(e)) from None
        store = ChunkStore(os.path.join(out_dir, "chunks"), ident, claimed.fingerprint, manifest)
        os.makedirs(store.dir, exist_ok=True)
        runner = _Chunks(st, plan, store, order, devs, progress, stream, report, pool)
        if progress and pool is not None and not claimed.resumed:
            idle = C.idle_note(len(pool.workers()), runner.n, st.n_cells, st.chunk)
            if idle:
                print(idle, file=stream or sys.stderr, flush=True)
        t = _lap(report, "plan", t)
        parts = runner.run(list(range(runner.n)), announce=True)
        t = _lap(report, "chunks", t)
        device = None if pool is None else pool.device_text(st.dtype)
    try:  # results.nc and the heatmaps are written only over the files blfdsc recorded (Manifest.write)
        ds = assemble(st, out_dir, [parts[c] for c in range(runner.n)], plan.cfg, plan.flat, devs, order,
                      identity=store.identity, record=manifest, device=device)
        t = _lap(report, "write", t)
        if heatmaps and st.sample is not None:  # a sampled study's figures (and its grid's maps)
            from . import mc_plots

            mc_plots.study_figures(ds, out_dir, st, write=manifest.write)
            _lap(report, "heatmaps", t)
        elif heatmaps:
            from . import heatmaps as H  # matplotlib only when drawing

            H.study_heatmaps(ds, os.path.join(out_dir, "heatmaps"), st, write=manifest.write)
            _lap(report, "heatmaps", t)
    except OutDirError as e:
        raise StudyError(str(e)) from None
    return ds


def _lap(report: RunReport, phase: str, t0: float) -> float:
    now = time.perf_counter()
    report.seconds[phase] = report.seconds.get(phase, 0.0) + now - t0
    return now


@dataclass
class _Chunks:
    """Loading (verified) or computing a study's chunks."""

    st: Study
    plan: Plan
    store: ChunkStore
    order: np.ndarray
    devs: tuple
    progress: bool
    stream: object
    report: RunReport
    pool: object = None  # a cluster's Pool: the chunks are computed there

    @property
    def n(self) -> int:
        return math.ceil(self.st.n_cells / self.st.chunk)

    def cells(self, c: int) -> np.ndarray:
        """Grid cells of chunk ``c``, in packing order."""
        return self.order[c * self.st.chunk: min(self.st.n_cells, (c + 1) * self.st.chunk)]

    def run(self, chunks, announce: bool = False) -> dict[int, dict]:
        """Chunk → arrays for ``chunks``: sound files reused, the others computed and saved."""
        out, todo = {}, []
        err = self.stream or sys.stderr
        self.report.chunks += len(chunks)
        for c in chunks:
            arrays, why = self.store.load(c, self.cells(c))
            if arrays is not None:
                out[c] = arrays
                continue
            if why != "missing":
                print(f"blfdsc: warning: chunk {c + 1}/{self.n} ({self.store.path(c)}) {why}; recomputing it", file=err)
                self.report.rejected.append((c, why))
            todo.append((c, why))
        self.report.reused += len(out)
        if announce and self.progress and out:
            print(f"resuming: {len(out)} of {self.n} chunks already done", file=err)
        cfg = self.plan.cfg
        units = R.progress_units(cfg)
        lanes = min(self.st.chunk, self.st.n_cells)
        speed = cells_speed(lanes / units) if cfg.auto or cfg.stiff else lane_steps_speed(lanes * cfg.n_steps / units)
        if self.pool is not None:  # the bar counts whole chunks there
            self._on_cluster(todo, out, lambda chunks_per_s: speed(chunks_per_s * units))
            return out
        bar = Progress(len(todo) * units, speed, enabled=self.progress and bool(todo), stream=self.stream)
        kill_after = int(os.environ.get("BLFDSC_TEST_KILL_AFTER_CHUNKS", "0"))  # test hook: a real kill -9
        for j, (c, why) in enumerate(todo):
            if why == "missing" and self.store.exists(c):  # another process of the same sweep finished it
                arrays, _ = self.store.load(c, self.cells(c))
                if arrays is not None:
                    out[c] = arrays
                    self.report.reused += 1
                    continue

            def on_progress(done, total, j=j, c=c):
                bar.update(j * units + done, note=f"chunk {c + 1}/{self.n} ({len(self.cells(c))} cells)")

            out[c] = self.compute(c, on_progress)
            self.report.computed += 1
            if kill_after and j + 1 >= kill_after:
                os.kill(os.getpid(), 9)
        bar.close()
        return out

    def _on_cluster(self, todo, out: dict, speed) -> None:
        """Compute the chunks ``todo`` as the cluster's tasks, saving each here as it arrives; the
        bar advances a chunk at a time, in the order they complete."""
        bar = Progress(len(todo), speed, enabled=self.progress and bool(todo), stream=self.stream, average=True)

        def on_result(c, arrays, meta):
            cells = self.cells(c)
            out[c] = {k: v[: len(cells)] for k, v in arrays.items()}
            self.store.save(c, cells, out[c])
            self.report.computed += 1
            self.report.tasks.append({"chunk": c, **{k: v for k, v in meta.items() if k != "identity"}})
            # in the order they complete: "chunk 1/4" at 100 % read as one of four done
            bar.update(len(self.report.tasks), note=f"{len(self.report.tasks)}/{len(todo)} chunks done, chunk "
                                                    f"{c + 1} from {meta['worker']}")

        say = (lambda msg: print(msg, file=self.stream or sys.stderr, flush=True)) if self.progress else None
        try:
            self.pool.run(self.st, ((c, self.lanes(c)) for c, _ in todo), on_result, self.st.sensitivities, say=say)
        finally:
            bar.close()

    def lanes(self, c: int) -> dict:
        """The canonical arrays of chunk ``c``'s lanes: its cells, padded to the chunk's lane count
        with copies of its first cell (whose results are dropped)."""
        cells = self.cells(c)
        lanes = min(self.st.chunk, self.st.n_cells)
        idx = np.concatenate([cells, np.full(lanes - len(cells), cells[0])])
        return {k: v[idx] for k, v in self.plan.flat.items()}

    def compute(self, c: int, progress) -> dict:
        """Run chunk ``c`` (:meth:`lanes`) here and save it.  A study with ``sensitivities`` runs its
        chunks through the sensitivity program (the metrics and ``d_<metric>_d_<name>`` from one jvp
        per direction, on one device, progress per chunk)."""
        cells = self.cells(c)
        out = C.compute_lanes(self.lanes(c), self.plan.cfg, self.st.sensitivities, devices=self.devs,
                              progress=progress)
        arrays = {k: v[: len(cells)] for k, v in out.items()}
        self.store.save(c, cells, arrays)
        return arrays
