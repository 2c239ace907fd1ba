"""Heatmaps of sweep results: two axes shown (or one, as a line or a strip), the others fixed
(``at``) or reduced (:mod:`.views` says what is drawn; this module only draws it).

Numerically unresolved cells are hatched, invalid configurations grey, each with a legend entry:
neither is ever drawn as a controller failure.  Cells whose run ended early at a controller event
are marked with a dot (the value holds up to the event), cells whose metric rests on constants
that were not located to tolerance are dotted over (``constants_converged``), cells reduced over fewer than all of
their cells with a +.  Condition boundaries are contour lines.  Every figure's title ends with
what was run (:func:`blfdsc_jax.study.canvas.footer`).
"""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors as mcolors  # noqa: E402
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..sim.config import STATUS  # noqa: E402
from . import canvas  # noqa: E402
from .largest import largest_heatmap  # noqa: E402
from .variables import METRIC_INFO  # noqa: E402
from .views import Largest, View, dataset_kind, slice_view, study_plots  # noqa: E402

# metric: (quantity with its unit, the rule its contour marks or None, kind, contour level or None);
# the title is "quantity: rule", the colour bar (or the line's y axis) says the quantity.
# Other metrics: their long name and unit, drawn by their kind.
METRICS = {
    "conditions_margin": (r"gain-condition margin $k_\zeta / k_{req}$ with $\bar\delta$",
                          r"(46)-(48) hold where $\geq 1$", "log", 1.0),
    "conditions_margin_hat": (r"gain-condition margin $k_\zeta / \hat k_{req}$ with measured $\hat\delta$",
                              r"(46)-(48) hold where $\geq 1$", "log", 1.0),
    "blf_held": (r"barrier held: $|e_\theta(0)| < k_\theta$ and $\max|e_\theta| < k_\theta$", None, "bool", None),
    "pitch_held": (r"pitch held: $\max|\theta| < \pi/2$", None, "bool", None),
    "rms_position_error": (r"RMS tracking error $\|e_\zeta\|$, last quarter (m)", None, "log", None),
    "final_position_error": (r"final tracking error $\|e_\zeta(T)\|$ (m)", None, "log", None),
    "filter_error": (r"DSC filter error $\sup\|\tilde\eta\|$ (rad)", None, "log", None),
    "k_theta_margin": (r"$k_\theta^* - k_\theta$ (rad)", r"(34) satisfied where $\geq 0$", "diverging", 0.0),
    "barrier_ratio": (r"barrier use $\max|e_\theta| / k_\theta$", None, "linear", 1.0),
    "max_abs_pitch": (r"$\max|\theta|$ (rad)", None, "linear", math.pi / 2),
    "eps1": (r"$\epsilon_1 = \sup\|\ddot\eta_d\|$ (rad/s$^2$)", None, "log", None),
    "eps2": (r"$\epsilon_2 = \sup\|\dot\eta_d\|$ (rad/s)", None, "log", None),
    "status": ("run status", None, "flag", None),
    "ub_tau1_term": (r"ultimate-bound term $(\tau_1 \epsilon_1)^2$ of (53) (rad$^2$)", None, "log", None),
    "ub_tau2_term": (r"ultimate-bound term $(\tau_2 \epsilon_2)^2$ of (53) (rad$^2$)", None, "log", None),
    "alpha_hat": (r"measured Lemma 1 constant $\hat\alpha$", None, "log", None),
    "k_req": (r"required gain $k_{req}$ of (46)-(48) with $\bar\delta$ (1/s)", None, "log", None),
}
LABEL_WIDTH = 55
"""Characters per line of a colour bar's or a y axis's label (wrapped by :func:`.canvas.wrap`)."""
STATUS_COLORS = {"ok": "#4daf4a", "barrier_breached": "#e41a1c", "filter_escaped": "#984ea3",
                 "pitch_exceeded": "#ff7f00", "numerically_unresolved": "#ffffff", "invalid_config": "#bdbdbd"}
