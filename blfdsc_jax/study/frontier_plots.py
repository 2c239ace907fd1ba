"""Pictures of a frontier (:mod:`.frontier`): where the outcome holds along the searched parameter.

The searched parameter is the vertical axis; every cell of the other axis is a column coloured by
the outcome along it (holds, fails, numerically unresolved, invalid: :func:`outcome_segments`),
and every crossing of the cell, not only the first, is marked at its bracket (a triangle pointing
to the side where the outcome holds); an unresolved bracket is hatched and dotted, never drawn as a
boundary.  Over two other axes, one panel per value of the axis with fewer values (the other
across).  A window (the outcome holding between two crossings, e.g. a plant-mass window) shows as
a band.
"""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..sim.config import STATUS  # noqa: E402
from . import canvas  # noqa: E402

HOLDS, FAILS, UNRESOLVED, INVALID = "holds", "fails", "unresolved", "invalid"
STYLES = {HOLDS: dict(facecolor="#1a9850", edgecolor="none"), FAILS: dict(facecolor="#d7301f", edgecolor="none"),
          UNRESOLVED: dict(facecolor="white", edgecolor="#555555", hatch="xxx"),
          INVALID: dict(facecolor="#bdbdbd", edgecolor="none")}
"""How each class of :func:`outcome_segments` is drawn (the colours of a boolean heatmap)."""
HOLDS_ABOVE = dict(marker="^", ms=7, mfc="white", mec="k", color="k", ls="none")
HOLDS_BELOW = dict(marker="v", ms=7, mfc="white", mec="k", color="k", ls="none")
PANEL_COLUMNS = 3


def frontier_plots(ds, out_dir: str, write=None) -> list[str]:
    """``frontier.png`` for a frontier over one or two other axes (none for zero or more than two);
    ``write(path, bytes)`` writes it (:func:`.canvas.save`)."""
    path = frontier_plot(ds, os.path.join(out_dir, "frontier.png"), write)
    return [path] if path else []


def drawable(ds) -> bool:
    """Can :func:`frontier_plot` draw this frontier (one or two other axes)?"""
    return 1 <= len(ds["n_crossings"].dims) <= 2


def outcome_segments(values, outcome, status, lo, hi, resolved) -> list[tuple[float, float, str]]:
    """Where one cell's outcome holds along the searched parameter, as (start, stop, class) pieces
    covering the scan's range: ``holds``, ``fails``, ``unresolved`` or ``invalid``.

    ``values``, ``outcome`` (1 holds, 0 fails, -1 unresolved or invalid) and ``status`` are the scan's;
    ``lo``, ``hi``, ``resolved`` the cell's brackets (NaN where none).  Between two scan points of one
    class the class holds (what the scan resolves); a change between them is drawn at the bracket
    the bisection narrowed it to (an unresolved bracket there is an unresolved piece); a change with
    no bracket (to an unresolved or invalid point) half-way between the two points, as a heatmap
    draws its cells.
    """
    values = np.asarray(values, float)
    cls = [HOLDS if o == 1 else FAILS if o == 0 else INVALID if s == STATUS.index("invalid_config") else UNRESOLVED
           for o, s in zip(np.asarray(outcome), np.asarray(status))]
    brackets = [(a, b, bool(r)) for a, b, r in zip(np.asarray(lo, float), np.asarray(hi, float), np.asarray(resolved))
                if np.isfinite(a) and np.isfinite(b)]
    pieces = []
    for i in range(len(values) - 1):
        a, b, ca, cb = values[i], values[i + 1], cls[i], cls[i + 1]
        if ca == cb:
            pieces.append((a, b, ca))
            continue
        slack = 1e-9 * max(1.0, abs(a), abs(b))  # bisection ends are scan values or midpoints of them
        inner = [(x, y, r) for x, y, r in brackets if x >= a - slack and y <= b + slack]
        if inner and inner[0][2]:
            mid = 0.5 * (inner[0][0] + inner[0][1])
            pieces += [(a, mid, ca), (mid, b, cb)]
        elif inner:  # the bisection met an unresolved run inside the bracket and stopped there
            pieces += [(a, inner[0][0], ca), (inner[0][0], inner[0][1], UNRESOLVED), (inner[0][1], b, cb)]
        else:
            pieces += [(a, 0.5 * (a + b), ca), (0.5 * (a + b), b, cb)]
    if len(values) == 1:
        pieces.append((values[0], values[0], cls[0]))
    merged = []
    for a, b, c in pieces:
        if merged and merged[-1][2] == c:
            merged[-1] = (merged[-1][0], b, c)
        elif b > a or not merged:
            merged.append((a, b, c))
    return merged


