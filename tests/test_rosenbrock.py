"""The Rosenbrock methods of the stiff scheme (sim/tableaus.py, sim/rosenbrock.py) on test problems.

Tableau consistency and order conditions, A- and L-stability of the stability function, the
transformed step against the untransformed formulas, convergence orders (solution, embedded,
dense output) on a non-stiff problem, the scalar stiff Prothero-Robinson problem (no order
collapse; the observed stiff orders are those of the literature), the error norm and controller,
and the step under jit/vmap on a pytree of scalars against a flat dense LU.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from blfdsc_jax.sim import rosenbrock as R, tableaus as TB

ALL = list(TB.TABLEAUS.values())
MAIN = [TB.RODAS5P]
ids = lambda t: t.name  # noqa: E731


def slope(hs, errs):
    return np.polyfit(np.log(hs), np.log(errs), 1)[0]


# ---------------------------------------------------------------- tableau


def test_tableau_checks_reject_bad_input():
    t = TB.RODAS4
    bad = [dict(A=tuple(tuple(1.0 if i == j else x for j, x in enumerate(r)) for i, r in enumerate(t.A))),
           dict(C=t.C[:-1]), dict(b=t.b[:-1]), dict(c=(0.0, 0.3861) + t.c[2:]), dict(d=t.d[:-1] + (0.01,)),
           dict(order=5), dict(order=3), dict(embedded_order=4), dict(dense_order=4), dict(gamma=0.26),
           dict(b=(t.b[0] + 1e-6,) + t.b[1:]), dict(H=((t.H[0][0] + 0.1,) + t.H[0][1:], t.H[1]))]
    for kw in bad:
        with pytest.raises(ValueError):
            dataclasses.replace(t, **kw)
    assert hash(TB.RODAS5P) == hash(dataclasses.replace(TB.RODAS5P))  # hashable: static jit argument


@pytest.mark.parametrize("tab", ALL, ids=ids)
def test_orders_from_trees(tab):
    al, G, m, mh = tab.original_form()
    B = al + G
    p, ph = TB.achieved_order(m, al, B), TB.achieved_order(mh, al, B)
    q = min(TB.achieved_order(tab.dense_weights(th) @ G, al, B, theta=th) for th in np.linspace(0.05, 0.95, 7))
    assert (p, ph, q) == (tab.order, tab.embedded_order, tab.dense_order)


# -------------------------------------------------------------- stability


def _R_of_z(tab, zs):
    """R(z) from one step h=1 of y' = z y, y0 = 1, with the exact W = 1/gamma - z."""
    def one(z):
        y0 = jnp.ones((), jnp.complex128)
        y1, err, _ = R.step(tab, lambda t, y: z * y, 0.0, y0, 1.0, jnp.zeros((), jnp.complex128),
                            lambda v: v / (1.0 / tab.gamma - z), f0=z * y0)
        return y1, y1 - err
    return jax.jit(jax.vmap(one))(jnp.asarray(zs, jnp.complex128))


@pytest.mark.parametrize("tab", ALL, ids=ids)
def test_stability_function(tab):
    # step-based R agrees with the algebraic R(z) = 1 + z b^T (I - zB)^-1 1 of the original form
    zs = np.array([-0.5, -3 + 2j, 1j * 7.0, -50.0, -1e4 + 1e3j])
    Rs, Rh = _R_of_z(tab, zs)
    for z, r, rh in zip(zs, np.asarray(Rs), np.asarray(Rh)):
        assert abs(r - tab.stability_function(z)) < 1e-12 * max(1, abs(r))
        assert abs(rh - tab.stability_function(z, embedded=True)) < 1e-12 * max(1, abs(rh))
    # L-stability: R(-1e8) ~ 0 (solution and, reported, embedded)
    (r8,), (rh8,) = map(np.asarray, _R_of_z(tab, [-1e8]))
    # A-stability on the imaginary axis, y in [0, 1e6]
    yi = np.concatenate([np.linspace(0.0, 50.0, 5001), np.logspace(-3, 6, 3000)])
    Ri, Rhi = map(np.abs, map(np.asarray, _R_of_z(tab, 1j * yi)))
    # left half-plane grid: linear near the origin + logarithmic far out
    x = np.concatenate([-np.linspace(0, 30, 121), -np.logspace(-3, 6, 91)])
    y = np.concatenate([np.linspace(-30, 30, 241), np.logspace(-3, 6, 91), -np.logspace(-3, 6, 91)])
    Z = (x[:, None] + 1j * y[None, :]).ravel()
    Rz, Rhz = map(np.abs, map(np.asarray, _R_of_z(tab, Z)))
    assert abs(r8) < 1e-6
    assert Ri.max() <= 1 + 1e-12
    assert Rz.max() <= 1 + 1e-12


# ------------------------------------------------- cross-check of the step


