"""Heatmaps of sweep results: two axes shown, the others fixed (``at``) or reduced.

Numerically unresolved cells are hatched, invalid configurations grey, each with a legend entry:
neither is ever drawn as a controller failure.  Condition boundaries are contour lines.
"""

from __future__ import annotations

import math
import os
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors as mcolors  # noqa: E402
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .figures import save_png  # noqa: E402
from ..sim.config import STATUS  # noqa: E402

REDUCE = ("all", "any", "mean", "min", "max")
AXIS_LABELS = {
    "k_zeta": r"position gain $k_\zeta$ (1/s)", "alpha_zeta": r"$\alpha_\zeta$ (1/s)", "gamma_zeta": r"$\gamma_\zeta$ (1/s)",
    "K_eta": r"attitude gain $K_\eta$ (N m s)", "A_eta": r"attitude filter gain $A_\eta$ (1/s)",
    "tau1": r"filter constant $\tau_1$ (s$^2$)", "tau2": r"filter constant $\tau_2$ (s)",
    "alpha_tau": r"filter gain $\alpha_\tau$", "k_theta": r"barrier width $k_\theta$ (rad)",
    "theta0": r"initial pitch $\theta(0)$ (rad)", "phi0": r"initial roll $\phi(0)$ (rad)",
    "psi0": r"initial yaw $\psi(0)$ (rad)", "x0": r"$x(0)$ (m)", "y0": r"$y(0)$ (m)", "z0": r"$z(0)$ (m)",
    "mass": r"mass $m_q$ (kg)", "Ixx": r"$I_{xx}$ (kg m$^2$)", "Iyy": r"$I_{yy}$ (kg m$^2$)", "Izz": r"$I_{zz}$ (kg m$^2$)",
}

# metric: (title, kind, default reduction, contour level or None)
METRICS = {
    "conditions_margin": (r"gain-condition margin $k_\zeta / k_{req}$ with $\bar\delta$ ((46)-(48) hold where $\geq 1$)",
                          "log", "min", 1.0),
    "conditions_margin_hat": (r"gain-condition margin $k_\zeta / \hat k_{req}$ with measured $\hat\delta$", "log", "min", 1.0),
    "blf_held": (r"barrier held: $|e_\theta(0)| < k_\theta$ and $\max|e_\theta| < k_\theta$", "bool", "all", None),
    "pitch_held": (r"pitch held: $\max|\theta| < \pi/2$", "bool", "all", None),
    "rms_position_error": (r"RMS tracking error $\|e_\zeta\|$, last quarter (m)", "log", "max", None),
    "final_position_error": (r"final tracking error $\|e_\zeta(T)\|$ (m)", "log", "max", None),
    "filter_error": (r"DSC filter error $\sup\|\tilde\eta\|$ (rad)", "log", "max", None),
    "k_theta_margin": (r"$k_\theta^* - k_\theta$ (rad): (34) satisfied where $\geq 0$", "diverging", "min", 0.0),
    "barrier_ratio": (r"barrier use $\max|e_\theta| / k_\theta$", "linear", "max", 1.0),
    "max_abs_pitch": (r"$\max|\theta|$ (rad)", "linear", "max", math.pi / 2),
    "eps1": (r"$\epsilon_1 = \sup\|\ddot\eta_d\|$ (rad/s$^2$)", "log", "max", None),
    "eps2": (r"$\epsilon_2 = \sup\|\dot\eta_d\|$ (rad/s)", "log", "max", None),
    "status": ("run status", "status", "max", None),
    "ub_tau1_term": (r"ultimate-bound term $(\tau_1 \epsilon_1)^2$ of (53)", "log", "max", None),
    "ub_tau2_term": (r"ultimate-bound term $(\tau_2 \epsilon_2)^2$ of (53)", "log", "max", None),
    "alpha_hat": (r"measured Lemma 1 constant $\hat\alpha$", "log", "max", None),
    "k_req": (r"required gain $k_{req}$ of (46)-(48) with $\bar\delta$ (1/s)", "log", "max", None),
}
STANDARD = ("conditions_margin", "conditions_margin_hat", "blf_held", "pitch_held", "rms_position_error",
            "filter_error", "k_theta_margin", "status")
