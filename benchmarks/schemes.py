"""Section "schemes": the stiff scheme beside RK4 ``dt="auto"`` and the stiff peers, turnaround,
and the cost of a sensitivity direction (issues 9, 11, 12).

    python -m benchmarks --section schemes [--quick] [--out DIR]

writes ``DIR/schemes.md`` and ``DIR/schemes.json`` (default ``benchmarks/results``).  Every row is
the paper case (θ(0) = 1.2, the involute, 10 s), float64, lanes k_ζ = linspace(4, 12, 8) tiled to
the batch, metrics and certificate included; errors are max over the 8 lanes of ‖ζ(T) − ζ_ref(T)‖
against the suite's reference (bare RK4 at dt/4, :mod:`benchmarks.accuracy`).  The project's rows
run in fresh pinned subprocesses (first call compiles, the second is timed); scipy runs one lane
per process and is credited with two ideal processes on the two cores.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
import time

from . import accuracy, project
from .harness import REPO, log, run_worker, section, write_json
from .plan import T_FULL

ACCURACIES = {"1e-6": 1e-6, "1e-10": 1e-10}  # m, the two accuracy tiers of issue 11
STIFF_LADDER = [(1e-4, 1e-6), (1e-5, 1e-7), (1e-6, 1e-8), (1e-7, 1e-9), (1e-8, 1e-10), (1e-9, 1e-11)]  # (rtol, atol)
DFX_LADDER = [1e-6, 1e-8, 1e-10]
TARGETS = {"x_lsoda": 50.0, "x_rk4_auto_1e-6": 20.0, "x_rk4_auto_1e-10": 8.0, "x_diffrax": 10.0,
           "default_study_x_auto": 4.0, "simulate_warm_s": 3.0, "sweep_x_plain_warm": 1.5, "sweep_x_plain_cold": 1.0}


def _plan(quick):
    if quick:
        return {"B": 8, "T": 0.2, "ladder": STIFF_LADDER[:2], "auto": True, "scipy_ladder":
                {"LSODA": [1e-6, 1e-10], "Radau": [1e-6]}, "dfx_B": 8, "dfx_ladder": [1e-6],
                "sweep_cells": 64, "sens_B": 8, "sens_T": 0.02, "study": False}
    return {"B": 512, "T": T_FULL, "ladder": STIFF_LADDER, "auto": True,
            "scipy_ladder": {"LSODA": [1e-6, 1e-8, 1e-10, 1e-12, 1e-13], "Radau": [1e-6, 1e-8, 1e-10, 1e-11]},
            "dfx_B": 64, "dfx_ladder": DFX_LADDER, "sweep_cells": 4096, "sens_B": 64, "sens_T": 1.0, "study": True}


def _tier(rows, err_key="err"):
    """{tier: the cheapest row with err <= the tier's accuracy} (None where no row reaches it)."""
    out = {}
    for tier, acc in ACCURACIES.items():
        good = [r for r in rows if r.get(err_key) is not None and r[err_key] <= acc]
        out[tier] = min(good, key=lambda r: r["s_per_10s_rollout"]) if good else None
    return out


def _stiff_rows(pl, zref):
    rows = []
    for rtol, atol in pl["ladder"]:
        r = run_worker("paper", host_devices=2, devices=2, dt="auto", B=pl["B"], horizon=pl["T"], scheme="stiff",
                       rtol=rtol, atol=atol, timeout=1500)
        if "error" in r:
            log(f"  stiff rtol={rtol:g}: {r['error']}")
            continue
        r["err"] = accuracy.err_vs_ref(r["final_zeta"], zref) if pl["T"] == T_FULL else None
        rows.append(r)
        log(f"  stiff rtol={rtol:g} atol={atol:g}, 2 devices: {r['n_steps']} steps ({r['n_rejected']} rejected), "
            f"err {r['err']}, {r['s_per_10s_rollout'] * 1e3:.3g} ms per 10-s rollout, resolved {r['resolved']}")
    one = []
    for tier, r in _tier(rows).items():  # the matched rows again: on one device, and without the sampling
        if r is not None and "steps_only_s_per_10s_rollout" not in r:
            x = run_worker("paper", host_devices=2, devices=2, dt="auto", B=pl["B"], horizon=pl["T"], scheme="stiff",
                           rtol=r["rtol"], atol=r["atol"], sample_dt=pl["T"], timeout=1500)
            if "error" not in x:  # the same steps, the metrics sampled at t = 0 and the horizon only
                r["steps_only_s_per_10s_rollout"] = x["s_per_10s_rollout"]
                log(f"  stiff rtol={r['rtol']:g}, 2 devices, no sampling: {x['s_per_10s_rollout'] * 1e3:.3g} ms")
        if r is not None and all((r["rtol"], 1) != (x["rtol"], x["devices"]) for x in one):
            x = run_worker("paper", host_devices=1, devices=1, dt="auto", B=pl["B"], horizon=pl["T"], scheme="stiff",
                           rtol=r["rtol"], atol=r["atol"], timeout=1500)
            if "error" not in x:
                x["err"] = r["err"]
                one.append(x)
                log(f"  stiff rtol={x['rtol']:g}, 1 device: {x['s_per_10s_rollout'] * 1e3:.3g} ms per 10-s rollout")
    return rows, one


def _rk4_auto(pl, zref):
    r = run_worker("paper", host_devices=2, devices=2, dt="auto", B=pl["B"], horizon=pl["T"], timeout=3000)
    if "error" not in r:
        r["err"] = accuracy.err_vs_ref(r["final_zeta"], zref) if pl["T"] == T_FULL else None
        log(f"  RK4 dt=auto, 2 devices: {r['n_steps']} steps, err {r['err']}, "
            f"{r['s_per_10s_rollout'] * 1e3:.3g} ms per 10-s rollout")
    return r


def _scipy(model, pl, zref):
    from .peer_scipy import bench_scipy

    plan = {"n_acc": round(pl["T"] / 2.5e-5), "acc_lanes": 8, "scipy_lanes": [0, 7], "tol_ladder": pl["scipy_ladder"]}
    out = bench_scipy(model, plan, zref, {"float64": min(ACCURACIES.values())})
    rows = {}
    for method, d in out["methods"].items():
        rows[method] = [{"rtol": e["rtol"], "err": e["err"] if e["ok"] else None,
                         "s_per_10s_rollout": e["wall_s_per_lane"] * T_FULL / pl["T"] / 2,  # 2 ideal processes
                         "steps": max(x["steps"] for x in e["lanes"])} for e in d["ladder"]]
    return {"raw": out, "rows": rows}


def _diffrax(model, pl, zref):
    try:
        import diffrax as dfx
    except ImportError:
        return {"skipped": "diffrax not installed (pip install .[bench])"}
    import jax
    import jax.numpy as jnp
    import numpy as np

    term = dfx.ODETerm(lambda t, x, p: model.vector_field(t, x, p))
    out = {"version": getattr(dfx, "__version__", "?"), "B": pl["dfx_B"], "solvers": {}}
    for name in ("Kvaerno5", "Kvaerno3"):
        solver = getattr(dfx, name)()

        def solve(p, rtol, atol, solver=solver):
            sol = dfx.diffeqsolve(term, solver, 0.0, pl["T"], 1e-4, model.initial(p), p, saveat=dfx.SaveAt(t1=True),
                                  stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol), max_steps=200_000)
            last = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
            return (model.to_arrays(last).zeta, sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"],
                    sol.result == dfx.RESULTS.successful)

        g = jax.jit(jax.vmap(solve, in_axes=(0, None, None)))
        # the batch: the 8 accuracy lanes tiled (vmapped adaptive lanes step in lockstep)
        p = jax.tree_util.tree_map(lambda a: jnp.asarray(np.resize(np.asarray(a), (pl["dfx_B"],) + a.shape[1:])),
                                   model.params(8))
        f64 = jnp.float64
        t0 = time.perf_counter()
        c = g.lower(p, f64(1e-6), f64(1e-8)).compile()
        tc = time.perf_counter() - t0
        rows = []
        for tol in pl["dfx_ladder"]:
            t0 = time.perf_counter()
            z, na, nr, ok = jax.block_until_ready(c(p, f64(tol), f64(tol * 1e-2)))
            el = time.perf_counter() - t0
            good = bool(np.all(np.asarray(ok)))
            err = accuracy.err_vs_ref(np.asarray(z)[:8], zref) if good and pl["T"] == T_FULL else None
            rows.append({"rtol": tol, "atol": tol * 1e-2, "err": err, "ok": good, "run_s": el,
                         "s_per_10s_rollout": el / pl["dfx_B"] * T_FULL / pl["T"],
                         "steps": int(np.max(np.asarray(na))), "rejected": int(np.max(np.asarray(nr)))})
            log(f"  diffrax {name} rtol={tol:g}: {rows[-1]['steps']} steps + {rows[-1]['rejected']} rejected, "
                f"err {err}, {rows[-1]['s_per_10s_rollout'] * 1e3:.4g} ms per 10-s rollout")
            if err is not None and err <= min(ACCURACIES.values()):
                break  # both tiers met: tighter tolerances only cost more
        out["solvers"][name] = {"compile_s": tc, "rows": rows}
    return out


