"""Peer: numbalsoda's LSODA (C++, ``pip install .[bench]``, needs gfortran to build) on a numba right-hand side.

What a researcher who cares about speed writes without the project: the closed loop as one scalar
``numba.cfunc`` (positions (10)-(15), DSC filter (18), attitude law (23)-(27), vehicle (1)-(2),
the involute reference with ψ_d = 0; the state in the project's order ζ, ζ̇, e_f, η, η̇, η_c, η̇_c),
its parameters passed through numbalsoda's ``data`` array, and ``numbalsoda.lsoda`` called once
per trajectory from Python.  LSODA builds its Jacobian by finite differences of that cfunc.

Before anything is timed the port checks itself against the tests' independent NumPy reference
(``tests/reference_impl.py``, Newton-Euler body rates, SciPy's LSODA): the right-hand side on
random states, and the final state of the paper case (:func:`self_check`); it refuses to report
(:class:`SelfCheckFailed`) if either disagrees.  In the suite (:func:`bench_numbalsoda`) it then
walks a tolerance ladder (rtol = atol, loosest first) on the accuracy lanes, and the loosest entry
meeting each accuracy tier (final position error ≤ 1e-6 m, ≤ 1e-9 m, and the suite's float64
target) is its row; per trajectory on one core, credited with two ideal processes on the two cores
as scipy is.  It also measures the numba RHS alone in ns per evaluation (:func:`rhs_ns_per_eval`)
and counts LSODA's evaluations per trajectory, so the RHS share of its time is known.

Stand-alone (the smoke test runs this)::

    python benchmarks/peer_numbalsoda.py [--horizon 10] [--tols 1e-5,...,1e-12] [--repeat 3] [--lanes 1]

self-checks on the paper case over ``--horizon`` s, then walks the tolerances on the paper case
(``--lanes 8``: the suite's 8 accuracy lanes), error against the NumPy reference, and prints ms per
trajectory, the loosest tolerance of each tier and the RHS's ns per evaluation.

Nothing heavy is imported at module level (the suite imports this module before it pins itself).
"""

from __future__ import annotations

import os
import sys
import time

if __name__ == "__main__" and __package__ in (None, ""):  # run as a script: import the package
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    __package__ = "benchmarks"

from .harness import REPO, CpuMeter, log  # noqa: E402

NOT_INSTALLED = "numbalsoda not installed (pip install .[bench], needs gfortran)"
G = 9.81
N_STATE = 21
# the data array: one lane's parameters, in this order (K_eta, A_eta: one entry per Euler axis),
# then one slot the counting variant of the RHS increments per evaluation
DATA_KEYS = ("mass", "Ixx", "Iyy", "Izz", "k_zeta", "alpha_zeta", "gamma_zeta", "K_eta", "A_eta", "tau1", "tau2",
             "alpha_tau", "k_theta")
(MASS, IXX, IYY, IZZ, KZ, AZ, GZ, K0, A0, TAU1, TAU2, ATAU, KTH) = (0, 1, 2, 3, 4, 5, 6, 7, 10, 13, 14, 15, 16)
N_DATA = 18
COUNT = 17
# the port is the paper's nominal closed loop: no plant mismatch, no disturbances
NOMINAL = {"plant_mass": "mass", "plant_Ixx": "Ixx", "plant_Iyy": "Iyy", "plant_Izz": "Izz"}
DISTURBANCES = ("force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z")
# self-check tolerances (justified in self_check)
RHS_REL_TOL = 1e-11
FINAL_TOL = 1e-8  # per component of the final state, scaled by 1 + |x|
CHECK_SOLVER_TOL = 1e-12  # rtol = atol of both solvers in the final-state check
# the accuracy tiers of issue 24 (final position error, m)
TIERS = {"1e-6": 1e-6, "1e-9": 1e-9}


class SelfCheckFailed(RuntimeError):
    """The numba port disagrees with the NumPy reference: its timings are not reported."""


def available():
    """None if numba and numbalsoda import, else the reason."""
    try:
        import numba  # noqa: F401
        import numbalsoda  # noqa: F401
    except ImportError:
        return NOT_INSTALLED
    return None


