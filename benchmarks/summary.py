"""The suite's derived numbers: peaks, plateau, checks, efficiency, the comparison rows, the breakdown.

``summarize(R)`` adds ``R["summary"]`` and ``R["comparison"]`` (both go into benchmarks.json) to
what the sections measured; report.py formats them.
"""

from __future__ import annotations

import math

from .plan import DT, N_FULL, T_FULL
from .report import fmt, pct


def summarize(R):
    """Fill ``R["summary"]`` (with its ``where_time_goes``) and ``R["comparison"]``."""
    plan = R["plan"]
    ok = [r for r in R["rollout"] if "error" not in r]
    by = {(r["dtype"], r["B"]): r for r in ok}
    S = {"peak": {}}
    for d in ("float64", "float32"):
        rs = [r for r in ok if r["dtype"] == d]
        if rs:
            b = max(rs, key=lambda r: r["lane_steps_per_s"])
            S["peak"][d] = {"B": b["B"], "lane_steps_per_s": b["lane_steps_per_s"]}
        else:
            S["peak"][d] = {"B": None, "lane_steps_per_s": float("nan")}
    peak64 = S["peak"]["float64"]["lane_steps_per_s"]
    rb = {B: by[("float64", B)]["lane_steps_per_s"] / peak64 for B in plan["plateau"] if ("float64", B) in by}
    S["plateau"] = {"batches": plan["plateau"], "ratio_by_batch": rb, "min_over_peak": min(rb.values()) if rb else None,
                    "within_25pct": bool(rb) and min(rb.values()) >= 0.75}
    S["f32_speedup"] = {str(B): by[("float32", B)]["lane_steps_per_s"] / by[("float64", B)]["lane_steps_per_s"]
                        for (d, B) in by if d == "float32" and ("float64", B) in by}
    # compile / memory checks
    sc = R.get("steps_check") or {}
    d, B, s = plan["steps_check"]
    main = by.get((d, B))
    pair = [x for x in (sc, main) if x and "error" not in x]
    S["checks"] = {
        "steps": {"B": B, "dtype": d,
                  "compile_s": {x["steps"]: x["compile_s"]["total"] for x in pair},
                  "peak_rss_kib": {x["steps"]: x["peak_rss_run_kib"] for x in pair},
                  "xla_temp_bytes": {x["steps"]: (x["xla_memory"] or {}).get("temp_size_in_bytes") for x in pair},
                  "lane_steps_per_s": {x["steps"]: x["lane_steps_per_s"] for x in pair}},
        "batch_compile_s": {r["B"]: r["compile_s"]["total"] for r in ok if r["dtype"] == "float64"},
        "batch_peak_rss_kib": {r["B"]: r["peak_rss_run_kib"] for r in ok if r["dtype"] == "float64"},
    }
    # integrator efficiency
    ceil = {c["dtype"]: c for c in R["ceiling"] if "error" not in c and len(c["cores"]) > 1}
    eff = {}
    for r in ok:
        c = ceil.get(r["dtype"])
        if c:
            eff[f"{r['dtype']}@{r['B']}"] = 4 * r["lane_steps_per_s"] / c["rhs_lane_evals_per_s"]
    S["integrator_efficiency"] = eff
    S["modes"] = modes_summary(R)
    R["summary"] = S
    R["comparison"] = comparison_rows(R, by)
    S["where_time_goes"] = where_time_goes(R, by)


def scipy_matched_s_per_rollout(R):
    """scipy LSODA at matched float64 accuracy: wall s per 10-s rollout on one core (None if not run)."""
    sp = R["peers"].get("scipy") or {}
    d = sp.get("methods", {}).get("LSODA")
    if not d:
        return None
    return d["matched_float64"]["entry"]["wall_s_per_lane"] * (T_FULL / sp["T"])


