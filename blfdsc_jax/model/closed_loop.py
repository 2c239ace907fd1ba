"""The closed-loop vector field: vehicle (1)-(2) under the hierarchy (10)-(27).

State (21 numbers per lane), a pytree :class:`State` of seven 3-vectors:
ζ, ζ̇ (m, m/s, inertial, z up), e_f (filter (11)), η = (φ, θ, ψ), η̇ (rad, rad/s),
η_c, η̇_c (DSC filter (18)).

A State's vectors are either (3,) arrays (the public form: :func:`initial_state`, what
:func:`blfdsc_jax.rollout` returns) or :class:`~blfdsc_jax.model.vec3.Vec3` triples of scalars (the
form the runner integrates: 21 scalar leaves, so that under ``vmap`` the RK4 stages and the whole
right-hand side are elementwise on ``(B,)`` arrays).  :func:`vector_field`, :func:`terms`,
:func:`derivative` and :func:`desired_attitude_rates` return the form they are given;
:func:`as_vec3` and :func:`as_arrays` convert.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from . import attitude, dsc, position, vehicle
from .vec3 import Vec3, stack, vec


class State(NamedTuple):
    zeta: Any  # (3,) position (m)
    zeta_dot: Any  # (3,) velocity (m/s)
    e_f: Any  # (3,) auxiliary filter state of (11)
    eta: Any  # (3,) Euler angles φ, θ, ψ (rad)
    eta_dot: Any  # (3,) Euler rates (rad/s)
    eta_c: Any  # (3,) filtered attitude command of (18) (rad)
    eta_c_dot: Any  # (3,) its rate (rad/s)


STATE_NAMES = State._fields


def as_vec3(x: State) -> State:
    """The State with each vector as a :class:`Vec3` (a Vec3 State is returned as is)."""
    return State(*(vec(a) for a in x))


def as_arrays(x: State) -> State:
    """The State with each vector as a (3,) array."""
    return State(*(stack(a) for a in x))


def _is_vec3(x: State) -> bool:
    return isinstance(x.zeta, Vec3)


class Terms(NamedTuple):
    """Every intermediate signal of the hierarchy at one (t, x)."""

    zeta_d: Any
    zeta_d_dot: Any
    zeta_d_ddot: Any
    psi_d: Any
    e_zeta: Any
    e_zeta_dot: Any
    r_zeta: Any
    e_f_dot: Any
    T_d: Any
    thrust: Any
    eta_d: Any
    eta_c_ddot: Any
    u: Any  # generalised torque Jᵀτ
    e_eta: Any
    r_eta: Any
    trig: Any  # vehicle.Trig of η


_TERM_VECTORS = ("zeta_d", "zeta_d_dot", "zeta_d_ddot", "e_zeta", "e_zeta_dot", "r_zeta", "e_f_dot", "T_d", "eta_d",
                 "eta_c_ddot", "u", "e_eta", "r_eta")


def _terms_as_arrays(tm: Terms) -> Terms:
    return tm._replace(**{n: stack(getattr(tm, n)) for n in _TERM_VECTORS})


def desired_attitude(t, zeta, zeta_dot, e_f, p, ref):
    """η_d as a function of (t, ζ, ζ̇, e_f): (12) then (14)-(15)."""
    zd, zd_dot, zd_ddot, psi_d = ref(t)
    e, _ = position.tracking_errors(zeta, zeta_dot, zd, zd_dot)
    T_d = position.desired_thrust(p.vehicle.mass, zd_ddot, e, e_f, p.gains.k_zeta)
    return position.desired_angles(T_d, psi_d)


def terms(t, x: State, p, ref) -> Terms:
    """Evaluate the whole control hierarchy at time t and state x (vectors in x's form)."""
    tm = _terms(t, as_vec3(x), p, ref)
    return tm if _is_vec3(x) else _terms_as_arrays(tm)


def _terms(t, x: State, p, ref) -> Terms:
    g = p.gains
    zd, zd_dot, zd_ddot, psi_d = ref(t)
    zd, zd_dot, zd_ddot = vec(zd), vec(zd_dot), vec(zd_ddot)
    e, e_dot = position.tracking_errors(x.zeta, x.zeta_dot, zd, zd_dot)
    r = position.filtered_error(e, e_dot, x.e_f, g.alpha_zeta)
    ef_dot = position.aux_filter_rate(e, x.e_f, r, g.k_zeta, g.gamma_zeta)
    T_d = position.desired_thrust(p.vehicle.mass, zd_ddot, e, x.e_f, g.k_zeta)
    thrust = position.norm(T_d)  # (43) T = ‖T_d‖
    eta_d = position.desired_angles(T_d, psi_d)
    eta_c_ddot = dsc.filter_accel(eta_d, x.eta_c, x.eta_c_dot, g.tau1, g.tau2, g.alpha_tau)
    tr = vehicle.trig(x.eta)
    u, e_eta, r_eta = attitude.torque_terms(p.vehicle, g, tr, x.eta, x.eta_dot, x.eta_c, x.eta_c_dot, eta_c_ddot)
    return Terms(zd, zd_dot, zd_ddot, psi_d, e, e_dot, r, ef_dot, T_d, thrust, eta_d, eta_c_ddot, u, e_eta, r_eta, tr)


def derivative(x: State, tm: Terms, p) -> State:
    """ẋ from the state and the hierarchy's signals (in x's form)."""
    xv = as_vec3(x)
    zeta_ddot = vehicle.translational_accel(p.plant, tm.trig, tm.thrust)  # the plant, not the model
    eta_ddot = vehicle.rotational_accel(p.plant, tm.trig, xv.eta_dot, tm.u)
    dx = State(xv.zeta_dot, zeta_ddot, vec(tm.e_f_dot), xv.eta_dot, eta_ddot, xv.eta_c_dot, vec(tm.eta_c_ddot))
    return dx if _is_vec3(x) else as_arrays(dx)


def vector_field(t, x: State, p, ref) -> State:
    """ẋ = f(t, x; p) of the closed loop (in x's form: (3,) arrays or Vec3)."""
    xv = as_vec3(x)
    dx = derivative(xv, _terms(t, xv, p, ref), p)
    return dx if _is_vec3(x) else as_arrays(dx)


def desired_attitude_rates(t, x: State, p, ref):
    """(η̇_d, η̈_d) along the closed-loop flow, exactly, by nested ``jvp`` (for ε₁, ε₂ of (53)).

    η_d depends on (t, ζ, ζ̇, e_f); its rate needs ζ̈ (which depends on η) and ė_f, so the
    second derivative is a jvp of the first along (1, ζ̇, ζ̈, ė_f, η̇).  The controller never
    uses these; they only measure the ultimate-bound constants.  Returned in x's form.
    """
    g = p.gains
    vec3_form = _is_vec3(x)
    x = as_vec3(x)

    def pos_flow(s, zeta, zeta_dot, e_f, eta):
        zd, zd_dot, zd_ddot, _ = ref(s)
        e, e_dot = position.tracking_errors(zeta, zeta_dot, zd, zd_dot)
        r = position.filtered_error(e, e_dot, e_f, g.alpha_zeta)
        ef_dot = position.aux_filter_rate(e, e_f, r, g.k_zeta, g.gamma_zeta)
        T_d = position.desired_thrust(p.vehicle.mass, zd_ddot, e, e_f, g.k_zeta)
        zeta_ddot = vehicle.translational_accel(p.plant, vehicle.trig(eta), position.norm(T_d))
        return zeta_dot, zeta_ddot, ef_dot

    def rate(s, zeta, zeta_dot, e_f, eta):
        v = pos_flow(s, zeta, zeta_dot, e_f, eta)
        f = lambda s_, a, b, c: desired_attitude(s_, a, b, c, p, ref)  # noqa: E731
        return jax.jvp(f, (s, zeta, zeta_dot, e_f), (jnp.ones_like(s),) + v)[1]

    primals = (t, x.zeta, x.zeta_dot, x.e_f, x.eta)
    zeta_dot, zeta_ddot, ef_dot = pos_flow(*primals)
    tangents = (jnp.ones_like(t), zeta_dot, zeta_ddot, ef_dot, x.eta_dot)
    rates = jax.jvp(rate, primals, tangents)
    return rates if vec3_form else tuple(stack(r) for r in rates)


def initial_state(p, ref, t0=0.0) -> State:
    """x(0): ζ(0) = (x0, y0, z0), ζ̇(0) = (xdot0, ydot0, zdot0), η(0) = (φ0, θ0, ψ0),
    η̇(0) = (phidot0, thetadot0, psidot0) (Euler rates; all rates 0 by default: at rest), e_f(0) = 0,
    η_c(0) = η_d(0), η̇_c(0) = 0 (docs/paper/errata.md, 3)."""
    i = p.init
    dtype = jnp.result_type(i.theta0)
    zero = jnp.zeros(3, dtype)
    zeta = jnp.stack([i.x0, i.y0, i.z0])
    zeta_dot = jnp.stack([i.xdot0, i.ydot0, i.zdot0])
    eta = jnp.stack([i.phi0, i.theta0, i.psi0])
    eta_dot = jnp.stack([i.phidot0, i.thetadot0, i.psidot0])
    eta_d0 = stack(desired_attitude(jnp.asarray(t0, dtype), zeta, zeta_dot, zero, p, ref))
    return State(zeta, zeta_dot, zero, eta, eta_dot, eta_d0, zero)