# --------------------------------------------------------------------------------------------
# the port
# --------------------------------------------------------------------------------------------

class Port:
    """The compiled numba right-hand side: ``rhs(t, u, du, p)`` on arrays (njit), the cfunc of it
    that numbalsoda calls (``address``), a counting cfunc (``count_address``: increments
    ``data[COUNT]``), and ``loop`` (n evaluations, for the ns per evaluation)."""

    def __init__(self):
        t0 = time.perf_counter()
        import numba as nb
        import numpy as np
        from numbalsoda import lsoda, lsoda_sig

        self.np, self.lsoda = np, lsoda
        rhs = _make_rhs(nb)
        self.rhs = rhs

        @nb.cfunc(lsoda_sig)
        def cf(t, u_, du_, p_):
            rhs(t, nb.carray(u_, (N_STATE,)), nb.carray(du_, (N_STATE,)), nb.carray(p_, (N_DATA,)))

        @nb.cfunc(lsoda_sig)
        def cf_count(t, u_, du_, p_):
            p = nb.carray(p_, (N_DATA,))
            p[COUNT] += 1.0
            rhs(t, nb.carray(u_, (N_STATE,)), nb.carray(du_, (N_STATE,)), p)

        @nb.njit
        def loop(ts, X, p, n):
            """n evaluations cycling over the states X[j] at times ts[j]; returns a sum of outputs so
            that no evaluation can be dropped."""
            du = np.empty(N_STATE)
            s = 0.0
            m = ts.shape[0]
            for k in range(n):
                j = k % m
                rhs(ts[j], X[j], du, p)
                s += du[k % N_STATE]
            return s

        self.cf, self.cf_count, self.loop = cf, cf_count, loop
        self.address, self.count_address = cf.address, cf_count.address
        u0 = np.zeros(N_STATE)
        p0 = np.ones(N_DATA)
        loop(np.zeros(1), u0[None, :], p0, 1)  # compile the loop and lsoda's njit driver now
        self.solve(self.address, u0, p0, 1e-3, 1e-6, 1e-6)
        self.compile_s = time.perf_counter() - t0

    def solve(self, address, u0, data, T, rtol, atol):
        """(u(T), success) by numbalsoda's LSODA from u(0) = u0 (the user's call)."""
        np = self.np
        usol, ok = self.lsoda(address, u0, np.array([0.0, T]), data=data, rtol=rtol, atol=atol, mxstep=10**7)
        return usol[-1], bool(ok)


