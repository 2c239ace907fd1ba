"""Frontiers: for every cell of a grid, where along one parameter the run's outcome changes.

A grid answers "where" only to its spacing; a frontier is bracketed to a stated tolerance:

1. a coarse scan of ``scan`` values of the parameter in [lo, hi] for every cell of the other axes
   (batched rollouts);
2. every bracket where the outcome changes between neighbouring scan points whose runs are both
   valid and numerically resolved is bisected, all brackets of all cells together, one batched
   rollout per iteration, until it is at most ``tol · max(1, |value|)`` wide.

The runs go in chunks of ``chunk`` lanes at most (the study's setting), each padded to one lane
count, min(chunk, cells × scan), as a sweep's chunks are: one compiled program serves the scan and
every bisection iteration, and memory stays bounded however many cells there are.

A bracket with a numerically unresolved end is reported unresolved, never as a boundary (nor is one
whose bisection meets an unresolved run: it stops there); invalid configurations (the rules of
``blfdsc list params``) bound the search (no bracket ends on one or spans one), and the cells where
they did say so.  Every crossing the scan found is kept (a ``crossing`` dimension), not only the
first.  The state is saved after the scan and after every iteration, so an interrupted frontier
resumes where it stopped.

Outcomes (:func:`parse_outcome`): ``ok`` (status ok), a boolean metric (``blf_held``), or a
comparison (``rms_position_error<0.01``); several joined by ``,`` must all hold.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import math
import operator
import os
import re
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from ..model import params as P
from ..sim import rollout as R
from ..sim.config import STATUS
from .outdir import API, Layout, Manifest, Options, OutDirError, atomic_write, claim, differences, read_marker
from .spec import Study, StudyError, check_study, comparable, grid_values, resume_difference


def _resume_difference(old: Mapping, new: Mapping) -> str | None:
    """Why a frontier directory of ``old`` cannot be resumed as ``new`` (their
    :meth:`FrontierSpec.config_json`): the study inside is compared by its values, as a sweep's
    (:func:`blfdsc_jax.study.spec.resume_difference`; a chunk of another size only where the numbers
    depend on it, the runs of a chunk being cells × scan)."""
    a = {**old, "study": comparable(old.get("study") or {})}
    b = {**new, "study": comparable(new.get("study") or {})}
    if a != b:
        return differences(a, b)
    return resume_difference(old.get("study") or {}, new.get("study") or {}, runs_per_cell=int(new.get("scan", 1)))


FRONTIER_WRITES = ("frontier.nc", "state.npz", "plots/frontier.png")
FRONTIER_LAYOUT = Layout("frontier", "frontier.json", files=("frontier.nc", "state.npz"), dirs={"plots": ("frontier.png",)},
                         manifest="manifest.json", writes=lambda rel, marker: rel in FRONTIER_WRITES,
                         resume=_resume_difference, rewrites=("frontier.nc",))
"""Everything a frontier writes into its output directory: ``--force`` removes the files it recorded
in manifest.json (in a directory older than that record: the exact names of FRONTIER_WRITES).  A
resume compares by values (:func:`_resume_difference`) and never writes frontier.nc over a file it
did not record."""
STATE_FORMAT = 1

_OPS = {"<=": operator.le, ">=": operator.ge, "<": operator.lt, ">": operator.gt, "==": operator.eq, "!=": operator.ne}
_TERM = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|==|!=|<|>)?\s*([^<>=!]*?)\s*$")


@dataclass(frozen=True)
class Term:
    name: str
    op: str | None = None
    value: float | None = None

    def text(self) -> str:
        return self.name if self.op is None else f"{self.name}{self.op}{self.value:g}"


def parse_outcome(spec: str, metric_names=None, bool_names=None) -> tuple[Term, ...]:
    """``ok`` | a boolean metric | ``METRIC<op>NUMBER``, joined by ``,`` (all must hold).

    ``metric_names`` / ``bool_names``: the metrics a run returns (checked when given)."""
    if not isinstance(spec, str) or not spec.strip():
        raise StudyError("outcome must be 'ok', a boolean metric or a comparison such as rms_position_error<0.01")
    terms = []
    for part in spec.split(","):
        m = _TERM.match(part)
        if not m or (m.group(2) is None) != (m.group(3) == ""):
            raise StudyError(f"outcome term {part.strip()!r} is not NAME, or NAME<op>NUMBER with op one of "
                             + " ".join(_OPS))
        name, op, value = m.group(1), m.group(2), m.group(3)
        if op is None:
            if name != "ok" and bool_names is not None and name not in bool_names:
                raise StudyError(f"outcome {name!r} is not 'ok' or a boolean metric ({', '.join(sorted(bool_names))})")
            terms.append(Term(name))
            continue
        try:
            v = float(value)
        except ValueError:
            raise StudyError(f"outcome term {part.strip()!r}: {value!r} is not a number") from None
        if metric_names is not None and name not in metric_names:
            raise StudyError(f"outcome term {part.strip()!r}: unknown metric {name!r}")
        terms.append(Term(name, op, v))
    return tuple(terms)


def evaluate(terms, out: Mapping[str, np.ndarray]):
    """(holds, known) per lane: ``known`` is False for invalid or numerically unresolved runs."""
    status = np.asarray(out["status"])
    known = (status != STATUS.index("numerically_unresolved")) & (status != STATUS.index("invalid_config"))
    holds = np.ones(status.shape, bool)
    for t in terms:
        if t.op is None:
            v = status == 0 if t.name == "ok" else np.asarray(out[t.name]).astype(bool)
        else:
            with np.errstate(invalid="ignore"):
                v = _OPS[t.op](np.asarray(out[t.name], float), t.value)
        holds &= v
    return holds & known, known


@dataclass
class FrontierSpec:
    """A frontier: the parameter along which to search, its range, the outcome and the tolerance;
    ``study`` holds the other axes, the fixed parameters and the simulation settings."""

    along: str
    lo: float
    hi: float
    study: Study
    outcome: str = "ok"
    tol: float = 1e-3  # relative to max(1, |value|)
    scan: int = 9
    terms: tuple = field(default=(), repr=False)

    def config_json(self) -> dict:
        return {"format": STATE_FORMAT, "along": self.along, "lo": self.lo, "hi": self.hi, "outcome": self.outcome,
                "tol": self.tol, "scan": self.scan, "study": self.study.config_json()}


def parse_range(text, where: str = "along") -> tuple[float, float]:
    """``LO:HI`` → (lo, hi)."""
    parts = str(text).split(":")
    if len(parts) != 2:
        raise StudyError(f"{where}: range must be LO:HI, got {text!r}")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise StudyError(f"{where}: range must be LO:HI with numbers, got {text!r}") from None
    return lo, hi


def spec_from_study(st: Study, along: str | None = None, rng: str | None = None, outcome: str | None = None,
                    tol: float | None = None, scan: int | None = None) -> FrontierSpec:
    """A frontier from a study's ``[frontier]`` table, each part overridden by the argument if given.
    A study's ``sensitivities`` are not computed by a frontier (it bisects on outcomes; run ``sweep``
    for the derivatives): they are dropped here, and the command line says so."""
    table = dict(st.frontier)
    if st.sensitivities:
        import dataclasses

        st = dataclasses.replace(st, sensitivities=())
    along = along if along is not None else table.get("along")
    rng = rng if rng is not None else table.get("range")
    if along is None or rng is None:
        raise StudyError("frontier: give the parameter and its range (--along NAME=LO:HI, or along and range in "
                         "the study's [frontier] table)")
    lo, hi = parse_range(rng, f"along {along}")
    fs = FrontierSpec(along=str(along), lo=lo, hi=hi, study=st,
                      outcome=str(outcome if outcome is not None else table.get("outcome", "ok")),
                      tol=float(tol if tol is not None else table.get("tol", 1e-3)),
                      scan=scan if scan is not None else table.get("scan", 9))
    return fs


def check_frontier(fs: FrontierSpec) -> None:
    """Every rule a frontier must satisfy before anything is run or written."""
    if fs.along not in P.CANONICAL_NAMES:
        raise StudyError(f"along: unknown parameter {fs.along!r}; known: {', '.join(P.CANONICAL_NAMES)}")
    if fs.along in P.VECTOR_NAMES:
        raise StudyError(f"along: {fs.along} has one value per axis; search a scalar parameter")
    if fs.study.sample is not None:
        raise StudyError("sample: a frontier searches along one parameter over a grid, not over sampled points; "
                         "run the study with blfdsc sweep (or remove its [sample] table)")
    if any(a.name == fs.along for a in fs.study.axes) or fs.along in fs.study.sets:
        raise StudyError(f"along: {fs.along} is also an axis or fixed with --set")
    for name, v in (("lo", fs.lo), ("hi", fs.hi)):
        if not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise StudyError(f"along {fs.along}: {name} must be a finite number, got {v!r}")
    if not fs.lo < fs.hi:
        raise StudyError(f"along {fs.along}: need LO < HI, got {fs.lo:g}:{fs.hi:g}")
    if not (isinstance(fs.tol, (int, float)) and 0 < fs.tol < 1):
        raise StudyError(f"tol must be in (0, 1) (relative to max(1, |value|)), got {fs.tol!r}")
    if isinstance(fs.scan, bool) or not isinstance(fs.scan, int) or fs.scan < 2:
        raise StudyError(f"scan must be an integer >= 2, got {fs.scan!r}")
    check_study(fs.study)
    names, bools = metric_names()
    fs.terms = parse_outcome(fs.outcome, names, bools)


@functools.lru_cache(maxsize=1)
def metric_names():
    """(all metric names, boolean ones) a rollout returns, from a traced run (no compile)."""
    import jax

    cfg = R.make_config(horizon=1.0)
    values = P.broadcast(P.resolve({}, preset="paper"))
    from ..sim.schemes import compiled

    init, _, finalize = compiled(cfg.program)
    p = P.to_params({k: np.asarray(v)[None] for k, v in values.items()})
    tm = cfg.timing()
    carry = jax.eval_shape(init, p, tm)
    out, _ = jax.eval_shape(finalize, carry, p, tm)
    names = set(out) | {"invalid_reason"}
    return names, {k for k, v in out.items() if v.dtype == bool}


class State:
    """The frontier's progress: scan outcomes, then per bracket (cell, crossing) its ends."""

    def __init__(self, n_cells: int, scan_values: np.ndarray):
        self.scan_values = scan_values
        self.scan_holds = np.zeros((n_cells, len(scan_values)), bool)
        self.scan_known = np.zeros((n_cells, len(scan_values)), bool)
        self.scan_status = np.full((n_cells, len(scan_values)), -1, np.int32)
        self.scanned = False
        self.cell = np.zeros(0, np.int64)  # per bracket
        self.crossing = np.zeros(0, np.int64)
        self.lo = self.hi = np.zeros(0)
        self.holds_lo = np.zeros(0, bool)
        self.status_lo = self.status_hi = np.zeros(0, np.int32)
        self.resolved = np.zeros(0, bool)  # both ends known so far
        self.active = np.zeros(0, bool)  # still being bisected
        self.iterations = 0
        self.rollouts = 0

    ARRAYS = ("scan_values", "scan_holds", "scan_known", "scan_status", "cell", "crossing", "lo", "hi", "holds_lo",
              "status_lo", "status_hi", "resolved", "active")

    def save(self, path: str, ident: dict, record: Manifest | None = None) -> None:
        """Write the state atomically (recorded in ``record``, the directory's manifest, if given)."""
        buf = io.BytesIO()
        np.savez(buf, **{k: getattr(self, k) for k in self.ARRAYS},
                 meta=np.array(json.dumps({"scanned": self.scanned, "iterations": self.iterations,
                                           "rollouts": self.rollouts, "identity": ident}, sort_keys=True)))
        atomic_write(path, buf.getvalue(), record=record)

    @classmethod
    def load(cls, path: str, n_cells: int, scan_values: np.ndarray, ident: dict):
        """The saved state if it is readable, of this frontier's shape and computed by the same code
        (:func:`blfdsc_jax.provenance.identity`), else None (start over: never mix two versions)."""
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(str(arrays.pop("meta")))
        except Exception:  # noqa: BLE001 - missing or damaged: recompute (deterministic)
            return None
        st = cls(n_cells, scan_values)
        if (meta.get("identity") != ident or arrays["scan_holds"].shape != st.scan_holds.shape
                or not np.array_equal(arrays["scan_values"], scan_values)):
            return None
        for k in cls.ARRAYS:
            setattr(st, k, arrays[k])
        st.scanned, st.iterations, st.rollouts = bool(meta["scanned"]), int(meta["iterations"]), int(meta["rollouts"])
        return st


