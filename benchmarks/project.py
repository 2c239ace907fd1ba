"""The project's side of the suite: every use of blfdsc_jax by the benchmarks is in this file.

* the suite's lanes and the package's fingerprint (``lane_values``, ``lane_params``,
  ``pkg_fingerprint``), the compiled rollout program of a step count (``rollout_program``);
* ``Model``: the closed loop (vector field, initial state, the integrated State form, a bare RK4
  of the package's ``rk4_step``) as the ceiling, the peers and the accuracy reference use it;
* the project's measurements: the workers ``worker_rollout`` (compiled ``advance`` in a fresh
  process), ``worker_rollout_api`` and ``worker_paper`` (``bj.rollout`` end to end), and in the
  driver ``project_rate`` and ``bench_breakdown`` (where a step's time goes: metrics, certificate).

When the package's internal API changes, this is the file to adapt.  Nothing is imported at module
level but the harness: the driver imports this module before it pins itself.
"""

from __future__ import annotations

import time

from .harness import CpuMeter, maxrss_kib, proc_status, reset_peak_rss
from .hlo import hlo_stats
from .plan import DT, KZ_RANGE, T_FULL


# --------------------------------------------------------------------------------------------
# the package as the suite uses it
# --------------------------------------------------------------------------------------------

def lane_values(B, **extra):
    """Resolved, broadcast canonical values of B paper-case lanes, k_zeta = linspace(KZ_RANGE, B)."""
    import numpy as np

    from blfdsc_jax.model import params as P

    vals = {"k_zeta": np.linspace(KZ_RANGE[0], KZ_RANGE[1], B)}
    vals.update(extra)
    return P.broadcast(P.resolve(vals, preset="paper"))


def per_axis_lanes(values):
    """K_eta / A_eta with one value per lane and Euler axis, from an array of shape (B, 3)."""
    from blfdsc_jax.model import params as P

    return P.per_axis.of(values)


def lane_params(B, dtype="float64", **extra):
    """The Params pytree of ``lane_values(B, **extra)`` in ``dtype``."""
    import jax.numpy as jnp

    from blfdsc_jax.model import params as P

    return P.to_params(lane_values(B, **extra), dtype=jnp.dtype(dtype))


def pkg_fingerprint():
    """Hash of the blfdsc_jax sources that this process imports (short hex, blfdsc_jax.provenance)."""
    from blfdsc_jax.provenance import source_hash

    return source_hash(12)


def rollout_program(steps, dtype="float64", check_every=200, **kw):
    """(cfg, timing, n_calls, (init, advance, finalize)): the compiled rollout of ``steps`` RK4 steps
    at DT, involute; ``advance`` runs blocks [0, n_calls) (the last one is the closing certificate)."""
    from blfdsc_jax.sim.config import make_config
    from blfdsc_jax.sim.fixed import n_block_calls
    from blfdsc_jax.sim.schemes import compiled

    cfg = make_config(horizon=steps * DT, dt=DT, reference="involute", dtype=dtype, check_every=check_every, **kw)
    return cfg, cfg.timing(), n_block_calls(cfg.n_steps, cfg.block), compiled(cfg.program)


def steps_in_blocks(cfg, lo, hi):
    """RK4 steps taken by blocks [lo, hi) (the closing block takes none)."""
    return min(hi * cfg.block, cfg.n_steps) - min(lo * cfg.block, cfg.n_steps)


def integrated_form(CL):
    """The State form the project's runner integrates: Vec3 triples of scalars where the package has
    them (``closed_loop.as_vec3``), else (3,) arrays.  Ceiling, bare RK4 and peers use the same."""
    to = getattr(CL, "as_vec3", None)
    if to is None:
        return (lambda x: x), (lambda x: x), "(3,) arrays"
    return to, CL.as_arrays, "Vec3 (21 scalar leaves)"


def _shape_key(p):
    import jax

    return tuple((tuple(x.shape), str(x.dtype)) for x in jax.tree_util.tree_leaves(p))


