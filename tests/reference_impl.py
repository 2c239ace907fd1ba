"""Independent NumPy/SciPy reference of the BLF-DSC quadrotor closed loop.

Cross-check for the JAX implementation (Dasgupta, Basu Roy, Bhasin, "Barrier-Lyapunov Function based
Dynamic Surface Control of Quad-Rotorcraft"; numbers in parentheses are the paper's equations, the
decisions are those of ``shared/MODEL.md``).  It is deliberately written along a different route:

* rotation is integrated in body rates (Newton-Euler), ``I w' + w x (I w) = tau`` with
  ``eta' = J(eta)^{-1} w`` solved numerically, instead of the Euler-Lagrange form (2);
* the torque of the (missing) law (26) is computed explicitly, as chosen in MODEL.md,
  ``tau = J^{-T} [M (eta_c'' + A e') + V (eta_c' + A e) + K r + e + eta_bar]``;
* the thrust direction b3 is the third column of ``Rz(psi) Ry(theta) Rx(phi)`` (matrix products);
* reference derivatives are written by hand, not obtained by autodiff;
* the ODE is solved by the adaptive integrators of ``scipy.integrate.solve_ivp`` (default Radau,
  stiff; LSODA is the fastest accurate choice here, see ``reference_rollout``).

Plant mismatch and constant disturbances (MODEL.md, "Beyond the paper"): the controller (10)-(27)
always uses the nominal ``mass``, ``Ixx``, ``Iyy``, ``Izz``; only the plant's equations of motion use
``plant_mass``, ``plant_Ixx``, ``plant_Iyy``, ``plant_Izz`` (default: the nominal value of the same
parameter set) and the constant force F = (``force_x``, ``force_y``, ``force_z``) (N, inertial) and
torque tau_d = (``torque_x``, ``torque_y``, ``torque_z``) (N m, body frame), default 0:

    m_p zeta'' = b3(eta) T - m_p g e_z + F,        I_p w' + w x (I_p w) = tau + tau_d.

State layout of ``closed_loop_rhs`` (21 numbers, inertial frame z up, SI units, radians):

    y[0:3]   zeta       position (m)                       y[3:6]   zeta_dot   velocity (m/s)
    y[6:9]   e_f        auxiliary filter (11)              y[9:12]  eta        (phi, theta, psi) ZYX
    y[12:15] omega      body rates (rad/s)                 y[15:18] eta_c      DSC filter output (18)
    y[18:21] eta_c_dot  DSC filter rate

Every kernel broadcasts over leading axes, so the vector field also accepts ``y`` of shape (21, k)
(used as ``vectorized=True`` by the solver's finite-difference Jacobian).
"""
import numpy as np
from scipy.integrate import BDF, DOP853, LSODA, RK23, RK45, Radau

G = 9.81
E_Z = np.array([0.0, 0.0, 1.0])
#: Section 6 of the paper; alpha_tau is not printed there (MODEL.md: 1.0 assumed).
PAPER = dict(mass=0.468, Ixx=4.856e-3, Iyy=4.856e-3, Izz=8.801e-3, k_zeta=10.0, alpha_zeta=1.0,
             gamma_zeta=1.0, K_eta=20.0, A_eta=50.0, tau1=1e-4, tau2=1e-3, alpha_tau=1.0,
             k_theta=1.3, theta0=1.2, phi0=0.0, psi0=0.0, x0=0.0, y0=0.0, z0=0.0,
             xdot0=0.0, ydot0=0.0, zdot0=0.0, phidot0=0.0, thetadot0=0.0, psidot0=0.0)