def _timed(cmd, env):
    t0 = time.perf_counter()
    cp = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    return time.perf_counter() - t0, cp


def _turnaround(pl):
    """simulate --json and the exploratory sweep with a cold then a warm private cache, the
    plain script beside the sweep, the CLI import alone."""
    cache = tempfile.mkdtemp(prefix="blfdsc-bench-cache-")
    work = tempfile.mkdtemp(prefix="blfdsc-bench-out-")
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=cache)
    env.pop("BLFDSC_NO_CACHE", None)
    env.pop("JAX_ENABLE_COMPILATION_CACHE", None)  # the driver's measuring env turns JAX's cache off
    env.pop("XLA_FLAGS", None)  # the CLI picks its own devices (one per core)
    out = {"cache_dir": "a fresh temporary directory"}
    try:
        imp = [float(_timed(project.import_command(), env)[1].stdout.strip() or "nan") for _ in range(3)]
        out["import_s"] = min(imp)
        for scheme in ("rk4", "stiff"):
            rows = []
            for temp in ("cold", "warm"):
                args = ["simulate", "--preset", "paper", "--json", "--scheme", scheme]  # simulate's default is stiff
                wall, cp = _timed(project.cli_command(*args), env)
                ok = cp.returncode == 0
                res = json.loads(cp.stdout) if ok else {}
                rows.append({"cache": temp, "wall_s": wall, "rc": cp.returncode, "n_steps": res.get("config", {}).get("n_steps"),
                             "status": res.get("status"), "stderr_tail": "" if ok else cp.stderr[-2000:]})
                log(f"  simulate --preset paper --json --scheme {scheme}, {temp} cache: {wall:.2f} s (rc {cp.returncode})")
            out[f"simulate_{scheme}"] = rows
        n = pl["sweep_cells"]
        args = ["sweep", "--axis", f"k_zeta=2:12:{n}", "--set", "theta0=1.2", "--horizon", "0.2", "--dt", "1e-4"]
        rows = []
        for temp in ("cold", "warm"):
            d = os.path.join(work, f"sweep-{temp}")
            wall, cp = _timed(project.cli_command(*args, "--out", d), env)
            times = next((ln for ln in cp.stderr.splitlines() + cp.stdout.splitlines() if ln.startswith("time: ")), "")
            rows.append({"cache": temp, "wall_s": wall, "rc": cp.returncode, "phases": times[6:],
                         "stderr_tail": "" if cp.returncode == 0 else cp.stderr[-2000:]})
            log(f"  sweep of {n} cells, {temp} cache: {wall:.2f} s (rc {cp.returncode}); {times}")
        out["sweep"] = rows
        plain = run_worker("plain_sweep", host_devices=2, B=n, steps=2000, horizon=0.2)
        out["plain_script"] = plain
        if "error" not in plain:
            log(f"  plain vmapped RK4 script, {n} cells: {plain['process_wall_s']:.2f} s (import {plain['import_s']:.2f}, "
                f"compile {plain['compile_s']:.2f}, run {plain['run_s']:.2f}, write {plain['write_s']:.3f})")
            for r in rows:
                r["x_plain"] = plain["process_wall_s"] / r["wall_s"]
        if pl["study"]:
            rows = []
            for temp in ("cold", "warm"):  # the first run of each mode compiles, the second loads
                # the study file says scheme = "stiff": the RK4 run must say rk4 (--dt auto alone kept the
                # stiff scheme, adaptive, and the two rows compared the stiff scheme cold with itself warm)
                for label, extra in (("dt auto", ["--scheme", "rk4", "--dt", "auto"]), ("stiff", ["--scheme", "stiff"])):
                    d = os.path.join(work, f"{label.replace(' ', '_')}-{temp}")
                    wall, cp = _timed(project.cli_command("sweep", os.path.join(REPO, "studies", "default.toml"),
                                                          *extra, "--out", d), env)
                    cells = next((ln for ln in cp.stdout.splitlines() if ln.startswith("cells: ")), "")
                    times = next((ln for ln in cp.stderr.splitlines() + cp.stdout.splitlines()
                                  if ln.startswith("time: ")), "")
                    rows.append({"mode": label, "cache": temp, "wall_s": wall, "rc": cp.returncode, "cells": cells[7:],
                                 "phases": times[6:], "stderr_tail": "" if cp.returncode == 0 else cp.stderr[-2000:]})
                    log(f"  default study, {label}, {temp} cache: {wall:.1f} s (rc {cp.returncode}); {cells}; {times}")
            out["default_study"] = rows
    finally:
        shutil.rmtree(cache, ignore_errors=True)
        shutil.rmtree(work, ignore_errors=True)
    return out


