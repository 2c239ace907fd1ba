"""Streaming per-run measurements, accumulated inside the RK4 scan (memory independent of steps).

At every RK4 step point (and at t = 0) :func:`observe` evaluates the quantities the gain
conditions need (docs/guide/dataset.md, "What each run measures": (16)-(17), (28)-(34), δ of Section 5, α of
Lemma 1, ε₁, ε₂ of (52)-(53)); :func:`update` folds them into running sup / inf / sums, and
:func:`locate` into the located extrema (:mod:`.extrema`).  A lane stops accumulating at its first *event*: non-finite state, barrier breach
(|e_θ| ≥ k_θ) or auxiliary-filter escape (11); the event times are kept.  Every
``check_every`` steps :func:`blfdsc_jax.sim.certificate.stability_check` linearises the closed
loop (``jacfwd``) and measures RK4's linear stability there: the numerical certificate.
:func:`finalize` turns the accumulators into the run's metrics and status.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import math

import jax
import jax.numpy as jnp

from ..analysis import conditions
from ..model import closed_loop, dsc, position, vehicle
from ..model.vec3 import each
from . import extrema
from .config import CERTIFICATE_TOL

ESCAPE_E_F = 14.0
"""|e_f| beyond which the filter (11) has escaped: |tanh e_f| within 1.4e-12 of 1 (docs/paper/errata.md,
10)."""
ESCAPE_NEAR_E_F = 4.0
"""A lane whose state turns non-finite right after a step point with |e_f| ≥ 4 (|tanh e_f| > 0.9993)
has escaped: from there (11) reaches its singularity within ~(1 − tanh e_f)/|d tanh e_f/dt|, far less
than one step, so the blow-up is the controller's finite-time escape, not the integrator's."""
RATIO_FLOOR = 1e-9
"""Denominators below this are skipped in the sup-ratios δ̂ and α̂ (docs/guide/dataset.md, "What each run measures")."""


class Obs(NamedTuple):
    finite: Any  # state finite
    T_d: Any  # (3,) desired thrust (12), N
    norm_T_d: Any  # ‖T_d‖
    e_theta: Any  # pitch error of (23)
    theta: Any  # pitch
    pos_err: Any  # ‖e_ζ‖
    delta_ratio: Any  # ‖χ‖/‖z_ζ‖ (NaN when ‖z_ζ‖ < floor)
    alpha_ratio: Any  # ‖h‖/(‖e_η‖ + ‖r_τ‖) (NaN when the denominator < floor)
    eta_d_dot: Any  # ‖η̇_d‖
    eta_d_ddot: Any  # ‖η̈_d‖
    filter_err: Any  # ‖η̃‖ (20)
    zdd_d: Any  # |z̈_d|
    e_f_abs: Any  # max_i |e_f,i|
    delta_den: Any  # ‖z_ζ‖, the denominator of delta_ratio
    alpha_den: Any  # ‖e_η‖ + ‖r_τ‖, the denominator of alpha_ratio


def observe(t, x, tm, p, ref) -> Obs:
    """All per-sample quantities at one step point (``x``, ``tm`` in either State form)."""
    g = p.gains
    m = p.vehicle.mass
    finite = functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(x)])
    # Lemma (Section 5): χ = α_ζ m Sech²(e_ζ) ė_ζ − γ_ζ m tanh(e_f), z_ζ = (r_ζ, tanh e_ζ, tanh e_f)
    tanh_e, tanh_f = each(jnp.tanh, tm.e_zeta), each(jnp.tanh, x.e_f)
    chi = g.alpha_zeta * m * each(sech2, tm.e_zeta) * tm.e_zeta_dot - g.gamma_zeta * m * tanh_f
    z_sq = _sumsq(tm.r_zeta) + _sumsq(tanh_e) + _sumsq(tanh_f)
    z_norm = jnp.where(z_sq > 0, jnp.sqrt(jnp.where(z_sq > 0, z_sq, 1.0)), 0.0)
    delta_ratio = jnp.where(z_norm >= RATIO_FLOOR, _norm(chi) / jnp.maximum(z_norm, RATIO_FLOOR), jnp.nan)
    # Lemma 1: h = b3(η) − T_d/‖T_d‖, ‖h‖ ≤ α (‖e_η‖ + ‖r_τ‖)
    eta_d_dot, eta_d_ddot = closed_loop.desired_attitude_rates(t, x, p, ref)
    eta_tilde = dsc.filter_error(tm.eta_d, x.eta_c)
    r_tau = dsc.filter_surface(eta_tilde, eta_d_dot - x.eta_c_dot, g.alpha_tau)
    h = vehicle.b3(tm.trig) - tm.T_d / tm.thrust
    den = _norm(tm.e_eta) + _norm(r_tau)
    alpha_ratio = jnp.where(den >= RATIO_FLOOR, _norm(h) / jnp.maximum(den, RATIO_FLOOR), jnp.nan)
    return Obs(
        finite=finite,
        T_d=tm.T_d,
        norm_T_d=tm.thrust,
        e_theta=tm.e_eta[1],
        theta=x.eta[1],
        pos_err=_norm(tm.e_zeta),
        delta_ratio=delta_ratio,
        alpha_ratio=alpha_ratio,
        eta_d_dot=_norm(eta_d_dot),
        eta_d_ddot=_norm(eta_d_ddot),
        filter_err=_norm(eta_tilde),
        zdd_d=jnp.abs(tm.zeta_d_ddot[2]),
        e_f_abs=jnp.maximum(jnp.maximum(jnp.abs(x.e_f[0]), jnp.abs(x.e_f[1])), jnp.abs(x.e_f[2])),
        delta_den=z_norm,
        alpha_den=den,
    )


def _norm(v):
    """‖v‖ with a finite derivative at v = 0 (η̃(0) = 0 exactly): forward-mode sensitivities of the
    sups would otherwise be 0 · ∞ = NaN (sim/sensitivity.py)."""
    s = _sumsq(v)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _sumsq(v):
    return v[0] ** 2 + v[1] ** 2 + v[2] ** 2


def sech2(e):
    """Sech²(e) elementwise."""
    return 1.0 / jnp.cosh(e) ** 2


class Acc(NamedTuple):
    """Running accumulators (all scalars per lane)."""

    alive: Any
    e_theta0: Any
    max_norm_T_d: Any
    max_abs_Tx: Any
    max_abs_Ty: Any
    min_Tz: Any
    max_abs_theta: Any
    max_abs_e_theta: Any
    delta_hat: Any
    alpha_hat: Any
    eps1: Any
    eps2: Any
    filter_error: Any
    max_zdd_d: Any
    sq_err_int: Any  # ∫ ‖e_ζ‖² dt over [t_avg_from, t_last] (trapezoids between samples)
    sq_err_span: Any  # the length of that interval
    last_sq_err: Any  # ‖e_ζ‖² at the last sample
    t_nonfinite: Any
    t_breach: Any
    t_escape: Any
    rk4_excess: Any
    rk4_stiffness: Any
    last_e_f: Any
    t_last: Any  # time of the last sample folded in (the horizon, or the first event)
    x_last: Any  # the state there (a State): the run's final state, frozen at its first event
    loc: Any  # extrema.Tracker: the located sups / infs (the fields above are the sampled ones)


def _nanmax(a, b):
    return jnp.where(jnp.isnan(b), a, jnp.maximum(a, b))


def init(obs: Obs, x, dtype) -> Acc:
    """Accumulators before any sample (then :func:`update` with the t = 0 sample of state ``x``)."""
    inf = jnp.asarray(jnp.inf, dtype)
    zero = jnp.asarray(0.0, dtype)
    return Acc(
        alive=jnp.asarray(True), e_theta0=jnp.abs(obs.e_theta).astype(dtype),
        max_norm_T_d=-inf, max_abs_Tx=-inf, max_abs_Ty=-inf, min_Tz=inf, max_abs_theta=-inf,
        max_abs_e_theta=-inf, delta_hat=-inf, alpha_hat=-inf, eps1=-inf, eps2=-inf, filter_error=-inf,
        max_zdd_d=-inf, sq_err_int=zero, sq_err_span=zero, last_sq_err=obs.pos_err ** 2, t_nonfinite=inf, t_breach=inf, t_escape=inf,
        rk4_excess=-inf, rk4_stiffness=zero, last_e_f=zero, t_last=zero, x_last=x, loc=extrema.empty(dtype),
    )


def update(acc: Acc, obs: Obs, x, t, t_avg_from, k_theta) -> Acc:
    """Fold one sample (observation ``obs`` of state ``x`` at time t) into the accumulators, only
    while the lane is alive.  The sample at which an event is detected is the last one folded in:
    from there on every metric, the final state included, stays frozen.

    The sups / infs are also located, from the same samples, by :func:`locate` (called by the
    scheme once per block of samples, :mod:`.extrema`).

    The RMS error is a time average, ∫‖e_ζ‖² dt by trapezoids between consecutive samples (the
    interval that straddles t_avg_from interpolated), so it converges with the sample spacing
    whatever the scheme's grid; a repeated sample (t unchanged) adds nothing.
    """
    upd = acc.alive & obs.finite
    W = lambda new, old: jnp.where(upd, new, old)  # noqa: E731
    breach = upd & (jnp.abs(obs.e_theta) >= k_theta)
    nonfinite = ~obs.finite & jnp.isinf(acc.t_nonfinite)  # recorded even after another event
    escape = (upd & (obs.e_f_abs >= ESCAPE_E_F)) | (nonfinite & acc.alive & (acc.last_e_f >= ESCAPE_NEAR_E_F))
    e2 = obs.pos_err ** 2
    a = jnp.maximum(acc.t_last, t_avg_from)
    span = jnp.where(upd, jnp.maximum(t - a, 0.0), 0.0)
    frac = jnp.where(t > acc.t_last, (a - acc.t_last) / jnp.where(t > acc.t_last, t - acc.t_last, 1.0), 0.0)
    e2_a = acc.last_sq_err + (e2 - acc.last_sq_err) * frac
    return Acc(
        alive=upd & ~breach & ~escape,
        e_theta0=acc.e_theta0,
        max_norm_T_d=W(jnp.maximum(acc.max_norm_T_d, obs.norm_T_d), acc.max_norm_T_d),
        max_abs_Tx=W(jnp.maximum(acc.max_abs_Tx, jnp.abs(obs.T_d[0])), acc.max_abs_Tx),
        max_abs_Ty=W(jnp.maximum(acc.max_abs_Ty, jnp.abs(obs.T_d[1])), acc.max_abs_Ty),
        min_Tz=W(jnp.minimum(acc.min_Tz, obs.T_d[2]), acc.min_Tz),
        max_abs_theta=W(jnp.maximum(acc.max_abs_theta, jnp.abs(obs.theta)), acc.max_abs_theta),
        max_abs_e_theta=W(jnp.maximum(acc.max_abs_e_theta, jnp.abs(obs.e_theta)), acc.max_abs_e_theta),
        delta_hat=W(_nanmax(acc.delta_hat, obs.delta_ratio), acc.delta_hat),
        alpha_hat=W(_nanmax(acc.alpha_hat, obs.alpha_ratio), acc.alpha_hat),
        eps1=W(_nanmax(acc.eps1, obs.eta_d_ddot), acc.eps1),
        eps2=W(_nanmax(acc.eps2, obs.eta_d_dot), acc.eps2),
        filter_error=W(_nanmax(acc.filter_error, obs.filter_err), acc.filter_error),
        max_zdd_d=W(jnp.maximum(acc.max_zdd_d, obs.zdd_d), acc.max_zdd_d),
        sq_err_int=acc.sq_err_int + jnp.where(span > 0, 0.5 * (e2_a + e2) * span, 0.0),
        sq_err_span=acc.sq_err_span + span,
        last_sq_err=W(e2, acc.last_sq_err),
        t_nonfinite=jnp.where(nonfinite, t, acc.t_nonfinite),
        t_breach=jnp.where(breach, t, acc.t_breach),
        t_escape=jnp.where(escape, t, acc.t_escape),
        rk4_excess=acc.rk4_excess,
        rk4_stiffness=acc.rk4_stiffness,
        last_e_f=W(obs.e_f_abs, acc.last_e_f),
        t_last=W(t, acc.t_last),
        x_last=jax.tree_util.tree_map(W, x, acc.x_last),
        loc=acc.loc,
    )


def locate(acc: Acc, ts, phis, dens, valid, defer: bool) -> Acc:
    """Fold M samples' objectives (:func:`blfdsc_jax.sim.extrema.objective`) into the located
    extrema: ``valid`` says which of them :func:`update` folded in (alive and finite)."""
    return acc._replace(loc=extrema.add(acc.loc, ts, phis, dens, valid, defer))


def located(acc: Acc) -> dict[str, Any]:
    """The run's sups / infs as located (:mod:`.extrema`), never below (above, for L_z) the largest
    (smallest) sample, and the largest relative move of the located value from the sampled one."""
    v = extrema.values(acc.loc.best)
    sampled = (acc.max_norm_T_d, acc.max_abs_Tx, acc.max_abs_Ty, acc.min_Tz, acc.max_abs_theta,
               acc.max_abs_e_theta, acc.delta_hat, acc.alpha_hat, acc.eps1, acc.eps2, acc.filter_error,
               acc.max_zdd_d)
    out, moved = {}, jnp.zeros_like(acc.t_last)
    for i, (name, s) in enumerate(zip(extrema.NAMES, sampled)):
        if extrema.KINDS[i] == extrema.NEG:
            val = jnp.where(jnp.isnan(v[i]), s, jnp.minimum(s, v[i]))
        else:
            val = jnp.where(jnp.isnan(v[i]), s, jnp.maximum(s, v[i]))
        out[name] = val
        both = jnp.isfinite(val) & jnp.isfinite(s)
        moved = jnp.maximum(moved, jnp.where(both, extrema._rel(s, val), 0.0))
    out["refine_moved"] = moved
    return out


def finalize(acc: Acc, p, reference, n_steps, min_dt, stalled, certified=None, int_tol=0.0) -> dict[str, Any]:
    """The run's metrics and status from its accumulators (one lane).

    The final state is the one frozen at the first event (or the horizon): ``acc.x_last`` at
    ``acc.t_last``; ``n_steps``, ``min_dt`` and ``stalled`` are what the scheme reports.
    ``certified``: the scheme's own certificate; None for RK4, whose certificate is
    ``rk4_excess <= CERTIFICATE_TOL`` (accumulated by :mod:`blfdsc_jax.sim.certificate`).
    ``int_tol``: the scheme's error level atol + rtol for the ratio constants' certificate
    (:func:`blfdsc_jax.sim.extrema.certificate`; 0 for RK4).
    """
    g, v = p.gains, p.vehicle
    x = closed_loop.as_arrays(acc.x_last)
    T = acc.t_last
    zd = reference(T)[0]
    loc = located(acc)
    out: dict[str, Any] = {f"final_{n}": getattr(x, n) for n in closed_loop.STATE_NAMES}
    out["t_end"] = T
    out["n_steps"] = n_steps
    out["min_dt"] = min_dt
    out["stalled"] = stalled
    out["final_position_error"] = jnp.sqrt(jnp.sum((zd - x.zeta) ** 2))
    out["rms_position_error"] = jnp.where(acc.sq_err_span > 0,
                                          jnp.sqrt(acc.sq_err_int / jnp.where(acc.sq_err_span > 0, acc.sq_err_span, 1.0)),
                                          jnp.nan)
    out["max_abs_pitch"] = loc["max_abs_pitch"]
    out["max_abs_e_theta"] = loc["max_abs_e_theta"]
    out["e_theta0"] = acc.e_theta0
    out["barrier_ratio"] = loc["max_abs_e_theta"] / g.k_theta
    out["min_T_zd"] = loc["L_z"]
    out["max_norm_T_d"] = loc["c"]
    out["finite"] = jnp.isinf(acc.t_nonfinite)
    out["t_nonfinite"] = acc.t_nonfinite
    out["filter_escaped"] = jnp.isfinite(acc.t_escape)
    out["t_filter_escaped"] = acc.t_escape
    out["barrier_breached"] = jnp.isfinite(acc.t_breach)
    out["t_barrier_breached"] = acc.t_breach
    # (28)-(31)
    out["c"], out["S_x"], out["S_y"], out["L_z"] = loc["c"], loc["S_x"], loc["S_y"], loc["L_z"]
    out["eq19_residual"] = dsc.eq19_residual(g.tau1, g.tau2, g.alpha_tau)
    out["delta_hat"], out["alpha_hat"] = loc["delta_hat"], loc["alpha_hat"]
    out["eps1"], out["eps2"], out["filter_error"] = loc["eps1"], loc["eps2"], loc["filter_error"]
    out["refine_moved"] = loc["refine_moved"]
    out.update(extrema.certificate(acc.loc, jnp.asarray(int_tol, T.dtype)))
    # the two ultimate-bound terms of (53), without their 1/(4 k_τ2), 1/(4 k_τ3) factors
    out["ub_tau1_term"] = (g.tau1 * loc["eps1"]) ** 2
    out["ub_tau2_term"] = (g.tau2 * loc["eps2"]) ** 2
    an = conditions.analyse(
        g.k_zeta, v.mass, jnp.min(g.A_eta), g.alpha_zeta, g.gamma_zeta, g.k_theta,
        c=loc["c"], S_x=loc["S_x"], S_y=loc["S_y"], L_z=loc["L_z"],
        delta_hat=loc["delta_hat"], alpha_hat=loc["alpha_hat"], max_zdd_d=loc["eps_zdd"])
    out.update(an)
    out["blf_held"] = (acc.e_theta0 < g.k_theta) & (out["barrier_ratio"] < 1.0) & ~out["barrier_breached"]
    out["pitch_held"] = loc["max_abs_pitch"] < math.pi / 2
    out["rk4_excess"] = acc.rk4_excess
    out["rk4_stiffness_ratio"] = acc.rk4_stiffness
    out["err_max"] = jnp.asarray(jnp.nan, T.dtype)  # the stiff scheme's certificate (sim.stiff)
    out["n_rejected"] = jnp.asarray(0, jnp.int32)
    if certified is None:
        certified = acc.rk4_excess <= CERTIFICATE_TOL
    event = jnp.minimum(acc.t_breach, acc.t_escape)
    nan_first = acc.t_nonfinite < event  # an escape detected at the blow-up step itself counts as the escape
    out["numerically_resolved"] = certified & ~(jnp.isfinite(acc.t_nonfinite) & nan_first) & ~stalled
    positive = jnp.stack([v.mass, v.Ixx, v.Iyy, v.Izz, g.k_zeta, g.alpha_zeta, g.gamma_zeta, jnp.min(g.K_eta),
                          jnp.min(g.A_eta), g.tau1, g.tau2, g.alpha_tau, g.k_theta])
    out["config_valid"] = (jnp.all(positive > 0) & (jnp.abs(p.init.theta0) < math.pi / 2)
                           & (acc.e_theta0 < g.k_theta))
    status = jnp.where(out["pitch_held"], 0, 3)
    status = jnp.where(out["barrier_breached"] | ~out["blf_held"], 1, status)
    status = jnp.where(out["filter_escaped"], 2, status)
    status = jnp.where(out["numerically_resolved"], status, 4)
    out["status"] = jnp.where(out["config_valid"], status, 5).astype(jnp.int32)
    return out


