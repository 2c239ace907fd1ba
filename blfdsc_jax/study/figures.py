"""Figures: the paper's Fig. 2 and Fig. 3 for one run (heatmaps of sweeps live in :mod:`blfdsc_jax.study.heatmaps`).

Only plotting modules import matplotlib (Agg backend, PNG files).
"""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ANGLE_LABELS = (r"roll $\phi$", r"pitch $\theta$", r"yaw $\psi$")
ANGLE_SYMBOLS = (r"\phi", r"\theta", r"\psi")


def save_png(fig, path, dpi=130):
    """Write a PNG atomically (a crash never leaves a half-written figure) and close the figure."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _min_span(ax, span):
    """Keep round-off (e.g. 1e-8 rad of yaw) from being blown up to a full-height axis."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - span / 2, mid + span / 2)


def _angle_panels(t, desired, other, what, color, title, path, subscript=""):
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
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time t (s)")
    axes[0].set_title(title)
    return save_png(fig, path)


def simulation_figures(res, signals, out_dir: str, title: str = "") -> list[str]:
    """Write fig2a_position.png, fig2b_attitude.png, fig3a_filter.png, fig3b_filter_error.png."""
    os.makedirs(out_dir, exist_ok=True)
    t = res.t
    x = res.trajectory
    zd, etad, eta_tilde = signals["zeta_d"], signals["eta_d"], signals["eta_tilde"]
    paths = []
    sub = f" ({title})" if title else ""

    # Fig. 2a: 3-D position tracking
    fig = plt.figure(figsize=(7.5, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(zd[:, 0], zd[:, 1], zd[:, 2], "k--", lw=1.5, label=r"desired $\zeta_d(t)$")
    ax.plot(x.zeta[:, 0], x.zeta[:, 1], x.zeta[:, 2], "C0", lw=1.5, label=r"actual $\zeta(t)$")
    ax.scatter(*x.zeta[0], color="C3", s=25, label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("Fig. 2a: position tracking" + sub)
    ax.legend(loc="upper left")
    paths.append(save_png(fig, os.path.join(out_dir, "fig2a_position.png")))

    # Fig. 2b: attitude tracking with the ±π/2 lines; Fig. 3a: filter tracking η_d vs η_c
    paths.append(_angle_panels(t, etad, x.eta, "actual", "C0", "Fig. 2b: attitude tracking" + sub,
                               os.path.join(out_dir, "fig2b_attitude.png")))
    paths.append(_angle_panels(t, etad, x.eta_c, "filtered", "C1", "Fig. 3a: DSC filter tracking (18)" + sub,
                               os.path.join(out_dir, "fig3a_filter.png"), subscript="c"))

    # Fig. 3b: filter error η̃ = η_d − η_c
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(3):
        ax.plot(t, eta_tilde[:, i], lw=1.0, label=rf"$\tilde{{{ANGLE_SYMBOLS[i]}}} = {ANGLE_SYMBOLS[i]}_d - {ANGLE_SYMBOLS[i]}_c$")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(r"filter error $\tilde\eta$ (rad)")
    ax.set_title("Fig. 3b: filter error (20)" + sub)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    paths.append(save_png(fig, os.path.join(out_dir, "fig3b_filter_error.png")))
    return paths
