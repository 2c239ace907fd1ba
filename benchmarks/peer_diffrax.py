"""Peer: diffrax (optional, ``pip install .[bench]``), vmapped over lanes.

* constant-step RK4 at dt0 = DT: throughput at a large batch, accuracy on two lanes over the
  full horizon;
* adaptive Tsit5 + PIDController: a tolerance ladder on the accuracy lanes, then throughput at
  the tolerance matched to float64 (vmapped adaptive lanes step in lockstep: the batch matters).
"""

from __future__ import annotations

import time

from .accuracy import err_vs_ref, pick
from .harness import CpuMeter, log
from .plan import DT


def rk4_tableau_solver(dfx):
    """Classical RK4 for diffrax: ``diffrax.RK4`` if this diffrax has it, else the Butcher tableau."""
    if hasattr(dfx, "RK4"):
        return dfx.RK4(), "diffrax.RK4"
    import numpy as np

    class RK4(dfx.AbstractERK):
        tableau = dfx.ButcherTableau(
            c=np.array([0.5, 0.5, 1.0]), b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]), b_error=np.zeros(4),
            a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])))
        interpolation_cls = dfx.ThirdOrderHermitePolynomialInterpolation.from_k

        def order(self, terms):
            return 4

    return RK4(), "classical RK4 ButcherTableau (diffrax has no RK4 class)"


def bench_diffrax(model, plan, zref, targets):
    try:
        import diffrax as dfx
    except ImportError:
        return {"skipped": "diffrax not installed (pip install .[bench])"}
    import jax
    import jax.numpy as jnp
    import numpy as np

    out = {"version": getattr(dfx, "__version__", "?")}
    term = dfx.ODETerm(lambda t, x, p: model.vector_field(t, x, p))
    rk4, rk4_name = rk4_tableau_solver(dfx)
    out["rk4_solver"] = rk4_name
    out["state_form"] = model.state_form

    def final_zeta(sol):  # ys has a leading save axis of length 1 (SaveAt(t1=True))
        last = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
        return model.to_arrays(last).zeta

    def rk4_solve(p, n):  # n static: the horizon and max_steps depend on it
        sol = dfx.diffeqsolve(term, rk4, 0.0, n * DT, DT, model.initial(p), p,
                              saveat=dfx.SaveAt(t1=True), stepsize_controller=dfx.ConstantStepSize(),
                              max_steps=n + 16)
        return final_zeta(sol), sol.stats["num_steps"]

    def timed(fn, *args):
        t0 = time.perf_counter()
        c = jax.jit(fn).lower(*args).compile()
        tc = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = jax.block_until_ready(c(*args))
        return r, time.perf_counter() - t0, tc

    # constant-step RK4: throughput at a large batch, accuracy on two lanes over the full horizon
    B, n = plan["dfx_rk4_B"], plan["dfx_rk4_steps"]
    (z, ns), el, tc = timed(jax.vmap(lambda p: rk4_solve(p, n)), model.params(B))
    steps = int(np.max(np.asarray(ns)))
    out["rk4"] = {"B": B, "steps": steps, "run_s": el, "compile_s": tc, "lane_steps_per_s": B * steps / el,
                  "finite": bool(np.all(np.isfinite(np.asarray(z))))}
    lanes = plan["scipy_lanes"]
    pa = jax.tree_util.tree_map(lambda a: a[np.asarray(lanes)], model.params(plan["acc_lanes"]))
    (z, ns), el, tc = timed(jax.vmap(lambda p: rk4_solve(p, plan["n_acc"])), pa)
    out["rk4"].update({"acc_lanes": lanes, "acc_err": err_vs_ref(z, zref, lanes), "acc_run_s": el,
                       "acc_steps": int(np.max(np.asarray(ns)))})
    log(f"    diffrax RK4: {out['rk4']['lane_steps_per_s']:.3g} lane-steps/s, err {out['rk4']['acc_err']:.3g}")

    # adaptive Tsit5 + PID: tolerance ladder on the accuracy lanes, then a throughput batch
    T = plan["n_acc"] * DT

    def tsit5_solve(p, rtol, atol):
        sol = dfx.diffeqsolve(term, dfx.Tsit5(), 0.0, T, DT, model.initial(p), p,
                              saveat=dfx.SaveAt(t1=True),
                              stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol),
                              max_steps=plan["tsit5_max_steps"])
        return (final_zeta(sol), sol.stats["num_steps"], sol.stats["num_rejected_steps"],
                sol.result == dfx.RESULTS.successful)

    g = jax.jit(jax.vmap(tsit5_solve, in_axes=(0, None, None)))
    pacc = model.params(plan["acc_lanes"])
    f64 = jnp.float64
    t0 = time.perf_counter()
    gc = g.lower(pacc, f64(1e-6), f64(1e-6)).compile()
    tc = time.perf_counter() - t0
    ladder = []
    for tol in plan["tol_ladder"]["Tsit5"]:
        t0 = time.perf_counter()
        z, ns, nr, okr = jax.block_until_ready(gc(pacc, f64(tol), f64(tol)))
        el = time.perf_counter() - t0
        ok = bool(np.all(np.asarray(okr)))
        err = err_vs_ref(z, zref)
        ladder.append({"rtol": tol, "atol": tol, "err": err if ok else float("nan"), "ok": ok, "run_s": el,
                       "B": plan["acc_lanes"], "wall_s_per_lane": el / plan["acc_lanes"],
                       "steps_max": int(np.max(np.asarray(ns))), "rejected_max": int(np.max(np.asarray(nr)))})
        log(f"    diffrax Tsit5 tol={tol:g}: err {err:.3g} m, steps {ladder[-1]['steps_max']}, {el:.3g} s")
        if ok and err <= targets["float64"]:
            break
    sel = pick(ladder, targets)
    tol = sel["matched_float64"]["entry"]["rtol"]
    thr = []
    for Bt in plan["tsit5_B"]:  # vmapped adaptive lanes step in lockstep: the batch size matters
        pt = model.params(Bt)
        t0 = time.perf_counter()
        gt = gc if Bt == plan["acc_lanes"] else g.lower(pt, f64(tol), f64(tol)).compile()
        tct = time.perf_counter() - t0
        m = CpuMeter().start()
        z, ns, nr, okr = jax.block_until_ready(gt(pt, f64(tol), f64(tol)))
        r = m.stop()
        el = r["wall_s"]
        thr.append({"B": Bt, "rtol": tol, "T": T, "run_s": el, "compile_s": tct, "s_per_lane": el / Bt,
                    "foreign_cpu_frac": r["foreign_cpu_frac"],
                    "steps_max": int(np.max(np.asarray(ns))), "steps_mean": float(np.mean(np.asarray(ns))),
                    "rejected_max": int(np.max(np.asarray(nr))), "all_ok": bool(np.all(np.asarray(okr)))})
        log(f"    diffrax Tsit5 B={Bt} tol={tol:g}: {el / Bt:.3g} s per lane-rollout")
    out["tsit5"] = {"compile_s": tc, "ladder": ladder, **sel, "throughput": thr}
    return out