STATUS_COLORS = {"ok": "#4daf4a", "barrier_breached": "#e41a1c", "filter_escaped": "#984ea3",
                 "pitch_exceeded": "#ff7f00", "numerically_unresolved": "#ffffff", "invalid_config": "#bdbdbd"}


class PlotError(ValueError):
    pass


def _label(name):
    return AXIS_LABELS.get(name, name)


def slice_2d(ds, metric: str, x: str, y: str, at: Mapping[str, float] | None = None, reduce: str | None = None):
    """(values[y, x], unresolved[y, x], invalid[y, x], reduction text) for a metric."""
    if metric not in ds.data_vars:
        raise PlotError(f"metric {metric!r} is not in the results; available: {', '.join(sorted(ds.data_vars))}")
    dims = list(ds[metric].dims)
    for a in (x, y):
        if a not in ds.dims:
            raise PlotError(f"{a!r} is not an axis of the results ({', '.join(d for d in ds.dims if d in ds.coords)})")
    if x == y:
        raise PlotError("--x and --y must be different axes")
    if len([d for d in dims if d not in ds.coords or d in ("xyz", "angle")]):
        raise PlotError(f"metric {metric!r} is a vector; choose a scalar metric")
    reduce = reduce or METRICS.get(metric, ("", "", "max", None))[2]
    if reduce not in REDUCE:
        raise PlotError(f"--reduce must be one of {', '.join(REDUCE)}, got {reduce!r}")
    sel = {}
    for name, val in (at or {}).items():
        if name not in ds.dims:
            raise PlotError(f"--at {name}: not an axis of the results")
        if name in (x, y):
            raise PlotError(f"--at {name}: is already the x or y axis")
        sel[name] = val
    sub = ds.sel(sel, method="nearest") if sel else ds
    status = sub["status"]
    unresolved = status == STATUS.index("numerically_unresolved")
    invalid = status == STATUS.index("invalid_config")
    v = sub[metric]
    others = [d for d in v.dims if d not in (x, y)]
    text = ", ".join(f"{k} = {float(sub[k]) if k in sub.coords else val:.4g}" for k, val in sel.items())
    if others:
        good = ~(unresolved | invalid)
        if v.dtype == bool:
            vv = v.where(good)
            red = {"all": lambda a: (a.fillna(1).astype(bool)).all(others), "any": lambda a: a.fillna(0).astype(bool).any(others),
                   "mean": lambda a: a.mean(others), "min": lambda a: a.min(others), "max": lambda a: a.max(others)}[reduce](vv)
        else:
            vv = v.where(good)
            red = getattr(vv, {"all": "min", "any": "max"}.get(reduce, reduce))(others)
        unres = unresolved.any(others)
        inval = invalid.all(others)
        text = (text + "; " if text else "") + f"{reduce} over {', '.join(others)}"
    else:
        red, unres, inval = v, unresolved, invalid
    t = lambda a: np.asarray(a.transpose(y, x).values)  # noqa: E731
    vals = t(red).astype(float)
    return vals, t(unres).astype(bool), t(inval).astype(bool), text


def _axis(vals):
    """(plot positions, cell edges, mode) for grid values: 'linear', 'log' or 'category'.

    Irregular grids (neither evenly spaced nor evenly log-spaced, e.g. 0.5, 1.001, 1.01, 1.1, 2)
    are drawn as equal-width categories labelled with their values.
    """
    v = np.asarray(vals, float)
    if len(v) <= 2 or np.allclose(np.diff(v), np.diff(v)[0], rtol=1e-6):
        return v, _edges(v), "linear"
    if np.all(v > 0) and np.allclose(np.diff(np.log(v)), np.diff(np.log(v))[0], rtol=1e-6):
        return v, _edges(v), "log"
    pos = np.arange(len(v), dtype=float)
    return pos, _edges(pos), "category"