def run_section(args, R, out_dir):
    pl = _plan(args.quick)
    R["schemes_plan"] = pl
    partial = os.path.join(out_dir, "schemes.partial.json")
    model = project.Model()
    with section(R, "schemes: reference"):
        ref = accuracy.reference_solution(model, round(pl["T"] / 2.5e-5), {"acc_lanes": 8})
        zref = ref["zeta_T"]
        R["reference"] = {k: v for k, v in ref.items() if k != "zeta_T"}
        log(f"  reference: {ref['method']}, self-consistency {ref['self_consistency_dt2_vs_dt4']:.3g} m")
    done = {}
    if args.resume and os.path.exists(partial):  # sections of an interrupted run of the same plan
        with open(partial) as fh:
            old = json.load(fh)
        then, now = old.get("schemes_plan") or {}, json.loads(json.dumps(pl))
        same = [k for k in SECTIONS if all(then.get(x) == now.get(x) for x in SECTION_PLAN[k])]
        if same:  # a section is reused when the plan entries it depends on are unchanged
            done = {k: v for k, v in old.items() if k not in (args.redo or []) and (k not in SECTIONS or k in same)
                    and not (k == "stiff_1dev" and "stiff" not in same)}
            rev_then = old.get("section_revision", {})
            R["section_revision"] = {k: rev_then.get(k, _rev(old)) for k in SECTIONS if k in done}
            log(f"  resuming: sections {[k for k in SECTIONS if k in done]} from {partial}")
    jobs = {"stiff": lambda: _stiff_rows(pl, zref), "rk4_auto": lambda: _rk4_auto(pl, zref) if pl["auto"] else None,
            "scipy": lambda: _scipy(model, pl, zref), "diffrax": lambda: _diffrax(model, pl, zref),
            "turnaround": lambda: _turnaround(pl),
            "sensitivity": lambda: run_worker("sensitivity", host_devices=1, B=pl["sens_B"], horizon=pl["sens_T"])}
    for key in SECTIONS:
        if key in done:
            R[key] = done[key]
            if key == "stiff":
                R["stiff_1dev"] = done["stiff_1dev"]
            continue
        with section(R, f"schemes: {key}"):
            val = jobs[key]()
        if key == "stiff":
            R["stiff"], R["stiff_1dev"] = val
        else:
            R[key] = val
        R.setdefault("section_revision", {})[key] = _rev(R)
        write_json(partial, R)
    write_json(partial, R)  # with the sections reused after the last one measured (a later --resume keeps them)
    R["comparison"] = compare(R)


