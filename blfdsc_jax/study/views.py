"""What a heatmap shows: the request (:class:`View`), its rules (:func:`check_view`), and the 2-D (or
1-D) slice of a dataset it draws (:func:`slice_view`).  No matplotlib here: the same rules check a
study file's ``[[heatmap]]`` entries before anything is simulated (:func:`blfdsc_jax.study.spec.check_study`,
messages naming the TOML keys) and a ``blfdsc plot`` request (messages naming the flags).

Axes neither shown nor fixed are reduced: numbers and booleans over the cells that are valid and
numerically resolved (a shown cell is hatched as unresolved if any of its cells is, grey if all are
invalid, and marked when it is reduced over fewer than all of its cells); ``status`` to the worst
status by :data:`blfdsc_jax.study.variables.STATUS_SEVERITY`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from ..sim.config import STATUS
from . import variables as V

REDUCE = ("all", "any", "mean", "min", "max", "worst")
"""Reductions: ``all``/``any`` for booleans, ``mean``/``min``/``max`` for numbers and booleans
(``mean`` of a boolean: the fraction holding), ``worst`` for status."""
DEFAULT_REDUCE = {"conditions_margin": "min", "conditions_margin_hat": "min", "k_theta_margin": "min"}
"""Per-metric default reduction where it is not the kind's (numbers: max, booleans: all, status: worst)."""
CLI_NAMES = {"metric": "--metric", "x": "--x", "y": "--y", "at": "--at", "reduce": "--reduce"}
TOML_NAMES = {"metric": "metrics", "x": "x", "y": "y", "at": "at", "reduce": "reduce"}
EVENTS = ("barrier_breached", "filter_escaped", "pitch_exceeded")
ON_CONSTANTS = frozenset({
    "c", "S_x", "S_y", "L_z", "rho", "k_theta_star", "k_theta_margin", "k_theta_ok", "eps_zdd", "cond16", "cond17",
    "delta_hat", "alpha_hat", "beta", "k_req", "k_req_hat", "conditions_margin", "conditions_margin_hat",
    "conditions_hold", "conditions_hold_hat", "binding", "binding_hat", "k_zeta1", "k_zeta2", "k_zeta3", "k_zeta4",
    "eps1", "eps2", "ub_tau1_term", "ub_tau2_term", "filter_error", "max_abs_pitch", "max_abs_e_theta",
    "barrier_ratio", "min_T_zd", "max_norm_T_d", "blf_held", "pitch_held"})
"""Metrics made of the located sups / infs (:mod:`blfdsc_jax.sim.extrema`): a heatmap marks their
cells whose constants were not located to tolerance (``constants_converged`` False)."""
"""Statuses that end a run early at a controller event (its metrics hold up to the event)."""


RANK_OF_CODE = np.array([V.STATUS_SEVERITY.index(s) for s in STATUS])
CODE_OF_RANK = np.array([STATUS.index(s) for s in V.STATUS_SEVERITY])


FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}
"""A figure file's extension (any case) → the format it is written in (:func:`blfdsc_jax.study.canvas.save`)."""


def figure_format(path: str) -> str | None:
    """The format ``path``'s extension names (png, pdf or svg), None for any other."""
    import os

    return FORMATS.get(os.path.splitext(str(path))[1].lower())


class PlotError(ValueError):
    """A heatmap request that cannot be drawn; one line naming the option (or TOML key) and the rule."""


@dataclass(frozen=True)
class View:
    metric: str  # a variable of the dataset
    x: str
    y: str | None = None  # None: one axis, drawn as a line or a strip
    at: Mapping[str, float] = field(default_factory=dict)
    reduce: str | None = None  # None: the metric's default
    component: str | None = None  # label of a vector's component (x, y, z or phi, theta, psi)
    kind: str = "number"  # variables.kind of the metric

    @property
    def label(self) -> str:
        return f"{self.metric}[{self.component}]" if self.component else self.metric

    @property
    def reduction(self) -> str:
        if self.reduce:
            return self.reduce
        return {"bool": "all", "flag": "worst"}.get(self.kind, DEFAULT_REDUCE.get(self.metric, "max"))


def parse_metric(text: str) -> tuple[str, str | None]:
    """``NAME`` or ``NAME[COMPONENT]`` (a vector's component by label, x/y/z or phi/theta/psi, or index 0-2)."""
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[\s*([A-Za-z0-9_]+)\s*\])?\s*", str(text))
    if not m:
        raise PlotError(f"{text!r} is not NAME or NAME[COMPONENT]")
    return m.group(1), m.group(2)


