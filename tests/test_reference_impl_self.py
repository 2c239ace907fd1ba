"""Self-checks of the NumPy/SciPy reference (tests/reference_impl.py): plant mismatch, constant
disturbances, dense-sample metrics and the frontier bisection (MODEL.md, "Beyond the paper").

These test the reference against the specification only (hand-derived equations, direct matrix
computations, exact equilibria); they do not involve the JAX implementation.
"""
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import reference_impl as R  # noqa: E402

EPS = np.finfo(float).eps
FAST = dict(method="LSODA", rtol=1e-8, atol=1e-8)
HOVER = dict(z0=1.0, theta0=0.0)          # on z_d = 1, level: the hover equilibrium of the nominal loop
NOMINAL_PLANT = ("plant_mass", "mass"), ("plant_Ixx", "Ixx"), ("plant_Iyy", "Iyy"), ("plant_Izz", "Izz")


def _states(params, reference, k, seed):
    """k random states (21, k) around the run's initial state; e_f kept well inside the escape."""
    rng = np.random.default_rng(seed)
    y0 = R.initial_state(params, reference)
    Y = y0[:, None] + 0.3 * rng.standard_normal((21, k))
    Y[6:9] = 0.3 * rng.standard_normal((3, k))
    Y[10] = np.clip(Y[10], -1.3, 1.3)   # |theta| < pi/2: J invertible
    return Y


def _parts(d):
    """dy/dt split as zeta', zeta'', e_f', eta', omega', eta_c', eta_c'' (leading axis)."""
    return [d[3 * i:3 * i + 3] for i in range(7)]


# ------------------------------------------------------------------ (a) nominal plant = default
@pytest.mark.parametrize("reference", ["involute", "helix", "hover"])
@pytest.mark.parametrize("base", [{}, dict(mass=0.5, Ixx=3e-3, Iyy=4e-3, Izz=7e-3)])
def test_nominal_plant_rhs_bit_identical(reference, base):
    """plant_* = nominal of the same set, F = tau_d = 0 (also given as -0.0): the vector field is
    bit-identical (tobytes) to the default one, vectorized and single-state."""
    explicit = {**base, **{k: {**R.PAPER, **base}[n] for k, n in NOMINAL_PLANT},
                **R.DISTURBANCES, "force_y": -0.0, "torque_z": -0.0}
    Y = _states(base, reference, 40, 1)
    for t in (0.0, 0.7, 6.3):
        a = R.closed_loop_rhs(t, Y, base, reference)
        b = R.closed_loop_rhs(t, Y, explicit, reference)
        assert a.tobytes() == b.tobytes()
        assert R.closed_loop_rhs(t, Y[:, 5], base, reference).tobytes() == \
            R.closed_loop_rhs(t, Y[:, 5], explicit, reference).tobytes()


def test_default_rhs_is_the_nominal_model_bit_for_bit():
    """The default plant is the paper's model exactly as written before the extension:
    zeta'' = b3(eta) ||T_d|| / m - g e_z (1), (43), and w' = (tau - w x I w) / I with the nominal I."""
    p = R.PAPER
    Y = _states({}, "involute", 30, 2)
    t = 2.1
    d = _parts(R.closed_loop_rhs(t, Y, {}, "involute"))
    s = dict(zeta=Y[0:3].T, zeta_dot=Y[3:6].T, e_f=Y[6:9].T, eta=Y[9:12].T, eta_c=Y[15:18].T)
    T_d = R.reference_observables({}, "involute", np.full(30, t), s)["T_d"]
    T = np.linalg.norm(T_d, axis=-1, keepdims=True)
    zeta_ddot = R.thrust_direction(Y[9:12].T) * T / p["mass"] - R.G * R.E_Z
    assert d[1].T.tobytes() == zeta_ddot.tobytes()
    I = np.array([p["Ixx"], p["Iyy"], p["Izz"]])
    w = Y[12:15].T
    omega_dot = (R.controller_torque(t, Y, {}, "involute").T - R._cross(w, I * w)) / I
    assert d[4].T.tobytes() == omega_dot.tobytes()


def test_plant_defaults_follow_the_nominal_of_the_same_set():
    """mass = 0.5 and no plant_mass means plant_mass = 0.5 (not the paper's 0.468)."""
    Y = _states(dict(mass=0.5), "helix", 10, 3)
    a = R.closed_loop_rhs(1.0, Y, dict(mass=0.5, Izz=9e-3), "helix")
    b = R.closed_loop_rhs(1.0, Y, dict(mass=0.5, Izz=9e-3, plant_mass=0.5, plant_Izz=9e-3), "helix")
    c = R.closed_loop_rhs(1.0, Y, dict(mass=0.5, Izz=9e-3, plant_mass=0.468), "helix")
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a[3:6], c[3:6])
    assert np.array_equal(np.delete(a, np.s_[3:6], 0), np.delete(c, np.s_[3:6], 0))


