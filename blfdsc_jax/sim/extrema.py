"""Located extrema: every sup / inf a run reports is the extremum of a continuous-time signal,
located around its sampled candidates, with a measure of how well it was located.

Twelve constants (:data:`NAMES`) are tracked.  Each is maximised through a smooth *objective* φ
from which its value is a monotone function (:func:`values`):

* a sup of a norm or an absolute value (c = sup ‖T_d‖ (28), S_x, S_y (29)-(30), max |θ|,
  max |e_θ|, ε₁ = sup ‖η̈_d‖, ε₂ = sup ‖η̇_d‖ (52)-(53), sup ‖η̃‖, sup |z̈_d| (16)): φ = value²,
  smooth where the norm is not (at zero);
* the infimum L_z = inf T_zd (31): φ = −T_zd;
* a sup-ratio R = N/D (δ̂ of the Lemma of Section 5, α̂ of Lemma 1): φ = −1/R² = −(D/N)².  R spikes
  where D nearly vanishes, far narrower than any affordable sample grid, but near such a point
  D is the norm of a smooth vector passing close to zero, so D² and hence φ are close to a
  parabola in t there: a parabola through three samples around the spike finds it from a grid
  much coarser than the spike, where a parabola through R itself would not.

The samples of a run are a stream of points (t_k, φ_k) in time order, folded in blocks
(:func:`add`).  A discrete local maximum (φ_b ≥ φ_a and φ_b ≥ φ_c for three consecutive points
a, b, c) brackets a local maximum of the signal in [t_a, t_c]; :func:`vertex` fits the parabola
through the three points, and the size of the cubic term of Newton's interpolation through the
point before the triple, over the bracket, estimates that vertex's error.  Then

* RK4 (samples at every step, 2.5e-5 s apart by default): a vertex whose error estimate is within
  :data:`LOCATE_TOL` is the located value; one that is not, and could beat the best, marks its
  constant as not located (``miss``): RK4 has no interpolant to refine on;
* the stiff scheme: the same for the smooth constants; a vertex that is not located, and every
  ratio's peak within :data:`RATIO_WINDOW` of the best, is refined on the step's own dense output
  (:func:`refine`): successive parabolic interpolation, with a safeguard that looks at both sides
  of the best point, until two evaluations, one on each side, agree with the parabola's
  prediction to :data:`LOCATE_TOL`, at most :data:`MAX_ITER` evaluations.

A constant's certificate (:func:`certificate`) is its ``gap`` (the located value's error estimate),
its ``miss`` and, for the stiff scheme's ratios, the integration error level at the located point
against the denominator there (:data:`RATIO_INT_TOL`).  The located value is always an evaluated
(or, for RK4, interpolated) value of the run, and never below the largest sample.

Measured on a 512-cell k_ζ × θ(0) sweep of the paper case (10 s) against the stiff scheme at rtol
1e-10 sampled every 5e-5 s: at rtol 1e-7 every certified constant (195 of 497 cells) within 2.1e-4
relative (α̂), the smooth ones within 2e-5; RK4 at 2.5e-5 s (268 of 497 certified) within 8.8e-5;
the sampled sups alone were off by up to 50% (α̂ 2.94 against 5.80 on the paper case at 1-ms
samples).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

NAMES = ("c", "S_x", "S_y", "L_z", "max_abs_pitch", "max_abs_e_theta", "delta_hat", "alpha_hat",
         "eps1", "eps2", "filter_error", "eps_zdd")
"""The located constants, in the order of the objective vector."""
SQ, NEG, RATIO = 0, 1, 2
KINDS = (SQ, SQ, SQ, NEG, SQ, SQ, RATIO, RATIO, SQ, SQ, SQ, SQ)
"""How each objective maps to its value: √φ, −φ, or 1/√(−φ)."""
N = len(NAMES)

LOCATE_TOL = 1e-4
"""A located value's ``gap`` (relative) at most this: the constant is located.  The targets of a
run's constants are 1e-3 relative (2e-3 for the ratios α̂, δ̂, 4e-3 for k_req and the margins,
which go as α̂²): this leaves nine tenths of them to the integration error."""
MAX_ITER = 8
"""Evaluations of one bracket's refinement at most (the stiff scheme).  A bracket is located once
two evaluations, one on each side of its best point, agree with the parabola's prediction."""
RATIO_WINDOW = 4.0
"""The stiff scheme refines a ratio's discrete local maximum whose parabola's estimate is within
this factor of the best value so far (see :func:`add`)."""
RATIO_INT_TOL = 1e-3
"""The stiff scheme's ratio constants (α̂, δ̂) are trusted only where their denominator D at the
located point is large against the integrator's error level: (atol + rtol)/D ≤ this.  Near a
spike R = N/D moves by δD/D under a state error δD: measured on the paper case (α̂ at its spike,
D ≈ 1.5e-4), the located α̂ is off its converged value by 1.2e-2, 1.0e-3 and 9e-5 at rtol 1e-5,
1e-6, 1e-7, about 0.15 (atol + rtol)/D; over the 512-cell sweep of the module's docstring the
actual error of the cells this rule certifies at rtol 1e-7 is at most 2.1e-4.  RK4 (no
tolerance) is not checked this way: its error at 2.5e-5 s is far below its location error."""