def _make_rhs(nb):
    """The scalar right-hand side ``rhs(t, u, du, p)`` as numba compiles it (written as a user would)."""
    from math import atan, cos, cosh, sin, sqrt, tanh

    @nb.njit(inline="always")
    def J(sphi, cphi, sth, cth, v0, v1, v2):  # ω = J(η) η̇ of (2)
        return v0 - sth * v2, cphi * v1 + sphi * cth * v2, -sphi * v1 + cphi * cth * v2

    @nb.njit(inline="always")
    def JT(sphi, cphi, sth, cth, w0, w1, w2):
        return w0, cphi * w1 - sphi * w2, -sth * w0 + sphi * cth * w1 + cphi * cth * w2

    @nb.njit(inline="always")
    def V(sphi, cphi, sth, cth, dphi, dth, I0, I1, I2, W0, W1, W2, v0, v1, v2):
        """Jᵀ (I J̇ v − (I J η̇) × (J v)), the Coriolis term of (2); W = I J η̇."""
        jd0 = -cth * dth * v2
        jd1 = -sphi * dphi * v1 + (cphi * cth * dphi - sphi * sth * dth) * v2
        jd2 = -cphi * dphi * v1 + (-sphi * cth * dphi - cphi * sth * dth) * v2
        j0, j1, j2 = J(sphi, cphi, sth, cth, v0, v1, v2)
        c0, c1, c2 = W1 * j2 - W2 * j1, W2 * j0 - W0 * j2, W0 * j1 - W1 * j0
        return JT(sphi, cphi, sth, cth, I0 * jd0 - c0, I1 * jd1 - c1, I2 * jd2 - c2)

    @nb.njit
    def rhs(t, u, du, p):
        m, kz, az, gz = p[MASS], p[KZ], p[AZ], p[GZ]
        # involute reference, ψ_d = 0
        s, c = sin(t), cos(t)
        zd0, zd1, zd2 = 5.0 * (c + t * s), 5.0 * (s - t * c), t
        vd0, vd1, vd2 = 5.0 * t * c, 5.0 * t * s, 1.0
        ad0, ad1, ad2 = 5.0 * (c - t * s), 5.0 * (s + t * c), 0.0
        # position loop (10)-(12), desired attitude (14)-(15)
        e0, e1, e2 = zd0 - u[0], zd1 - u[1], zd2 - u[2]
        ed0, ed1, ed2 = vd0 - u[3], vd1 - u[4], vd2 - u[5]
        te0, te1, te2 = tanh(e0), tanh(e1), tanh(e2)
        tf0, tf1, tf2 = tanh(u[6]), tanh(u[7]), tanh(u[8])
        T0 = m * (ad0 + 2.0 * te0 - kz * tf0)
        T1 = m * (ad1 + 2.0 * te1 - kz * tf1)
        T2 = m * (ad2 + 2.0 * te2 - kz * tf2 + G)
        phi_d = atan(-T1 / sqrt(T0 * T0 + T2 * T2))
        theta_d = atan(T0 / T2)
        psi_d = 0.0
        ch = cosh(u[6])
        du[6] = ch * ch * (-kz * (ed0 + az * te0 + tf0) + te0 - gz * tf0)
        ch = cosh(u[7])
        du[7] = ch * ch * (-kz * (ed1 + az * te1 + tf1) + te1 - gz * tf1)
        ch = cosh(u[8])
        du[8] = ch * ch * (-kz * (ed2 + az * te2 + tf2) + te2 - gz * tf2)
        thrust = sqrt(T0 * T0 + T1 * T1 + T2 * T2)
        # DSC filter (18)
        at, t1, t2 = p[ATAU], p[TAU1], p[TAU2]
        cdd0 = (at * (phi_d - u[15]) - t2 * u[18]) / t1
        cdd1 = (at * (theta_d - u[16]) - t2 * u[19]) / t1
        cdd2 = (at * (psi_d - u[17]) - t2 * u[20]) / t1
        # attitude law (23)-(27)
        sphi, cphi = sin(u[9]), cos(u[9])
        sth, cth = sin(u[10]), cos(u[10])
        spsi, cpsi = sin(u[11]), cos(u[11])
        I0, I1, I2 = p[IXX], p[IYY], p[IZZ]
        dphi, dth = u[12], u[13]
        w0, w1, w2 = J(sphi, cphi, sth, cth, u[12], u[13], u[14])
        W0, W1, W2 = I0 * w0, I1 * w1, I2 * w2
        a0, a1, a2 = p[A0], p[A0 + 1], p[A0 + 2]
        ea0, ea1, ea2 = u[15] - u[9], u[16] - u[10], u[17] - u[11]
        ead0, ead1, ead2 = u[18] - u[12], u[19] - u[13], u[20] - u[14]
        j0, j1, j2 = J(sphi, cphi, sth, cth, cdd0 + a0 * ead0, cdd1 + a1 * ead1, cdd2 + a2 * ead2)
        M0, M1, M2 = JT(sphi, cphi, sth, cth, I0 * j0, I1 * j1, I2 * j2)
        V0, V1, V2 = V(sphi, cphi, sth, cth, dphi, dth, I0, I1, I2, W0, W1, W2,
                       u[18] + a0 * ea0, u[19] + a1 * ea1, u[20] + a2 * ea2)
        kt = p[KTH]
        u0 = M0 + V0 + p[K0] * (ead0 + a0 * ea0) + ea0 + ea0
        u1 = M1 + V1 + p[K0 + 1] * (ead1 + a1 * ea1) + ea1 + ea1 / (kt * kt - ea1 * ea1)
        u2 = M2 + V2 + p[K0 + 2] * (ead2 + a2 * ea2) + ea2 + ea2
        # vehicle (2): η̈ = M⁻¹ (u − V η̇), M⁻¹ w = J⁻¹ I⁻¹ J⁻ᵀ w
        q0, q1, q2 = V(sphi, cphi, sth, cth, dphi, dth, I0, I1, I2, W0, W1, W2, u[12], u[13], u[14])
        r0, r1, r2 = u0 - q0, u1 - q1, u2 - q2
        b = (sth * r0 + r2) / cth
        v0, v1, v2 = r0 / I0, (sphi * b + cphi * r1) / I1, (cphi * b - sphi * r1) / I2
        a = (sphi * v1 + cphi * v2) / cth
        du[12], du[13], du[14] = v0 + sth * a, cphi * v1 - sphi * v2, a
        # vehicle (1)
        tm = thrust / m
        du[0], du[1], du[2] = u[3], u[4], u[5]
        du[3] = (cphi * sth * cpsi + sphi * spsi) * tm
        du[4] = (cphi * sth * spsi - sphi * cpsi) * tm
        du[5] = cphi * cth * tm - G
        du[9], du[10], du[11] = u[12], u[13], u[14]
        du[15], du[16], du[17] = u[18], u[19], u[20]
        du[18], du[19], du[20] = cdd0, cdd1, cdd2

    return rhs


