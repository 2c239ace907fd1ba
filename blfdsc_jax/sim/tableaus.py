r"""Coefficients of the L-stable Rosenbrock (ROW / Rodas) methods, checked at construction.

The step that uses them is :mod:`blfdsc_jax.sim.rosenbrock`.  Facts taken from public sources
(named beside each table); the code is this project's.

Formulation (Hairer & Wanner, *Solving ODEs II*, Sect. IV.7, "transformed"
form; the same as Hairer's ``rodas.f`` and OrdinaryDiffEq.jl), for the
non-autonomous system  y' = f(t, y):

    W = I/(h*gamma) - J,          J = df/dy(t, y),   f_t = df/dt(t, y)

    W u_i = f(t + c_i h, y + sum_{j<i} a_ij u_j) + sum_{j<i} (C_ij / h) u_j
            + d_i h f_t                                   (i = 1..s)

    y_new = y + sum_i b_i u_i          err = sum_i btilde_i u_i
    y_emb = y_new - err                (embedded solution)

One Jacobian and one factorisation of W per step; every stage is a linear
solve, no Newton iteration.

Relation to the original form  (I - h gamma J) k_i = h f(t + alpha_i h,
y + sum alpha_ij k_j) + h J sum_{j<i} gamma_ij k_j + gamma_i h^2 f_t,
y_new = y + sum m_i k_i:  with Gamma = (gamma_ij) lower triangular (diagonal
gamma), u = Gamma k, and

    a = alpha Gamma^-1,  C = diag(1/gamma) - Gamma^-1,  b = m Gamma^-1,
    c_i = alpha_i = sum_j alpha_ij,  d_i = gamma_i = sum_{j<=i} gamma_ij.

The f_t term is exactly what the autonomous method gives on the augmented
system (t, y)' = (1, f), so the order is the same for non-autonomous problems
(only if c and d are consistent with A and C, which the tableau checks).

Sign convention of W: this module (like Hairer's DECOMR, E = I/(h gamma) - J)
uses the "positive" W = I/(h gamma) - J, so u_i = W^{-1} rhs_i.
OrdinaryDiffEq.jl builds W = J - I/(h gamma) and solves u_i = -W^{-1} rhs_i;
the two are identical.  For dissipative problems (spectrum of J in Re <= 0)
the eigenvalues of our W have real part >= 1/(h gamma) > 0.

Dense output (Hairer's CONTRO, OrdinaryDiffEq's Rodas interpolants), with
D_k = sum_j H_kj u_j (k = 1..m):

    y(t + theta h) ~ (1-theta) y + theta [y_new + (1-theta)(D_1 + theta D_2
                      + theta^2 D_3 + ...)].

The tableau stores the coefficients only; every consistency condition
(shapes, strict lower triangularity, c and d against A and C, the order
conditions of the solution, the embedded solution and the dense output, via
rooted trees; each declared order must be exact) is checked at construction.

Everything in ``step`` / ``interpolate`` / ``error_norm`` / ``propose`` is
written with ``jax.tree_util.tree_map`` and scalar coefficients: leaves are
never stacked, so a state that is a tuple of scalars becomes a tuple of (B,)
arrays under ``jax.vmap`` and nothing else changes.  Use float64
(``jax.config.update("jax_enable_x64", True)``).
"""
from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np

# --------------------------------------------------------------------------
# Order conditions (rooted trees), used by the tableau's own checks.
# --------------------------------------------------------------------------


@lru_cache(maxsize=None)
def rooted_trees(n: int) -> tuple:
    """All rooted trees with n vertices; a tree is the sorted tuple of its
    children (the leaf is ``()``)."""
    if n == 1:
        return ((),)

    def grow(t):  # every way of attaching one new leaf to t
        out = {tuple(sorted(t + ((),)))}
        for i, ch in enumerate(t):
            for g in grow(ch):
                out.add(tuple(sorted(t[:i] + (g,) + t[i + 1:])))
        return out

    return tuple(sorted(set().union(*(grow(t) for t in rooted_trees(n - 1)))))


def _size(t) -> int:
    return 1 + sum(_size(ch) for ch in t)


def _density(t) -> int:
    return _size(t) * math.prod(_density(ch) for ch in t)


def _weights(t, alpha, beta):
    """Elementary weight vector Phi(t) of a Rosenbrock method: a vertex with
    exactly one child uses beta = alpha + Gamma (diagonal included, the
    Jacobian term), a vertex with >= 2 children uses alpha."""
    if not t:
        return np.ones(alpha.shape[0])
    if len(t) == 1:
        return beta @ _weights(t[0], alpha, beta)
    return np.prod([alpha @ _weights(ch, alpha, beta) for ch in t], axis=0)


