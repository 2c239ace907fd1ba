"""The catalogue of a sweep dataset's variables: long names, units, kinds, flag meanings.

Every data variable and coordinate of ``results.nc`` gets its attributes from here
(:func:`attributes`; the axes' from :data:`blfdsc_jax.model.params.INFO`); the heatmap checks (:mod:`.views`) read the kinds (a boolean, a number, a
flag, a text, a vector) to refuse requests that cannot be drawn.  Equation numbers are the paper's.
"""

from __future__ import annotations

from ..analysis.conditions import BINDING_CODES
from ..model import params as P
from ..sim.config import STATUS

NUMBERS = {
    "final_position_error": ("final |e_zeta(T)|", "m"),
    "rms_position_error": ("RMS |e_zeta| over the last quarter of the horizon", "m"),
    "max_abs_pitch": ("max |theta|", "rad"), "max_abs_e_theta": ("max |e_theta|", "rad"),
    "e_theta0": ("|e_theta(0)| = |theta_d(0) - theta(0)|", "rad"), "barrier_ratio": ("max |e_theta| / k_theta", "1"),
    "min_T_zd": ("inf T_zd (12)", "N"), "max_norm_T_d": ("sup |T_d| (12)", "N"),
    "t_nonfinite": ("time the state first turned non-finite (inf: never)", "s"),
    "t_filter_escaped": ("time the auxiliary filter (11) escaped (inf: never)", "s"),
    "t_barrier_breached": ("time |e_theta| reached k_theta (inf: never)", "s"),
    "c": ("c = sup |T_d| (28)", "N"), "S_x": ("S_x = sup |T_xd| (29)", "N"), "S_y": ("S_y = sup |T_yd| (30)", "N"),
    "L_z": ("L_z = inf T_zd (31)", "N"), "rho": ("rho (32)", "rad"),
    "k_theta_star": ("k_theta* = pi/2 - rho (34)", "rad"),
    "k_theta_margin": ("k_theta* - k_theta ((34) holds where >= 0)", "rad"),
    "eps_zdd": ("epsilon = sup |z_d''| (16)", "m/s^2"),
    "eq19_residual": ("tau2 - alpha_tau tau1 - 1 (19)", "s"),
    "delta_bar": ("analytic delta bound of Section 5", "kg/s"), "delta_hat": ("measured delta, sup |chi|/|z_zeta|", "kg/s"),
    "alpha_hat": ("measured alpha of Lemma 1", "1"), "beta": ("beta = alpha_hat c", "N"),
    "k_req": ("k_zeta required by (46)-(48) with delta_bar", "1/s"),
    "k_req_hat": ("k_zeta required by (46)-(48) with delta_hat", "1/s"),
    "conditions_margin": ("k_zeta / k_req", "1"), "conditions_margin_hat": ("k_zeta / k_req_hat", "1"),
    **{f"k_zeta{i}": (f"k_zeta{i} of the optimal split k_zeta = k_zeta1 + ... + k_zeta4 of (46)-(48)", "1/s")
       for i in range(1, 5)},
    "eps1": ("epsilon1 = sup |eta_d''| (53)", "rad/s^2"), "eps2": ("epsilon2 = sup |eta_d'| (53)", "rad/s"),
    "ub_tau1_term": ("(tau1 epsilon1)^2, first ultimate-bound term of (53)", "rad^2"),
    "ub_tau2_term": ("(tau2 epsilon2)^2, second ultimate-bound term of (53)", "rad^2"),
    "filter_error": ("sup |eta_tilde| (20)", "rad"),
    "rk4_excess": ("max RK4 over-amplification of a linearised mode (certificate)", "1"),
    "rk4_stiffness_ratio": ("max dt rho(df/dx) / 2.785", "1"),
    "n_steps": ("RK4 steps taken", "1"), "min_dt": ("smallest RK4 step taken", "s"),
    "t_end": ("time the run reached (the horizon)", "s"),
    "err_max": ("largest error norm of an accepted step of the stiff scheme (certified where <= 1; NaN: RK4)", "1"),
    "n_rejected": ("steps rejected by the stiff scheme's error control", "1"),
    "refine_moved": ("largest relative move of a located constant from its largest sample", "1"),
    "locate_gap": ("largest error estimate of a located constant (relative; located where <= 1e-4)", "1"),
    "ratio_int_error": ("(atol + rtol) / the denominator of alpha_hat, delta_hat at their located points "
                        "(stiff scheme; trusted where <= 1e-3)", "1"),
    "refine_evals": ("dense-output evaluations spent locating the constants (stiff scheme)", "1"),
}
"""Floating and integer metrics → (long_name, units)."""

BOOLEANS = {
    "finite": "the state stayed finite", "filter_escaped": "the auxiliary filter (11) escaped",
    "barrier_breached": "|e_theta| reached k_theta (27)", "k_theta_ok": "k_theta <= k_theta* (34)",
    "cond16": "(16) sup |z_d''| < g", "cond17": "(17) k_zeta < g - epsilon",
    "conditions_hold": "(46)-(48) hold with delta_bar: k_zeta > k_req",
    "conditions_hold_hat": "(46)-(48) hold with delta_hat: k_zeta > k_req_hat",
    "blf_held": "barrier held: |e_theta(0)| < k_theta and max |e_theta| < k_theta",
    "pitch_held": "pitch held: max |theta| < pi/2",
    "numerically_resolved": "the run is numerically resolved (certificate: docs/guide/schemes.md)",
    "constants_converged": "every sup/inf constant is located to tolerance (locate_gap, ratio_int_error)",
    "config_valid": "the configuration satisfies every parameter rule",
    "stalled": "dt auto needed a step below dt_max/1000 (numerically unresolved)",
}
"""Boolean metrics → long_name (what True means)."""

