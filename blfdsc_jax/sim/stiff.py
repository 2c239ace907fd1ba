"""The stiff scheme: an L-stable Rosenbrock method, per-lane adaptive (or fixed) steps, metrics
sampled from its dense output on a fixed time grid.

Why it exists: RK4 is stability-bound on this loop (the attitude mode ≈ −K_η/(I_xx cos²θ), the
DSC filter's poles at the roots of τ₁s² + τ₂s + α_τ), 122,000-400,000 steps per 10-s paper
rollout.  An L-stable method has no stability bound (R(∞) = 0: the stiff modes are damped in one
step, whatever hλ), so its steps are set by accuracy alone: hundreds to a few thousand.

Each lane steps on its own (its result does not depend on its batch-mates beyond round-off):

* a step (:func:`blfdsc_jax.sim.rosenbrock.step`) takes the Jacobian and ∂f/∂t of the closed loop
  in one forward-mode pass (22 tangents), factors W = I/(hγ) − J by the reduced elimination of
  :mod:`.linsolve`, and returns its embedded error estimate;
* adaptive (``dt = "auto"``): the step is accepted when Hairer's RMS norm of the error estimate
  (``rtol``, ``atol``) is ≤ 1, the next one proposed by Gustafsson's predictive controller, capped
  by ``dt_max``; a non-finite step is rejected and the step cut by 5; fixed (``dt`` a number): every
  step is taken, and its error norm is still measured;
* the metrics are sampled on the grid t_j = min(j · sample_dt, horizon), whatever the steps: the
  samples inside an accepted step are taken from its dense output (order 3 or 4), so the sups,
  infs, the RMS error and the event times do not depend on where large steps fall; they are
  evaluated :data:`SAMPLE_SLOTS` at a time (one vectorised pass) and folded in time order, and
  they never change the steps;
* the certificate: every accepted step within tolerance (``err_max`` ≤ 1, which a fixed step may
  fail), the step never below its floor (``stalled``), no non-finite state accepted; a lane that
  needs a step below the floor is ``numerically_unresolved``, unless its filter (11) is escaping
  (|e_f| ≥ 4 there: the controller's finite-time blow-up, which no step can follow).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..model import closed_loop, params as P
from . import extrema, linsolve, metrics, record, rosenbrock
from .carry import Carry, f_obs, field, initial
from .config import Program, Timing
from .tableaus import TABLEAUS

H_FLOOR = 1e-10
"""A step below this fraction of the horizon means the lane cannot be resolved (``stalled``)."""
H_START = 1e-4
"""First step tried by the adaptive controller (s; at most dt_max): it grows ×6 per step at most."""
SAMPLE_SLOTS = 8
"""Metric grid points sampled together from one step's dense output, in one vectorised pass (a
step covering more loops over further passes).  Measured on the paper case (512 lanes, 10 s, rtol
1e-6, one device): 35 ms per rollout sampling one point per while-loop iteration, 16-17 ms with 8
slots (4 slots: about the same; the vmapped lanes all run as many passes as the lane with the
most samples needs, so the passes, not the evaluations, were the cost).  Capping the step at
7·sample_dt so that one pass always suffices was 13-15 ms at sample_dt 1e-3 but 2.3× slower at
1e-4, and it would make the steps depend on the sampling: not done."""
ERR_TOL = 1.0 + 1e-9
"""An accepted step's error norm may exceed 1 by round-off only (the certificate of a fixed step)."""


class StiffControl(NamedTuple):
    """Per-lane step control."""

    t: Any  # the lane's time
    h: Any  # the step to try next
    h_acc: Any  # last accepted step (for the predictive controller), 0 before the first
    e_acc: Any  # its error norm, max(err, 1e-2)
    rejected: Any  # the last attempt was rejected (cap the next step by it)
    j: Any  # int32: the next metric sample index
    n_acc: Any  # int32: accepted steps
    n_rej: Any  # int32: rejected attempts
    h_min: Any  # smallest accepted step (the clipped last step excluded)
    err_max: Any  # largest error norm of an accepted step
    t_stall: Any  # when the lane needed a step below the floor, else inf
    prev_t: Any  # the last accepted step's start, step and dense output (State, tuple of States):
    prev_h: Any  # a bracket of the located extrema (extrema.py) may begin in it
    prev_x: Any
    prev_dense: Any