#: Plant parameters beyond the paper (MODEL.md).  ``None`` (the default) means "the nominal value":
#: plant_mass = mass, plant_Ixx = Ixx, ... of the same parameter set, so they are not in PAPER.
PLANT_NOMINAL = dict(plant_mass="mass", plant_Ixx="Ixx", plant_Iyy="Iyy", plant_Izz="Izz")
#: Constant disturbances: force in N (inertial frame), torque in N m (body frame).
DISTURBANCES = dict(force_x=0.0, force_y=0.0, force_z=0.0, torque_x=0.0, torque_y=0.0, torque_z=0.0)
#: Every accepted parameter name.
PARAM_KEYS = frozenset(PAPER) | frozenset(PLANT_NOMINAL) | frozenset(DISTURBANCES)
REFERENCES = ("involute", "involute_printed", "hover", "helix")
# |e_f| beyond which filter (11) is declared escaped (MODEL.md).  10, not 20: near the finite-time
# blow-up the time left is ~ (1 - tanh|e_f|)/|d tanh e_f/dt| ~ 2 exp(-2|e_f|)/10, below the float64
# spacing of t once |e_f| > ~16, so Radau/BDF/DOP853 stop before 20; from 10 on, < 1e-9 s remain.
ESCAPE_LIMIT = 10.0
METHODS = dict(Radau=Radau, BDF=BDF, LSODA=LSODA, RK45=RK45, RK23=RK23, DOP853=DOP853)


def _real(name, v):
    try:
        return float(v)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} = {v!r} is not a real number") from None


class _Params:
    """Parsed parameters; missing keys fall back to PAPER (plant_* to the nominal value of the same
    set, disturbances to 0), unknown keys are an error."""

    def __init__(self, params):
        unknown = set(params) - PARAM_KEYS
        if unknown:
            raise ValueError(f"unknown parameter(s): {sorted(unknown)}")
        q = {**PAPER, **DISTURBANCES, **params}
        for k, nominal in PLANT_NOMINAL.items():
            if q.get(k) is None:
                q[k] = q[nominal]
        for k, v in q.items():
            if k not in ("K_eta", "A_eta", "alpha_tau"):
                setattr(self, k, _real(k, v))
        for k, nominal in PLANT_NOMINAL.items():
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0.0):
                how = "" if params.get(k) is not None else f" (defaulted to {nominal})"
                raise ValueError(f"plant parameter {k} = {v}{how} must be finite and > 0")
        for k in DISTURBANCES:
            if not np.isfinite(getattr(self, k)):
                raise ValueError(f"disturbance {k} = {getattr(self, k)} must be finite")
        self.K = np.broadcast_to(np.asarray(q["K_eta"], float), (3,)).copy()
        self.A = np.broadcast_to(np.asarray(q["A_eta"], float), (3,)).copy()
        a = q["alpha_tau"]
        # MODEL.md: alpha_tau is a number or "from (19)": tau2 = alpha_tau tau1 + 1.
        self.alpha_tau = (self.tau2 - 1.0) / self.tau1 if isinstance(a, str) else float(a)
        if self.alpha_tau <= 0.0:
            raise ValueError(f"alpha_tau = {self.alpha_tau} <= 0 is invalid (19)")
        self.I = np.array([self.Ixx, self.Iyy, self.Izz])          # nominal: controller only
        self.I_p = np.array([self.plant_Ixx, self.plant_Iyy, self.plant_Izz])  # plant
        self.F = np.array([self.force_x, self.force_y, self.force_z])
        self.tau_d = np.array([self.torque_x, self.torque_y, self.torque_z])
        # m_p zeta'' = b3 T - m_p g e_z + F  <=>  zeta'' = b3 T / m_p - (g e_z - F / m_p).  Grouped so
        # that F = 0, m_p = m gives the nominal b3 T / m - g e_z bit for bit (x - 0.0 == x exactly,
        # while x + 0.0 would turn -0.0 into +0.0).
        self.gravity_minus_force = G * E_Z - self.F / self.plant_mass


def _as_params(params):
    return params if isinstance(params, _Params) else _Params(params)


# ----------------------------------------------------------------------- small array helpers
def _pack(entries, tail):
    """Array of shape broadcast(entries) + tail from a flat list of broadcastable entries."""
    shape = np.broadcast(*entries).shape
    out = np.empty(shape + (len(entries),))
    for k, e in enumerate(entries):
        out[..., k] = e
    return out.reshape(shape + tail)


def _vec(*c):
    return _pack(c, (3,))


def _mat(*c):
    return _pack(c, (3, 3))


def _mv(A, v):
    return (A @ v[..., None])[..., 0]


def _T(A):
    return np.swapaxes(A, -1, -2)


