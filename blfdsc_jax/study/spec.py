"""The study specification: a TOML file or CLI options → a validated :class:`Study` and its grid.

A study is a grid over any canonical parameters (axes, in the order given) with the other
parameters fixed, plus the simulation settings and the heatmaps to draw; a ``[sample]`` table adds
a Monte-Carlo design, the same n sampled points in every grid cell (:mod:`.sampling`).  Everything a study can
get wrong is checked here (:func:`check_study`), before anything is simulated or written.
Invalid cells (the rules of ``blfdsc list params``) are not errors: :func:`invalid_reasons` masks
them with their reason.
The sweep engine that runs a study is :mod:`blfdsc_jax.study.engine`.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from ..model import params as P
from ..model.references import REFERENCES
from ..sim import rollout as R
from . import sampling as SM
from . import variables as V
from .outdir import differences
from .views import PlotError, study_plots

MAX_CHUNKS = 10_000
"""A grid needing more chunk files than this is refused (raise ``chunk``)."""
BYTES_PER_LANE = 64 * 1024
"""Conservative device memory per lane in flight (carry, 21×21 Jacobian, XLA temporaries)."""
MEMORY_BUDGET = 8 * 2 ** 30
"""Largest memory a chunk may plan for (8 GiB): chunk ≤ MEMORY_BUDGET / BYTES_PER_LANE lanes."""
DEFAULT_CHUNK = 1024
STUDY_KEYS = ("title", "description", "preset", "reference", "horizon", "scheme", "dt", "dt_max", "rtol", "atol",
              "sample_dt", "dtype", "chunk", "check_every", "sensitivities", "set", "axes", "heatmap", "frontier",
              "sample")
HEATMAP_KEYS = ("x", "y", "at", "reduce", "metrics", "largest", "require")
FRONTIER_KEYS = ("along", "range", "outcome", "tol", "scan")
"""Keys of a study's ``[frontier]`` table (``blfdsc frontier``: :mod:`blfdsc_jax.study.frontier`)."""
FORMAT_VERSION = 2
"""2: chunks carry a checksum and their identity; range axes rounded to their decimal values."""


class StudyError(ValueError):
    """A bad study file, axis or option; one line naming what and the rule."""


@dataclass
class Axis:
    name: str
    values: np.ndarray  # ascending
    spec: str
    note: str = ""  # what parsing changed (e.g. a list sorted), for the user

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
    scheme: str = "rk4"  # or "stiff" (sim.config.SCHEMES)
    dt: float | str | None = None  # or "auto"; None: the scheme's default (2.5e-5 s for rk4, auto for stiff)
    dt_max: float | None = None  # dt = "auto" only; None: the scheme's default
    rtol: float | None = None  # the stiff scheme only; None: its default (sim.config.STIFF_RTOL)
    atol: float | None = None
    sample_dt: float | None = None
    dtype: str = "float64"
    chunk: int = DEFAULT_CHUNK
    check_every: int = 200
    sets: dict = field(default_factory=dict)
    axes: list = field(default_factory=list)
    heatmaps: list = field(default_factory=list)
    frontier: dict = field(default_factory=dict)  # the [frontier] table, for blfdsc frontier
    sensitivities: tuple = ()  # parameter names: d_<metric>_d_<name> in the dataset (sim.sensitivity)
    sample: SM.SampleSpec | None = None  # the [sample] table: a Monte-Carlo design (study.sampling)

    @property
    def shape(self) -> tuple[int, ...]:
        """The dataset's shape: the axes, then the design's points (``sample``) if the study samples."""
        return tuple(len(a.values) for a in self.axes) + ((self.sample.size,) if self.sample is not None else ())

    @property
    def n_cells(self) -> int:
        """Runs of the study: grid cells times sampled points."""
        return int(np.prod(self.shape)) if self.shape else 1

    @property
    def axis_values(self) -> dict[str, np.ndarray]:
        return {a.name: a.values for a in self.axes}

    @property
    def label(self) -> str:
        """The title, else one built from the axes (``k_zeta x theta0 sweep``), else the name."""
        if self.title:
            return self.title
        if self.sample is not None:
            grid = f" at each {' x '.join(a.name for a in self.axes)}" if self.axes else ""
            return f"Monte-Carlo over {', '.join(self.sample.params)}{grid}"
        return (" x ".join(a.name for a in self.axes) + " sweep") if self.axes else self.name

    def sim_config(self):
        """The :class:`~blfdsc_jax.sim.config.SimConfig` of the study's runs (raises ParameterError)."""
        return R.make_config(horizon=self.horizon, dt=self.dt, reference=self.reference, dtype=self.dtype,
                             check_every=self.check_every, dt_max=self.dt_max, scheme=self.scheme, rtol=self.rtol,
                             atol=self.atol, sample_dt=self.sample_dt)

    def config_json(self) -> dict:
        """Everything that determines the numbers (the resume fingerprint): the settings as run,
        with the scheme's defaults filled in."""
        cfg = self.sim_config()
        out = {"format": FORMAT_VERSION, "preset": self.preset, "reference": self.reference,
               "horizon": self.horizon, "scheme": cfg.scheme, "dt": cfg.dt, "dtype": self.dtype, "chunk": self.chunk,
               "check_every": self.check_every, "set": {k: _plain(v) for k, v in self.sets.items()},
               "axes": [a.to_json() for a in self.axes]}
        if cfg.auto:
            out["dt_max"] = cfg.dt_max
        if cfg.stiff:
            out.update(rtol=cfg.rtol, atol=cfg.atol, sample_dt=cfg.sample_dt)
        if self.sensitivities:  # only when asked: the fingerprints of existing sweeps stay as they were
            out["sensitivities"] = list(self.sensitivities)
        if self.sample is not None:  # the design and a hash of its points (another scipy: another study)
            out["sample"] = {**self.sample.to_json(), "values_sha256": self.sample.design().sha256}
        return out

    @property
    def dt_text(self) -> str:
        return self.sim_config().dt_text


