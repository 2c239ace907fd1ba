"""One Rosenbrock step, its dense output, the error norm and the step-size controller.

Formulation (Hairer & Wanner II, Sect. IV.7, transformed form) for y' = f(t, y), coefficients in
:mod:`blfdsc_jax.sim.tableaus`:

    W = I/(hγ) − J,   J = ∂f/∂y(t, y),   f_t = ∂f/∂t(t, y),
    W u_i = f(t + c_i h, y + Σ_{j<i} a_ij u_j) + Σ_{j<i} (C_ij/h) u_j + d_i h f_t,
    y_new = y + Σ b_i u_i,    err = Σ b̃_i u_i  (y_new − the embedded solution).

One Jacobian and one factorisation of W per step, every stage one linear solve, no Newton
iteration.  Everything is written leafwise (``tree_map``) with scalar coefficients, so a state of
21 scalars becomes 21 (B,) arrays under ``vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .tableaus import RosenbrockTableau

tree_map = jax.tree_util.tree_map


def _comb(terms):
    """Σ_k coef_k · tree_k over a non-empty list of (Python float or scalar, pytree)."""
    coefs, trees = zip(*terms)

    def leaf(*xs):
        acc = coefs[0] * xs[0]
        for a, x in zip(coefs[1:], xs[1:]):
            acc = acc + a * x
        return acc

    return tree_map(leaf, *trees)


def _add(base, terms):
    """base + Σ_k coef_k · tree_k (``terms`` may be empty)."""
    return tree_map(lambda x, y: x + y, base, _comb(terms)) if terms else base


def step(tab: RosenbrockTableau, f, t, y, h, dfdt, solve, f0):
    """One Rosenbrock step from (t, y) with step h:

        W u_i = f(t + c_i h, y + Σ_{j<i} a_ij u_j) + Σ_{j<i} (C_ij/h) u_j + d_i h f_t,
        y_new = y + Σ b_i u_i,   err = Σ b̃_i u_i,   D_k = Σ_j H_kj u_j,

    with W = I/(hγ) − J.  ``f(t, y)`` -> pytree like y; ``dfdt`` = ∂f/∂t(t, y); ``f0`` = f(t, y);
    ``solve(v)`` = W⁻¹ v for the caller's factored W (same h).  Returns (y_new, err, dense):
    err = y_new − y_embedded, dense = the D_k for :func:`interpolate`.

    The stages are unrolled with the tableau's coefficients as constants (zeros skipped): measured
    35% faster per step than a ``fori_loop`` over the stages (whose dynamic rows and stage buffers
    cost more than the arithmetic), at ~50% more compile time (11.5 -> 17.9 s, once per machine
    with the persistent cache).
    """
    s = tab.n_stages
    us = []
    for i in range(s):
        if i == 0:
            fi = f0
        else:
            yi = _add(y, [(tab.A[i][j], us[j]) for j in range(i) if tab.A[i][j] != 0.0])
            fi = f(t + tab.c[i] * h, yi)
        terms = [(tab.C[i][j] / h, us[j]) for j in range(i) if tab.C[i][j] != 0.0]
        if tab.d[i] != 0.0:
            terms.append((tab.d[i] * h, dfdt))
        us.append(solve(_add(fi, terms)))
    nonzero = lambda w: [(w[j], us[j]) for j in range(s) if w[j] != 0.0]  # noqa: E731
    return _add(y, nonzero(tab.b)), _comb(nonzero(tab.btilde)), tuple(_comb(nonzero(row)) for row in tab.H)


def interpolate(tab: RosenbrockTableau, dense, y, y_new, theta):
    """Dense output at t + theta*h, theta in [0, 1] (order tab.dense_order):
    (1-theta) y + theta [y_new + (1-theta)(D_1 + theta D_2 + ...)] (Horner)."""
    if not dense:
        return tree_map(lambda a, b: (1 - theta) * a + theta * b, y, y_new)
    inner = dense[-1]
    for Dk in dense[-2::-1]:
        inner = tree_map(lambda dk, q: dk + theta * q, Dk, inner)
    return tree_map(lambda a, b, q: (1 - theta) * a + theta * (b + (1 - theta) * q), y, y_new, inner)


def _like(x, y):
    """Broadcast a scalar tolerance to the pytree structure of y."""
    ys = jax.tree_util.tree_structure(y)
    return x if jax.tree_util.tree_structure(x) == ys else tree_map(lambda _: x, y)


def error_norm(err, y, y_new, rtol, atol):
    """Hairer's RMS norm  sqrt( mean_i (err_i / (atol_i + rtol_i max(|y_i|, |y_new_i|)))^2 ),
    the mean over all scalar entries of all leaves.  rtol, atol: scalars or
    pytrees like y.  Call it per lane (inside vmap): it reduces over leaves and
    over each leaf's own entries."""
    sq = tree_map(lambda e, a, b, rt, at: jnp.abs(e / (at + rt * jnp.maximum(jnp.abs(a), jnp.abs(b)))) ** 2,
                  err, y, y_new, _like(rtol, y), _like(atol, y))
    leaves = jax.tree_util.tree_leaves(sq)
    n = sum(jnp.size(x) for x in leaves)
    return jnp.sqrt(sum(jnp.sum(x) for x in leaves) / n)


def propose(h, err_norm, order, h_prev=None, err_prev=None, *, safety=0.9, fac_min=0.2, fac_max=6.0):
    """New step size from the error norm of the step just taken.

    ``order`` is the order q of the error estimate, i.e. tab.embedded_order
    (err ~ h^(q+1)).  Standard (I) controller, as in rodas.f:

        h_new = h * clip(safety * err^(-1/(q+1)), fac_min, fac_max).

    If the previous *accepted* step (h_prev, err_prev) is given (only do so for
    an accepted current step; rodas.f stores err_prev = max(err, 1e-2)), the
    predictive controller of Gustafsson (rodas.f IWORK(3)=1; Hairer & Wanner II, Sect. IV.8)
    is also evaluated and the smaller step is taken:

        h_G = h * clip(safety * (h/h_prev) * (err_prev/err^2)^(1/(q+1)), fac_min, fac_max).

    After a rejected step the caller should also cap the next accepted h_new by
    the h just used (rodas.f does).  Non-finite err (a failed step) gives
    h*fac_min.  Works on traced / batched values.
    """
    e = jnp.where(jnp.isfinite(err_norm), jnp.maximum(err_norm, 1e-12), jnp.inf)
    k = 1.0 / (order + 1)
    fac = jnp.clip(safety * e ** (-k), fac_min, fac_max)
    if h_prev is not None and err_prev is not None:
        gus = jnp.clip(safety * (h / h_prev) * (err_prev / e**2) ** k, fac_min, fac_max)
        fac = jnp.minimum(fac, gus)
    return h * fac


# --------------------------------------------------------------------------
# Reference helpers for flat-array systems (tests, examples)
# --------------------------------------------------------------------------


def dense_solver(J, h, gamma):
    """solve(v) = W^{-1} v with W = I/(h*gamma) - J for a dense (n, n) Jacobian
    of a flat (n,) system (LU factorisation once, reused for all stages)."""
    n = J.shape[0]
    lu = jax.scipy.linalg.lu_factor(jnp.eye(n, dtype=J.dtype) / (h * gamma) - J)
    return lambda v: jax.scipy.linalg.lu_solve(lu, v)