def _cross(a, b):
    a1, a2, a3, b1, b2, b3 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    return _vec(a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1)


# ----------------------------------------------------------------------- references (Section 6)
def reference_signals(reference, t):
    """zeta_d, zeta_d_dot, zeta_d_ddot (shape t.shape + (3,)) and psi_d, derivatives by hand."""
    t = np.asarray(t, float)
    c, s = np.cos(t), np.sin(t)
    if reference == "involute":  # circle involute (MODEL.md decision)
        p = (5 * (c + t * s), 5 * (s - t * c), t)
        v = (5 * t * c, 5 * t * s, 1.0)
        a = (5 * (c - t * s), 5 * (s + t * c), 0.0)
        psi = 0.0 * t
    elif reference == "involute_printed":  # y_d exactly as printed in Section 6
        p = (5 * (c + t * s), 5 * (t * s - t * c), t)
        v = (5 * t * c, 5 * (s + t * c - c + t * s), 1.0)
        a = (5 * (c - t * s), 5 * (2 * c - t * s + 2 * s + t * c), 0.0)
        psi = 0.0 * t
    elif reference == "hover":
        p, v, a, psi = (0.0 * t, 0.0, 1.0), (0.0 * t, 0.0, 0.0), (0.0 * t, 0.0, 0.0), 0.0 * t
    elif reference == "helix":
        p = (2 * c, 2 * s, 0.5 * t)
        v = (-2 * s, 2 * c, 0.5)
        a = (-2 * c, -2 * s, 0.0)
        psi = 0.5 * s
    else:
        raise ValueError(f"unknown reference {reference!r}; choose from {REFERENCES}")
    return _vec(*p), _vec(*v), _vec(*a), psi


# ----------------------------------------------------------------------- vehicle kinematics, (1)-(2)
def rotation(eta):
    """R = Rz(psi) Ry(theta) Rx(phi) (body -> inertial; the paper's R(eta)^T)."""
    c, s = np.cos(eta), np.sin(eta)
    cp, ct, cs, sp, st, ss = c[..., 0], c[..., 1], c[..., 2], s[..., 0], s[..., 1], s[..., 2]
    Rx = _mat(1, 0, 0, 0, cp, -sp, 0, sp, cp)
    Ry = _mat(ct, 0, st, 0, 1, 0, -st, 0, ct)
    Rz = _mat(cs, -ss, 0, ss, cs, 0, 0, 0, 1)
    return Rz @ Ry @ Rx


def thrust_direction(eta):
    """b3(eta) = R e_z, the third column of the ZYX rotation, cf. (37)-(39)."""
    return rotation(eta)[..., :, 2]


def J_matrix(eta):
    """Velocity transformation omega = J(eta) eta_dot (2); det J = cos(theta)."""
    sp, cp, st, ct = np.sin(eta[..., 0]), np.cos(eta[..., 0]), np.sin(eta[..., 1]), np.cos(eta[..., 1])
    return _mat(1, 0, -st, 0, cp, sp * ct, 0, -sp, cp * ct)


def J_dot(eta, eta_dot):
    """dJ/dt = sum_k dJ/d(eta_k) eta_dot_k, differentiated by hand (J depends on phi, theta only)."""
    sp, cp, st, ct = np.sin(eta[..., 0]), np.cos(eta[..., 0]), np.sin(eta[..., 1]), np.cos(eta[..., 1])
    dp, dt = eta_dot[..., 0], eta_dot[..., 1]
    return _mat(0, 0, -ct * dt,
                0, -sp * dp, cp * ct * dp - sp * st * dt,
                0, -cp * dp, -sp * ct * dp - cp * st * dt)


def skew(a):
    """S(a) with S(a) b = a x b."""
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    return _mat(0, -a3, a2, a3, 0, -a1, -a2, a1, 0)


def M_eta(eta, I):
    """Inertia in Euler-angle coordinates, M = J^T I J (2)."""
    J = J_matrix(eta)
    return _T(J) @ (np.asarray(I)[:, None] * J)