VECTORS = {
    "final_zeta": ("final position zeta(T)", "m"), "final_zeta_dot": ("final velocity zeta'(T)", "m/s"),
    "final_e_f": ("final auxiliary filter state e_f(T) (11)", "1"), "final_eta": ("final attitude eta(T)", "rad"),
    "final_eta_dot": ("final attitude rate eta'(T)", "rad/s"),
    "final_eta_c": ("final DSC filter output eta_c(T) (18)", "rad"),
    "final_eta_c_dot": ("final DSC filter rate eta_c'(T) (18)", "rad/s"),
}
"""Final-state 3-vectors → (long_name, units); their component dimension is ``xyz`` or ``angle``."""

COMPONENTS = {"xyz": ("inertial axis", ("x", "y", "z")), "angle": ("ZYX Euler angle", ("phi", "theta", "psi"))}
"""Component dimensions of vectors: long_name and labels."""

BINDING_MEANINGS = ("none_invalid_cell", "eq46_delta_coupling", "eq47_beta_position", "eq48_beta_attitude")
FLAGS = {
    "status": ("run status (docs/guide/dataset.md)", tuple(range(len(STATUS))), STATUS),
    "binding": ("which of (46), (47), (48) contributes most to k_req", (0,) + BINDING_CODES, BINDING_MEANINGS),
    "binding_hat": ("which of (46), (47), (48) contributes most to k_req_hat", (0,) + BINDING_CODES, BINDING_MEANINGS),
}
"""Coded variables → (long_name, flag_values, flag_meanings): CF flags."""

TEXTS = {"invalid_reason": "the rule an invalid configuration breaks (empty: valid)"}

STATUS_SEVERITY = ("pitch_exceeded", "barrier_breached", "filter_escaped", "numerically_unresolved", "ok",
                   "invalid_config")
"""Statuses worst first: what a status map reduced over an axis shows (the worst over the reduced
cells).  A controller failure anywhere outranks not knowing (numerically unresolved), which
outranks ok; invalid cells are no runs at all and show only where every cell is invalid.  Among
the failures, the pitch reaching the Euler singularity is worst, a broken barrier (the theory's
guarantee lost) next, then the filter (11) escaping."""


def derivative_parts(name: str) -> tuple[str, str] | None:
    """(metric, parameter) of a sensitivity variable ``d_<metric>_d_<parameter>`` (a metric of
    :data:`blfdsc_jax.sim.sensitivity.SMOOTH`, a canonical parameter), else None."""
    from ..sim.sensitivity import SMOOTH  # the metrics that have derivatives

    if not name.startswith("d_"):
        return None
    for metric in SMOOTH:
        head = f"d_{metric}_d_"
        if name.startswith(head) and name[len(head):] in P.CANONICAL_NAMES:
            return metric, name[len(head):]
    return None


def vector_dim(name: str) -> str:
    """The component dimension of a vector variable (or of its derivative)."""
    parts = derivative_parts(name)
    name = parts[0] if parts else name
    return "angle" if name[len("final_"):] in ("eta", "eta_dot", "eta_c", "eta_c_dot") else "xyz"


def derivative_attributes(metric: str, param: str) -> tuple[str, str]:
    """(long_name, units) of d(metric)/d(param): the metric's over the parameter's."""
    long_name, units = (NUMBERS | VECTORS)[metric]
    symbol, _, p_units = P.INFO[param]
    p_units = p_units or "1"
    if units == p_units:
        du = "1"
    elif p_units == "1":
        du = units
    else:
        du = f"{units} / ({p_units})" if " " in p_units or "/" in p_units else f"{units}/{p_units}"
    return f"d({long_name}) / d({symbol}), steps held (forward-mode sensitivity)", du


def kind(name: str) -> str | None:
    """'number', 'bool', 'flag', 'text', 'vector', or None for a name the catalogue does not know."""
    parts = derivative_parts(name)
    if parts:
        return "vector" if parts[0] in VECTORS else "number"
    for k, table in (("number", NUMBERS), ("bool", BOOLEANS), ("flag", FLAGS), ("text", TEXTS), ("vector", VECTORS)):
        if name in table:
            return k
    return None


def attributes(name: str) -> dict:
    """The netCDF attributes of variable (or coordinate) ``name``; {} if it is not catalogued."""
    import numpy as np

    if name in P.INFO:  # a grid axis
        symbol, meaning, units = P.INFO[name]
        return {"long_name": f"{symbol}, {meaning}", "units": units}
    if name in NUMBERS or name in VECTORS:
        return dict(zip(("long_name", "units"), (NUMBERS | VECTORS)[name]))
    if parts := derivative_parts(name):
        return dict(zip(("long_name", "units"), derivative_attributes(*parts)))
    if name in BOOLEANS:
        return {"long_name": BOOLEANS[name]}
    if name in FLAGS:
        long_name, values, meanings = FLAGS[name]
        return {"long_name": long_name, "flag_values": np.asarray(values, np.int32), "flag_meanings": " ".join(meanings)}
    if name in TEXTS:
        return {"long_name": TEXTS[name]}
    if name in COMPONENTS:
        return {"long_name": COMPONENTS[name][0]}
    return {}


METRIC_INFO = {**NUMBERS, **VECTORS, **{k: (v, "") for k, v in BOOLEANS.items()},
               **{k: (v[0], "") for k, v in FLAGS.items()}, **{k: (v, "") for k, v in TEXTS.items()}}
"""Every variable of a sweep dataset → (long_name, units; "" where the variable is not a number)."""
