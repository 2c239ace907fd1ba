"""Mathematics of the vehicle layer (1)-(2): Property 2, E-L = Newton-Euler, J and b3."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from blfdsc_jax.model import vehicle as V
from blfdsc_jax.model.params import Vehicle

VEH = Vehicle(mass=0.468, Ixx=4.856e-3, Iyy=4.856e-3, Izz=8.801e-3)
I = V.inertia(Vehicle(*(jnp.asarray(v) for v in VEH)))


def random_attitude(rng, n=20):
    eta = rng.uniform([-1.2, -1.3, -3.0], [1.2, 1.3, 3.0], size=(n, 3))
    eta_dot = rng.normal(size=(n, 3)) * 3.0
    return eta, eta_dot


def J_numpy(eta):
    phi, th, _ = eta
    return np.array([[1, 0, -np.sin(th)],
                     [0, np.cos(phi), np.sin(phi) * np.cos(th)],
                     [0, -np.sin(phi), np.cos(phi) * np.cos(th)]])


def test_J_products_match_dense_numpy(rng):
    # explicit scalar formulas against dense NumPy matrices; round-off only (1e-12)
    for eta, _ in zip(*random_attitude(rng)):
        J = J_numpy(eta)
        v = rng.normal(size=3)
        np.testing.assert_allclose(V.J_mv(V.trig(eta), v), J @ v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(V.JT_mv(V.trig(eta), v), J.T @ v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(V.Jinv_mv(V.trig(eta), v), np.linalg.solve(J, v), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(V.JinvT_mv(V.trig(eta), v), np.linalg.solve(J.T, v), rtol=1e-10, atol=1e-10)
        assert np.isclose(np.linalg.det(J), np.cos(eta[1]), rtol=1e-12)


def test_Jdot_is_time_derivative_of_J(rng):
    for eta, eta_dot in zip(*random_attitude(rng)):
        v = rng.normal(size=3)
        _, jdot = jax.jvp(lambda e: V.J_mv(V.trig(e), jnp.asarray(v)), (jnp.asarray(eta),), (jnp.asarray(eta_dot),))
        np.testing.assert_allclose(V.Jdot_mv(V.trig(eta), eta_dot, v), jdot, rtol=1e-12, atol=1e-12)


def test_b3_is_third_column_of_zyx_rotation(rng):
    def R(phi, th, psi):
        Rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
        Ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        Rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
        return Rz @ Ry @ Rx

    for eta, _ in zip(*random_attitude(rng)):
        np.testing.assert_allclose(V.b3(V.trig(eta)), R(*eta)[:, 2], atol=1e-14)


def test_property2_skew_symmetry(rng):
    """(5): vᵀ (Ṁ_η − 2 V_η) v = 0, with Ṁ_η the exact time derivative of M_η along η̇ (jvp)."""
    for eta, eta_dot in zip(*random_attitude(rng)):
        eta, eta_dot = jnp.asarray(eta), jnp.asarray(eta_dot)
        M_of = lambda e: V.matrix(V.M_mv, V.trig(e), I)  # noqa: E731
        _, Mdot = jax.jvp(M_of, (eta,), (eta_dot,))
        Vm = V.matrix(V.V_mv, V.trig(eta), eta_dot, I)
        S = np.asarray(Mdot - 2.0 * Vm)
        scale = np.abs(np.asarray(Mdot)).max() + np.abs(np.asarray(Vm)).max()
        np.testing.assert_allclose(S + S.T, 0.0, atol=1e-13 * scale)
        v = rng.normal(size=3)
        assert abs(v @ S @ v) <= 1e-13 * scale * (v @ v)


def test_euler_lagrange_equals_newton_euler(rng):
    """M_η η̈ + V_η η̇ = Jᵀ τ  ⇔  I ω̇ + ω × I ω = τ with ω = J η̇."""
    Ivec = np.array([VEH.Ixx, VEH.Iyy, VEH.Izz])
    for eta, eta_dot in zip(*random_attitude(rng)):
        tau = rng.normal(size=3) * 0.05
        eta_ddot = np.asarray(V.rotational_accel(VEH, V.trig(jnp.asarray(eta)), jnp.asarray(eta_dot),
                                                 jnp.asarray(J_numpy(eta).T @ tau)))
        J = J_numpy(eta)
        _, Jdot_etadot = jax.jvp(lambda e: V.J_mv(V.trig(e), jnp.asarray(eta_dot)), (jnp.asarray(eta),), (jnp.asarray(eta_dot),))
        omega = J @ eta_dot
        omega_dot = np.asarray(Jdot_etadot) + J @ eta_ddot
        lhs = Ivec * omega_dot + np.cross(omega, Ivec * omega)
        np.testing.assert_allclose(lhs, tau, rtol=1e-9, atol=1e-12)


def test_M_is_symmetric_positive_definite(rng):
    for eta, _ in zip(*random_attitude(rng)):
        M = np.asarray(V.matrix(V.M_mv, V.trig(jnp.asarray(eta)), I))
        np.testing.assert_allclose(M, M.T, atol=1e-16)
        assert np.linalg.eigvalsh(M).min() > 0
        w = rng.normal(size=3)
        np.testing.assert_allclose(V.Minv_mv(V.trig(eta), I, M @ w), w, rtol=1e-9)


@pytest.mark.parametrize("theta", [0.0, 1.0, 1.4])
def test_translational_accel_hover_balance(theta):
    # thrust m g straight up cancels gravity exactly at level attitude, and not when tilted
    acc = np.asarray(V.translational_accel(VEH, V.trig(jnp.array([0.0, theta, 0.0])), jnp.asarray(VEH.mass * 9.81)))
    np.testing.assert_allclose(acc, 9.81 * (np.array([np.sin(theta), 0, np.cos(theta)]) - [0, 0, 1]), atol=1e-14)
