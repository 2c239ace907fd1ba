"""Benchmark suite of blfdsc_jax: the project's batched RK4 rollout against its ceiling and peers.

One command (either form)::

    python benchmarks/run.py [--quick] [--out DIR] [--cores 0,1] [--no-peers]
    python -m benchmarks     [--quick] [--out DIR] [--cores 0,1] [--no-peers]

(``--no-peers`` skips the NumPy, scipy, numbalsoda and diffrax peers.)

``--quick`` is a smoke-sized run (tiny horizons, two batch sizes; about 1.5 min; numbers are not
meaningful), the default is the full suite (about 12-15 min on 2 cores).  Results go to stdout
(markdown) and to DIR (default ``benchmarks/results``): ``benchmarks.md``, ``benchmarks.json``,
``throughput.png``.  See ``benchmarks/README.md`` for what every number means.

The process pins itself to two cores (``os.sched_setaffinity``) and sets the thread environment
(OMP/OpenBLAS/MKL threads, XLA_FLAGS) before NumPy or JAX is imported, re-executing itself once so
that every library sees them.  Each rollout configuration runs in its own subprocess (same
pinning), so its compile time, peak memory and run time are measured in a clean process.

This module is the driver (the order of the sections) and the command line; a worker subprocess
runs the same command line with ``--worker KIND``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from . import accuracy, project
from .ceiling import worker_ceiling
from .harness import (BENCH_DIR, emit, ensure_pinned, git_info, log, machine_info, parse_cores, run_worker,
                      section, thread_env, versions, write_json)
from .peer_diffrax import bench_diffrax
from .peer_numbalsoda import bench_numbalsoda
from .peer_numpy import bench_numpy
from .peer_scipy import bench_scipy
from .plan import make_plan
from .plot import plot
from .report import build_report, pct
from .summary import summarize

WORKERS = {"rollout": project.worker_rollout, "rollout_api": project.worker_rollout_api, "ceiling": worker_ceiling,
           "paper": project.worker_paper, "sensitivity": project.worker_sensitivity,
           "plain_sweep": project.worker_plain_sweep}


def _guarded(fn):
    """fn(), or {"error", "traceback"} if it raises (a peer or the breakdown must not sink the suite)."""
    try:
        return fn()
    except Exception as e:  # noqa: BLE001
        import traceback

        return {"error": repr(e), "traceback": traceback.format_exc()[-3000:]}


def schemes_driver(args):
    """``--section schemes``: the stiff scheme, turnaround and sensitivities (benchmarks/schemes.py)."""
    from . import schemes

    out_dir = os.path.abspath(args.out or os.path.join(BENCH_DIR, "results"))
    os.makedirs(out_dir, exist_ok=True)
    R = {"machine": machine_info(), "versions": versions(), "git": git_info(), "section_wall_s": {},
         "command": " ".join([os.path.basename(sys.executable)] + sys.argv)}
    return schemes.driver(args, R, out_dir)


def driver(args):
    t_suite = time.perf_counter()
    plan = make_plan(args.quick)
    out_dir = os.path.abspath(args.out or os.path.join(BENCH_DIR, "results"))
    os.makedirs(out_dir, exist_ok=True)
    R = {"plan": {k: v for k, v in plan.items()}, "machine": machine_info(), "versions": versions(),
         "env": {k: os.environ.get(k) for k in thread_env(1)}, "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
         "section_wall_s": {}, "peers": {}, "accuracy": {}, "skipped": [], "git": git_info(),
         "pkg_fingerprint_start": project.pkg_fingerprint()}
    m = R["machine"]
    log(f"machine: {m['cpu']} | cores {m['affinity']} of {m['cpu_count']} | {m['mem_gib']} GiB | {m['platform']}")
    log("versions: " + ", ".join(f"{k} {v}" for k, v in R["versions"].items()))
    log(f"XLA_FLAGS={os.environ.get('XLA_FLAGS')!r} OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")

    # 1. the project's rollout, one subprocess per configuration
    with section(R, "rollout"):
        R["rollout"] = []
        for d, B, s in plan["rollouts"]:
            r = run_worker("rollout", dtype=d, B=B, steps=s, reps=3, min_time=2.0, chunks=plan["chunks"],
                           final=(B == plan["acc_lanes"]),
                           hlo=(B == plan["hlo_B"] and d == "float64"))
            R["rollout"].append(r)
            if "error" in r:
                log(f"  rollout {d} B={B}: {r['error']}\n{r.get('stderr_tail', '')}")
            else:
                log(f"  rollout {d} B={B} steps={r['steps']}: {r['lane_steps_per_s']:.3g} lane-steps/s (best chunk; "
                    f"whole run {r['lane_steps_per_s_whole_run']:.3g}), contention {pct(r['foreign_cpu_frac_run'])}, "
                    f"run {r['run_best_s']:.3g} s, compile {r['compile_s']['total']:.1f} s, "
                    f"run-peak RSS {(r['peak_rss_run_kib'] or 0) / 1024:.0f} MiB")
        d, B, s = plan["steps_check"]
        R["steps_check"] = run_worker("rollout", dtype=d, B=B, steps=s, reps=3, min_time=2.0, chunks=plan["chunks"])
        log(f"  steps check {d} B={B} steps={s}: {R['steps_check'].get('lane_steps_per_s', R['steps_check'].get('error'))}")
        if plan["cert_check"]:
            d, B, s = plan["cert_check"]
            R["cert_check"] = run_worker("rollout", dtype=d, B=B, steps=s, reps=3, min_time=10.0, check_every=s)
            log(f"  certificate once per run {d} B={B}: {R['cert_check'].get('lane_steps_per_s', R['cert_check'].get('error'))}")
        else:
            R["skipped"].append("certificate share: measured in the breakdown section (same conditions as its base)")
        if plan["api_check"]:
            d, B, s = plan["api_check"]
            R["api"] = run_worker("rollout_api", dtype=d, B=B, steps=s)
        else:
            R["skipped"].append("high-level R.rollout end-to-end run: skipped in quick mode")

    # 1b. both cores (two host devices) and fewer steps (dt = auto), through R.rollout
    with section(R, "modes"):
        R["modes"] = []
        for dt_mode, ndev, B, horizon in plan.get("modes", []):
            r = run_worker("paper", host_devices=ndev, devices=ndev, dt=dt_mode, B=B, horizon=horizon, timeout=1500)
            R["modes"].append(r)
            log(f"  {dt_mode} dt, {ndev} device(s), B={B}, {horizon:g} s: "
                + (r["error"] if "error" in r else f"{r['n_steps']} steps, {r['run_s']:.3g} s, "
                   f"{r['s_per_10s_rollout'] * 1e3:.3g} ms per 10-s rollout, resolved {r['resolved']}"))

    # 2. the bare ceiling (subprocesses too)
    with section(R, "ceiling"):
        R["ceiling"] = []
        for d, B, n in plan["ceiling"]:
            c = run_worker("ceiling", dtype=d, B=B, evals=n, reps=3, hlo=(d == "float64"))
            R["ceiling"].append(c)
            log(f"  ceiling {d} B={B}: {c.get('rhs_lane_evals_per_s', c.get('error'))} RHS lane-evals/s")
        if plan["ceiling_1core"]:
            d, B, n = plan["ceiling_1core"]
            c = run_worker("ceiling", dtype=d, B=B, evals=n, reps=3, pin_cores=str(m["affinity"][0]))
            R["ceiling"].append(c)
            log(f"  ceiling {d} B={B} on 1 core: {c.get('rhs_lane_evals_per_s', c.get('error'))}")

    model = project.Model()
    R["state_form"] = model.state_form
    R["pkg_fingerprint_driver_import"] = project.pkg_fingerprint()
    # 3. accuracy: reference, the project's error in both dtypes
    with section(R, "accuracy reference"):
        zref, zshort = accuracy.measure(model, R, plan)

    # 4. peers
    targets = R["accuracy"]["targets"]
    if args.no_peers:
        R["skipped"].append("peers: skipped (--no-peers)")
    else:
        for name, fn in (("numpy", lambda: bench_numpy(model, plan, zshort)),
                         ("scipy", lambda: bench_scipy(model, plan, zref, targets)),
                         ("numbalsoda", lambda: bench_numbalsoda(model, plan, zref, targets)),
                         ("diffrax", lambda: bench_diffrax(model, plan, zref, targets))):
            with section(R, f"peer {name}"):
                R["peers"][name] = _guarded(fn)
                if "error" in R["peers"][name]:  # in the report too: a failed peer must not just vanish
                    R["skipped"].append(f"{name}: failed: {R['peers'][name]['error']}")
                    log(f"  peer {name} failed: {R['peers'][name]['error']}")
                if "skipped" in R["peers"][name]:
                    R["skipped"].append(f"{name}: {R['peers'][name]['skipped']}")
                    log(f"  {name}: {R['peers'][name]['skipped']}")

    # 5. breakdown
    with section(R, "breakdown"):
        R["breakdown"] = _guarded(lambda: project.bench_breakdown(model, plan))
        if "error" in R["breakdown"]:
            log(f"  breakdown failed: {R['breakdown']['error']}")

    R["wall_s"] = time.perf_counter() - t_suite
    R["pkg_fingerprint_end"] = project.pkg_fingerprint()
    seen = {R["pkg_fingerprint_driver_import"]}  # the code each measuring process imported
    for x in R["rollout"] + R["ceiling"] + R.get("modes", []) + [R.get("steps_check") or {}, R.get("cert_check") or {},
                                                               R.get("api") or {}]:
        if x.get("pkg_fingerprint"):
            seen.add(x["pkg_fingerprint"])
    R["pkg_changed_during_run"] = len(seen) > 1
    if R["pkg_changed_during_run"]:
        R["skipped"].append("WARNING: blfdsc_jax sources changed while the suite ran (fingerprints "
                            + ", ".join(sorted(seen)) + "): rows may measure different code; rerun.")
        log(R["skipped"][-1])
    summarize(R)
    md = build_report(R)
    R["wall_s"] = time.perf_counter() - t_suite
    with open(os.path.join(out_dir, "benchmarks.md"), "w") as fh:
        fh.write(md + "\n")
    write_json(os.path.join(out_dir, "benchmarks.json"), R)
    plotted = plot(R, os.path.join(out_dir, "throughput.png"))
    print(md)
    log(f"wrote {out_dir}/benchmarks.md, benchmarks.json" + (", throughput.png" if plotted else "")
        + f" in {R['wall_s']:.0f} s")
    return 0


def main(argv=None, prog=None):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke-sized run (~1.5 min): tiny horizons, few batches")
    ap.add_argument("--out", default=None, help="output folder (default benchmarks/results)")
    ap.add_argument("--cores", default=None, help="comma-separated CPU ids to pin to (default: the first two allowed)")
    ap.add_argument("--no-peers", action="store_true", help="skip the NumPy / scipy / numbalsoda / diffrax peers")
    ap.add_argument("--section", choices=("all", "schemes"), default="all",
                    help="all: the RK4 suite (benchmarks.md); schemes: the stiff scheme, turnaround and "
                         "sensitivities (schemes.md)")
    ap.add_argument("--resume", action="store_true",
                    help="--section schemes: reuse the sections a previous run of the same plan finished "
                         "(each section's revision is reported)")
    ap.add_argument("--redo", action="append", default=None, metavar="SECTION",
                    help="with --resume: measure this section again (stiff, rk4_auto, scipy, diffrax, turnaround, "
                         "sensitivity; repeatable)")
    # worker options (internal)
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--dtype", default="float64", help=argparse.SUPPRESS)
    ap.add_argument("--B", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--steps", type=int, default=200, help=argparse.SUPPRESS)
    ap.add_argument("--reps", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--min-time", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--chunks", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--check-every", type=int, default=200, help=argparse.SUPPRESS)
    ap.add_argument("--evals", type=int, default=100, help=argparse.SUPPRESS)
    ap.add_argument("--final", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--hlo", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--pin-cores", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--devices", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--dt", default="fixed", help=argparse.SUPPRESS)
    ap.add_argument("--horizon", type=float, default=1.0, help=argparse.SUPPRESS)
    ap.add_argument("--scheme", default="rk4", help=argparse.SUPPRESS)
    ap.add_argument("--rtol", type=float, default=1e-5, help=argparse.SUPPRESS)
    ap.add_argument("--atol", type=float, default=1e-7, help=argparse.SUPPRESS)
    ap.add_argument("--sample-dt", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    ensure_pinned(parse_cores(args.cores))
    if args.worker:
        res = WORKERS[args.worker](args)
        res["pkg_fingerprint"] = project.pkg_fingerprint()  # the code this worker imported
        emit(res)
        return 0
    return schemes_driver(args) if args.section == "schemes" else driver(args)
