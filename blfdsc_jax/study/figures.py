"""Figures: the paper's Fig. 2 and Fig. 3 for one run (heatmaps of sweeps live in :mod:`blfdsc_jax.study.heatmaps`).

A run that ends at an event (filter (11) escaped, barrier (27) breached, non-finite state) is
recorded up to the event and NaN after: the time axes still span the horizon, and the event is
marked where it happened (a labelled vertical line; the position there on Fig. 2a).
Every figure is titled with what was run: the caller's words (preset, overrides, reference) and
the run's own settings (:func:`run_settings`: horizon, scheme, step or tolerances, dtype).
Only plotting modules import matplotlib (Agg backend, PNG files).
"""

from __future__ import annotations

import math
import os

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .canvas import wrap  # noqa: E402

ANGLE_LABELS = (r"roll $\phi$", r"pitch $\theta$", r"yaw $\psi$")
ANGLE_SYMBOLS = (r"\phi", r"\theta", r"\psi")


def save_png(fig, path, dpi=130):
    """Write a PNG atomically and close the figure: drawn in memory, then written under the
    temporary name ``PATH.tmp<pid>`` in the same folder and renamed (:func:`~.outdir.atomic_write`),
    so a crash never leaves a half-written figure, and a failed write leaves no temporary file."""
    import io

    from .outdir import atomic_write

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    atomic_write(path, buf.getvalue())
    return path


def run_settings(cfg) -> str:
    """``horizon 10 s, RK4 dt 2.5e-05 s, float64``: how a run was integrated, from its config
    (the stiff scheme: its step or tolerances and its sampling)."""
    step = cfg.dt_text if cfg.stiff else f"RK4 {cfg.dt_text}"
    return f"horizon {cfg.horizon:g} s, {step}, {cfg.dtype}"


def _min_span(ax, span):
    """Keep round-off (e.g. 1e-8 rad of yaw) from being blown up to a full-height axis."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - span / 2, mid + span / 2)


def _mark_event(ax, event, label: bool = True):
    """A vertical line at the event's time on a time axis, with its text beside it at the top."""
    if event is None:
        return
    text, t = event
    ax.axvline(t, color="r", ls=":", lw=1.2)
    if label:
        ax.annotate(f"{text}, t = {t:.4g} s", xy=(t, 1.0), xycoords=("data", "axes fraction"), xytext=(-3, -3),
                    textcoords="offset points", ha="right", va="top", fontsize=8, color="r")


def _time_axis(ax, horizon):
    """Time axes span the whole horizon, so a run that ended early shows where it stopped."""
    if horizon is not None:
        ax.set_xlim(0.0, horizon)


def _angle_panels(t, desired, other, what, color, title, path, subscript="", event=None, horizon=None):
    """Three stacked panels φ, θ, ψ: desired (dashed) against ``other``; ±π/2 on the pitch panel."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, desired[:, i], "k--", lw=1.2, label=rf"desired ${ANGLE_SYMBOLS[i]}_d$")
        sym = ANGLE_SYMBOLS[i] + (f"_{subscript}" if subscript else "")
        ax.plot(t, other[:, i], color, lw=1.2, label=rf"{what} ${sym}$")
        if i == 1:
            for s in (1, -1):
                ax.axhline(s * math.pi / 2, color="b", lw=1.0, label=r"$\pm\pi/2$" if s > 0 else None)
        ax.set_ylabel(f"{ANGLE_LABELS[i]} (rad)")
        _min_span(ax, 0.1)
        _mark_event(ax, event, label=i == 0)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    _time_axis(axes[-1], horizon)
    axes[-1].set_xlabel("time t (s)")
    axes[0].set_title(title)
    return save_png(fig, path)


def _last_sample(t, x):
    """Index of the last recorded sample (the trajectory is NaN after a run's first event)."""
    ok = np.flatnonzero(np.isfinite(t) & np.all(np.isfinite(x), axis=-1))
    return int(ok[-1]) if ok.size else 0


def simulation_figures(res, signals, out_dir: str, title: str = "", event=None) -> list[str]:
    """Write fig2a_position.png, fig2b_attitude.png, fig3a_filter.png, fig3b_filter_error.png.

    ``title`` says what was run (preset, overrides, reference); every figure's title says it on a
    line of its own, with the run's :func:`run_settings`.  ``event`` is the run's first event as
    ``(text, time)``, marked on every figure (None: the run reached the horizon).
    """
    os.makedirs(out_dir, exist_ok=True)
    t = res.t
    x = res.trajectory
    zd, etad, eta_tilde = signals["zeta_d"], signals["eta_d"], signals["eta_tilde"]
    cfg = getattr(res, "config", None)
    horizon = getattr(cfg, "horizon", None)
    paths = []
    what = "; ".join(([title] if title else []) + ([run_settings(cfg)] if cfg is not None else []))

    def heading(text):
        return wrap(text + (f"\n{what}" if what else ""), 80)

    # Fig. 2a: 3-D position tracking
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(zd[:, 0], zd[:, 1], zd[:, 2], "k--", lw=1.5, label=r"desired $\zeta_d(t)$")
    ax.plot(x.zeta[:, 0], x.zeta[:, 1], x.zeta[:, 2], "C0", lw=1.5, label=r"actual $\zeta(t)$")
    ax.scatter(*x.zeta[0], color="C3", s=25, label="start")
    if event is not None:
        ax.scatter(*x.zeta[_last_sample(t, x.zeta)], color="r", marker="x", s=60,
                   label=f"{event[0]}, t = {event[1]:.4g} s")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(heading("Fig. 2a: position tracking"))
    ax.legend(loc="upper left")
    paths.append(save_png(fig, os.path.join(out_dir, "fig2a_position.png")))

    # Fig. 2b: attitude tracking with the ±π/2 lines; Fig. 3a: filter tracking η_d vs η_c
    paths.append(_angle_panels(t, etad, x.eta, "actual", "C0", heading("Fig. 2b: attitude tracking"),
                               os.path.join(out_dir, "fig2b_attitude.png"), event=event, horizon=horizon))
    paths.append(_angle_panels(t, etad, x.eta_c, "filtered", "C1", heading("Fig. 3a: DSC filter tracking (18)"),
                               os.path.join(out_dir, "fig3a_filter.png"), subscript="c", event=event, horizon=horizon))

    # Fig. 3b: filter error η̃ = η_d − η_c
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(3):
        ax.plot(t, eta_tilde[:, i], lw=1.0, label=rf"$\tilde{{{ANGLE_SYMBOLS[i]}}} = {ANGLE_SYMBOLS[i]}_d - {ANGLE_SYMBOLS[i]}_c$")
    _mark_event(ax, event)
    _time_axis(ax, horizon)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(r"filter error $\tilde\eta$ (rad)")
    ax.set_title(heading("Fig. 3b: filter error (20)"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    paths.append(save_png(fig, os.path.join(out_dir, "fig3b_filter_error.png")))
    return paths
