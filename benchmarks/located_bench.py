"""What the located constants cost: the stiff scheme at its defaults against RK4 ``dt="auto"``.

A 512-cell k_ζ ∈ [2, 20] × θ(0) ∈ [0, 1.4] grid of the paper case over 10 s, float64, both host
devices (two cores), each configuration compiled (or loaded from the cache) by a first call and
then timed over ``--repeat`` calls (the best kept).  Per configuration: ms per rollout, steps,
dense-output evaluations spent locating the constants (``refine_evals``), and the fraction of
cells whose constants are certified (``constants_converged``).  Rows:

* ``stiff``: the defaults (rtol 1e-7, atol 1e-9, metrics sampled every 1e-3 s, located);
* ``stiff rtol 1e-5``: the tolerance the stiff scheme defaulted to before the constants were
  located (its constants located too, but not converged: docs/guide/schemes.md, "The stiff scheme");
* ``rk4 auto``: RK4 with ``dt="auto"``, the card's scheme at its fastest; the target of issue 22
  is stiff at least 4× faster than it.

    python benchmarks/located_bench.py [--lanes-k 16] [--lanes-theta 32] [--horizon 10] [--repeat 2] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

if __name__ == "__main__" and not __package__:  # run as a script: the package from the repository root
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

ROWS = {"stiff": dict(scheme="stiff"), "stiff rtol 1e-5": dict(scheme="stiff", rtol=1e-5, atol=1e-7),
        "rk4 auto": dict(scheme="rk4", dt="auto")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lanes-k", type=int, default=16, help="k_zeta values (default 16)")
    ap.add_argument("--lanes-theta", type=int, default=32, help="theta0 values (default 32)")
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds simulated (default 10)")
    ap.add_argument("--repeat", type=int, default=2, help="timed calls per row, the best kept (default 2)")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    a = ap.parse_args(argv)
    if min(a.lanes_k, a.lanes_theta, a.repeat) < 1 or not a.horizon > 0:
        ap.error("--lanes-k, --lanes-theta, --repeat must be >= 1 and --horizon > 0")
    if a.json and os.path.exists(a.json):
        ap.error(f"--json: {a.json!r} exists; name a new file (this script never overwrites one)")
    from blfdsc_jax.sim.devices import use_cpu_devices

    use_cpu_devices("auto")
    import numpy as np

    import blfdsc_jax as bj

    k = np.linspace(2.0, 20.0, a.lanes_k)[:, None]
    th = np.linspace(0.0, 1.4, a.lanes_theta)[None, :]
    p = {"k_zeta": k + 0 * th, "theta0": th + 0 * k}
    n = a.lanes_k * a.lanes_theta
    rows = {}
    for name, kw in ROWS.items():
        bj.rollout(p, preset="paper", horizon=a.horizon, **kw)  # compile, or load from the cache
        best = float("inf")
        for _ in range(a.repeat):
            t = time.perf_counter()
            r = bj.rollout(p, preset="paper", horizon=a.horizon, **kw)
            best = min(best, time.perf_counter() - t)
        rows[name] = dict(ms_per_rollout=1e3 * best / n, steps=float(np.mean(r["n_steps"])),
                          refine_evals=float(np.mean(r["refine_evals"])),
                          certified=float(np.mean(r["constants_converged"])),
                          resolved=float(np.mean(r["numerically_resolved"])))
        print(f"{name:16s} {rows[name]['ms_per_rollout']:8.2f} ms/rollout  {rows[name]['steps']:9.0f} steps  "
              f"{rows[name]['refine_evals']:6.1f} refine evals  certified {rows[name]['certified']:.3f}  "
              f"resolved {rows[name]['resolved']:.3f}", flush=True)
    ratio = rows["rk4 auto"]["ms_per_rollout"] / rows["stiff"]["ms_per_rollout"]
    print(f"stiff vs rk4 auto: {ratio:.2f}x faster per rollout (target >= 4x)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(dict(rows=rows, lanes=n, horizon=a.horizon, stiff_vs_rk4_auto=ratio), fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
