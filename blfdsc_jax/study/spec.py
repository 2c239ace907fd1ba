"""N-D gain-condition sweeps: grid → chunks → one compiled vmapped call each → labeled dataset.

A study is a grid over any canonical parameters (axes, in the order given) with the other
parameters fixed.  Cells are flattened, split into chunks of ``chunk`` lanes (the last padded),
and each chunk runs through the same compiled function (:func:`blfdsc_jax.runner.compiled`).
Completed chunks are persisted atomically under ``OUT/chunks``; rerunning the same study resumes,
and the assembled result is bit-identical to an uninterrupted run.  Invalid cells (MODEL.md) are
masked with their reason, never abort the sweep.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time
import tomllib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from . import params as P

MAX_CHUNKS = 10_000
"""A grid needing more chunk files than this is refused (raise ``chunk``)."""
BYTES_PER_LANE = 64 * 1024
"""Conservative device memory per lane in flight (carry, 21×21 Jacobian, XLA temporaries)."""
MEMORY_BUDGET = 8 * 2 ** 30
"""Largest memory a chunk may plan for (8 GiB): chunk ≤ MEMORY_BUDGET / BYTES_PER_LANE lanes."""
DEFAULT_CHUNK = 1024
STUDY_KEYS = ("title", "description", "preset", "reference", "horizon", "dt", "dt_max", "dtype", "chunk", "check_every",
              "set", "axes", "heatmap")
HEATMAP_KEYS = ("x", "y", "at", "reduce", "metrics", "largest", "require")
FORMAT_VERSION = 1


class StudyError(ValueError):
    """A bad study file, axis or option; one line naming what and the rule."""


@dataclass
class Axis:
    name: str
    values: np.ndarray
    spec: str

    def to_json(self):
        return {"name": self.name, "spec": self.spec, "values": [float(v) for v in self.values]}


@dataclass
class Study:
    name: str = "study"
    title: str = ""
    description: str = ""
    preset: str = "paper"
    reference: str = "involute"
    horizon: float = 10.0
    dt: float | str = 2.5e-5  # or "auto"
    dt_max: float = 2.5e-4  # dt = "auto" only (runner.DEFAULT_DT_MAX)
    dtype: str = "float64"
    chunk: int = DEFAULT_CHUNK
    check_every: int = 200
    sets: dict = field(default_factory=dict)
    axes: list = field(default_factory=list)
    heatmaps: list = field(default_factory=list)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    @property
    def n_cells(self) -> int:
        return int(np.prod(self.shape)) if self.axes else 1

    def config_json(self) -> dict:
        """Everything that determines the numbers (the resume fingerprint)."""
        out = {"format": FORMAT_VERSION, "preset": self.preset, "reference": self.reference,
               "horizon": self.horizon, "dt": self.dt, "dtype": self.dtype, "chunk": self.chunk,
               "check_every": self.check_every, "set": {k: _plain(v) for k, v in self.sets.items()},
               "axes": [a.to_json() for a in self.axes]}
        if self.dt == "auto":
            out["dt_max"] = self.dt_max
        return out

    @property
    def dt_text(self) -> str:
        return f"dt auto <= {self.dt_max:g} s" if self.dt == "auto" else f"dt <= {self.dt:g} s"


def _plain(v):
    if isinstance(v, str):
        return v
    a = np.asarray(v, dtype=float)
    return a.tolist()


# ----------------------------------------------------------------------------- parsing

def _num(where: str, text: Any) -> float:
    if isinstance(text, bool):
        raise StudyError(f"{where}: {text!r} is not a number")
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise StudyError(f"{where}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise StudyError(f"{where}: {text!r} is not a finite number")
    return v


def parse_axis(name: str, spec: Any) -> Axis:
    """SPEC: ``a:b:n`` (n points, ends included), ``log:a:b:n``, ``v1,v2,...`` or a list of numbers."""
    if name not in P.CANONICAL_NAMES:
        raise StudyError(f"unknown axis parameter {name!r}; known: {', '.join(P.CANONICAL_NAMES)}")
    where = f"axis {name}"
    if isinstance(spec, (list, tuple)):
        if not spec:
            raise StudyError(f"{where}: empty list of values")
        vals = np.array([_num(where, v) for v in spec])
        text = ",".join(repr(float(v)) for v in vals)
    elif isinstance(spec, (int, float)) and not isinstance(spec, bool):
        vals = np.array([_num(where, spec)])
        text = repr(float(spec))
    elif isinstance(spec, str):
        text = spec.strip()
        parts = text.split(":")
        if len(parts) in (3, 4) and (len(parts) == 3 or parts[0].strip().lower() == "log"):
            log = len(parts) == 4
            a, b = _num(where, parts[-3]), _num(where, parts[-2])
            try:
                n = int(parts[-1])
            except ValueError:
                raise StudyError(f"{where}: point count {parts[-1]!r} in {text!r} is not an integer") from None
            if n < 1:
                raise StudyError(f"{where}: empty range {text!r} (need n >= 1 points)")
            if b < a:
                raise StudyError(f"{where}: reversed range {text!r} (need start <= stop)")
            if n > 1 and a == b:
                raise StudyError(f"{where}: empty range {text!r} (start == stop with {n} points)")
            if log:
                if a <= 0:
                    raise StudyError(f"{where}: log range {text!r} needs start > 0")
                vals = np.logspace(math.log10(a), math.log10(b), n)
            else:
                vals = np.linspace(a, b, n)
        elif ":" in text:
            raise StudyError(f"{where}: {text!r} is not a:b:n, log:a:b:n or v1,v2,...")
        else:
            items = [s for s in text.split(",") if s.strip()]
            if not items:
                raise StudyError(f"{where}: empty list of values")
            vals = np.array([_num(where, s) for s in items])
    else:
        raise StudyError(f"{where}: {spec!r} is not a range or a list of numbers")
    if len(np.unique(vals)) != len(vals):
        raise StudyError(f"{where}: repeated values in {text!r}")
    return Axis(name, vals.astype(float), text)


def parse_set_value(name: str, v: Any) -> Any:
    if name not in P.CANONICAL_NAMES:
        raise StudyError(f"unknown parameter {name!r} in [set]; known: {', '.join(P.CANONICAL_NAMES)}")
    if name == "alpha_tau" and isinstance(v, str) and v.strip().lower() == P.EQ19:
        return P.EQ19
    if isinstance(v, (list, tuple)):
        if name not in P.VECTOR_NAMES or len(v) != 3:
            raise StudyError(f"set {name}: takes one number" + (" or three" if name in P.VECTOR_NAMES else ""))
        return [_num(f"set {name}", x) for x in v]
    if isinstance(v, str) and name in P.VECTOR_NAMES and "," in v:
        parts = v.split(",")
        if len(parts) != 3:
            raise StudyError(f"set {name}: takes one number or three comma-separated numbers, got {v!r}")
        return [_num(f"set {name}", x) for x in parts]
    return _num(f"set {name}", v)


def load_study(path: str) -> Study:
    """Read a study TOML file (unknown keys and bad values raise :class:`StudyError`)."""
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except FileNotFoundError:
        raise StudyError(f"study file {path!r} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise StudyError(f"study file {path!r} is not valid TOML: {e}") from None
    return study_from_dict(raw, name=os.path.splitext(os.path.basename(path))[0], where=path)


def study_from_dict(raw: Mapping[str, Any], name: str = "study", where: str = "study") -> Study:
    for k in raw:
        if k not in STUDY_KEYS:
            raise StudyError(f"{where}: unknown key {k!r}; allowed: {', '.join(STUDY_KEYS)}")
    st = Study(name=name)
    st.title = str(raw.get("title", ""))
    st.description = str(raw.get("description", ""))
    st.preset = str(raw.get("preset", st.preset))
    if st.preset not in P.PRESETS:
        raise StudyError(f"{where}: preset must be one of {', '.join(P.PRESETS)}, got {st.preset!r}")
    st.reference = str(raw.get("reference", st.reference))
    if "horizon" in raw:
        st.horizon = _num(f"{where}: horizon", raw["horizon"])
    if "dt" in raw:
        st.dt = "auto" if raw["dt"] == "auto" else _num(f"{where}: dt", raw["dt"])
    if "dt_max" in raw:
        st.dt_max = _num(f"{where}: dt_max", raw["dt_max"])
    st.dtype = str(raw.get("dtype", st.dtype))
    if "chunk" in raw:
        st.chunk = _int(f"{where}: chunk", raw["chunk"])
    if "check_every" in raw:
        st.check_every = _int(f"{where}: check_every", raw["check_every"])
    sets = raw.get("set", {})
    if not isinstance(sets, Mapping):
        raise StudyError(f"{where}: [set] must be a table of NAME = VALUE")
    st.sets = {k: parse_set_value(k, v) for k, v in sets.items()}
    axes = raw.get("axes", {})
    if not isinstance(axes, Mapping):
        raise StudyError(f"{where}: [axes] must be a table of NAME = SPEC")
    st.axes = [parse_axis(k, v) for k, v in axes.items()]
    hms = raw.get("heatmap", [])
    if isinstance(hms, Mapping):
        hms = [hms]
    for h in hms:
        for k in h:
            if k not in HEATMAP_KEYS:
                raise StudyError(f"{where}: unknown heatmap key {k!r}; allowed: {', '.join(HEATMAP_KEYS)}")
    st.heatmaps = [dict(h) for h in hms]
    return st


def _int(where, v) -> int:
    if isinstance(v, bool):
        raise StudyError(f"{where} must be a positive integer, got {v!r}")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise StudyError(f"{where} must be a positive integer, got {v!r}") from None
    if f != int(f) or f < 1:
        raise StudyError(f"{where} must be a positive integer, got {v!r}")
    return int(f)


def apply_overrides(st: Study, *, axes: Sequence[Axis] = (), sets: Mapping[str, Any] | None = None,
                    reference=None, horizon=None, dt=None, chunk=None, dt_max=None) -> Study:
    """Command-line options override the study file: an --axis replaces (or adds) that axis,
    a --set fixes a parameter (removing a study axis of that name)."""
    sets = dict(sets or {})
    cli_axes = {a.name for a in axes}
    for name in sets:
        if name in cli_axes:
            raise StudyError(f"{name} is given both as --axis and --set")
    new_axes = []
    seen = set()
    for a in st.axes:
        if a.name in sets:
            continue
        repl = next((b for b in axes if b.name == a.name), None)
        new_axes.append(repl or a)
        seen.add(a.name)
    new_axes += [a for a in axes if a.name not in seen]
    st.axes = new_axes
    st.sets = {**{k: v for k, v in st.sets.items() if k not in cli_axes}, **sets}
    if reference is not None:
        st.reference = reference
    if horizon is not None:
        st.horizon = horizon
    if dt is not None:
        st.dt = dt
    if dt_max is not None:
        st.dt_max = dt_max
    if chunk is not None:
        st.chunk = chunk
    return st


def check_study(st: Study) -> None:
    """Every rule a study must satisfy before anything is written."""
    from .references import REFERENCES
    from .runner import validate_time

    names = [a.name for a in st.axes]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise StudyError(f"axis {sorted(dup)[0]!r} is given twice")
    for a in st.axes:
        if a.name in st.sets:
            raise StudyError(f"{a.name} is both an axis and fixed in [set]")
    if st.reference not in REFERENCES:
        raise StudyError(f"reference must be one of {', '.join(REFERENCES)}, got {st.reference!r}")
    if st.dtype not in ("float64", "float32"):
        raise StudyError(f"dtype must be float64 or float32, got {st.dtype!r}")
    try:
        validate_time(st.horizon, st.dt, st.dt_max)
    except P.ParameterError as e:
        raise StudyError(str(e)) from None
    if st.chunk < 1:
        raise StudyError(f"chunk must be a positive integer, got {st.chunk}")
    if st.chunk * BYTES_PER_LANE > MEMORY_BUDGET:
        raise StudyError(f"chunk of {st.chunk} lanes needs ~{st.chunk * BYTES_PER_LANE / 2**30:.0f} GiB; "
                         f"the limit is {MEMORY_BUDGET // BYTES_PER_LANE} lanes")
    n_chunks = math.ceil(st.n_cells / st.chunk)
    if n_chunks > MAX_CHUNKS:
        raise StudyError(f"grid of {st.n_cells} cells needs {n_chunks} chunks of {st.chunk} lanes; "
                         f"at most {MAX_CHUNKS} are allowed: raise --chunk or coarsen the grid")
    for h in st.heatmaps:
        for key in ("x", "y", "largest"):
            if key in h and h[key] not in names:
                raise StudyError(f"heatmap {key} = {h[key]!r} is not an axis of the study ({', '.join(names)})")
    try:
        P.resolve(st.sets, preset=st.preset)
    except P.ParameterError as e:
        raise StudyError(str(e)) from None


# ----------------------------------------------------------------------------- grid

def grid_values(st: Study) -> dict[str, np.ndarray]:
    """Flat canonical arrays (leading axis = cells, C order over the axes) for every parameter."""
    mesh = np.meshgrid(*[a.values for a in st.axes], indexing="ij") if st.axes else []
    values: dict[str, Any] = dict(st.sets)
    for a, m in zip(st.axes, mesh):
        values[a.name] = m.reshape(-1)
    res = P.broadcast(P.resolve(values, preset=st.preset))
    n = st.n_cells
    out = {}
    for k, v in res.items():
        tail = (3,) if k in P.VECTOR_NAMES else ()
        out[k] = np.ascontiguousarray(np.broadcast_to(v, (n,) + tail) if v.shape[:1] != (n,) else v)
    return out


def invalid_reasons(st: Study, flat: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per cell: '' if valid, else the first rule it breaks (MODEL.md's invalid configurations)."""
    from .runner import initial_pitch_error

    n = st.n_cells
    reasons = np.full(n, "", dtype=object)
    for rule, mask in P.invalid_reasons(flat).items():
        mask = np.broadcast_to(np.asarray(mask), (n,))
        reasons[(reasons == "") & mask] = rule
    ok = reasons == ""
    e0 = np.full(n, np.nan)
    if ok.any():
        sub = {k: v[ok] for k, v in flat.items()}
        e0[ok] = initial_pitch_error(sub, preset=None, reference=st.reference)
    bad_barrier = ok & ~(e0 < flat["k_theta"])
    reasons[bad_barrier] = "k_theta must exceed |e_theta(0)| (barrier constraint |e_theta(0)| < k_theta)"
    return reasons.astype(str)


