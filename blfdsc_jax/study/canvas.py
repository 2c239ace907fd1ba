"""What every sweep figure shares: cell geometry of a grid axis, tick labels (log ones too), the
parameters' axis labels (one table), the footer saying what was run, marking cells, and writing the
figure (:mod:`.heatmaps`, :mod:`.largest`, :mod:`.frontier_plots`): PNG, PDF or SVG by the file's
extension.  Every figure's titles, Figs. 2-3 included (:mod:`.figures`), are wrapped by :func:`wrap`.
"""

from __future__ import annotations

import io
import json
import math
import os
import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model import params as P  # noqa: E402
from .outdir import atomic_write  # noqa: E402
from .variables import attributes  # noqa: E402
from .views import FORMATS, figure_format  # noqa: E402,F401  (the formats a figure is written in)

PARAMETER_LABELS = {
    "mass": ("vehicle mass", "m_q"), "Ixx": ("inertia", "I_{xx}"), "Iyy": ("inertia", "I_{yy}"),
    "Izz": ("inertia", "I_{zz}"),
    "k_zeta": ("position gain", r"k_\zeta"), "alpha_zeta": ("tanh gain", r"\alpha_\zeta"),
    "gamma_zeta": ("auxiliary filter damping", r"\gamma_\zeta"),
    "K_eta": ("attitude gain", r"K_\eta"), "A_eta": ("attitude error gain", r"A_\eta"),
    "tau1": ("DSC filter constant", r"\tau_1"), "tau2": ("DSC filter constant", r"\tau_2"),
    "alpha_tau": ("DSC filter gain", r"\alpha_\tau"), "k_theta": ("barrier half-width", r"k_\theta"),
    "x0": ("initial position", "x(0)"), "y0": ("initial position", "y(0)"), "z0": ("initial position", "z(0)"),
    "phi0": ("initial roll", r"\phi(0)"), "theta0": ("initial pitch", r"\theta(0)"),
    "psi0": ("initial yaw", r"\psi(0)"),
    "xdot0": ("initial velocity", r"\dot{x}(0)"), "ydot0": ("initial velocity", r"\dot{y}(0)"),
    "zdot0": ("initial velocity", r"\dot{z}(0)"), "phidot0": ("initial roll rate", r"\dot{\phi}(0)"),
    "thetadot0": ("initial pitch rate", r"\dot{\theta}(0)"), "psidot0": ("initial yaw rate", r"\dot{\psi}(0)"),
    "plant_mass": ("plant mass", "m_p"), "plant_Ixx": ("plant inertia", "I_{p,xx}"),
    "plant_Iyy": ("plant inertia", "I_{p,yy}"), "plant_Izz": ("plant inertia", "I_{p,zz}"),
    "force_x": ("disturbance force", "F_x"), "force_y": ("disturbance force", "F_y"),
    "force_z": ("disturbance force", "F_z"), "torque_x": ("disturbance torque", r"\tau_{d,x}"),
    "torque_y": ("disturbance torque", r"\tau_{d,y}"), "torque_z": ("disturbance torque", r"\tau_{d,z}"),
}
"""Every parameter (:data:`blfdsc_jax.model.params.CANONICAL_NAMES`) → (what it is, its paper
symbol in mathtext): every figure labels a parameter axis the same way, ``words $symbol$ (unit)``,
the unit from the parameter catalogue (:data:`blfdsc_jax.model.params.INFO`)."""


def words(name: str) -> str:
    """``position gain $k_\\zeta$``: a parameter's words and symbol (:data:`PARAMETER_LABELS`);
    another name as itself."""
    return f"{PARAMETER_LABELS[name][0]} ${PARAMETER_LABELS[name][1]}$" if name in PARAMETER_LABELS else name


def _units(name: str) -> str:
    """The catalogued unit of ``name`` in mathtext (``kg m$^2$``); '' for none or 1."""
    units = attributes(name).get("units", "")
    return "" if units == "1" else re.sub(r"\^(\d+)", r"$^\1$", units)


def label(name: str) -> str:
    """``position gain $k_\\zeta$ (1/s)``: an axis label, :func:`words` and the unit from the
    parameter catalogue (:data:`blfdsc_jax.model.params.INFO`)."""
    units = _units(name)
    return f"{words(name)} ({units})" if units else words(name)


def value_label(name: str, value: float) -> str:
    """``initial pitch $\\theta(0)$ = 0.6 rad``: one value of a parameter, as a panel says it."""
    units = _units(name)
    return f"{words(name)} = {value:.4g}" + (f" {units}" if units else "")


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