# --------------------------------------------------------------------------------------------
# lanes: the data array and the initial state from canonical values
# --------------------------------------------------------------------------------------------

def _lane(values, i):
    """One lane's canonical values (scalars; K_eta / A_eta as 3 numbers) from per-lane arrays or scalars."""
    import numpy as np

    out = {}
    for k, v in values.items():
        a = np.asarray(v, dtype=np.float64)
        if k in ("K_eta", "A_eta"):
            out[k] = np.broadcast_to(a if a.ndim < 2 else a[i], (3,)).astype(float)
        elif not isinstance(v, str):
            out[k] = float(a if a.ndim == 0 else a[i])
    return out


def data_array(values, i=0):
    """numbalsoda's data array of lane i (the layout of DATA_KEYS, then the evaluation counter).

    The port is the nominal closed loop: plant parameters other than the nominal ones or non-zero
    disturbances are refused.
    """
    import numpy as np

    v = _lane(values, i)
    for k, nominal in NOMINAL.items():
        if v.get(k) is not None and v[k] != v[nominal]:
            raise ValueError(f"{k} = {v[k]} != {nominal} = {v[nominal]}: the numba port has no plant mismatch")
    for k in DISTURBANCES:
        if v.get(k, 0.0) != 0.0:
            raise ValueError(f"{k} = {v[k]}: the numba port has no disturbances")
    d = np.zeros(N_DATA)
    for k, j in zip(DATA_KEYS, (MASS, IXX, IYY, IZZ, KZ, AZ, GZ, K0, A0, TAU1, TAU2, ATAU, KTH)):
        if k in ("K_eta", "A_eta"):
            d[j:j + 3] = v[k]
        else:
            d[j] = v[k]
    return d


def initial_state(values, i=0):
    """u(0): ζ(0) = (x0, y0, z0), η(0) = (φ0, θ0, ψ0), rates and e_f zero, η_c(0) = η_d(0)."""
    import math

    import numpy as np

    v = _lane(values, i)
    m, z0 = v["mass"], (v["x0"], v["y0"], v["z0"])
    # (12) at t = 0 with e_f = 0: T_d = m (ζ̈_d + 2 tanh(ζ_d − ζ) + g e_z); ζ_d(0) = (5, 0, 0), ζ̈_d(0) = (5, 0, 0)
    T0 = m * (5.0 + 2.0 * math.tanh(5.0 - z0[0]))
    T1 = m * (2.0 * math.tanh(-z0[1]))
    T2 = m * (2.0 * math.tanh(-z0[2]) + G)
    u = np.zeros(N_STATE)
    u[0:3] = z0
    u[9:12] = v["phi0"], v["theta0"], v["psi0"]
    u[15:18] = math.atan(-T1 / math.sqrt(T0 * T0 + T2 * T2)), math.atan(T0 / T2), 0.0
    return u


