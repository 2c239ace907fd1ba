"""BLF attitude law (23)-(27) with the pitch barrier |e_θ| < k_θ.

**Decision** (docs/paper/errata.md, 6): the torque law (26) is missing from the text; the one that turns the
open-loop error system (25) into the closed loop (35) is

    Jᵀ τ = M_η (η̈_c + A_η ė_η) + V_η (η̇_c + A_η e_η) + K_η r_η + e_η + η̄,

with η̈_c from the filter (18), so no derivative of η_d is ever computed by the controller.
Vectors are taken as any length-3 indexable and returned as :class:`~blfdsc_jax.model.vec3.Vec3`.
"""

from __future__ import annotations

from .vec3 import Vec3, vec
from .vehicle import JinvT_mv, M_mv, V_mv, inertia


def attitude_errors(eta_c, eta_c_dot, eta, eta_dot, A_eta):
    """(23) e_η = η_c − η, ė_η, and (24) r_η = ė_η + A_η e_η (A_η diagonal)."""
    e = vec(eta_c) - eta
    e_dot = vec(eta_c_dot) - eta_dot
    return e, e_dot, e_dot + vec(A_eta) * e


def barrier_term(e, k_theta):
    """(27) η̄ = (e_φ, e_θ / (k_θ² − e_θ²), e_ψ); changes sign if |e_θ| reaches k_θ."""
    return Vec3(e[0], e[1] / (k_theta * k_theta - e[1] * e[1]), e[2])


def torque_terms(vehicle, gains, tr, eta, eta_dot, eta_c, eta_c_dot, eta_c_ddot):
    """Generalised torque u = Jᵀ τ of (26) (decision above) and the errors it uses.

    ``tr = vehicle.trig(eta)``.  Returns ``(u, e_eta, r_eta)``.
    """
    I = inertia(vehicle)
    A = vec(gains.A_eta)
    e, e_dot, r = attitude_errors(eta_c, eta_c_dot, eta, eta_dot, A)
    u = (M_mv(tr, I, vec(eta_c_ddot) + A * e_dot)
         + V_mv(tr, eta_dot, I, vec(eta_c_dot) + A * e)
         + vec(gains.K_eta) * r + e + barrier_term(e, gains.k_theta))
    return u, e, r


def body_torque(tr, u):
    """τ = J⁻ᵀ u (body-frame torque, N m); singular at cos θ = 0 (``tr = vehicle.trig(η)``)."""
    return JinvT_mv(tr, u)
