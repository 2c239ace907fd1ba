"""The linear algebra of a Rosenbrock step: W = I/(hγ) − J, factored by a reduced elimination.

The closed loop is second order: for the positions q = (ζ, η, η_c) the vector field is exactly
q̇ = v with v = (ζ̇, η̇, η̇_c), so 9 of the 21 rows of J = ∂f/∂x are rows of the identity.  With
the other unknowns w = (v, e_f) (12 numbers) and σ = 1/(hγ),

    σ a_q − a_v = r_q,   −F_q a_q + (σ I − F_w) a_w = r_w,      F_q = ∂ẇ/∂q (12×9), F_w = ∂ẇ/∂w (12×12),

eliminating a_q = (r_q + a_v)/σ leaves the 12×12 Schur complement

    S a_w = r_w + F_q r_q / σ,   S = σ I − F_w − F_q P / σ,        (P picks v out of w)

which is factored by Gaussian elimination without pivoting, written out entry by entry: every
entry is a scalar of the lane (a (B,) vector under ``vmap``), so the batch is the innermost,
contiguous axis of every operation, and nothing calls batched LAPACK on tiny matrices (which
costs ~2.8× more per step, measured in the issue's prototype).  No pivoting is safe here because
S is dominated by its diagonal blocks for the dissipative closed loop (σ plus the attitude
loop's K_η/I and the filter's α_τ/τ₁ terms); :func:`residual` and the tests
check the solve against a dense pivoted LU along trajectories
(``tests/test_stiff.py``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..model.closed_loop import STATE_NAMES

_FIELD = {name: i for i, name in enumerate(STATE_NAMES)}


def _idx(name):
    f = _FIELD[name]
    return [3 * f, 3 * f + 1, 3 * f + 2]


Q = _idx("zeta") + _idx("eta") + _idx("eta_c")
"""Flat indices (ravel order of the State: field-major, x y z) of the positions q."""
V = _idx("zeta_dot") + _idx("eta_dot") + _idx("eta_c_dot")
"""Flat indices of the velocities v, in the order of Q (q̇_k = v_k)."""
W_ORDER = _idx("eta_dot") + _idx("eta_c_dot") + _idx("zeta_dot") + _idx("e_f")
"""Flat indices of w, in elimination order: the stiff attitude rates first (largest pivots)."""
N = 21


CALL_PARAMS = ("jaxpr", "call_jaxpr", "fun_jaxpr")
"""Parameters under which call-like primitives (jit, custom_jvp, checkpoint) carry their body."""


def _deps(jaxpr, in_deps):
    """Which inputs each output of ``jaxpr`` depends on (frozensets of input ids).

    Exact through calls (their bodies are walked); any other primitive is taken to make every
    output depend on every input, which can only over-estimate a dependency, never miss one.
    """
    env = {}

    def read(v):
        return env.get(v, frozenset()) if not hasattr(v, "val") else frozenset()

    for v, d in zip(jaxpr.invars, in_deps):
        env[v] = d
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        body = next((eqn.params[k] for k in CALL_PARAMS if k in eqn.params), None)
        inner = getattr(body, "jaxpr", body)
        if hasattr(inner, "eqns") and len(inner.invars) == len(ins) and len(inner.outvars) == len(eqn.outvars):
            outs = _deps(inner, ins)
        else:
            union = frozenset().union(*ins) if ins else frozenset()
            outs = [union] * len(eqn.outvars)
        for v, d in zip(eqn.outvars, outs):
            env[v] = d
    return [read(v) for v in jaxpr.outvars]


def jacobian_pattern(f, t, x) -> tuple:
    """The structural sparsity of ∂f/∂x: a (21, 21) tuple of bools, from the jaxpr of f(t, x).

    ``x`` is a State of 21 scalar leaves (or abstract values of one).  Entry (i, j) is False only
    when output i cannot depend on input j through any operation, whatever the state and the
    parameters (e.g. the componentwise filter (11) of e_f, or the reference yaw ψ_d(t) in η_d).
    """
    leaves, treedef = jax.tree_util.tree_flatten(x)
    closed = jax.make_jaxpr(lambda t, *xs: jax.tree_util.tree_leaves(f(t, jax.tree_util.tree_unflatten(treedef, xs))))(
        t, *leaves)
    n_const = len(closed.jaxpr.invars) - len(leaves) - 1
    in_deps = [frozenset()] * (n_const + 1) + [frozenset([j]) for j in range(len(leaves))]
    outs = _deps(closed.jaxpr, in_deps)
    return tuple(tuple(j in outs[i] for j in range(len(leaves))) for i in range(len(outs)))


class Plan(NamedTuple):
    """The static elimination plan of S: an order of the w unknowns and S's nonzero structure."""

    order: tuple  # flat indices of w, in elimination order
    nonzero: tuple  # (12, 12) bools: S[i][j] structurally nonzero (fill-in included), in that order
    v_of_q: tuple  # for each position k in Q, the position of its velocity in ``order``


BLOCKS = (_idx("eta_c_dot"), _idx("e_f"), _idx("zeta_dot"), _idx("eta_dot"))
"""The w unknowns in blocks of three; :func:`plan` tries every order of the blocks."""