# --------------------------------------------------------------------------------------------
# the self-check against the tests' NumPy reference
# --------------------------------------------------------------------------------------------

def reference_module():
    """tests/reference_impl.py, the independent NumPy/SciPy implementation the tests compare against."""
    import importlib.util

    path = os.path.join(REPO, "tests", "reference_impl.py")
    if not os.path.exists(path):
        raise SelfCheckFailed(f"the self-check needs the NumPy reference {path}")
    spec = importlib.util.spec_from_file_location("blfdsc_bench_reference_impl", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def self_check(port, horizon=10.0):
    """The port against ``tests/reference_impl.py``; raises SelfCheckFailed on disagreement.

    1. The right-hand side at 64 random states and times around the paper case, the reference's
       body rates ω converted to Euler rates (ω = J η̇, ω̇ = J η̈ + J̇ η̇): max |Δ| / (1 + |f|) ≤ 1e-11.
       Both are float64 evaluations of the same formulas along different routes (the reference solves
       3×3 systems by LU where the port inverts J in closed form); their differences are round-off,
       a few ulp amplified by 1/cos θ and by the 1/τ₁ = 1e4 of (18) (measured 2e-14, so the bound
       leaves three orders of margin); a wrong term or coefficient is off by its own size, which on
       these O(1) states is orders above 1e-11.
    2. The paper case (Section 6, θ(0) = 1.2) over ``horizon`` s, both by LSODA at rtol = atol = 1e-12
       (numbalsoda on the port, SciPy on the reference): every component of the final state within
       1e-8 (1 + |x|).  Measured over 10 s: 6e-12 (|Δζ| = 2e-11 m of |ζ| ≈ 50 m); SciPy's LSODA at
       1e-10 against its own 1e-12 differs by ~1e-8 m, so each solver is converged well below the
       bound and 1e-8 leaves three orders of margin for another machine's libm and step sequence.
       This part checks the call (data layout, initial state, horizon, solver) and the position loop
       and filter: a 1e-3 relative error in k_ζ, τ₁ or τ₂ moves the final state by 1e-6 (1 + |x|), a
       10 % error in θ_c(0) by 2.5e-7 at 10 s (0.17 at 0.5 s), so the bound must stay this tight;
       it is blind to the attitude loop, which the closed loop forgets as it converges (1e-3 in I_xx
       or K_η moves it by ~1e-11, the size of the agreement itself), which is why part 1 comes first.
    """
    np = port.np
    R = reference_module()
    vals = dict(R.PAPER)
    p = data_array(vals)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(64):
        t = float(rng.uniform(0.0, 10.0))
        u = initial_state(vals) + rng.normal(scale=0.3, size=N_STATE)
        u[9:12] = rng.uniform(-0.9, 0.9, 3)  # |θ| < 0.9: J stays well conditioned
        u[16] = u[10] + rng.uniform(-1.0, 1.0)  # |e_θ| < k_θ = 1.3: inside the barrier (27)
        du = np.empty(N_STATE)
        port.rhs(t, u, du, p)
        eta, eta_dot = u[9:12], u[12:15]
        Jm = R.J_matrix(eta)
        y = u.copy()
        y[12:15] = Jm @ eta_dot
        dy = R.closed_loop_rhs(t, y, vals, "involute")
        ours = du.copy()
        ours[12:15] = Jm @ du[12:15] + R.J_dot(eta, eta_dot) @ eta_dot
        worst = max(worst, float(np.max(np.abs(ours - dy) / (1.0 + np.abs(dy)))))
    out = {"rhs_states": 64, "rhs_max_rel_diff": worst, "rhs_tol": RHS_REL_TOL}
    if not worst <= RHS_REL_TOL:
        raise SelfCheckFailed(f"numba RHS differs from tests/reference_impl.py by {worst:.3g} (relative) > {RHS_REL_TOL:g}")
    t0 = time.perf_counter()
    ref = R.reference_rollout(vals, "involute", horizon=horizon, method="LSODA", rtol=CHECK_SOLVER_TOL,
                              atol=CHECK_SOLVER_TOL)
    ref_s = time.perf_counter() - t0
    if not ref["success"]:
        raise SelfCheckFailed(f"the NumPy reference failed on the paper case: {ref['status']}")
    y_ref = np.concatenate([ref[k][-1] for k in ("zeta", "zeta_dot", "e_f", "eta", "eta_dot", "eta_c", "eta_c_dot")])
    u_T, ok = port.solve(port.address, initial_state(vals), p, horizon, CHECK_SOLVER_TOL, CHECK_SOLVER_TOL)
    if not ok:
        raise SelfCheckFailed("numbalsoda failed on the paper case")
    diff = float(np.max(np.abs(u_T - y_ref) / (1.0 + np.abs(y_ref))))
    out.update({"horizon": horizon, "solver_tol": CHECK_SOLVER_TOL, "final_max_rel_diff": diff, "final_tol": FINAL_TOL,
                "final_dzeta_m": float(np.linalg.norm(u_T[:3] - y_ref[:3])), "zeta_T": u_T[:3].tolist(),
                "reference_zeta_T": y_ref[:3].tolist(), "reference_s": ref_s})
    if not diff <= FINAL_TOL:
        raise SelfCheckFailed(f"final state of the paper case over {horizon:g} s differs from tests/reference_impl.py "
                              f"by {diff:.3g} (relative, per component) > {FINAL_TOL:g}")
    return out


# --------------------------------------------------------------------------------------------
# measurements
# --------------------------------------------------------------------------------------------

def rhs_ns_per_eval(port, values, i=0, n=200_000, reps=5, horizon=10.0):
    """ns per evaluation of the numba RHS alone, cycling over 64 states of lane i's trajectory
    (best of ``reps`` loops of n evaluations)."""
    np = port.np
    p = data_array(values, i)
    ts = np.linspace(0.0, horizon, 65)[1:]
    usol, _ = port.lsoda(port.address, initial_state(values, i), np.concatenate([[0.0], ts]), data=p,
                         rtol=1e-8, atol=1e-8, mxstep=10**7)
    X = np.ascontiguousarray(usol[1:])
    best, best_cpu = float("inf"), float("inf")
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.thread_time()
        port.loop(ts, X, p, n)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.thread_time() - c0)
    return {"ns_per_eval": best / n * 1e9, "cpu_ns_per_eval": best_cpu / n * 1e9, "evals": n, "states": len(ts),
            "reps": reps}


