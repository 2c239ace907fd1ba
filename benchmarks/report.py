"""The markdown report (benchmarks.md, also printed to stdout) of a finished, summarised suite."""

from __future__ import annotations

import math

from .plan import DT, KZ_RANGE, N_FULL, T_FULL


def pct(v):
    return "–" if v is None else f"{100 * v:.0f}%"


def fmt(v, spec=".3g"):
    if v is None:
        return "–"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return format(v, spec)


def build_report(R):
    plan = R["plan"]
    L = []
    m = R["machine"]
    L.append(f"# blfdsc_jax benchmarks ({plan['mode']} mode)\n")
    L.append(f"- machine: {m['cpu']}, {m['cores_used']} cores pinned {m['affinity']} of {m['cpu_count']}, "
             f"{m['mem_gib']} GiB; {m['platform']}")
    L.append(f"- versions: " + ", ".join(f"{k} {v}" for k, v in R["versions"].items()))
    L.append(f"- XLA_FLAGS=`{R['env'].get('XLA_FLAGS', '')}`; threads: "
             + ", ".join(f"{k}={R['env'].get(k)}" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")))
    L.append(f"- project revision: {R.get('git', {}).get('head', '?')}"
             + (" (+ uncommitted changes in blfdsc_jax/)" if R.get("git", {}).get("dirty_package") else "")
             + f"; state form integrated by the ceiling / bare RK4 / diffrax: {R.get('state_form', '?')}")
    L.append(f"- model: paper preset, involute reference, θ0 = 1.2, lanes k_ζ = linspace{KZ_RANGE}; RK4 dt = {DT:g} s; "
             f"a full rollout is {T_FULL:g} s = {N_FULL} steps. Suite wall time: {R['wall_s']:.0f} s.")
    sf = [v for v in R.get("section_foreign_cpu_frac", {}).values() if v is not None]
    if sf and max(sf) > 0.05:
        L.append(f"- **contention**: other processes used up to {pct(max(sf))} of the pinned cores during a section "
                 f"(per section: " + ", ".join(f"{k} {pct(v)}" for k, v in R["section_foreign_cpu_frac"].items())
                 + "); throughputs are best-of chunks/repeats to limit the effect, but treat ratios between "
                   "differently-disturbed rows with care.")
    acc = R["accuracy"]
    if "reference" in acc:
        rf = acc["reference"]
        L.append(f"- accuracy metric: err = max over lanes of ‖ζ(T) − ζ_ref(T)‖₂ (m) at T = {rf['T']:g} s on "
                 f"{rf['lanes']} lanes (k_ζ = linspace{KZ_RANGE}); ζ_ref = {rf['method']}, its self-consistency "
                 f"‖ζ_dt/2 − ζ_dt/4‖ = {fmt(rf['self_consistency_dt2_vs_dt4'])} m. Matched (float64) means "
                 f"err ≤ {fmt(acc['targets']['float64'])} m = max(err of the project's float64 rollout, "
                 f"10 × the reference's self-consistency); matched (float32) means err ≤ err of the project's float32 rollout "
                 f"= {fmt(acc['targets']['float32'])} m.")
    L.append("")

    # ---- table 0: both cores, fewer steps
    ms = R.get("summary", {}).get("modes") or []
    if ms:
        L.append("## 0. Both cores and fewer steps: `bj.rollout` end to end (compile excluded)\n")
        L.append("Paper case, float64, lanes = the 8 accuracy lanes tiled; `devices` = XLA host devices the lanes are "
                 "split over (`shard_map`); fixed-dt rows run 1 s and are projected to 10 s (constant cost per step), "
                 "`auto` rows run the whole 10 s. × scipy = scipy LSODA at matched float64 accuracy, per rollout, on "
                 "2 cores (2 processes assumed ideal) ÷ ours.\n")
        L.append("| dt | devices | batch | steps per 10 s | lane-steps/s | ms per 10-s rollout | × fixed, 1 device | "
                 "× scipy LSODA | err (m) | resolved | contention |")
        L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|")
        for m in ms:
            L.append(f"| {m['dt']} | {m['devices']} | {m['B']} | {m['steps_per_10s']:,.0f} | {fmt(m['lane_steps_per_s'])} | "
                     f"{fmt(m['s_per_10s_rollout'] * 1e3)} | {fmt(m['x_fixed_1dev'], '.2f')} | "
                     f"{fmt(m['x_scipy_lsoda_2cores'], '.3g')} | {fmt(m['err'])} | {m['resolved']} | "
                     f"{pct(m['foreign_cpu_frac'])} |")
        L.append("")

    # ---- table 1: project sweep
    L.append("## 1. The project's rollout (compiled `advance`, compile excluded)\n")
    L.append("lane-steps/s = RK4 steps × lanes ÷ wall s of the best chunk of the run (the run is timed in "
             f"{plan['chunks']} chunks of whole 200-step blocks with one compiled `advance`); `whole` = over the whole run; "
             "contention = CPU share of our cores taken by other processes during the run.\n")
    L.append("| dtype | batch | steps | run s | lane-steps/s | whole | contention | 10-s rollouts/s | × f64 peak | f32 × f64 | "
             "err (m) | compile s (init+advance) | peak RSS run MiB | run Δ MiB | process maxrss MiB |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    S = R["summary"]
    peak64 = S["peak"]["float64"]["lane_steps_per_s"]
    for r in R["rollout"]:
        if "error" in r:
            L.append(f"| {r.get('dtype', '?')} | {r.get('B', '?')} | error: {r['error']} |")
            continue
        f32x = S["f32_speedup"].get(str(r["B"])) if r["dtype"] == "float32" else None
        err = acc.get("project", {}).get(r["dtype"], {}).get("err")
        c = r["compile_s"]
        L.append(f"| {r['dtype']} | {r['B']} | {r['steps']} | {fmt(r['run_best_s'])} | {fmt(r['lane_steps_per_s'])} | "
                 f"{fmt(r['lane_steps_per_s_whole_run'])} | {pct(r['foreign_cpu_frac_run'])} | "
                 f"{fmt(r['lane_steps_per_s'] / N_FULL)} | {fmt(r['lane_steps_per_s'] / peak64, '.2f')} | "
                 f"{fmt(f32x, '.2f')} | {fmt(err)} | {c['init_trace'] + c['init_compile']:.1f}+{c['advance_total']:.1f} | "
                 f"{fmt((r['peak_rss_run_kib'] or 0) / 1024, '.0f')} | "
                 f"{fmt(((r['peak_rss_run_kib'] or 0) - (r['rss_before_run_kib'] or 0)) / 1024, '.0f')} | "
                 f"{fmt(r['ru_maxrss_process_kib'] / 1024, '.0f')} |")
    L.append("")
    pl = S["plateau"]
    L.append(f"- peak: float64 {fmt(peak64)} lane-steps/s at batch {S['peak']['float64']['B']}; float32 "
             f"{fmt(S['peak']['float32']['lane_steps_per_s'])} at batch {S['peak']['float32']['B']}.")
    L.append(f"- plateau (batches {pl['batches']}, float64): min/peak = {fmt(pl['min_over_peak'], '.2f')} "
             f"→ {'within' if pl['within_25pct'] else 'NOT within'} 25% of the peak "
             f"(per batch: {', '.join(f'{b}: {v:.2f}' for b, v in pl['ratio_by_batch'].items())}).")
    if acc.get("project"):
        p64, p32 = acc["project"]["float64"], acc["project"]["float32"]
        L.append(f"- float32: speed-up over float64 by batch: "
                 + ", ".join(f"{b}: {v:.2f}×" for b, v in S["f32_speedup"].items())
                 + f"; accuracy loss: err {fmt(p32['err'])} m vs {fmt(p64['err'])} m in float64 "
                 f"(relative to ‖ζ(T)‖ ≈ {fmt(acc['zeta_norm'])} m: {fmt(p32['err'] / acc['zeta_norm'])}).")
    ie = S.get("integrator_efficiency", {})
    if ie:
        L.append("- integrator efficiency 4 × lane-steps/s ÷ RHS lane-evals/s (ceiling at batch "
                 + ", ".join(f"{c['B']}, {c['dtype']}" for c in R["ceiling"] if "error" not in c and len(c["cores"]) > 1)
                 + "): " + ", ".join(f"{k} {v:.2f}" for k, v in ie.items()) + ".")
    ck = S["checks"]
    L.append(f"- compile does not grow with steps: batch {ck['steps']['B']} compiles in "
             + ", ".join(f"{c:.1f} s at {s} steps" for s, c in ck["steps"]["compile_s"].items())
             + f"; nor with batch: {', '.join(f'{b}: {c:.1f} s' for b, c in ck['batch_compile_s'].items())} (init+advance, float64).")
    L.append(f"- memory does not grow with steps: batch {ck['steps']['B']} run-peak RSS "
             + ", ".join(f"{v / 1024:.0f} MiB at {s} steps" for s, v in ck["steps"]["peak_rss_kib"].items())
             + "; XLA temp buffers of `advance`: "
             + ", ".join(f"{(v or 0) / 2**20:.1f} MiB at {s} steps" for s, v in ck["steps"]["xla_temp_bytes"].items())
             + f"; throughput at the two step counts: "
             + ", ".join(f"{fmt(v)}" for v in ck["steps"]["lane_steps_per_s"].values()) + " lane-steps/s.")
    if R.get("api"):
        a = R["api"]
        if "error" not in a:
            L.append(f"- high-level `R.rollout` (batch {a['B']}, {a['steps']} steps, fresh process): first call "
                     f"{a['first_call_s']:.1f} s (compile included), second call {a['second_call_s']:.2f} s = "
                     f"{fmt(a['second_call_lane_steps_per_s'])} lane-steps/s.")
    L.append("")

    # ---- table 2: comparison
    L.append("## 2. Ceiling and peers, same model, same run (ratios against the project's rollout)\n")
    L.append("| method | batch | setting | err (m) | throughput | 10-s rollouts/s | × project same batch | × project peak | note |")
    L.append("|---|---:|---|---:|---:|---:|---:|---:|---|")
    for row in R["comparison"]:
        L.append("| " + " | ".join([row["method"], str(row["batch"]), row["setting"], fmt(row.get("err")),
                                     row["throughput"], fmt(row.get("rollouts_per_s")), fmt(row.get("x_same"), ".2f"),
                                     fmt(row.get("x_peak"), ".2f"), row.get("note", "")]) + " |")
    nb = R["peers"].get("numbalsoda") or {}
    if "self_check" in nb:
        c = nb["self_check"]
        L.append(f"\n- numbalsoda peer (numba {nb['versions']['numba']}, numbalsoda {nb['versions']['numbalsoda']}; "
                 f"compile {nb['compile_s']:.1f} s): checked against tests/reference_impl.py before timing: RHS at "
                 f"{c['rhs_states']} random states max rel. diff {fmt(c['rhs_max_rel_diff'], '.2g')} (≤ {c['rhs_tol']:g}); "
                 f"paper case over {c['horizon']:g} s at rtol = atol = {c['solver_tol']:g}, final state max rel. diff "
                 f"{fmt(c['final_max_rel_diff'], '.2g')} (≤ {c['final_tol']:g}), |Δζ| = {fmt(c['final_dzeta_m'], '.2g')} m. "
                 f"Its numba RHS alone: {nb['rhs']['ns_per_eval']:.0f} ns per evaluation (one lane, one core; CPU time "
                 f"{nb['rhs']['cpu_ns_per_eval']:.0f} ns). "
                 "Tiers: the loosest tolerance whose err ≤ 1e-6 m, ≤ 1e-9 m (issue 24) and ≤ the float64 target.")
    for line in R.get("skipped", []):
        L.append(f"\n- {line}")
    L.append("")

    # ---- table 3: breakdown
    bd = R.get("breakdown")
    if bd and "error" not in bd:
        L.append(f"## 3. Where a project step's time goes (float64)\n")
        L.append("| item | value |")
        L.append("|---|---|")
        for k, v in S["where_time_goes"].items():
            L.append(f"| {k} | {v} |")
        L.append("")
    L.append("## 4. Suite time by section\n")
    L.append(" | ".join(f"{k}: {v:.0f} s (contention {pct(R.get('section_foreign_cpu_frac', {}).get(k))})"
                        for k, v in R["section_wall_s"].items()))
    L.append("")
    return "\n".join(L)