def V_eta(eta, eta_dot, I, J=None):
    """Coriolis matrix V = J^T I Jdot - J^T S(I J eta_dot) J; Property 2 (5) holds for it."""
    J = J_matrix(eta) if J is None else J
    Jd, I = J_dot(eta, eta_dot), np.asarray(I)
    return _T(J) @ ((I[:, None] * Jd) - skew(I * _mv(J, eta_dot)) @ J)


# ----------------------------------------------------------------------- position loop, (10)-(15)
def _position_loop(p, reference, t, zeta, zeta_dot, e_f):
    """Errors (10), filter rate (11), desired thrust (12), desired angles (14)-(15), chi of (13)."""
    zd, zd_dot, zd_ddot, psi_d = reference_signals(reference, t)
    e, e_dot = zd - zeta, zd_dot - zeta_dot
    te, tf = np.tanh(e), np.tanh(e_f)
    r = e_dot + p.alpha_zeta * te + tf                                          # (10)
    e_f_dot = np.cosh(e_f) ** 2 * (-p.k_zeta * r + te - p.gamma_zeta * tf)     # (11)
    m = p.mass
    T_d = m * zd_ddot + 2 * m * te - p.k_zeta * m * tf + m * G * E_Z           # (12)
    Tx, Ty, Tz = T_d[..., 0], T_d[..., 1], T_d[..., 2]
    cps, sps = np.cos(psi_d), np.sin(psi_d)
    u, w = Tx * cps + Ty * sps, Tx * sps - Ty * cps
    theta_d = np.arctan(u / Tz)                                                 # (15)
    phi_d = np.arctan(w / np.sqrt(u ** 2 + Tz ** 2))                            # (14)
    eta_d = _vec(phi_d, theta_d, psi_d)
    chi = p.alpha_zeta * m * e_dot / np.cosh(e) ** 2 - p.gamma_zeta * m * tf   # chi of (13)
    z_zeta = np.concatenate([r, te, tf], -1)                                    # Lemma, z_zeta
    return dict(e=e, e_dot=e_dot, r=r, e_f_dot=e_f_dot, T_d=T_d, eta_d=eta_d, chi=chi, z_zeta=z_zeta)


# ----------------------------------------------------------------------- closed loop
def _split(y):
    return [y[..., 3 * i:3 * i + 3] for i in range(7)]


def _controls(t, y, p, reference):
    """Controller signals at state ``y`` (last axis 21): position loop (10)-(15), DSC filter rate
    (18), torque (26) and thrust (43).  Uses the nominal mass and inertia only (MODEL.md)."""
    zeta, zeta_dot, e_f, eta, omega, eta_c, eta_c_dot = _split(y)
    pos = _position_loop(p, reference, t, zeta, zeta_dot, e_f)
    # DSC filter (18): tau1 eta_c'' + tau2 eta_c' = alpha_tau (eta_d - eta_c)
    eta_c_ddot = (p.alpha_tau * (pos["eta_d"] - eta_c) - p.tau2 * eta_c_dot) / p.tau1
    J = J_matrix(eta)
    eta_dot = np.linalg.solve(J, omega[..., None])[..., 0]                      # eta' = J^-1 w
    # attitude errors (23), (24), (27)
    e = eta_c - eta
    e_dot = eta_c_dot - eta_dot
    r = e_dot + p.A * e
    et = e[..., 1]
    eta_bar = _vec(e[..., 0], et / (p.k_theta ** 2 - et ** 2), e[..., 2])
    # torque (26) as reconstructed in MODEL.md, turning (25) into (35)
    M = _T(J) @ (p.I[:, None] * J)                                              # M_eta of (2)
    bracket = (_mv(M, eta_c_ddot + p.A * e_dot)
               + _mv(V_eta(eta, eta_dot, p.I, J), eta_c_dot + p.A * e) + p.K * r + e + eta_bar)
    tau = np.linalg.solve(_T(J), bracket[..., None])[..., 0]
    T = np.linalg.norm(pos["T_d"], axis=-1, keepdims=True)                     # T = ||T_d|| (43)
    return pos, eta_dot, eta_c_ddot, tau, T