def _plain(v):
    if isinstance(v, str):
        return v
    a = np.asarray(v, dtype=float)
    return a.tolist()


# ----------------------------------------------------------------------------- what a resume compares

def comparable(config: Mapping[str, Any]) -> dict:
    """A study's identity (:meth:`Study.config_json`) as a resume compares it: by the values that
    determine the numbers, not by how they were written.  The axes are their values (``0:1.4:6``
    and ``0.0:1.4:6``, a Python list and a CLI list of the same numbers are one grid; the spec
    text stays in study.json for the reader), ``K_eta``/``A_eta`` of ``set`` their three axes (one
    number is the same on all three), and the chunk is left out (:func:`resume_difference`
    decides where it matters)."""
    out = {k: v for k, v in config.items() if k != "chunk"}
    if isinstance(config.get("axes"), list):
        out["axes"] = [{k: v for k, v in a.items() if k != "spec"} if isinstance(a, dict) else a
                       for a in config["axes"]]
    if isinstance(config.get("set"), dict):
        out["set"] = {k: (np.broadcast_to(np.asarray(v, float), (3,)).tolist()
                          if k in P.VECTOR_NAMES and not isinstance(v, str) and np.size(v) == 1 else v)
                      for k, v in config["set"].items()}
    return out


def chunk_matters(config: Mapping[str, Any]) -> bool:
    """Whether a study's numbers depend on how its cells are split into chunks: only with RK4 and
    ``dt = "auto"``, whose lanes step on one time grid, the smallest step any live lane of the
    batch needs (:mod:`blfdsc_jax.sim.auto`), so a cell's numbers move with its batch-mates at the
    integrator-error level.  A fixed RK4 step is the same for every lane whatever its batch, and
    the stiff scheme controls each lane's step on its own (:mod:`blfdsc_jax.sim.stiff`; a batch
    only waits for its slowest lane): there a cell's numbers are its own."""
    return config.get("scheme") == "rk4" and config.get("dt") == "auto"


def lanes_per_chunk(config: Mapping[str, Any], runs_per_cell: int = 1) -> int:
    """The lanes of one chunk, min(chunk, runs): a chunk larger than the whole grid is the grid."""
    runs = int(np.prod([len(a["values"]) for a in config.get("axes", [])])) * int(runs_per_cell)
    return min(int(config.get("chunk", DEFAULT_CHUNK)), runs)


