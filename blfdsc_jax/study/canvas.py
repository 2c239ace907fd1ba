"""What every sweep figure shares: cell geometry of a grid axis, tick labels, axis labels, the
footer saying what was run, marking cells, and writing the figure (:mod:`.heatmaps`, :mod:`.largest`,
:mod:`.frontier_plots`): PNG, PDF or SVG by the file's extension.
"""

from __future__ import annotations

import io
import json
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model import params as P  # noqa: E402
from .outdir import atomic_write  # noqa: E402
from .variables import attributes  # noqa: E402
from .views import FORMATS, figure_format  # noqa: E402,F401  (the formats a figure is written in)

AXIS_LABELS = {
    "k_zeta": r"position gain $k_\zeta$", "alpha_zeta": r"$\alpha_\zeta$", "gamma_zeta": r"$\gamma_\zeta$",
    "K_eta": r"attitude gain $K_\eta$", "A_eta": r"attitude filter gain $A_\eta$",
    "tau1": r"filter constant $\tau_1$", "tau2": r"filter constant $\tau_2$",
    "alpha_tau": r"filter gain $\alpha_\tau$", "k_theta": r"barrier width $k_\theta$",
    "theta0": r"initial pitch $\theta(0)$", "phi0": r"initial roll $\phi(0)$", "psi0": r"initial yaw $\psi(0)$",
    "x0": r"$x(0)$", "y0": r"$y(0)$", "z0": r"$z(0)$", "mass": r"mass $m_q$",
    "Ixx": r"$I_{xx}$", "Iyy": r"$I_{yy}$", "Izz": r"$I_{zz}$",
}
"""Axis name → its label (the unit is added from the catalogue)."""


def label(name: str) -> str:
    """``position gain $k_\\zeta$ (1/s)``: the axis label with its unit."""
    units = attributes(name).get("units", "")
    units = units.replace("^2", "$^2$")
    text = AXIS_LABELS.get(name, name)
    return f"{text} ({units})" if units and units != "1" else text


def axis_cells(vals):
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


def tick_labels(vals) -> list[str]:
    """The grid values with the fewest significant digits (at least 4) that keep them distinct."""
    for digits in range(4, 17):
        out = [f"{v:.{digits}g}" for v in vals]
        if len(set(out)) == len(out):
            return out
    return out


def set_axis(ax, which: str, name: str, vals):
    """Scale, limits, label and ticks of the ``x`` or ``y`` axis showing grid axis ``name``;
    returns (cell positions, cell edges)."""
    pos, edges, mode = axis_cells(vals)
    axis, setscale, setlim, setlabel = ((ax.xaxis, ax.set_xscale, ax.set_xlim, ax.set_xlabel) if which == "x" else
                                        (ax.yaxis, ax.set_yscale, ax.set_ylim, ax.set_ylabel))
    if mode == "log":
        setscale("log")
    if len(vals) <= 12 or mode == "category":
        from matplotlib.ticker import NullFormatter, NullLocator

        axis.set_minor_locator(NullLocator())
        axis.set_minor_formatter(NullFormatter())
        axis.set_ticks(pos)
        axis.set_ticklabels(tick_labels(vals))
    setlim(edges[0], edges[-1])
    setlabel(label(name))
    return pos, edges


def runs(mask) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the runs of True in a 1-D mask (stop exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist()))


def mark_cells(ax, mask, xe, ye, **style):
    """Cover every cell [j, i] of ``mask`` (edges ``xe``, ``ye``): one rectangle per run of
    neighbouring cells in a row, not one per cell (a 4,096-cell strip drew 4,096 patches per
    figure: most of a large 1-D sweep's time went into its heatmaps, measured)."""
    for j, row in enumerate(np.asarray(mask, bool)):
        for a, b in runs(row):
            ax.add_patch(mpatches.Rectangle((xe[a], ye[j]), xe[b] - xe[a], ye[j + 1] - ye[j], lw=0, **style))


def footer(ds) -> str:
    """What was run: preset, reference, horizon, step, dtype, and the fixed parameters that differ
    from the preset (from the dataset's attributes)."""
    a = ds.attrs
    dt = a.get("dt")
    step = f"dt auto <= {a['dt_max']:g} s" if dt == "auto" and "dt_max" in a else \
        f"dt {float(dt):.3g} s" if dt not in (None, "auto") else "dt ?"
    if a.get("scheme", "rk4") != "rk4":
        step = f"{a['scheme']}, " + (f"rtol {a['rtol']:g}, atol {a['atol']:g}" if dt == "auto" else step)
    preset = a.get("preset", "paper")
    try:
        sets = json.loads(a.get("study", "{}")).get("set", {})
    except ValueError:
        sets = {}
    base = P.PRESETS.get(preset, {})
    fixed = [f"{k} = {_value(v)}" for k, v in sets.items() if not _same(v, base.get(k))]
    return (f"{preset} preset, {a.get('reference', '?')} reference, horizon {a.get('horizon', float('nan')):g} s, "
            f"{step}, {a.get('dtype', '?')}" + (f"; fixed: {', '.join(fixed)}" if fixed else ""))


def _value(v) -> str:
    if isinstance(v, str):
        return v
    a = np.atleast_1d(np.asarray(v, float))
    return ",".join(f"{x:g}" for x in a)


def _same(v, preset_value) -> bool:
    if isinstance(v, str) or isinstance(preset_value, str) or preset_value is None:
        return v == preset_value
    a, b = np.asarray(v, float), np.asarray(preset_value, float)
    return bool(np.all(np.broadcast_to(a, np.broadcast_shapes(a.shape, b.shape)) == b))


def save(fig, ax, ds, path: str, title: str, write=None) -> str:
    """Title the axes (the title, then the run's :func:`footer` on its own lines) and write the
    figure in the format of ``path``'s extension (:data:`FORMATS`; ValueError for another), with
    ``write(path, bytes)``: default :func:`~.outdir.atomic_write` (``PATH.tmp<pid>``, then renamed:
    several processes of one sweep may draw one file); a sweep passes its manifest's writer."""
    import textwrap

    fmt = figure_format(path)
    if fmt is None:
        plt.close(fig)
        raise ValueError(f"{path!r}: a figure's name must end in {', '.join(FORMATS)}")
    lines = [w for line in (title + "\n" + footer(ds)).splitlines() for w in textwrap.wrap(line, 110) or [""]]
    ax.set_title("\n".join(lines), fontsize=9)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=fmt, dpi=120, bbox_inches="tight")
    finally:
        plt.close(fig)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    (write or atomic_write)(path, buf.getvalue())
    return path