class Model:
    """The closed loop of the package on the involute reference (import after pinning).

    ``vector_field(t, x, p)`` and ``initial_state(p)`` are those of ``closed_loop`` (a State of
    (3,) arrays; the vector field takes either form); ``to_form`` / ``to_arrays`` convert to and
    from the form the runner integrates (``state_form``), ``initial(p)`` is the initial state in it.
    """

    def __init__(self):
        import blfdsc_jax as bj
        from blfdsc_jax.model import closed_loop as CL
        from blfdsc_jax.model import params as P
        from blfdsc_jax.sim import rk4

        self._CL, self._P, self._rk4 = CL, P, rk4
        self.ref = bj.get_reference("involute")
        self.State = CL.State
        self.to_form, self.to_arrays, self.state_form = integrated_form(CL)
        self._bare = {}
        self._bare_c = {}

    def params(self, B, dtype="float64"):
        return lane_params(B, dtype)

    def to_params(self, values):
        return self._P.to_params(values)

    def initial_state(self, p):
        return self._CL.initial_state(p, self.ref)

    def initial(self, p):
        return self.to_form(self._CL.initial_state(p, self.ref))

    def vector_field(self, t, x, p):
        return self._CL.vector_field(t, x, p, self.ref)

    def bare_rk4(self, dtype="float64"):
        """Plain RK4 of the same vector field (the package's rk4_step in a fori_loop), no metrics/certificate.

        ``f(p, n, dt)`` with traced n and dt, so one compile per batch shape serves every run.
        """
        if dtype not in self._bare:
            import jax
            import jax.numpy as jnp

            dt_ = jnp.dtype(dtype)

            def lane(p, n, dt):
                f = lambda t, x: self.vector_field(t, x, p)  # noqa: E731
                dt = dt.astype(dt_)

                def body(k, x):
                    return self._rk4.rk4_step(f, k.astype(dt_) * dt, x, dt)

                return jax.lax.fori_loop(0, n, body, self.initial(p))

            self._bare[dtype] = jax.jit(jax.vmap(lane, in_axes=(0, None, None)))
        return self._bare[dtype]

    def zeta(self, x):
        """ζ of a batched State in either form, as a (B, 3) NumPy array."""
        import jax
        import numpy as np

        return np.asarray(jax.vmap(self.to_arrays)(x).zeta)

    def run_bare(self, B, n, dt, dtype="float64", p=None):
        """(x, run s, compile s, compiled): n bare RK4 steps of B lanes (compiled once per shape)."""
        import jax
        import jax.numpy as jnp

        p = self.params(B, dtype) if p is None else p
        f = self.bare_rk4(dtype)
        args = (p, jnp.int32(n), jnp.asarray(dt, jnp.float64))
        key = (dtype, _shape_key(p))
        t0 = time.perf_counter()
        if key not in self._bare_c:
            self._bare_c[key] = f.lower(*args).compile()
        c = self._bare_c[key]
        tc = time.perf_counter() - t0
        t0 = time.perf_counter()
        x = jax.block_until_ready(c(*args))
        return x, time.perf_counter() - t0, tc, c


# --------------------------------------------------------------------------------------------
# workers (each runs in a fresh, pinned subprocess and returns its result dict)
# --------------------------------------------------------------------------------------------