def _nonstiff():
    """Manufactured non-autonomous nonlinear problem y' = g(y) + q(t) with
    q(t) = Y'(t) - g(Y(t)), exact solution Y(t)."""
    Y = lambda t: jnp.array([jnp.exp(jnp.sin(t)), jnp.cos(t) / (1 + 0.5 * t)])  # noqa: E731
    g = lambda y: jnp.array([y[0] * y[1], -y[0] ** 2 + 0.5 * y[1]])  # noqa: E731
    dY = jax.jacfwd(Y)
    f = lambda t, y: g(y) + dY(t) - g(Y(t))  # noqa: E731
    return f, Y


def _derivs(f, t, y):
    return f(t, y), jax.jacfwd(f, argnums=1)(t, y), jax.jacfwd(f, argnums=0)(t, y)


@pytest.mark.parametrize("tab", ALL, ids=ids)
def test_step_matches_untransformed_form(tab):
    """The transformed step equals a direct numpy implementation of
    (I - h gamma J) k_i = h f(t + alpha_i h, y + sum alpha_ij k_j) + h J sum_{j<i} gamma_ij k_j
    + gamma_i h^2 f_t, y_new = y + sum m_i k_i."""
    f, Y = _nonstiff()
    t, h = 0.3, 0.2
    y = Y(t) + jnp.array([0.01, -0.02])
    fy, J, ft = _derivs(f, t, y)
    y_new, err, _ = R.step(tab, f, t, y, h, ft, R.dense_solver(J, h, tab.gamma), f0=fy)
    al, G, m, mh = tab.original_form()
    J, ft, y = np.asarray(J), np.asarray(ft), np.asarray(y)
    M = np.eye(2) - h * tab.gamma * J
    ks = []
    for i in range(tab.n_stages):
        yi = y + sum(al[i, j] * ks[j] for j in range(i))
        rhs = h * np.asarray(f(t + al[i].sum() * h, jnp.asarray(yi))) + h * J @ sum(
            (G[i, j] * ks[j] for j in range(i)), np.zeros(2)) + G[i].sum() * h**2 * ft
        ks.append(np.linalg.solve(M, rhs))
    ref, ref_emb = y + sum(mi * k for mi, k in zip(m, ks)), y + sum(mi * k for mi, k in zip(mh, ks))
    np.testing.assert_allclose(np.asarray(y_new), ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.asarray(y_new - err), ref_emb, rtol=0, atol=1e-13)


# ------------------------------------------------------------ convergence


_RUNS = {}


def _fixed_step_run(tab, f, t0, y0, t1, n, embedded=False, theta=None, Y=None):
    """n equal steps; returns y(t1) and (if theta) the max dense-output error vs Y.  The step count,
    the times and theta are traced: one compilation serves every n of a convergence test."""
    key = (id(tab), f, Y, embedded, theta is None)
    if key not in _RUNS:
        def run(y0, t0, t1, n, theta):
            h = (t1 - t0) / n

            def body(k, carry):
                y, derr = carry
                t = t0 + k * h
                fy, J, ft = _derivs(f, t, y)
                y_new, err, dense = R.step(tab, f, t, y, h, ft, R.dense_solver(J, h, tab.gamma), f0=fy)
                if Y is not None:
                    yd = R.interpolate(tab, dense, y, y_new, theta)
                    derr = jnp.maximum(derr, jnp.max(jnp.abs(yd - Y(t + theta * h))))
                return (y_new - err if embedded else y_new), derr

            return jax.lax.fori_loop(0, n, body, (y0, jnp.zeros((), y0.dtype)))

        _RUNS[key] = jax.jit(run)
    return _RUNS[key](y0, t0, t1, jnp.int32(n), 0.0 if theta is None else theta)


