"""A/B of the inner ``lax.scan`` unroll of the RK4 block (``SimConfig.unroll``), in one process.

Every unroll factor is compiled once (``project.rollout_program``, the suite's rollout program),
then the timed runs are interleaved (round-robin, best of ``--repeat``) so that other load on the
machine affects all alike.  One host device, float64, paper case, lanes k_zeta = linspace(4, 12,
B); results must agree to round-off (the same arithmetic in a different loop structure).

    python benchmarks/unroll_bench.py [--lanes 2048] [--steps 2000] [--unroll 1,2,4,8] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

if __name__ == "__main__" and not __package__:  # run as a script: the package from the repository root
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from benchmarks.project import lane_params, rollout_program  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--unroll", default="1,2,4,8")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    unrolls = [int(u) for u in a.unroll.split(",")]
    p = lane_params(a.lanes)  # paper case, k_zeta = linspace(4, 12, lanes), float64
    runs = {}
    for u in unrolls:
        cfg, tm, nb, (init, adv, fin) = rollout_program(a.steps, unroll=u)  # dt = 2.5e-5 s, involute
        t0 = time.perf_counter()
        c = adv(init(p, tm), p, tm, jnp.int32(0), jnp.int32(1))
        jax.block_until_ready(c.x)
        runs[u] = {"cfg": cfg, "tm": tm, "nb": nb, "fns": (init, adv, fin),
                   "compile_and_first_block_s": time.perf_counter() - t0, "best_s": float("inf")}
    for _ in range(a.repeat):
        for u in unrolls:
            init, adv, fin = runs[u]["fns"]
            tm, nb = runs[u]["tm"], runs[u]["nb"]
            c = init(p, tm)
            jax.block_until_ready(c.x)
            t0 = time.perf_counter()
            c = adv(c, p, tm, jnp.int32(0), jnp.int32(nb))
            jax.block_until_ready(c.x)
            runs[u]["best_s"] = min(runs[u]["best_s"], time.perf_counter() - t0)
            runs[u]["zeta"] = np.asarray(c.x.zeta[0])
    base = runs[unrolls[0]]
    print(f"batch {a.lanes}, {base['cfg'].n_steps} steps, float64, {jax.device_count()} device(s), jax {jax.__version__}")
    print("| unroll | compile + 1st block s | best run s | lane-steps/s | × unroll 1 | max |Δζ| vs unroll 1 (m) |")
    print("|---:|---:|---:|---:|---:|---:|")
    for u in unrolls:
        r = runs[u]
        rate = a.lanes * r["cfg"].n_steps / r["best_s"]
        dz = float(np.max(np.abs(r["zeta"] - base["zeta"])))
        print(f"| {u} | {r['compile_and_first_block_s']:.1f} | {r['best_s']:.3f} | {rate:.3g} | "
              f"{base['best_s'] / r['best_s']:.2f} | {dz:.1e} |")


if __name__ == "__main__":
    main()