def worker_rollout(a):
    """The project's rollout: compile (timed apart), then the compiled advance over all blocks."""
    t_start = time.perf_counter()
    import jax
    import jax.numpy as jnp
    import numpy as np

    import blfdsc_jax  # noqa: F401  (float64)
    from blfdsc_jax.sim import config, schemes  # noqa: F401  (imported before the clock stops)

    t_import = time.perf_counter() - t_start
    cfg, tm, nb, (init, advance, finalize) = rollout_program(a.steps, dtype=a.dtype, check_every=a.check_every)
    p = lane_params(a.B, a.dtype)
    b0, b1 = jnp.int32(0), jnp.int32(nb)

    t0 = time.perf_counter()
    init_lo = init.lower(p, tm)
    t1 = time.perf_counter()
    init_c = init_lo.compile()
    t2 = time.perf_counter()
    carry = jax.block_until_ready(init_c(p, tm))
    t3 = time.perf_counter()
    adv_lo = advance.lower(carry, p, tm, b0, b1)
    t4 = time.perf_counter()
    adv_c = adv_lo.compile()
    t5 = time.perf_counter()
    fin_c = finalize.lower(carry, p, tm).compile()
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
    nch = max(1, min(a.chunks, nb))
    edges = [round(i * nb / nch) for i in range(nch + 1)]
    runs, chunks, peaks, reset_ok = [], [], [], True
    for rep in range(max(1, a.reps)):
        carry = jax.block_until_ready(init_c(p, tm))  # advance donates its carry: a fresh one per run
        reset_ok = reset_peak_rss() and reset_ok
        total, mrun = 0.0, CpuMeter().start()
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = CpuMeter().start()
            carry = adv_c(carry, p, tm, jnp.int32(lo), jnp.int32(hi))
            jax.block_until_ready(carry)
            r = m.stop()
            total += r["wall_s"]
            n_st = steps_in_blocks(cfg, lo, hi)
            chunks.append({"blocks": hi - lo, "steps": n_st, "wall_s": r["wall_s"],
                           "foreign_cpu_frac": r["foreign_cpu_frac"],
                           "lane_steps_per_s": a.B * n_st / r["wall_s"]})
        runs.append({"wall_s": total, "foreign_cpu_frac": mrun.stop()["foreign_cpu_frac"]})
        peaks.append(proc_status("VmHWM"))
        if sum(x["wall_s"] for x in runs) >= a.min_time:
            break
    out, _ = fin_c(carry, p, tm)
    status = np.asarray(out["status"])
    fz = np.asarray(out["final_zeta"], dtype=np.float64)
    best_run = min(runs, key=lambda x: x["wall_s"])
    best_chunk = max(chunks, key=lambda c: c["lane_steps_per_s"])
    res = {
        "kind": "rollout", "B": a.B, "dtype": a.dtype, "steps_requested": a.steps, "steps": cfg.n_steps,
        "dt": cfg.step, "horizon": cfg.n_steps * cfg.step, "check_every": cfg.check_every,
        "n_blocks": nb, "import_s": t_import, "compile_s": compile_s,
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
    return res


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
    return {"kind": "rollout_api", "B": a.B, "dtype": a.dtype, "steps": n, "first_call_s": wall,
            "first_call_wall_s_reported": r.wall_s, "second_call_s": wall2,
            "second_call_lane_steps_per_s": a.B * n / wall2, "ru_maxrss_process_kib": maxrss_kib(),
            "all_finite": bool(np.all(np.isfinite(r2["final_zeta"])))}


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
    if a.scheme != "rk4":  # the stiff scheme: adaptive at (rtol, atol), or fixed steps of a.dt s
        kw = {"scheme": a.scheme, "rtol": a.rtol, "atol": a.atol,
              "dt": "auto" if a.dt in ("auto", "fixed") else float(a.dt)}
        if getattr(a, "sample_dt", None) is not None:  # the metric sampling's spacing (default 1e-3 s)
            kw["sample_dt"] = a.sample_dt
    else:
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
    return {"kind": "paper", "B": len(ks), "devices": a.devices, "dt": a.dt, "horizon": a.horizon,
            "scheme": a.scheme, **({"rtol": a.rtol, "atol": a.atol} if a.scheme != "rk4" else {}),
            "n_rejected": int(np.max(r["n_rejected"])) if "n_rejected" in r else 0,
            "err_max": float(np.max(r["err_max"])) if "err_max" in r else None,
            "first_call_s": first, "run_s": wall, "n_steps": n, "min_dt": float(np.min(r["min_dt"])),
            "lane_steps_per_s": len(ks) * n / wall, "s_per_lane": wall / len(ks),
            "s_per_10s_rollout": wall / len(ks) * (T_FULL / a.horizon),
            "resolved": bool(np.all(r["numerically_resolved"])), "status": np.bincount(r["status"], minlength=6).tolist(),
            "final_zeta": r["final_zeta"][:8].tolist(), "foreign_cpu_frac": meter["foreign_cpu_frac"]}


def worker_sensitivity(a):
    """The cost of a sensitivity direction: bj.rollout with 0, 1 and 3 directions (second calls)."""
    import numpy as np

    import blfdsc_jax as bj

    ks = np.linspace(KZ_RANGE[0], KZ_RANGE[1], a.B)
    kw = dict(preset="paper", horizon=a.horizon, dt=DT, devices=1)
    out = {"kind": "sensitivity", "B": a.B, "horizon": a.horizon, "dt": DT, "rows": []}
    for names in ((), ("k_zeta",), ("k_zeta", "theta0", "K_eta")):
        t0 = time.perf_counter()
        bj.rollout({"k_zeta": ks}, sensitivities=names, **kw)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = bj.rollout({"k_zeta": ks}, sensitivities=names, **kw)
        wall = time.perf_counter() - t0
        out["rows"].append({"directions": list(names), "first_call_s": first, "run_s": wall,
                            "finite": bool(all(np.all(np.isfinite(r[f"d_final_position_error_d_{n}"])) for n in names))})
    base = out["rows"][0]["run_s"]
    for row in out["rows"][1:]:
        row["x_plain_per_direction"] = row["run_s"] / base / len(row["directions"])
    return out


def cli_command(*args):
    """The argv that runs the blfdsc command line in a fresh interpreter."""
    import sys

    return [sys.executable, "-m", "blfdsc_jax.cli", *args]


def import_command():
    """The argv that times the CLI's import alone."""
    import sys

    return [sys.executable, "-c", "import time; t = time.perf_counter(); import blfdsc_jax.cli, blfdsc_jax.study; "
            "print(time.perf_counter() - t)"]


def worker_plain_sweep(a):
    """The researcher's throwaway script beside ``blfdsc sweep``: a vmapped RK4 of the same vector
    field over the same cells, no conditions, no certificate, final states saved with np.save."""
    t_start = time.perf_counter()
    import jax
    import jax.numpy as jnp
    import numpy as np

    model = Model()
    t_import = time.perf_counter() - t_start
    p = lane_params(a.B, k_zeta=np.linspace(2.0, 12.0, a.B), theta0=1.2)
    f = model.bare_rk4()
    args = (p, jnp.int32(a.steps), jnp.asarray(a.horizon / a.steps, jnp.float64))
    t0 = time.perf_counter()
    c = f.lower(*args).compile()
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    x = jax.block_until_ready(c(*args))
    t_run = time.perf_counter() - t0
    t0 = time.perf_counter()
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        np.save(os.path.join(d, "final.npy"), model.zeta(x))
    t_write = time.perf_counter() - t0
    return {"kind": "plain_sweep", "B": a.B, "steps": a.steps, "import_s": t_import, "compile_s": t_compile,
            "run_s": t_run, "write_s": t_write, "in_process_s": time.perf_counter() - t_start}


# --------------------------------------------------------------------------------------------
# in the driver: the project's rate next to its parts
# --------------------------------------------------------------------------------------------

def project_rate(B, n, dtype="float64", check_every=200, reps=2):
    """The project's compiled advance (same as the rollout workers) timed in the driver, best of reps."""
    import jax
    import jax.numpy as jnp

    cfg, tm, nb, (init, advance, _) = rollout_program(n, dtype=dtype, check_every=check_every)
    p = lane_params(B, dtype)
    b0, b1 = jnp.int32(0), jnp.int32(nb)
    c = jax.block_until_ready(init(p, tm))
    adv = advance.lower(c, p, tm, b0, b1).compile()
    times, m = [], CpuMeter().start()
    for _ in range(reps):
        c = jax.block_until_ready(init(p, tm))
        t0 = time.perf_counter()
        jax.block_until_ready(adv(c, p, tm, b0, b1))
        times.append(time.perf_counter() - t0)
    return {"B": B, "steps": cfg.n_steps, "check_every": cfg.check_every, "run_s": times,
            "lane_steps_per_s": B * cfg.n_steps / min(times), "foreign_cpu_frac": m.stop()["foreign_cpu_frac"]}


def _best_time(c, *args, reps=3):
    import jax

    jax.block_until_ready(c(*args))
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(c(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _jaxpr_counts(jaxpr, c):
    """Primitive counts of a jaxpr, nested sub-jaxprs included."""
    for e in jaxpr.eqns:
        c[e.primitive.name] += 1
        for v in e.params.values():
            sub = getattr(v, "jaxpr", None)
            if sub is not None:
                _jaxpr_counts(getattr(sub, "jaxpr", sub), c)
    return c


def bench_breakdown(model, plan):
    """Where a project step's time goes: bare RK4, observe, the certificate, kernel counts."""
    import collections

    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from blfdsc_jax.model import closed_loop as CL
    from blfdsc_jax.sim import certificate as MC, metrics as M

    ref = model.ref
    out = {}
    # bare RK4 (same rk4_step and vector field, no metrics, no certificate) and, back to back in the
    # same process and conditions, the project's compiled advance at the same batch and steps
    bare, proj = [], []
    for B, n in plan["bare_runs"]:
        m = CpuMeter().start()
        _, el, tc, c = model.run_bare(B, n, DT)
        times = [el]
        for _ in range(2):  # best of 3 (compile is apart)
            times.append(model.run_bare(B, n, DT)[1])
        best = min(times)
        bare.append({"B": B, "steps": n, "run_s": times, "compile_s": tc, "lane_steps_per_s": B * n / best,
                     "foreign_cpu_frac": m.stop()["foreign_cpu_frac"], "hlo": hlo_stats(c.as_text())})
        proj.append(project_rate(B, n))
    out["bare_rk4"] = bare
    out["project"] = proj
    B = plan["breakdown_B"]
    if plan.get("one_check", True):
        n1 = dict(plan["bare_runs"]).get(B, 400)
        out["project_one_check"] = project_rate(B, n1, check_every=n1)
    # component costs at one batch: RHS alone, RHS + observe, the stability certificate
    dtype = jnp.float64
    p = model.params(B)
    x = jax.block_until_ready(model.run_bare(B, 200, DT, p=p)[0])  # a state 5 ms into the rollout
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
    acc = jax.vmap(lambda p1, x1: M.init(M.observe(t, x1, CL.terms(t, x1, p1, ref), p1, ref), x1, dtype))(p, x)

    def check(p1, x1, a1):
        return MC.stability_check(a1, lambda tt, xx: CL.vector_field(tt, xx, p1, ref), t, x1, jnp.asarray(DT, dtype))

    def jac_only(p1, x1):
        flat, unr = ravel_pytree(x1)
        return jax.jacfwd(lambda y: ravel_pytree(CL.vector_field(t, unr(y), p1, ref))[0])(flat)

    cc = jax.jit(jax.vmap(check)).lower(p, x, acc).compile()
    out["stability_check_s_per_lane"] = _best_time(cc, p, x, acc) / B
    jc = jax.jit(jax.vmap(jac_only)).lower(p, x).compile()
    J = jax.block_until_ready(jc(p, x))
    out["jacfwd_s_per_lane"] = _best_time(jc, p, x) / B
    ec = jax.jit(jnp.linalg.eigvals).lower(J).compile()
    out["eigvals_s_per_lane"] = _best_time(ec, J) / B
    out["stability_check_s_per_lane_step"] = out["stability_check_s_per_lane"] / 200
    out["B"] = B
    # jaxpr size of one RHS (what the project writes) vs what XLA runs
    p1 = jax.tree_util.tree_map(lambda a: a[0], p)
    x1 = jax.tree_util.tree_map(lambda a: a[0], x)
    c = _jaxpr_counts(jax.make_jaxpr(lambda tt, xx: CL.vector_field(tt, xx, p1, ref))(t, x1).jaxpr,
                      collections.Counter())
    prims = {k: int(c[k]) for k in ("sin", "cos", "tanh", "cosh", "atan", "sqrt", "div")}
    prims.update({k: int(v) for k, v in c.most_common(6)})
    out["rhs_jaxpr"] = {"eqns": int(sum(c.values())), "prims": prims}
    return out
