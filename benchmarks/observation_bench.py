"""What the parts of a stiff step and of one observation of the control hierarchy cost, per lane.

The stiff scheme samples the metrics every ``sample_dt`` (1e-3 s by default: 10,000 samples per
10-s rollout), each sample one *observation* (:func:`blfdsc_jax.sim.carry.f_obs`: the position loop,
the desired attitude and its two time derivatives by nested forward mode, the thrust, the filter
error and the ratios the conditions need).  This script times, per lane, compiled once under
``jit(vmap)`` over ``--lanes`` random states near the paper's initial state, on one device (one core):

* ``observation``: the whole observation (what a metric sample evaluates, beside the dense output);
* ``vector_field``: the closed loop's right-hand side, for scale (a Rosenbrock stage evaluates it);
* ``reference``: the reference trajectory alone (ζ_d and ψ_d at t);
* ``rates``: η̇_d and η̈_d alone (the nested forward mode inside ``observation``);
* ``derivatives``: f, the 21×21 Jacobian and ∂f/∂t in one forward pass of 22 tangents (a step's);
* ``factor+solve``: W = I/(hγ) − J factored by the reduced elimination and one solve;
* ``rodas5p step``: one whole Rosenbrock step (``derivatives``, the factorisation, 8 stages, the
  error estimate and the dense output), what an attempt of the stiff scheme costs before sampling.

Per lane-step these set against a scalar compiled right-hand side (benchmarks/README.md, "Where a
stiff step's time goes"): a lane of the vectorised program costs what one scalar evaluation does.

With 10,000 observations per rollout, ``observation`` ns × 1e4 / (cores) is what the sampling costs
at the least, before its passes, the dense output and the fold; docs/design-notes.md ("The floor") sets
it against the time issue 11's targets leave for the sampling.  Best of ``--repeat`` calls.

    python benchmarks/observation_bench.py [--lanes 4096] [--repeat 20] [--parts observation,rodas5p step,...]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

if __name__ == "__main__" and not __package__:  # run as a script: the package from the repository root
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


PARTS = ("observation", "vector_field", "reference", "rates", "derivatives", "factor+solve", "rodas5p step")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--lanes", type=int, default=4096, help="lanes of the vmapped evaluation (default 4096)")
    ap.add_argument("--repeat", type=int, default=20, help="timed calls, the best kept (default 20)")
    ap.add_argument("--parts", default=",".join(PARTS),
                    help=f"comma-separated parts to time, of {', '.join(PARTS)} (default: all)")
    a = ap.parse_args(argv)
    if a.lanes < 1 or a.repeat < 1:
        ap.error("--lanes and --repeat must be >= 1")
    parts = [x.strip() for x in a.parts.split(",") if x.strip()]
    if not parts or any(x not in PARTS for x in parts):
        ap.error(f"--parts: each must be one of {', '.join(PARTS)}, got {a.parts!r}")
    os.environ.setdefault("BLFDSC_NO_CACHE", "1")  # time this process's own compile, not a cached one
    import jax
    import jax.numpy as jnp
    import numpy as np

    import blfdsc_jax  # noqa: F401  (float64)
    from blfdsc_jax.model import closed_loop, params as P
    from blfdsc_jax.model.references import get_reference
    from blfdsc_jax.sim import carry, linsolve, rosenbrock, stiff
    from blfdsc_jax.sim.tableaus import TABLEAUS

    p = P.to_params(P.broadcast(P.resolve({}, preset="paper")), dtype=jnp.float64)
    ref = get_reference("involute")
    x0 = closed_loop.as_vec3(closed_loop.initial_state(p, ref))
    rng = np.random.default_rng(0)
    xs = jax.tree_util.tree_map(lambda v: jnp.asarray(v + 0.01 * rng.standard_normal(a.lanes)), x0)
    ts = jnp.linspace(0.0, 10.0, a.lanes)
    tab, plan = TABLEAUS["rodas5p"], stiff.elimination_plan(ref, "float64")
    h = 5e-3  # about the stiff scheme's mean step on the paper case at its defaults (10 s / 1,614)

    def derivatives(t, x):
        return stiff.derivatives(p, ref, t, x)

    def factor_solve(t, x):
        f0, J, ft = stiff.derivatives(p, ref, t, x)
        # f0 + h·f_t: every tangent of derivatives is used, so the difference is the linear algebra's
        return linsolve.solver(J, 1.0 / (h * tab.gamma), plan)(jax.tree_util.tree_map(lambda a, b: a + h * b, f0, ft))

    def step(t, x):
        f0, J, ft = stiff.derivatives(p, ref, t, x)
        solve = linsolve.solver(J, 1.0 / (h * tab.gamma), plan)
        return rosenbrock.step(tab, carry.field(p, ref), t, x, h, ft, solve, f0=f0)

    variants = {
        "observation": lambda t, x: carry.f_obs(p, ref)(t, x)[1],
        "vector_field": lambda t, x: closed_loop.vector_field(t, x, p, ref),
        "reference": lambda t, x: ref(t),
        "rates": lambda t, x: closed_loop.desired_attitude_rates(t, x, p, ref),
        "derivatives": derivatives,
        "factor+solve": factor_solve,
        "rodas5p step": step,
    }

    print(f"{a.lanes} lanes, one device ({jax.devices()[0].device_kind}), best of {a.repeat}:")
    for name in parts:
        f = variants[name]
        g = jax.jit(jax.vmap(f))
        jax.block_until_ready(g(ts, xs))  # compile
        best = float("inf")
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            jax.block_until_ready(g(ts, xs))
            best = min(best, time.perf_counter() - t0)
        print(f"  {name:<13} {best / a.lanes * 1e9:7.0f} ns per lane", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
