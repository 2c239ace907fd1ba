"""The closed-loop vector field of ``blfdsc_jax.model.closed_loop`` written in NumPy over a batch axis.

A benchmark peer only: it follows the JAX modules equation by equation (position loop (10)-(15),
DSC filter (18), attitude law (23)-(27), vehicle (1)-(2), involute reference with its analytic
derivatives) so that a vectorised NumPy RK4 can be timed on exactly the same model.  ``peer_numpy.py``
checks it against ``closed_loop.vector_field`` (agreement to round-off) before timing it.

Layout: the state of B lanes is one ``(21, B)`` array, rows in the order of ``closed_loop.State``
(ζ, ζ̇, e_f, η, η̇, η_c, η̇_c, three rows each); parameters are ``(B,)`` arrays (``K_eta``,
``A_eta``: ``(3, B)``).  Component-major rows keep every elementwise op on contiguous memory.
"""

from __future__ import annotations

import numpy as np

G = 9.81


def involute(t):
    """ζ_d, ζ̇_d, ζ̈_d (each a tuple of 3 scalars) and ψ_d of the ``involute`` reference at time t."""
    s, c = np.sin(t), np.cos(t)
    pos = (5.0 * (c + t * s), 5.0 * (s - t * c), t)
    vel = (5.0 * t * c, 5.0 * t * s, 1.0)
    acc = (5.0 * (c - t * s), 5.0 * (s + t * c), 0.0)
    return pos, vel, acc, 0.0


def params_from(values, lanes=None):
    """Per-lane NumPy parameters from resolved+broadcast canonical values (``params.broadcast``)."""
    out = {}
    for k, v in values.items():
        v = np.asarray(v, dtype=np.float64)
        if k in ("K_eta", "A_eta"):
            out[k] = np.ascontiguousarray(v.reshape(-1, 3).T)  # (3, B)
        else:
            out[k] = np.ascontiguousarray(v.reshape(-1))
    return out


def _desired(t, zeta, zeta_dot, e_f, p):
    (zx, zy, zz), (vx, vy, vz), (ax, ay, az), psi = involute(t)
    m, kz, az_ = p["mass"], p["k_zeta"], p["alpha_zeta"]
    e = (zx - zeta[0], zy - zeta[1], zz - zeta[2])
    e_dot = (vx - zeta_dot[0], vy - zeta_dot[1], vz - zeta_dot[2])
    th_e = [np.tanh(ei) for ei in e]
    th_f = [np.tanh(fi) for fi in e_f]
    T = (m * (ax + 2.0 * th_e[0] - kz * th_f[0]),
         m * (ay + 2.0 * th_e[1] - kz * th_f[1]),
         m * (az + 2.0 * th_e[2] - kz * th_f[2] + G))
    sp, cp = np.sin(psi), np.cos(psi)
    a = T[0] * cp + T[1] * sp
    phi_d = np.arctan((T[0] * sp - T[1] * cp) / np.sqrt(a * a + T[2] * T[2]))
    theta_d = np.arctan(a / T[2])
    psi_d = np.full_like(theta_d, psi)
    return e, e_dot, th_e, th_f, T, (phi_d, theta_d, psi_d)


def initial_state(p):
    """x(0) of ``closed_loop.initial_state`` for every lane: (21, B)."""
    B = p["k_zeta"].shape[0]
    z = np.zeros(B)
    zeta = (p["x0"] + z, p["y0"] + z, p["z0"] + z)
    *_, eta_d = _desired(0.0, zeta, (z, z, z), (z, z, z), p)
    x = np.zeros((21, B))
    x[0:3] = zeta
    x[9:12] = (p["phi0"] + z, p["theta0"] + z, p["psi0"] + z)
    x[15:18] = eta_d
    return x