def _rev(R) -> str:
    return (R.get("git", {}).get("head") or "?").split()[0]


SECTIONS = ("stiff", "rk4_auto", "scipy", "diffrax", "turnaround", "sensitivity")
SECTION_PLAN = {"stiff": ("B", "T", "ladder"), "rk4_auto": ("B", "T", "auto"), "scipy": ("T", "scipy_ladder"),
                "diffrax": ("T", "dfx_B", "dfx_ladder"), "turnaround": ("sweep_cells", "study"),
                "sensitivity": ("sens_B", "sens_T")}
"""The plan entries each section's rows depend on (``--resume`` reuses a section whose entries match)."""


def compare(R):
    """The ratios of issue 11 and 9, each with its target and whether it is met."""
    st, st1 = _tier(R["stiff"]), _tier(R["stiff_1dev"])
    out = {}
    auto = R.get("rk4_auto") or {}
    for tier in ACCURACIES:
        s = st[tier]
        if s is None:
            out[tier] = {"note": "no stiff row reached this accuracy"}
            continue
        row = {"stiff_2dev": s["s_per_10s_rollout"], "stiff_1dev": (st1[tier] or {}).get("s_per_10s_rollout"),
               "stiff_rtol": s["rtol"], "stiff_err": s["err"], "stiff_steps": s["n_steps"],
               "stiff_steps_only_2dev": s.get("steps_only_s_per_10s_rollout")}
        for method, rows in (R["scipy"].get("rows") or {}).items():
            m = _tier(rows)[tier]
            row[f"x_{method.lower()}"] = m["s_per_10s_rollout"] / s["s_per_10s_rollout"] if m else None
            row[f"{method.lower()}_rtol"] = m["rtol"] if m else None
            row[f"{method.lower()}_s"] = m["s_per_10s_rollout"] if m else None
        if auto.get("err") is not None and auto["err"] <= ACCURACIES[tier]:
            row["x_rk4_auto"] = auto["s_per_10s_rollout"] / s["s_per_10s_rollout"]
            row["rk4_auto_s"] = auto["s_per_10s_rollout"]
        for name, d in ((R.get("diffrax") or {}).get("solvers") or {}).items():
            m = _tier(d["rows"])[tier]
            row[f"x_{name.lower()}"] = m["s_per_10s_rollout"] / s["s_per_10s_rollout"] if m else None
        out[tier] = row
    return out