def brackets_from_scan(holds, known, status, values):
    """Per cell, every change of the outcome along the scan.

    Invalid configurations only bound the search: the scan splits into its runs of valid points,
    and no bracket ends on an invalid point or spans one.  Within a run, neighbouring known points
    (valid and resolved) with different outcomes give a resolved bracket; unresolved points
    between known points of different outcomes, or at an end of the run, give one unresolved
    bracket from the known point to the farthest unresolved one (a run without a known point: one
    over the whole run).  Returns the (cell, crossing, lo, hi, holds_lo, status_lo, status_hi,
    resolved) arrays of all brackets.
    """
    rows = []
    invalid = status == STATUS.index("invalid_config")
    n = holds.shape[1]
    for c in range(holds.shape[0]):
        found = 0

        def add(a, b, resolved):
            nonlocal found
            rows.append((c, found, values[a], values[b], bool(holds[c, a]), status[c, a], status[c, b], resolved))
            found += 1

        for first, last in valid_runs(invalid[c]):
            kn = [i for i in range(first, last + 1) if known[c, i]]
            if not kn:
                add(first, last, False)
                continue
            if kn[0] > first:  # unresolved points before the run's first known one
                add(first, kn[0], False)
            for a, b in zip(kn[:-1], kn[1:]):
                if holds[c, a] != holds[c, b]:
                    add(a, b, b == a + 1)
            if kn[-1] < last:  # unresolved points after its last known one
                add(kn[-1], last, False)
    cols = list(zip(*rows)) if rows else [[]] * 8
    types = (np.int64, np.int64, float, float, bool, np.int32, np.int32, bool)
    return tuple(np.asarray(col, dtype=t) for col, t in zip(cols, types))