def _rhs(t, y, p, reference):
    zeta, zeta_dot, e_f, eta, omega, eta_c, eta_c_dot = _split(y)
    pos, eta_dot, eta_c_ddot, tau, T = _controls(t, y, p, reference)
    # plant, Newton-Euler body-rate form of (2) with the plant inertia and the body torque tau_d:
    # I_p w' + w x (I_p w) = tau + tau_d.  Written tau - (w x I_p w - tau_d) so that tau_d = 0
    # reproduces the nominal tau - w x I w bit for bit (see _Params.gravity_minus_force).
    omega_dot = (tau - (_cross(omega, p.I_p * omega) - p.tau_d)) / p.I_p
    # translation (1) with the plant mass and the inertial force F:
    # m_p zeta'' = b3(eta) ||T_d|| - m_p g e_z + F
    zeta_ddot = thrust_direction(eta) * T / p.plant_mass - p.gravity_minus_force
    return np.concatenate([zeta_dot, zeta_ddot, pos["e_f_dot"], eta_dot, omega_dot,
                           eta_c_dot, eta_c_ddot], -1)


def closed_loop_rhs(t, y, params, reference):
    """dy/dt of the closed loop on the 21-number layout of the module docstring.

    ``y`` may be (21,) or (21, k) (columns are states, as ``solve_ivp(vectorized=True)`` passes).
    """
    p = _as_params(params)
    y = np.asarray(y, float)
    return _rhs(t, y.T, p, reference).T


def controller_torque(t, y, params, reference):
    """The controller's body torque tau of (26) (MODEL.md reconstruction) at state ``y`` (21,) or
    (21, k); returns (3,) or (3, k).  It depends on the nominal inertia only, never on plant_* or
    the disturbances (the plant sees tau + tau_d)."""
    p = _as_params(params)
    y = np.asarray(y, float)
    return _controls(t, y.T, p, reference)[3].T


def initial_state(params, reference="involute"):
    """zeta(0) = (x0,y0,z0), zeta'(0) = (xdot0,ydot0,zdot0), e_f(0) = 0, eta(0) = (phi0,theta0,psi0),
    omega(0) = J(eta(0)) (phidot0,thetadot0,psidot0) (the given Euler rates as body rates; 0 by
    default), eta_c(0) = eta_d(0) (from the state at t = 0), eta_c'(0) = 0 (MODEL.md decision for (18))."""
    p = _as_params(params)
    zeta0, eta0, z = np.array([p.x0, p.y0, p.z0]), np.array([p.phi0, p.theta0, p.psi0]), np.zeros(3)
    v0 = np.array([p.xdot0, p.ydot0, p.zdot0])
    omega0 = J_matrix(eta0) @ np.array([p.phidot0, p.thetadot0, p.psidot0])
    eta_d0 = _position_loop(p, reference, 0.0, zeta0, v0, z)["eta_d"]
    return np.concatenate([zeta0, v0, z, eta0, omega0, eta_d0, z])


