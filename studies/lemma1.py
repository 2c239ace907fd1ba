"""Lemma 1 along the paper run: the ratio ‖h‖/(‖e_η‖ + ‖r_τ‖) whose sup is the α of Lemma 1.

    python studies/lemma1.py [--horizon T] [--out DIR]

h = b3(η) − T_d/‖T_d‖ is the thrust-direction error, e_η the attitude error (23), r_τ = η̃̇ + α_τ η̃
the DSC filter surface (21).  Lemma 1 claims ‖h‖ ≤ α (‖e_η‖ + ‖r_τ‖) for a constant α, and (47)
needs β = α c.  Along the paper's own run (preset ``paper``, involute, RK4 at 2.5e-5 s, one sample
per ms) this script writes DIR/lemma1.png (the ratio on a log scale over the terms, the instants
where the denominator nearly vanishes while η̃ does not shaded) and DIR/lemma1.json (the numbers
quoted in docs/paper/lemma1.md).  DIR defaults to studies/lemma1 next to this file.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

NEAR = 0.2
"""The denominator "nearly vanishes" where it is below NEAR × its median over the run while ‖η̃‖
stays above it: there ‖h‖ cannot follow it down (h depends on η, not on η̃ alone)."""


def measure(horizon: float) -> dict:
    import blfdsc_jax as bj
    from blfdsc_jax.sim.rollout import trajectory_signals

    res = bj.rollout(preset="paper", horizon=horizon, dt=2.5e-5, record=True, record_every=min(1e-3, horizon / 1000))
    sig = trajectory_signals(res)
    t = np.asarray(res.t)
    h, e, r, et = (np.asarray(sig[k]) for k in ("h_norm", "e_eta_norm", "r_tau_norm", "eta_tilde_norm"))
    den = e + r
    ratio = np.where(den >= 1e-9, h / np.where(den > 0, den, 1.0), np.nan)
    near = (den < NEAR * np.nanmedian(den)) & (et > den)
    return {"t": t, "h": h, "den": den, "eta_tilde": et, "ratio": ratio, "near": near,
            "alpha_hat": float(res["alpha_hat"]), "c": float(res["c"]), "beta": float(res["beta"]),
            "status": bj.STATUS[int(res["status"])], "resolved": bool(res["numerically_resolved"])}


def summary(m: dict) -> dict:
    ratio, near, t = m["ratio"], m["near"], m["t"]
    i = int(np.nanargmax(ratio))
    return {"horizon": float(t[-1]), "samples": int(len(t)), "status": m["status"], "resolved": m["resolved"],
            "alpha_hat": m["alpha_hat"], "c": m["c"], "beta": m["beta"],
            "ratio_median": float(np.nanmedian(ratio)), "ratio_p90": float(np.nanpercentile(ratio, 90)),
            "ratio_max": float(ratio[i]), "t_ratio_max": float(t[i]),
            "den_at_max": float(m["den"][i]), "eta_tilde_at_max": float(m["eta_tilde"][i]),
            "den_median": float(np.nanmedian(m["den"])),
            "near_vanishing_samples": int(near.sum()), "max_ratio_where_near": float(np.nanmax(np.where(near, ratio, np.nan)))
            if near.any() else None, "max_ratio_elsewhere": float(np.nanmax(np.where(near, np.nan, ratio)))}


def plot(m: dict, s: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = m["t"]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(9, 6.5), constrained_layout=True)
    from blfdsc_jax.study.canvas import runs

    for ax in (a1, a2):
        for a, b in runs(m["near"]):  # sample indices [a, b)
            ax.axvspan(t[a], t[min(b, len(t) - 1)], color="tab:red", alpha=0.15, lw=0)
    a1.semilogy(t, m["ratio"], lw=0.8, color="k", label=r"$\|h\|/(\|e_\eta\|+\|r_\tau\|)$")
    a1.axhline(s["alpha_hat"], color="tab:red", ls="--", lw=1, label=rf"$\hat\alpha$ = sup = {s['alpha_hat']:.3g}")
    a1.axhline(s["ratio_median"], color="tab:blue", ls=":", lw=1, label=f"median {s['ratio_median']:.3g}")
    a1.set_ylabel("Lemma 1 ratio")
    a1.legend(loc="upper right", fontsize=8)
    a1.set_title(f"Lemma 1 along the paper run (preset paper, involute, RK4 2.5e-5 s, {s['horizon']:g} s): "
                 f"beta = alpha c = {s['beta']:.3g}", fontsize=9)
    a2.semilogy(t, m["h"], lw=0.8, label=r"$\|h\|$")
    a2.semilogy(t, m["den"], lw=0.8, label=r"$\|e_\eta\|+\|r_\tau\|$")
    a2.semilogy(t, m["eta_tilde"], lw=0.8, label=r"$\|\tilde\eta\|$")
    a2.set_xlabel("t (s)")
    a2.set_ylabel("norm")
    a2.legend(loc="upper right", fontsize=8, title=f"shaded: denominator < {NEAR:g} x its median while "
              r"$\|\tilde\eta\|$ > it", title_fontsize=8)
    from blfdsc_jax.study.figures import save_png

    save_png(fig, path, dpi=120)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--horizon", type=float, default=10.0, help="simulated time in s (default 10, the paper's)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "lemma1"),
                    help="output directory (default studies/lemma1)")
    a = ap.parse_args(argv)
    if not a.horizon > 0:
        ap.error(f"--horizon must be > 0, got {a.horizon}")
    from blfdsc_jax.study import outdir

    layout = outdir.Layout("lemma1 script", marker="lemma1.marker.json", files=("lemma1.png", "lemma1.json"))
    try:  # the directory is this script's, or new: it never replaces a file it did not write
        outdir.claim(a.out, layout, {"config": {"horizon": a.horizon}}, force=True)
    except outdir.OutDirError as e:
        ap.exit(2, f"lemma1.py: error: {e}\n")
    m = measure(a.horizon)
    s = summary(m)
    plot(m, s, os.path.join(a.out, "lemma1.png"))
    from blfdsc_jax.study.outdir import atomic_write

    atomic_write(os.path.join(a.out, "lemma1.json"), json.dumps(s, indent=2))
    print(json.dumps(s, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