def valid_runs(invalid) -> list[tuple[int, int]]:
    """(first, last) index of every run of consecutive valid scan points, in order."""
    runs, start = [], None
    for i, bad in enumerate(list(np.asarray(invalid, bool)) + [True]):
        if not bad and start is None:
            start = i
        elif bad and start is not None:
            runs.append((start, i - 1))
            start = None
    return runs


@dataclass
class FrontierPlan:
    cfg: object
    flat: dict  # the other axes' cells
    n_cells: int
    scan_values: np.ndarray
    lanes: int  # every batched run is padded to this many lanes (one compiled program)


def plan_frontier(fs: FrontierSpec) -> FrontierPlan:
    check_frontier(fs)
    st = fs.study
    cfg = st.sim_config()
    flat = grid_values(st)
    return FrontierPlan(cfg, flat, st.n_cells, np.linspace(fs.lo, fs.hi, fs.scan),
                        min(int(st.chunk), st.n_cells * fs.scan))


def _run(fs, plan, cells, values, devices, progress, pool=None, say=None):
    """Batched rollouts of (cell, value) pairs, in chunks of ``plan.lanes`` (the last padded with
    copies of its first pair, whose results are dropped); returns (holds, known, status) per pair.
    ``pool``: a cluster (:class:`.cluster.Pool`) whose workers run the chunks, all of them at once
    (``say``: told when a worker leaves it)."""
    cells, values = np.asarray(cells), np.asarray(values, float)
    batches = []
    for lo in range(0, len(cells), plan.lanes):
        n = min(plan.lanes, len(cells) - lo)
        idx = np.concatenate([np.arange(lo, lo + n), np.full(plan.lanes - n, lo)])
        flat = {k: np.asarray(v)[cells[idx]] for k, v in plan.flat.items()}
        flat[fs.along] = values[idx]
        batches.append((lo, n, flat))
    outs = {}
    if pool is None:
        for lo, n, flat in batches:
            outs[lo], _ = R.run_flat(flat, plan.cfg, devices=devices, progress=progress)
    else:
        pool.run(fs.study, ((lo, flat) for lo, _, flat in batches),
                 lambda lo, out, meta: outs.__setitem__(lo, out), what="batch", say=say)
    parts = []
    for lo, n, _ in batches:
        holds, known = evaluate(fs.terms, outs[lo])
        parts.append((holds[:n], known[:n], np.asarray(outs[lo]["status"], np.int32)[:n]))
    return tuple(np.concatenate(a) for a in zip(*parts))