def reference_rollout(params, reference="involute", horizon=10.0, t_eval=None, method="Radau",
                      rtol=1e-10, atol=1e-10):
    """Integrate the closed loop from ``initial_state`` over [0, horizon].

    Uses the integrators behind ``scipy.integrate.solve_ivp`` (``method`` as there; Radau/BDF get a
    vectorized finite-difference Jacobian), stepped by hand so that a run stops cleanly at the end
    of the step where the auxiliary filter (11) escapes (max |e_f| > ESCAPE_LIMIT), |e_theta|
    reaches k_theta (barrier breached) or the state stops being finite.  ``solve_ivp`` itself can
    not: its event root-finding fails on LSODA's dense output near the finite-time blow-up, and
    LSODA without an event grinds on it for minutes.  ``status`` is "ok" or the reason, with the
    step time in ``t_event``; samples stop there.  ``t_eval=None`` returns every solver step.
    """
    p = _as_params(params)
    y0 = initial_state(p, reference)
    if abs(y0[16] - y0[10]) >= p.k_theta:
        raise ValueError(f"|e_theta(0)| = {abs(y0[16] - y0[10]):.4g} >= k_theta = {p.k_theta}")
    kw = dict(vectorized=True) if method in ("Radau", "BDF") else {}
    solver = METHODS[method](lambda t, y: closed_loop_rhs(t, y, p, reference), 0.0, y0,
                             float(horizon), rtol=rtol, atol=atol, **kw)
    t_eval = None if t_eval is None else np.asarray(t_eval, float)
    i = 0 if t_eval is None else int(np.searchsorted(t_eval, 0.0, side="right"))
    ts, ys = ([0.0], [y0]) if t_eval is None else (list(t_eval[:i]), [y0] * i)
    status, t_event = "ok", None
    while solver.status == "running":
        message = solver.step()
        if solver.status == "failed":
            escaped = np.max(np.abs(solver.y[6:9])) > ESCAPE_LIMIT / 2  # stalled at the blow-up
            status = "auxiliary filter escaped" if escaped else f"solver failed: {message}"
            t_event = float(solver.t)
            break
        if t_eval is None:
            ts.append(solver.t)
            ys.append(solver.y.copy())
        else:
            j = int(np.searchsorted(t_eval, solver.t, side="right"))
            if j > i:
                ts.extend(t_eval[i:j])
                ys.extend(solver.dense_output()(t_eval[i:j]).T)
                i = j
        y = solver.y
        if not np.all(np.isfinite(y)):
            status = "non-finite state"
        elif np.max(np.abs(y[6:9])) > ESCAPE_LIMIT:
            status = "auxiliary filter escaped"
        elif abs(y[16] - y[10]) >= p.k_theta:
            status = "barrier breached"
        if status != "ok":
            t_event = float(solver.t)
            break
    Y = np.array(ys).reshape(-1, 21)
    zeta, zeta_dot, e_f, eta, omega, eta_c, eta_c_dot = _split(Y)
    eta_dot = np.linalg.solve(J_matrix(eta), omega[..., None])[..., 0]
    return dict(t=np.array(ts), zeta=zeta, zeta_dot=zeta_dot, e_f=e_f, eta=eta, eta_dot=eta_dot,
                eta_c=eta_c, eta_c_dot=eta_c_dot, omega=omega, success=status == "ok",
                nfev=int(solver.nfev), njev=int(solver.njev), status=status, t_event=t_event)