def _ticks(ax, xs, ys, xpos=None, ypos=None, xmode="linear", ymode="linear"):
    """Tick at the grid values themselves (readable on log and category axes) when there are few."""
    from matplotlib.ticker import NullFormatter, NullLocator

    xpos = xs if xpos is None else xpos
    ypos = ys if ypos is None else ypos
    for vals, pos, mode, axis, setscale in ((xs, xpos, xmode, ax.xaxis, ax.set_xscale),
                                            (ys, ypos, ymode, ax.yaxis, ax.set_yscale)):
        if mode == "log":
            setscale("log")
        if len(vals) <= 12 or mode == "category":
            axis.set_minor_locator(NullLocator())
            axis.set_minor_formatter(NullFormatter())
            axis.set_ticks(pos)
            axis.set_ticklabels([f"{v:.4g}" for v in vals])


def _event_mask(ds, x, y, at=None):
    """[y, x] cells where some run ended early at a controller event (breach, escape, pitch)."""
    sub = ds.sel(at, method="nearest") if at else ds
    st = sub["status"]
    ev = (st == STATUS.index("barrier_breached")) | (st == STATUS.index("filter_escaped")) | \
         (st == STATUS.index("pitch_exceeded"))
    others = [d for d in ev.dims if d not in (x, y)]
    if others:
        ev = ev.any(others)
    return np.asarray(ev.transpose(y, x).values, bool)