MARKS = {  # mask of a Slice → (patch style, legend label)
    "novalue": (dict(facecolor="#7f7f7f", edgecolor="#333333", hatch="//"), "no value (the run ended before it was measured)"),
    "invalid": (dict(facecolor="#bdbdbd", edgecolor="none"), "invalid configuration"),
    "unresolved": (dict(facecolor="white", edgecolor="#555555", hatch="xxx"), "numerically unresolved"),
}
EVENT_LABEL = "run ended early at a controller event (value up to it)"
EVENT_MARK = dict(marker="o", ms=5, mfc="k", mec="w", ls="none")
UNLOCATED_LABEL = "constants not located to tolerance (value uncertain; constants_converged)"
UNLOCATED_MARK = dict(fill=False, hatch="...", edgecolor="#222222")
UNLOCATED_POINT = dict(marker="x", ms=8, mec="#222222", mew=1.5, ls="none")
PARTIAL_LABEL = "reduced over only some of its cells (the rest invalid, unresolved or without value)"
PARTIAL_MARK = dict(marker="P", ms=8, mfc="w", mec="k", ls="none")


def style(ds, view: View) -> tuple[str, str, str, float | None]:
    """(title, quantity, kind, contour level) of a view.  The quantity (with its unit) labels the
    colour bar or the line's y axis; the title adds the rule the contour marks.  Kinds: 'log',
    'linear', 'diverging', 'fraction', 'bool' or 'flag'."""
    if view.metric in METRICS:
        quantity, rule, kind, level = METRICS[view.metric]
    else:
        attrs = ds[view.metric].attrs
        long_name = attrs.get("long_name", METRIC_INFO.get(view.metric, (view.metric,))[0])
        units = attrs.get("units", "")
        quantity, rule = long_name + (f" ({units})" if units and units != "1" else ""), None
        kind, level = {"bool": "bool", "flag": "flag"}.get(view.kind, "linear"), None
    if view.component:
        quantity += f", component {view.component}"
    reduced = [d for d in ds["status"].dims if d not in (view.x, view.y) and d not in view.at]
    if kind == "bool" and view.reduction == "mean" and reduced:
        kind, quantity = "fraction", f"fraction of cells with {quantity}"
    return quantity + (f": {rule}" if rule else ""), quantity, kind, level


def heatmap(ds, view: View, path: str, title_prefix: str = "", write=None) -> str:
    """Draw one view at ``path`` (PNG, PDF or SVG by its extension; written atomically, or with
    ``write(path, bytes)``, :func:`.canvas.save`): a heatmap over x and y, or along x alone a line
    (numbers) or a one-row strip (booleans, status, codes)."""
    sl = slice_view(ds, view)
    title, quantity, kind, level = style(ds, view)
    full_title = (title_prefix + ": " if title_prefix else "") + title + (f"\n{sl.text}" if sl.text else "")
    if view.y is None and kind not in ("bool", "flag"):
        return _line(ds, view, sl, path, full_title, quantity, kind, level, write)
    fig, ax = plt.subplots(figsize=(7.8, 5.6) if view.y else (7.8, 2.8))
    xs, xe = canvas.set_axis(ax, "x", view.x, sl.xs)
    if view.y:
        ys, ye = canvas.set_axis(ax, "y", view.y, sl.ys)
    else:
        ys, ye = np.array([0.5]), np.array([0.0, 1.0])
        ax.set_yticks([])
        ax.set_ylim(0, 1)
    shown = np.where(sl.unresolved | sl.invalid, np.nan, sl.values)
    if kind == "flag":
        legend = _codes(ax, ds, view, sl.values, xe, ye)
    elif kind == "bool":
        cmap = mcolors.ListedColormap(["#d7301f", "#1a9850"])
        ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap=cmap, vmin=0, vmax=1, edgecolors="face")
        legend = [mpatches.Patch(facecolor="#1a9850", label="holds"), mpatches.Patch(facecolor="#d7301f", label="fails")]
        legend += _contour(ax, xs, ys, shown, 0.5, "boundary")
    else:
        legend = _numbers(fig, ax, shown, kind, level, quantity, xs, ys, xe, ye)
    legend += _marks(ax, sl, kind, xs, ys, xe, ye)
    if legend:
        ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.13 if view.y else -0.35),
                  ncol=min(3, len(legend)), fontsize=8, frameon=False)
    return canvas.save(fig, ax, ds, path, full_title, write)


