#!/usr/bin/env python
"""Benchmark suite of blfdsc_jax: the project's batched RK4 rollout against its ceiling and peers.

One command::

    python benchmarks/run.py [--quick] [--out DIR] [--cores 0,1] [--no-peers]

``--quick`` is a smoke-sized run (tiny horizons, two batch sizes; about 1.5 min; numbers are not
meaningful), the default is the full suite (about 12-15 min on 2 cores).  Results go to stdout
(markdown) and to DIR (default ``benchmarks/results``): ``benchmarks.md``, ``benchmarks.json``,
``throughput.png``.  See ``benchmarks/README.md`` for what every number means.

The process pins itself to two cores (``os.sched_setaffinity``) and sets the thread environment
(OMP/OpenBLAS/MKL threads, XLA_FLAGS) before NumPy or JAX is imported, re-executing itself once so
that every library sees them.  Each rollout configuration runs in its own subprocess (same
pinning), so its compile time, peak memory and run time are measured in a clean process.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time

BENCH_DIR = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(BENCH_DIR)
PIN_MARK = "BLFDSC_BENCH_PINNED"
RESULT_MARK = "@@BENCH_RESULT "

DT = 2.5e-5  # the project's default step: stable on the paper case over 10 s
T_FULL = 10.0  # the paper case's horizon
N_FULL = 400_000  # RK4 steps of one full rollout at DT
KZ_RANGE = (4.0, 12.0)  # lanes: k_zeta = linspace(4, 12, B); k_zeta <= ~3 escapes (11) before 10 s


# --------------------------------------------------------------------------------------------
# pinning (runs before numpy / jax are imported)
# --------------------------------------------------------------------------------------------

def _parse_cores(text):
    if text is None:
        avail = sorted(os.sched_getaffinity(0))
        return avail[:2]
    return [int(c) for c in text.split(",") if c.strip()]


def thread_env(n):
    n = str(n)
    flags = os.environ.get("XLA_FLAGS", "")
    add = ["--xla_force_host_platform_device_count=1", "--xla_cpu_multi_thread_eigen=true"]
    for a in add:
        if a.split("=")[0] not in flags:
            flags = (flags + " " + a).strip()
    return {"OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n, "MKL_NUM_THREADS": n, "NPROC": n,
            "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu", "JAX_ENABLE_COMPILATION_CACHE": "false",
            "PYTHONHASHSEED": "0"}


def ensure_pinned(cores):
    """Pin to ``cores`` and set the thread environment, then re-exec once so imports see it."""
    if os.environ.get(PIN_MARK) == "1":
        return
    os.sched_setaffinity(0, set(cores))
    os.environ.update(thread_env(len(cores)))
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    os.environ[PIN_MARK] = "1"
    os.execv(sys.executable, [sys.executable, os.path.abspath(__file__)] + sys.argv[1:])


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# small helpers shared by workers and the driver
# --------------------------------------------------------------------------------------------

def proc_status(key):
    """VmHWM / VmRSS of this process in KiB (None where /proc is unavailable)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def reset_peak_rss():
    """Reset VmHWM (Linux ≥ 4.0: write 5 to clear_refs); False if not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def maxrss_kib():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux


class CpuMeter:
    """Wall time and the share of our cores' CPU time used by *other* processes (contention).

    foreign = (busy ticks of our cores in /proc/stat − CPU time of this process [+ its waited-for
    children]) ÷ (wall × number of our cores).  0 on a quiet machine; 0.5 means another process
    kept one of two cores busy (for single-threaded work that need not slow us down: the second
    core is free).  None where /proc/stat is unavailable or the region is shorter than 0.3 s.
    """

    def __init__(self, children=False):
        self.cores = sorted(os.sched_getaffinity(0))
        self.children = children
        self.hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100

    def _busy(self):
        try:
            with open("/proc/stat") as fh:
                tot = 0
                for line in fh:
                    if line.startswith("cpu") and line[3].isdigit():
                        f = line.split()
                        if int(f[0][3:]) in self.cores:
                            v = [int(x) for x in f[1:9]]
                            tot += v[0] + v[1] + v[2] + v[5] + v[6] + v[7]  # user nice system irq softirq steal
                return tot / self.hz
        except (OSError, ValueError, IndexError):
            return None

    def _own(self):
        t = os.times()
        return t.user + t.system + ((t.children_user + t.children_system) if self.children else 0.0)

    def start(self):
        self.t0, self.b0, self.o0 = time.perf_counter(), self._busy(), self._own()
        return self

    def stop(self):
        wall = time.perf_counter() - self.t0
        b1, o1 = self._busy(), self._own()
        foreign = None  # /proc/stat ticks are 1/CLK_TCK s: below ~0.3 s the estimate is noise
        if self.b0 is not None and b1 is not None and wall >= 0.3:
            foreign = min(1.0, max(0.0, ((b1 - self.b0) - (o1 - self.o0)) / (wall * len(self.cores))))
        return {"wall_s": wall, "foreign_cpu_frac": foreign, "own_cpu_s": o1 - self.o0}


def hlo_stats(text):
    """Counts in an optimised (compiled) HLO module text: fusion kernels per computation, math ops."""
    import re

    names = ("fusion", "sine", "cosine", "tanh", "exponential", "atan2", "sqrt", "divide", "custom-call")
    pat = re.compile(r" (" + "|".join(re.escape(n) for n in names) + r")\(")
    per_comp, comp = {}, None
    ops = {k: 0 for k in names if k != "fusion"}
    for line in text.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            m = re.match(r"(?:ENTRY\s+)?%?([\w.\-]+)", line)
            comp = m.group(1) if m else line[:40]
            continue
        if " = " not in line:
            continue
        m = pat.search(line.split(" = ", 1)[1].split(", metadata=")[0])
        if not m:
            continue
        if m.group(1) == "fusion":
            per_comp[comp] = per_comp.get(comp, 0) + 1
        else:
            ops[m.group(1)] += 1
    top = sorted(per_comp.items(), key=lambda kv: -kv[1])[:4]
    return {"fusions_total": sum(per_comp.values()), "fusions_by_computation": dict(top), "ops": ops,
            "lines": text.count("\n")}


def finite_json(o):
    """Replace non-finite floats by None (strict JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): finite_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_json(v) for v in o]
    return o


def lane_values(B, **extra):
    import numpy as np

    from blfdsc_jax.model import params as P

    vals = {"k_zeta": np.linspace(KZ_RANGE[0], KZ_RANGE[1], B)}
    vals.update(extra)
    return P.broadcast(P.resolve(vals, preset="paper"))


