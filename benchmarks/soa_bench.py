"""A/B benchmark of the batched closed-loop step: a base git revision against the working tree.

Both versions are imported into the same process (the base one as the package ``blfdsc_base``,
extracted with ``git archive``), and their timings are interleaved, so that other load on the
machine affects both alike.  Measures, per version:

* HLO op counts of ``jit(vmap(closed_loop.vector_field))`` over B lanes at a shared traced t
  (instructions of every computation, fused ones included: sine, cosine, fusion, ...);
* agreement of the vector fields (max relative difference over random states);
* ``rk4``: B lanes × N RK4 steps (``rk4_step`` in ``lax.scan`` under ``jit(vmap)``),
  compiled apart, best of ``--repeat``, interleaved A/B;
* ``rollout``: the full ``rollout(..., horizon)`` at batch B: the first call (compile + run) and
  later calls (run only), interleaved A/B.

The package's modules are looked up in either layout (``submodule``): the current one
(``model/params.py``, ``model/closed_loop.py``, ``sim/rk4.py``) first, then the flat one of
revisions before the layout change (``params.py``, ``closed_loop.py``, ``integrate.py``), so the
base may be any revision.

    python benchmarks/soa_bench.py --base c85da6f [--lanes 1024] [--steps 1000] [--rollout-horizon 0.1]
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time

if __name__ == "__main__" and not __package__:  # run as a script: the package from the repository root
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from benchmarks.harness import REPO as ROOT  # noqa: E402
from benchmarks.hlo import evals_per_lane as per_lane, op_counts  # noqa: E402

OPS = ("sine", "cosine", "tanh", "exponential", "cosh", "divide", "sqrt", "atan2", "fusion", "transpose", "copy",
       "concatenate", "slice", "broadcast")

LAYOUT = {  # module -> its path in the package: the current layout first, then the flat one of older revisions
    "params": ("model.params", "params"),
    "closed_loop": ("model.closed_loop", "closed_loop"),
    "integrate": ("sim.rk4", "integrate"),  # rk4_step
}


def submodule(pkg, name):
    """``pkg``'s module ``name`` (a LAYOUT key) in whichever layout ``pkg`` has."""
    for path in LAYOUT[name]:
        full = f"{pkg.__name__}.{path}"
        try:
            return importlib.import_module(full)
        except ModuleNotFoundError as e:
            if not (e.name == full or full.startswith(f"{e.name}.")):
                raise  # the module exists but something it imports does not
    raise ModuleNotFoundError(f"{pkg.__name__} has none of {', '.join(LAYOUT[name])}")