def _codes(ax, ds, view, vals, xe, ye):
    """Categories (status, or another coded variable such as binding) in their colours."""
    if view.metric == "status":
        names, colors = list(STATUS), [STATUS_COLORS[n] for n in STATUS]
        values = np.arange(len(STATUS))
    else:
        values = np.asarray(ds[view.metric].attrs["flag_values"])
        names = str(ds[view.metric].attrs["flag_meanings"]).split()
        colors = [plt.get_cmap("tab10")(i) for i in range(len(values))]
    idx = np.full(vals.shape, np.nan)
    for i, v in enumerate(values):
        idx[vals == v] = i
    cmap = mcolors.ListedColormap(colors)
    norm = mcolors.BoundaryNorm(np.arange(len(values) + 1) - 0.5, len(values))
    ax.pcolormesh(xe, ye, np.ma.masked_invalid(idx), cmap=cmap, norm=norm, edgecolors="face")
    present = sorted({int(i) for i in idx[np.isfinite(idx)]})
    return [mpatches.Patch(facecolor=colors[i], edgecolor="k", label=names[i].replace("_", " "))
            for i in present if names[i] not in ("numerically_unresolved", "invalid_config")]


def _numbers(fig, ax, shown, kind, level, quantity, xs, ys, xe, ye):
    """A numeric map: log, linear, diverging about ``level``, or a fraction in [0, 1]; contour at
    ``level``; the colour bar labelled with the ``quantity`` (a log one with :func:`.canvas.log_ticks`)."""
    finite = shown[np.isfinite(shown)]
    norm = None
    if kind == "log":
        pos = finite[finite > 0]
        if pos.size:
            lo, hi = float(pos.min()), float(pos.max())
            if level is not None:
                lo, hi = min(lo, level / 10), max(hi, level * 10)
            if hi <= lo:
                hi = lo * 10
            norm = mcolors.LogNorm(lo, hi)
            if level is not None:  # centre the diverging map on the boundary in log space
                span = max(math.log10(hi / level), math.log10(level / lo))
                norm = mcolors.LogNorm(level / 10 ** span, level * 10 ** span)
        m = ax.pcolormesh(xe, ye, np.ma.masked_where(~(shown > 0), shown), cmap="RdYlGn" if level is not None else
                          "viridis", norm=norm, edgecolors="face")
    elif kind == "diverging":
        span = float(np.nanmax(np.abs(finite - level))) if finite.size else 1.0
        span = span or 1.0
        m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap="RdYlGn", vmin=level - span, vmax=level + span,
                          edgecolors="face")
    elif kind == "fraction":
        m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap="RdYlGn", vmin=0, vmax=1, edgecolors="face")
    else:
        m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap="viridis", edgecolors="face")
    cb = fig.colorbar(m, ax=ax)
    cb.set_label(canvas.wrap(quantity, LABEL_WIDTH), fontsize=8)
    if kind == "log" and norm is not None:
        canvas.set_log_ticks(cb.ax.yaxis, norm.vmin, norm.vmax)
    return _contour(ax, xs, ys, shown, level, f"boundary ({level:g})" if level is not None else "")


def _contour(ax, xs, ys, shown, level, label):
    """A contour line at ``level`` where the map crosses it (2-D maps with at least 4 values)."""
    if level is None or np.isfinite(shown).sum() < 4 or len(xs) < 2 or len(ys) < 2:
        return []
    if not np.nanmin(shown) < level < np.nanmax(shown):
        return []
    ax.contour(xs, ys, np.ma.masked_invalid(shown), levels=[level], colors="k", linewidths=1.5)
    return [plt.Line2D([], [], color="k", lw=1.5, label=label)]