def pkg_fingerprint():
    """Hash of the blfdsc_jax sources that this process imports (short hex, blfdsc_jax.provenance)."""
    from blfdsc_jax.provenance import source_hash

    return source_hash(12)


def git_info():
    def git(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=REPO, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    return {"head": git("log", "-1", "--format=%h %s")[:100],
            "dirty_package": bool(git("status", "--porcelain", "--", "blfdsc_jax"))}


def integrated_form(CL):
    """The State form the project's runner integrates: Vec3 triples of scalars where the package has
    them (``closed_loop.as_vec3``), else (3,) arrays.  Ceiling, bare RK4 and peers use the same."""
    to = getattr(CL, "as_vec3", None)
    if to is None:
        return (lambda x: x), (lambda x: x), "(3,) arrays"
    return to, CL.as_arrays, "Vec3 (21 scalar leaves)"


def emit(obj):
    obj["pkg_fingerprint"] = pkg_fingerprint()
    print(RESULT_MARK + json.dumps(obj), flush=True)


# --------------------------------------------------------------------------------------------
# workers (each runs in a fresh, pinned subprocess)
# --------------------------------------------------------------------------------------------

def worker_rollout(a):
    """The project's rollout: compile (timed apart), then the compiled advance over all blocks."""
    t_start = time.perf_counter()
    import jax
    import jax.numpy as jnp
    import numpy as np

    import blfdsc_jax  # noqa: F401  (float64)
    from blfdsc_jax.model import params as P
    from blfdsc_jax.sim import rollout as R

    t_import = time.perf_counter() - t_start
    cfg = R.make_config(horizon=a.steps * DT, dt=DT, reference="involute", dtype=a.dtype,
                        check_every=a.check_every)
    p = P.to_params(lane_values(a.B), dtype=jnp.dtype(a.dtype))
    init, advance, finalize = R.compiled(cfg)
    b0, b1 = jnp.int32(0), jnp.int32(cfg.n_blocks)

    t0 = time.perf_counter()
    init_lo = init.lower(p)
    t1 = time.perf_counter()
    init_c = init_lo.compile()
    t2 = time.perf_counter()
    carry = jax.block_until_ready(init_c(p))
    t3 = time.perf_counter()
    adv_lo = advance.lower(carry, p, b0, b1)
    t4 = time.perf_counter()
    adv_c = adv_lo.compile()
    t5 = time.perf_counter()
    fin_c = finalize.lower(carry, p).compile()
    t6 = time.perf_counter()
    compile_s = {"init_trace": t1 - t0, "init_compile": t2 - t1, "advance_trace": t4 - t3,
                 "advance_compile": t5 - t4, "finalize": t6 - t5}
    compile_s["advance_total"] = compile_s["advance_trace"] + compile_s["advance_compile"]
    compile_s["total"] = sum(v for k, v in compile_s.items() if k != "advance_total")
    xla_mem = None
    try:
        ma = adv_c.memory_analysis()
        xla_mem = {k: int(getattr(ma, k)) for k in ("argument_size_in_bytes", "output_size_in_bytes",
                                                   "temp_size_in_bytes", "generated_code_size_in_bytes")
                   if hasattr(ma, k)}
    except Exception as e:  # noqa: BLE001
        xla_mem = {"error": repr(e)}
    hlo = hlo_stats(adv_c.as_text()) if a.hlo else None
    carry_bytes = int(sum(x.nbytes for x in jax.tree_util.tree_leaves(carry)))
    rss_before = proc_status("VmRSS")

    # The run is timed in chunks of whole blocks with the same compiled advance (its block bounds
    # are traced): the best chunk is the least disturbed by other processes, the sum is the run.
    nb = cfg.n_blocks
    nch = max(1, min(a.chunks, nb))
    edges = [round(i * nb / nch) for i in range(nch + 1)]
    runs, chunks, peaks, reset_ok = [], [], [], True
    for rep in range(max(1, a.reps)):
        carry = jax.block_until_ready(init_c(p))  # advance donates its carry: a fresh one per run
        reset_ok = reset_peak_rss() and reset_ok
        total, mrun = 0.0, CpuMeter().start()
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = CpuMeter().start()
            carry = adv_c(carry, p, jnp.int32(lo), jnp.int32(hi))
            jax.block_until_ready(carry)
            r = m.stop()
            total += r["wall_s"]
            chunks.append({"blocks": hi - lo, "steps": (hi - lo) * cfg.block, "wall_s": r["wall_s"],
                           "foreign_cpu_frac": r["foreign_cpu_frac"],
                           "lane_steps_per_s": a.B * (hi - lo) * cfg.block / r["wall_s"]})
        runs.append({"wall_s": total, "foreign_cpu_frac": mrun.stop()["foreign_cpu_frac"]})
        peaks.append(proc_status("VmHWM"))
        if sum(x["wall_s"] for x in runs) >= a.min_time:
            break
    out, _ = fin_c(carry, p)
    status = np.asarray(out["status"])
    fz = np.asarray(out["final_zeta"], dtype=np.float64)
    best_run = min(runs, key=lambda x: x["wall_s"])
    best_chunk = max(chunks, key=lambda c: c["lane_steps_per_s"])
    res = {
        "kind": "rollout", "B": a.B, "dtype": a.dtype, "steps_requested": a.steps, "steps": cfg.n_steps,
        "dt": cfg.step, "horizon": cfg.n_steps * cfg.step, "check_every": cfg.check_every,
        "n_blocks": cfg.n_blocks, "import_s": t_import, "compile_s": compile_s,
        "run_s": [x["wall_s"] for x in runs], "run_best_s": best_run["wall_s"], "runs": runs, "chunks": chunks,
        "lane_steps": a.B * cfg.n_steps,
        "lane_steps_per_s": best_chunk["lane_steps_per_s"],
        "lane_steps_per_s_whole_run": a.B * cfg.n_steps / best_run["wall_s"],
        "foreign_cpu_frac_best_chunk": best_chunk["foreign_cpu_frac"],
        "foreign_cpu_frac_run": best_run["foreign_cpu_frac"],
        "rss_before_run_kib": rss_before, "peak_rss_run_kib": max(p_ for p_ in peaks if p_) if any(peaks) else None,
        "peak_rss_run_is_reset_hwm": reset_ok, "ru_maxrss_process_kib": maxrss_kib(), "carry_bytes": carry_bytes,
        "xla_memory": xla_mem, "hlo": hlo,
        "status_counts": {str(k): int(v) for k, v in zip(*np.unique(status, return_counts=True))},
        "all_finite": bool(np.all(np.isfinite(fz))),
        "numerically_resolved": int(np.sum(np.asarray(out["numerically_resolved"]))),
    }
    if a.final:
        res["final_zeta"] = fz.tolist()
    emit(res)


def worker_rollout_api(a):
    """The high-level API end to end in a fresh process: R.rollout (compile, segmenting, NumPy out)."""
    import numpy as np

    import blfdsc_jax as bj

    t0 = time.perf_counter()
    r = bj.rollout({"k_zeta": np.linspace(KZ_RANGE[0], KZ_RANGE[1], a.B)}, preset="paper", horizon=a.steps * DT,
                   dt=DT, dtype=a.dtype)
    wall = time.perf_counter() - t0
    t0 = time.perf_counter()
    r2 = bj.rollout({"k_zeta": np.linspace(KZ_RANGE[0], KZ_RANGE[1], a.B)}, preset="paper", horizon=a.steps * DT,
                    dt=DT, dtype=a.dtype)
    wall2 = time.perf_counter() - t0
    n = r.config.n_steps
    emit({"kind": "rollout_api", "B": a.B, "dtype": a.dtype, "steps": n, "first_call_s": wall,
          "first_call_wall_s_reported": r.wall_s, "second_call_s": wall2,
          "second_call_lane_steps_per_s": a.B * n / wall2, "ru_maxrss_process_kib": maxrss_kib(),
          "all_finite": bool(np.all(np.isfinite(r2["final_zeta"])))})


def worker_paper(a):
    """R.rollout end to end with a step mode and device count (the 'both cores, fewer steps' rows).

    Lanes: the 8 accuracy lanes (k_ζ = linspace(4, 12, 8)) tiled to B.  The first call compiles,
    the second is timed.
    """
    from blfdsc_jax.sim.devices import use_cpu_devices

    use_cpu_devices(a.devices)
    import numpy as np

    import blfdsc_jax as bj

    ks = np.tile(np.linspace(KZ_RANGE[0], KZ_RANGE[1], 8), max(1, a.B // 8))
    kw = {"dt": "auto"} if a.dt == "auto" else {"dt": DT}
    t0 = time.perf_counter()
    bj.rollout({"k_zeta": ks}, preset="paper", horizon=a.horizon, devices=a.devices, **kw)
    first = time.perf_counter() - t0
    m = CpuMeter().start()
    t0 = time.perf_counter()
    r = bj.rollout({"k_zeta": ks}, preset="paper", horizon=a.horizon, devices=a.devices, **kw)
    wall = time.perf_counter() - t0
    meter = m.stop()
    n = int(np.max(r["n_steps"]))
    emit({"kind": "paper", "B": len(ks), "devices": a.devices, "dt": a.dt, "horizon": a.horizon,
          "first_call_s": first, "run_s": wall, "n_steps": n, "min_dt": float(np.min(r["min_dt"])),
          "lane_steps_per_s": len(ks) * n / wall, "s_per_lane": wall / len(ks),
          "s_per_10s_rollout": wall / len(ks) * (T_FULL / a.horizon),
          "resolved": bool(np.all(r["numerically_resolved"])), "status": np.bincount(r["status"], minlength=6).tolist(),
          "final_zeta": r["final_zeta"][:8].tolist(), "foreign_cpu_frac": meter["foreign_cpu_frac"],
          "pkg_fingerprint": pkg_fingerprint()})


def worker_ceiling(a):
    """RHS ceiling: a fori_loop of vmapped vector-field evaluations, x <- x + eps f(t_k, x)."""
    if a.pin_cores:
        os.sched_setaffinity(0, set(_parse_cores(a.pin_cores)))
    import jax
    import jax.numpy as jnp

    import blfdsc_jax as bj
    from blfdsc_jax.model import closed_loop as CL
    from blfdsc_jax.model import params as P

    ref = bj.get_reference("involute")
    dtype = jnp.dtype(a.dtype)
    p = P.to_params(lane_values(a.B), dtype=dtype)

    to_form, _, form = integrated_form(CL)

    def lane(p1, n):
        x0 = to_form(CL.initial_state(p1, ref))
        eps = jnp.asarray(1e-30, dtype)  # far below round-off: x is unchanged, but XLA cannot know
        dt = jnp.asarray(DT, dtype)

        def body(k, x):
            d = CL.vector_field(k.astype(dtype) * dt, x, p1, ref)
            return jax.tree_util.tree_map(lambda xi, di: xi + eps * di, x, d)

        return jax.lax.fori_loop(0, n, body, x0)

    g = jax.jit(jax.vmap(lane, in_axes=(0, None)))
    n = jnp.int32(a.evals)
    t0 = time.perf_counter()
    c = g.lower(p, n).compile()
    tc = time.perf_counter() - t0
    jax.block_until_ready(c(p, jnp.int32(2)))
    times, foreign = [], []
    for _ in range(max(1, a.reps)):
        m = CpuMeter().start()
        x = jax.block_until_ready(c(p, n))
        r = m.stop()
        times.append(r["wall_s"])
        foreign.append(r["foreign_cpu_frac"])
    ok = bool(all(bool(jnp.all(jnp.isfinite(v))) for v in jax.tree_util.tree_leaves(x)))
    i = times.index(min(times))
    emit({"kind": "ceiling", "B": a.B, "dtype": a.dtype, "evals": a.evals, "compile_s": tc, "run_s": times,
          "state_form": form,
          "foreign_cpu_frac": foreign, "foreign_cpu_frac_best": foreign[i],
          "rhs_lane_evals_per_s": a.B * a.evals / min(times), "cores": sorted(os.sched_getaffinity(0)),
          "finite": ok, "hlo": hlo_stats(c.as_text()) if a.hlo else None})


WORKERS = {"rollout": worker_rollout, "rollout_api": worker_rollout_api, "ceiling": worker_ceiling,
           "paper": worker_paper}


def run_worker(kind, timeout=900, host_devices=1, **kw):
    """Run one worker subprocess; returns its result dict (or {"error": ...}).

    ``host_devices``: XLA CPU devices of the worker (the suite pins 1 by default).
    """
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", kind]
    env = dict(os.environ)
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "").replace("--xla_force_host_platform_device_count=1",
                                                        f"--xla_force_host_platform_device_count={host_devices}")
    if host_devices > 1:  # one core per device: OpenBLAS threads inside a device's LAPACK call oversubscribe
        env["OPENBLAS_NUM_THREADS"] = "1"
    for k, v in kw.items():
        if isinstance(v, bool):
            if v:
                cmd.append("--" + k.replace("_", "-"))
        elif v is not None:
            cmd += ["--" + k.replace("_", "-"), str(v)]
    t0 = time.perf_counter()
    try:
        cp = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env)
    except subprocess.TimeoutExpired:
        return {"error": f"timeout after {timeout}s", "cmd": " ".join(cmd)}
    wall = time.perf_counter() - t0
    for line in cp.stdout.splitlines():
        if line.startswith(RESULT_MARK):
            res = json.loads(line[len(RESULT_MARK):])
            res["process_wall_s"] = wall
            return res
    return {"error": f"worker failed (rc={cp.returncode})", "stderr_tail": cp.stderr[-3000:], "cmd": " ".join(cmd)}


# --------------------------------------------------------------------------------------------
# in-process measurements (driver): reference, peers, breakdown
# --------------------------------------------------------------------------------------------

class Ctx:
    """Shared JAX objects of the driver (imported lazily after pinning)."""

    def __init__(self):
        import jax
        import jax.numpy as jnp
        import numpy as np

        import blfdsc_jax as bj
        from blfdsc_jax.model import closed_loop as CL
        from blfdsc_jax.sim import rk4 as I
        from blfdsc_jax.sim import certificate as MC, metrics as M
        from blfdsc_jax.model import params as P

        self.jax, self.jnp, self.np, self.bj, self.CL, self.I, self.M, self.P = jax, jnp, np, bj, CL, I, M, P
        self.MC = MC
        self.ref = bj.get_reference("involute")
        self.to_form, self.to_arrays, self.state_form = integrated_form(CL)
        self._bare = {}
        self._bare_c = {}

    def params(self, B, dtype="float64"):
        return self.P.to_params(lane_values(B), dtype=self.jnp.dtype(dtype))

    def bare_rk4(self, dtype="float64"):
        """Plain RK4 of the same vector field (integrate.rk4_step in a fori_loop), no metrics/certificate.

        ``f(p, n, dt)`` with traced n and dt, so one compile per batch shape serves every run.
        """
        if dtype not in self._bare:
            jax, jnp, CL, I, ref = self.jax, self.jnp, self.CL, self.I, self.ref
            dt_ = jnp.dtype(dtype)

            def lane(p, n, dt):
                f = lambda t, x: CL.vector_field(t, x, p, ref)  # noqa: E731
                dt = dt.astype(dt_)

                def body(k, x):
                    return I.rk4_step(f, k.astype(dt_) * dt, x, dt)

                return jax.lax.fori_loop(0, n, body, self.to_form(CL.initial_state(p, ref)))

            self._bare[dtype] = jax.jit(jax.vmap(lane, in_axes=(0, None, None)))
        return self._bare[dtype]

    def zeta(self, x):
        """ζ of a batched State in either form, as a (B, 3) NumPy array."""
        return self.np.asarray(self.jax.vmap(self.to_arrays)(x).zeta)

    def run_bare(self, B, n, dt, dtype="float64", p=None):
        jnp = self.jnp
        p = self.params(B, dtype) if p is None else p
        f = self.bare_rk4(dtype)
        args = (p, jnp.int32(n), jnp.asarray(dt, jnp.float64))
        key = (dtype, jax_shape(p))
        t0 = time.perf_counter()
        if key not in self._bare_c:
            self._bare_c[key] = f.lower(*args).compile()
        c = self._bare_c[key]
        tc = time.perf_counter() - t0
        t0 = time.perf_counter()
        x = self.jax.block_until_ready(c(*args))
        return x, time.perf_counter() - t0, tc, c


def jax_shape(p):
    import jax

    return tuple((tuple(x.shape), str(x.dtype)) for x in jax.tree_util.tree_leaves(p))


def reference_solution(ctx, n_acc, plan):
    """ζ(T) on the accuracy lanes by RK4 at dt/4 (float64), and its self-consistency vs dt/2."""
    np = ctx.np
    B = plan["acc_lanes"]
    T = n_acc * DT
    x4, t4, tc4, _ = ctx.run_bare(B, 4 * n_acc, T / (4 * n_acc))
    x2, t2, tc2, _ = ctx.run_bare(B, 2 * n_acc, T / (2 * n_acc))
    z4, z2 = ctx.zeta(x4), ctx.zeta(x2)
    floor = float(np.max(np.linalg.norm(z2 - z4, axis=1)))
    return {"method": "RK4 float64 at dt/4 (bare, same vector field)", "dt": T / (4 * n_acc), "T": T, "lanes": B,
            "k_zeta": np.linspace(*KZ_RANGE, B).tolist(), "zeta_T": z4.tolist(),
            "self_consistency_dt2_vs_dt4": floor, "run_s": [t4, t2], "compile_s": [tc4, tc2],
            "finite": bool(np.all(np.isfinite(z4)))}


def err_vs_ref(np, z, zref, lanes=None):
    z = np.asarray(z, dtype=np.float64)
    zref = np.asarray(zref, dtype=np.float64)
    if lanes is not None:
        zref = zref[lanes]
    return float(np.max(np.linalg.norm(z - zref, axis=-1)))


def bench_numpy(ctx, plan, zref_short):
    """Vectorised NumPy RK4 (benchmarks/np_model.py) of the same vector field."""
    sys.path.insert(0, BENCH_DIR)
    import np_model as NM

    np, jax, CL = ctx.np, ctx.jax, ctx.CL
    out = {"method": "NumPy-vectorised RK4 (benchmarks/np_model.py)", "runs": []}
    # agreement of the RHS with closed_loop.vector_field on random states (checks the transcription)
    rng = np.random.default_rng(0)
    B = 16
    vals = lane_values(B, theta0=rng.uniform(-1.2, 1.2, B), phi0=rng.uniform(-0.5, 0.5, B),
                       psi0=rng.uniform(-0.5, 0.5, B), K_eta=rng.uniform(10, 30, (B, 3)), x0=rng.normal(size=B))
    p = ctx.P.to_params(vals)
    x0 = jax.vmap(lambda p1: CL.initial_state(p1, ctx.ref))(p)
    X0 = np.concatenate([np.asarray(a).T for a in x0], axis=0)
    pn = NM.params_from(vals)
    Xr = X0 + 0.1 * rng.normal(size=X0.shape)
    xs = CL.State(*[ctx.jnp.asarray(Xr[3 * i:3 * i + 3].T) for i in range(7)])
    rel = 0.0
    for t in (0.0, 1.3, 4.9):
        fj = jax.vmap(lambda x1, p1: CL.vector_field(ctx.jnp.float64(t), x1, p1, ctx.ref))(xs, p)
        FJ = np.concatenate([np.asarray(a).T for a in fj], axis=0)
        rel = max(rel, float(np.max(np.abs(NM.vector_field(t, Xr, pn) - FJ) / (1 + np.abs(FJ)))))
    out["rhs_max_rel_diff_vs_jax"] = rel
    out["init_max_abs_diff_vs_jax"] = float(np.max(np.abs(NM.initial_state(pn) - X0)))
    # short-horizon trajectory agreement with the bare JAX RK4 on the accuracy lanes
    n_chk, Bacc = plan["np_check_steps"], plan["acc_lanes"]
    pa = NM.params_from(lane_values(Bacc))
    xn = NM.rk4(NM.initial_state(pa), pa, DT, n_chk)
    out["check_steps"] = n_chk
    out["max_abs_dzeta_vs_jax_rk4"] = err_vs_ref(np, xn[0:3].T, zref_short)
    for B in plan["np_batches"]:
        pn = NM.params_from(lane_values(B))
        x = NM.initial_state(pn)
        n = max(3, int(plan["np_lane_steps"] / B))
        NM.rk4(x, pn, DT, 1)  # warm-up
        times, foreign = [], []
        for rep in range(3):  # best of three chunks of n steps, continuing the trajectory
            m = CpuMeter().start()
            x = NM.rk4(x, pn, DT, n, t0=rep * n * DT)
            r = m.stop()
            times.append(r["wall_s"])
            foreign.append(r["foreign_cpu_frac"])
        i = times.index(min(times))
        out["runs"].append({"B": B, "steps": n, "run_s": times, "foreign_cpu_frac": foreign,
                            "foreign_cpu_frac_best": foreign[i], "lane_steps_per_s": B * n / times[i],
                            "finite": bool(np.all(np.isfinite(x)))})
    return out


def bench_scipy(ctx, plan, zref, targets):
    """scipy solve_ivp per lane (LSODA, Radau) with a jitted single-lane RHS and Jacobian."""
    from jax.flatten_util import ravel_pytree
    from scipy.integrate import solve_ivp

    np, jax, jnp, CL, ref = ctx.np, ctx.jax, ctx.jnp, ctx.CL, ctx.ref
    T = plan["n_acc"] * DT
    pb = ctx.params(plan["acc_lanes"])
    lanes = plan["scipy_lanes"]
    p0 = jax.tree_util.tree_map(lambda a: a[0], pb)
    _, unravel_p = ravel_pytree(p0)
    _, unravel_x = ravel_pytree(CL.initial_state(p0, ref))

    def fflat(t, y, pf):
        return ravel_pytree(CL.vector_field(t, unravel_x(y), unravel_p(pf), ref))[0]

    t0 = time.perf_counter()
    fj = jax.jit(fflat)
    jj = jax.jit(jax.jacfwd(fflat, argnums=1))
    lane_data = []
    for i in lanes:
        p1 = jax.tree_util.tree_map(lambda a: a[i], pb)
        pf = ravel_pytree(p1)[0]
        y0 = np.asarray(ravel_pytree(CL.initial_state(p1, ref))[0])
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
            err = err_vs_ref(np, [d["zeta_T"] for d in per_lane], zref, lanes)
            ok = all(d["status"] == 0 for d in per_lane)
            ladder.append({"rtol": tol, "atol": tol, "err": err if ok else float("nan"), "ok": ok,
                           "wall_s_per_lane": float(np.mean([d["wall_s"] for d in per_lane])), "lanes": per_lane})
            log(f"    scipy {method} tol={tol:g}: err {err:.3g} m, {ladder[-1]['wall_s_per_lane']:.3g} s/lane")
            if ok and err <= targets["float64"]:
                break
        out["methods"][method] = {"ladder": ladder, **pick(ladder, targets)}
    return out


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


def bench_diffrax(ctx, plan, zref, targets):
    try:
        import diffrax as dfx
    except ImportError:
        return {"skipped": "diffrax not installed (pip install .[bench])"}
    np, jax, jnp, CL, ref = ctx.np, ctx.jax, ctx.jnp, ctx.CL, ctx.ref
    out = {"version": getattr(dfx, "__version__", "?")}
    term = dfx.ODETerm(lambda t, x, p: CL.vector_field(t, x, p, ref))
    rk4, rk4_name = rk4_tableau_solver(dfx)
    out["rk4_solver"] = rk4_name
    out["state_form"] = ctx.state_form

    def final_zeta(sol):  # ys has a leading save axis of length 1 (SaveAt(t1=True))
        last = jax.tree_util.tree_map(lambda a: a[-1], sol.ys)
        return ctx.to_arrays(last).zeta

    def rk4_solve(p, n):  # n static: the horizon and max_steps depend on it
        sol = dfx.diffeqsolve(term, rk4, 0.0, n * DT, DT, ctx.to_form(CL.initial_state(p, ref)), p,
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
    (z, ns), el, tc = timed(jax.vmap(lambda p: rk4_solve(p, n)), ctx.params(B))
    steps = int(np.max(np.asarray(ns)))
    out["rk4"] = {"B": B, "steps": steps, "run_s": el, "compile_s": tc, "lane_steps_per_s": B * steps / el,
                  "finite": bool(np.all(np.isfinite(np.asarray(z))))}
    lanes = plan["scipy_lanes"]
    pa = jax.tree_util.tree_map(lambda a: a[np.asarray(lanes)], ctx.params(plan["acc_lanes"]))
    (z, ns), el, tc = timed(jax.vmap(lambda p: rk4_solve(p, plan["n_acc"])), pa)
    out["rk4"].update({"acc_lanes": lanes, "acc_err": err_vs_ref(np, z, zref, lanes), "acc_run_s": el,
                       "acc_steps": int(np.max(np.asarray(ns)))})
    log(f"    diffrax RK4: {out['rk4']['lane_steps_per_s']:.3g} lane-steps/s, err {out['rk4']['acc_err']:.3g}")

    # adaptive Tsit5 + PID: tolerance ladder on the accuracy lanes, then a throughput batch
    T = plan["n_acc"] * DT

    def tsit5_solve(p, rtol, atol):
        sol = dfx.diffeqsolve(term, dfx.Tsit5(), 0.0, T, DT, ctx.to_form(CL.initial_state(p, ref)), p,
                              saveat=dfx.SaveAt(t1=True),
                              stepsize_controller=dfx.PIDController(rtol=rtol, atol=atol),
                              max_steps=plan["tsit5_max_steps"])
        return (final_zeta(sol), sol.stats["num_steps"], sol.stats["num_rejected_steps"],
                sol.result == dfx.RESULTS.successful)

    g = jax.jit(jax.vmap(tsit5_solve, in_axes=(0, None, None)))
    pacc = ctx.params(plan["acc_lanes"])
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
        err = err_vs_ref(np, z, zref)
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
        pt = ctx.params(Bt)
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


def project_rate(ctx, B, n, dtype="float64", check_every=200, reps=2):
    """The project's compiled advance (same as the rollout workers) timed in the driver, best of reps."""
    from blfdsc_jax.sim import rollout as R

    jax, jnp = ctx.jax, ctx.jnp
    cfg = R.make_config(horizon=n * DT, dt=DT, reference="involute", dtype=dtype, check_every=check_every)
    init, advance, _ = R.compiled(cfg)
    p = ctx.params(B, dtype)
    b0, b1 = jnp.int32(0), jnp.int32(cfg.n_blocks)
    c = jax.block_until_ready(init(p))
    adv = advance.lower(c, p, b0, b1).compile()
    times, m = [], CpuMeter().start()
    for _ in range(reps):
        c = jax.block_until_ready(init(p))
        t0 = time.perf_counter()
        jax.block_until_ready(adv(c, p, b0, b1))
        times.append(time.perf_counter() - t0)
    return {"B": B, "steps": cfg.n_steps, "check_every": cfg.check_every, "run_s": times,
            "lane_steps_per_s": B * cfg.n_steps / min(times), "foreign_cpu_frac": m.stop()["foreign_cpu_frac"]}


def bench_breakdown(ctx, plan):
    """Where a project step's time goes: bare RK4, observe, the certificate, kernel counts."""
    np, jax, jnp, CL, M, MC, ref = ctx.np, ctx.jax, ctx.jnp, ctx.CL, ctx.M, ctx.MC, ctx.ref
    out = {}
    # bare RK4 (same rk4_step and vector field, no metrics, no certificate) and, back to back in the
    # same process and conditions, the project's compiled advance at the same batch and steps
    bare, proj = [], []
    for B, n in plan["bare_runs"]:
        m = CpuMeter().start()
        _, el, tc, c = ctx.run_bare(B, n, DT)
        times = [el]
        for _ in range(2):  # best of 3 (compile is apart)
            times.append(ctx.run_bare(B, n, DT)[1])
        best = min(times)
        bare.append({"B": B, "steps": n, "run_s": times, "compile_s": tc, "lane_steps_per_s": B * n / best,
                     "foreign_cpu_frac": m.stop()["foreign_cpu_frac"], "hlo": hlo_stats(c.as_text())})
        proj.append(project_rate(ctx, B, n))
    out["bare_rk4"] = bare
    out["project"] = proj
    B = plan["breakdown_B"]
    if plan.get("one_check", True):
        n1 = dict(plan["bare_runs"]).get(B, 400)
        out["project_one_check"] = project_rate(ctx, B, n1, check_every=n1)
    # component costs at one batch: RHS alone, RHS + observe, the stability certificate
    B = plan["breakdown_B"]
    dtype = jnp.float64
    p = ctx.params(B)
    x = jax.block_until_ready(ctx.run_bare(B, 200, DT, p=p)[0])  # a state 5 ms into the rollout
    t = jnp.asarray(200 * DT, dtype)
    n = plan["breakdown_evals"]

    def rhs_loop(p1, x1, n):
        def body(k, x):
            d = CL.vector_field(t, x, p1, ref)
            return jax.tree_util.tree_map(lambda a, b: a + 1e-30 * b, x, d)
        return jax.lax.fori_loop(0, n, body, x1)

    def obs_loop(p1, x1, n):
        def body(k, x):
            tm = CL.terms(t, x, p1, ref)
            o = M.observe(t, x, tm, p1, ref)
            d = CL.derivative(x, tm, p1)
            s = sum(jnp.sum(jnp.nan_to_num(jnp.asarray(v, dtype))) for v in o)
            return jax.tree_util.tree_map(lambda a, b: a + 1e-30 * b + 1e-30 * s, x, d)
        return jax.lax.fori_loop(0, n, body, x1)

    for name, fn in (("rhs", rhs_loop), ("rhs_plus_observe", obs_loop)):
        g = jax.jit(jax.vmap(fn, in_axes=(0, 0, None)))
        c = g.lower(p, x, jnp.int32(n)).compile()
        jax.block_until_ready(c(p, x, jnp.int32(2)))
        t0 = time.perf_counter()
        jax.block_until_ready(c(p, x, jnp.int32(n)))
        out[name + "_s_per_lane_eval"] = (time.perf_counter() - t0) / (n * B)
    acc = jax.vmap(lambda p1, x1: M.init(M.observe(t, x1, CL.terms(t, x1, p1, ref), p1, ref), dtype))(p, x)

    def check(p1, x1, a1):
        return MC.stability_check(a1, lambda tt, xx: CL.vector_field(tt, xx, p1, ref), t, x1, jnp.asarray(DT, dtype))

    def jac_only(p1, x1):
        from jax.flatten_util import ravel_pytree

        flat, unr = ravel_pytree(x1)
        return jax.jacfwd(lambda y: ravel_pytree(CL.vector_field(t, unr(y), p1, ref))[0])(flat)

    def tmin(c, *args, reps=3):
        jax.block_until_ready(c(*args))
        best = float("inf")
        for _ in range(reps):
            t0 = time.perf_counter()
            jax.block_until_ready(c(*args))
            best = min(best, time.perf_counter() - t0)
        return best

    cc = jax.jit(jax.vmap(check)).lower(p, x, acc).compile()
    out["stability_check_s_per_lane"] = tmin(cc, p, x, acc) / B
    jc = jax.jit(jax.vmap(jac_only)).lower(p, x).compile()
    J = jax.block_until_ready(jc(p, x))
    out["jacfwd_s_per_lane"] = tmin(jc, p, x) / B
    ec = jax.jit(jnp.linalg.eigvals).lower(J).compile()
    out["eigvals_s_per_lane"] = tmin(ec, J) / B
    out["stability_check_s_per_lane_step"] = out["stability_check_s_per_lane"] / 200
    out["B"] = B
    # jaxpr size of one RHS (what the project writes) vs what XLA runs
    import collections

    def count(jaxpr, c):
        for e in jaxpr.eqns:
            c[e.primitive.name] += 1
            for v in e.params.values():
                sub = getattr(v, "jaxpr", None)
                if sub is not None:
                    count(getattr(sub, "jaxpr", sub), c)
        return c

    p1 = jax.tree_util.tree_map(lambda a: a[0], p)
    x1 = jax.tree_util.tree_map(lambda a: a[0], x)
    c = count(jax.make_jaxpr(lambda tt, xx: CL.vector_field(tt, xx, p1, ref))(t, x1).jaxpr, collections.Counter())
    prims = {k: int(c[k]) for k in ("sin", "cos", "tanh", "cosh", "atan", "sqrt", "div")}
    prims.update({k: int(v) for k, v in c.most_common(6)})
    out["rhs_jaxpr"] = {"eqns": int(sum(c.values())), "prims": prims}
    return out


# --------------------------------------------------------------------------------------------
# plans
# --------------------------------------------------------------------------------------------

def make_plan(quick):
    if quick:
        return {
            "mode": "quick", "chunks": 2,
            "rollouts": [("float64", 8, 400), ("float32", 8, 400)],
            "steps_check": ("float64", 8, 200),  # same B as the accuracy lanes, other step count
            "cert_check": None, "api_check": None, "hlo_B": 8,
            "acc_lanes": 8, "n_acc": 400, "scipy_lanes": [0], "np_batches": [64], "np_lane_steps": 2e4,
            "np_check_steps": 400,
            "ceiling": [("float64", 256, 200), ("float32", 256, 200)], "ceiling_1core": None,
            "dfx_rk4_B": 64, "dfx_rk4_steps": 200, "tsit5_B": [8], "tsit5_max_steps": 100_000,
            "tol_ladder": {"LSODA": [1e-6, 1e-10], "Radau": [1e-6, 1e-8], "Tsit5": [1e-4, 1e-8]},
            "bare_runs": [(8, 400)], "breakdown_B": 8, "breakdown_evals": 50, "one_check": False,
            "plateau": [8], "compare_B": 8,
            "modes": [("fixed", 1, 8, 0.01), ("fixed", 2, 8, 0.01), ("auto", 2, 8, 0.05)],
        }
    steps = {1: 20000, 8: N_FULL, 64: 10000, 512: 4000, 2048: 2000, 8192: 1000, 65536: 600}
    return {
        "mode": "full", "chunks": 5,
        "rollouts": [(d, B, s) for d in ("float64", "float32") for B, s in steps.items()],
        "steps_check": ("float64", 8, 20000),
        "cert_check": None, "api_check": ("float64", 512, 2000), "hlo_B": 2048,
        "acc_lanes": 8, "n_acc": N_FULL, "scipy_lanes": [0, 7], "np_batches": [64, 2048, 8192],
        "np_lane_steps": 3e5, "np_check_steps": 2000,
        "ceiling": [("float64", 8192, 1000), ("float32", 8192, 1000)], "ceiling_1core": ("float64", 8192, 500),
        "dfx_rk4_B": 8192, "dfx_rk4_steps": 400, "tsit5_B": [1, 16], "tsit5_max_steps": 1_000_000,
        "tol_ladder": {"LSODA": [1e-6, 1e-8, 1e-10, 1e-12, 1e-13], "Radau": [1e-6, 1e-8, 1e-10],
                       "Tsit5": [1e-4, 1e-6, 1e-8, 1e-10]},
        "bare_runs": [(1, 20000), (2048, 2000), (8192, 1000)], "breakdown_B": 2048, "breakdown_evals": 200,
        "plateau": [2048, 8192, 65536], "compare_B": 8192,
        # fixed-step rows run 1 s and are projected to 10 s (constant cost per step); dt = auto runs the
        # full 10 s (its steps follow the trajectory's stiffness)
        "modes": [("fixed", 1, 512, 1.0), ("fixed", 2, 512, 1.0), ("auto", 1, 512, T_FULL), ("auto", 2, 512, T_FULL)],
    }


# --------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------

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


def summarize(R):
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
    ceil = {c["dtype"]: c for c in R["ceiling"] if "error" not in c}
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


def plot(R, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(7.5, 5))
    ok = [r for r in R["rollout"] if "error" not in r]
    for d, c in (("float64", "C0"), ("float32", "C1")):
        rs = sorted([r for r in ok if r["dtype"] == d], key=lambda r: r["B"])
        if rs:
            ax.plot([r["B"] for r in rs], [r["lane_steps_per_s"] for r in rs], "o-", color=c, label=f"project rollout {d}")
    for c in R["ceiling"]:
        if "error" not in c and len(c["cores"]) > 1:
            ax.axhline(c["rhs_lane_evals_per_s"] / 4, color="C0" if c["dtype"] == "float64" else "C1", ls=":",
                       label=f"RHS ceiling / 4 ({c['dtype']}, batch {c['B']})")
    bd = R.get("breakdown") or {}
    br = bd.get("bare_rk4", [])
    if br:
        ax.plot([r["B"] for r in br], [r["lane_steps_per_s"] for r in br], "s--", color="C2", label="bare RK4 in JAX (float64)")
    npr = (R["peers"].get("numpy") or {}).get("runs", [])
    if npr:
        ax.plot([r["B"] for r in npr], [r["lane_steps_per_s"] for r in npr], "^--", color="C3", label="NumPy RK4 (float64)")
    dx = (R["peers"].get("diffrax") or {}).get("rk4")
    if dx:
        ax.plot([dx["B"]], [dx["lane_steps_per_s"]], "D", color="C4", label="diffrax RK4 (float64)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch size (lanes)")
    ax.set_ylabel("lane-steps / s (RK4 steps × lanes ÷ wall s)")
    ax.set_title(f"blfdsc_jax rollout throughput, paper case, dt={DT:g} ({R['machine']['cores_used']} cores, {R['plan']['mode']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def machine_info(cores):
    cpu = platform.processor() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = None
    try:
        with open("/proc/meminfo") as fh:
            mem = round(int(fh.readline().split()[1]) / 2**20, 1)
    except OSError:
        pass
    return {"cpu": cpu, "cpu_count": os.cpu_count(), "affinity": sorted(os.sched_getaffinity(0)),
            "cores_used": len(os.sched_getaffinity(0)), "mem_gib": mem, "platform": platform.platform(),
            "python": sys.version.split()[0]}


def versions():
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for pkg in ("blfdsc_jax", "jax", "jaxlib", "numpy", "scipy", "diffrax", "equinox", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------

def driver(args):
    t_suite = time.perf_counter()
    plan = make_plan(args.quick)
    out_dir = os.path.abspath(args.out or os.path.join(BENCH_DIR, "results"))
    os.makedirs(out_dir, exist_ok=True)
    R = {"plan": {k: v for k, v in plan.items()}, "machine": machine_info(None), "versions": versions(),
         "env": {k: os.environ.get(k) for k in thread_env(1)}, "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
         "section_wall_s": {}, "peers": {}, "accuracy": {}, "skipped": [], "git": git_info(),
         "pkg_fingerprint_start": pkg_fingerprint()}
    m = R["machine"]
    log(f"machine: {m['cpu']} | cores {m['affinity']} of {m['cpu_count']} | {m['mem_gib']} GiB | {m['platform']}")
    log("versions: " + ", ".join(f"{k} {v}" for k, v in R["versions"].items()))
    log(f"XLA_FLAGS={os.environ.get('XLA_FLAGS')!r} OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")

    def section(name):
        class _S:
            def __enter__(self):
                self.m = CpuMeter(children=True).start()
                log(f"== {name}")

            def __exit__(self, *exc):
                r = self.m.stop()
                R["section_wall_s"][name] = r["wall_s"]
                R.setdefault("section_foreign_cpu_frac", {})[name] = r["foreign_cpu_frac"]
                return False
        return _S()

    # 1. the project's rollout, one subprocess per configuration
    with section("rollout"):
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
    with section("modes"):
        R["modes"] = []
        for dt_mode, ndev, B, horizon in plan.get("modes", []):
            r = run_worker("paper", host_devices=ndev, devices=ndev, dt=dt_mode, B=B, horizon=horizon, timeout=1500)
            R["modes"].append(r)
            log(f"  {dt_mode} dt, {ndev} device(s), B={B}, {horizon:g} s: "
                + (r["error"] if "error" in r else f"{r['n_steps']} steps, {r['run_s']:.3g} s, "
                   f"{r['s_per_10s_rollout'] * 1e3:.3g} ms per 10-s rollout, resolved {r['resolved']}"))

    # 2. the bare ceiling (subprocesses too)
    with section("ceiling"):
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

    ctx = Ctx()
    np = ctx.np
    R["state_form"] = ctx.state_form
    R["pkg_fingerprint_driver_import"] = pkg_fingerprint()
    # 3. accuracy: reference, the project's error in both dtypes
    with section("accuracy reference"):
        ref = reference_solution(ctx, plan["n_acc"], plan)
        zref = np.asarray(ref["zeta_T"])
        R["accuracy"]["reference"] = ref
        R["accuracy"]["zeta_norm"] = float(np.max(np.linalg.norm(zref, axis=1)))
        proj = {}
        for r in R["rollout"]:
            if "error" not in r and r["B"] == plan["acc_lanes"] and "final_zeta" in r:
                proj[r["dtype"]] = {"err": err_vs_ref(np, r["final_zeta"], zref), "steps": r["steps"]}
        R["accuracy"]["project"] = proj
        for r in R.get("modes", []):
            if "error" not in r and abs(r["horizon"] - ref["T"]) < 1e-12:
                r["err"] = err_vs_ref(np, r["final_zeta"], zref)
        e64 = proj.get("float64", {}).get("err", 0.0)
        e32 = proj.get("float32", {}).get("err", float("nan"))
        R["accuracy"]["targets"] = {"float64": max(e64, 10 * ref["self_consistency_dt2_vs_dt4"]), "float32": e32}
        log(f"  reference self-consistency {ref['self_consistency_dt2_vs_dt4']:.3g} m; project err f64 {e64:.3g}, f32 {e32:.3g}")
        # short-horizon JAX RK4 for the NumPy check
        xs, _, _, _ = ctx.run_bare(plan["acc_lanes"], plan["np_check_steps"], DT)
        zshort = ctx.zeta(xs)

    # 4. peers
    targets = R["accuracy"]["targets"]
    if args.no_peers:
        R["skipped"].append("peers: skipped (--no-peers)")
    else:
        for name, fn in (("numpy", lambda: bench_numpy(ctx, plan, zshort)),
                         ("scipy", lambda: bench_scipy(ctx, plan, zref, targets)),
                         ("diffrax", lambda: bench_diffrax(ctx, plan, zref, targets))):
            with section(f"peer {name}"):
                try:
                    R["peers"][name] = fn()
                except Exception as e:  # noqa: BLE001  (a peer must not sink the suite)
                    import traceback

                    R["peers"][name] = {"error": repr(e), "traceback": traceback.format_exc()[-3000:]}
                    log(f"  peer {name} failed: {e!r}")
                if "skipped" in R["peers"][name]:
                    R["skipped"].append(f"{name}: {R['peers'][name]['skipped']}")
                    log(f"  {name}: {R['peers'][name]['skipped']}")

    # 5. breakdown
    with section("breakdown"):
        try:
            R["breakdown"] = bench_breakdown(ctx, plan)
        except Exception as e:  # noqa: BLE001
            import traceback

            R["breakdown"] = {"error": repr(e), "traceback": traceback.format_exc()[-3000:]}
            log(f"  breakdown failed: {e!r}")

    R["wall_s"] = time.perf_counter() - t_suite
    R["pkg_fingerprint_end"] = pkg_fingerprint()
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
    with open(os.path.join(out_dir, "benchmarks.json"), "w") as fh:
        json.dump(finite_json(json.loads(json.dumps(R, default=_json_default))), fh, indent=1, allow_nan=False)
    plotted = plot(R, os.path.join(out_dir, "throughput.png"))
    print(md)
    log(f"wrote {out_dir}/benchmarks.md, benchmarks.json" + (", throughput.png" if plotted else "")
        + f" in {R['wall_s']:.0f} s")
    return 0


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke-sized run (~1.5 min): tiny horizons, few batches")
    ap.add_argument("--out", default=None, help="output folder (default benchmarks/results)")
    ap.add_argument("--cores", default=None, help="comma-separated CPU ids to pin to (default: the first two allowed)")
    ap.add_argument("--no-peers", action="store_true", help="skip NumPy / scipy / diffrax peers")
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
    args = ap.parse_args(argv)
    ensure_pinned(_parse_cores(args.cores))
    if args.worker:
        WORKERS[args.worker](args)
        return 0
    return driver(args)


if __name__ == "__main__":
    sys.exit(main())
