"""What running a sweep on a Dask cluster costs on one machine: in-process (2 host devices) against
``--cluster local:2`` (2 worker processes of one core and one device each), warm caches.

The sweep: a k_ζ ∈ [2, 20] × θ(0) ∈ [0, 1.4] grid of the paper case (default 32 × 64 = 2,048
cells) over 10 s, the stiff scheme at its defaults, float64, chunks of ``--chunk`` lanes (default
256: 8 chunks, so two workers share them evenly; both modes run the same chunks).  Two settings:

* **end to end** (``blfdsc sweep ... --quiet`` in a fresh process each time, as a user runs it,
  the compilation cache and program store warm): the wall time of the command, and its own
  ``time:`` line (plan, chunks, write, heatmaps); the cluster's run also starts the
  ``LocalCluster``, its workers import JAX and load the program, and it closes the cluster;
* **steady** (this process: ``bj.run_study`` again and again, in-process, then on one
  ``LocalCluster`` kept running): what a chunk costs once everything is loaded, and where the
  cluster's extra time goes: the workers' busy seconds (computing, per task), their idle time,
  and the client's phases (planning and the identity probe, the chunk loop, the write).

Each measurement alternates the two modes ``--repeat`` times and keeps the best wall time; the
target of issue 25 is cluster speed ≥ 0.75× in-process.  Every row also has its CPU seconds (user +
system of every process involved: the command and its workers; in the steady setting this process
and the workers) and the load average, because this project's machine is shared: wall times move
with the other users' load, CPU seconds much less.  The first run of each mode only warms up (compiles,
or loads from the caches: its tasks' ``built`` seconds are the worker's program load).

    python benchmarks/cluster_bench.py [--k 32] [--theta 64] [--horizon 10] [--chunk 256] [--repeat 2]
                                       [--skip-end-to-end] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time

if __name__ == "__main__" and not __package__:  # run as a script: the package from the repository root
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sweep_args(a) -> list[str]:
    return ["--axis", f"k_zeta=2:20:{a.k}", "--axis", f"theta0=0:1.4:{a.theta}", "--horizon", str(a.horizon),
            "--scheme", "stiff", "--chunk", str(a.chunk)]


def _cpu(who=None) -> float:
    """User + system CPU seconds of this process (``RUSAGE_SELF``, the default) or of its reaped
    children (``RUSAGE_CHILDREN``): less sensitive than wall time to other load on the machine."""
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF if who is None else who)
    return r.ru_utime + r.ru_stime


def end_to_end(a, tmp: str) -> dict:
    """Fresh `blfdsc sweep` processes, in-process and --cluster local:2, alternating."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # each process picks its own devices
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    modes = {"in-process": [], "local:2": ["--cluster", "local:2"]}
    rows = {m: [] for m in modes}
    for i in range(a.repeat + 1):  # the first round warms the caches up
        for mode, extra in modes.items():
            out = os.path.join(tmp, f"e2e-{mode}-{i}")
            t, cpu = time.perf_counter(), _cpu(resource.RUSAGE_CHILDREN)
            proc = subprocess.run([sys.executable, "-m", "blfdsc_jax.cli", "sweep", *sweep_args(a), *extra, "--quiet",
                                   "--out", out], env=env, capture_output=True, text=True, cwd=tmp)
            wall, cpu = time.perf_counter() - t, _cpu(resource.RUSAGE_CHILDREN) - cpu  # the workers too: reaped
            if proc.returncode != 0:
                raise SystemExit(f"blfdsc sweep ({mode}) failed:\n{proc.stderr[-3000:]}")
            phases = {k: float(v) for k, v in re.findall(r"(\w+) ([\d.]+) s", proc.stdout.split("time:", 1)[1])}
            shutil.rmtree(out)
            print(f"end to end {mode:10s} round {i}: {wall:6.2f} s  cpu {cpu:6.2f} s  load {os.getloadavg()[0]:.1f}  "
                  f"{phases}", file=sys.stderr, flush=True)
            if i:
                rows[mode].append({"wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0],
                                   **{f"{k}_s": v for k, v in phases.items()}})
    return {m: min(r, key=lambda x: x["wall_s"]) for m, r in rows.items()}