class Tracker(NamedTuple):
    """Per lane: the last three points, the best located objective per constant, and (stiff
    scheme) the one pending bracket per constant of the pass of samples being folded."""

    tz: Any  # time of the point before ta (for the vertex's error estimate)
    fz: Any  # (N,) objectives there
    ta: Any  # time of the point before last
    tb: Any  # time of the last point
    fa: Any  # (N,) objectives there
    fb: Any  # (N,)
    db: Any  # (N,) ratio denominators at the last point (inf for the others)
    best: Any  # (N,) best objective located so far (-inf: none)
    gap: Any  # (N,) the located best's gap (relative, in value terms)
    den: Any  # (N,) the ratio denominator at the best (inf for the others)
    pend: Any  # (N,) bool: a bracket waiting for refinement (stiff scheme)
    pt: Any  # (N, 3) its three times
    pf: Any  # (N, 3) its three objectives
    pest: Any  # (N,) its estimate (vertex + |vertex - sample|)
    miss: Any  # (N,) bool: a peak that could beat the best was not located to tolerance
    n_eval: Any  # int32: evaluations the refinement took


def values(phi):
    """The constants' values from their objectives (−inf objective: −inf, or +inf for L_z)."""
    kinds = jnp.asarray(KINDS)
    none = jnp.isneginf(phi)
    sq = jnp.sqrt(jnp.maximum(phi, 0.0))
    ratio = 1.0 / jnp.sqrt(jnp.where(phi < 0, -phi, jnp.inf))
    v = jnp.where(kinds == SQ, sq, jnp.where(kinds == NEG, -phi, ratio))
    return jnp.where(none, jnp.where(kinds == NEG, jnp.inf, -jnp.inf), v)


def _rel(a, b):
    """|a − b| / |b| (0 where both are equal, including both infinite)."""
    d = jnp.where(a == b, 0.0, jnp.abs(a - b))
    return d / jnp.where(jnp.abs(b) > 0, jnp.abs(b), 1.0)


def vertex(t3, f3):
    """Vertex of the parabola through (t_i, f_i), i = a, b, c (t_a < t_b < t_c, f_b ≥ f_a, f_c):
    (time, value), the time clipped to [t_a, t_c]; (t_b, f_b) where the parabola is degenerate."""
    ta, tb, tc = t3[..., 0], t3[..., 1], t3[..., 2]
    fa, fb, fc = f3[..., 0], f3[..., 1], f3[..., 2]
    d1, d2 = tb - ta, tc - tb
    ok = (d1 > 0) & (d2 > 0) & jnp.isfinite(fa) & jnp.isfinite(fb) & jnp.isfinite(fc)
    d1s, d2s = jnp.where(ok, d1, 1.0), jnp.where(ok, d2, 1.0)
    s1, s2 = (fb - fa) / d1s, (fc - fb) / d2s
    gam = (s2 - s1) / (d1s + d2s)  # f(t) = f_b + β τ + γ τ², τ = t − t_b
    beta = s1 + gam * d1s
    ok = ok & (gam < 0)
    g = jnp.where(ok, gam, -1.0)
    tau = jnp.clip(-beta / (2.0 * g), -d1s, d2s)
    fv = fb + beta * tau + g * tau * tau
    ok = ok & jnp.isfinite(fv)
    return jnp.where(ok, tb + tau, tb), jnp.where(ok, jnp.maximum(fv, fb), fb)