# ------------------------------------------------------------------ (b) hover with a mass error
@pytest.mark.parametrize("plant_mass", [0.4, 0.468 * 1.2, 1.0])
def test_hover_acceleration_with_plant_mass_error(plant_mass):
    """At the hover state (zeta = zeta_d = (0,0,1), everything else 0) e_zeta = e_f = 0, so (12)
    gives T_d = m g e_z, (14)-(15) eta_d = 0 = eta_c(0) = eta, the torque (26) is 0 and T = m g (43).
    The plant m_p zeta'' = b3 T - m_p g e_z with b3 = e_z then gives exactly
    zeta'' = (m/m_p - 1) g e_z, and every other derivative is 0.
    Tolerance: (m g)/m_p - g is two roundings of O(g) numbers, so 4 eps g bounds the error."""
    m = R.PAPER["mass"]
    params = {**HOVER, "plant_mass": plant_mass}
    y = R.initial_state(params, "hover")
    np.testing.assert_array_equal(y, np.r_[0, 0, 1.0, np.zeros(18)])
    d = R.closed_loop_rhs(0.0, y, params, "hover")
    np.testing.assert_allclose(d[3:6], [0.0, 0.0, (m / plant_mass - 1.0) * R.G], rtol=0, atol=4 * EPS * R.G)
    np.testing.assert_array_equal(np.delete(d, [3, 4, 5]), 0.0)


def test_hover_mass_error_cancelled_by_a_force():
    """F_z = (m_p - m) g makes the hover state an exact equilibrium again:
    zeta'' = (m g + (m_p - m) g)/m_p - g = 0.  Tolerance as above (a few roundings of O(g))."""
    m, mp = R.PAPER["mass"], 0.61
    params = {**HOVER, "plant_mass": mp, "force_z": (mp - m) * R.G}
    d = R.closed_loop_rhs(0.0, R.initial_state(params, "hover"), params, "hover")
    np.testing.assert_allclose(d, 0.0, rtol=0, atol=8 * EPS * R.G)


def test_closed_loop_settles_at_the_analytic_mismatch_equilibrium():
    """Hover reference, plant mass error and a constant force, no torque: at rest zeta'' = 0 needs
    b3 T = T_d = m_p g e_z - F (attitude at rest has e_eta = 0 since (K A + 1) e + eta_bar = 0, so
    eta = eta_d and b3 = T_d/||T_d||); e_f' = 0 (11) with e_zeta' = 0 gives
    tanh e_f = (1 - k a)/(k + g_) tanh e_zeta, and (12) with z_d'' = 0 then gives
    tanh e_zeta = ((m_p - m) g e_z - F) / (m (2 + k (k a - 1)/(k + g_)))   (k, a, g_ = k_zeta,
    alpha_zeta, gamma_zeta).  The measured transient shrinks ~12x every 2 s from 0.17 m, i.e. to
    ~3e-12 m at t = 20 s, where rtol = atol = 1e-10 LSODA agrees to ~3e-12 m: tolerance 1e-9 m."""
    P = R.PAPER
    m, mp, F = P["mass"], 0.55, np.array([0.3, -0.2, 0.1])
    k, a, gz = P["k_zeta"], P["alpha_zeta"], P["gamma_zeta"]
    te = ((mp - m) * R.G * R.E_Z - F) / (m * (2 + k * (k * a - 1) / (k + gz)))
    e_eq = np.arctanh(te)
    params = {**HOVER, "plant_mass": mp, "force_x": F[0], "force_y": F[1], "force_z": F[2]}
    out = R.reference_sampled_metrics(params, "hover", 20.0, 0.5, method="LSODA", rtol=1e-10, atol=1e-10)
    assert out["status"] == "ok" and out["n_samples"] == 41 and out["t_final"] == 20.0
    np.testing.assert_allclose(out["final_zeta"], R.E_Z - e_eq, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["final_e_f"], np.arctanh(te * (1 - k * a) / (k + gz)), rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["final_eta"], out["final_eta_c"], rtol=0, atol=1e-9)
    assert abs(out["final_position_error"] - np.linalg.norm(e_eq)) < 1e-9
    # over [15, 20] s the transient is below ~2e-9 m (same decay), far inside 1e-7
    assert abs(out["rms_position_error"] - np.linalg.norm(e_eq)) < 1e-7