TITLE_WIDTH = 110
"""Characters per title line of a sweep figure (9 pt over a 7.8 inch figure)."""


def wrap(text: str, width: int = TITLE_WIDTH) -> str:
    """``text`` broken into lines of at most ``width`` shown characters, between words only, never
    inside a ``$...$`` span (mathtext: split, it shows as raw LaTeX) or a parenthesis, and
    preferably after a phrase (a word ending in ``:``, ``;``, then ``,``) in the line's second half.
    A parenthesis longer than ``width`` is broken between its words (a ``$...$`` span never);
    the line breaks of ``text`` are kept.  Every figure's titles and long labels are wrapped here."""
    lines = []
    for para in text.split("\n"):
        line = []
        for w in (v for u in _words(para) for v in (_words(u, parens=False) if _shown(u) > width else [u])):
            if line and _shown(" ".join(line + [w])) > width:
                cut = _phrase_cut(line, width)
                lines.append(" ".join(line[:cut]))
                line = line[cut:]
                if line and _shown(" ".join(line + [w])) > width:  # what follows the phrase, still too long with w
                    lines.append(" ".join(line))
                    line = []
            line.append(w)
        lines.append(" ".join(line))
    return "\n".join(lines)


def _phrase_cut(line: list[str], width: int) -> int:
    """How many words of a full ``line`` to keep: up to its last phrase end in the line's second
    half, a ``:`` or ``;`` before a ``,`` (a figure title reads "study: metric, detail"), else all."""
    for marks in (":;", ","):
        for k in range(len(line) - 1, 0, -1):
            if _shown(" ".join(line[:k])) < width / 2:
                break
            if line[k - 1][-1] in marks:
                return k
    return len(line)


def _words(text: str, parens: bool = True) -> list[str]:
    """The words of ``text``, a ``$...$`` span or (``parens``) a parenthesis with what it holds
    counting as part of one word.  An unpaired ``$`` or parenthesis is an ordinary character (so one
    typo cannot glue the rest of the title into one word)."""
    dollars = [i for i, ch in enumerate(text) if ch == "$" and (i == 0 or text[i - 1] != "\\")]
    math_ok = len(dollars) % 2 == 0
    depth, ok = 0, True
    for ch in _outside_math(text) if math_ok else text:
        depth += {"(": 1, ")": -1}.get(ch, 0)
        ok &= depth >= 0
    parens_ok = parens and ok and depth == 0
    out, cur, in_math, depth = [], "", False, 0
    for i, ch in enumerate(text):
        if math_ok and ch == "$" and (i == 0 or text[i - 1] != "\\"):
            in_math = not in_math
        elif parens_ok and not in_math and ch in "()":
            depth += 1 if ch == "(" else -1
        if ch == " " and not in_math and depth == 0:
            if cur:
                out.append(cur)
            cur = ""
        else:
            cur += ch
    return out + ([cur] if cur else [])


def _outside_math(text: str) -> str:
    """``text`` without its ``$...$`` spans."""
    return re.sub(r"(?<!\\)\$.*?(?<!\\)\$", "", text)


def _shown(text: str) -> int:
    """About how many characters ``text`` shows: a mathtext command (``\\theta``) is one, the
    markup (``$``, ``^``, ``_``, braces) none."""
    return len(re.sub(r"[$^_{}]", "", re.sub(r"\\[A-Za-z]+ ?", "x", text)))


def log_ticks(lo: float, hi: float) -> tuple[list[float], list[str]]:
    """Ticks and labels of a log axis (a colour bar) over [lo, hi], 0 < lo < hi: the decades, or
    1-2-5 or 1-9 of each decade, the first of these with at least 4 ticks in the range (the default
    locator labels the decades only: 2 labels on a 1.5-decade bar); on a range too narrow for that
    (under about half a decade), evenly spaced round values.  The labels share one style (see
    :func:`tick_texts`)."""
    from matplotlib.ticker import MaxNLocator

    e0, e1 = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    inside = lambda ts: [t for t in ts if lo * (1 - 1e-9) <= t <= hi * (1 + 1e-9)]  # noqa: E731
    for subs in ((1,), (1, 2, 5), tuple(range(1, 10))):
        ticks = inside([float(f"{m}e{e}") for e in range(e0, e1 + 1) for m in subs])  # exact decimals
        if len(ticks) >= 4:
            step = math.ceil(len(ticks) / 10)  # many decades: every step-th, at most 10
            return ticks[::step], tick_texts(ticks[::step], spaced="log")
    for nbins in range(5, 21):  # the fewest bins that put 4 round values inside (1, 2, 2.5 or 5 x 10^k apart)
        locator = MaxNLocator(nbins=nbins, steps=[1, 2, 2.5, 5, 10])
        ticks = inside([float(f"{t:.12g}") for t in locator.tick_values(lo, hi)])
        if len(ticks) >= 4:
            break
    return ticks, tick_texts(ticks, spaced="linear")