def objective(obs) -> tuple[Any, Any]:
    """(φ, D): the (..., N) objectives of an observation (of scalars, or of (...) arrays), and the
    ratio denominators (inf for the other constants).  A ratio whose denominator is below the
    floor (NaN ratio) has φ = −inf."""
    def neg_inv_sq(r):
        ok = jnp.isfinite(r) & (r > 0)
        return jnp.where(ok, -1.0 / jnp.where(ok, r, 1.0) ** 2, -jnp.inf)

    phi = jnp.stack([
        obs.norm_T_d ** 2, obs.T_d[0] ** 2, obs.T_d[1] ** 2, -obs.T_d[2], obs.theta ** 2, obs.e_theta ** 2,
        neg_inv_sq(obs.delta_ratio), neg_inv_sq(obs.alpha_ratio), obs.eta_d_ddot ** 2, obs.eta_d_dot ** 2,
        obs.filter_err ** 2, obs.zdd_d ** 2], -1)
    phi = jnp.where(jnp.isnan(phi), -jnp.inf, phi)
    inf = jnp.full_like(obs.delta_den, jnp.inf)
    den = jnp.stack([inf] * 6 + [obs.delta_den, obs.alpha_den] + [inf] * 4, -1)
    return phi, den


def empty(dtype) -> Tracker:
    """The tracker before the first point."""
    ninf = jnp.full((N,), -jnp.inf, dtype)
    t = jnp.asarray(-jnp.inf, dtype)
    inf = jnp.full((N,), jnp.inf, dtype)
    return Tracker(tz=t, fz=ninf, ta=t, tb=t, fa=ninf, fb=ninf, db=inf, best=ninf, gap=jnp.zeros((N,), dtype), den=inf,
                   pend=jnp.zeros((N,), bool), pt=jnp.zeros((N, 3), dtype), pf=jnp.full((N, 3), -jnp.inf, dtype),
                   pest=ninf, miss=jnp.zeros((N,), bool), n_eval=jnp.asarray(0, jnp.int32))