def _finite(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    ok = jnp.isfinite(leaves[0])
    for a in leaves[1:]:
        ok = ok & jnp.isfinite(a)
    return ok


class _Frozen:
    """The reference at one time t₀, evaluated once: its value, and its derivative along a time
    tangent from a single jvp of the real reference.  The 22 tangents of :func:`derivatives` then
    carry ∂/∂t through the reference as one multiply each, instead of re-evaluating its
    trigonometry and nested jvps 22 times (measured: ~15% of a step on the involute)."""

    def __init__(self, ref, t0):
        one = jnp.ones_like(t0)
        vals, rates = jax.jvp(ref, (t0,), (one,))

        @jax.custom_jvp
        def at(s):
            return vals

        @at.defjvp
        def _at_jvp(primals, tangents):
            (ds,) = tangents
            return vals, jax.tree_util.tree_map(lambda r: r * ds, rates)

        self._at = at

    def __call__(self, t):
        return self._at(t)


def derivatives(p, ref, t, x):
    """f(t, x), J = ∂f/∂x (21 × 21) and ∂f/∂t at one (t, x): one forward pass with 22 tangents."""
    flat, unravel = ravel_pytree(x)
    n = flat.shape[0]
    frozen = _Frozen(ref, t)

    def f(tt, y):
        return ravel_pytree(closed_loop.vector_field(tt, unravel(y), p, frozen))[0]

    basis_t = jnp.zeros((n + 1,), flat.dtype).at[0].set(1.0)
    basis_x = jnp.concatenate([jnp.zeros((1, n), flat.dtype), jnp.eye(n, dtype=flat.dtype)])
    f0, cols = jax.vmap(lambda dt_, dx: jax.jvp(f, (t, flat), (dt_, dx)), out_axes=(None, 0))(basis_t, basis_x)
    return unravel(f0), cols[1:].T, unravel(cols[0])


@functools.lru_cache(maxsize=16)
def elimination_plan(ref, dtype: str) -> linsolve.Plan:
    """The reduced elimination's plan for the closed loop with this reference: from the structural
    sparsity of its Jacobian (:func:`blfdsc_jax.sim.linsolve.jacobian_pattern`, parameter-free)."""
    p = P.to_params(P.broadcast(P.resolve({}, preset="paper")), dtype=jnp.dtype(dtype))
    x = closed_loop.as_vec3(closed_loop.initial_state(p, ref))
    pattern = linsolve.jacobian_pattern(lambda t, xx: closed_loop.vector_field(t, xx, p, ref),
                                        jnp.asarray(0.0, dtype), x)
    return linsolve.plan(pattern)


def lane_functions(prog: Program):
    """(init, attempt, finalize) of one lane; :func:`batch_functions` runs the attempts."""
    ref = prog.reference
    dtype = jnp.dtype(prog.dtype)
    tab = TABLEAUS[prog.scheme]
    lu_plan = elimination_plan(ref, prog.dtype)
    order = tab.embedded_order

    def grid(j, tm: Timing):
        return jnp.minimum(j.astype(dtype) * tm.sample_dt, tm.horizon)

    def init(p: P.Params, tm: Timing) -> Carry:
        x0, _, acc, rec = initial(p, ref, dtype, 0.75 * tm.horizon, prog.n_record, tm.n_record)
        c = lambda v: jnp.asarray(v, dtype)  # noqa: E731
        h0 = jnp.where(tm.adaptive, jnp.minimum(tm.dt, H_START), tm.dt)
        ctl = StiffControl(t=c(0.0), h=h0, h_acc=c(0.0), e_acc=c(1.0), rejected=jnp.asarray(False),
                           j=jnp.asarray(1, jnp.int32), n_acc=jnp.asarray(0, jnp.int32),
                           n_rej=jnp.asarray(0, jnp.int32), h_min=c(jnp.inf), err_max=c(-jnp.inf), t_stall=c(jnp.inf),
                           prev_t=c(0.0), prev_h=c(1.0), prev_x=x0,
                           prev_dense=tuple(jax.tree_util.tree_map(jnp.zeros_like, x0) for _ in tab.H))
        return Carry(x0, None, acc, rec, ctl)

    def sample(x0, y, dense, t, h, t1, accept, acc, rec, j, p, tm: Timing, refine):
        """Fold the grid samples in (t, t1] into the metrics, from an accepted step's dense output:
        :data:`SAMPLE_SLOTS` grid points at a time, their states and observations computed together
        (one vectorised evaluation of the hierarchy), then folded in time order; a step that covers
        more grid points (a fixed step longer than the slots) loops over further slots."""
        observe = f_obs(p, ref)
        slots = jnp.arange(SAMPLE_SLOTS, dtype=jnp.int32)

        def cond(c):
            j, acc, _ = c
            return accept & acc.alive & (j <= tm.n_samples) & (grid(j, tm) <= t1)

        def body(c):
            j, acc, rec = c
            js = j + slots
            tjs = grid(js, tm)
            due = (js <= tm.n_samples) & (tjs <= t1)  # a prefix of the slots: the grid is increasing
            xs = jax.vmap(lambda tj: rosenbrock.interpolate(tab, dense, x0, y, (tj - t) / h))(tjs)
            obs = jax.vmap(lambda tj, xj: observe(tj, xj)[1])(tjs, xs)

            def fold(c, k):
                acc, rec = c
                take = due[k] & acc.alive  # stop at the first event, as one sample at a time would
                xk = jax.tree_util.tree_map(lambda a: a[k], xs)
                ok = jax.tree_util.tree_map(lambda a: a[k], obs)
                new = metrics.update(acc, ok, xk, tjs[k], 0.75 * tm.horizon, p.gains.k_theta)
                acc = jax.tree_util.tree_map(lambda a, b: jnp.where(take, a, b), new, acc)
                rec = record.take(rec, tjs[k], xk, tm.record_every, tm.horizon, take & acc.alive)
                return (acc, rec), take

            (acc, rec), took = jax.lax.scan(fold, (acc, rec), slots)
            phis, dens = extrema.objective(obs)
            acc = refine(metrics.locate(acc, tjs, phis, dens, took & obs.finite, defer=True))
            return j + jnp.sum(took, dtype=jnp.int32), acc, rec

        return jax.lax.while_loop(cond, body, (j, acc, rec))

    def refiner(x0, y, dense, ctl, h, p, tm: Timing):
        """acc -> acc with every pending bracket of the located extrema refined on the dense output
        of this step or the one before (:func:`blfdsc_jax.sim.extrema.refine`): after each pass
        of samples, so that a pass's brackets are refined before the next pass's replace them."""
        observe = f_obs(p, ref)

        def evaluate(tv):
            here = tv >= ctl.t  # this step's dense output, or the one before: choose, then interpolate once
            pick = lambda a, b: jax.tree_util.tree_map(lambda u, v: jnp.where(here, u, v), a, b)  # noqa: E731
            start, end, d = pick(x0, ctl.prev_x), pick(y, x0), pick(dense, ctl.prev_dense)
            t_s, h_s = jnp.where(here, ctl.t, ctl.prev_t), jnp.where(here, h, ctl.prev_h)
            xv = rosenbrock.interpolate(tab, d, start, end, jnp.clip((tv - t_s) / h_s, 0.0, 1.0))
            return extrema.objective(observe(tv, xv)[1])

        return lambda acc: acc._replace(loc=extrema.refine(acc.loc, evaluate, H_FLOOR * tm.horizon))

    def step_end(y, t1, acc, p, tm: Timing, refine):
        """An accepted step's end is a point of the metrics too, so that a bracket of three
        consecutive points of the located extrema never spans more than two steps."""
        obs1 = f_obs(p, ref)(t1, y)[1]
        folded = acc.alive & obs1.finite
        acc = metrics.update(acc, obs1, y, t1, 0.75 * tm.horizon, p.gains.k_theta)
        phi, den = extrema.objective(obs1)
        return refine(metrics.locate(acc, t1[None], phi[None], den[None], folded[None], defer=True))

    def attempt(c: Carry, p: P.Params, tm: Timing) -> Carry:
        x, acc, rec, ctl = c.x, c.acc, c.rec, c.ctl
        T = tm.horizon
        active = acc.alive & (ctl.t < T) & ~jnp.isfinite(ctl.t_stall)
        h = jnp.minimum(ctl.h, tm.dt)
        last = ctl.t + h * (1.0 + 1e-9) >= T  # a sliver below 1e-9 steps joins the last step
        h = jnp.where(last, T - ctl.t, h)
        h = jnp.where(active, h, tm.dt)  # an idle lane computes a harmless step and keeps nothing
        f0, J, ft = derivatives(p, ref, ctl.t, x)
        # sensitivities (sensitivity.py) see a W-method with the Jacobian held: the tangent of J
        # would be second derivatives, and tracing them made the program too large to compile in 9 GB
        J, ft = jax.lax.stop_gradient((J, ft))
        solve = linsolve.solver(J, 1.0 / (h * tab.gamma), lu_plan)
        y, err, dense = rosenbrock.step(tab, field(p, ref), ctl.t, x, h, ft, solve, f0=f0)
        en = jax.lax.stop_gradient(rosenbrock.error_norm(err, x, y, tm.rtol, tm.atol))  # steps held
        ok = _finite(y) & jnp.isfinite(en)
        adaptive = tm.adaptive  # traced: fixed and adaptive steps are one program
        accept = active & ok & ((en <= 1.0) | ~adaptive)
        t1 = jnp.where(last, T, ctl.t + h)
        refine = refiner(x, y, dense, ctl, h, p, tm)
        j, acc, rec = sample(x, y, dense, ctl.t, h, t1, accept, acc, rec, ctl.j, p, tm, refine)
        keep = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(accept, a, b), new, old)  # noqa: E731
        acc = keep(step_end(y, t1, acc, p, tm, refine), acc)
        pred = accept & (ctl.h_acc > 0)
        h_new = rosenbrock.propose(h, en, order, jnp.where(pred, ctl.h_acc, h), jnp.where(pred, ctl.e_acc, en))
        h_new = jnp.where(accept & ctl.rejected, jnp.minimum(h_new, h), h_new)
        h_new = jnp.where(ok, h_new, 0.2 * h)
        h_new = jnp.where(adaptive, h_new, tm.dt)
        stall = active & jnp.where(adaptive, h_new < H_FLOOR * T, ~ok)
        # a lane whose filter (11) is blowing up cannot be followed by any step: that is the escape
        e_f = jnp.maximum(jnp.maximum(jnp.abs(x.e_f[0]), jnp.abs(x.e_f[1])), jnp.abs(x.e_f[2]))
        escape = stall & (e_f >= metrics.ESCAPE_NEAR_E_F)
        acc = acc._replace(alive=acc.alive & ~stall, t_escape=jnp.where(escape, ctl.t, acc.t_escape))
        ctl = StiffControl(
            t=jnp.where(accept, t1, ctl.t),
            h=jnp.where(active, h_new, ctl.h),
            h_acc=jnp.where(accept, h, ctl.h_acc),
            e_acc=jnp.where(accept, jnp.maximum(en, 1e-2), ctl.e_acc),
            rejected=jnp.where(active, ~accept, ctl.rejected),
            j=jnp.where(accept, j, ctl.j),
            n_acc=ctl.n_acc + accept.astype(jnp.int32),
            n_rej=ctl.n_rej + (active & ~accept).astype(jnp.int32),
            h_min=jnp.where(accept & ~last, jnp.minimum(ctl.h_min, h), ctl.h_min),
            err_max=jnp.where(accept, jnp.maximum(ctl.err_max, en), ctl.err_max),
            t_stall=jnp.where(stall & ~escape, ctl.t, ctl.t_stall),
            prev_t=jnp.where(accept, ctl.t, ctl.prev_t),
            prev_h=jnp.where(accept, h, ctl.prev_h),
            prev_x=keep(x, ctl.prev_x),
            prev_dense=keep(dense, ctl.prev_dense),
        )
        return Carry(keep(y, x), None, acc, rec, ctl)

    def finalize(carry: Carry, p: P.Params, tm: Timing):
        ctl = carry.ctl
        unfinished = carry.acc.alive & (ctl.t < tm.horizon)  # the driver's attempt budget ran out
        stalled = jnp.isfinite(ctl.t_stall) | unfinished
        h_min = jnp.where(jnp.isfinite(ctl.h_min), ctl.h_min, ctl.t)  # a one-step run
        certified = ctl.err_max <= ERR_TOL
        out = metrics.finalize(carry.acc, p, ref, ctl.n_acc, h_min, stalled, certified=certified,
                               int_tol=tm.atol + tm.rtol)
        out["err_max"] = ctl.err_max
        out["n_rejected"] = ctl.n_rej
        out["rk4_excess"] = out["rk4_stiffness_ratio"] = jnp.asarray(jnp.nan, dtype)  # no RK4 here
        return out, carry.rec

    return init, attempt, finalize