def claim_frontier(fs: FrontierSpec, out_dir: str, force: bool = False, options: Options = API) -> FrontierSpec:
    """Claim ``out_dir`` for ``fs`` (:func:`blfdsc_jax.study.outdir.claim`); returns the frontier to
    run: ``fs`` itself, or on a resume with another chunk where the numbers do not depend on it
    (:func:`_resume_difference`) a copy with the directory's chunk, as a sweep resumes.
    ``options``: how the messages name ``force``."""
    check_frontier(fs)
    try:
        created = claim(out_dir, FRONTIER_LAYOUT, {"config": fs.config_json(),
                                                   "title": fs.study.title or fs.study.name},
                        force=force, options=options)
        marker = None if created else read_marker(out_dir, FRONTIER_LAYOUT, options)
    except OutDirError as e:
        raise StudyError(str(e)) from None
    chunk = int(((marker or {}).get("config", {}).get("study") or {}).get("chunk", fs.study.chunk))
    if chunk == fs.study.chunk:
        return fs
    return dataclasses.replace(fs, study=dataclasses.replace(fs.study, chunk=chunk))


def run_frontier(fs: FrontierSpec, out_dir: str, *, force: bool = False, devices=None,
                 progress: Callable | None = None, plots: bool = True, claimed: bool = False,
                 options: Options = API, cluster=None):
    """Run (or resume) a frontier into ``out_dir``; returns the xarray Dataset (also frontier.nc).

    ``progress(message)`` is told what each stage does (the scan, each bisection iteration).
    ``claimed``: the caller already claimed ``out_dir`` (:func:`claim_frontier`, whose frontier ``fs``
    is); else it is claimed here (``force``, ``options``).  ``cluster``: run the scan's and every
    iteration's chunks as the tasks of a Dask cluster (:mod:`.cluster`; a spec text or a
    ``distributed.Client``), this process writing everything; started or joined, and asked what
    its workers compute with, before anything is written."""
    if cluster is not None and devices is not None:
        raise StudyError("devices: with a cluster each worker splits its chunks over the cores it is given; "
                         "leave devices unset")
    check_frontier(fs)
    from .cluster import session

    with session(cluster) as pool:
        if pool is not None:
            if progress is not None and isinstance(cluster, str):
                progress(f"cluster: {pool.describe()}")
            pool.identity(fs.study.dtype)
        if not claimed:
            fs = claim_frontier(fs, out_dir, force, options)
        plan = plan_frontier(fs)
        try:
            return _run_claimed(fs, plan, out_dir, devices, progress, plots, options, pool)
        except OutDirError as e:  # a file there that a resume would write over, and is not blfdsc's
            raise StudyError(str(e)) from None