# ------------------------------------------------------------------ (c) torque disturbance
def test_torque_disturbance_body_rate_dynamics():
    """w' = I_p^-1 (tau + tau_d - w x I_p w) at random states, tau the controller's (26) with the
    nominal inertia; checked against np.linalg.solve / np.cross, and against the Euler-Lagrange form
    M_eta(I_p) eta'' + V_eta(I_p) eta' = J^T (tau + tau_d) with eta'' = J^-1 (w' - J' eta').
    Tolerances: the routes differ only in rounding order, so the error is a few ulps of the
    largest term entering each component (scale below); 1e-13 (1e-12 for E-L, which adds a 3x3
    solve with cond(J) <= 1/cos 1.3 ~ 4) is ~500 ulps of margin."""
    params = dict(plant_Ixx=6e-3, plant_Iyy=4e-3, plant_Izz=1.1e-2, plant_mass=0.5,
                  torque_x=2e-3, torque_y=-3e-3, torque_z=1e-3)
    Ip = np.diag([6e-3, 4e-3, 1.1e-2])
    tau_d = np.array([2e-3, -3e-3, 1e-3])
    Y = _states({}, "involute", 12, 4)
    t = 1.7
    d = R.closed_loop_rhs(t, Y, params, "involute")
    tau = R.controller_torque(t, Y, params, "involute")
    # the controller never sees the plant or the disturbance
    assert tau.tobytes() == R.controller_torque(t, Y, {}, "involute").tobytes()
    # the torque enters omega' only
    d0 = R.closed_loop_rhs(t, Y, {k: v for k, v in params.items() if not k.startswith("torque")}, "involute")
    assert np.delete(d, np.s_[12:15], 0).tobytes() == np.delete(d0, np.s_[12:15], 0).tobytes()
    for j in range(Y.shape[1]):
        w, eta, eta_dot = Y[12:15, j], Y[9:12, j], d[9:12, j]
        wd = d[12:15, j]
        gyro = np.cross(w, Ip @ w)
        expect = np.linalg.solve(Ip, tau[:, j] + tau_d - gyro)
        scale = (np.abs(tau[:, j]) + np.abs(tau_d) + np.abs(gyro)) / np.diag(Ip)
        assert np.all(np.abs(wd - expect) <= 1e-13 * scale)
        J = R.J_matrix(eta)
        np.testing.assert_allclose(J @ eta_dot, w, rtol=0, atol=1e-13 * (1 + np.abs(w).max()))
        eta_ddot = np.linalg.solve(J, wd - R.J_dot(eta, eta_dot) @ eta_dot)
        M, V = R.M_eta(eta, np.diag(Ip)), R.V_eta(eta, eta_dot, np.diag(Ip))
        lhs, rhs = M @ eta_ddot + V @ eta_dot, J.T @ (tau[:, j] + tau_d)
        el_scale = (np.abs(M) @ np.abs(eta_ddot) + np.abs(V) @ np.abs(eta_dot)
                    + np.abs(J.T) @ (np.abs(tau[:, j]) + np.abs(tau_d)))
        assert np.all(np.abs(lhs - rhs) <= 1e-12 * el_scale)


# ------------------------------------------------------------------ (d) force disturbance
def test_force_disturbance_enters_as_F_over_plant_mass():
    """m_p zeta'' = b3 T - m_p g e_z + F: adding F changes zeta'' by exactly F/m_p (up to rounding)
    and nothing else (bit for bit), and zeta'' = b3(eta) ||T_d|| / m_p - g e_z + F/m_p with T_d
    from the nominal mass (12).  Tolerance: differences of O(|b3 T/m_p| + g + |F/m_p|) numbers
    after ~3 roundings; 8 eps times that scale."""
    mp, F = 0.39, np.array([0.7, -1.1, 0.4])
    base = dict(plant_mass=mp, plant_Iyy=5e-3, torque_y=1e-3)
    forced = {**base, "force_x": F[0], "force_y": F[1], "force_z": F[2]}
    Y = _states({}, "helix", 20, 5)
    t = 3.2
    d0, d1 = R.closed_loop_rhs(t, Y, base, "helix"), R.closed_loop_rhs(t, Y, forced, "helix")
    assert np.delete(d1, np.s_[3:6], 0).tobytes() == np.delete(d0, np.s_[3:6], 0).tobytes()
    s = dict(zeta=Y[0:3].T, zeta_dot=Y[3:6].T, e_f=Y[6:9].T, eta=Y[9:12].T, eta_c=Y[15:18].T)
    T = np.linalg.norm(R.reference_observables(forced, "helix", np.full(20, t), s)["T_d"], axis=-1)
    thrust = R.thrust_direction(Y[9:12].T).T * T / mp
    scale = np.abs(thrust) + R.G + np.abs(F / mp)[:, None]
    assert np.all(np.abs(d1[3:6] - d0[3:6] - (F / mp)[:, None]) <= 8 * EPS * scale)
    assert np.all(np.abs(d1[3:6] - (thrust - R.G * R.E_Z[:, None] + (F / mp)[:, None])) <= 8 * EPS * scale)