# ----------------------------------------------------------------------------- progress

class Progress:
    """A progress bar with ETA on stderr (redrawn in place on a terminal, a line every 10 s otherwise)."""

    def __init__(self, total_work: int, n_cells: int, lane_steps_per_unit: float, enabled: bool = True,
                 stream=None):
        self.total, self.n_cells, self.lsu = total_work, n_cells, lane_steps_per_unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.perf_counter()
        self.rate_t0, self.rate_w0 = None, 0
        self.last_print = 0.0
        self.done = 0

    def update(self, done_work: int, note: str = ""):
        self.done = done_work
        now = time.perf_counter()
        if self.rate_t0 is None:  # the first report includes compilation: measure the rate after it
            self.rate_t0, self.rate_w0 = now, done_work
            eta = float("nan")
            rate = float("nan")
        else:
            el = now - self.rate_t0
            rate = (done_work - self.rate_w0) / el if el > 0 else float("nan")
            eta = (self.total - done_work) / rate if rate and rate > 0 else float("nan")
        if not self.enabled:
            return
        if not self.tty and now - self.last_print < 10.0 and done_work < self.total:
            return
        self.last_print = now
        frac = done_work / self.total if self.total else 1.0
        width = 28
        bar = "#" * int(round(frac * width)) + "." * (width - int(round(frac * width)))
        if not math.isfinite(rate):
            speed = "compiling/warming up"
        elif self.lsu is None:  # dt = "auto": the work is simulated time, not a known step count
            speed = f"{rate * self.n_cells / max(self.total, 1):.3g} cells/s"
        else:
            speed = f"{rate * self.lsu:.3g} lane-steps/s"
        line = (f"[{bar}] {100 * frac:5.1f}%  {note}  {speed}  elapsed {_fmt_s(now - self.t0)}"
                f"  ETA {_fmt_s(eta)}")
        if self.tty:
            self.stream.write("\r" + line.ljust(118))
            if done_work >= self.total:
                self.stream.write("\n")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()