def _edges(c):
    c = np.asarray(c, float)
    if len(c) == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5]) if c[0] == 0 else np.array([c[0] * 0.9, c[0] * 1.1])
    logish = np.all(c > 0) and len(c) > 2 and np.allclose(np.diff(np.log(c)), np.diff(np.log(c))[0], rtol=1e-6) \
        and not np.allclose(np.diff(c), np.diff(c)[0], rtol=1e-6)
    if logish:
        lc = np.log(c)
        mid = 0.5 * (lc[1:] + lc[:-1])
        return np.exp(np.concatenate([[lc[0] - (mid[0] - lc[0])], mid, [lc[-1] + (lc[-1] - mid[-1])]]))
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def heatmap(ds, metric: str, x: str, y: str, path: str, at=None, reduce=None, title_prefix: str = "") -> str:
    """Draw one heatmap PNG at ``path`` (written atomically)."""
    vals, unres, inval, text = slice_2d(ds, metric, x, y, at, reduce)
    xv, yv = np.asarray(ds[x].values, float), np.asarray(ds[y].values, float)
    xs, xe, xmode = _axis(xv)
    ys, ye, ymode = _axis(yv)
    title, kind, _, level = METRICS.get(metric, (metric, "linear", "max", None))
    fig, ax = plt.subplots(figsize=(7.8, 5.6))
    shown = np.where(unres | inval, np.nan, vals)
    legend = []
    if kind == "status":
        names = list(STATUS)
        cmap = mcolors.ListedColormap([STATUS_COLORS[n] for n in names])
        norm = mcolors.BoundaryNorm(np.arange(len(names) + 1) - 0.5, len(names))
        ax.pcolormesh(xe, ye, np.ma.masked_invalid(vals), cmap=cmap, norm=norm, edgecolors="face")
        present = sorted({int(v) for v in vals[np.isfinite(vals)]})
        legend += [mpatches.Patch(facecolor=STATUS_COLORS[names[i]], edgecolor="k", label=names[i].replace("_", " "))
                   for i in present if names[i] not in ("numerically_unresolved", "invalid_config")]
    elif kind == "bool":
        cmap = mcolors.ListedColormap(["#d7301f", "#1a9850"])
        ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap=cmap, vmin=0, vmax=1, edgecolors="face")
        legend += [mpatches.Patch(facecolor="#1a9850", label="holds"), mpatches.Patch(facecolor="#d7301f", label="fails")]
    else:
        finite = shown[np.isfinite(shown)]
        if kind == "log":
            pos = finite[finite > 0]
            if pos.size:
                lo, hi = float(pos.min()), float(pos.max())
                if level is not None:
                    lo, hi = min(lo, level / 10), max(hi, level * 10)
                if hi <= lo:
                    hi = lo * 10
                norm = mcolors.LogNorm(lo, hi)
            else:
                norm = None
            cmap = "RdYlGn" if level is not None else "viridis"
            if level is not None and norm is not None:
                # centre the diverging map on the boundary in log space
                span = max(math.log10(hi / level), math.log10(level / lo))
                norm = mcolors.LogNorm(level / 10 ** span, level * 10 ** span)
            m = ax.pcolormesh(xe, ye, np.ma.masked_where(~(shown > 0), shown), cmap=cmap, norm=norm, edgecolors="face")
        elif kind == "diverging":
            span = float(np.nanmax(np.abs(finite - level))) if finite.size else 1.0
            span = span or 1.0
            m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap="RdYlGn", vmin=level - span, vmax=level + span,
                              edgecolors="face")
        else:
            m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(shown), cmap="viridis", edgecolors="face")
        cb = fig.colorbar(m, ax=ax)
        cb.set_label(METRICS.get(metric, (metric,))[0].split(" (")[0] if metric in METRICS else metric, fontsize=8)
        if level is not None and np.isfinite(shown).sum() >= 4 and len(xs) > 1 and len(ys) > 1:
            Z = np.ma.masked_invalid(shown)
            if np.nanmin(shown) < level < np.nanmax(shown):
                ax.contour(xs, ys, Z, levels=[level], colors="k", linewidths=1.6)
                legend.append(plt.Line2D([], [], color="k", lw=1.6, label=f"boundary ({level:g})"))
    # the boundaries of boolean/status maps as contours too
    if kind == "bool" and np.isfinite(shown).sum() >= 4 and len(xs) > 1 and len(ys) > 1:
        if np.nanmin(shown) < 0.5 < np.nanmax(shown):
            ax.contour(xs, ys, np.ma.masked_invalid(shown), levels=[0.5], colors="k", linewidths=1.4)
            legend.append(plt.Line2D([], [], color="k", lw=1.4, label="boundary"))
    # no value although valid and resolved: the run ended early at a controller event (e.g. the
    # filter (11) escaped before the last quarter of the horizon)
    novalue = ~np.isfinite(vals) & ~unres & ~inval if kind != "status" else np.zeros_like(unres)
    # unresolved: hatched; invalid: grey
    for mask, style in ((novalue, dict(facecolor="#7f7f7f", edgecolor="#333333", hatch="//")),
                        (inval, dict(facecolor="#bdbdbd", edgecolor="none", hatch=None)),
                        (unres, dict(facecolor="white", edgecolor="#555555", hatch="xxx"))):
        for j, i in zip(*np.nonzero(mask)):
            ax.add_patch(mpatches.Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], lw=0, **style))
    if kind not in ("status", "bool"):
        ev = _event_mask(ds, x, y, at)
        ev &= np.isfinite(vals) & ~unres & ~inval
        if ev.any():
            jj, ii = np.nonzero(ev)
            ax.plot(xs[ii], ys[jj], "o", ms=4, mfc="k", mec="w", ls="none")
            legend.append(plt.Line2D([], [], marker="o", ms=4, mfc="k", mec="w", ls="none",
                                     label="run ended at a controller event (value up to it)"))
    if novalue.any():
        legend.append(mpatches.Patch(facecolor="#7f7f7f", edgecolor="#333333", hatch="//",
                                     label="no value: run ended at a controller event"))
    if unres.any():
        legend.append(mpatches.Patch(facecolor="white", edgecolor="#555555", hatch="xxx", label="numerically unresolved"))
    if inval.any():
        legend.append(mpatches.Patch(facecolor="#bdbdbd", label="invalid configuration"))
    _ticks(ax, xv, yv, xs, ys, xmode, ymode)
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))
    sub = f"\n{text}" if text else ""
    ax.set_title((title_prefix + ": " if title_prefix else "") + title + sub, fontsize=9.5)
    if legend:
        ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=min(4, len(legend)),
                  fontsize=8, frameon=False)
    return save_png(fig, path, dpi=120)


