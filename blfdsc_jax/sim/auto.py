"""``dt = "auto"``: batch-synchronous, stiffness-controlled RK4 steps, certified at every check.

The lanes of a batch (one device shard) share one time grid; see :func:`batch_functions`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..model import params as P
from . import certificate, extrema, metrics, record, rk4
from .carry import Carry, field, f_obs, initial
from .config import AUTO_MIN_FRACTION, Program, Timing
from .rk4 import rk4_step


class StepControl(NamedTuple):
    """Step control of ``dt = "auto"``: one time grid per batch (per device shard).

    ``t``, ``n``, ``h_last``, ``h_min`` have shape (1,) per shard; the rest are per lane.
    """

    t: Any  # the batch's time
    n: Any  # steps taken (int32)
    h_last: Any  # the last step taken (the one the next check certifies)
    h_min: Any  # smallest step taken (the clipped last step excluded)
    h_stab: Any  # per lane: largest stable step at the last spectral check (inf if not measured)
    c2_ref: Any  # per lane: cos²θ at the last spectral check
    t_stall: Any  # per lane: when the lane stalled (needed a step < AUTO_MIN_FRACTION dt_max), else inf


def _cos2_theta(x):
    return jnp.cos(x.eta[1]) ** 2


def batch_functions(prog: Program):
    """(init, advance, finalize) of ``dt = "auto"`` on a batch of lanes (leading axis).

    The lanes of a batch share one time grid, so the reference is evaluated once per step as with a
    fixed step.  Before each step the batch takes

        h = min(dt_max, min over live lanes of safety · h_stab · min(1, cos²θ / cos²θ_check)),

    ``h_stab`` being a lane's largest stable RK4 step on the spectrum of ∂f/∂x at the last check
    (:func:`rk4.max_stable_step`) and the cos²θ ratio the attitude loop's stiffness
    K_η/(I cos²θ) growing since (never credited when it falls; the next check does that); the last
    step lands on the horizon.  Every check certifies, lane by lane, the step just taken and the one
    about to be taken.  A lane that would need a step below ``AUTO_MIN_FRACTION · dt_max`` stalls:
    its metrics freeze there, it no longer sets the step and it is ``numerically_unresolved``.
    Dead lanes (events, NaN) never set the step, so they cannot slow or change the others.  The
    step *is* shared: a lane's result depends on its batch-mates at the integrator-error level,
    which is why a sweep groups lanes by the step they need (:func:`blfdsc_jax.study.engine.cell_order`).

    The spectrum is measured at the start of every block of ``B`` steps (t = 0 included); the
    driver runs one more block once the batch has reached the horizon, which certifies the last
    step (:func:`blfdsc_jax.sim.rollout.run_flat`).
    """
    ref = prog.reference
    dtype = jnp.dtype(prog.dtype)
    B = prog.block
    safety = float(prog.safety)
    c = lambda v: jnp.asarray(v, dtype)  # noqa: E731

    certify = jax.vmap(certificate.certify, in_axes=(0, 0, 0, None))  # every lane's spectrum, one step

    def lane_step(x, k1, acc, rec, p, t, h, t1, tm: Timing):
        x1 = rk4_step(field(p, ref), t, x, h, k1)
        k1n, obs = f_obs(p, ref)(t1, x1)
        folded = acc.alive & obs.finite & (h > 0)
        acc = metrics.update(acc, obs, x1, t1, 0.75 * tm.horizon, p.gains.k_theta)
        rec = record.take(rec, t1, x1, tm.record_every, tm.horizon, acc.alive & (h > 0))
        return x1, k1n, acc, rec, (t1, *extrema.objective(obs), folded)

    def stab(lam, ok):
        return jnp.where(ok, jax.vmap(rk4.max_stable_step)(lam), c(jnp.inf))

    def plan(ctl, acc, x, tm: Timing):
        """(h, stalled lanes) for the next step of the batch."""
        want = safety * ctl.h_stab * jnp.minimum(1.0, _cos2_theta(x) / ctl.c2_ref)
        live = acc.alive & ~jnp.isfinite(ctl.t_stall)
        stall = live & ~(want >= tm.dt * AUTO_MIN_FRACTION)  # also catches a NaN plan
        h = jnp.minimum(tm.dt, jnp.min(jnp.where(live & ~stall, want, c(jnp.inf))))
        return h, stall

    def init(p: P.Params, tm: Timing) -> Carry:
        x0, k1, acc, rec = jax.vmap(lambda p: initial(p, ref, dtype, 0.75 * tm.horizon, prog.n_record, tm.n_record))(p)
        n_lanes = acc.alive.shape[0]
        ctl = StepControl(t=jnp.zeros((1,), dtype), n=jnp.zeros((1,), jnp.int32), h_last=jnp.zeros((1,), dtype),
                          h_min=jnp.full((1,), jnp.inf, dtype), h_stab=jnp.full((n_lanes,), jnp.inf, dtype),
                          c2_ref=_cos2_theta(x0), t_stall=jnp.full((n_lanes,), jnp.inf, dtype))
        return Carry(x0, k1, acc, rec, ctl)

    def advance(carry: Carry, p: P.Params, tm: Timing, b_start, b_stop) -> Carry:
        T = tm.horizon

        def step(cr, _):
            x, k1, acc, rec, ctl = cr
            t = ctl.t[0]
            want, stall = plan(ctl, acc, x, tm)
            moving = t < T
            last = t + want * (1.0 + 1e-9) >= T  # a sliver below 1e-9 steps joins the last step
            # past the horizon h = 0: x + 0·k = x, the same k1 and a zero-weight, repeated sample,
            # so the rest of the block changes nothing (cheaper than selecting the old carry)
            h = jnp.where(moving, jnp.where(last, T - t, want), 0.0)
            t1 = jnp.where(moving & last, T, t + h)
            acc = acc._replace(alive=acc.alive & ~stall)
            x, k1, acc, rec, ys = jax.vmap(lane_step, in_axes=(0, 0, 0, 0, 0, None, None, None, None))(
                x, k1, acc, rec, p, t, h, t1, tm)
            ctl = ctl._replace(
                t=t1[None], n=ctl.n + moving.astype(jnp.int32),
                h_last=jnp.where(moving & ~last, h, ctl.h_last[0])[None],  # the clipped last step is not a plan
                h_min=jnp.where(moving & ~last, jnp.minimum(ctl.h_min[0], h), ctl.h_min[0])[None],
                t_stall=jnp.where(stall, t, ctl.t_stall))
            return (x, k1, acc, rec, ctl), ys

        def steps(cr: Carry) -> Carry:
            (x, k1, acc, rec, ctl), (ts, phis, dens, folded) = jax.lax.scan(step, tuple(cr), None, length=B,
                                                                            unroll=min(prog.unroll, B))
            # the block's samples located at once, lane by lane (extrema.add: vectorised over the block)
            acc = jax.vmap(lambda a, t_, f_, d_, v_: metrics.locate(a, t_, f_, d_, v_, defer=False),
                           in_axes=(0, 1, 1, 1, 1))(acc, ts, phis, dens, folded)
            return Carry(x, k1, acc, rec, ctl)

        def block(b, cr: Carry) -> Carry:
            ctl, acc, x = cr.ctl, cr.acc, cr.x
            t = ctl.t[0]
            lam, ok = jax.vmap(lambda a, p, xx: certificate.spectrum(a, field(p, ref), t, xx))(acc, p, x)
            ctl = ctl._replace(h_stab=jnp.where(ok, stab(lam, ok), ctl.h_stab),
                               c2_ref=jnp.where(ok, _cos2_theta(x), ctl.c2_ref))
            h_next, _ = plan(ctl, acc, x, tm)
            # the step that led here and the one about to be taken, on this spectrum
            acc = certify(certify(acc, lam, ok & (ctl.h_last[0] > 0), ctl.h_last[0]), lam, ok & (t < T), h_next)
            cr = Carry(x, cr.k1, acc, cr.rec, ctl)
            # t is one number per device shard (never batched), so this is a real branch
            return jax.lax.cond(t < T, steps, lambda cr: cr, cr)

        return jax.lax.fori_loop(b_start, b_stop, block, carry)

    def finalize(carry: Carry, p: P.Params, tm: Timing):
        ctl = carry.ctl
        n_lanes = ctl.h_stab.shape[0]
        per_lane = lambda v: jnp.broadcast_to(v[0], (n_lanes,))  # noqa: E731
        h_min = jnp.where(jnp.isfinite(ctl.h_min), ctl.h_min, ctl.t)  # a one-step run
        fin = jax.vmap(lambda acc, p, n, h, stalled: metrics.finalize(acc, p, ref, n, h, stalled))
        return fin(carry.acc, p, per_lane(ctl.n), per_lane(h_min), jnp.isfinite(ctl.t_stall)), carry.rec

    return init, advance, finalize
