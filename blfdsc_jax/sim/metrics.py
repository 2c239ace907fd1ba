"""Streaming per-run measurements, accumulated inside the RK4 scan (memory independent of steps).

At every RK4 step point (and at t = 0) :func:`observe` evaluates the quantities of MODEL.md,
"What a gain-condition study measures per run"; :func:`update` folds them into running sup / inf /
sums.  A lane stops accumulating at its first *event*: non-finite state, barrier breach
(|e_θ| ≥ k_θ) or auxiliary-filter escape (11); the event times are kept.  Every
``check_every`` steps :func:`stability_check` linearises the closed loop (``jacfwd``) and
measures RK4's linear stability there: the numerical certificate.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap
from jax.flatten_util import ravel_pytree

from . import closed_loop, dsc, integrate, position, vehicle
from .vec3 import each

ESCAPE_E_F = 14.0
"""|e_f| beyond which the filter (11) has escaped: |tanh e_f| within 1.4e-12 of 1 (MODEL.md)."""
ESCAPE_NEAR_E_F = 4.0
"""A lane whose state turns non-finite right after a step point with |e_f| ≥ 4 (|tanh e_f| > 0.9993)
has escaped: from there (11) reaches its singularity within ~(1 − tanh e_f)/|d tanh e_f/dt|, far less
than one step, so the blow-up is the controller's finite-time escape, not the integrator's."""
RATIO_FLOOR = 1e-9
"""Denominators below this are skipped in the sup-ratios δ̂ and α̂ (MODEL.md)."""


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


def observe(t, x, tm, p, ref) -> Obs:
    """All per-sample quantities at one step point (``x``, ``tm`` in either State form)."""
    g = p.gains
    m = p.vehicle.mass
    finite = functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(x)])
    # Lemma (Section 5): χ = α_ζ m Sech²(e_ζ) ė_ζ − γ_ζ m tanh(e_f), z_ζ = (r_ζ, tanh e_ζ, tanh e_f)
    tanh_e, tanh_f = each(jnp.tanh, tm.e_zeta), each(jnp.tanh, x.e_f)
    chi = g.alpha_zeta * m * each(sech2, tm.e_zeta) * tm.e_zeta_dot - g.gamma_zeta * m * tanh_f
    z_norm = jnp.sqrt(_sumsq(tm.r_zeta) + _sumsq(tanh_e) + _sumsq(tanh_f))
    delta_ratio = jnp.where(z_norm >= RATIO_FLOOR, position.norm(chi) / jnp.maximum(z_norm, RATIO_FLOOR), jnp.nan)
    # Lemma 1: h = b3(η) − T_d/‖T_d‖, ‖h‖ ≤ α (‖e_η‖ + ‖r_τ‖)
    eta_d_dot, eta_d_ddot = closed_loop.desired_attitude_rates(t, x, p, ref)
    eta_tilde = dsc.filter_error(tm.eta_d, x.eta_c)
    r_tau = dsc.filter_surface(eta_tilde, eta_d_dot - x.eta_c_dot, g.alpha_tau)
    h = vehicle.b3(tm.trig) - tm.T_d / tm.thrust
    den = position.norm(tm.e_eta) + position.norm(r_tau)
    alpha_ratio = jnp.where(den >= RATIO_FLOOR, position.norm(h) / jnp.maximum(den, RATIO_FLOOR), jnp.nan)
    return Obs(
        finite=finite,
        T_d=tm.T_d,
        norm_T_d=tm.thrust,
        e_theta=tm.e_eta[1],
        theta=x.eta[1],
        pos_err=position.norm(tm.e_zeta),
        delta_ratio=delta_ratio,
        alpha_ratio=alpha_ratio,
        eta_d_dot=position.norm(eta_d_dot),
        eta_d_ddot=position.norm(eta_d_ddot),
        filter_err=position.norm(eta_tilde),
        zdd_d=jnp.abs(tm.zeta_d_ddot[2]),
        e_f_abs=jnp.maximum(jnp.maximum(jnp.abs(x.e_f[0]), jnp.abs(x.e_f[1])), jnp.abs(x.e_f[2])),
    )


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
    sq_err_sum: Any
    sq_err_n: Any
    t_nonfinite: Any
    t_breach: Any
    t_escape: Any
    rk4_excess: Any
    rk4_stiffness: Any
    last_e_f: Any


def _nanmax(a, b):
    return jnp.where(jnp.isnan(b), a, jnp.maximum(a, b))


def init(obs: Obs, dtype) -> Acc:
    """Accumulators before any sample (then :func:`update` with the t = 0 sample)."""
    inf = jnp.asarray(jnp.inf, dtype)
    zero = jnp.asarray(0.0, dtype)
    return Acc(
        alive=jnp.asarray(True), e_theta0=jnp.abs(obs.e_theta).astype(dtype),
        max_norm_T_d=-inf, max_abs_Tx=-inf, max_abs_Ty=-inf, min_Tz=inf, max_abs_theta=-inf,
        max_abs_e_theta=-inf, delta_hat=-inf, alpha_hat=-inf, eps1=-inf, eps2=-inf, filter_error=-inf,
        max_zdd_d=-inf, sq_err_sum=zero, sq_err_n=zero, t_nonfinite=inf, t_breach=inf, t_escape=inf,
        rk4_excess=-inf, rk4_stiffness=zero, last_e_f=zero,
    )


def update(acc: Acc, obs: Obs, t, t_avg_from, k_theta, weight=1.0) -> Acc:
    """Fold one sample at time t into the accumulators (only while the lane is alive).

    ``weight`` weighs the sample in the RMS error: 1 on a uniform grid, the step that led to it
    on a variable one (``dt = "auto"``), so the RMS is a time average either way.
    """
    upd = acc.alive & obs.finite
    W = lambda new, old: jnp.where(upd, new, old)  # noqa: E731
    breach = upd & (jnp.abs(obs.e_theta) >= k_theta)
    nonfinite = ~obs.finite & jnp.isinf(acc.t_nonfinite)  # recorded even after another event
    escape = (upd & (obs.e_f_abs >= ESCAPE_E_F)) | (nonfinite & acc.alive & (acc.last_e_f >= ESCAPE_NEAR_E_F))
    in_avg = upd & (t >= t_avg_from)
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
        sq_err_sum=jnp.where(in_avg, acc.sq_err_sum + weight * obs.pos_err ** 2, acc.sq_err_sum),
        sq_err_n=jnp.where(in_avg, acc.sq_err_n + weight, acc.sq_err_n),
        t_nonfinite=jnp.where(nonfinite, t, acc.t_nonfinite),
        t_breach=jnp.where(breach, t, acc.t_breach),
        t_escape=jnp.where(escape, t, acc.t_escape),
        rk4_excess=acc.rk4_excess,
        rk4_stiffness=acc.rk4_stiffness,
        last_e_f=W(obs.e_f_abs, acc.last_e_f),
    )


@custom_vmap
def eigvals_lanewise(a):
    """``jnp.linalg.eigvals(a)`` of one matrix; under ``vmap`` on CPU, one LAPACK call per matrix.

    jaxlib 0.10.2's batched CPU ``geev`` fans the batch out over XLA's intra-op thread pool and
    blocks on it (``jax::ParallelBatchMap``); when every pool thread is already running a device's
    computation (several host devices, one per core) all of them wait forever.  A ``lax.map`` of
    single-matrix calls never fans out, costs the same (61 vs 66 µs per 21×21 matrix measured on
    this 2-core machine) and gives bitwise the same eigenvalues.  Other backends keep the batched call.
    """
    return jnp.linalg.eigvals(a)


@eigvals_lanewise.def_vmap
def _eigvals_lanewise_vmap(axis_size, in_batched, a):
    if jax.default_backend() == "cpu":
        return jax.lax.map(eigvals_lanewise, a), True
    return jnp.linalg.eigvals(a), True


def spectrum(acc: Acc, f, t, x):
    """Eigenvalues of ∂f/∂x at (t, x) and whether they were measured (finite Jacobian, live lane).

    A non-finite Jacobian (a dead lane) is replaced by zeros so that the LAPACK call cannot
    misbehave; the lane's event flags already say what happened.
    """
    flat, unravel = ravel_pytree(x)
    jac = jax.jacfwd(lambda y: ravel_pytree(f(t, unravel(y)))[0])(flat)
    ok = jnp.all(jnp.isfinite(jac)) & acc.alive
    jac = jnp.where(ok, jac, 0.0)
    return eigvals_lanewise(jac), ok


def certify(acc: Acc, lam, ok, dt) -> Acc:
    """Record RK4's linear stability with step ``dt`` on the spectrum ``lam``.

    ``rk4_excess``: :func:`integrate.stability_excess` of the eigenvalues dt λ of ∂f/∂x;
    ``rk4_stiffness``: dt ρ(∂f/∂x) / 2.785 (RK4's real-axis limit), reported for information.
    """
    dtype = acc.rk4_excess.dtype
    z = dt * lam
    excess = integrate.stability_excess(z).astype(dtype)
    stiff = (jnp.max(jnp.abs(z)) / integrate.RK4_REAL_LIMIT).astype(dtype)
    return acc._replace(
        rk4_excess=jnp.where(ok, jnp.maximum(acc.rk4_excess, excess), acc.rk4_excess),
        rk4_stiffness=jnp.where(ok, jnp.maximum(acc.rk4_stiffness, stiff), acc.rk4_stiffness),
    )


def stability_check(acc: Acc, f, t, x, dt) -> Acc:
    """Linearise ẋ = f(t, x) at (t, x) and record RK4's linear stability there with step ``dt``
    (:func:`spectrum` then :func:`certify`): the numerical certificate of a fixed-step run."""
    lam, ok = spectrum(acc, f, t, x)
    return certify(acc, lam, ok, dt)