def time_ladder(port, values, lanes, T, ladder, err_of, targets, reps=3):
    """Walk the tolerance ladder (rtol = atol, loosest first) on ``lanes``; stop at the first entry
    meeting the tightest target.  ``err_of(zeta_T (L, 3))`` is the accuracy metric.  Per lane: best
    of ``reps`` solves; LSODA's RHS evaluations counted in one more solve by the counting cfunc.
    ``targets`` None: every entry is run."""
    np = port.np
    data = [data_array(values, i) for i in lanes]
    u0s = [initial_state(values, i) for i in lanes]
    tightest = min(targets.values()) if targets else -1.0
    out = []
    for tol in ladder:
        per_lane, zs, ok = [], [], True
        m = CpuMeter().start()
        for i, p, u0 in zip(lanes, data, u0s):
            walls, cpus = [], []
            for _ in range(reps):
                t0, c0 = time.perf_counter(), time.thread_time()
                u_T, good = port.solve(port.address, u0, p, T, tol, tol)
                walls.append(time.perf_counter() - t0)
                cpus.append(time.thread_time() - c0)  # the solve's own CPU time: not inflated by time slicing
            pc = p.copy()
            port.solve(port.count_address, u0, pc, T, tol, tol)
            ok = ok and good and bool(np.all(np.isfinite(u_T)))
            zs.append(u_T[:3])
            per_lane.append({"lane": i, "wall_s": min(walls), "walls_s": walls, "cpu_s": min(cpus), "nfev": int(pc[COUNT]),
                             "ok": good, "zeta_T": u_T[:3].tolist()})
        r = m.stop()
        err = err_of(np.array(zs))
        e = {"rtol": tol, "atol": tol, "err": err if ok else float("nan"), "ok": ok,
             "wall_s_per_lane": float(np.mean([d["wall_s"] for d in per_lane])),
             "cpu_s_per_lane": float(np.mean([d["cpu_s"] for d in per_lane])),
             "nfev_per_lane": float(np.mean([d["nfev"] for d in per_lane])),
             "foreign_cpu_frac": r["foreign_cpu_frac"], "lanes": per_lane}
        out.append(e)
        log(f"    numbalsoda tol={tol:g}: err {err:.3g} m, {e['wall_s_per_lane'] * 1e3:.3g} ms/lane, "
            f"{e['nfev_per_lane']:.0f} RHS evals/lane")
        if ok and err <= tightest:
            break
    return out