def _marks(ax, sl, kind, xs, ys, xe, ye):
    """Hatch/grey the cells without a trustworthy value; dot the early-ended runs, + the partial reductions."""
    masks = {"novalue": ~np.isfinite(sl.values) & ~sl.unresolved & ~sl.invalid if kind != "flag"
             else np.zeros_like(sl.invalid), "invalid": sl.invalid, "unresolved": sl.unresolved}
    legend = []
    for name, mask in masks.items():
        patch_style, text = MARKS[name]
        canvas.mark_cells(ax, mask, xe, ye, **patch_style)
        if mask.any():
            legend.append(mpatches.Patch(**patch_style, label=text))
    ok = np.isfinite(sl.values) & ~sl.unresolved & ~sl.invalid
    unloc = sl.unlocated & ok
    canvas.mark_cells(ax, unloc, xe, ye, **UNLOCATED_MARK)
    if unloc.any():
        legend.append(mpatches.Patch(**UNLOCATED_MARK, label=UNLOCATED_LABEL))
    jj, ii = np.nonzero(sl.events & ok)
    if len(ii) and kind != "flag":  # a status map shows the events itself
        ax.plot(xs[ii], ys[jj], **EVENT_MARK)
        legend.append(plt.Line2D([], [], label=EVENT_LABEL, **EVENT_MARK))
    jj, ii = np.nonzero(sl.partial & ok)
    if len(ii):  # right of the cell centre, beside an event dot
        ax.plot(xs[ii] + 0.3 * (xe[ii + 1] - xs[ii]), ys[jj], **PARTIAL_MARK)
        legend.append(plt.Line2D([], [], label=PARTIAL_LABEL, **PARTIAL_MARK))
    return legend


def _line(ds, view, sl, path, title, quantity, kind, level, write=None) -> str:
    """One shown axis, a number: the value (its ``quantity`` on the y axis) against the axis, with
    the same marks as a heatmap."""
    fig, ax = plt.subplots(figsize=(7.8, 4.2))
    xs, xe = canvas.set_axis(ax, "x", view.x, sl.xs)
    v, ok = sl.values[0], ~(sl.unresolved[0] | sl.invalid[0]) & np.isfinite(sl.values[0])
    ax.plot(xs[ok], v[ok], "o-", color="C0", label=view.label)
    legend = [plt.Line2D([], [], marker="o", color="C0", label=view.label)]
    for name, mask in (("invalid", sl.invalid[0]), ("unresolved", sl.unresolved[0]),
                       ("novalue", ~np.isfinite(v) & ~sl.unresolved[0] & ~sl.invalid[0])):
        patch_style, text = MARKS[name]
        for a, b in canvas.runs(mask):  # one span per run of neighbouring cells
            ax.axvspan(xe[a], xe[b], **patch_style)
        if mask.any():
            legend.append(mpatches.Patch(**patch_style, label=text))
    for mask, mark, text in ((sl.events[0] & ok, EVENT_MARK, EVENT_LABEL), (sl.partial[0] & ok, PARTIAL_MARK, PARTIAL_LABEL),
                             (sl.unlocated[0] & ok, UNLOCATED_POINT, UNLOCATED_LABEL)):
        if mask.any():
            ax.plot(xs[mask], v[mask], **mark)
            legend.append(plt.Line2D([], [], label=text, **mark))
    if level is not None:
        ax.axhline(level, color="k", lw=1, ls="--")
        legend.append(plt.Line2D([], [], color="k", lw=1, ls="--", label=f"boundary ({level:g})"))
    if kind == "log" and ok.any() and np.all(v[ok] > 0) and v[ok].max() > 10 * v[ok].min():
        ax.set_yscale("log")  # only over more than a decade (a narrower log axis gets unreadable labels)
        lo, hi = ax.get_ylim()
        canvas.set_log_ticks(ax.yaxis, lo, hi)
    ax.set_ylabel(canvas.wrap(quantity, LABEL_WIDTH))
    ax.grid(alpha=0.3)
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=min(3, len(legend)),
              fontsize=8, frameon=False)
    return canvas.save(fig, ax, ds, path, title, write)


def study_heatmaps(ds, out_dir: str, study=None, write=None) -> list[str]:
    """The study's figures: its ``[[heatmap]]`` entries, or the standard set over its first two axes
    (one axis: lines and strips; no axis: none).  Returns the paths written.  ``write(path, bytes)``
    writes each file (a sweep records them in its manifest; default: :func:`~.outdir.atomic_write`)."""
    axes = {d: ds[d].values for d in ds["status"].dims}
    if not axes:
        return []
    plots = study_plots(study.heatmaps if study is not None else [], axes, dataset_kind(ds))
    prefix = study.label if study is not None else ds.attrs.get("title", "")
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for name, plot in plots:
        path = os.path.join(out_dir, name)
        if isinstance(plot, Largest):
            paths.append(largest_heatmap(ds, plot, path, title_prefix=prefix, write=write))
        else:
            paths.append(heatmap(ds, plot, path, title_prefix=prefix, write=write))
    return paths
