"""The measuring harness: pinning, the worker-subprocess protocol, timing, contention, machine facts.

Nothing here imports NumPy, JAX or blfdsc_jax at module level: the driver imports this module
before it pins itself and sets the thread environment (``ensure_pinned``), and every library must
start up after that.

Worker protocol: ``run_worker(kind, **options)`` starts ``python benchmarks/run.py --worker KIND
--option value ...`` (pinned like the driver: same affinity, same environment), and the worker
prints one line ``RESULT_MARK + json`` (``emit``); everything else it prints is ignored.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import subprocess
import sys
import time

BENCH_DIR = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(BENCH_DIR)
RUN_SCRIPT = os.path.join(BENCH_DIR, "run.py")  # the entry that re-executions and workers start
PIN_MARK = "BLFDSC_BENCH_PINNED"
RESULT_MARK = "@@BENCH_RESULT "


# --------------------------------------------------------------------------------------------
# pinning (runs before numpy / jax are imported)
# --------------------------------------------------------------------------------------------

def parse_cores(text):
    """CPU ids from ``"0,1"``; None: the first two this process may run on."""
    if text is None:
        avail = sorted(os.sched_getaffinity(0))
        return avail[:2]
    return [int(c) for c in text.split(",") if c.strip()]


def thread_env(n):
    """The environment every measuring process runs with: n threads everywhere, one XLA CPU device."""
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
    """Pin to ``cores`` and set the thread environment, then re-exec once so imports see it.

    The re-execution runs ``benchmarks/run.py`` with the same options, whichever entry point
    (``python benchmarks/run.py`` or ``python -m benchmarks``) started the driver.
    """
    if os.environ.get(PIN_MARK) == "1":
        return
    os.sched_setaffinity(0, set(cores))
    os.environ.update(thread_env(len(cores)))
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    os.environ[PIN_MARK] = "1"
    os.execv(sys.executable, [sys.executable, RUN_SCRIPT] + sys.argv[1:])


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# worker subprocesses
# --------------------------------------------------------------------------------------------

def emit(obj):
    """Worker side: hand the result dict to the driver (one marked line on stdout)."""
    print(RESULT_MARK + json.dumps(obj), flush=True)


def run_worker(kind, timeout=900, host_devices=1, **kw):
    """Run one worker subprocess; returns its result dict (or {"error": ...}).

    ``host_devices``: XLA CPU devices of the worker (the suite pins 1 by default).  Keyword
    options become ``--key value`` (``True`` booleans ``--key``; False and None are left out).
    """
    cmd = [sys.executable, RUN_SCRIPT, "--worker", kind]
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
# memory and time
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


@contextlib.contextmanager
def section(R, name):
    """A timed suite section: its wall time and contention (children included) go into ``R``."""
    m = CpuMeter(children=True).start()
    log(f"== {name}")
    try:
        yield
    finally:
        r = m.stop()
        R["section_wall_s"][name] = r["wall_s"]
        R.setdefault("section_foreign_cpu_frac", {})[name] = r["foreign_cpu_frac"]


# --------------------------------------------------------------------------------------------
# machine, versions, revision
# --------------------------------------------------------------------------------------------

def machine_info():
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
    for pkg in ("blfdsc_jax", "jax", "jaxlib", "numpy", "scipy", "diffrax", "equinox", "numba", "numbalsoda",
                "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def git_info():
    def git(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=REPO, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    return {"head": git("log", "-1", "--format=%h %s")[:100],
            "dirty_package": bool(git("status", "--porcelain", "--", "blfdsc_jax"))}


# --------------------------------------------------------------------------------------------
# JSON
# --------------------------------------------------------------------------------------------

def finite_json(o):
    """Replace non-finite floats by None (strict JSON)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): finite_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_json(v) for v in o]
    return o


def json_default(o):
    """NumPy scalars and arrays as Python numbers and lists; anything else as its str."""
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def write_json(path, obj):
    """Strict JSON (NaN/inf → null, NumPy → Python), indented by 1."""
    with open(path, "w") as fh:
        json.dump(finite_json(json.loads(json.dumps(obj, default=json_default))), fh, indent=1, allow_nan=False)