def resume_difference(old: Mapping[str, Any], new: Mapping[str, Any], runs_per_cell: int = 1) -> str | None:
    """Why a directory holding study ``old`` cannot be resumed as study ``new`` (both
    :meth:`Study.config_json`), in words; None when it can.  A different chunk does not stop a
    resume where the numbers do not depend on it (:func:`chunk_matters`): the resume then runs
    with the directory's chunk, so its chunk files are reused as they are.  ``runs_per_cell``: the
    runs one cell takes at once (a frontier's scan)."""
    a, b = comparable(old), comparable(new)
    if a != b:
        return differences(a, b)
    if chunk_matters(new) and lanes_per_chunk(old, runs_per_cell) != lanes_per_chunk(new, runs_per_cell):
        return (f"chunk {old.get('chunk')} there, {new.get('chunk')} here: with RK4 dt = auto the lanes of a "
                f"chunk share one time grid, so the results depend on the chunk; resume with chunk "
                f"{old.get('chunk')}")
    return None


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


def decimal_values(vals: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Each value as the shortest decimal (at most 15 significant digits) within ``tol`` of it.

    ``np.linspace(0, 1.4, 8)`` gives 0.19999999999999998 for 0.2, so ``ds.sel(theta0=0.2)`` would
    fail; the grid a user writes as ``0:1.4:8`` means the decimals 0, 0.2, ..., 1.4.  linspace and
    logspace are accurate to a few ulps (~1e-15 relative), so a tolerance of 1e-12 (relative to
    the axis, :func:`parse_axis`) recovers the intended decimal and never moves a value by more
    than a physically meaningless 1e-12; where no short decimal is that close (a third, say) the
    value keeps 12 or more significant digits.  Values that would collide are left as they were.
    """
    out = np.array(vals, dtype=float)
    for i, v in enumerate(out):
        for digits in range(1, 16):
            r = float(f"{v:.{digits}g}")
            if abs(r - v) <= tol[i]:
                out[i] = r
                break
    return out if len(np.unique(out)) == len(out) else np.array(vals, dtype=float)


def parse_axis(name: str, spec: Any) -> Axis:
    """SPEC: ``a:b:n`` (n points, ends included), ``log:a:b:n``, ``v1,v2,...`` or a list of numbers.

    Range values are rounded to the decimals they stand for (:func:`decimal_values`); list values
    are sorted ascending (the axis's :attr:`Axis.note` says so), so that ``ds.sel(k=slice(a, b))``
    works on every dataset."""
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
                vals = decimal_values(vals, 1e-12 * vals)  # logspace's error is relative to each value
            else:
                vals = np.linspace(a, b, n)
                vals = decimal_values(vals, np.full(n, 1e-12 * max(abs(a), abs(b))))  # linspace's: to the span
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
    note = ""
    if np.any(np.diff(vals) < 0):
        note = f"axis {name}: values sorted ascending (given {text})"
        vals = np.sort(vals)
    return Axis(name, vals.astype(float), text, note)


def parse_set_value(name: str, v: Any) -> Any:
    """A [set] value: a number, ``eq19`` for alpha_tau, or three numbers (a list or ``"a,b,c"``) for
    the Euler axes of K_eta / A_eta (a :class:`~blfdsc_jax.model.params.per_axis`: one lane)."""
    if name not in P.CANONICAL_NAMES:
        raise StudyError(f"unknown parameter {name!r} in [set]; known: {', '.join(P.CANONICAL_NAMES)}")
    if name == "alpha_tau" and isinstance(v, str) and v.strip().lower() == P.EQ19:
        return P.EQ19
    axes = f" or three (the phi, theta, psi axes, e.g. {name} = [15, 20, 25])" if name in P.VECTOR_NAMES else ""
    rule = f"set {name}: takes one number{axes}, got {v!r}"
    if isinstance(v, (list, tuple)):
        if name not in P.VECTOR_NAMES or len(v) != 3:
            raise StudyError(rule)
        return P.per_axis(*(_num(f"set {name}", x) for x in v))
    if isinstance(v, str) and name in P.VECTOR_NAMES and "," in v:
        parts = v.split(",")
        if len(parts) != 3:
            raise StudyError(rule)
        return P.per_axis(*(_num(f"set {name}", x) for x in parts))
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
    if "scheme" in raw:
        st.scheme = str(raw["scheme"])
    if "dt" in raw:
        st.dt = "auto" if raw["dt"] == "auto" else _num(f"{where}: dt", raw["dt"])
    for key in ("dt_max", "rtol", "atol", "sample_dt"):
        if key in raw:
            setattr(st, key, _num(f"{where}: {key}", raw[key]))
    st.dtype = str(raw.get("dtype", st.dtype))
    if "chunk" in raw:
        st.chunk = _int(f"{where}: chunk", raw["chunk"])
    if "check_every" in raw:
        st.check_every = _int(f"{where}: check_every", raw["check_every"])
    if "sensitivities" in raw:
        st.sensitivities = parse_sensitivities(f"{where}: sensitivities", raw["sensitivities"])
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
    fr = raw.get("frontier", {})
    if not isinstance(fr, Mapping):
        raise StudyError(f"{where}: [frontier] must be a table of {', '.join(FRONTIER_KEYS)}")
    for k in fr:
        if k not in FRONTIER_KEYS:
            raise StudyError(f"{where}: unknown frontier key {k!r}; allowed: {', '.join(FRONTIER_KEYS)}")
    st.frontier = dict(fr)
    if "sample" in raw:
        try:
            st.sample = SM.parse_sample_table(raw["sample"], where)
        except SM.SampleError as e:
            raise StudyError(str(e)) from None
    return st


def parse_sensitivities(where: str, v: Any) -> tuple:
    """A study's ``sensitivities``: a list of canonical parameter names (or one name), each once."""
    from ..sim.sensitivity import check_names

    items = [v] if isinstance(v, str) else v
    if not isinstance(items, (list, tuple)) or not all(isinstance(n, str) for n in items):
        raise StudyError(f"{where}: must be a list of parameter names, got {v!r}")
    try:
        return check_names(tuple(n.strip() for n in items))
    except P.ParameterError as e:
        raise StudyError(f"{where}: {str(e).removeprefix('sensitivity: ')}") from None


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
                    reference=None, horizon=None, dt=None, chunk=None, dt_max=None, dtype=None, scheme=None, rtol=None,
                    atol=None, sample_dt=None, sensitivities=None) -> Study:
    """Command-line options override the study file: an --axis replaces (or adds) that axis,
    a --set fixes a parameter (removing a study axis of that name).  A --scheme of the other
    family (rk4 against the stiff ones) without --dt drops the file's dt and dt_max, which were
    chosen for the file's scheme: ``blfdsc sweep studies/default.toml --scheme stiff`` is the
    stiff scheme's adaptive steps, not fixed Rosenbrock steps of RK4's 2.5e-5 s.  Likewise
    ``--scheme rk4`` drops the file's rtol, atol and sample_dt, and a fixed ``--dt`` its dt_max
    (given anyway they would change nothing, which is refused: :func:`blfdsc_jax.sim.config.check_unused`)."""
    sets = dict(sets or {})
    family = lambda name: "rk4" if str(name).strip() == "rk4" else "stiff"  # noqa: E731
    if scheme is not None and family(scheme) != family(st.scheme) and dt is None:
        st.dt = None
        if dt_max is None:
            st.dt_max = None
    if scheme is not None and family(scheme) == "rk4" != family(st.scheme):  # the file's stiff-only settings
        for key, v in (("rtol", rtol), ("atol", atol), ("sample_dt", sample_dt)):
            if v is None:
                setattr(st, key, None)
    if dt is not None and dt != "auto" and dt_max is None:  # a fixed --dt: the file's cap of dt auto is moot
        st.dt_max = None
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
    if dtype is not None:
        st.dtype = dtype
    for key, v in (("scheme", scheme), ("rtol", rtol), ("atol", atol), ("sample_dt", sample_dt)):
        if v is not None:
            setattr(st, key, v)
    if sensitivities is not None:
        st.sensitivities = parse_sensitivities("sensitivity", list(sensitivities))
    return st


def check_study(st: Study) -> None:
    """Every rule a study must satisfy before anything is written."""
    names = [a.name for a in st.axes]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise StudyError(f"axis {sorted(dup)[0]!r} is given twice")
    for a in st.axes:
        if a.name in st.sets:
            raise StudyError(f"{a.name} is both an axis and fixed in [set]")
    try:
        SM.check_sample(st)
    except SM.SampleError as e:
        raise StudyError(str(e)) from None
    if st.reference not in REFERENCES:
        raise StudyError(f"reference must be one of {', '.join(REFERENCES)}, got {st.reference!r}")
    if st.dtype not in ("float64", "float32"):
        raise StudyError(f"dtype must be float64 or float32, got {st.dtype!r}")
    try:
        st.sim_config()  # the time rules, the scheme and its tolerances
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
    if st.heatmaps and not st.axes:
        raise StudyError("heatmap: the study has no [axes] to draw")
    axes = st.axis_values
    if st.sample is not None and st.heatmaps:  # an entry's maps reduce the samples (e.g. reduce = "mean")
        axes = {**axes, "sample": np.arange(st.sample.size, dtype=float)}
    try:
        plots = study_plots(st.heatmaps, axes)
    except PlotError as e:
        raise StudyError(str(e)) from None
    for _, view in plots:  # a derivative is a variable of the results only when the study asks for it
        parts = V.derivative_parts(getattr(view, "metric", ""))
        if parts and parts[1] not in st.sensitivities:
            raise StudyError(f"heatmap metrics: {view.metric!r} needs sensitivities = [\"{parts[1]}\"] in the study "
                             f"(or --sensitivity {parts[1]})")
    try:
        P.resolve(st.sets, preset=st.preset)
    except P.ParameterError as e:
        raise StudyError(str(e)) from None


def check_cells(st: Study, flat: Mapping[str, np.ndarray], reasons: np.ndarray) -> None:
    """A study must have a valid cell: one whose every cell breaks a rule is bad input, naming each
    rule, how many cells break it and the value when it is the same in all of them (a partly
    invalid grid is fine: those cells are masked, :func:`invalid_reasons`)."""
    if np.any(reasons == ""):
        return
    parts = []
    for rule, count in zip(*np.unique(reasons, return_counts=True)):
        name = rule.split()[0]
        vals = np.unique(np.asarray(flat[name])[reasons == rule], axis=0) if name in flat else ()
        got = f", got {name} = {np.asarray(vals[0]).tolist()}" if len(vals) == 1 else ""
        parts.append(rule + got + ("" if st.n_cells == 1 else f" ({count} cells)"))
    head = "the study's only cell is invalid" if st.n_cells == 1 else f"all {st.n_cells} cells of the study are invalid"
    raise StudyError(f"{head}: " + "; ".join(parts))


# ----------------------------------------------------------------------------- grid

def grid_values(st: Study) -> dict[str, np.ndarray]:
    """Flat canonical arrays (leading axis = cells, C order over the axes, then the sampled points)
    for every parameter."""
    mesh = np.meshgrid(*[a.values for a in st.axes], indexing="ij") if st.axes else []
    values: dict[str, Any] = dict(st.sets)
    for a, m in zip(st.axes, mesh):
        values[a.name] = m.reshape(-1)
    if st.sample is not None:  # every grid cell runs the same points (common random numbers), sample last
        design = st.sample.design()
        n_grid = int(np.prod([len(a.values) for a in st.axes])) if st.axes else 1
        for a in st.axes:
            values[a.name] = np.repeat(values[a.name], st.sample.size)
        for name, v in design.values.items():
            values[name] = np.tile(v, n_grid)
    res = P.broadcast(P.resolve(values, preset=st.preset))
    n = st.n_cells
    out = {}
    for k, v in res.items():
        tail = (3,) if k in P.VECTOR_NAMES else ()
        out[k] = np.ascontiguousarray(np.broadcast_to(v, (n,) + tail) if v.shape[:1] != (n,) else v)
    return out


def invalid_reasons(st: Study, flat: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per cell: '' if valid, else the first rule it breaks (the rules of ``blfdsc list params``)."""
    return R.invalid_reasons(flat, st.reference)