def vector_field(t, x, p, out=None):
    """ẋ = f(t, x; p) for all lanes: x (21, B) → (21, B)."""
    zeta, zeta_dot, e_f = x[0:3], x[3:6], x[6:9]
    eta, eta_dot, eta_c, eta_c_dot = x[9:12], x[12:15], x[15:18], x[18:21]
    if out is None:
        out = np.empty_like(x)
    e, e_dot, th_e, th_f, T, eta_d = _desired(t, zeta, zeta_dot, e_f, p)
    # (10)-(11)
    azeta, kz, gz = p["alpha_zeta"], p["k_zeta"], p["gamma_zeta"]
    for i in range(3):
        r = e_dot[i] + azeta * th_e[i] + th_f[i]
        ch = np.cosh(e_f[i])
        out[6 + i] = ch * ch * (-kz * r + th_e[i] - gz * th_f[i])
    thrust = np.sqrt(T[0] * T[0] + T[1] * T[1] + T[2] * T[2])
    # (18)
    at, t1, t2 = p["alpha_tau"], p["tau1"], p["tau2"]
    ecdd = [(at * (eta_d[i] - eta_c[i]) - t2 * eta_c_dot[i]) / t1 for i in range(3)]
    # trig of η, shared by J, J̇, b3 and the inverses
    sphi, cphi = np.sin(eta[0]), np.cos(eta[0])
    sth, cth = np.sin(eta[1]), np.cos(eta[1])
    spsi, cpsi = np.sin(eta[2]), np.cos(eta[2])
    I = (p["Ixx"], p["Iyy"], p["Izz"])
    dphi, dth = eta_dot[0], eta_dot[1]

    def J(v):
        return (v[0] - sth * v[2], cphi * v[1] + sphi * cth * v[2], -sphi * v[1] + cphi * cth * v[2])

    def JT(w):
        return (w[0], cphi * w[1] - sphi * w[2], -sth * w[0] + sphi * cth * w[1] + cphi * cth * w[2])

    def Jdot(v):
        return (-cth * dth * v[2],
                -sphi * dphi * v[1] + (cphi * cth * dphi - sphi * sth * dth) * v[2],
                -cphi * dphi * v[1] + (-sphi * cth * dphi - cphi * sth * dth) * v[2])

    omega = J(eta_dot)
    Iw = (I[0] * omega[0], I[1] * omega[1], I[2] * omega[2])

    def V(v):  # Jᵀ (I J̇ v − (I J η̇) × (J v))
        jd, jv = Jdot(v), J(v)
        cr = (Iw[1] * jv[2] - Iw[2] * jv[1], Iw[2] * jv[0] - Iw[0] * jv[2], Iw[0] * jv[1] - Iw[1] * jv[0])
        return JT((I[0] * jd[0] - cr[0], I[1] * jd[1] - cr[1], I[2] * jd[2] - cr[2]))

    def M(v):
        jv = J(v)
        return JT((I[0] * jv[0], I[1] * jv[1], I[2] * jv[2]))

    def Minv(w):  # J⁻¹ I⁻¹ J⁻ᵀ w
        b = (sth * w[0] + w[2]) / cth
        v = (w[0] / I[0], (sphi * b + cphi * w[1]) / I[1], (cphi * b - sphi * w[1]) / I[2])
        a = (sphi * v[1] + cphi * v[2]) / cth
        return (v[0] + sth * a, cphi * v[1] - sphi * v[2], a)

    # (23)-(27)
    A, K, kt = p["A_eta"], p["K_eta"], p["k_theta"]
    ea = [eta_c[i] - eta[i] for i in range(3)]
    ea_dot = [eta_c_dot[i] - eta_dot[i] for i in range(3)]
    Mterm = M([ecdd[i] + A[i] * ea_dot[i] for i in range(3)])
    Vterm = V([eta_c_dot[i] + A[i] * ea[i] for i in range(3)])
    bar = (ea[0], ea[1] / (kt * kt - ea[1] * ea[1]), ea[2])
    u = [Mterm[i] + Vterm[i] + K[i] * (ea_dot[i] + A[i] * ea[i]) + ea[i] + bar[i] for i in range(3)]
    # (2) and (1)
    Veta = V(eta_dot)
    etadd = Minv([u[i] - Veta[i] for i in range(3)])
    tm = thrust / p["mass"]
    b3 = (cphi * sth * cpsi + sphi * spsi, cphi * sth * spsi - sphi * cpsi, cphi * cth)
    out[0:3] = zeta_dot
    out[3] = b3[0] * tm
    out[4] = b3[1] * tm
    out[5] = b3[2] * tm - G
    out[9:12] = eta_dot
    out[12:15] = etadd
    out[15:18] = eta_c_dot
    out[18:21] = ecdd
    return out


def rk4(x, p, dt, n_steps, t0=0.0):
    """n_steps classical RK4 steps (time from the step index, as the project does)."""
    x = x.copy()
    k1, k2, k3, k4 = (np.empty_like(x) for _ in range(4))
    tmp = np.empty_like(x)
    half, sixth = 0.5 * dt, dt / 6.0
    for k in range(n_steps):
        t = t0 + k * dt
        vector_field(t, x, p, k1)
        np.multiply(k1, half, out=tmp); tmp += x  # noqa: E702
        vector_field(t + half, tmp, p, k2)
        np.multiply(k2, half, out=tmp); tmp += x  # noqa: E702
        vector_field(t + half, tmp, p, k3)
        np.multiply(k3, dt, out=tmp); tmp += x  # noqa: E702
        vector_field(t + dt, tmp, p, k4)
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        k2 *= sixth
        x += k2
    return x