def dataset_kind(ds) -> Callable[[str], str | None]:
    """The kind of each variable as a saved dataset holds it (also for variables the catalogue lacks)."""
    def kind(name):
        if name not in ds.data_vars:
            return None
        v = ds[name]
        if v.dtype.kind in "USO":
            return "text"
        if "flag_values" in v.attrs:
            return "flag"
        if any(d in V.COMPONENTS for d in v.dims):
            return "vector"
        return "bool" if v.dtype == bool else "number"

    return kind


def check_view(metric: str, x: str, y: str | None, at: Mapping | None, reduce: str | None,
               axes: Mapping[str, np.ndarray], kind_of: Callable[[str], str | None] = V.kind,
               names: Mapping[str, str] = CLI_NAMES, where: str = "") -> View:
    """The validated :class:`View` of a request on a grid with ``axes`` (name → values), or :class:`PlotError`."""
    def err(key, text):
        return PlotError(f"{where}{names[key]}: {text}")

    try:
        name, comp = parse_metric(metric)
    except PlotError as e:
        raise err("metric", str(e)) from None
    kind = kind_of(name)
    if kind is None:
        raise err("metric", f"{name!r} is not a variable of the results (blfdsc list metrics)")
    if kind == "text":
        raise err("metric", f"{name!r} is text (the rule an invalid cell breaks), not a value to draw; "
                            "draw 'status' for where cells are invalid")
    comp = _component(name, comp, kind, lambda t: err("metric", t))
    for key, a in (("x", x), ("y", y)):
        if a is not None and a not in axes:
            raise err(key, f"{a!r} is not an axis of the {'study' if names is TOML_NAMES else 'results'}"
                           f" ({', '.join(axes) or 'none'})")
    if x == y:
        raise err("y", f"must be another axis than {names['x']} ({x!r})")
    fixed = {}
    for k, v in (at or {}).items():
        if k not in axes:
            raise err("at", f"{k!r} is not an axis ({', '.join(axes)})")
        if k in (x, y):
            raise err("at", f"{k!r} is already shown on {names['x'] if k == x else names['y']}")
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
            raise err("at", f"{k} = {v!r} is not a number")
        lo, hi = float(np.min(axes[k])), float(np.max(axes[k]))
        if not lo - 1e-9 * max(1.0, abs(lo)) <= v <= hi + 1e-9 * max(1.0, abs(hi)):
            raise err("at", f"{k} = {v:g} is outside the axis ({lo:g} to {hi:g})")
        fixed[k] = float(v)
    reduced = [a for a in axes if a not in (x, y) and a not in fixed]
    view = View(name, x, y, fixed, reduce, comp, kind)
    _check_reduce(view, reduced, lambda t: err("reduce", t))
    return view


def _component(name, comp, kind, err):
    if kind != "vector":
        if comp is not None:
            raise err(f"{name!r} is not a vector: it has no component [{comp}]")
        return None
    dim = V.vector_dim(name)
    labels = V.COMPONENTS[dim][1]
    if comp is None:
        raise err(f"{name!r} is a vector: choose a component, e.g. {name}[{labels[0]}] ({', '.join(labels)})")
    if comp.isdigit() and int(comp) < len(labels):
        return labels[int(comp)]
    if comp not in labels:
        raise err(f"{name}[{comp}]: the components are {', '.join(labels)}")
    return comp


def _check_reduce(view: View, reduced: Sequence[str], err) -> None:
    r = view.reduce
    if r is not None and r not in REDUCE:
        raise err(f"must be one of {', '.join(REDUCE)}, got {r!r}")
    if view.kind == "flag" and view.metric != "status":
        if reduced:
            raise err(f"{view.metric!r} is a code: fix {', '.join(reduced)} with at (--at) instead of reducing")
        return
    if view.metric == "status":
        if r not in (None, "worst"):
            raise err(f"status is a category, reduced to the worst status ({' > '.join(V.STATUS_SEVERITY)}): "
                      "use worst")
        return
    if r == "worst":
        raise err(f"worst reduces status only; {view.label} is a {'boolean' if view.kind == 'bool' else 'number'}")
    if r in ("all", "any") and view.kind != "bool":
        raise err(f"{r} needs a boolean metric; {view.label} is a number: use min, max or mean")


