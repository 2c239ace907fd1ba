"""Monte-Carlo designs: a study's ``[sample]`` table → distributions, a design, the sampled values.

A sampled study draws ``n`` values of each parameter of ``[sample.params]`` from its distribution
and runs each grid cell of ``[axes]`` (or the one cell) at the same ``n`` points (common random
numbers), as an extra ``sample`` dimension of the dataset (:func:`blfdsc_jax.study.spec.grid_values`).

Distributions (:class:`Distribution`): ``uniform`` on [LO, HI], ``normal`` with MEAN and STD,
optionally truncated to [LO, HI], and ``loguniform`` on [LO, HI] (0 < LO).  Designs
(:func:`unit_design`) on the unit cube, mapped through each distribution's quantile function:
scrambled Sobol points (``sobol``, the default; ``scipy.stats.qmc.Sobol``, n a power of 2),
Latin hypercube (``lhs``, ``scipy.stats.qmc.LatinHypercube``) or independent uniforms (``random``),
all from one seed, so the same spec gives the same points.  ``indices = true`` runs the Saltelli
design of Sobol indices instead (:func:`saltelli_design`: A, B and the d matrices AB_i of
:mod:`blfdsc_jax.study.sobol`).

Everything a sample spec can get wrong is a :class:`SampleError` (one line naming the key or
option and the rule) raised here or in :func:`check_sample`, before anything runs; the study
(:mod:`.spec`) and the command line turn it into theirs.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..model import params as P

KINDS = ("uniform", "normal", "loguniform")
METHODS = ("sobol", "lhs", "random")
SAMPLE_KEYS = ("n", "method", "seed", "indices", "params")
DEFAULT_N = 1024
DEFAULT_SEED = 0
U_EDGE = 2.0 ** -53
"""The unit-cube points are kept in [U_EDGE, 1 - U_EDGE] before a quantile function: a scrambled
Sobol or random point can be exactly 0 (probability ~2^-53), where a normal's quantile is -inf.
Moving such a point by 1.1e-16 moves no sample by more than a quantile's slope times that."""
MIN_TRUNCATED_MASS = 1e-12
"""A truncated normal must keep at least this probability between its bounds (else the bounds lie
so far in a tail, > 7 standard deviations, that the quantile function loses its digits)."""


class SampleError(ValueError):
    """A bad sample spec; one line naming the sampled parameter (or key) and the rule."""


def _error(text: str) -> SampleError:
    return SampleError(text)


@dataclass(frozen=True)
class Distribution:
    """One sampled parameter's distribution.  ``kind``: uniform (``a`` = LO, ``b`` = HI), normal
    (``a`` = MEAN, ``b`` = STD; ``lo``/``hi``: truncation bounds or None) or loguniform (LO, HI)."""

    kind: str
    a: float
    b: float
    lo: float | None = None
    hi: float | None = None

    @property
    def text(self) -> str:
        """The CLI form: ``uniform:LO:HI``, ``normal:MEAN:STD[:LO:HI]``, ``loguniform:LO:HI``."""
        parts = [self.kind, f"{self.a:g}", f"{self.b:g}"]
        if self.lo is not None:
            parts += [f"{self.lo:g}", f"{self.hi:g}"]
        return ":".join(parts)

    def to_json(self) -> dict:
        out = {"kind": self.kind}
        if self.kind == "normal":
            out.update(mean=self.a, std=self.b)
            if self.lo is not None:
                out.update(lo=self.lo, hi=self.hi)
        else:
            out.update(lo=self.a, hi=self.b)
        return out

    @property
    def support(self) -> tuple[float, float]:
        """The interval the values lie in (±inf for an untruncated normal)."""
        if self.kind == "normal":
            return (-math.inf if self.lo is None else self.lo, math.inf if self.hi is None else self.hi)
        return (self.a, self.b)

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """The quantile function: unit-cube coordinates ``u`` → values of this distribution."""
        u = np.clip(np.asarray(u, float), U_EDGE, 1.0 - U_EDGE)
        if self.kind == "uniform":
            return self.a + u * (self.b - self.a)
        if self.kind == "loguniform":
            return np.exp(math.log(self.a) + u * (math.log(self.b) - math.log(self.a)))
        from scipy import stats

        if self.lo is None:
            return stats.norm.ppf(u, loc=self.a, scale=self.b)
        return stats.truncnorm.ppf(u, (self.lo - self.a) / self.b, (self.hi - self.a) / self.b, loc=self.a,
                                   scale=self.b)

    def scipy(self):
        """The same distribution as a frozen ``scipy.stats`` distribution (tests compare against it)."""
        from scipy import stats

        if self.kind == "uniform":
            return stats.uniform(self.a, self.b - self.a)
        if self.kind == "loguniform":
            return stats.loguniform(self.a, self.b)
        if self.lo is None:
            return stats.norm(self.a, self.b)
        return stats.truncnorm((self.lo - self.a) / self.b, (self.hi - self.a) / self.b, loc=self.a, scale=self.b)


