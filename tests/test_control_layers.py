"""Position loop (10)-(15), DSC filter (18)-(22), attitude law (23)-(27): algebraic facts."""

import jax
import jax.numpy as jnp
import numpy as np

import blfdsc_jax as bj
from blfdsc_jax.model import closed_loop as CL, dsc, params as P, position, vehicle
from blfdsc_jax.model.references import get_reference


def test_desired_angles_invert_b3(rng):
    """(14)-(15): b3(η_d) = T_d/‖T_d‖ for any ψ_d when T_zd > 0."""
    for _ in range(200):
        T = rng.normal(size=3) * [5.0, 5.0, 3.0]
        T[2] = abs(T[2]) + 0.1
        psi = rng.uniform(-np.pi, np.pi)
        eta_d = position.desired_angles(jnp.asarray(T), jnp.asarray(psi))
        np.testing.assert_allclose(vehicle.b3(vehicle.trig(eta_d)), T / np.linalg.norm(T), atol=1e-13)
        assert float(eta_d[2]) == psi


def test_hover_is_an_equilibrium():
    p = bj.make_params("level", z0=1.0)
    ref = get_reference("hover")
    x = CL.initial_state(p, ref)
    dx = CL.vector_field(jnp.asarray(0.7), x, p, ref)
    for leaf in dx:
        np.testing.assert_array_equal(np.asarray(leaf), 0.0)


def test_closed_loop_35_holds():
    """Under the torque law, M_η ṙ_η + V_η r_η + K_η r_η + e_η + η̄ = 0 (35) at any state."""
    p = bj.make_params("paper")
    ref = get_reference("involute")
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = CL.State(*(jnp.asarray(rng.normal(size=3) * s) for s in (1, 1, 0.3, 0.4, 1, 0.4, 1)))
        t = jnp.asarray(rng.uniform(0, 5))
        tm = CL.terms(t, x, p, ref)
        dx = CL.derivative(x, tm, p)
        A = p.gains.A_eta
        r_dot = (dx.eta_c_dot - dx.eta_dot) + A * (x.eta_c_dot - x.eta_dot)
        I = vehicle.inertia(p.vehicle)
        from blfdsc_jax.model import attitude

        tr = vehicle.trig(x.eta)
        res = (vehicle.M_mv(tr, I, r_dot) + vehicle.V_mv(tr, x.eta_dot, I, tm.r_eta) + p.gains.K_eta * tm.r_eta
               + tm.e_eta + attitude.barrier_term(tm.e_eta, p.gains.k_theta))
        scale = float(jnp.max(jnp.abs(p.gains.K_eta * tm.r_eta))) + 1.0
        np.testing.assert_allclose(res, 0.0, atol=1e-10 * scale)


def test_dsc_filter_poles_from_eq19():
    tau1, tau2 = 0.02, 1.5
    a = float(P.alpha_tau_from_eq19(tau1, tau2))
    assert abs(float(dsc.eq19_residual(tau1, tau2, a))) < 1e-15
    roots = np.sort(np.roots([tau1, tau2, a]).real)
    np.testing.assert_allclose(roots, np.sort([-1 / tau1, -a]), rtol=1e-10)


def test_filter_surface_dynamics_22(rng):
    """(22) τ₁ ṙ_τ = −r_τ + τ₁ η̈_d + τ₂ η̇_d when (19) holds, along arbitrary η_d(t)."""
    tau1, tau2 = 0.05, 1.2
    alpha = float(P.alpha_tau_from_eq19(tau1, tau2))
    eta_d = lambda t: jnp.stack([jnp.sin(2 * t), t ** 2, jnp.cos(t)])  # noqa: E731
    t = jnp.asarray(0.3)
    eta_c, eta_c_dot = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3))
    d1 = jax.jvp(eta_d, (t,), (1.0,))[1]
    d2 = jax.jvp(lambda s: jax.jvp(eta_d, (s,), (1.0,))[1], (t,), (1.0,))[1]
    eta_c_ddot = dsc.filter_accel(eta_d(t), eta_c, eta_c_dot, tau1, tau2, alpha)
    r_tau = dsc.filter_surface(eta_d(t) - eta_c, d1 - eta_c_dot, alpha)
    r_tau_dot = (d2 - eta_c_ddot) + alpha * (d1 - eta_c_dot)
    np.testing.assert_allclose(tau1 * r_tau_dot, -r_tau + tau1 * d2 + tau2 * d1, atol=1e-12)


def test_barrier_term_changes_sign_at_k_theta():
    from blfdsc_jax.model import attitude

    k = 0.5
    inside = attitude.barrier_term(jnp.array([0.1, 0.49, 0.2]), k)
    outside = attitude.barrier_term(jnp.array([0.1, 0.51, 0.2]), k)
    assert float(inside[1]) > 0 > float(outside[1])
    np.testing.assert_array_equal(np.asarray(inside)[[0, 2]], [0.1, 0.2])


def test_reference_autodiff_derivatives():
    ref = get_reference("involute")
    t = 1.7
    p, v, a, psi = ref(jnp.asarray(t))
    np.testing.assert_allclose(v, [5 * t * np.cos(t), 5 * t * np.sin(t), 1.0], rtol=1e-13)
    np.testing.assert_allclose(a, [5 * (np.cos(t) - t * np.sin(t)), 5 * (np.sin(t) + t * np.cos(t)), 0.0], rtol=1e-13, atol=1e-13)
    assert float(psi) == 0.0


def test_vector_field_jit_equals_eager():
    p = bj.make_params("paper")
    ref = get_reference("helix")
    rng = np.random.default_rng(5)
    x = CL.State(*(jnp.asarray(rng.normal(size=3) * 0.3) for _ in range(7)))
    t = jnp.asarray(0.4)
    eager = CL.vector_field(t, x, p, ref)
    jitted = jax.jit(lambda t, x: CL.vector_field(t, x, p, ref))(t, x)
    for a, b in zip(eager, jitted):
        # XLA may fuse/reassociate differently: agreement to a few ulps of the largest term
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(a)) + 1))