def filename(view: View, axes_tag: bool = True) -> str:
    """The PNG name of a view: metric, then (if ``axes_tag``) ``_Y_vs_X``, the fixed values and an
    explicit reduction, so that two views never share a file."""
    parts = [view.metric + (f"_{view.component}" if view.component else "")]
    if axes_tag:
        parts.append(f"{view.y}_vs_{view.x}" if view.y else f"vs_{view.x}")
    parts += [f"at_{k}={v:g}" for k, v in view.at.items()]
    if view.reduce:
        parts.append(view.reduce)
    return "_".join(parts) + ".png"


DEFAULT_METRICS = ("conditions_margin", "conditions_margin_hat", "blf_held", "pitch_held", "rms_position_error",
                   "filter_error", "k_theta_margin", "status")
"""What a study draws when its ``[[heatmap]]`` entry (or the study) names no metrics."""
DEFAULT_REQUIRE = ("blf_held", "pitch_held")


@dataclass(frozen=True)
class Largest:
    """A ``largest`` map: per (x, y) cell, the largest value of ``along`` for which every value up to
    it passes ``require`` (:func:`blfdsc_jax.study.largest.largest_passing`)."""

    along: str
    x: str
    y: str
    require: tuple[str, ...] = DEFAULT_REQUIRE
    at: Mapping[str, float] = field(default_factory=dict)


def study_plots(entries: Sequence[Mapping], axes: Mapping[str, np.ndarray],
                kind_of: Callable[[str], str | None] = V.kind) -> list[tuple[str, View | Largest]]:
    """(file name, what to draw) for a study's ``[[heatmap]]`` entries on a grid with ``axes``.

    No entries: the first two axes with :data:`DEFAULT_METRICS` (one axis: lines and strips along
    it; none: nothing).  Every rule of :func:`check_view` applies, with messages naming the entry
    and its TOML key; two entries drawing the same file are refused.
    """
    names = list(axes)
    if not entries:
        entries = [{"x": names[0], "y": names[1]}] if len(names) > 1 else [{"x": names[0]}] if names else []
    out, seen = [], {}
    for i, h in enumerate(entries, 1):
        where = f"heatmap {i}: " if len(entries) > 1 or h else ""
        several = len(entries) > 1
        for key in ("x", "y", "largest", "reduce"):
            if key in h and not isinstance(h[key], str):
                raise PlotError(f"{where}{key}: must be a name (a string), got {h[key]!r}")
        at = h.get("at", {})
        if not isinstance(at, Mapping):
            raise PlotError(f"{where}at: must be a table {{ NAME = VALUE }}, got {at!r}")
        x, y = h.get("x", names[0] if names else None), h.get("y", names[1] if len(names) > 1 else None)
        if "largest" in h:
            plot = _largest(h, x, y, at, axes, kind_of, where)
            name = f"largest_{plot.along}" + (f"_{y}_vs_{x}" if several else "") + \
                "".join(f"_at_{k}={v:g}" for k, v in plot.at.items()) + ".png"
            items = [(name, plot)]
        else:
            metrics = h.get("metrics", DEFAULT_METRICS)
            if isinstance(metrics, str) or not all(isinstance(m, str) for m in metrics) or not metrics:
                raise PlotError(f"{where}metrics: must be a list of metric names, got {metrics!r}")
            items = []
            for m in metrics:
                view = check_view(m, x, y, at, h.get("reduce"), axes, kind_of, TOML_NAMES, where)
                items.append((filename(view, axes_tag=several), view))
        for name, plot in items:
            if name in seen:
                raise PlotError(f"{where}draws {name}, as heatmap {seen[name]} does: give it other axes or at values")
            seen[name] = i
            out.append((name, plot))
    return out


def _largest(h, x, y, at, axes, kind_of, where) -> Largest:
    for key in ("metrics", "reduce"):
        if key in h:
            raise PlotError(f"{where}{key}: does not apply to a largest map (it draws one map)")
    along = h["largest"]
    # the shown axes and `at` follow the same rules as any map (of a boolean)
    view = check_view("status", x, y, at, None, axes, kind_of, TOML_NAMES, where)
    if along not in axes or along in (x, y) or along in view.at:
        raise PlotError(f"{where}largest: {along!r} must be an axis of the study other than x, y and at "
                        f"({', '.join(axes)})")
    require = h.get("require", DEFAULT_REQUIRE)
    if isinstance(require, str) or not require or any(kind_of(r) != "bool" for r in require):
        raise PlotError(f"{where}require: must be a list of boolean metrics (e.g. blf_held, pitch_held), got {require!r}")
    if y is None:
        raise PlotError(f"{where}y: a largest map needs two axes besides {along!r}")
    return Largest(along, x, y, tuple(require), view.at)


