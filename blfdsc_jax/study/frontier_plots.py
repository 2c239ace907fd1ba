"""Pictures of a frontier (:mod:`.frontier`): a line over one other axis, a heatmap over two.

The first crossing of every cell is drawn, its bracket [lo, hi] as an error bar (line) or the
bracket's midpoint in the cell (heatmap); an unresolved bracket is hatched or dotted, never drawn
as a boundary; a cell whose outcome never changes in the range is grey.
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from . import canvas  # noqa: E402

UNRESOLVED = dict(facecolor="white", edgecolor="#555555", hatch="xxx")
NO_CHANGE = dict(facecolor="#bdbdbd")


def frontier_plots(ds, out_dir: str, write=None) -> list[str]:
    """``frontier.png`` for a frontier over one or two other axes (none for zero or more than two);
    ``write(path, bytes)`` writes it (:func:`.canvas.save`)."""
    path = frontier_plot(ds, os.path.join(out_dir, "frontier.png"), write)
    return [path] if path else []


def drawable(ds) -> bool:
    """Can :func:`frontier_plot` draw this frontier (one or two other axes)?"""
    return 1 <= len(ds["n_crossings"].dims) <= 2


def frontier_plot(ds, path: str, write=None) -> str | None:
    """The frontier's picture at ``path`` (PNG, PDF or SVG by its extension); None, drawing
    nothing, for a frontier over zero or more than two other axes."""
    along = ds.attrs["along"]
    dims = list(ds["n_crossings"].dims)
    if not drawable(ds):
        return None
    first = ds.isel(crossing=0)
    title = f"{ds.attrs.get('title', '')}: where '{ds.attrs['outcome']}' changes along {along} (first crossing)"
    get = lambda k: np.asarray(first[k].transpose(*dims).values)  # noqa: E731
    mid, lo, hi, res = get("frontier").astype(float), get("frontier_lo").astype(float), \
        get("frontier_hi").astype(float), get("resolved").astype(bool)
    fig, ax = plt.subplots(figsize=(7.8, 5.0 if len(dims) == 1 else 5.6))
    if len(dims) == 1:
        xs = np.asarray(ds[dims[0]].values, float)
        ok = res & np.isfinite(mid)
        ax.errorbar(xs[ok], mid[ok], yerr=[mid[ok] - lo[ok], hi[ok] - mid[ok]], fmt="o-", ms=4, capsize=3,
                    label="frontier (its bracket)")
        bad = ~res & np.isfinite(lo)
        if bad.any():
            ax.vlines(xs[bad], lo[bad], hi[bad], colors="grey", linestyles=":", lw=3,
                      label="unresolved bracket (not a boundary)")
        none = ~np.isfinite(lo)
        if none.any():
            span = np.asarray(ds[f"scan_{along}"].values, float)
            ax.plot(xs[none], np.full(none.sum(), span.mean()), "x", color="k",
                    label=f"no change for {along} in [{span[0]:g}, {span[-1]:g}]")
        canvas.set_axis(ax, "x", dims[0], xs)
        ax.set_ylabel(canvas.label(along))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    else:
        ys, xs = (np.asarray(ds[d].values, float) for d in dims)
        xp, xe = canvas.set_axis(ax, "x", dims[1], xs)
        yp, ye = canvas.set_axis(ax, "y", dims[0], ys)
        m = ax.pcolormesh(xe, ye, np.ma.masked_where(~res, mid), cmap="viridis")
        fig.colorbar(m, ax=ax).set_label(canvas.label(along))
        canvas.mark_cells(ax, ~res & np.isfinite(lo), xe, ye, **UNRESOLVED)
        canvas.mark_cells(ax, ~np.isfinite(lo), xe, ye, **NO_CHANGE)
        for j, i in zip(*np.nonzero(res)):
            ax.text(xp[i], yp[j], f"{mid[j, i]:.4g}", ha="center", va="center", fontsize=7,
                    bbox=dict(facecolor="white", alpha=0.7, lw=0, pad=1))
        ax.legend(handles=[mpatches.Patch(label="unresolved bracket (not a boundary)", **UNRESOLVED),
                           mpatches.Patch(label="no change in the range", **NO_CHANGE)],
                  loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2, fontsize=8, frameon=False)
    return canvas.save(fig, ax, ds, path, title, write)