def _run_claimed(fs, plan, out_dir, devices, progress, plots, options, pool=None):
    from ..provenance import identity

    ident = identity(plan.cfg.dtype) if pool is None else pool.identity(plan.cfg.dtype)
    manifest = Manifest(out_dir, FRONTIER_LAYOUT, options)  # every file written below is recorded there
    state_path = os.path.join(out_dir, "state.npz")
    say = progress or (lambda msg: None)
    st = State.load(state_path, plan.n_cells, plan.scan_values, ident)
    if st is None:
        if os.path.exists(state_path):
            say(f"frontier state in {state_path} is unreadable or from other code: starting over")
        st = State(plan.n_cells, plan.scan_values)
    elif st.scanned:
        say(f"resuming: scan done, {st.iterations} bisection iteration(s) done")
    if not st.scanned:
        say(f"scan: {plan.n_cells} cells x {fs.scan} values of {fs.along}")
        cells = np.repeat(np.arange(plan.n_cells), fs.scan)
        vals = np.tile(plan.scan_values, plan.n_cells)
        h, k, s = _run(fs, plan, cells, vals, devices, None, pool, progress)
        st.scan_holds, st.scan_known, st.scan_status = (a.reshape(plan.n_cells, fs.scan) for a in (h, k, s))
        (st.cell, st.crossing, st.lo, st.hi, st.holds_lo, st.status_lo, st.status_hi,
         st.resolved) = brackets_from_scan(st.scan_holds, st.scan_known, st.scan_status, plan.scan_values)
        st.active = st.resolved.copy()
        st.scanned, st.rollouts = True, int(cells.size)
        st.save(state_path, ident, manifest)
    while True:
        width = st.hi - st.lo
        st.active &= width > fs.tol * np.maximum(1.0, np.abs(0.5 * (st.lo + st.hi)))
        idx = np.nonzero(st.active)[0]
        if idx.size == 0:
            break
        say(f"bisection {st.iterations + 1}: {idx.size} bracket(s), widest {float(np.max(width[idx])):.3g}")
        mid = 0.5 * (st.lo[idx] + st.hi[idx])
        h, k, s = _run(fs, plan, st.cell[idx], mid, devices, None, pool, progress)
        same = h == st.holds_lo[idx]
        lo_side = k & same
        hi_side = k & ~same
        st.lo[idx[lo_side]] = mid[lo_side]
        st.status_lo[idx[lo_side]] = s[lo_side]
        st.hi[idx[hi_side]] = mid[hi_side]
        st.status_hi[idx[hi_side]] = s[hi_side]
        st.resolved[idx[~k]] = False  # an unresolved (or invalid) run inside the bracket: stop there
        st.active[idx[~k]] = False
        st.iterations += 1
        st.rollouts += int(idx.size)
        st.save(state_path, ident, manifest)
    ds = frontier_dataset(fs, plan, st, ident)
    manifest.write(os.path.join(out_dir, "frontier.nc"), bytes(ds.to_netcdf(engine="scipy", format="NETCDF3_64BIT")))
    if plots:
        from .frontier_plots import frontier_plots

        frontier_plots(ds, os.path.join(out_dir, "plots"), write=manifest.write)
    return ds