def steady(a, tmp: str) -> dict:
    """run_study again and again in this process: in-process, then on a LocalCluster kept up."""
    import numpy as np

    import blfdsc_jax as bj
    from blfdsc_jax.study import cluster as C, spec as S
    from blfdsc_jax.study.engine import RunReport

    st = S.Study(name="bench")
    st.axes = [S.parse_axis("k_zeta", f"2:20:{a.k}"), S.parse_axis("theta0", f"0:1.4:{a.theta}")]
    st.horizon, st.chunk, st.scheme = a.horizon, a.chunk, "stiff"
    t = time.perf_counter()
    pool = C.open_pool("local:2")
    start_s = time.perf_counter() - t
    rows = {"in-process": [], "local:2": []}
    warm = {}
    try:
        for i in range(a.repeat + 1):
            for mode in rows:
                rep = RunReport()
                out = os.path.join(tmp, f"steady-{mode}-{i}")
                t, cpu, wcpu = time.perf_counter(), _cpu(resource.RUSAGE_SELF), pool.client.run(_cpu)
                ds = bj.run_study(st, out, progress=False, heatmaps=False, report=rep,
                                  cluster=pool if mode == "local:2" else None)
                wall, cpu = time.perf_counter() - t, _cpu(resource.RUSAGE_SELF) - cpu
                wcpu = sum(v - wcpu.get(k, 0.0) for k, v in pool.client.run(_cpu).items())
                shutil.rmtree(out)
                row = {"wall_s": wall, "cpu_s": cpu + wcpu, "client_cpu_s": cpu, "workers_cpu_s": wcpu,
                       "load": os.getloadavg()[0], **{f"{k}_s": v for k, v in rep.seconds.items()}}
                if rep.tasks:
                    busy = {}
                    for task in rep.tasks:
                        busy[task["worker"]] = busy.get(task["worker"], 0.0) + task["seconds"]
                    row.update(worker_busy_s=sorted(busy.values()), tasks=len(rep.tasks),
                               task_s=[round(task["seconds"], 3) for task in rep.tasks],
                               built_s=[round(task["seconds"], 3) for task in rep.tasks if task["built"]])
                    row["idle_s"] = [rep.seconds["chunks"] - b for b in row["worker_busy_s"]]
                ok = int((np.asarray(ds["status"].values) == 0).sum())
                print(f"steady {mode:10s} round {i}: {wall:6.2f} s  cpu {cpu:.2f} + workers {wcpu:.2f} s  "
                      f"load {row['load']:.1f}  {rep.seconds}  ok cells {ok}"
                      + (f"  busy {[round(b, 2) for b in row['worker_busy_s']]}  built {row['built_s']}"
                         if rep.tasks else ""), file=sys.stderr, flush=True)
                if i:
                    rows[mode].append(row)
                else:
                    warm[mode] = row
    finally:
        pool.close()
    best = {m: min(r, key=lambda x: x["wall_s"]) for m, r in rows.items()}
    return {"cluster_start_s": start_s, "warm_up": warm, **best}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--k", type=int, default=32, help="k_zeta values (default 32)")
    ap.add_argument("--theta", type=int, default=64, help="theta0 values (default 64)")
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds simulated (default 10)")
    ap.add_argument("--chunk", type=int, default=256, help="lanes per chunk (default 256)")
    ap.add_argument("--repeat", type=int, default=2, help="timed rounds after the warm-up, the best kept (default 2)")
    ap.add_argument("--skip-end-to-end", action="store_true", help="only the steady measurement")
    ap.add_argument("--json", help="also write the results to this JSON file (a new file)")
    a = ap.parse_args(argv)
    if min(a.k, a.theta, a.chunk, a.repeat) < 1 or not a.horizon > 0:
        ap.error("--k, --theta, --chunk, --repeat must be >= 1 and --horizon > 0")
    if a.json and os.path.exists(a.json):
        ap.error(f"--json: {a.json!r} exists; name a new file (this script never overwrites one)")
    os.environ.pop("XLA_FLAGS", None)  # this process: 2 host devices; the workers: their own one each
    from blfdsc_jax.sim.devices import use_cpu_devices

    use_cpu_devices(2)
    res = {"cells": a.k * a.theta, "horizon": a.horizon, "chunk": a.chunk, "scheme": "stiff"}
    with tempfile.TemporaryDirectory(prefix="blfdsc-cluster-bench-") as tmp:
        if not a.skip_end_to_end:
            res["end_to_end"] = end_to_end(a, tmp)
        res["steady"] = steady(a, tmp)
    for what in ("end_to_end", "steady"):
        if what in res:
            r = res[what]
            speed = r["in-process"]["wall_s"] / r["local:2"]["wall_s"]
            res[what]["cluster_speed"] = speed
            print(f"{what:10s} in-process {r['in-process']['wall_s']:7.2f} s   local:2 {r['local:2']['wall_s']:7.2f} s   "
                  f"cluster speed {speed:.2f}x in-process (target >= 0.75x)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