def modes_summary(R):
    rows = [r for r in R.get("modes", []) if "error" not in r]
    base = next((r for r in rows if r["dt"] == "fixed" and r["devices"] == 1), None)
    sci = scipy_matched_s_per_rollout(R)
    out = []
    for r in rows:
        out.append({"dt": r["dt"], "devices": r["devices"], "B": r["B"], "horizon": r["horizon"],
                    "steps_per_10s": r["n_steps"] * T_FULL / r["horizon"], "lane_steps_per_s": r["lane_steps_per_s"],
                    "s_per_10s_rollout": r["s_per_10s_rollout"],
                    "x_fixed_1dev": base["s_per_10s_rollout"] / r["s_per_10s_rollout"] if base else None,
                    # scipy on 2 cores = 2 processes, assumed ideal
                    "x_scipy_lsoda_2cores": (sci / 2) / r["s_per_10s_rollout"] if sci else None,
                    "err": r.get("err"), "resolved": r["resolved"], "foreign_cpu_frac": r.get("foreign_cpu_frac")})
    return out


def comparison_rows(R, by):
    plan, S, acc = R["plan"], R["summary"], R["accuracy"]
    peak64 = S["peak"]["float64"]["lane_steps_per_s"]
    peak32 = S["peak"]["float32"]["lane_steps_per_s"]
    err64 = acc.get("project", {}).get("float64", {}).get("err")
    err32 = acc.get("project", {}).get("float32", {}).get("err")
    rows = []

    def proj(d, B):
        r = by.get((d, B))
        if r is None:  # nearest measured batch
            cands = [k for k in by if k[0] == d]
            if not cands:
                return None, None
            k = min(cands, key=lambda k: abs(math.log(k[1]) - math.log(max(B, 1))))
            r = by[k]
        return r["lane_steps_per_s"], r["B"]

    Bc = plan["compare_B"]
    for d, err, pk in (("float64", err64, peak64), ("float32", err32, peak32)):
        v, b = proj(d, Bc)
        if v:
            rows.append({"method": f"**project rollout** ({d})", "batch": b, "setting": f"RK4 dt={DT:g}, metrics + certificate",
                         "err": err, "throughput": f"{fmt(v)} lane-steps/s", "rollouts_per_s": v / N_FULL,
                         "x_same": 1.0 if d == "float64" else v / proj("float64", b)[0], "x_peak": v / peak64,
                         "note": "base" if d == "float64" else "× same = f32 vs f64"})
        pb = S["peak"][d]["B"]
        if pb is not None and pb != b:
            rows.append({"method": f"project rollout ({d}), peak", "batch": pb, "setting": "", "err": err,
                         "throughput": f"{fmt(pk)} lane-steps/s", "rollouts_per_s": pk / N_FULL,
                         "x_same": 1.0 if d == "float64" else pk / proj("float64", pb)[0],
                         "x_peak": pk / peak64, "note": ""})
    for c in R["ceiling"]:
        if "error" in c:
            continue
        v, b = proj(c["dtype"], c["B"])
        bound = c["rhs_lane_evals_per_s"] / 4
        eff = 4 * v / c["rhs_lane_evals_per_s"] if v else None
        rows.append({"method": f"ceiling: bare RHS ({c['dtype']}, {len(c['cores'])} core{'s' if len(c['cores']) > 1 else ''})",
                     "batch": c["B"], "setting": "fori_loop of vmapped vector_field",
                     "err": None, "throughput": f"{fmt(c['rhs_lane_evals_per_s'])} RHS lane-evals/s",
                     "rollouts_per_s": bound / N_FULL, "x_same": bound / v if v else None,
                     "x_peak": bound / (peak64 if c["dtype"] == "float64" else peak32),
                     "note": f"RK4 bound = RHS/4; project efficiency 4·steps/RHS = {fmt(eff, '.2f')}"
                             + (f" (at batch {b})" if b != c["B"] else "")
                             + f"; contention {pct(c.get('foreign_cpu_frac_best'))}"})
    bd = R.get("breakdown") or {}
    for r in bd.get("bare_rk4", []):
        v, b = proj("float64", r["B"])
        rows.append({"method": "bare RK4 in JAX (rk4_step + vector_field, no metrics/certificate)", "batch": r["B"],
                     "setting": f"dt={DT:g}", "err": err64, "throughput": f"{fmt(r['lane_steps_per_s'])} lane-steps/s",
                     "rollouts_per_s": r["lane_steps_per_s"] / N_FULL, "x_same": r["lane_steps_per_s"] / v if v else None,
                     "x_peak": r["lane_steps_per_s"] / peak64, "note": "err = project's (same scheme, same dt)"})
    npb = R["peers"].get("numpy") or {}
    for r in npb.get("runs", []):
        v, b = proj("float64", r["B"])
        rows.append({"method": "NumPy-vectorised RK4 (1 thread)", "batch": r["B"], "setting": f"dt={DT:g}",
                     "err": err64, "throughput": f"{fmt(r['lane_steps_per_s'])} lane-steps/s",
                     "rollouts_per_s": r["lane_steps_per_s"] / N_FULL, "x_same": r["lane_steps_per_s"] / v if v else None,
                     "x_peak": r["lane_steps_per_s"] / peak64,
                     "note": f"same scheme: after {npb['check_steps']} steps |Δζ| vs JAX RK4 = "
                             f"{fmt(npb['max_abs_dzeta_vs_jax_rk4'])} m; contention {pct(r.get('foreign_cpu_frac_best'))}"})
    dx = R["peers"].get("diffrax") or {}
    if "rk4" in dx:
        r = dx["rk4"]
        v, b = proj("float64", r["B"])
        rows.append({"method": "diffrax constant-step RK4, vmapped", "batch": r["B"], "setting": f"dt0={DT:g}",
                     "err": r["acc_err"], "throughput": f"{fmt(r['lane_steps_per_s'])} lane-steps/s",
                     "rollouts_per_s": r["lane_steps_per_s"] / N_FULL, "x_same": r["lane_steps_per_s"] / v if v else None,
                     "x_peak": r["lane_steps_per_s"] / peak64,
                     "note": f"{dx['rk4_solver']}; err on lanes {r['acc_lanes']}"})
    if "tsit5" in dx:
        t = dx["tsit5"]
        m = t["matched_float64"]
        for th in t["throughput"]:
            rps = 1.0 / th["s_per_lane"] * (th["T"] / T_FULL) if th["s_per_lane"] > 0 else None
            v, b = proj("float64", th["B"])
            rows.append({"method": "diffrax Tsit5 + PIDController, vmapped", "batch": th["B"],
                         "setting": f"rtol=atol={th['rtol']:g}", "err": m["entry"]["err"],
                         "throughput": f"{th['s_per_lane']:.3g} s per rollout",
                         "rollouts_per_s": rps, "x_same": rps / (v / N_FULL) if v and rps else None,
                         "x_peak": rps / (peak64 / N_FULL) if rps else None,
                         "note": ("matched" if m["matched"] else "NOT matched (most accurate tried)")
                                 + f"; {th['steps_max']} accepted + {th['rejected_max']} rejected steps per lane "
                                   f"(max) over T={th['T']:g} s ≈ {6 * (th['steps_max'] + th['rejected_max']):,} RHS evals "
                                   f"vs RK4's {4 * round(th['T'] / DT):,}; contention {pct(th['foreign_cpu_frac'])}"})
    sp = R["peers"].get("scipy") or {}
    for meth, d in sp.get("methods", {}).items():
        for tier, base_d, pk in (("float64", "float64", peak64), ("float32", "float32", peak32)):
            m = d[f"matched_{tier}"]
            e = m["entry"]
            if tier == "float32" and e is d["matched_float64"]["entry"]:
                continue
            if tier == "float32" and meth == "Radau":
                continue
            s_lane = e["wall_s_per_lane"] * (T_FULL / sp["T"])
            rps2 = 2.0 / s_lane
            rows.append({"method": f"scipy solve_ivp {meth} (per lane, jitted RHS+Jacobian)", "batch": "1/process",
                         "setting": f"rtol=atol={e['rtol']:g}", "err": e["err"],
                         "throughput": f"{s_lane:.3g} s per rollout (1 core)", "rollouts_per_s": rps2,
                         "x_same": rps2 / (pk / N_FULL), "x_peak": rps2 / (peak64 / N_FULL),
                         "note": ("matched " + tier if m["matched"] else f"NOT matched {tier} (best tried)")
                                 + f"; 2 cores = 2 processes assumed ideal; × same = vs project {base_d} peak; "
                                   f"lanes {sp['lanes']}"})
    rows += numbalsoda_rows(R, peak64)
    return rows