def plan(pattern) -> Plan:
    """The block order of w with the fewest multiply-adds in the factorisation (S's structure
    from ``pattern``, the structural sparsity of J, plus σI and the −F_q P/σ term)."""
    import itertools

    best = None
    for blocks in itertools.permutations(BLOCKS):
        order = tuple(i for b in blocks for i in b)
        v_of_q = tuple(order.index(V[k]) for k in range(len(Q)))
        n = len(order)
        nz = [[i == j or pattern[order[i]][order[j]] for j in range(n)] for i in range(n)]
        for k, j in enumerate(v_of_q):
            for i in range(n):
                nz[i][j] = nz[i][j] or pattern[order[i]][Q[k]]
        ops = 0
        for k in range(n):  # symbolic elimination: fill-in and cost
            for i in range(k + 1, n):
                if nz[i][k]:
                    for j in range(k + 1, n):
                        if nz[k][j]:
                            nz[i][j] = True
                            ops += 1
        if best is None or ops < best[0]:
            best = (ops, Plan(order, tuple(tuple(r) for r in nz), v_of_q))
    return best[1]


DENSE_PLAN = Plan(tuple(W_ORDER), tuple(tuple(True for _ in range(12)) for _ in range(12)),
                  tuple(W_ORDER.index(V[k]) for k in range(len(Q))))
"""A plan that assumes nothing about J (every entry of S nonzero): the reference for tests."""


class Factored(NamedTuple):
    """The factored W of one lane: the unit-lower and upper triangles of S, F_q and σ."""

    L: Any  # rows of scalars (strictly lower part, None where structurally zero; unit diagonal)
    U: Any  # rows of scalars (diagonal and above, None where structurally zero)
    Fq: Any  # 12 × 9 scalars (None where structurally zero)
    sigma: Any
    plan: Plan


def factor(J, sigma, pl: Plan = DENSE_PLAN) -> Factored:
    """Factor W = σI − J given the dense (21, 21) Jacobian of one lane (scalar-form LU of S,
    skipping the entries the plan knows to be zero)."""
    order, nz = pl.order, pl.nonzero
    n = len(order)
    Fq = [[J[order[i], Q[k]] if nz[i][pl.v_of_q[k]] else None for k in range(len(Q))] for i in range(n)]
    S = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(n):
            if nz[i][j]:
                S[i][j] = (sigma if i == j else 0.0) - J[order[i], order[j]]
    inv_sigma = 1.0 / sigma
    for k, j in enumerate(pl.v_of_q):  # − F_q P/σ: column j of w is the velocity of position k
        for i in range(n):
            if Fq[i][k] is not None:
                S[i][j] = S[i][j] - Fq[i][k] * inv_sigma
    L = [[None] * i for i in range(n)]
    for k in range(n):  # Doolittle without pivoting, on the structural nonzeros only
        inv = 1.0 / S[k][k]
        for i in range(k + 1, n):
            if S[i][k] is None:
                continue
            m = S[i][k] * inv
            L[i][k] = m
            for j in range(k + 1, n):
                if S[k][j] is not None:
                    S[i][j] = -m * S[k][j] if S[i][j] is None else S[i][j] - m * S[k][j]
    U = tuple(tuple(S[i][i:]) for i in range(n))
    return Factored(tuple(tuple(r) for r in L), U, tuple(tuple(r) for r in Fq), sigma, pl)


def solve(fac: Factored, r):
    """W⁻¹ r for a list of 21 scalars r (ravel order); returns a list of 21 scalars."""
    order = fac.plan.order
    n = len(order)
    inv_sigma = 1.0 / fac.sigma
    rq = [r[i] * inv_sigma for i in Q]
    y = []
    for i in range(n):  # forward: L y = r_w + F_q r_q / σ
        acc = r[order[i]]
        for k, rk in enumerate(rq):
            if fac.Fq[i][k] is not None:
                acc = acc + fac.Fq[i][k] * rk
        for j in range(i):
            if fac.L[i][j] is not None:
                acc = acc - fac.L[i][j] * y[j]
        y.append(acc)
    w = [None] * n
    for i in reversed(range(n)):  # backward: U a_w = y
        acc = y[i]
        row = fac.U[i]
        for j in range(i + 1, n):
            if row[j - i] is not None:
                acc = acc - row[j - i] * w[j]
        w[i] = acc / row[0]
    out = [None] * N
    for i, idx in enumerate(order):
        out[idx] = w[i]
    for k, j in enumerate(fac.plan.v_of_q):  # a_q = (r_q + a_v)/σ
        out[Q[k]] = rq[k] + w[j] * inv_sigma
    return out


def solver(J, sigma, pl: Plan = DENSE_PLAN):
    """``solve(tree)``: W⁻¹ applied to a State-like pytree of 21 scalars (ravel order of its leaves)."""
    fac = factor(J, sigma, pl)

    def apply(tree):
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        return jax.tree_util.tree_unflatten(treedef, solve(fac, leaves))

    return apply


def residual(J, sigma, r, x):
    """max |(σI − J) x − r| / max |r|: how well ``x`` solves W x = r (dense arrays; diagnostics)."""
    W = sigma * jnp.eye(N, dtype=J.dtype) - J
    return jnp.max(jnp.abs(W @ x - r)) / jnp.maximum(jnp.max(jnp.abs(r)), 1e-300)