def add(tr: Tracker, ts, phis, dens, valid, defer: bool) -> Tracker:
    """Fold M points in (one lane, time order): ``ts`` (M,), ``phis``/``dens`` (M, N) from
    :func:`objective`, ``valid`` (M,) a prefix mask of the points to fold (a lane stops folding at
    its first event; a repeated time is the same point and is dropped).  All M points are handled
    in one vectorised pass (a scheme calls this once per block of steps or pass of samples, not
    once per sample: the ops of a loop body, not their flops, are what a CPU step costs).

    Every discrete local maximum (φ_b ≥ φ_a, φ_c) among the tracker's last three points and the
    new ones gives the vertex of its parabola and that vertex's error estimate: the next term of
    Newton's interpolation through the point z before the triple, f[z,a,b,c] (t−a)(t−b)(t−c) at
    the vertex t (the cubic through z, a, b, c less the parabola; without z, the vertex's whole
    correction).  A vertex within :data:`LOCATE_TOL` is a located value.  One that is not, and
    could beat the best (vertex + its correction above it), is kept pending for :func:`refine`
    (``defer``, the stiff scheme) or marks its constant as not located (``miss``, RK4).
    """
    M = ts.shape[0]
    prev_t = jnp.concatenate([tr.tb[None], ts[:-1]])
    n = jnp.sum(jnp.cumprod((valid & (ts > prev_t)).astype(jnp.int32)))
    valid = jnp.arange(M) < n  # the leading points that are valid and later than the one before
    ninf = jnp.asarray(-jnp.inf, phis.dtype)
    phis = jnp.where(valid[:, None], phis, ninf)
    T = jnp.concatenate([jnp.stack([tr.tz, tr.ta, tr.tb]), jnp.where(valid, ts, jnp.inf)])
    F = jnp.concatenate([jnp.stack([tr.fz, tr.fa, tr.fb]), phis])
    D = jnp.concatenate([jnp.full((2, N), jnp.inf, dens.dtype), tr.db[None], dens])
    tz, ta, tb, tc = (T[i:i + M, None] for i in range(4))  # centres b: the points 2 .. M+1
    fz, fa, fb, fc = (F[i:i + M] for i in range(4))
    peak = (fb >= fa) & (fb >= fc) & jnp.isfinite(fa) & valid[:, None] & (tc > tb) & (tb > ta)
    t3 = jnp.stack(jnp.broadcast_arrays(ta, tb, tc), -1)
    tv, fv = vertex(t3, jnp.stack([fa, fb, fc], -1))
    dd = lambda f1, f0, t1, t0: (f1 - f0) / jnp.where(t1 > t0, t1 - t0, 1.0)  # noqa: E731
    d_ab, d_bc, d_za = dd(fb, fa, tb, ta), dd(fc, fb, tc, tb), dd(fa, fz, ta, tz)
    d3 = dd(dd(d_bc, d_ab, tc, ta), dd(d_ab, d_za, tb, tz), tc, tz)
    # the cubic term's size over the bracket, not at the vertex: Newton's term f[z,a,b,c] (t−a)(t−b)(t−c)
    # vanishes at the nodes, and a vertex next to b would always look located
    half = 0.5 * (tc - ta)
    cubic = fv + jnp.abs(d3) * half * half * half
    has_z = jnp.isfinite(fz) & (ta > tz) & jnp.isfinite(cubic)
    err = jnp.where(has_z, _rel_phi(cubic, fv), _rel_phi(fb, fv))
    err = jnp.where(_in_range(fv) & _in_range(cubic), err, jnp.inf)  # a ratio's vertex predicts D = 0
    ratio = jnp.asarray(KINDS) == RATIO
    # the stiff scheme locates a ratio by evaluation only: its objective is smooth where D is one norm
    # passing near zero, but D = ‖e_η‖ + ‖r_τ‖ has a kink wherever either norm does, which no
    # interpolation of the samples sees
    located = peak & (((err <= LOCATE_TOL) & ~(ratio & defer)) | (not defer))
    # the best: the tracker's, a located vertex, or a point itself (an extremum at the run's ends,
    # or a monotone edge), with the gap and the ratio denominator of whichever wins
    cand = jnp.concatenate([tr.best[None], jnp.where(located, fv, ninf), phis])
    gaps = jnp.concatenate([tr.gap[None], err, jnp.zeros_like(phis)])
    cden = jnp.concatenate([tr.den[None], D[2:M + 2], dens])
    i = jnp.argmax(cand, axis=0)[None]
    best = jnp.take_along_axis(cand, i, 0)[0]
    gap = jnp.take_along_axis(gaps, i, 0)[0]
    den = jnp.take_along_axis(cden, i, 0)[0]
    est = fv + jnp.abs(fv - fb)  # the vertex's own correction as its uncertainty
    # a ratio's peak is looked at when its estimate is within a factor RATIO_WINDOW of the best value
    # (φ = −1/R²: R_est ≥ R_best / W ⇔ φ_est ≥ W² φ_best): a spike between samples can be far higher
    # than the parabola through them says
    could = (est > best) | (ratio & (est >= RATIO_WINDOW ** 2 * best))
    open_ = peak & ((err > LOCATE_TOL) | (ratio & defer)) & could
    miss, pend, pt, pf, pest = tr.miss, tr.pend, tr.pt, tr.pf, tr.pest
    if defer:
        e = jnp.where(open_, est, ninf)
        j = jnp.argmax(e, axis=0)
        ej = jnp.take_along_axis(e, j[None], 0)[0]
        take = jnp.isfinite(ej) & (~pend | (ej > pest))
        pick = lambda a: jnp.take_along_axis(a, j[None], 0)[0]  # noqa: E731
        pend = pend | take
        pt = jnp.where(take[:, None], jnp.stack([pick(jnp.broadcast_to(ta, (M, N))), pick(jnp.broadcast_to(tb, (M, N))),
                                                 pick(jnp.broadcast_to(tc, (M, N)))], -1), pt)
        pf = jnp.where(take[:, None], jnp.stack([pick(fa), pick(fb), pick(fc)], -1), pf)
        pest = jnp.where(take, ej, pest)
    else:
        miss = miss | jnp.any(open_, axis=0)
    # the last three points
    Tn = jnp.concatenate([T[:3], jnp.where(valid, ts, 0.0)])
    last = lambda A: jax.lax.dynamic_slice_in_dim(A, n, 3)  # noqa: E731  positions n, n+1, n+2
    t_last, f_last, d_last = last(Tn), last(F), last(D)
    return Tracker(tz=t_last[0], fz=f_last[0], ta=t_last[1], fa=f_last[1], tb=t_last[2], fb=f_last[2], db=d_last[2],
                   best=best, gap=gap, den=den, pend=pend, pt=pt, pf=pf, pest=pest, miss=miss, n_eval=tr.n_eval)