def numbalsoda_rows(R, peak64):
    """The numbalsoda peer at each accuracy tier (issue 24's 1e-6 m and 1e-9 m, then the suite's
    float64 target), credited with two ideal processes on the two cores as scipy is."""
    nb = R["peers"].get("numbalsoda") or {}
    if "ladder" not in nb:
        return []  # not installed or failed: the line under the table says which
    rows, seen = [], set()
    for tier, target in nb["tiers"].items():
        m = nb[f"matched_{tier}"]
        e = m["entry"]
        name = f"≤ {tier} m" if tier != "float64" else "float64"
        if tier == "float64" and e["rtol"] in seen and m["matched"]:
            continue  # the same entry as a tier above: one row says it
        seen.add(e["rtol"])
        s_lane = e["s_per_10s_rollout_1core"]
        rps2 = 2.0 / s_lane
        rows.append({"method": "numbalsoda lsoda + numba cfunc RHS (per lane)", "batch": "1/process",
                     "setting": f"rtol=atol={e['rtol']:g}", "err": e["err"],
                     "throughput": f"{s_lane * 1e3:.3g} ms per rollout (1 core), {s_lane / 2 * 1e3:.3g} ms on 2 cores",
                     "cpu_ms_per_rollout": e["cpu_s_per_lane"] * (T_FULL / nb["T"]) * 1e3,
                     "rollouts_per_s": rps2, "x_same": rps2 / (peak64 / N_FULL), "x_peak": rps2 / (peak64 / N_FULL),
                     "note": (f"matched {name} (target {target:.3g} m)" if m["matched"]
                              else f"NOT matched {name} (target {target:.3g} m; best tried)")
                             + f"; its CPU time {e['cpu_s_per_lane'] * (T_FULL / nb['T']) * 1e3:.3g} ms per rollout"
                             + f"; {e['nfev_per_lane'] * (T_FULL / nb['T']):,.0f} RHS evals per rollout × "
                               f"{nb['rhs']['ns_per_eval']:.0f} ns = {e['rhs_share']:.0%} of its time; 2 cores = 2 "
                               f"processes assumed ideal; lanes {nb['lanes']}; contention {pct(e.get('foreign_cpu_frac'))}"})
    return rows