def frontier_dataset(fs: FrontierSpec, plan: FrontierPlan, st: State, ident: dict | None = None):
    """The labeled result: the other axes, a ``crossing`` dimension, and the scan; ``ident``: what
    computed it (default this process, :func:`blfdsc_jax.provenance.identity`)."""
    import xarray as xr

    from ..provenance import identity

    study = fs.study
    shape = study.shape
    dims = [a.name for a in study.axes]
    n_cross = max(1, int(np.max(st.crossing) + 1) if st.crossing.size else 1)
    full = lambda fill, dtype: np.full((plan.n_cells, n_cross), fill, dtype)  # noqa: E731
    lo, hi, res = full(np.nan, float), full(np.nan, float), full(False, bool)
    below, slo, shi = full(-1, np.int8), full(-1, np.int32), full(-1, np.int32)
    lo[st.cell, st.crossing], hi[st.cell, st.crossing] = st.lo, st.hi
    res[st.cell, st.crossing] = st.resolved
    below[st.cell, st.crossing] = st.holds_lo.astype(np.int8)
    slo[st.cell, st.crossing], shi[st.cell, st.crossing] = st.status_lo, st.status_hi
    n_crossings = np.bincount(st.cell, minlength=plan.n_cells).astype(np.int32)
    invalid = st.scan_status == STATUS.index("invalid_config")
    rs = lambda a: a.reshape(shape + a.shape[1:])  # noqa: E731
    cd = dims + ["crossing"]
    unit = ""
    ds = xr.Dataset(coords={**{a.name: (a.name, a.values) for a in study.axes},
                            "crossing": ("crossing", np.arange(n_cross)),
                            f"scan_{fs.along}": (f"scan_{fs.along}", plan.scan_values)})
    attrs = lambda long, units=unit: {"long_name": long, "units": units}  # noqa: E731
    ds["frontier"] = (cd, rs(0.5 * (lo + hi)), attrs(f"{fs.along} where '{fs.outcome}' changes (bracket midpoint)"))
    ds["frontier_lo"] = (cd, rs(lo), attrs(f"lower end of the bracket in {fs.along}"))
    ds["frontier_hi"] = (cd, rs(hi), attrs(f"upper end of the bracket in {fs.along}"))
    ds["resolved"] = (cd, rs(res), attrs("both bracket ends valid and numerically resolved", "1"))
    ds["outcome_below"] = (cd, rs(below), {"long_name": f"'{fs.outcome}' at the lower end (1 holds, 0 fails, -1 none)",
                                           "units": "1"})
    flags = {"flag_values": np.arange(len(STATUS), dtype=np.int32), "flag_meanings": " ".join(STATUS)}
    ds["status_lo"] = (cd, rs(slo), {"long_name": "run status at the lower end (-1: no bracket)", **flags})
    ds["status_hi"] = (cd, rs(shi), {"long_name": "run status at the upper end (-1: no bracket)", **flags})
    ds["n_crossings"] = (dims, rs(n_crossings), attrs(f"changes of '{fs.outcome}' found by the scan", "1"))
    ds["bounded_by_invalid"] = (dims, rs(invalid.any(axis=1)),
                                attrs(f"some scanned {fs.along} gave an invalid configuration (the search is bounded there)",
                                      "1"))
    sd = dims + [f"scan_{fs.along}"]
    ds["scan_outcome"] = (sd, rs(np.where(st.scan_known, st.scan_holds.astype(np.int8), -1).astype(np.int8)),
                          attrs(f"'{fs.outcome}' at the scan points (1 holds, 0 fails, -1 unresolved or invalid)", "1"))
    ds["scan_status"] = (sd, rs(st.scan_status), {"long_name": "run status at the scan points", **flags})
    cfg = plan.cfg
    ds.attrs = {"title": study.title or "frontier", "along": fs.along, "range": f"{fs.lo:g}:{fs.hi:g}",
                "outcome": fs.outcome, "tol": fs.tol, "scan": fs.scan, "iterations": st.iterations,
                "rollouts": st.rollouts, "frontier": json.dumps(fs.config_json(), sort_keys=True),
                "study": json.dumps(study.config_json(), sort_keys=True), "preset": study.preset,
                "reference": study.reference, "horizon": float(cfg.horizon), "scheme": cfg.scheme,
                "dt": "auto" if cfg.auto else float(cfg.step), "dtype": cfg.dtype,
                **({"dt_max": float(cfg.dt_max)} if cfg.auto else {}),
                **({"rtol": float(cfg.rtol), "atol": float(cfg.atol), "sample_dt": float(cfg.sample_dt)}
                   if cfg.stiff else {}),
                **(ident or identity(cfg.dtype))}
    return ds