def batch_functions(prog: Program):
    """(init, advance, finalize) on a batch of lanes: ``advance`` runs blocks of ``block`` step
    attempts, each lane on its own, and skips an attempt altogether once every lane of the batch
    (device shard) is done, so a batch's slowest lane does not make the others compute idle steps."""
    init, attempt, finalize = lane_functions(prog)
    v_attempt = jax.vmap(attempt, in_axes=(0, 0, None))

    def advance(carry: Carry, p: P.Params, tm: Timing, b_start, b_stop) -> Carry:
        def one(c, _):
            busy = ~jnp.all(finished(c, tm.horizon))  # one number per batch: a real branch
            return jax.lax.cond(busy, lambda c: v_attempt(c, p, tm), lambda c: c, c), None

        def block(b, c):
            return jax.lax.scan(one, c, None, length=prog.block, unroll=min(prog.unroll, prog.block))[0]

        return jax.lax.fori_loop(b_start, b_stop, block, carry)

    return jax.vmap(init, in_axes=(0, None)), advance, jax.vmap(finalize, in_axes=(0, 0, None))


def finished(carry: Carry, horizon) -> Any:
    """Per lane: nothing left to do (at the horizon, dead at an event, or stalled)."""
    ctl = carry.ctl
    return (ctl.t >= horizon) | ~carry.acc.alive | jnp.isfinite(ctl.t_stall)


def finished_on_host(carry: Carry, horizon) -> np.ndarray:
    """:func:`finished` in NumPy on the three arrays it reads (the driver's check between segments:
    no eager JAX op, each of which would compile a program of its own)."""
    t, alive, t_stall = (np.asarray(a) for a in (carry.ctl.t, carry.acc.alive, carry.ctl.t_stall))
    return (t >= horizon) | ~alive | np.isfinite(t_stall)