def order_residuals(weights, alpha, beta, max_order, theta=1.0):
    """max_t |weights . Phi(t) - theta^|t| / gamma(t)| for each order 1..max_order."""
    return [max(abs(weights @ _weights(t, alpha, beta) - theta**n / _density(t))
                for t in rooted_trees(n)) for n in range(1, max_order + 1)]


def achieved_order(weights, alpha, beta, tol=1e-10, max_order=6, theta=1.0):
    """Largest p such that all order conditions up to p hold to ``tol``."""
    p = 0
    for r in order_residuals(weights, alpha, beta, max_order, theta):
        if r > tol:
            break
        p += 1
    return p


# --------------------------------------------------------------------------
# Tableau
# --------------------------------------------------------------------------

_TOL = 1e-10  # the published coefficients have 16 significant digits


def _floats(v):
    return tuple(float(x) for x in v)


@dataclasses.dataclass(frozen=True)
class RosenbrockTableau:
    """Transformed Rosenbrock coefficients (see the module docstring).

    A, C: (s, s) strictly lower triangular; b, btilde, c, d: (s,); H: (m, s)
    dense-output rows (m may be 0).  ``err = sum btilde_i u_i`` is
    y_new - y_embedded.  Stored as tuples of floats, so a tableau is hashable
    (usable as a static jit argument).  ``order``/``embedded_order``/
    ``dense_order`` are the classical (non-stiff) orders and are verified
    against the order conditions at construction.
    """

    name: str
    order: int
    embedded_order: int
    dense_order: int
    gamma: float
    A: tuple
    C: tuple
    b: tuple
    btilde: tuple
    c: tuple
    d: tuple
    H: tuple
    source: str = ""

    @property
    def n_stages(self) -> int:
        return len(self.b)

    def __post_init__(self):
        for k in ("b", "btilde", "c", "d"):  # normalise to (nested) tuples of floats
            object.__setattr__(self, k, _floats(getattr(self, k)))
        for k in ("A", "C", "H"):
            object.__setattr__(self, k, tuple(_floats(r) for r in getattr(self, k)))
        object.__setattr__(self, "gamma", float(self.gamma))
        s = len(self.b)
        if s < 1 or not self.gamma > 0:
            raise ValueError(f"{self.name}: need s >= 1 and gamma > 0")
        for k in ("btilde", "c", "d"):
            if len(getattr(self, k)) != s:
                raise ValueError(f"{self.name}: {k} must have length {s}")
        for k in ("A", "C"):
            M = getattr(self, k)
            if len(M) != s or any(len(r) != s for r in M):
                raise ValueError(f"{self.name}: {k} must be {s}x{s}")
            if any(M[i][j] != 0.0 for i in range(s) for j in range(i, s)):
                raise ValueError(f"{self.name}: {k} must be strictly lower triangular")
        if any(len(r) != s for r in self.H):
            raise ValueError(f"{self.name}: H rows must have length {s}")
        if not all(math.isfinite(x) for x in self.b + self.btilde + self.c + self.d
                   + sum(self.A + self.C + self.H, ())):
            raise ValueError(f"{self.name}: non-finite coefficient")
        alpha, Gamma, m, mhat = self.original_form()
        # c_i = sum_j alpha_ij and d_i = sum_{j<=i} gamma_ij (non-autonomous consistency)
        for k, ref in (("c", alpha.sum(1)), ("d", Gamma.sum(1))):
            err = np.max(np.abs(np.array(getattr(self, k)) - ref))
            if err > 1e-9:
                raise ValueError(f"{self.name}: {k} inconsistent with A, C (max diff {err:.2e})")
        beta = alpha + Gamma
        checks = [("solution", [(m, 1.0)], self.order), ("embedded", [(mhat, 1.0)], self.embedded_order)]
        if self.H:  # dense residuals are polynomials in theta of degree <= len(H) + 5
            thetas = np.linspace(0.05, 0.95, len(self.H) + 6)
            checks.append(("dense", [(self.dense_weights(th) @ Gamma, th) for th in thetas], self.dense_order))
        elif self.dense_order != 1:
            raise ValueError(f"{self.name}: without H the dense output is linear, order 1")
        for what, cases, p in checks:  # the declared order must be exact (checked up to 6)
            res = np.max([order_residuals(w, alpha, beta, min(p + 1, 6), th) for w, th in cases], axis=0)
            if p < 1 or res[:p].max() > _TOL or (p < 6 and res[p] <= _TOL):
                raise ValueError(f"{self.name}: {what} order is not {p}: residuals {res}")

    # ---- derived quantities (numpy, for checks and tests) ---------------
    def original_form(self):
        """(alpha, Gamma, m, mhat) of the untransformed method:
        Gamma = (I/gamma - C)^-1, alpha = A Gamma, m = b Gamma, mhat = (b - btilde) Gamma."""
        s = self.n_stages
        Gamma = np.linalg.inv(np.eye(s) / self.gamma - np.array(self.C))
        Gamma = np.tril(Gamma)
        b, bt = np.array(self.b), np.array(self.btilde)
        return np.array(self.A) @ Gamma, Gamma, b @ Gamma, (b - bt) @ Gamma

    def dense_weights(self, theta):
        """w(theta) with y(t + theta h) = y + sum_j w_j u_j."""
        H = np.array(self.H).reshape(-1, self.n_stages)
        poly = sum(theta**k * H[k] for k in range(H.shape[0])) if len(H) else 0.0
        return theta * np.array(self.b) + theta * (1 - theta) * poly

    def stability_function(self, z, embedded=False):
        """R(z) = 1 + z w^T (I - z B)^-1 1, B = alpha + Gamma (complex numpy);
        z = numpy.inf gives R(inf) = 1 - w^T B^-1 1."""
        alpha, Gamma, m, mhat = self.original_form()
        B, w = alpha + Gamma, (mhat if embedded else m)
        one = np.ones(self.n_stages)
        if np.isinf(z):
            return 1.0 - w @ np.linalg.solve(B, one)
        return 1.0 + z * (w @ np.linalg.solve(np.eye(self.n_stages) - z * B, one))