def load_base(ref: str):
    tmp = tempfile.mkdtemp(prefix="blfdsc_base_")
    archive = subprocess.run(["git", "-C", ROOT, "archive", ref, "blfdsc_jax"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
    os.rename(os.path.join(tmp, "blfdsc_jax"), os.path.join(tmp, "blfdsc_base"))
    sys.path.insert(0, tmp)
    return importlib.import_module("blfdsc_base")


def load_new():
    sys.path.insert(0, ROOT)
    mod = importlib.import_module("blfdsc_jax")
    assert os.path.dirname(mod.__file__).startswith(ROOT), mod.__file__
    return mod


def lane_params(pkg, B):
    P = submodule(pkg, "params")
    return P.to_params(P.broadcast(P.resolve({"k_zeta": np.linspace(2, 12, B)}, preset="paper")))


def count_ops(text):
    # count instructions in every computation (fused ones included): "= f64[...] sine(" etc.
    return op_counts(text, OPS)


def vf_fn(pkg, ref):
    CL = submodule(pkg, "closed_loop")
    return lambda t, x, p: CL.vector_field(t, x, p, ref)


def random_states(pkg, B, seed=0):
    import jax.numpy as jnp

    CL = submodule(pkg, "closed_loop")
    rng = np.random.default_rng(seed)
    scales = (1.0, 1.0, 0.3, 0.4, 1.0, 0.4, 1.0)
    x = CL.State(*(jnp.asarray(rng.normal(size=(B, 3)) * s) for s in scales))
    t = jnp.asarray(rng.uniform(0, 5, size=B))
    return t, x


def hlo_counts(pkg, B, form="arrays"):
    import jax

    ref = pkg.get_reference("involute")
    f = vf_fn(pkg, ref)
    t, x = random_states(pkg, B)
    p = lane_params(pkg, B)
    if form == "vec3":
        CL = submodule(pkg, "closed_loop")
        x = jax.vmap(CL.as_vec3)(x)
    # t shared by the lanes (as in the runner and the RK4 scan): the reference is evaluated once
    txt = jax.jit(jax.vmap(f, in_axes=(None, 0, 0))).lower(t[0], x, p).compile().as_text()
    return count_ops(txt), per_lane(txt, B)


def vf_agreement(base, new, B=4096):
    import jax

    ref_b, ref_n = base.get_reference("involute"), new.get_reference("involute")
    tb, xb = random_states(base, B, seed=1)
    tn, xn = random_states(new, B, seed=1)
    db = jax.jit(jax.vmap(vf_fn(base, ref_b)))(tb, xb, lane_params(base, B))
    dn = jax.jit(jax.vmap(vf_fn(new, ref_n)))(tn, xn, lane_params(new, B))
    worst = 0.0
    for a, b in zip(db, dn):
        a, b = np.asarray(a), np.asarray(b)
        # relative to each lane's largest component of the same vector (entries can cancel to ~0)
        scale = np.max(np.abs(a), axis=-1, keepdims=True) + 1e-300
        worst = max(worst, float(np.max(np.abs(a - b) / scale)))
    return worst


def rk4_runner(pkg, B, n_steps, dt, carry="arrays"):
    """``carry``: "arrays" (the public State of (3,) arrays) or "vec3" (21 scalars, where supported)."""
    import jax
    import jax.numpy as jnp

    integ = submodule(pkg, "integrate")
    CL = submodule(pkg, "closed_loop")
    ref = pkg.get_reference("involute")
    p = lane_params(pkg, B)
    vec3 = carry == "vec3" and hasattr(CL, "as_vec3")

    def lane(p):
        f = lambda t, x: CL.vector_field(t, x, p, ref)  # noqa: E731
        x0 = CL.initial_state(p, ref)
        if vec3:
            x0 = CL.as_vec3(x0)

        def step(x, k):
            return integ.rk4_step(f, k * dt, x, jnp.asarray(dt)), None

        x = jax.lax.scan(step, x0, jnp.arange(n_steps, dtype=jnp.float64))[0]
        return CL.as_arrays(x) if vec3 else x

    fn = jax.jit(jax.vmap(lane)).lower(p).compile()

    def run():
        t0 = time.perf_counter()
        jax.block_until_ready(fn(p))
        return time.perf_counter() - t0

    run.compiled = fn
    return run, fn(p)


def rollout_call(pkg, B, horizon):
    p = {"k_zeta": np.linspace(2, 12, B)}

    def run():
        t0 = time.perf_counter()
        r = pkg.rollout(p, preset="paper", horizon=horizon)
        return time.perf_counter() - t0, r

    return run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="HEAD", help="git revision to compare the working tree against")
    ap.add_argument("--lanes", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dt", type=float, default=2.5e-5)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved A/B rounds")
    ap.add_argument("--new-carry", default="arrays,vec3", help="RK4 carry forms to time for the new version")
    ap.add_argument("--rollout-horizon", type=float, default=0.1)
    ap.add_argument("--rollout-repeat", type=int, default=2)
    ap.add_argument("--skip", default="", help="comma list of: hlo,agree,rk4,rollout")
    a = ap.parse_args()
    skip = set(filter(None, a.skip.split(",")))

    base = load_base(a.base)
    new = load_new()
    import jax

    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, base={a.base}, new=working tree ({ROOT})")
    B = a.lanes
    if "hlo" not in skip:
        (cb, lb), (cn, ln) = hlo_counts(base, B), hlo_counts(new, B)
        cv, lv = hlo_counts(new, B, "vec3") if hasattr(submodule(new, "closed_loop"), "as_vec3") \
            else (cn, ln)
        print("HLO instructions of jit(vmap(vector_field)), fused computations included "
              "(new: State of (3,) arrays in and out / Vec3 State):")
        print("  " + " ".join(f"{k:>11s}" for k in ("", "base", "new", "new vec3")))
        for k in OPS:
            print(f"  {k:>11s} {cb[k]:11d} {cn[k]:11d} {cv[k]:11d}")
        print("  evaluations per lane (elements computed / B; a lane-independent op counts 1/B):")
        for k in lb:
            print(f"  {k:>11s} {lb[k]:11.2f} {ln[k]:11.2f} {lv[k]:11.2f}")
    if "agree" not in skip:
        print(f"vector field max relative difference (4096 random states): {vf_agreement(base, new):.3e}")
    if "rk4" not in skip:
        t0 = time.perf_counter()
        run_b, xb = rk4_runner(base, B, a.steps, a.dt)
        tcb = time.perf_counter() - t0
        news = {}
        for carry in a.new_carry.split(","):
            t0 = time.perf_counter()
            run_n, xn = rk4_runner(new, B, a.steps, a.dt, carry)
            tcn = time.perf_counter() - t0
            diff = max(float(np.max(np.abs(np.asarray(u) - np.asarray(v)) / (np.max(np.abs(np.asarray(u))) + 1e-300)))
                       for u, v in zip(xb, xn))
            print(f"rk4 scan: compile base {tcb:.2f} s, new ({carry} carry) {tcn:.2f} s; "
                  f"final-state max rel diff {diff:.2e}")
            if carry == a.new_carry.split(",")[-1] and "hlo" not in skip:
                tb_, tn_ = run_b.compiled.as_text(), run_n.compiled.as_text()
                sb, sn = count_ops(tb_), count_ops(tn_)
                pb, pn = per_lane(tb_, B), per_lane(tn_, B)
                print("    compiled scan (one RK4 step = 4 evaluations), base / new " + carry + ": instructions "
                      + ", ".join(f"{k} {sb[k]}/{sn[k]}" for k in ("sine", "cosine", "tanh", "exponential", "divide",
                                                                     "fusion", "transpose", "copy", "concatenate"))
                      + "; per lane " + ", ".join(f"{k} {pb[k]:.1f}/{pn[k]:.1f}" for k in pb))
            news[carry] = (run_n, [])
        tb = []
        for _ in range(a.rounds):
            tb.append(min(run_b() for _ in range(a.repeat)))
            for run_n, tn in news.values():
                tn.append(min(run_n() for _ in range(a.repeat)))
        per = 1e6 / (B * a.steps)
        mb = np.median(tb) * per
        print(f"rk4 scan B={B} x {a.steps} steps: base {mb:.3f} us/lane-step  (rounds {[round(x * per, 3) for x in tb]})")
        for carry, (_, tn) in news.items():
            mn = np.median(tn) * per
            print(f"    new, {carry} carry: {mn:.3f} us/lane-step, speed-up {mb / mn:.2f}x  "
                  f"(rounds {[round(x * per, 3) for x in tn]})")
    if "rollout" not in skip:
        rb, rn = rollout_call(base, B, a.rollout_horizon), rollout_call(new, B, a.rollout_horizon)
        fb, resb = rb()
        fn_, resn = rn()
        sb, sn = [], []
        for _ in range(a.rollout_repeat):
            sb.append(rb()[0])
            sn.append(rn()[0])
        steps = int(resb.config.n_steps)
        per = 1e6 / (B * steps)
        mb, mn = np.median(sb), np.median(sn)
        print(f"rollout B={B} horizon {a.rollout_horizon} ({steps} steps): base {mb:.2f} s = {mb * per:.3f} us/lane-step, "
              f"new {mn:.2f} s = {mn * per:.3f} us/lane-step, speed-up {mb / mn:.2f}x  (base {np.round(sb, 2)}, "
              f"new {np.round(sn, 2)})")
        print(f"rollout compile (first call - median later): base {fb - mb:.2f} s, new {fn_ - mn:.2f} s")
        print("rollout rk4_excess (round-off level, compared absolutely): max |base - new| = "
              f"{np.nanmax(np.abs(resb['rk4_excess'] - resn['rk4_excess'])):.1e}")
        worst = 0.0
        for k in resb:
            if k == "rk4_excess":
                continue
            u, v = np.asarray(resb[k], float), np.asarray(resn[k], float)
            ok = np.isfinite(u) & np.isfinite(v)
            if not np.array_equal(np.isfinite(u), np.isfinite(v)):
                print(f"  finiteness differs in {k}")
            if not ok.any():
                continue
            if u.ndim == 2:  # a (3,) vector per lane: relative to the lane's largest component
                scale = np.max(np.abs(np.where(ok, u, 0.0)), axis=1, keepdims=True) + 1e-300
                d = np.max(np.where(ok, np.abs(u - v) / scale, 0.0))
            else:
                d = np.max(np.abs(u[ok] - v[ok]) / (np.abs(u[ok]) + 1e-300))
            if d > worst:
                worst, wk = d, k
        print(f"rollout metrics max rel diff (vectors relative to their largest component): {worst:.2e}"
              + (f" ({wk})" if worst > 0 else ""))
        print(f"rollout status codes identical: {bool(np.array_equal(resb['status'], resn['status']))}")


if __name__ == "__main__":
    main()