def _number(where: str, v: Any) -> float:
    """A finite number (the rule and wording of :func:`blfdsc_jax.study.spec._num`; spec imports this
    module, so it cannot be imported from here)."""
    if isinstance(v, bool):
        raise _error(f"{where}: {v!r} is not a number")
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise _error(f"{where}: {v!r} is not a number") from None
    if not math.isfinite(x):
        raise _error(f"{where}: {v!r} is not a finite number")
    return x


def make_distribution(name: str, kind: str, values) -> Distribution:
    """A checked :class:`Distribution` of parameter ``name``: ``kind`` and its numbers (LO, HI; MEAN,
    STD; or MEAN, STD, LO, HI), with messages ``sample NAME: ...`` naming the rule broken."""
    where = f"sample {name}"
    kind = str(kind).strip().lower()
    if kind not in KINDS:
        raise _error(f"{where}: unknown distribution {kind!r}; known: uniform:LO:HI, normal:MEAN:STD[:LO:HI], "
                     "loguniform:LO:HI")
    nums = [_number(where, v) for v in values]
    shown = ":".join([kind] + [f"{v:g}" for v in nums])
    if kind == "normal":
        if len(nums) not in (2, 4):
            raise _error(f"{where}: normal takes MEAN:STD or MEAN:STD:LO:HI (truncated to [LO, HI]), got {shown!r}")
        mean, std = nums[:2]
        if not std > 0:
            raise _error(f"{where}: normal needs STD > 0, got {shown!r}")
        if len(nums) == 2:
            return Distribution("normal", mean, std)
        lo, hi = nums[2:]
        if not lo < hi:
            raise _error(f"{where}: reversed or empty truncation bounds in {shown!r} (need LO < HI)")
        from scipy import stats

        mass = stats.norm.cdf(hi, mean, std) - stats.norm.cdf(lo, mean, std)
        if not mass >= MIN_TRUNCATED_MASS:
            raise _error(f"{where}: the truncation [{lo:g}, {hi:g}] keeps no probability of normal:{mean:g}:{std:g} "
                         f"(mass {mass:.2g} < {MIN_TRUNCATED_MASS:g}); move the bounds towards the mean")
        return Distribution("normal", mean, std, lo, hi)
    if len(nums) != 2:
        raise _error(f"{where}: {kind} takes LO:HI, got {shown!r}")
    lo, hi = nums
    if not lo < hi:
        raise _error(f"{where}: reversed or empty bounds in {shown!r} (need LO < HI)")
    if kind == "loguniform" and not lo > 0:
        raise _error(f"{where}: loguniform needs LO > 0, got {shown!r}")
    return Distribution(kind, lo, hi)


def parse_distribution(name: str, spec: Any) -> Distribution:
    """A sampled parameter's spec: ``"uniform:LO:HI"`` (the CLI's ``--sample NAME=...`` form, also in a
    study file), or a table ``{ uniform = [LO, HI] }``, ``{ normal = [MEAN, STD] }`` (optionally
    ``lo = ..., hi = ...``, or ``normal = [MEAN, STD, LO, HI]``: truncated), ``{ loguniform = [LO, HI] }``."""
    if name not in P.CANONICAL_NAMES:
        raise _error(f"unknown sampled parameter {name!r}; known: {', '.join(P.CANONICAL_NAMES)}")
    where = f"sample {name}"
    if isinstance(spec, str):
        kind, *values = [s.strip() for s in spec.split(":")]
        return make_distribution(name, kind, values)
    if isinstance(spec, Mapping):
        kinds = [k for k in spec if k not in ("lo", "hi")]
        if len(kinds) != 1:
            raise _error(f"{where}: give exactly one distribution ({', '.join(KINDS)}), got {dict(spec)!r}")
        kind = kinds[0]
        values = spec[kind]
        if not isinstance(values, (list, tuple)):
            raise _error(f"{where}: {kind} takes a list of numbers, e.g. {kind} = [0.0, 1.0], got {values!r}")
        values = list(values)
        if "lo" in spec or "hi" in spec:
            if str(kind).lower() != "normal" or len(values) != 2 or "lo" not in spec or "hi" not in spec:
                raise _error(f"{where}: lo and hi truncate a normal = [MEAN, STD], both together")
            values += [spec["lo"], spec["hi"]]
        return make_distribution(name, kind, values)
    raise _error(f"{where}: {spec!r} is not a distribution (e.g. \"uniform:0:1\" or {{ uniform = [0.0, 1.0] }})")


