"""Vehicle dynamics (1)-(2): ZYX Euler angles, thrust direction, E-L rotational terms.

All 3×3 algebra is written as explicit scalar expressions (no small-matrix solves), and the six
transcendentals sin/cos(φ, θ, ψ) are computed once per evaluation (:func:`trig`, through
:func:`~blfdsc_jax.model.vec3.sincos`, so that XLA does not recompute them in every fused loop).
Vectors are taken as any length-3 indexable ((3,) array, :class:`~blfdsc_jax.model.vec3.Vec3`) and
returned as :class:`~blfdsc_jax.model.vec3.Vec3` triples of scalars, so that under ``vmap`` every
intermediate is a ``(B,)`` array (no ``(B, 3)`` concatenates and slices); η = (φ, θ, ψ).

Symbols: J(η) velocity transformation (ω = J η̇), I = diag(Ixx, Iyy, Izz),
M_η = Jᵀ I J (inertia tensor of (2)), V_η = Jᵀ I J̇ − Jᵀ S(I J η̇) J (centripetal-Coriolis
matrix of (2), satisfies Property 2 (5)), b3 = R(η)ᵀ e_z (thrust direction of (1), (37)-(39)).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from .params import G
from .vec3 import Vec3, sincos, stack, vec

_v = Vec3


class Trig(NamedTuple):
    """sin/cos of the Euler angles, computed once per evaluation and shared by every product."""

    sphi: Any
    cphi: Any
    sth: Any
    cth: Any
    spsi: Any
    cpsi: Any


def trig(eta) -> Trig:
    """The six transcendentals every J-, M- and b3-product needs (computed once, not per product)."""
    (sphi, cphi), (sth, cth), (spsi, cpsi) = sincos(eta[0]), sincos(eta[1]), sincos(eta[2])
    return Trig(sphi, cphi, sth, cth, spsi, cpsi)


def b3(tr: Trig):
    """Thrust direction R(η)ᵀ e_z = (cφ sθ cψ + sφ sψ, cφ sθ sψ − sφ cψ, cφ cθ), cf. (37)-(39)."""
    sphi, cphi, sth, cth, spsi, cpsi = tr
    return _v(cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth)


def J_mv(tr: Trig, v):
    """ω = J(η) v with J = [[1, 0, −sθ], [0, cφ, sφ cθ], [0, −sφ, cφ cθ]] (det J = cos θ)."""
    sphi, cphi, sth, cth = tr.sphi, tr.cphi, tr.sth, tr.cth
    return _v(v[0] - sth * v[2], cphi * v[1] + sphi * cth * v[2], -sphi * v[1] + cphi * cth * v[2])


def JT_mv(tr: Trig, w):
    """J(η)ᵀ w."""
    sphi, cphi, sth, cth = tr.sphi, tr.cphi, tr.sth, tr.cth
    return _v(w[0], cphi * w[1] - sphi * w[2], -sth * w[0] + sphi * cth * w[1] + cphi * cth * w[2])


def Jinv_mv(tr: Trig, w):
    """J(η)⁻¹ w = [[1, sφ tθ, cφ tθ], [0, cφ, −sφ], [0, sφ/cθ, cφ/cθ]] w (singular at cθ = 0)."""
    sphi, cphi, sth, cth = tr.sphi, tr.cphi, tr.sth, tr.cth
    a = (sphi * w[1] + cphi * w[2]) / cth
    return _v(w[0] + sth * a, cphi * w[1] - sphi * w[2], a)


def JinvT_mv(tr: Trig, v):
    """J(η)⁻ᵀ v = [[1, 0, 0], [sφ tθ, cφ, sφ/cθ], [cφ tθ, −sφ, cφ/cθ]] v."""
    sphi, cphi, sth, cth = tr.sphi, tr.cphi, tr.sth, tr.cth
    b = (sth * v[0] + v[2]) / cth
    return _v(v[0], sphi * b + cphi * v[1], cphi * b - sphi * v[1])


def Jdot_mv(tr: Trig, eta_dot, v):
    """J̇(η, η̇) v, the time derivative of J along η̇."""
    sphi, cphi, sth, cth = tr.sphi, tr.cphi, tr.sth, tr.cth
    dphi, dth = eta_dot[0], eta_dot[1]
    return _v(
        -cth * dth * v[2],
        -sphi * dphi * v[1] + (cphi * cth * dphi - sphi * sth * dth) * v[2],
        -cphi * dphi * v[1] + (-sphi * cth * dphi - cphi * sth * dth) * v[2],
    )


def cross(a, b):
    return _v(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def inertia(vehicle):
    return _v(vehicle.Ixx, vehicle.Iyy, vehicle.Izz)


def M_mv(tr: Trig, I, v):
    """M_η(η) v = Jᵀ I J v, (2)."""
    return JT_mv(tr, I * J_mv(tr, v))


def Minv_mv(tr: Trig, I, w):
    """M_η(η)⁻¹ w = J⁻¹ I⁻¹ J⁻ᵀ w."""
    return Jinv_mv(tr, JinvT_mv(tr, w) / I)


def V_mv(tr: Trig, eta_dot, I, v):
    """V_η(η, η̇) v = Jᵀ (I J̇ v − (I J η̇) × (J v)), (2); satisfies Property 2 (5)."""
    omega = J_mv(tr, eta_dot)
    return JT_mv(tr, I * Jdot_mv(tr, eta_dot, v) - cross(I * omega, J_mv(tr, v)))


def translational_accel(plant, tr: Trig, thrust):
    """(1) for the plant: m_p ζ̈ = b3(η) T − m_p g e_z + F, i.e. ζ̈ = (b3 T + F)/m_p − g e_z.

    ``plant`` is a :class:`~blfdsc_jax.model.params.Plant`, or a ``Vehicle`` (the nominal model,
    no disturbance)."""
    m, F = _plant_mass_force(plant)
    b, s = b3(tr), thrust / m
    return _v(b.x * s + F[0] / m, b.y * s + F[1] / m, b.z * s + F[2] / m - G)


def rotational_accel(plant, tr: Trig, eta_dot, gen_torque):
    """(2) for the plant: M_η(I_p) η̈ + V_η(I_p) η̇ = Jᵀ (τ + τ_d), solved for η̈ given the
    controller's generalised torque u = Jᵀ τ (the same motion as I_p ω̇ + ω × I_p ω = τ + τ_d)."""
    I, tau_d = _plant_inertia_torque(plant)
    u = vec(gen_torque) + JT_mv(tr, tau_d) if tau_d is not None else gen_torque
    return Minv_mv(tr, I, u - V_mv(tr, eta_dot, I, eta_dot))


def _plant_mass_force(plant):
    if hasattr(plant, "plant_mass"):
        return plant.plant_mass, (plant.force_x, plant.force_y, plant.force_z)
    return plant.mass, (0.0, 0.0, 0.0)


def _plant_inertia_torque(plant):
    if hasattr(plant, "plant_mass"):
        return _v(plant.plant_Ixx, plant.plant_Iyy, plant.plant_Izz), (plant.torque_x, plant.torque_y, plant.torque_z)
    return inertia(plant), None


def matrix(mv, *args):
    """Dense 3×3 matrix of a matrix-vector product ``mv(*args, v)`` (tests and diagnostics)."""
    eye = jnp.eye(3)
    return jnp.stack([stack(mv(*args, eye[i])) for i in range(3)], axis=1)