def where_time_goes(R, by):
    bd = R.get("breakdown") or {}
    if not bd or "error" in bd:
        return {}
    W = {}
    B = bd["B"]
    pb = {x["B"]: x for x in bd.get("project", [])}
    r = pb.get(B) or by.get(("float64", B))
    if r:
        step = 1.0 / r["lane_steps_per_s"]
        rhs = bd["rhs_s_per_lane_eval"]
        obs = bd["rhs_plus_observe_s_per_lane_eval"] - rhs
        cert = bd["stability_check_s_per_lane_step"]
        W[f"project step at batch {B} (timed in the same section)"] = (
            f"{step * 1e6:.3f} µs per lane-step (contention {pct(r.get('foreign_cpu_frac'))})")
        W["4 RHS evaluations (standalone RHS loop)"] = f"{4 * rhs * 1e6:.3f} µs ({4 * rhs / step:.0%})"
        nbr = ((R["peers"].get("numbalsoda") or {}).get("rhs") or {}).get("ns_per_eval")
        if nbr:
            W[f"one RHS evaluation: JAX vmapped at batch {B} (per lane) vs the numba scalar cfunc (numbalsoda peer, 1 core)"] = (
                f"{rhs * 1e9:.0f} ns vs {nbr:.0f} ns (JAX / numba = {rhs * 1e9 / nbr:.2f}×)")
        W["observe() extra at the step point (nested jvp for η̇_d, η̈_d, ratios)"] = f"{obs * 1e6:.3f} µs ({obs / step:.0%})"
        W["certificate every 200 steps (jacfwd + eigvals), per step"] = (
            f"{cert * 1e6:.3f} µs ({cert / step:.0%}); one check = {bd['stability_check_s_per_lane'] * 1e6:.1f} µs/lane "
            f"(jacfwd {bd['jacfwd_s_per_lane'] * 1e6:.1f}, eigvals {bd['eigvals_s_per_lane'] * 1e6:.1f})")
        rest = step - 4 * rhs - obs - cert
        W["remainder by difference (metrics.update, loop, axpy; absorbs noise)"] = f"{rest * 1e6:.3f} µs ({rest / step:.0%})"
    cc = bd.get("project_one_check")
    if cc and r:
        W["measured: certificate once per run instead of every 200 steps"] = (
            f"{1e6 / cc['lane_steps_per_s']:.3f} µs per lane-step ({cc['lane_steps_per_s'] / r['lane_steps_per_s']:.2f}× "
            f"the default's throughput, {cc['steps']} steps)")
    for br in bd.get("bare_rk4", []):
        pr = pb.get(br["B"])
        if pr:
            W[f"bare RK4 vs project at batch {br['B']}"] = (
                f"{1e6 / br['lane_steps_per_s']:.3f} vs {1e6 / pr['lane_steps_per_s']:.3f} µs per lane-step "
                f"(bare = {br['lane_steps_per_s'] / pr['lane_steps_per_s']:.2f}× the project's rate; contention "
                f"{pct(br.get('foreign_cpu_frac'))} / {pct(pr.get('foreign_cpu_frac'))})")
    ph = by.get(("float64", R["plan"]["hlo_B"]))
    if ph and ph.get("hlo"):
        h = ph["hlo"]
        W["compiled advance: fusion kernels (per computation, top)"] = ", ".join(f"{k}: {v}" for k, v in h["fusions_by_computation"].items())
        W["compiled advance: math instructions"] = ", ".join(f"{k} {v}" for k, v in h["ops"].items())
    for br in bd.get("bare_rk4", [])[:1]:
        W["compiled bare RK4: fusion kernels (top)"] = ", ".join(f"{k}: {v}" for k, v in br["hlo"]["fusions_by_computation"].items())
    ce = [c for c in R["ceiling"] if "error" not in c and c.get("hlo")]
    if ce:
        h = ce[0]["hlo"]
        W["compiled RHS loop: fusion kernels / sine / cosine instructions"] = (
            f"{max(h['fusions_by_computation'].values())} / {h['ops']['sine']} / {h['ops']['cosine']}")
    jx = bd.get("rhs_jaxpr")
    if jx:
        W["one RHS as written (jaxpr)"] = f"{jx['eqns']} eqns: " + ", ".join(f"{k} {v}" for k, v in jx["prims"].items())
    c1 = [c for c in R["ceiling"] if "error" not in c and len(c["cores"]) == 1]
    c2 = [c for c in R["ceiling"] if "error" not in c and len(c["cores"]) > 1 and c["dtype"] == "float64"]
    if c1 and c2:
        W["XLA threading: RHS ceiling 2 cores / 1 core"] = f"{c2[0]['rhs_lane_evals_per_s'] / c1[0]['rhs_lane_evals_per_s']:.2f}×"
    b1 = [b for b in bd.get("bare_rk4", []) if b["B"] == 1]
    p1 = pb.get(1)
    if b1 and p1:
        W["batch 1 (dispatch-bound)"] = (f"project {1e6 / p1['lane_steps_per_s']:.1f} µs per step vs bare RK4 "
                                         f"{1e6 / b1[0]['lane_steps_per_s']:.1f} µs")
    return W