def bench_numbalsoda(model, plan, zref, targets):
    """The suite's peer: self-check, RHS ns per evaluation, the ladder on the accuracy lanes."""
    why = available()
    if why:
        return {"skipped": why}
    import importlib.metadata as md

    from .accuracy import err_vs_ref, pick
    from .plan import DT, T_FULL
    from .project import lane_values

    port = Port()
    out = {"versions": {k: md.version(k) for k in ("numba", "numbalsoda", "llvmlite")}, "compile_s": port.compile_s}
    # the paper case over the full horizon (full mode), a short one in quick mode
    out["self_check"] = self_check(port, horizon=plan.get("nbl_check_horizon", T_FULL))
    log(f"    numbalsoda self-check: RHS {out['self_check']['rhs_max_rel_diff']:.2g}, final state "
        f"{out['self_check']['final_max_rel_diff']:.2g} (|Δζ| {out['self_check']['final_dzeta_m']:.2g} m) vs tests/reference_impl.py")
    T = plan["n_acc"] * DT
    B = plan["acc_lanes"]
    values = lane_values(B)
    out["rhs"] = rhs_ns_per_eval(port, values, B - 1, n=plan.get("nbl_rhs_evals", 200_000), horizon=T_FULL)
    log(f"    numba RHS: {out['rhs']['ns_per_eval']:.0f} ns per evaluation")
    lanes = list(range(B))
    tiers = {**TIERS, "float64": targets["float64"]}
    ladder = time_ladder(port, values, lanes, T, plan["tol_ladder"]["numbalsoda"], lambda z: err_vs_ref(z, zref),
                         tiers, reps=plan.get("nbl_reps", 3))
    for e in ladder:  # per 10-s rollout: one core, and two ideal processes on the two cores
        e["s_per_10s_rollout_1core"] = e["wall_s_per_lane"] * T_FULL / T
        e["s_per_10s_rollout_2cores"] = e["s_per_10s_rollout_1core"] / 2
        e["rhs_share"] = e["nfev_per_lane"] * out["rhs"]["ns_per_eval"] * 1e-9 / e["wall_s_per_lane"]
    out.update({"T": T, "lanes": lanes, "ladder": ladder, "tiers": tiers, **pick(ladder, tiers)})
    return out


# --------------------------------------------------------------------------------------------
# stand-alone
# --------------------------------------------------------------------------------------------