def reference_observables(params, reference, t, states_dict):
    """Per sample: T_d (12), eta_d (14)-(15), e_theta (23) and ||chi|| / ||z_zeta|| (13)."""
    p = _as_params(params)
    s = states_dict
    pos = _position_loop(p, reference, np.asarray(t, float), s["zeta"], s["zeta_dot"], s["e_f"])
    nz = np.linalg.norm(pos["z_zeta"], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(nz < 1e-9, np.nan, np.linalg.norm(pos["chi"], axis=-1) / nz)
    return dict(T_d=pos["T_d"], eta_d=pos["eta_d"], e_theta=s["eta_c"][:, 1] - s["eta"][:, 1],
                chi_ratio=ratio)


def reference_metrics(params, reference, horizon, n_samples, **solver):
    """Sup/inf over ``np.linspace(0, horizon, n_samples)``: c (28), S_x, S_y (29)-(30) of |T_d|,
    L_z (31), delta_hat (Lemma ||chi|| <= delta ||z_zeta||), pitch/BLF figures and final zeta."""
    t = np.linspace(0.0, horizon, n_samples)
    roll = reference_rollout(params, reference, horizon, t_eval=t, **solver)
    obs = reference_observables(params, reference, roll["t"], roll)
    T_d = obs["T_d"]
    return dict(c=float(np.max(np.linalg.norm(T_d, axis=-1))), S_x=float(np.max(np.abs(T_d[:, 0]))),
                S_y=float(np.max(np.abs(T_d[:, 1]))), L_z=float(np.min(T_d[:, 2])),
                delta_hat=float(np.nanmax(obs["chi_ratio"])),
                max_abs_e_theta=float(np.max(np.abs(obs["e_theta"]))),
                max_abs_theta=float(np.max(np.abs(roll["eta"][:, 1]))),
                e_theta0=float(abs(obs["e_theta"][0])), final_zeta=roll["zeta"][-1].copy(),
                success=roll["success"], status=roll["status"], nfev=roll["nfev"])


def sample_grid(horizon, sample_dt):
    """The uniform grid t_k = k sample_dt, k = 0..n, with n sample_dt = horizon.

    ``horizon`` must be a whole multiple of ``sample_dt`` (to 1e-9 relative): otherwise "0, dt, 2 dt,
    ..., horizon" is not a uniform grid and the caller has to say which one is meant.  The last point
    is set to ``horizon`` exactly (k sample_dt may differ from it by an ulp).
    """
    horizon, sample_dt = float(horizon), float(sample_dt)
    if not (np.isfinite(horizon) and np.isfinite(sample_dt) and horizon > 0.0 and sample_dt > 0.0):
        raise ValueError(f"need finite horizon > 0 and sample_dt > 0, got {horizon}, {sample_dt}")
    n = int(round(horizon / sample_dt))
    if n < 1 or abs(n * sample_dt - horizon) > 1e-9 * horizon:
        raise ValueError(f"horizon {horizon} is not a whole multiple of sample_dt {sample_dt}")
    t = np.arange(n + 1) * sample_dt
    t[-1] = horizon
    return t


def reference_sampled_metrics(params, reference, horizon, sample_dt, **solver):
    """Per-run figures over the dense uniform grid ``sample_grid(horizon, sample_dt)``.

    One integration (``reference_rollout`` with that grid as ``t_eval``; ``solver`` goes to it);
    every sup/inf is over the samples up to the end of the run, i.e. up to the last grid point
    <= ``t_event`` when the run stopped early.  All controller signals use the nominal model.

    * c = max ||T_d|| (28), S_x = max |T_xd| (29), S_y = max |T_yd| (30), L_z = min T_zd (31), with
      T_d of (12);
    * max_abs_theta = max |theta| (pitch singularity at pi/2, det J = cos theta (2));
    * max_abs_e_theta = max |e_theta|, e_theta = theta_c - theta (23) (barrier (27): < k_theta);
    * filter_error = max ||eta_tilde||, eta_tilde = eta_d - eta_c (20);
    * eps_zdd = max |z_d''| of the reference itself (the epsilon of (16));
    * rms_position_error = sqrt(mean ||e_zeta||^2) over the samples with t >= 0.75 horizon, e_zeta =
      zeta_d - zeta (10) (NaN when the run ended before 0.75 horizon);
    * final_position_error = ||zeta_d(t_f) - zeta(t_f)|| at the last sample t_f (= horizon for a
      complete run), and the final state arrays final_zeta, final_zeta_dot, final_e_f, final_eta,
      final_eta_dot, final_omega, final_eta_c, final_eta_c_dot;
    * status and t_event as ``reference_rollout`` reports them, success, t_final, n_samples, nfev.
    """
    t = sample_grid(horizon, sample_dt)
    roll = reference_rollout(params, reference, horizon, t_eval=t, **solver)
    ts = roll["t"]
    k = len(ts)
    obs = reference_observables(params, reference, ts, roll)
    T_d = obs["T_d"]
    zd, _, zd_ddot, _ = reference_signals(reference, ts)
    e_zeta = zd - roll["zeta"]                                                   # (10)
    # Last quarter by grid index: t_j = j horizon / n >= 0.75 horizon <=> 4 j >= 3 n, exact in
    # integers, so a sample sitting on 0.75 horizon is never lost to rounding of j * sample_dt.
    n = len(t) - 1
    late = 4 * np.arange(k) >= 3 * n
    sq = np.sum(e_zeta[late] ** 2, axis=-1)
    out = dict(c=float(np.max(np.linalg.norm(T_d, axis=-1))),                    # (28)
               S_x=float(np.max(np.abs(T_d[:, 0]))),                             # (29)
               S_y=float(np.max(np.abs(T_d[:, 1]))),                             # (30)
               L_z=float(np.min(T_d[:, 2])),                                     # (31)
               max_abs_theta=float(np.max(np.abs(roll["eta"][:, 1]))),
               max_abs_e_theta=float(np.max(np.abs(obs["e_theta"]))),            # (23), (27)
               filter_error=float(np.max(np.linalg.norm(obs["eta_d"] - roll["eta_c"], axis=-1))),  # (20)
               eps_zdd=float(np.max(np.abs(zd_ddot[:, 2]))),                     # (16)
               rms_position_error=float(np.sqrt(np.mean(sq))) if sq.size else float("nan"),
               final_position_error=float(np.linalg.norm(e_zeta[-1])),
               t_final=float(ts[-1]), n_samples=k, status=roll["status"], t_event=roll["t_event"],
               success=roll["success"], nfev=roll["nfev"])
    for name in ("zeta", "zeta_dot", "e_f", "eta", "eta_dot", "omega", "eta_c", "eta_c_dot"):
        out["final_" + name] = roll[name][-1].copy()
    return out


# ----------------------------------------------------------------------- frontiers (MODEL.md)
def _bisect_boundary(holds, lo, hi, tol, scan=5):
    """First change of the boolean ``holds(x)`` on ``np.linspace(lo, hi, scan)``, then bisected.

    Scans ``scan`` >= 2 points (ends included), takes the first adjacent pair whose outcomes differ
    and halves it, keeping the outcomes of its ends, until hi - lo <= tol.  Returns dict(lo, hi,
    outcome_lo, outcome_hi, n_rollouts) (n_rollouts = calls of ``holds``); lo = hi = None when the
    outcome is the same at every scanned point (outcome_lo, outcome_hi are then those of the ends).
    """
    lo, hi, tol, scan = float(lo), float(hi), float(tol), int(scan)
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"need finite lo < hi, got [{lo}, {hi}]")
    if not (np.isfinite(tol) and tol > 0.0):
        raise ValueError(f"tol = {tol} must be finite and > 0")
    if scan < 2:
        raise ValueError(f"scan = {scan} must be >= 2")
    xs = np.linspace(lo, hi, scan)
    xs[0], xs[-1] = lo, hi
    outs = []
    for x in xs:
        outs.append(bool(holds(float(x))))
        if len(outs) > 1 and outs[-1] != outs[-2]:
            break
    n = len(outs)
    if len(set(outs)) == 1:  # no change anywhere on the scan (the loop ran to the end)
        return dict(lo=None, hi=None, outcome_lo=outs[0], outcome_hi=outs[-1], n_rollouts=n)
    a, b = float(xs[len(outs) - 2]), float(xs[len(outs) - 1])
    out_a, out_b = outs[-2], outs[-1]
    while b - a > tol:
        mid = 0.5 * (a + b)
        if not a < mid < b:  # tol below the float spacing at this point: cannot halve further
            break
        o = bool(holds(mid))
        n += 1
        if o == out_a:
            a = mid
        else:
            b = mid
    return dict(lo=a, hi=b, outcome_lo=out_a, outcome_hi=out_b, n_rollouts=n)


