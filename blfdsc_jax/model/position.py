"""Position loop (10)-(15): saturated position control, auxiliary filter, desired thrust and attitude.

Symbols: e_ζ = ζ_d − ζ (m), r_ζ filtered tracking error (10), e_f auxiliary filter state (11),
T_d desired propulsive force (12) (N), η_d = (φ_d, θ_d, ψ_d) desired attitude (14)-(15) (rad).
Vectors are taken as any length-3 indexable and returned as :class:`~blfdsc_jax.model.vec3.Vec3`.
"""

from __future__ import annotations

import jax.numpy as jnp

from .params import G
from .vec3 import Vec3, each, sincos, vec


def tracking_errors(zeta, zeta_dot, zeta_d, zeta_d_dot):
    """e_ζ = ζ_d − ζ and ė_ζ."""
    return vec(zeta_d) - zeta, vec(zeta_d_dot) - zeta_dot


def filtered_error(e, e_dot, e_f, alpha_zeta):
    """(10) r_ζ = ė_ζ + α_ζ tanh(e_ζ) + tanh(e_f)."""
    return vec(e_dot) + alpha_zeta * each(jnp.tanh, e) + each(jnp.tanh, e_f)


def aux_filter_rate(e, e_f, r, k_zeta, gamma_zeta):
    """(11) ė_f = Cosh²(e_f) (−k_ζ r_ζ + tanh(e_ζ) − γ_ζ tanh(e_f)), e_f(0) = 0.

    Can escape in finite time (tanh e_f → ±1): detected by :mod:`blfdsc_jax.sim.metrics`.
    """
    return each(jnp.cosh, e_f) ** 2 * (-k_zeta * vec(r) + each(jnp.tanh, e) - gamma_zeta * each(jnp.tanh, e_f))


def desired_thrust(mass, zeta_d_ddot, e, e_f, k_zeta):
    """(12) T_d = m ζ̈_d + 2 m tanh(e_ζ) − k_ζ m tanh(e_f) + (0, 0, m g)."""
    s = vec(zeta_d_ddot) + 2.0 * each(jnp.tanh, e) - k_zeta * each(jnp.tanh, e_f)
    return mass * Vec3(s.x, s.y, s.z + G)


def desired_angles(T_d, psi_d):
    """(14)-(15): φ_d, θ_d that make b3(η_d) = T_d/‖T_d‖ for the given ψ_d (needs T_zd > 0).

    φ_d = arctan((T_xd sψ − T_yd cψ) / √((T_xd cψ + T_yd sψ)² + T_zd²)),
    θ_d = arctan((T_xd cψ + T_yd sψ) / T_zd), as printed (arctan, not arctan2).
    """
    s, c = sincos(psi_d)
    a = T_d[0] * c + T_d[1] * s
    phi_d = jnp.arctan((T_d[0] * s - T_d[1] * c) / jnp.sqrt(a * a + T_d[2] * T_d[2]))
    theta_d = jnp.arctan(a / T_d[2])
    return Vec3(phi_d, theta_d, psi_d)


def norm(v):
    return jnp.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
