"""Peer: scipy ``solve_ivp`` per lane (LSODA, Radau) on a jitted single-lane RHS and Jacobian.

Each method walks a tolerance ladder, loosest first, and stops at the first entry that matches the
project's float64 accuracy; ``pick`` then selects the entries matched to float64 and float32.
"""

from __future__ import annotations

import time

from .accuracy import err_vs_ref, pick
from .harness import log
from .plan import DT


def bench_scipy(model, plan, zref, targets):
    """scipy solve_ivp per lane (LSODA, Radau) with a jitted single-lane RHS and Jacobian."""
    import jax
    import numpy as np
    from jax.flatten_util import ravel_pytree
    from scipy.integrate import solve_ivp

    T = plan["n_acc"] * DT
    pb = model.params(plan["acc_lanes"])
    lanes = plan["scipy_lanes"]
    p0 = jax.tree_util.tree_map(lambda a: a[0], pb)
    _, unravel_p = ravel_pytree(p0)
    _, unravel_x = ravel_pytree(model.initial_state(p0))

    def fflat(t, y, pf):
        return ravel_pytree(model.vector_field(t, unravel_x(y), unravel_p(pf)))[0]

    t0 = time.perf_counter()
    fj = jax.jit(fflat)
    jj = jax.jit(jax.jacfwd(fflat, argnums=1))
    lane_data = []
    for i in lanes:
        p1 = jax.tree_util.tree_map(lambda a: a[i], pb)
        pf = ravel_pytree(p1)[0]
        y0 = np.asarray(ravel_pytree(model.initial_state(p1))[0])
        np.asarray(fj(0.0, y0, pf))
        np.asarray(jj(0.0, y0, pf))
        lane_data.append((i, pf, y0))
    t_jit = time.perf_counter() - t0
    # dispatch cost of one wrapped call (what scipy pays per RHS / Jacobian evaluation)
    i, pf, y0 = lane_data[0]
    t0 = time.perf_counter()
    for _ in range(500):
        np.asarray(fj(0.1, y0, pf))
    f_call = (time.perf_counter() - t0) / 500
    t0 = time.perf_counter()
    for _ in range(100):
        np.asarray(jj(0.1, y0, pf))
    j_call = (time.perf_counter() - t0) / 100

    out = {"T": T, "lanes": lanes, "jit_s": t_jit, "rhs_call_s": f_call, "jac_call_s": j_call, "methods": {}}
    for method in ("LSODA", "Radau"):
        ladder = []
        for tol in plan["tol_ladder"][method]:
            per_lane = []
            for i, pf, y0 in lane_data:
                # float(t): one (weakly typed) signature, so scipy's np.float64 times never retrace
                f = lambda t, y, pf=pf: np.asarray(fj(float(t), y, pf))  # noqa: E731
                jac = lambda t, y, pf=pf: np.asarray(jj(float(t), y, pf))  # noqa: E731
                t0 = time.perf_counter()
                s = solve_ivp(f, (0.0, T), y0, method=method, rtol=tol, atol=tol, jac=jac)
                el = time.perf_counter() - t0
                per_lane.append({"lane": i, "wall_s": el, "status": int(s.status), "nfev": int(s.nfev),
                                 "njev": int(s.njev), "nlu": int(s.nlu), "steps": int(len(s.t) - 1),
                                 "zeta_T": s.y[:3, -1].tolist()})
            err = err_vs_ref([d["zeta_T"] for d in per_lane], zref, lanes)
            ok = all(d["status"] == 0 for d in per_lane)
            ladder.append({"rtol": tol, "atol": tol, "err": err if ok else float("nan"), "ok": ok,
                           "wall_s_per_lane": float(np.mean([d["wall_s"] for d in per_lane])), "lanes": per_lane})
            log(f"    scipy {method} tol={tol:g}: err {err:.3g} m, {ladder[-1]['wall_s_per_lane']:.3g} s/lane")
            if ok and err <= targets["float64"]:
                break
        out["methods"][method] = {"ladder": ladder, **pick(ladder, targets)}
    return out