def _parabola(t3, f3, t):
    """The parabola through (t_i, f_i), i = a, b, c, at t (Lagrange form)."""
    ta, tb, tc = t3[0], t3[1], t3[2]
    la = (t - tb) * (t - tc) / ((ta - tb) * (ta - tc))
    lb = (t - ta) * (t - tc) / ((tb - ta) * (tb - tc))
    lc = (t - ta) * (t - tb) / ((tc - ta) * (tc - tb))
    out = f3[0] * la + f3[1] * lb + f3[2] * lc
    return jnp.where(jnp.isfinite(out), out, f3[1])


def _rel_phi(f, f_ref):
    """|f − f_ref| as a relative change of the constant's value at f_ref (to first order: the
    value is √φ, −φ or (−φ)^(−1/2), so dv/v = dφ/(2φ), dφ/φ, dφ/(2φ))."""
    c = jnp.where(jnp.asarray(KINDS) == NEG, 1.0, 2.0)
    d = jnp.where(f == f_ref, 0.0, jnp.abs(f - f_ref))
    return d / (c * jnp.where(f_ref != 0, jnp.abs(f_ref), 1.0))


def _in_range(phi):
    """Whether φ can be a value of its constant (a ratio's φ = −1/R² is negative)."""
    return (jnp.asarray(KINDS) != RATIO) | (phi < 0)