# ------------------------------------------------------------------ dense-sample metrics
def test_sampled_metrics_match_a_direct_recomputation():
    """Every figure of reference_sampled_metrics recomputed from its formula (MODEL.md) on an
    independent reference_rollout over the same grid, mismatch and disturbances on.  Same solver,
    same steps: equal to rounding (rtol 1e-12)."""
    params = dict(plant_mass=0.5, plant_Ixx=5.5e-3, force_y=0.1, torque_x=1e-3, theta0=0.8)
    H, dt = 1.0, 0.05
    out = R.reference_sampled_metrics(params, "involute", H, dt, **FAST)
    t = np.linspace(0.0, H, 21)
    roll = R.reference_rollout(params, "involute", H, t_eval=t, **FAST)
    assert out["status"] == roll["status"] == "ok" and out["n_samples"] == 21
    obs = R.reference_observables(params, "involute", roll["t"], roll)
    T_d = obs["T_d"]
    zd, _, zdd, _ = R.reference_signals("involute", roll["t"])
    e = zd - roll["zeta"]
    late = roll["t"] >= 0.75 * H - 1e-12       # 0.75, 0.80, ..., 1.00: six samples
    assert late.sum() == 6
    want = dict(c=np.linalg.norm(T_d, axis=1).max(), S_x=np.abs(T_d[:, 0]).max(),
                S_y=np.abs(T_d[:, 1]).max(), L_z=T_d[:, 2].min(),
                max_abs_theta=np.abs(roll["eta"][:, 1]).max(),
                max_abs_e_theta=np.abs(roll["eta_c"][:, 1] - roll["eta"][:, 1]).max(),
                filter_error=np.linalg.norm(obs["eta_d"] - roll["eta_c"], axis=1).max(),
                eps_zdd=np.abs(zdd[:, 2]).max(),
                rms_position_error=np.sqrt(np.mean(np.sum(e[late] ** 2, axis=1))),
                final_position_error=np.linalg.norm(e[-1]))
    for k, v in want.items():
        np.testing.assert_allclose(out[k], v, rtol=1e-12, atol=1e-15, err_msg=k)
    np.testing.assert_allclose(out["final_omega"], roll["omega"][-1], rtol=1e-12)


def test_sampled_metrics_exact_hover_and_stopped_run():
    """At the exact hover equilibrium nothing moves: c = L_z = m g, S_x = S_y = 0, errors 0.
    A run that escapes (filter (11), force_x = 5 N, ~0.22 s) is summarized up to its event:
    the samples stop at the last grid point <= t_event and the last-quarter RMS is NaN."""
    m = R.PAPER["mass"]
    out = R.reference_sampled_metrics(HOVER, "hover", 1.0, 0.25, **FAST)
    assert out["status"] == "ok" and out["n_samples"] == 5
    assert out["c"] == out["L_z"] == m * R.G and out["S_x"] == out["S_y"] == 0.0
    assert out["rms_position_error"] == out["final_position_error"] == out["filter_error"] == 0.0
    stop = R.reference_sampled_metrics({**HOVER, "force_x": 5.0}, "hover", 1.0, 0.01, **FAST)
    assert stop["status"] == "auxiliary filter escaped" and 0.1 < stop["t_event"] < 0.5
    assert stop["t_final"] <= stop["t_event"] < stop["t_final"] + 0.01
    assert stop["n_samples"] == int(stop["t_event"] / 0.01) + 1 and np.isnan(stop["rms_position_error"])
    with pytest.raises(ValueError, match="multiple"):
        R.sample_grid(1.0, 0.3)


