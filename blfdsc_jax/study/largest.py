"""``largest`` maps: per cell, the largest value of one axis up to which every run passes a set of
boolean requirements (e.g. the largest initial pitch θ(0) for which barrier (27) and pitch hold).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..sim.config import STATUS  # noqa: E402
from . import canvas  # noqa: E402
from .views import DEFAULT_REQUIRE, Largest  # noqa: E402


def largest_passing(ds, along: str, require=DEFAULT_REQUIRE):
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


def largest_heatmap(ds, spec: Largest, path: str, title_prefix: str = "", write=None) -> str:
    """Heatmap of :func:`largest_passing` (cells where the limit is only a lower bound hatched)."""
    x, y = spec.x, spec.y
    sub = ds.sel(dict(spec.at), method="nearest") if spec.at else ds
    val, lower = largest_passing(sub, spec.along, spec.require)
    others = [d for d in val.dims if d not in (x, y)]
    if others:  # worst case over axes neither shown nor fixed
        lower = lower.any(others)
        val = val.min(others)
    V = np.asarray(val.transpose(y, x).values, float)
    L = np.asarray(lower.transpose(y, x).values, bool)
    fig, ax = plt.subplots(figsize=(7.8, 5.6))
    xs, xe = canvas.set_axis(ax, "x", x, np.asarray(ds[x].values, float))
    ys, ye = canvas.set_axis(ax, "y", y, np.asarray(ds[y].values, float))
    avals = np.asarray(ds[spec.along].values, float)
    m = ax.pcolormesh(xe, ye, np.ma.masked_invalid(V), cmap="viridis", vmin=avals.min(), vmax=avals.max())
    fig.colorbar(m, ax=ax).set_label("largest " + canvas.label(spec.along))
    canvas.mark_cells(ax, L, xe, ye, fill=False, hatch="xxx", edgecolor="#dddddd")
    canvas.mark_cells(ax, ~np.isfinite(V) & ~L, xe, ye, facecolor="#bdbdbd")
    canvas.mark_cells(ax, ~np.isfinite(V) & L, xe, ye, facecolor="white", hatch="xxx", edgecolor="#555555")
    for j in range(len(ys)):
        for i in range(len(xs)):
            if np.isfinite(V[j, i]):
                ax.text(xs[i], ys[j], f"{V[j, i]:.2f}" + ("+" if L[j, i] else ""), ha="center", va="center",
                        fontsize=7, color="k", bbox=dict(facecolor="white", alpha=0.7, lw=0, pad=1))
    ax.legend(handles=[mpatches.Patch(facecolor="white", edgecolor="#555555", hatch="xxx",
                                      label="+ lower bound / unknown: next value numerically unresolved"),
                       mpatches.Patch(facecolor="#bdbdbd", label="fails already at the smallest value")],
              loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    at = ", ".join(f"{k} = {float(sub[k]):.4g}" for k in spec.at)
    title = ((title_prefix + ": " if title_prefix else "")
             + f"largest {spec.along} with {' and '.join(spec.require)} for every smaller value"
             + (f"\nworst case over {', '.join(others)}" if others else "") + (f"\n{at}" if at else ""))
    return canvas.save(fig, ax, ds, path, title, write)