def _phase(text: str, name: str):
    """Seconds of one phase in the sweep's ``time:`` line (``plan 0.01 s, chunks 8.25 s, ...``), or None."""
    import re

    m = re.search(rf"{name} ([0-9.]+) s", text or "")
    return float(m.group(1)) if m else None


def _why(tier, c) -> str:
    """What a missed LSODA / RK4-auto target would need, against what the steps alone cost."""
    need = []
    for k, base, target in (("x_lsoda", "lsoda_s", TARGETS["x_lsoda"]),
                            ("x_rk4_auto", "rk4_auto_s", TARGETS[f"x_rk4_auto_{tier}"])):
        if c.get(k) is not None and c[k] < target and c.get(base):
            need.append(f"{k[2:]} needs <= {c[base] / target * 1e3:.3g} ms per rollout (missed by {target / c[k]:.2f}x)")
    if not need:
        return ""
    steps = c.get("stiff_steps_only_2dev")
    text = "; ".join(need)
    if steps:
        text += (f"; the same {c['stiff_steps']} steps with the metrics sampled at t = 0 and the horizon only take "
                 f"{steps * 1e3:.3g} ms, so the sampling every 1e-3 s (10,000 evaluations of the hierarchy's observations per 10-s "
                 f"rollout) is {(c['stiff_2dev'] - steps) * 1e3:.3g} ms of the "
                 f"{c['stiff_2dev'] * 1e3:.3g} ms")
    return text