@dataclass
class SampleSpec:
    """A study's Monte-Carlo design: ``n`` points of the parameters ``params`` (name → distribution,
    in order) by ``method`` from ``seed``; ``indices``: run the Saltelli design of Sobol indices
    (n(d + 2) points: A, B and each AB_i) for the targets named (True: :data:`DEFAULT_TARGETS`)."""

    params: dict = field(default_factory=dict)
    n: int = DEFAULT_N
    method: str = "sobol"
    seed: int = DEFAULT_SEED
    indices: tuple = ()

    @property
    def names(self) -> tuple:
        return tuple(self.params)

    @property
    def size(self) -> int:
        """Points the design runs per grid cell: n, or n(d + 2) for the Saltelli design."""
        return self.n * (len(self.params) + 2) if self.indices else self.n

    def to_json(self) -> dict:
        out = {"n": self.n, "method": self.method, "seed": self.seed,
               "params": {k: d.to_json() for k, d in self.params.items()}}
        if self.indices:
            out["indices"] = list(self.indices)
        return out

    def design(self) -> "Design":
        """The points (cached: the values are drawn once per spec)."""
        key = repr(self.to_json())
        if getattr(self, "_design_key", None) != key:
            self._design, self._design_key = make_design(self), key
        return self._design


DEFAULT_TARGETS = ("success", "rms_position_error", "max_abs_pitch", "barrier_ratio", "filter_error")
"""What ``indices = true`` computes Sobol indices of: the success indicator (status ok) and the
smooth metrics a study asks about most (:mod:`blfdsc_jax.study.sobol`)."""


def _int(where: str, v: Any, lo: int) -> int:
    if isinstance(v, bool):
        raise _error(f"{where} must be an integer >= {lo}, got {v!r}")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise _error(f"{where} must be an integer >= {lo}, got {v!r}") from None
    if not math.isfinite(f) or f != int(f) or f < lo:
        raise _error(f"{where} must be an integer >= {lo}, got {v!r}")
    return int(f)


def parse_n(where: str, v: Any) -> int:
    return _int(where, v, 1)


def parse_seed(where: str, v: Any) -> int:
    seed = _int(where, v, 0)
    if seed >= 2 ** 63:
        raise _error(f"{where} must be below 2**63, got {v!r}")
    return seed


def parse_method(where: str, v: Any) -> str:
    m = str(v).strip().lower()
    if m not in METHODS:
        raise _error(f"{where} must be one of {', '.join(METHODS)}, got {v!r}")
    return m


def parse_indices(where: str, v: Any) -> tuple:
    """``indices``: true (the default targets), false, or a list of targets (``success`` or metrics)."""
    if isinstance(v, bool):
        return DEFAULT_TARGETS if v else ()
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, (list, tuple)) or not items or not all(isinstance(t, str) for t in items):
        raise _error(f"{where} must be true, false or a list of metric names (or \"success\"), got {v!r}")
    return check_targets(where, tuple(t.strip() for t in items))


def check_targets(where: str, targets: tuple) -> tuple:
    """Sobol-index targets: ``success`` or metrics of the results that are numbers or booleans, each once."""
    from . import variables as V

    for t in targets:
        if t != "success" and V.kind(t) not in ("number", "bool"):
            raise _error(f"{where}: {t!r} is not \"success\" or a number or boolean metric (blfdsc list metrics)")
    if len(set(targets)) != len(targets):
        raise _error(f"{where}: a target is named twice")
    return targets


def parse_sample_table(raw: Any, where: str) -> SampleSpec:
    """A study file's ``[sample]`` table (``n``, ``method``, ``seed``, ``indices`` and ``[sample.params]``)."""
    if not isinstance(raw, Mapping):
        raise _error(f"{where}: [sample] must be a table of {', '.join(SAMPLE_KEYS)}")
    for k in raw:
        if k not in SAMPLE_KEYS:
            raise _error(f"{where}: unknown sample key {k!r}; allowed: {', '.join(SAMPLE_KEYS)}")
    sp = SampleSpec()
    if "n" in raw:
        sp.n = parse_n("sample n", raw["n"])
    if "method" in raw:
        sp.method = parse_method("sample method", raw["method"])
    if "seed" in raw:
        sp.seed = parse_seed("sample seed", raw["seed"])
    if "indices" in raw:
        sp.indices = parse_indices("sample indices", raw["indices"])
    params = raw.get("params", {})
    if not isinstance(params, Mapping):
        raise _error(f"{where}: [sample.params] must be a table of NAME = DISTRIBUTION")
    sp.params = {k: parse_distribution(k, v) for k, v in params.items()}
    return sp