def frontier_plot(ds, path: str, write=None) -> str | None:
    """The frontier's picture at ``path`` (PNG, PDF or SVG by its extension); None, drawing
    nothing, for a frontier over zero or more than two other axes."""
    if not drawable(ds):
        return None
    along, outcome = ds.attrs["along"], ds.attrs["outcome"]
    dims = list(ds["n_crossings"].dims)
    x = max(dims[::-1], key=lambda d: ds.sizes[d])  # the longer axis across (ties: the last)
    panel = next((d for d in dims if d != x), None)
    panels = [None] if panel is None else list(range(ds.sizes[panel]))
    ncols = min(len(panels), PANEL_COLUMNS)
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(7.8 if ncols == 1 else 4.2 * ncols, 4.6 * nrows),
                             squeeze=False, sharey=True, layout="constrained")
    present = set()
    for k, p in enumerate(panels):
        ax = axes.flat[k]
        sub = ds if p is None else ds.isel({panel: p})
        present |= _panel(ax, sub, x, along)
        if p is not None:
            ax.set_title(canvas.value_label(panel, float(ds[panel].values[p])), fontsize=9)
        if k % ncols:
            ax.set_ylabel("")
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    legend = [mpatches.Patch(label=_CLASS_TEXT[c].format(outcome=outcome), **STYLES[c])
              for c in (HOLDS, FAILS, UNRESOLVED, INVALID) if c in present]
    legend += [plt.Line2D([], [], label=f"crossing (its bracket): '{outcome}' holds above it", **HOLDS_ABOVE)] \
        if "above" in present else []
    legend += [plt.Line2D([], [], label=f"crossing (its bracket): '{outcome}' holds below it", **HOLDS_BELOW)] \
        if "below" in present else []
    legend += [plt.Line2D([], [], color="k", ls=":", lw=1.5, label="unresolved bracket (not a boundary)")] \
        if "open" in present else []
    fig.legend(handles=legend, loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    title = (f"{ds.attrs.get('title', '')}: where '{outcome}' holds along the {canvas.words(along)}, every crossing "
             "marked" + ("" if panel is None else f"; one panel per {canvas.words(panel)}"))
    return canvas.save(fig, axes.flat[0] if panel is None else None, ds, path, title, write)


_CLASS_TEXT = {HOLDS: "'{outcome}' holds", FAILS: "'{outcome}' fails",
               UNRESOLVED: "numerically unresolved (not known)", INVALID: "invalid configuration (bounds the search)"}


def _panel(ax, ds, x, along) -> set:
    """One panel: a column per cell of axis ``x`` (``ds`` holds no other), coloured by
    :func:`outcome_segments`, every crossing marked; returns what it drew (for the legend)."""
    xs = np.asarray(ds[x].values, float)
    xp, xe = canvas.set_axis(ax, "x", x, xs)
    scan = np.asarray(ds[f"scan_{along}"].values, float)
    get = lambda k: np.asarray(ds[k].transpose(x, ...).values)  # noqa: E731
    outcome, status = get("scan_outcome"), get("scan_status")
    lo, hi, res, below = get("frontier_lo"), get("frontier_hi"), get("resolved").astype(bool), get("outcome_below")
    drawn = set()
    for i in range(len(xs)):
        for a, b, c in outcome_segments(scan, outcome[i], status[i], lo[i], hi[i], res[i]):
            ax.add_patch(mpatches.Rectangle((xe[i], a), xe[i + 1] - xe[i], b - a, lw=0, **STYLES[c]))
            drawn.add(c)
        for k in np.nonzero(np.isfinite(lo[i]))[0]:
            if res[i, k]:
                mid = 0.5 * (lo[i, k] + hi[i, k])
                style = HOLDS_ABOVE if below[i, k] == 0 else HOLDS_BELOW
                ax.errorbar([xp[i]], [mid], yerr=[[mid - lo[i, k]], [hi[i, k] - mid]], capsize=3, **style)
                drawn.add("above" if below[i, k] == 0 else "below")
            else:
                ax.vlines(xp[i], lo[i, k], hi[i, k], colors="k", linestyles=":", lw=1.5)
                drawn.add("open")
    ax.set_ylim(scan[0], scan[-1])
    ax.set_ylabel(canvas.label(along))
    return drawn
