"""Peer: a vectorised NumPy RK4 of the same vector field (``np_model.py``), single-threaded.

Before it is timed, the transcription is checked against the package's vector field on random
states and its trajectory against the bare JAX RK4 after ``np_check_steps`` steps.
"""

from __future__ import annotations

from .accuracy import err_vs_ref
from .harness import CpuMeter
from .plan import DT
from .project import lane_values, per_axis_lanes


def bench_numpy(model, plan, zref_short):
    """Vectorised NumPy RK4 (benchmarks/np_model.py) of the same vector field."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from . import np_model as NM

    out = {"method": "NumPy-vectorised RK4 (benchmarks/np_model.py)", "runs": []}
    # agreement of the RHS with closed_loop.vector_field on random states (checks the transcription)
    rng = np.random.default_rng(0)
    B = 16
    vals = lane_values(B, theta0=rng.uniform(-1.2, 1.2, B), phi0=rng.uniform(-0.5, 0.5, B),
                       psi0=rng.uniform(-0.5, 0.5, B), K_eta=per_axis_lanes(rng.uniform(10, 30, (B, 3))),
                       x0=rng.normal(size=B))
    p = model.to_params(vals)
    x0 = jax.vmap(model.initial_state)(p)
    X0 = np.concatenate([np.asarray(a).T for a in x0], axis=0)
    pn = NM.params_from(vals)
    Xr = X0 + 0.1 * rng.normal(size=X0.shape)
    xs = model.State(*[jnp.asarray(Xr[3 * i:3 * i + 3].T) for i in range(7)])
    rel = 0.0
    for t in (0.0, 1.3, 4.9):
        fj = jax.vmap(lambda x1, p1: model.vector_field(jnp.float64(t), x1, p1))(xs, p)
        FJ = np.concatenate([np.asarray(a).T for a in fj], axis=0)
        rel = max(rel, float(np.max(np.abs(NM.vector_field(t, Xr, pn) - FJ) / (1 + np.abs(FJ)))))
    out["rhs_max_rel_diff_vs_jax"] = rel
    out["init_max_abs_diff_vs_jax"] = float(np.max(np.abs(NM.initial_state(pn) - X0)))
    # short-horizon trajectory agreement with the bare JAX RK4 on the accuracy lanes
    n_chk, Bacc = plan["np_check_steps"], plan["acc_lanes"]
    pa = NM.params_from(lane_values(Bacc))
    xn = NM.rk4(NM.initial_state(pa), pa, DT, n_chk)
    out["check_steps"] = n_chk
    out["max_abs_dzeta_vs_jax_rk4"] = err_vs_ref(xn[0:3].T, zref_short)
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
