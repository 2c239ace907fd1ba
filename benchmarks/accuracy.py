"""The accuracy metric: a fine-step reference ζ(T), errors against it, and matching a tolerance ladder.

err = max over lanes of ‖ζ(T) − ζ_ref(T)‖₂ (m) on the accuracy lanes; ζ_ref is the bare RK4 of the
same vector field in float64 at dt/4 (``Model.run_bare``), checked against dt/2.
"""

from __future__ import annotations

import math

from .harness import log
from .plan import DT, KZ_RANGE


def reference_solution(model, n_acc, plan):
    """ζ(T) on the accuracy lanes by RK4 at dt/4 (float64), and its self-consistency vs dt/2."""
    import numpy as np

    B = plan["acc_lanes"]
    T = n_acc * DT
    x4, t4, tc4, _ = model.run_bare(B, 4 * n_acc, T / (4 * n_acc))
    x2, t2, tc2, _ = model.run_bare(B, 2 * n_acc, T / (2 * n_acc))
    z4, z2 = model.zeta(x4), model.zeta(x2)
    floor = float(np.max(np.linalg.norm(z2 - z4, axis=1)))
    return {"method": "RK4 float64 at dt/4 (bare, same vector field)", "dt": T / (4 * n_acc), "T": T, "lanes": B,
            "k_zeta": np.linspace(*KZ_RANGE, B).tolist(), "zeta_T": z4.tolist(),
            "self_consistency_dt2_vs_dt4": floor, "run_s": [t4, t2], "compile_s": [tc4, tc2],
            "finite": bool(np.all(np.isfinite(z4)))}


def err_vs_ref(z, zref, lanes=None):
    """max over lanes of ‖z − zref‖₂ (``lanes``: the rows of zref that z holds)."""
    import numpy as np

    z = np.asarray(z, dtype=np.float64)
    zref = np.asarray(zref, dtype=np.float64)
    if lanes is not None:
        zref = zref[lanes]
    return float(np.max(np.linalg.norm(z - zref, axis=-1)))


def pick(ladder, targets):
    """Loosest ladder entry meeting each accuracy target (or the most accurate one, flagged)."""
    res = {}
    for tier, target in targets.items():
        good = [e for e in ladder if e["ok"] and e["err"] <= target]
        if good:
            res[f"matched_{tier}"] = {"entry": good[0], "matched": True, "target": target}
        else:
            finite = [e for e in ladder if e["ok"] and math.isfinite(e["err"])]
            best = min(finite, key=lambda e: e["err"]) if finite else ladder[-1]
            res[f"matched_{tier}"] = {"entry": best, "matched": False, "target": target}
    return res


def measure(model, R, plan):
    """The suite's accuracy section: the reference, the project's error in both dtypes (from the
    rollout workers' final ζ), the modes rows' error, the targets; fills ``R["accuracy"]``.

    Returns (ζ_ref(T), ζ of the bare JAX RK4 after ``np_check_steps`` steps) for the peers.
    """
    import numpy as np

    ref = reference_solution(model, plan["n_acc"], plan)
    zref = np.asarray(ref["zeta_T"])
    R["accuracy"]["reference"] = ref
    R["accuracy"]["zeta_norm"] = float(np.max(np.linalg.norm(zref, axis=1)))
    proj = {}
    for r in R["rollout"]:
        if "error" not in r and r["B"] == plan["acc_lanes"] and "final_zeta" in r:
            proj[r["dtype"]] = {"err": err_vs_ref(r["final_zeta"], zref), "steps": r["steps"]}
    R["accuracy"]["project"] = proj
    for r in R.get("modes", []):
        if "error" not in r and abs(r["horizon"] - ref["T"]) < 1e-12:
            r["err"] = err_vs_ref(r["final_zeta"], zref)
    e64 = proj.get("float64", {}).get("err", 0.0)
    e32 = proj.get("float32", {}).get("err", float("nan"))
    R["accuracy"]["targets"] = {"float64": max(e64, 10 * ref["self_consistency_dt2_vs_dt4"]), "float32": e32}
    log(f"  reference self-consistency {ref['self_consistency_dt2_vs_dt4']:.3g} m; project err f64 {e64:.3g}, f32 {e32:.3g}")
    # short-horizon JAX RK4 for the NumPy check
    xs, _, _, _ = model.run_bare(plan["acc_lanes"], plan["np_check_steps"], DT)
    return zref, model.zeta(xs)