def _rodas(name, order, embedded_order, dense_order, gamma, A_rows, C_rows, c, d, H, source):
    """Stiffly accurate Rodas layout: rows of the strictly lower A and C (row i
    has i entries, row 0 omitted); y_new = y + sum a_sj u_j + u_s, err = u_s
    (the embedded solution is the argument of the last stage)."""
    s = len(A_rows) + 1
    sq = lambda rows: tuple(tuple(r) + (0.0,) * (s - len(r)) for r in ((),) + tuple(rows))  # noqa: E731
    b = tuple(A_rows[-1]) + (1.0,)
    return RosenbrockTableau(name, order, embedded_order, dense_order, gamma, sq(A_rows), sq(C_rows),
                             b, (0.0,) * (s - 1) + (1.0,), c, d, H, source)


# RODAS (Hairer & Wanner II, Sect. VI.4, p. 452), "Rodas4":
# luchr/ODEInterface.jl, src/rodas.f (Hairer's rodas.f, version of Oct 28 1996),
# SUBROUTINE ROCOE, METH=1 (A, C, GAMMA, C2..C4, D1..D4, D21..D35).
# Identical to SciML/OrdinaryDiffEq.jl
# lib/OrdinaryDiffEqRosenbrockTableaus/src/rosenbrock_tableaus.jl (RODAS4*).
RODAS4 = _rodas(
    "Rodas4", 4, 3, 3, 0.25,
    A_rows=(
        (1.544,),
        (0.9466785280815826, 0.2557011698983284),
        (3.314825187068521, 2.896124015972201, 0.9986419139977817),
        (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950),
        (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950, 1.0),
    ),
    C_rows=(
        (-5.6688,),
        (-2.430093356833875, -0.2063599157091915),
        (-0.1073529058151375, -9.594562251023355, -20.47028614809616),
        (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160),
        (8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054),
    ),
    c=(0.0, 0.386, 0.21, 0.63, 1.0, 1.0),
    d=(0.25, -0.1043, 0.1035, -0.3620000000000023e-01, 0.0, 0.0),
    H=(
        (10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823, 1.025137723295662, 0.0),
        (-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386, -6.594389125716872, 0.0),
    ),
    source="Hairer rodas.f ROCOE METH=1 (luchr/ODEInterface.jl src/rodas.f)",
)