def refine(tr: Tracker, evaluate, t_floor) -> Tracker:
    """Refine every pending bracket (one lane) by successive parabolic interpolation.

    ``evaluate(t) -> (φ, D)`` evaluates the objectives on the step's interpolant at time t (all
    constants at once; only the one being refined is used).  Brackets are taken one constant at a
    time; each stops when the vertex's prediction agrees with its evaluation to
    :data:`LOCATE_TOL`, after :data:`MAX_ITER` evaluations, or when the bracket is narrower than
    ``t_floor``.  A bracket that stops unconverged while its prediction still exceeds the best
    marks its constant as not located (``miss``).  The constant being refined is selected by a
    one-hot mask, not an index: under ``vmap`` an index would make every access a gather or a
    scatter.
    """
    kinds = jnp.asarray(KINDS)
    idx = jnp.arange(N)

    class S(NamedTuple):
        todo: Any
        k: Any
        pt: Any
        pf: Any
        best: Any
        gap: Any
        den: Any
        miss: Any
        n_eval: Any
        ls: Any  # side (−1 left, +1 right of the middle point) of the bracket's last evaluation, 0: none
        lg: Any  # whether its prediction was within tolerance

    def cond(s):
        return jnp.any(s.todo)

    def body(s):
        oh = idx == jnp.argmax(s.todo)
        pick = lambda v: jnp.sum(jnp.where(oh, v, 0.0), axis=-1)  # noqa: E731
        t3 = jnp.sum(jnp.where(oh[:, None], s.pt, 0.0), axis=0)
        f3 = jnp.sum(jnp.where(oh[:, None], s.pf, 0.0), axis=0)
        tv, fhat = vertex(t3, f3)
        # a vertex whose predicted value is the middle point's to tolerance learns nothing new, and
        # a spike could hide beside it: then the middle of a side not yet checked is evaluated
        near = pick(_rel_phi(jnp.where(oh, fhat, 1.0), jnp.where(oh, f3[1], 1.0))) <= LOCATE_TOL
        toward = jnp.where(s.ls == 0, jnp.where(tv >= t3[1], 1, -1), -s.ls)  # the side not yet checked
        tv = jnp.where(near, jnp.where(toward > 0, 0.5 * (t3[1] + t3[2]), 0.5 * (t3[0] + t3[1])), tv)
        side = jnp.where(tv < t3[1], -1, 1).astype(jnp.int32)
        phi, den = evaluate(tv)
        fv = pick(jnp.where(jnp.isnan(phi), -jnp.inf, phi))
        only = lambda f: jnp.where(oh, f, -jnp.inf)  # noqa: E731
        fp = _parabola(t3, f3, tv)  # the prediction where it was evaluated
        vq, vh = pick(values(only(fv))), pick(values(only(fp)))
        ok = (pick(kinds) != RATIO) | (fp < 0)
        gap = jnp.where(ok, _rel(vh, vq), jnp.inf)
        bq = pick(s.best)
        win = oh & (fv > bq)
        ta, tb, tc = t3[0], t3[1], t3[2]
        fa, fb, fc = f3[0], f3[1], f3[2]
        left = tv < tb
        up = fv >= fb
        n3 = jnp.where(up, jnp.where(left, jnp.stack([ta, tv, tb]), jnp.stack([tb, tv, tc])),
                       jnp.where(left, jnp.stack([tv, tb, tc]), jnp.stack([ta, tb, tv])))
        m3 = jnp.where(up, jnp.where(left, jnp.stack([fa, fv, fb]), jnp.stack([fb, fv, fc])),
                       jnp.where(left, jnp.stack([fv, fb, fc]), jnp.stack([fa, fb, fv])))
        k = s.k + 1
        # located: the parabola predicted, within tolerance, two interior points it was not fitted to,
        # one on each side of the best point (a spike hides on the side that was not looked at)
        ok = gap <= LOCATE_TOL
        converged = ok & s.lg & (side != s.ls)
        stop = converged | (k >= MAX_ITER) | (n3[2] - n3[0] <= t_floor)
        # stopped short: the constant is not located to tolerance if this bracket could still beat it
        short = oh & stop & ~converged & (fhat > jnp.maximum(bq, fv))
        # converged on the bracket that holds the best: its validation is the best's gap
        holds = oh & stop & converged & (jnp.max(m3) >= jnp.maximum(bq, fv))
        gaps = jnp.where(win, gap, s.gap)
        gaps = jnp.where(holds, jnp.minimum(gaps, gap), gaps)
        return S(todo=s.todo & ~(oh & stop), k=jnp.where(stop, 0, k),
                 ls=jnp.where(stop, 0, side).astype(jnp.int32), lg=ok & ~stop,
                 pt=jnp.where(oh[:, None], n3, s.pt), pf=jnp.where(oh[:, None], m3, s.pf),
                 best=jnp.where(win, fv, s.best), gap=gaps, den=jnp.where(win, den, s.den),
                 miss=s.miss | short, n_eval=s.n_eval + 1)

    zero = 0 * jnp.sum(tr.pend, dtype=jnp.int32)  # varies over lanes as tr does (shard_map)
    s = jax.lax.while_loop(cond, body, S(todo=tr.pend, k=zero, pt=tr.pt, pf=tr.pf, best=tr.best, gap=tr.gap,
                                         den=tr.den, miss=tr.miss, n_eval=tr.n_eval, ls=zero, lg=zero > 0))
    return tr._replace(best=s.best, gap=s.gap, den=s.den, miss=s.miss, n_eval=s.n_eval,
                       pend=jnp.zeros_like(tr.pend), pest=jnp.full_like(tr.pest, -jnp.inf))


def certificate(tr: Tracker, int_tol) -> dict[str, Any]:
    """The located constants' certificate of one lane: ``locate_gap`` (the largest gap),
    ``ratio_int_error`` ((atol + rtol)/D of the ratio constants at their located points; 0 for a
    scheme without tolerances) and ``constants_converged`` (both within their tolerances)."""
    kinds = jnp.asarray(KINDS)
    finite = jnp.isfinite(tr.best)
    gap = jnp.max(jnp.where(tr.miss, jnp.inf, jnp.where(finite, tr.gap, 0.0)))
    den = jnp.where((kinds == RATIO) & finite, tr.den, jnp.inf)
    int_err = jnp.max(jnp.where(den > 0, int_tol / den, jnp.where(int_tol > 0, jnp.inf, 0.0)))
    return dict(locate_gap=gap, ratio_int_error=int_err, refine_evals=tr.n_eval,
                constants_converged=(gap <= LOCATE_TOL) & (int_err <= RATIO_INT_TOL))
