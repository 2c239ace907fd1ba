"""The RHS ceiling: how fast the bare vector field runs, batched, with nothing around it (a worker).

A ``fori_loop`` of vmapped vector-field evaluations, x ← x + ε f(t_k, x) with ε = 1e-30: far
below round-off, so x does not change, but XLA cannot know that and evaluates every one.  RK4
costs at least four of these per step, so RHS lane-evals/s ÷ 4 bounds the project's lane-steps/s.
"""

from __future__ import annotations

import os
import time

from .harness import CpuMeter, parse_cores
from .hlo import hlo_stats
from .plan import DT


def worker_ceiling(a):
    """RHS ceiling: a fori_loop of vmapped vector-field evaluations, x <- x + eps f(t_k, x)."""
    if a.pin_cores:
        os.sched_setaffinity(0, set(parse_cores(a.pin_cores)))
    import jax
    import jax.numpy as jnp

    from .project import Model

    model = Model()
    dtype = jnp.dtype(a.dtype)
    p = model.params(a.B, a.dtype)

    def lane(p1, n):
        x0 = model.initial(p1)
        eps = jnp.asarray(1e-30, dtype)  # far below round-off: x is unchanged, but XLA cannot know
        dt = jnp.asarray(DT, dtype)

        def body(k, x):
            d = model.vector_field(k.astype(dtype) * dt, x, p1)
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
    return {"kind": "ceiling", "B": a.B, "dtype": a.dtype, "evals": a.evals, "compile_s": tc, "run_s": times,
            "state_form": model.state_form,
            "foreign_cpu_frac": foreign, "foreign_cpu_frac_best": foreign[i],
            "rhs_lane_evals_per_s": a.B * a.evals / min(times), "cores": sorted(os.sched_getaffinity(0)),
            "finite": ok, "hlo": hlo_stats(c.as_text()) if a.hlo else None}