# ----------------------------------------------------------------------------- the slice of a dataset

@dataclass
class Slice:
    """What a view draws, as arrays [y, x] (one row when the view has no y axis)."""

    values: np.ndarray  # float; status codes for status
    unresolved: np.ndarray  # bool: hatched (some reduced cell numerically unresolved)
    invalid: np.ndarray  # bool: grey (every reduced cell invalid)
    partial: np.ndarray  # bool: reduced over fewer than all its cells (the rest invalid, unresolved or no value)
    events: np.ndarray  # bool: some run ended early at a controller event (values up to it)
    unlocated: np.ndarray  # bool: the metric rests on constants some cell could not locate to tolerance
    text: str  # fixed values and the reduction, for the title
    xs: np.ndarray
    ys: np.ndarray | None


def slice_view(ds, view: View) -> Slice:
    """Select ``view.at`` (nearest grid value), reduce the other non-shown axes, and mask."""
    sub = ds.sel(dict(view.at), method="nearest") if view.at else ds
    v = sub[view.metric]
    if view.component is not None:
        v = v.sel({V.vector_dim(view.metric): view.component})
    status = sub["status"]
    unres = status == STATUS.index("numerically_unresolved")
    inval = status == STATUS.index("invalid_config")
    events = status.isin([STATUS.index(s) for s in EVENTS])
    # a metric made of located sups / infs, in a cell whose constants were not located to tolerance
    # (datasets written before the located constants have no such variable: nothing is marked)
    unloc = (~sub["constants_converged"].astype(bool) if view.metric in ON_CONSTANTS and "constants_converged" in sub
             else status != status)
    shown = [view.y, view.x] if view.y else [view.x]
    others = [d for d in status.dims if d not in shown]
    texts = [f"{k} = {float(sub[k]):.4g}" for k in view.at]
    partial = None
    if others:
        n = int(np.prod([sub.sizes[d] for d in others]))
        red = view.reduction
        if view.metric == "status":
            ranked = status.copy(data=RANK_OF_CODE[status.values])
            worst = ranked.min(others)
            values = worst.copy(data=CODE_OF_RANK[worst.values])
            v_unres, v_inval = values == STATUS.index("numerically_unresolved"), values == STATUS.index("invalid_config")
            used = (~inval).sum(others)  # invalid cells are no runs: the worst is over the others
            what = f"worst over {', '.join(others)} ({' > '.join(s.replace('_', ' ') for s in V.STATUS_SEVERITY)}; "
        else:
            good = ~(unres | inval)
            vv = v.where(good)
            used = (good & vv.notnull()).sum(others)
            if view.kind == "bool":
                b = vv.fillna(red == "all").astype(bool)
                values = {"all": lambda: b.all(others), "any": lambda: b.any(others),
                          "mean": lambda: vv.astype(float).mean(others), "min": lambda: vv.astype(float).min(others),
                          "max": lambda: vv.astype(float).max(others)}[red]().where(used > 0)
            else:
                values = getattr(vv, red)(others)
            v_unres, v_inval = unres.any(others), inval.all(others)
            what = f"{red} over {', '.join(others)} ("
        partial = (used < n) & (used > 0) & ~v_unres
        k = int(_t(partial, shown).sum())
        texts.append(what + f"{n} cells each"
                     + (f"; {k} shown cell{'s' if k != 1 else ''} over fewer, marked +)" if k else ")"))
        events = events.any(others)
        unloc = unloc.any(others)
    else:
        values, v_unres, v_inval = v, unres, inval
    arr = lambda a: _t(a, shown)  # noqa: E731
    return Slice(values=arr(values).astype(float), unresolved=arr(v_unres).astype(bool),
                 invalid=arr(v_inval).astype(bool),
                 partial=np.zeros_like(arr(v_unres), bool) if partial is None else arr(partial).astype(bool),
                 events=arr(events).astype(bool), unlocated=arr(unloc).astype(bool), text="; ".join(texts),
                 xs=np.asarray(ds[view.x].values, float), ys=None if view.y is None else np.asarray(ds[view.y].values, float))


def _t(a, shown) -> np.ndarray:
    """[y, x] (or [1, x]) values of a DataArray over the shown dims."""
    out = np.asarray(a.transpose(*shown).values)
    return out if len(shown) == 2 else out[None, :]