@pytest.mark.parametrize("tab", ALL, ids=ids)
def test_convergence_nonstiff(tab):
    f, Y = _nonstiff()
    t0, t1, th = 0.0, 2.0, 0.37
    ns = np.array([20, 40, 80, 160, 320])
    hs = (t1 - t0) / ns
    e_sol, e_emb, e_dglob = [], [], []
    for n in ns:
        yn, de = _fixed_step_run(tab, f, t0, Y(t0), t1, int(n), theta=th, Y=Y)
        e_sol.append(float(jnp.max(jnp.abs(yn - Y(t1)))))
        e_dglob.append(float(de))
        ye, _ = _fixed_step_run(tab, f, t0, Y(t0), t1, int(n), embedded=True)
        e_emb.append(float(jnp.max(jnp.abs(ye - Y(t1)))))
    # local errors of one step from the exact solution (solution: h^(p+1); dense: h^(q+1))
    hl = 0.1 * 2.0 ** -np.arange(5)  # (the solution's h^(p+1) fit uses the first 4, above round-off)
    tl = 0.3
    one = jax.jit(lambda h: R.step(tab, f, tl, Y(tl), h, _derivs(f, tl, Y(tl))[2],
                                   R.dense_solver(_derivs(f, tl, Y(tl))[1], h, tab.gamma), f0=f(tl, Y(tl))))
    e_loc, e_dloc = [], []
    for h in hl:
        y1, _, dense = one(h)
        e_loc.append(float(jnp.max(jnp.abs(y1 - Y(tl + h)))))
        yd = R.interpolate(tab, dense, Y(tl), y1, th)
        e_dloc.append(float(jnp.max(jnp.abs(yd - Y(tl + th * h)))))
    s_sol, s_emb, s_dloc, s_dglob, s_loc = (slope(hs, e_sol), slope(hs, e_emb), slope(hl, e_dloc),
                                            slope(hs, e_dglob), slope(hl[:4], e_loc[:4]))
    assert abs(s_sol - tab.order) < 0.3
    assert abs(s_emb - tab.embedded_order) < 0.3
    assert abs(s_dloc - (tab.dense_order + 1)) < 0.3
    assert s_loc > tab.order + 0.7  # local h^(p+1); pre-asymptotic (upward) for Rodas4 on this problem
    assert abs(s_dglob - min(tab.order, tab.dense_order + 1)) < 0.3


# ------------------------------------------------------ Prothero-Robinson

# observed grid order on PR in the stiff regime (h |lambda| >> 1): the error is
# ~ C h^k / |lambda|, k = 1 for Rodas4/Rodas42/Rodas5, k = 3 for the "P" methods
# built for Prothero-Robinson / parabolic problems (see NOTES.md)
PR_ORDER = dict(Rodas4=1, Rodas4P=3, Rodas5P=3)


def _pr(lam):
    f = lambda t, y: lam * (y - jnp.sin(t)) + jnp.cos(t)  # noqa: E731
    jac = lambda t, y: jnp.full((1, 1), lam)  # noqa: E731
    dfdt = lambda t, y: -lam * jnp.cos(t) - jnp.sin(t)  # noqa: E731
    return f, jac, dfdt


def _pr_fixed(tab, lam, n, theta=0.37):
    """n steps on [0, 1]; returns |y_n - sin 1| and the max dense error at theta."""
    f, jac, dfdt = _pr(lam)
    h = 1.0 / n

    def body(k, carry):
        y, de = carry
        t = k * h
        y_new, _, dense = R.step(tab, f, t, y, h, dfdt(t, y), R.dense_solver(jac(t, y), h, tab.gamma), f0=f(t, y))
        yd = R.interpolate(tab, dense, y, y_new, theta)
        return y_new, jnp.maximum(de, jnp.abs(yd[0] - jnp.sin(t + theta * h)))

    y, de = jax.jit(lambda: jax.lax.fori_loop(0, n, body, (jnp.zeros(1), 0.0)))()
    return abs(float(y[0]) - np.sin(1.0)), float(de)


@pytest.mark.parametrize("tab", ALL, ids=ids)
def test_prothero_robinson(tab):
    lam = -1e6
    ns = np.array([10, 20, 40, 80, 160, 320])
    errs, derrs = map(np.array, zip(*[_pr_fixed(tab, lam, int(n)) for n in ns]))
    ok = errs > 1e-14  # fit above round-off only
    s, sd = slope(1.0 / ns[ok], errs[ok]), slope(1.0 / ns, derrs)
    e_stiffer = _pr_fixed(tab, -1e9, 20)[0]
    assert s > PR_ORDER[tab.name] - 0.3    # no order collapse: the error keeps decreasing with h
    assert np.all(np.diff(errs[ok]) < 0) and errs.max() < 1e-6
    assert e_stiffer <= errs[1]            # and does not grow with the stiffness
    # the dense output keeps its order q on the stiff problem, down to the grid error (~h^k/|lambda|)
    assert np.all(np.diff(derrs) < 0) and sd > min(tab.dense_order, PR_ORDER[tab.name]) - 0.3


# ------------------------------------------------ controller / error norm