def _fmt_s(s: float) -> str:
    if not math.isfinite(s):
        return "--"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


# ----------------------------------------------------------------------------- running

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
    from . import runner

    h0 = runner.initial_stable_step(flat, st.reference, st.dtype)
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
    :func:`blfdsc_jax.runner.run_flat`).  With several JAX processes (``jax.distributed``; or
    ``process_index``/``process_count`` given) sharing ``out_dir`` on one filesystem, process i
    runs the chunks c with c mod count = i, then waits (at most ``wait_timeout_s``, default for
    ever) for the others' chunk files; process 0 writes results.nc and the heatmaps, the others
    return the same dataset without writing.
    """
    import jax

    from . import runner
    from .devices import lane_devices

    pi = jax.process_index() if process_index is None else int(process_index)
    pc = jax.process_count() if process_count is None else int(process_count)
    if not 0 <= pi < pc:
        raise StudyError(f"process_index must be in [0, {pc}), got {pi}")

    devs = lane_devices(devices)

    check_study(st)
    cfg = runner.make_config(horizon=st.horizon, dt=st.dt, reference=st.reference, dtype=st.dtype,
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
    units = 1000 if cfg.auto else cfg.n_blocks  # progress units per chunk (see runner.run_flat)
    bar = Progress(len(todo) * units, n, None if cfg.auto else lanes * cfg.block, enabled=progress, stream=stream)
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

        out, _ = runner.run_flat(chunk_vals, cfg, progress=report, devices=devs)
        _atomic_npz(os.path.join(chunk_dir, f"chunk_{c:05d}.npz"), {k: v[: hi - lo] for k, v in out.items()})
        if kill_after and j + 1 >= kill_after:
            os.kill(os.getpid(), 9)
    if pc > 1:
        _wait_for_chunks([chunk_path(c) for c in range(n_chunks)], wait_timeout_s, progress, stream)
    ds = assemble(st, out_dir, flat, reasons, cfg, devs, order, write=pi == 0)
    if heatmaps and pi == 0:
        from . import heatmaps as H

        H.study_heatmaps(ds, os.path.join(out_dir, "heatmaps"), st)
    return ds


# ----------------------------------------------------------------------------- dataset

METRIC_INFO = {
    "final_position_error": ("final |e_zeta|", "m"), "rms_position_error": ("RMS |e_zeta| over the last quarter", "m"),
    "max_abs_pitch": ("max |theta|", "rad"), "max_abs_e_theta": ("max |e_theta|", "rad"),
    "e_theta0": ("|e_theta(0)|", "rad"), "barrier_ratio": ("max |e_theta| / k_theta", "1"),
    "min_T_zd": ("inf T_zd", "N"), "max_norm_T_d": ("sup |T_d|", "N"), "c": ("c = sup |T_d| (28)", "N"),
    "S_x": ("S_x = sup |T_xd| (29)", "N"), "S_y": ("S_y = sup |T_yd| (30)", "N"), "L_z": ("L_z = inf T_zd (31)", "N"),
    "rho": ("rho (32)", "rad"), "k_theta_star": ("k_theta* = pi/2 - rho (34)", "rad"),
    "delta_bar": ("analytic delta bound", "kg/s"), "delta_hat": ("measured delta", "kg/s"),
    "alpha_hat": ("measured alpha of Lemma 1", "1"), "beta": ("beta = alpha c", "N"),
    "k_req": ("k_zeta required by (46)-(48) with delta_bar", "1/s"),
    "k_req_hat": ("k_zeta required by (46)-(48) with delta_hat", "1/s"),
    "conditions_margin": ("k_zeta / k_req", "1"), "conditions_margin_hat": ("k_zeta / k_req_hat", "1"),
    "eps1": ("sup |eta_d''| (53)", "rad/s^2"), "eps2": ("sup |eta_d'| (53)", "rad/s"),
    "filter_error": ("sup |eta_tilde| (20)", "rad"), "eq19_residual": ("tau2 - alpha_tau tau1 - 1 (19)", "s"),
    "rk4_excess": ("max RK4 over-amplification of a linearised mode", "1"),
    "rk4_stiffness_ratio": ("max dt rho(df/dx) / 2.785", "1"),
    "n_steps": ("RK4 steps taken", "1"), "min_dt": ("smallest RK4 step taken", "s"),
    "t_end": ("time the run ended (the horizon)", "s"),
    "stalled": ("dt auto: needed a step below dt_max/1000 (numerically unresolved)", "1"),
    "ub_tau1_term": ("(tau1 eps1)^2, first ultimate-bound term of (53)", "rad^2/s^2"),
    "ub_tau2_term": ("(tau2 eps2)^2, second ultimate-bound term of (53)", "rad^2/s^2"),
}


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


def assemble(st: Study, out_dir: str, flat, reasons, cfg, devices=None, order=None, write: bool = True):
    """Concatenate the chunk files into the labeled Dataset and write results.nc atomically."""
    import jax
    import xarray as xr

    from . import __version__
    from .closed_loop import STATE_NAMES
    from .runner import CERTIFICATE_TOL, STATUS

    n, C = st.n_cells, st.chunk
    parts = []
    for c in range(math.ceil(n / C)):
        with np.load(os.path.join(out_dir, "chunks", f"chunk_{c:05d}.npz")) as z:
            parts.append({k: z[k] for k in z.files})
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if order is not None:  # chunk rows are cells in packing order: back to grid order
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        data = {k: v[inv] for k, v in data.items()}
    shape = st.shape
    dims = [a.name for a in st.axes]
    valid = reasons == ""
    coords = {a.name: (a.name, a.values) for a in st.axes}
    ds = xr.Dataset(coords=coords)
    for k, v in data.items():
        vec = v.ndim == 2
        arr = v.reshape(shape + ((3,) if vec else ()))
        vmask = valid.reshape(shape + ((1,) if vec else ()))
        if np.issubdtype(arr.dtype, np.floating):
            arr = np.where(vmask, arr, np.nan)
        d = dims + (["angle" if k[6:] in ("eta", "eta_dot", "eta_c", "eta_c_dot") else "xyz"] if vec else [])
        attrs = {}
        if k in METRIC_INFO:
            attrs = {"long_name": METRIC_INFO[k][0], "units": METRIC_INFO[k][1]}
        if k == "status":
            arr = np.where(valid.reshape(shape), arr, STATUS.index("invalid_config")).astype(np.int32)
            attrs = {"flag_values": np.arange(len(STATUS), dtype=np.int32), "flag_meanings": " ".join(STATUS)}
        if arr.dtype == np.int64:
            arr = arr.astype(np.int32)
        ds[k] = (d, arr, attrs)
    ds["invalid_reason"] = (dims, reasons.reshape(shape).astype(str))
    kth = flat["k_theta"].reshape(shape)
    ds["k_theta_margin"] = (dims, np.where(valid.reshape(shape), ds["k_theta_star"].values - kth, np.nan),
                            {"long_name": "k_theta* - k_theta ((34) holds where >= 0)", "units": "rad"})
    if "xyz" in ds.dims:
        ds = ds.assign_coords(xyz=["x", "y", "z"])
    if "angle" in ds.dims:
        ds = ds.assign_coords(angle=["phi", "theta", "psi"])
    devices = tuple(devices or jax.local_devices()[:1])
    dev = devices[0]
    ds.attrs = {
        "title": st.title or st.name, "study_name": st.name, "description": st.description,
        "study": json.dumps(st.config_json(), sort_keys=True), "package": "blfdsc_jax", "package_version": __version__,
        "jax_version": jax.__version__, "numpy_version": np.__version__, "preset": st.preset,
        "reference": st.reference, "horizon": float(cfg.horizon), "dt_requested": str(st.dt) if cfg.auto else float(st.dt),
        "dt": "auto" if cfg.auto else float(cfg.step), "dt_max": float(cfg.dt_max) if cfg.auto else float(cfg.step),
        "n_steps": int(np.max(data["n_steps"])) if cfg.auto else int(cfg.n_steps), "dtype": cfg.dtype,
        "check_every": int(cfg.block),
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')} x{len(devices)}",
        "certificate_tol": CERTIFICATE_TOL, "status_codes": " ".join(STATUS),
        "state_names": " ".join(STATE_NAMES),
        "fixed_parameters": json.dumps({k: np.asarray(v).tolist() for k, v in
                                        P.resolve(st.sets, preset=st.preset).items() if k not in dims}),
    }
    if write:
        tmp = os.path.join(out_dir, f"results.nc.tmp{os.getpid()}")
        ds.to_netcdf(tmp, engine="scipy", format="NETCDF3_64BIT")
        os.replace(tmp, os.path.join(out_dir, "results.nc"))
    return ds


def load_results(path: str):
    """Load a sweep's dataset (a results.nc path or its output directory) fully into memory."""
    import xarray as xr

    if os.path.isdir(path):
        path = os.path.join(path, "results.nc")
    if not os.path.exists(path):
        raise StudyError(f"no results at {path!r} (run blfdsc sweep first)")
    with xr.open_dataset(path, engine="scipy") as ds:
        return ds.load()