def _f(v, spec=".3g"):
    return "–" if v is None else format(v, spec)


def report(R) -> str:
    L = ["# The stiff scheme, turnaround and sensitivities (benchmarks/schemes.py)", "",
         f"Command: `{R['command']}`; machine {R['machine']['cpu']}, cores {R['machine']['affinity']}; "
         f"revision {_rev(R)}{' (package sources dirty)' if R['git'].get('dirty_package') else ''}; "
         f"wall {R['wall_s']:.0f} s"
         + (f"; sections measured at revisions {R['section_revision']}" if R.get("section_revision") else "") + ".",
         "", "Paper case, float64, metrics and certificate included, ms per 10-s rollout "
         f"(batch {R['schemes_plan']['B']}; scipy: 2 ideal processes on the 2 cores).", "",
         "| method | setting | steps | err (m) | ms per 10-s rollout |", "|---|---|---|---|---|"]
    for r in R["stiff"] + R["stiff_1dev"]:
        L.append(f"| stiff (rodas5p), {r['devices']} device(s) | rtol {r['rtol']:g}, atol {r['atol']:g} | "
                 f"{r['n_steps']} + {r['n_rejected']} rej. | {_f(r['err'])} | {r['s_per_10s_rollout'] * 1e3:.3g} |")
    a = R.get("rk4_auto") or {}
    if "s_per_10s_rollout" in a:
        L.append(f"| RK4 dt=auto, 2 devices | dt_max 2.5e-4 | {a['n_steps']} | {_f(a['err'])} | "
                 f"{a['s_per_10s_rollout'] * 1e3:.3g} |")
    for method, rows in (R["scipy"].get("rows") or {}).items():
        for r in rows:
            L.append(f"| scipy {method} | rtol = atol = {r['rtol']:g} | {r['steps']} | {_f(r['err'])} | "
                     f"{r['s_per_10s_rollout'] * 1e3:.3g} |")
    dfx = R.get("diffrax") or {}
    if "skipped" in dfx:
        L.append(f"| diffrax | {dfx['skipped']} | | | |")
    for name, d in (dfx.get("solvers") or {}).items():
        for r in d["rows"]:
            L.append(f"| diffrax {name} + PID, vmap {dfx['B']} | rtol {r['rtol']:g}, atol {r['atol']:g} | "
                     f"{r['steps']} + {r['rejected']} rej. | {_f(r['err'])} | {r['s_per_10s_rollout'] * 1e3:.4g} |")
    L += ["", "Ratios at matched accuracy (the cheapest row of each method with err <= the tier; stiff on 2 "
          "devices; target in brackets):", ""]
    for tier, c in R["comparison"].items():
        if "note" in c:
            L.append(f"- {tier} m: {c['note']}")
            continue
        parts = [f"stiff rtol {c['stiff_rtol']:g} ({c['stiff_steps']} steps, err {_f(c['stiff_err'])} m) "
                 f"{c['stiff_2dev'] * 1e3:.3g} ms (1 device {_f(c['stiff_1dev'] and c['stiff_1dev'] * 1e3)} ms)"]
        for k, t in (("x_lsoda", TARGETS["x_lsoda"]), ("x_radau", None), ("x_rk4_auto", TARGETS[f"x_rk4_auto_{tier}"]),
                     ("x_kvaerno5", TARGETS["x_diffrax"]), ("x_kvaerno3", TARGETS["x_diffrax"])):
            if k in c:
                parts.append(f"{_f(c[k])}x {k[2:]}" + (f" [>= {t:g}: {'met' if c[k] and c[k] >= t else 'MISSED'}]"
                                                       if t else ""))
        L.append(f"- {tier} m: " + "; ".join(parts))
        why = _why(tier, c)
        if why:
            L.append(f"  - why missed: {why}")
    t = R["turnaround"]
    L += ["", "## Turnaround (fresh private compilation cache: cold, then warm)", "",
          f"CLI import alone: {t.get('import_s', float('nan')):.2f} s.", ""]
    for scheme in ("rk4", "stiff"):
        for r in t.get(f"simulate_{scheme}", []):
            L.append(f"- `blfdsc simulate --preset paper --json --scheme {scheme}`, "
                     f"{r['cache']} cache: {r['wall_s']:.2f} s ({r['n_steps']} steps, {r['status']})"
                     + (f" [warm <= {TARGETS['simulate_warm_s']:g} s: "
                        f"{'met' if r['wall_s'] <= TARGETS['simulate_warm_s'] else 'MISSED'}]" if r["cache"] == "warm" else ""))
    p = t.get("plain_script") or {}
    for r in t.get("sweep", []):
        tgt = TARGETS[f"sweep_x_plain_{r['cache']}"]
        L.append(f"- sweep of {R['schemes_plan']['sweep_cells']} cells (`--set theta0=1.2 --horizon 0.2 --dt 1e-4`), "
                 f"{r['cache']} cache: {r['wall_s']:.2f} s; phases: {r['phases']}; "
                 f"{_f(r.get('x_plain'))}x the plain script [>= {tgt:g}: "
                 f"{'met' if (r.get('x_plain') or 0) >= tgt else 'MISSED'}]")
    if "process_wall_s" in p:
        L.append(f"- plain vmapped RK4 script, same cells and steps, no conditions: {p['process_wall_s']:.2f} s "
                 f"(import {p['import_s']:.2f}, compile {p['compile_s']:.2f}, run {p['run_s']:.2f}, write {p['write_s']:.3f})")
    rows = t.get("default_study") or []
    for r in rows:
        L.append(f"- `blfdsc sweep studies/default.toml` with {r['mode']}, {r.get('cache', 'cold')} cache: "
                 f"{r['wall_s']:.1f} s; cells: {r['cells']}" + (f"; phases: {r['phases']}" if r.get("phases") else ""))
    for temp in ("cold", "warm"):
        pair = {r["mode"]: r for r in rows if r.get("cache", "cold") == temp}
        if len(pair) != 2:
            continue
        rk4, stf = pair["dt auto"], pair["stiff"]
        x = rk4["wall_s"] / stf["wall_s"]
        met = x >= TARGETS["default_study_x_auto"]
        L.append(f"- default study, {temp} cache, stiff vs dt auto: {x:.2f}x [>= {TARGETS['default_study_x_auto']:g}: "
                 f"{'met' if met else 'MISSED'}]; same statuses: {'yes' if rk4['cells'] == stf['cells'] else 'NO'}")
        chunks = _phase(stf.get("phases", ""), "chunks")
        if not met and chunks is not None:
            rest = stf["wall_s"] - chunks
            L.append(f"  - why missed: the stiff run's chunks (the rollouts, with their compile or load) take {chunks:.1f} s "
                     f"of its {stf['wall_s']:.1f} s; the other {rest:.1f} s (starting Python and JAX, planning, writing, "
                     f"the heatmaps) are not rollouts, so even free rollouts would give at most "
                     f"{rk4['wall_s'] / rest:.2f}x")
    s = R.get("sensitivity") or {}
    if "rows" in s:
        L += ["", f"## Sensitivities (batch {s['B']}, {s['horizon']:g} s of RK4 at dt {s['dt']:g}, one device)", ""]
        for r in s["rows"]:
            L.append(f"- {len(r['directions'])} direction(s) {r['directions']}: {r['run_s']:.3g} s warm "
                     f"(first call {r['first_call_s']:.3g} s)"
                     + (f"; {r['x_plain_per_direction']:.2f}x the plain run per direction" if "x_plain_per_direction" in r else ""))
    return "\n".join(L)


def driver(args, R, out_dir):
    t0 = time.perf_counter()
    run_section(args, R, out_dir)
    R["wall_s"] = time.perf_counter() - t0
    md = report(R)
    with open(os.path.join(out_dir, "schemes.md"), "w") as fh:
        fh.write(md + "\n")
    write_json(os.path.join(out_dir, "schemes.json"), R)
    print(md)
    log(f"wrote {out_dir}/schemes.md, schemes.json in {R['wall_s']:.0f} s")
    return 0