# ------------------------------------------------------------------ (e) frontier bisection
def test_bisection_brackets_a_known_threshold():
    """holds(x) = x < x*: the first change on linspace(0, 1, 5) is in [0.25, 0.5]; halving that
    0.25 bracket to <= 1e-6 takes ceil(log2(0.25/1e-6)) = 18 calls after the 3 scanned ones."""
    x_star, calls = 0.3712, []

    def holds(x):
        calls.append(x)
        return x < x_star

    b = R._bisect_boundary(holds, 0.0, 1.0, 1e-6, scan=5)
    assert b["lo"] < x_star <= b["hi"] and b["hi"] - b["lo"] <= 1e-6
    assert b["outcome_lo"] is True and b["outcome_hi"] is False
    assert b["n_rollouts"] == len(calls) == 3 + 18
    r = R._bisect_boundary(lambda x: x > x_star, 0.0, 1.0, 1e-9, scan=3)  # decreasing side
    assert r["lo"] <= x_star < r["hi"] and r["hi"] - r["lo"] <= 1e-9 and r["outcome_lo"] is False


def test_bisection_takes_the_first_change_and_reports_none():
    """Two changes (0.2 and 0.6): the first bracket of the scan wins.  No change on the scan: None."""
    b = R._bisect_boundary(lambda x: 0.2 <= x < 0.6, 0.0, 1.0, 1e-4, scan=5)
    assert b["lo"] < 0.2 <= b["hi"] and b["hi"] - b["lo"] <= 1e-4 and b["outcome_hi"] is True
    n = R._bisect_boundary(lambda x: True, -1.0, 1.0, 1e-3, scan=7)
    assert n == dict(lo=None, hi=None, outcome_lo=True, outcome_hi=True, n_rollouts=7)
    for bad in (dict(lo=1.0, hi=0.0, tol=0.1), dict(lo=0.0, hi=1.0, tol=0.0), dict(lo=0.0, hi=1.0, tol=0.1, scan=1)):
        with pytest.raises(ValueError):
            R._bisect_boundary(lambda x: True, **bad)


@pytest.mark.slow  # ~10 s; the reference's bisection serves only the slow frontier-vs-reference test
def test_reference_boundary_on_a_force_frontier():
    """Real rollouts: a constant side force escapes the filter (11) in the transient above ~3.9 N
    (hover, 1 s).  The bracket is within tol and re-running its ends reproduces both outcomes."""
    b = R.reference_boundary(HOVER, "hover", 1.0, "force_x", 0.0, 6.0, 0.05, scan=4, **FAST)
    assert b["outcome_lo"] is True and b["outcome_hi"] is False and 0 < b["hi"] - b["lo"] <= 0.05
    lo = R.reference_rollout({**HOVER, "force_x": b["lo"]}, "hover", 1.0, t_eval=[0.0, 1.0], **FAST)
    hi = R.reference_rollout({**HOVER, "force_x": b["hi"]}, "hover", 1.0, t_eval=[0.0, 1.0], **FAST)
    assert lo["status"] == "ok" and hi["status"] == "auxiliary filter escaped"
    with pytest.raises(ValueError, match="unknown parameter"):
        R.reference_boundary(HOVER, "hover", 1.0, "force_w", 0.0, 1.0, 0.1)


# ------------------------------------------------------------------ (f) invalid plant values
@pytest.mark.parametrize("bad", [
    dict(plant_mass=0.0), dict(plant_mass=-0.1), dict(plant_mass=np.nan), dict(plant_mass=np.inf),
    dict(plant_Ixx=0.0), dict(plant_Iyy=-1e-3), dict(plant_Izz=np.nan), dict(plant_Izz=np.inf),
    dict(force_x=np.nan), dict(force_y=np.inf), dict(force_z=-np.inf), dict(torque_x=np.nan),
    dict(torque_y=np.inf), dict(torque_z=-np.inf), dict(force_x="abc"), dict(plant_mass=[1.0, 2.0]),
    dict(mass=0.0),  # plant_mass defaults to it
])
def test_invalid_plant_values_raise(bad):
    with pytest.raises(ValueError, match="plant parameter|disturbance|not a real number"):
        R.initial_state(bad, "hover")
    with pytest.raises(ValueError):
        R.closed_loop_rhs(0.0, np.zeros(21), bad, "hover")
    with pytest.raises(ValueError):
        R.reference_rollout(bad, "hover", 0.1)


def test_new_keys_accepted_unknown_still_rejected():
    assert {"plant_mass", "plant_Ixx", "plant_Iyy", "plant_Izz", "force_x", "force_y", "force_z",
            "torque_x", "torque_y", "torque_z"} <= R.PARAM_KEYS
    assert set(R.PAPER) <= R.PARAM_KEYS and not any(k.startswith(("plant", "force", "torque")) for k in R.PAPER)
    R.initial_state(dict(plant_mass=None, force_x=1), "hover")  # None = the nominal value
    with pytest.raises(ValueError, match="unknown parameter"):
        R.initial_state(dict(plant_masss=0.5), "hover")