def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description="numbalsoda + numba peer on the paper case: self-check, then the "
                                             "tolerance ladder and the loosest tolerance of each accuracy tier")
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds of the paper case (default 10)")
    ap.add_argument("--tols", default=",".join(f"1e-{k}" for k in range(5, 13)),
                    help="comma-separated rtol = atol values, loosest first (default 1e-5,...,1e-12)")
    ap.add_argument("--repeat", type=int, default=3, help="solves per tolerance, the best is kept (default 3)")
    ap.add_argument("--lanes", type=int, default=1,
                    help="1: the paper case (k_zeta = 10); N > 1: k_zeta = linspace(4, 12, N), the suite's accuracy "
                         "lanes at N = 8, each with its own NumPy reference (~11 s per lane over 10 s)")
    a = ap.parse_args(argv)
    try:
        tols = [float(x) for x in a.tols.split(",")]
    except ValueError:
        tols = []
    for name, ok, rule in (("--horizon", 0 < a.horizon <= 10.0, "must be in (0, 10] s"),
                           ("--repeat", a.repeat >= 1, "must be >= 1"), ("--lanes", a.lanes >= 1, "must be >= 1"),
                           ("--tols", bool(tols) and all(0 < x < 1 for x in tols), "must be numbers in (0, 1)")):
        if not ok:
            print(f"error: {name} {rule}", file=sys.stderr)
            return 2
    why = available()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 1
    import numpy as np

    from .accuracy import pick
    from .report import pct

    port = Port()
    try:
        chk = self_check(port, a.horizon)
    except SelfCheckFailed as e:
        print(f"error: self-check failed, nothing reported: {e}", file=sys.stderr)
        return 1
    print(f"self-check: RHS max rel diff {chk['rhs_max_rel_diff']:.2g} (<= {RHS_REL_TOL:g}); final state over "
          f"{a.horizon:g} s max rel diff {chk['final_max_rel_diff']:.2g} (<= {FINAL_TOL:g}), |dzeta| "
          f"{chk['final_dzeta_m']:.2g} m; numba compile {port.compile_s:.1f} s")
    R = reference_module()
    vals = dict(R.PAPER)
    # err: max over lanes of |ζ(T) − ζ_ref(T)| against SciPy LSODA at 1e-12 on tests/reference_impl.py (the
    # self-check's reference for the paper case; within ~2e-11 m of the port at 1e-12)
    if a.lanes == 1:
        zr = np.asarray([chk["reference_zeta_T"]])
    else:
        from .plan import KZ_RANGE

        vals["k_zeta"] = np.linspace(*KZ_RANGE, a.lanes)
        zr = []
        for k in vals["k_zeta"]:
            ref = R.reference_rollout({**R.PAPER, "k_zeta": float(k)}, "involute", horizon=a.horizon, method="LSODA",
                                      rtol=CHECK_SOLVER_TOL, atol=CHECK_SOLVER_TOL)
            if not ref["success"]:
                print(f"error: the NumPy reference failed at k_zeta = {k:g}: {ref['status']}", file=sys.stderr)
                return 1
            zr.append(ref["zeta"][-1])
        zr = np.asarray(zr)
    ladder = time_ladder(port, vals, list(range(a.lanes)), a.horizon, tols,
                         lambda z: float(np.max(np.linalg.norm(z - zr, axis=1))), TIERS, reps=a.repeat)
    print(f"lanes: k_zeta = {', '.join(f'{k:g}' for k in np.atleast_1d(vals['k_zeta']))}; times: the mean over lanes "
          f"of each lane's best of {a.repeat} solves")
    for e in ladder:
        print(f"tol {e['rtol']:g}: {e['wall_s_per_lane'] * 1e3:.3f} ms per trajectory (1 core; CPU time "
              f"{e['cpu_s_per_lane'] * 1e3:.3f} ms), err {e['err']:.3g} m, "
              f"{e['nfev_per_lane']:.0f} RHS evaluations, contention {pct(e['foreign_cpu_frac'])}")
    for tier, m in pick(ladder, TIERS).items():
        e = m["entry"]
        print(f"tier <= {m['target']:g} m: {'' if m['matched'] else 'NOT matched, best '}tol {e['rtol']:g}, "
              f"{e['wall_s_per_lane'] * 1e3:.3f} ms per trajectory on 1 core, {e['wall_s_per_lane'] / 2 * 1e3:.3f} ms "
              f"credited with 2 ideal processes (CPU time {e['cpu_s_per_lane'] * 1e3:.3f} ms on 1 core)")
    rhs = rhs_ns_per_eval(port, vals, horizon=a.horizon)
    print(f"rhs: {rhs['ns_per_eval']:.1f} ns per evaluation (CPU time {rhs['cpu_ns_per_eval']:.1f} ns)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