def tick_texts(ticks, spaced: str = "linear") -> list[str]:
    """Labels of axis ticks in one style: plain numbers where every tick is in [1e-3, 1e4), else
    mathtext powers of ten (``$2\\times10^{-5}$``); evenly spaced (``linear``) ticks with one number
    of decimals (``4.16, 4.18, 4.20``, not ``4.2, 4.18``), decade ticks (``log``) each as short as it is."""
    ticks = [float(t) for t in ticks]
    nonzero = [abs(t) for t in ticks if t != 0]
    plain = all(1e-3 <= a < 1e4 for a in nonzero)
    if spaced == "log":
        if plain:
            return [f"{t:g}" for t in ticks]
        out = []
        for t in ticks:
            m, e = f"{t:.6e}".split("e")
            m = f"{float(m):g}"
            out.append(f"$10^{{{int(e)}}}$" if m == "1" else f"${m}\\times10^{{{int(e)}}}$")
        return out
    scale = 0 if plain or not nonzero else math.floor(math.log10(max(nonzero)))
    vals = [t / 10.0 ** scale for t in ticks]
    for d in range(0, 13):
        if all(abs(float(f"{v:.{d}f}") - v) <= 1e-9 * max(1.0, abs(v)) for v in vals):
            break
    texts = [f"{v:.{d}f}" for v in vals]
    return texts if scale == 0 else [f"${t}\\times10^{{{scale}}}$" for t in texts]


def set_log_ticks(axis, lo: float, hi: float) -> None:
    """Put :func:`log_ticks` on a matplotlib axis (an Axes' xaxis/yaxis, or a colour bar's
    ``cb.ax.yaxis``), without minor ticks (unlabelled ones only clutter)."""
    from matplotlib.ticker import FixedFormatter, FixedLocator, NullFormatter, NullLocator

    ticks, texts = log_ticks(lo, hi)
    axis.set_major_locator(FixedLocator(ticks))
    axis.set_major_formatter(FixedFormatter(texts))
    axis.set_minor_locator(NullLocator())
    axis.set_minor_formatter(NullFormatter())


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
    """Cover every cell [j, i] of ``mask`` (edges ``xe``, ``ye``) with one patch: a compound path
    of one rectangle per run of neighbouring cells in a row.  One patch, not one per cell or run:
    each hatched patch is rendered on its own (a 4,096-cell strip drew 4,096 patches per figure,
    and a 512-cell sweep's dotted unlocated cells ~100 hatched runs per figure: most of the
    heatmaps' time, measured), while a compound path is hatched in one pass."""
    from matplotlib.path import Path

    verts, codes = [], []
    for j, row in enumerate(np.asarray(mask, bool)):
        for a, b in runs(row):
            x0, x1, y0, y1 = xe[a], xe[b], ye[j], ye[j + 1]
            verts += [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
            codes += [Path.MOVETO, Path.LINETO, Path.LINETO, Path.LINETO, Path.CLOSEPOLY]
    if verts:
        ax.add_patch(mpatches.PathPatch(Path(verts, codes), lw=0, **style))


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
    """Title the axes ``ax`` (the figure, for ``None``: a figure of several panels) with the title,
    then the run's :func:`footer` on its own lines (:func:`wrap`), and write the figure in the
    format of ``path``'s extension (:data:`FORMATS`; ValueError for another), with
    ``write(path, bytes)``: default :func:`~.outdir.atomic_write` (``PATH.tmp<pid>``, then renamed:
    several processes of one sweep may draw one file); a sweep passes its manifest's writer."""
    fmt = figure_format(path)
    if fmt is None:
        plt.close(fig)
        raise ValueError(f"{path!r}: a figure's name must end in {', '.join(FORMATS)}")
    text = wrap(title + "\n" + footer(ds))
    ax.set_title(text, fontsize=9) if ax is not None else fig.suptitle(text, fontsize=9)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format=fmt, dpi=120, bbox_inches="tight")
    finally:
        plt.close(fig)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    (write or atomic_write)(path, buf.getvalue())
    return path