# RODASP / "Rodas4P" (G. Steinebach 1995, order 4 also for linear parabolic
# problems, Prothero-Robinson-type conditions): rodas.f ROCOE METH=3
# (luchr/ODEInterface.jl, src/rodas.f); = OrdinaryDiffEq.jl RODAS4P*.
RODAS4P = _rodas(
    "Rodas4P", 4, 3, 3, 0.25,
    A_rows=(
        (3.0,),
        (1.831036793486759, 0.4955183967433795),
        (2.304376582692669, -0.05249275245743001, -1.176798761832782),
        (-7.170454962423024, -4.741636671481785, -16.31002631330971, -1.062004044111401),
        (-7.170454962423024, -4.741636671481785, -16.31002631330971, -1.062004044111401, 1.0),
    ),
    C_rows=(
        (-12.0,),
        (-8.791795173947035, -2.207865586973518),
        (10.81793056857153, 6.780270611428266, 19.53485944642410),
        (34.19095006749676, 15.49671153725963, 54.74760875964130, 14.16005392148534),
        (34.62605830930532, 15.30084976114473, 56.99955578662667, 18.40807009793095, -5.714285714285717),
    ),
    c=(0.0, 0.75, 0.21, 0.63, 1.0, 1.0),
    d=(0.25, -0.5, -0.023504, -0.0362, 0.0, 0.0),
    H=(
        (25.09876703708589, 11.62013104361867, 28.49148307714626, -5.664021568594133, 0.0, 0.0),
        (1.638054557396973, -0.7373619806678748, 8.477918219238990, 15.99253148779520, -1.882352941176471, 0.0),
    ),
    source="Hairer rodas.f ROCOE METH=3, Steinebach 1995 (luchr/ODEInterface.jl src/rodas.f)",
)

# Rodas5P (G. Steinebach, BIT Numer. Math. 63:27, 2023), 4th-order dense output:
# SciML/OrdinaryDiffEq.jl lib/OrdinaryDiffEqRosenbrock/src/rosenbrock_tableaus.jl
# (RODAS5PA/C/c/d/H, commit 47ab74d).
RODAS5P = _rodas(
    "Rodas5P", 5, 4, 4, 0.21193756319429014,
    A_rows=(
        (3.0,),
        (2.849394379747939, 0.45842242204463923),
        (-6.954028509809101, 2.489845061869568, -10.358996098473584),
        (2.8029986275628964, 0.5072464736228206, -0.3988312541770524, -0.04721187230404641),
        (-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946),
        (-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946,
         1.0),
        (-7.502846399306121, 2.561846144803919, -11.627539656261098, -0.18268767659942256, 0.030198172008377946,
         1.0, 1.0),
    ),
    C_rows=(
        (-14.155112264123755,),
        (-17.97296035885952, -2.859693295451294),
        (147.12150275711716, -1.41221402718213, 71.68940251302358),
        (165.43517024871676, -0.4592823456491126, 42.90938336958603, -5.961986721573306),
        (24.854864614690072, -3.0009227002832186, 47.4931110020768, 5.5814197821558125, -0.6610691825249471),
        (30.91273214028599, -3.1208243349937974, 77.79954646070892, 34.28646028294783, -19.097331116725623,
         -28.087943162872662),
        (37.80277123390563, -3.2571969029072276, 112.26918849496327, 66.9347231244047, -40.06618937091002,
         -54.66780262877968, -9.48861652309627),
    ),
    c=(0.0, 0.6358126895828704, 0.4095798393397535, 0.9769306725060716, 0.4288403609558664, 1.0, 1.0, 1.0),
    d=(0.21193756319429014, -0.42387512638858027, -0.3384627126235924, 1.8046452872882734, 2.325825639765069,
       0.0, 0.0, 0.0),
    H=(
        (25.948786856663858, -2.5579724845846235, 10.433815404888879, -2.3679251022685204, 0.524948541321073,
         1.1241088310450404, 0.4272876194431874, -0.17202221070155493),
        (-9.91568850695171, -0.9689944594115154, 3.0438037242978453, -24.495224566215796, 20.176138334709044,
         15.98066361424651, -6.789040303419874, -6.710236069923372),
        (11.419903575922262, 2.8879645146136994, 72.92137995996029, 80.12511834622643, -52.072871366152654,
         -59.78993625266729, -0.15582684282751913, 4.883087185713722),
    ),
    source="Steinebach 2023; SciML/OrdinaryDiffEq.jl lib/OrdinaryDiffEqRosenbrock/src/rosenbrock_tableaus.jl",
)


TABLEAUS = {t.name.lower(): t for t in (RODAS4, RODAS4P, RODAS5P)}
"""The shipped methods by scheme name (``rodas4``, ``rodas4p``, ``rodas5p``)."""