def line_plot(ds, metric: str, x: str, path: str, title_prefix: str = "") -> str:
    """One-axis studies: the metric against the axis, unresolved/invalid cells marked."""
    v = np.asarray(ds[metric].values, float)
    xs = np.asarray(ds[x].values, float)
    st = np.asarray(ds["status"].values)
    bad = (st == STATUS.index("numerically_unresolved")) | (st == STATUS.index("invalid_config"))
    title, kind, _, level = METRICS.get(metric, (metric, "linear", "max", None))
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(xs[~bad], v[~bad], "o-", label=metric)
    if bad.any():
        ax.plot(xs[bad], np.zeros(bad.sum()), "x", color="grey", label="unresolved / invalid")
    if level is not None:
        ax.axhline(level, color="k", lw=1, ls="--", label=f"boundary ({level:g})")
    if kind == "log" and np.all(v[~bad & np.isfinite(v)] > 0):
        ax.set_yscale("log")
    ax.set_xlabel(_label(x))
    ax.set_title((title_prefix + ": " if title_prefix else "") + title, fontsize=9.5)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_png(fig, path, dpi=120)


def largest_passing(ds, along: str, require=("blf_held", "pitch_held")):
    """For every other cell: the largest value v of axis ``along`` such that every cell with
    along <= v is valid, numerically resolved and satisfies all ``require`` metrics.

    Returns (values DataArray over the other axes, lower_bound mask: the first failing cell
    along the axis was numerically unresolved, so the true limit may be larger).
    """
    import xarray as xr

    status = ds["status"]
    ok = (status == STATUS.index("ok")) | (status == STATUS.index("barrier_breached")) | \
         (status == STATUS.index("pitch_exceeded"))
    for r in require:
        ok = ok & ds[r].astype(bool)
    ok = ok & (status != STATUS.index("invalid_config")) & (status != STATUS.index("numerically_unresolved"))
    ok = ok.transpose(along, ...)
    vals = np.asarray(ds[along].values)
    order = np.argsort(vals)
    okv = np.asarray(ok.values)[order]
    unres = np.asarray((status == STATUS.index("numerically_unresolved")).transpose(along, ...).values)[order]
    prefix = np.cumprod(okv, axis=0).astype(bool)
    n_pass = prefix.sum(axis=0)
    out = np.where(n_pass > 0, vals[order][np.maximum(n_pass - 1, 0)], np.nan)
    first_fail = np.minimum(n_pass, len(vals) - 1)
    lower = (n_pass < len(vals)) & np.take_along_axis(unres, first_fail[None], axis=0)[0]
    dims = [d for d in ok.dims if d != along]
    coords = {d: ds[d] for d in dims}
    return xr.DataArray(out, dims=dims, coords=coords), xr.DataArray(lower, dims=dims, coords=coords)


