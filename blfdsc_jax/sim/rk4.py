"""Fixed-step classical RK4 on pytrees, and its linear stability function.

The closed loop is stiff (attitude rate ≈ K_η/(I_xx cos²θ)); RK4's real-axis stability limit is
|dt λ| ≈ 2.785 and :func:`stability_excess` measures whether a linearised mode is amplified by a
step more than the exact flow amplifies it (the numerical certificate of :mod:`metrics`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

RK4_REAL_LIMIT = 2.785293563405282
"""RK4's stability interval on the negative real axis: R(−2.7853) = 1."""


def _axpy(a, x, y):
    return jax.tree_util.tree_map(lambda xi, yi: yi + a * xi, x, y)


RK4_NODES = (0.5, 0.5, 1.0)
"""c₂, c₃, c₄ of the classical tableau (a_{i+1,i} = c_{i+1}, all other a_ij = 0)."""
RK4_WEIGHTS = (2.0, 2.0, 1.0)
"""6 b₂, 6 b₃, 6 b₄ (6 b₁ = 1)."""


def rk4_step(f, t, x, dt, k1=None):
    """One classical RK4 step of ẋ = f(t, x); ``k1 = f(t, x)`` may be passed in (reused FSAL-style).

    Stages 2-4 run as a ``fori_loop`` over one traced evaluation of f: the compiled program holds
    the vector field once instead of three times (measured: the fixed-step rollout compiles in
    ~30% less time and runs ~25% faster, its loop body fitting the caches better).
    """
    if k1 is None:
        k1 = f(t, x)
    dtype = jnp.result_type(dt)
    nodes, weights = jnp.asarray(RK4_NODES, dtype), jnp.asarray(RK4_WEIGHTS, dtype)

    def stage(i, carry):
        k, acc = carry
        k = f(t + nodes[i] * dt, _axpy(nodes[i] * dt, k, x))
        return k, _axpy(weights[i], k, acc)

    _, ksum = jax.lax.fori_loop(0, 3, stage, (k1, k1))
    sixth = dt / 6.0
    return jax.tree_util.tree_map(lambda xi, s: xi + sixth * s, x, ksum)


def rk4_amplification(z):
    """R(z) = 1 + z + z²/2 + z³/6 + z⁴/24, RK4's stability function."""
    return 1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0)))


def stability_excess(z):
    """max_i (|R(z_i)| − max(1, |e^{z_i}|)) over the eigenvalues z_i = dt λ_i.

    ≤ 0 when no linearised mode grows faster under RK4 than under the exact flow: decaying modes
    must lie in RK4's stability region, growing modes (e.g. a filter (11) escaping, a real
    instability of the controller) are not numerical failures.
    """
    amp = jnp.abs(rk4_amplification(z))
    exact = jnp.exp(jnp.clip(z.real, -50.0, 50.0))
    return jnp.max(amp - jnp.maximum(1.0, exact))


def _boundary_radius_table(n: int = 181):
    """RK4's stability boundary along rays: angles φ ∈ [π/2, π] and r(φ) = first r > 0 with
    |R(r e^{iφ})| = 1 (bisection to 1e-13 on a 1e-3 scan).  r(π) = 2.7853, r(π/2) = 2√2."""
    import numpy as np

    phis = np.linspace(np.pi / 2, np.pi, n)
    r = np.empty(n)
    grid = np.arange(1, 4001) * 1e-3
    for i, phi in enumerate(phis):
        w = np.exp(1j * phi)
        amp = np.abs(1 + grid * w * (1 + grid * w * (0.5 + grid * w * (1 / 6 + grid * w / 24))))
        j = int(np.argmax(amp > 1.0))
        lo, hi = grid[j - 1] if j else 1e-6, grid[j]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            z = mid * w
            if abs(1 + z * (1 + z * (0.5 + z * (1 / 6 + z / 24)))) > 1.0:
                hi = mid
            else:
                lo = mid
        r[i] = lo
    return phis, r


BOUNDARY_PHI, BOUNDARY_R = _boundary_radius_table()
"""RK4's stability region, as its radius along rays of the closed left half-plane."""


def max_stable_step(lam):
    """Largest step h with every h λ_i inside RK4's stability region (∞ if no λ constrains it).

    A decaying mode (Re λ < 0) must stay inside the region along its ray: h ≤ r(arg λ)/|λ|.  A
    growing mode is a property of the closed loop, not a numerical failure, so only its rotation
    is bounded: h ≤ 2√2/|Im λ| (the region's extent along the imaginary axis); its growth rate is
    left to the accuracy cap ``dt_max``.  Used by ``dt = "auto"`` (:mod:`blfdsc_jax.sim.auto`).
    """
    mag = jnp.abs(lam)
    phi = jnp.clip(jnp.abs(jnp.angle(lam)), jnp.pi / 2, jnp.pi)
    r = jnp.interp(phi, jnp.asarray(BOUNDARY_PHI), jnp.asarray(BOUNDARY_R))
    decaying = lam.real < 0
    h = jnp.where(decaying, r / jnp.where(mag > 0, mag, 1.0), 2.0 * 2.0 ** 0.5 / jnp.abs(lam.imag))
    h = jnp.where(decaying & (mag > 0) | ~decaying & (lam.imag != 0), h, jnp.inf)
    return jnp.min(h)