def test_error_norm_and_controller():
    y, yn = (jnp.array([1.0, -2.0]), 3.0), (jnp.array([1.5, -1.0]), -4.0)
    err = (jnp.array([1e-6, 2e-6]), 1e-6)
    sk = np.array([1e-6 + 1e-3 * 1.5, 1e-6 + 1e-3 * 2.0, 1e-6 + 1e-3 * 4.0])
    ref = np.sqrt(np.mean((np.array([1e-6, 2e-6, 1e-6]) / sk) ** 2))
    assert abs(float(R.error_norm(err, y, yn, 1e-3, 1e-6)) - ref) < 1e-15
    h = 0.1
    assert float(R.propose(h, 1.0, 3)) == pytest.approx(0.09)
    assert float(R.propose(h, 0.0, 3)) == pytest.approx(0.6)       # fac_max
    assert float(R.propose(h, jnp.nan, 3)) == pytest.approx(0.02)  # fac_min
    assert float(R.propose(h, 1e3, 4)) == pytest.approx(0.09 * 1e3 ** -0.2)
    assert float(R.propose(h, 1e6, 4)) == pytest.approx(0.02)
    # Gustafsson: the error grew since the last step -> smaller than the I-controller
    assert float(R.propose(h, 0.5, 3, 0.1, 0.01)) < float(R.propose(h, 0.5, 3))
    hb = jax.vmap(lambda e: R.propose(h, e, 3))(jnp.array([0.5, 1.0, 2.0]))
    assert np.all(np.diff(np.asarray(hb)) < 0)


# ---------------------------------------------------- jit / vmap / pytree

N = 21


def _chain(t, y, k):
    """Tuple-of-scalars system: y0' = -k0 y0 + 1 + 0.5 sin t,
    y_i' = k_{i-1} y_{i-1} - k_i y_i - 0.1 y_i^2 (lower bidiagonal Jacobian)."""
    out = [-k[0] * y[0] + 1.0 + 0.5 * jnp.sin(t)]
    out += [k[i - 1] * y[i - 1] - k[i] * y[i] - 0.1 * y[i] ** 2 for i in range(1, N)]
    return tuple(out)


def _chain_step(tab, t, y, h, k):
    """One step with a leafwise (scalar) forward substitution for W = I/(h gamma) - J."""
    ig = 1.0 / (h * tab.gamma)
    diag = [ig + k[0]] + [ig + k[i] + 0.2 * y[i] for i in range(1, N)]

    def solve(v):
        u = [v[0] / diag[0]]
        for i in range(1, N):
            u.append((v[i] + k[i - 1] * u[i - 1]) / diag[i])
        return tuple(u)

    dfdt = (0.5 * jnp.cos(t),) + tuple(jnp.zeros_like(y[0]) for _ in range(1, N))
    y_new, err, dense = R.step(tab, lambda t, y: _chain(t, y, k), t, y, h, dfdt, solve, f0=_chain(t, y, k))
    en = R.error_norm(err, y, y_new, 1e-6, 1e-8)
    return y_new, err, R.interpolate(tab, dense, y, y_new, 0.37), en, R.propose(h, en, tab.embedded_order)


@pytest.mark.parametrize("tab", MAIN, ids=ids)
def test_jit_vmap_pytree(tab):
    B = 7
    rng = np.random.default_rng(0)
    k = tuple(jnp.asarray(10.0 ** rng.uniform(0, 4, B)) for _ in range(N))
    y = tuple(jnp.asarray(rng.uniform(0, 1, B)) for _ in range(N))
    t = jnp.asarray(rng.uniform(0, 1, B))
    h = jnp.asarray(10.0 ** rng.uniform(-3, -1, B))
    batched = jax.jit(jax.vmap(lambda t, y, h, k: _chain_step(tab, t, y, h, k)))(t, y, h, k)
    single = jax.jit(lambda t, y, h, k: _chain_step(tab, t, y, h, k))
    flat_f = lambda t, Y, kk: jnp.stack(_chain(t, tuple(Y), tuple(kk)))  # noqa: E731

    @jax.jit
    def flat_step(t, Y, h, kk):  # the same step with a dense LU of the autodiff Jacobian
        J = jax.jacfwd(flat_f, argnums=1)(t, Y, kk)
        ft = jax.jacfwd(flat_f, argnums=0)(t, Y, kk)
        return R.step(tab, lambda t, Y: flat_f(t, Y, kk), t, Y, h, ft, R.dense_solver(J, h, tab.gamma),
                      f0=flat_f(t, Y, kk))[0]

    worst, worst_flat = 0.0, 0.0
    for b in range(B):
        lane = lambda tr: jax.tree_util.tree_map(lambda x: x[b], tr)  # noqa: E731
        ref = single(t[b], lane(y), h[b], lane(k))
        for got, want in zip(jax.tree_util.tree_leaves(lane(batched)), jax.tree_util.tree_leaves(ref)):
            worst = max(worst, float(jnp.abs(got - want) / jnp.maximum(1.0, jnp.abs(want))))
        yf = flat_step(t[b], jnp.stack(lane(y)), h[b], jnp.stack(lane(k)))
        worst_flat = max(worst_flat, float(jnp.max(jnp.abs(yf - jnp.stack(ref[0])))))
    # batched and unbatched calls vectorise the stage loop's dot products differently; W has entries
    # up to ~1e4 here (k <= 1e4), which amplifies those ulp-level differences by ~1e3
    assert worst <= 1e-12
    assert worst_flat <= 1e-11