def largest_heatmap(ds, along: str, x: str, y: str, path: str, require=("blf_held", "pitch_held"), at=None,
                    title_prefix: str = "") -> str:
    """Heatmap of :func:`largest_passing` (cells where the limit is only a lower bound hatched)."""
    sub = ds.sel(at, method="nearest") if at else ds
    val, lower = largest_passing(sub, along, require)
    others = [d for d in val.dims if d not in (x, y)]
    if others:  # worst case over axes neither shown nor fixed
        lower = lower.any(others)
        val = val.min(others)
    V = np.asarray(val.transpose(y, x).values, float)
    L = np.asarray(lower.transpose(y, x).values, bool)
    xv, yv = np.asarray(ds[x].values, float), np.asarray(ds[y].values, float)
    xs, xe, xmode = _axis(xv)
    ys, ye, ymode = _axis(yv)
    fig, ax = plt.subplots(figsize=(7.8, 5.6))
    avals = np.asarray(ds[along].values, float)
    m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(V), cmap="viridis", vmin=avals.min(), vmax=avals.max())
    fig.colorbar(m, ax=ax).set_label(f"largest {along} (" + _label(along).split("(")[-1])
    for j, i in zip(*np.nonzero(L)):
        ax.add_patch(mpatches.Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], lw=0, fill=False,
                                        hatch="xxx", edgecolor="#dddddd"))
    for j, i in zip(*np.nonzero(~np.isfinite(V) & ~L)):
        ax.add_patch(mpatches.Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], lw=0, facecolor="#bdbdbd"))
    for j, i in zip(*np.nonzero(~np.isfinite(V) & L)):
        ax.add_patch(mpatches.Rectangle((xe[i], ye[j]), xe[i + 1] - xe[i], ye[j + 1] - ye[j], lw=0, facecolor="white",
                                        hatch="xxx", edgecolor="#555555"))
    for j in range(len(ys)):
        for i in range(len(xs)):
            if np.isfinite(V[j, i]):
                ax.text(xs[i], ys[j], f"{V[j, i]:.2f}" + ("+" if L[j, i] else ""), ha="center", va="center",
                        fontsize=7, color="k", bbox=dict(facecolor="white", alpha=0.7, lw=0, pad=1))
    _ticks(ax, xv, yv, xs, ys, xmode, ymode)
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(y))
    req = " and ".join(require)
    ax.set_title((title_prefix + ": " if title_prefix else "") + f"largest {along} with {req} for every smaller value"
                 + (f"\nworst case over {', '.join(others)}" if others else ""), fontsize=9.5)
    ax.legend(handles=[mpatches.Patch(facecolor="white", edgecolor="#555555", hatch="xxx",
                                      label="+ lower bound / unknown: next value numerically unresolved"),
                       mpatches.Patch(facecolor="#bdbdbd", label="fails already at the smallest value")],
              loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    return save_png(fig, path, dpi=120)


def study_heatmaps(ds, out_dir: str, study=None) -> list[str]:
    """The standard set for a sweep (its first two axes, or the study's [[heatmap]] entries)."""
    axes = [d for d in ds["status"].dims]
    os.makedirs(out_dir, exist_ok=True)
    prefix = (study.title or study.name) if study is not None else ""
    paths = []
    if len(axes) == 1:
        for m in STANDARD:
            if m != "status":
                paths.append(line_plot(ds, m, axes[0], os.path.join(out_dir, f"{m}.png"), prefix))
        return paths
    if len(axes) == 0:
        return paths
    specs = (study.heatmaps if study is not None and study.heatmaps else [{"x": axes[0], "y": axes[1]}])
    for h in specs:
        x, y = h.get("x", axes[0]), h.get("y", axes[1])
        tag = "" if len(specs) == 1 else f"_{y}_vs_{x}"
        if "largest" in h:
            req = tuple(h.get("require", ("blf_held", "pitch_held")))
            paths.append(largest_heatmap(ds, h["largest"], x, y, os.path.join(out_dir, f"largest_{h['largest']}{tag}.png"),
                                         require=req, at=h.get("at"), title_prefix=prefix))
            continue
        for m in h.get("metrics", STANDARD):
            paths.append(heatmap(ds, m, x, y, os.path.join(out_dir, f"{m}{tag}.png"), at=h.get("at"),
                                 reduce=h.get("reduce"), title_prefix=prefix))
    return paths
