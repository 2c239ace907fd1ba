"""RK4: order 4 by regression (exact linear solution, and the closed loop on a non-stiff case)."""

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

import blfdsc_jax as bj
from blfdsc_jax.model import closed_loop as CL
from blfdsc_jax.sim.rk4 import RK4_REAL_LIMIT, rk4_amplification, rk4_step, stability_excess
from blfdsc_jax.model.references import get_reference


def _slope(dts, errs):
    return np.polyfit(np.log(dts), np.log(errs), 1)[0]


@jax.jit
def _integrate_linear(x0, A, dt, n):
    f = lambda t, x: {"a": A[:2, :2] @ x["a"] + A[:2, 2:] @ x["b"], "b": A[2:, :2] @ x["a"] + A[2:, 2:] @ x["b"]}  # noqa: E731
    return jax.lax.fori_loop(0, n, lambda k, x: rk4_step(f, k * dt, x, dt), x0)


def test_rk4_order_on_exact_linear_solution():
    A = jnp.array([[-0.3, 2.0, 0.1, 0.0], [-2.0, -0.1, 0.0, 0.2], [0.0, 0.5, -1.0, 1.0], [0.3, 0.0, -1.0, -0.5]])
    x0 = {"a": jnp.array([1.0, 0.0]), "b": jnp.array([0.5, -0.2])}
    T = 2.0
    exact = scipy.linalg.expm(np.asarray(A) * T) @ np.array([1.0, 0.0, 0.5, -0.2])
    dts, errs = [], []
    for n in (20, 40, 80, 160):
        x = _integrate_linear(x0, A, T / n, n)
        errs.append(np.linalg.norm(np.concatenate([x["a"], x["b"]]) - exact))
        dts.append(T / n)
    # classical RK4 is 4th order: the log-log slope is 4 up to the higher-order terms (±0.15)
    assert abs(_slope(dts, errs) - 4.0) < 0.15, errs


def test_rk4_order_on_closed_loop_non_stiff_case():
    """Level start near hover: attitude rate ~K/I ≈ 4e3 1/s, so dt ≤ 1e-4 is in RK4's asymptotic range."""
    p = bj.make_params("level", x0=0.2, y0=-0.1, z0=0.8, theta0=0.1, phi0=-0.05)
    ref = get_reference("hover")
    f = lambda t, x: CL.vector_field(t, x, p, ref)  # noqa: E731

    @jax.jit
    def run(dt, n):
        return jax.lax.fori_loop(0, n, lambda k, x: rk4_step(f, k * dt, x, dt), CL.initial_state(p, ref))

    T = 0.2
    fine = run(T / 8000, 8000)
    dts, errs = [], []
    for n in (400, 800, 1600):
        x = run(T / n, n)
        errs.append(max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(x, fine)))
        dts.append(T / n)
    assert abs(_slope(dts, errs) - 4.0) < 0.3, errs


def test_rk4_stability_function():
    assert abs(abs(complex(rk4_amplification(-RK4_REAL_LIMIT))) - 1.0) < 1e-9
    # inside the region: no excess; outside on the negative real axis: excess
    assert float(stability_excess(jnp.array([-1.0 + 0j, -2.7 + 0j, 0.5j]))) <= 0.0
    assert float(stability_excess(jnp.array([-2.9 + 0j]))) > 0.0
    # a growing mode (e.g. an escaping filter) is not a numerical failure: RK4 grows it less than exp
    assert float(stability_excess(jnp.array([3.0 + 0j, 40.0 + 0j]))) <= 0.0