def load_frontier(path: str):
    """A frontier's dataset (``frontier.nc`` or its output directory), fully loaded."""
    import xarray as xr

    if os.path.isdir(path):
        path = os.path.join(path, "frontier.nc")
    if not os.path.exists(path):
        raise StudyError(f"no frontier at {path!r} (run blfdsc frontier first)")
    try:
        with xr.open_dataset(path, engine="scipy") as ds:
            return ds.load()
    except (OSError, TypeError, ValueError) as e:  # not NetCDF-3
        raise StudyError(f"{path!r} is not a frontier.nc ({type(e).__name__}: xarray's scipy engine cannot "
                         "read it)") from None


def frontier(along: str, lo: float, hi: float, *, outcome: str = "ok", tol: float = 1e-3, scan: int = 9,
             axes: Mapping | None = None, sets: Mapping | None = None, preset: str = "paper",
             reference: str = "involute", horizon: float = 10.0, out: str | None = None, devices=None,
             cluster=None, **sim_options):
    """Where ``outcome`` changes along ``along`` in [lo, hi], for every cell of ``axes`` (name →
    axis spec, as ``--axis``) with ``sets`` fixed: the Python form of ``blfdsc frontier``.

    ``sim_options``: the study's simulation settings (``scheme``, ``dt``, ``dt_max``, ``rtol``,
    ``atol``, ``sample_dt``, ``dtype``, ``check_every``, ``chunk``).  ``cluster``: run the batches on
    a Dask cluster (a spec text or a ``distributed.Client``, as :func:`run_frontier`).  Written to
    ``out`` (resumable) or, without it, to a temporary directory; returns the dataset.
    """
    import tempfile

    from .spec import parse_axis, parse_set_value

    st = Study(name="frontier", preset=preset, reference=reference, horizon=float(horizon))
    for k, v in sim_options.items():
        if not hasattr(st, k) or k in ("name", "axes", "sets", "heatmaps", "frontier"):
            raise StudyError(f"frontier: unknown option {k!r}")
        setattr(st, k, v)
    st.axes = [parse_axis(k, v) for k, v in (axes or {}).items()]
    st.sets = {k: parse_set_value(k, v) for k, v in (sets or {}).items()}
    fs = FrontierSpec(along=along, lo=float(lo), hi=float(hi), study=st, outcome=outcome, tol=tol, scan=scan)
    if out is not None:
        return run_frontier(fs, out, devices=devices, cluster=cluster)
    with tempfile.TemporaryDirectory(prefix="blfdsc-frontier-") as tmp:
        return run_frontier(fs, os.path.join(tmp, "frontier"), devices=devices, plots=False, cluster=cluster)
