"""Gain tuning by sensitivities: from the paper gains, gradient steps on (k_ζ, A_η, K_η) that reduce
the RMS tracking error of the involute while the barrier holds and the run stays resolved.

    python studies/tuning.py [--horizon T] [--scheme stiff|rk4] [--iterations N] [--out DIR]

Each iteration asks ``bj.rollout(..., sensitivities=("k_zeta", "A_eta", "K_eta"))`` for the RMS
error (last quarter of the horizon) and its derivatives, takes a step of the normalised gradient
in log-gain space (the gains stay positive; a step of 0.1 changes a gain by ~10 %), and accepts it
only when the new run is better, ``ok``, barrier and pitch held and numerically resolved; otherwise
the step is halved (at most 5 times, then the search stops).  A_η and K_η move on their three
axes together.  The tuned gains are then checked by a plain RK4 rollout at 2.5e-5 s (no
sensitivities, another scheme than the search's).  Writes DIR/tuning.json (the path and the
check) and DIR/tuning.png; DIR defaults to studies/tuning next to this file.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

NAMES = ("k_zeta", "A_eta", "K_eta")


def _run(gains, horizon, scheme, sens=True):
    import blfdsc_jax as bj

    kw = dict(preset="paper", horizon=horizon)
    kw.update(dict(scheme="stiff") if scheme == "stiff" else dict(dt=2.5e-5))
    r = bj.rollout(dict(zip(NAMES, gains)), sensitivities=NAMES if sens else (), **kw)
    ok = (bj.STATUS[int(r["status"])] == "ok" and bool(r["blf_held"]) and bool(r["pitch_held"])
          and bool(r["numerically_resolved"]))
    out = {"gains": [float(g) for g in gains], "rms_position_error": float(r["rms_position_error"]),
           "barrier_ratio": float(r["barrier_ratio"]), "max_abs_pitch": float(r["max_abs_pitch"]),
           "status": bj.STATUS[int(r["status"])], "acceptable": ok}
    if sens:  # d J / d log g = g dJ/dg
        out["grad_log"] = [float(g * r[f"d_rms_position_error_d_{n}"]) for g, n in zip(gains, NAMES)]
    return out


def tune(horizon, scheme, iterations, step=0.1):
    x = np.log(np.array([10.0, 50.0, 20.0]))  # the paper's k_zeta, A_eta, K_eta
    cur = _run(np.exp(x), horizon, scheme)
    if not cur["acceptable"]:
        raise SystemExit(f"the paper gains are not acceptable at this horizon: {cur}")
    path = [dict(cur, iteration=0, step=0.0)]
    for it in range(1, iterations + 1):
        g = np.array(cur["grad_log"])
        if not np.all(np.isfinite(g)) or np.linalg.norm(g) == 0:
            break
        h, accepted = step, None
        for _ in range(6):
            trial = _run(np.exp(x - h * g / np.linalg.norm(g)), horizon, scheme)
            if trial["acceptable"] and trial["rms_position_error"] < cur["rms_position_error"]:
                accepted = trial
                break
            h /= 2
        if accepted is None:
            break
        x = x - h * g / np.linalg.norm(g)
        cur = accepted
        path.append(dict(cur, iteration=it, step=h))
        print(f"iteration {it}: gains {np.round(np.exp(x), 4).tolist()}, RMS {cur['rms_position_error']:.4g} m, "
              f"barrier ratio {cur['barrier_ratio']:.3f}", flush=True)
    return path


def check(path, horizon):
    """The first and last gains by a plain RK4 rollout at 2.5e-5 s."""
    first, last = (_run(np.array(p["gains"]), horizon, "rk4", sens=False) for p in (path[0], path[-1]))
    return {"paper_gains": first, "tuned_gains": last,
            "improvement": first["rms_position_error"] / last["rms_position_error"]}


def plot(path, chk, out, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [p["iteration"] for p in path]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    a1.semilogy(it, [p["rms_position_error"] for p in path], "o-", label="search scheme")
    a1.semilogy([it[0], it[-1]], [chk["paper_gains"]["rms_position_error"], chk["tuned_gains"]["rms_position_error"]],
                "s--", label="plain RK4 check")
    a1.set_xlabel("iteration")
    a1.set_ylabel("RMS |e_zeta| over the last quarter (m)")
    a1.legend(fontsize=8)
    for j, n in enumerate(NAMES):
        a2.plot(it, [p["gains"][j] / path[0]["gains"][j] for p in path], "o-", label=n)
    a2.plot(it, [p["barrier_ratio"] for p in path], "k:", label="max |e_theta| / k_theta")
    a2.set_xlabel("iteration")
    a2.set_ylabel("gain / paper gain")
    a2.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    from blfdsc_jax.study.figures import save_png

    save_png(fig, os.path.join(out, "tuning.png"), dpi=120)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--horizon", type=float, default=10.0, help="simulated time in s (default 10)")
    ap.add_argument("--scheme", default="stiff", choices=("stiff", "rk4"),
                    help="scheme of the search (default stiff; the check is always RK4 at 2.5e-5 s)")
    ap.add_argument("--iterations", type=int, default=8, help="gradient steps (default 8)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "tuning"),
                    help="output directory (default studies/tuning)")
    a = ap.parse_args(argv)
    if not a.horizon > 0:
        ap.error(f"--horizon must be > 0, got {a.horizon}")
    if a.iterations < 1:
        ap.error(f"--iterations must be >= 1, got {a.iterations}")
    from blfdsc_jax.study import outdir

    layout = outdir.Layout("tuning script", marker="tuning.marker.json", files=("tuning.png", "tuning.json"))
    try:  # the directory is this script's, or new: it never replaces a file it did not write
        outdir.claim(a.out, layout, {"config": {"horizon": a.horizon, "scheme": a.scheme, "iterations": a.iterations}}, force=True)
    except outdir.OutDirError as e:
        ap.exit(2, f"tuning.py: error: {e}\n")
    path = tune(a.horizon, a.scheme, a.iterations)
    chk = check(path, a.horizon)
    res = {"horizon": a.horizon, "scheme": a.scheme, "names": list(NAMES), "path": path, "check": chk}
    from blfdsc_jax.study.outdir import atomic_write

    atomic_write(os.path.join(a.out, "tuning.json"), json.dumps(res, indent=2))
    plot(path, chk, a.out, f"gradient steps on (k_zeta, A_eta, K_eta) from the paper gains, {a.scheme} search, "
                           f"{a.horizon:g} s; RMS x{1 / chk['improvement']:.3g} (RK4 check)")
    print(json.dumps(chk, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