def check_sample(st) -> None:
    """The rules of a study's sample spec that involve the rest of the study (and the design's own)."""
    sp = st.sample
    if sp is None:
        return
    if not sp.params:
        raise _error("sample: no parameter is sampled (give [sample.params] NAME = DISTRIBUTION, or --sample "
                     "NAME=DIST)")
    for a in st.axes:
        if a.name in sp.params:
            raise _error(f"sample {a.name}: is also an axis; a parameter is either sampled or on the grid")
    for name in sp.params:
        if name in st.sets:
            raise _error(f"sample {name}: is also fixed in [set] (or --set); a parameter is either sampled or fixed")
    if sp.method == "sobol" and sp.n & (sp.n - 1):
        lo = 1 << (sp.n.bit_length() - 1)
        raise _error(f"sample n: scrambled Sobol points keep their balance only for a power of 2, got {sp.n} "
                     f"(use {lo} or {2 * lo}, or method lhs or random)")
    if sp.indices and sp.n < 2:
        raise _error(f"sample n: the Sobol indices need n >= 2 (their estimators divide by a variance), got {sp.n}")


# ----------------------------------------------------------------------------- designs


@dataclass
class Design:
    """The sampled points: ``values`` (name → (size,) array), ``block`` (size,) labels (``"A"`` for a
    plain design; ``A``, ``B``, ``AB:<name>`` for the Saltelli one) and the unit-cube points."""

    values: dict
    block: np.ndarray
    unit: np.ndarray

    @property
    def sha256(self) -> str:
        """A hash of the values (in the study's fingerprint: another scipy drawing other points for the
        same spec is another study, never resumed into this one's chunks)."""
        h = hashlib.sha256()
        for k in sorted(self.values):
            h.update(k.encode() + b"\0" + np.ascontiguousarray(self.values[k], np.float64).tobytes())
        return h.hexdigest()


def unit_design(n: int, d: int, method: str, seed: int) -> np.ndarray:
    """``n`` points in the unit cube [0, 1)^d (shape (n, d)) by ``method`` from ``seed``."""
    from scipy.stats import qmc

    rng = np.random.default_rng(seed)
    if method == "sobol":
        return qmc.Sobol(d, scramble=True, rng=rng).random_base2(int(round(math.log2(n))))
    if method == "lhs":
        return qmc.LatinHypercube(d, rng=rng).random(n)
    return rng.random((n, d))


def make_design(sp: SampleSpec) -> Design:
    """The points of ``sp``: n points of the d distributions; with ``indices`` the Saltelli design,
    A and B from one 2d-dimensional design (its first d and last d columns, the construction of
    ``scipy.stats.sobol_indices``), then AB_i = A with column i from B, for each i."""
    names, d = list(sp.params), len(sp.params)
    if not sp.indices:
        u = unit_design(sp.n, d, sp.method, sp.seed)
        block = np.full(sp.n, "A")
    else:
        ab = unit_design(sp.n, 2 * d, sp.method, sp.seed)
        a, b = ab[:, :d], ab[:, d:]
        pages = [a, b]
        for i in range(d):
            page = a.copy()
            page[:, i] = b[:, i]
            pages.append(page)
        u = np.concatenate(pages)
        block = np.concatenate([np.full(sp.n, "A"), np.full(sp.n, "B")]
                               + [np.full(sp.n, f"AB:{nm}") for nm in names]).astype(str)
    values = {nm: sp.params[nm].ppf(u[:, j]) for j, nm in enumerate(names)}
    return Design(values, np.asarray(block).astype(str), u)


def describe(sp: SampleSpec) -> str:
    """One line: what is sampled and how (for the CLI's opening line and the figures' titles)."""
    how = {"sobol": "scrambled Sobol", "lhs": "Latin hypercube", "random": "random"}[sp.method]
    what = f"Saltelli design n = {sp.n} ({sp.size} points)" if sp.indices else f"n = {sp.n}"
    return f"{how} {what}, seed {sp.seed}: " + ", ".join(f"{k} ~ {d.text}" for k, d in sp.params.items())