def reference_boundary(params, reference, horizon, name, lo, hi, tol, outcome="ok", scan=5,
                       **solver):
    """Frontier of the scalar parameter ``name`` in [lo, hi]: where the run's outcome changes.

    Each value x is one ``reference_rollout({**params, name: x}, reference, horizon, ...)`` (``solver``
    goes to it; it is sampled only at t = 0 and t = horizon).  ``outcome`` is a status string (the
    outcome holds when the run's status equals it; "ok" = the run completed with no event) or a
    callable taking the rollout dict and returning bool.  A configuration the reference refuses
    (ValueError, e.g. |e_theta(0)| >= k_theta or alpha_tau <= 0) propagates: it is not an outcome.
    The scan and the bisection are those of ``_bisect_boundary``: dict(lo, hi, outcome_lo,
    outcome_hi, n_rollouts), with lo = hi = None when no change shows on the scan.
    """
    if name not in PARAM_KEYS:
        raise ValueError(f"unknown parameter {name!r}")
    test = outcome if callable(outcome) else (lambda roll: roll["status"] == outcome)
    base = dict(params)
    t_eval = np.array([0.0, float(horizon)])

    def holds(x):
        return bool(test(reference_rollout({**base, name: x}, reference, horizon, t_eval=t_eval,
                                           **solver)))

    return _bisect_boundary(holds, lo, hi, tol, scan)
