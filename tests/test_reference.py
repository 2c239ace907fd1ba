"""The JAX rollout against the independent NumPy/SciPy reference (tests/reference_impl.py).

The reference integrates Newton-Euler body rates with hand-written reference derivatives and an
explicit torque, by scipy's LSODA at rtol = atol = 1e-10 (measured against Radau at 1e-12: final
position within 2e-8 on the paper case).  RK4 at dt = 2.5e-5 is stable there and its global error
is ~1e-9, so 1e-6 in position leaves a margin of ~50 over both errors together while still failing
for any modelling difference (a wrong sign or term moves the 10 s position by centimetres to metres).
"""

import functools

import numpy as np
import pytest

import blfdsc_jax as bj
import reference_impl as ref

CASES = {
    "paper": (dict(ref.PAPER), "involute", 10.0),
    "diagonal_gains": (dict(ref.PAPER, theta0=0.0, K_eta=[15.0, 20.0, 25.0], A_eta=[40.0, 50.0, 60.0]), "involute", 3.0),
    "helix_yaw": (dict(ref.PAPER, theta0=0.3, gamma_zeta=20.0), "helix", 3.0),
    # the plant is not the controller's model (MODEL.md, "Beyond the paper"): 20 % heavier, other
    # inertias, a lateral force and a roll torque
    "mismatch_disturbed": (dict(ref.PAPER, theta0=0.6, plant_mass=0.5616, plant_Ixx=5.5e-3, plant_Iyy=4.2e-3,
                                plant_Izz=9.5e-3, force_y=0.8, force_z=-0.3, torque_x=2e-3, torque_z=-1e-3),
                           "involute", 3.0),
}


def _api(params):
    """The same run for bj.rollout: the reference takes a list of three for K_eta/A_eta as the three
    Euler axes, the API reads a plain list as lanes and wants bj.per_axis for that."""
    return {k: bj.per_axis(*v) if isinstance(v, list) else v for k, v in params.items()}


@functools.lru_cache(maxsize=None)
def _reference_final(case):
    params, reference, horizon = CASES[case]
    return ref.reference_rollout(params, reference, horizon, t_eval=np.array([0.0, horizon]), method="LSODA",
                                 rtol=1e-10, atol=1e-10)


SCHEMES = {"rk4": dict(dt=2.5e-5), "rk4_auto": dict(dt="auto"), "stiff": dict(scheme="stiff")}


SLOW_CASES = ("helix_yaw",)  # another reference: new compiles for every scheme (~65 s in all); -m slow


@pytest.mark.parametrize("case,scheme", [pytest.param(c, s, marks=[pytest.mark.slow] if c in SLOW_CASES else [],
                                                      id=f"{c}-{s}") for c in CASES for s in SCHEMES])
def test_final_state_matches_independent_reference(case, scheme):
    """RK4 at a fixed step, dt = "auto" (steps up to 2.5e-4 s; its RK4 error on the paper case is
    ~1e-10 m against the fixed step's, measured) and the stiff scheme at its default tolerances
    (~3e-8 m on the paper case, measured) are held to the same 1e-6."""
    params, reference, horizon = CASES[case]
    r = _reference_final(case)
    assert r["success"] and r["status"] == "ok"
    j = bj.rollout(_api(params), preset="paper", reference=reference, horizon=horizon, **SCHEMES[scheme])
    assert bool(j["numerically_resolved"])
    np.testing.assert_allclose(j["final_zeta"], r["zeta"][-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(j["final_zeta_dot"], r["zeta_dot"][-1], rtol=0, atol=1e-5)
    np.testing.assert_allclose(j["final_eta"], r["eta"][-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(j["final_eta_c"], r["eta_c"][-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(j["final_e_f"], r["e_f"][-1], rtol=0, atol=1e-6)


def test_measured_bounds_match_reference():
    """c, S_x, S_y, L_z, δ̂ along the trajectory against the reference's dense samples.

    The reference samples every 1e-4 s, the rollout at every RK4 step (2.5e-5 s): a sup over a
    finer grid can only be larger, and on these smooth signals by less than 1e-3 relative.
    """
    params, reference, horizon = CASES["diagonal_gains"]
    m = ref.reference_metrics(params, reference, horizon, n_samples=30001, method="LSODA", rtol=1e-10, atol=1e-10)
    j = bj.rollout(_api(params), preset="paper", reference=reference, horizon=horizon, dt=2.5e-5)
    for key in ("c", "S_x", "S_y", "delta_hat"):
        ours, theirs = float(j[key]), float(m[key])
        assert theirs <= ours * (1 + 1e-7) + 1e-9, key
        assert ours <= theirs * (1 + 1e-3), key
    assert float(j["L_z"]) <= float(m["L_z"]) * (1 + 1e-7)
    assert float(j["L_z"]) >= float(m["L_z"]) * (1 - 1e-3)
    assert abs(float(j["e_theta0"]) - float(m["e_theta0"])) < 1e-12
    assert abs(float(j["max_abs_theta"] if "max_abs_theta" in j else j["max_abs_pitch"]) - float(m["max_abs_theta"])) < 1e-3


def test_filter_escape_time_matches_reference(escape_reference):
    """k_zeta = 1 on the involute: (11) escapes at t ~ 1.739 s (the independent reference)."""
    from conftest import ESCAPE_CASE

    j = bj.rollout(ESCAPE_CASE, preset="paper", reference="involute", horizon=2.0, dt=2.5e-5)
    assert bool(j["filter_escaped"]) and bj.STATUS[int(j["status"])] == "filter_escaped"
    # detected at the first step point past the blow-up: within two steps of the reference's time
    assert abs(float(j["t_filter_escaped"]) - escape_reference) <= 2 * 2.5e-5


def test_initial_velocities_and_rates_match_reference():
    """Initial velocities and Euler rates (xdot0 ... psidot0) against the reference, which integrates
    body rates and starts from omega(0) = J(eta(0)) eta_dot(0): another formulation of the same
    initial state.  The stiff scheme at its defaults over 2 s (the paper case's 1-lane program);
    the same 1e-6 as the cases above, while the rates move the final position by 5 cm (measured)."""
    params = dict(ref.PAPER, theta0=0.3, xdot0=0.5, ydot0=-0.4, zdot0=0.2, phidot0=0.3, thetadot0=-0.5,
                  psidot0=0.2)
    r = ref.reference_rollout(params, "involute", 2.0, t_eval=np.array([0.0, 2.0]), method="LSODA", rtol=1e-10,
                              atol=1e-10)
    assert r["success"] and r["status"] == "ok"
    j = bj.rollout(params, preset="paper", horizon=2.0, scheme="stiff")
    at_rest = bj.rollout(dict(params, **{n: 0.0 for n in ("xdot0", "ydot0", "zdot0", "phidot0", "thetadot0",
                                                          "psidot0")}), preset="paper", horizon=2.0, scheme="stiff")
    assert np.abs(at_rest["final_zeta"] - j["final_zeta"]).max() > 1e-2  # the rates are not ignored
    assert bool(j["numerically_resolved"])
    np.testing.assert_allclose(j["final_zeta"], r["zeta"][-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(j["final_zeta_dot"], r["zeta_dot"][-1], rtol=0, atol=1e-5)
    np.testing.assert_allclose(j["final_eta"], r["eta"][-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(j["final_eta_dot"], r["eta_dot"][-1], rtol=0, atol=1e-5)
    # the barrier's initial constraint reads the angles only: |e_theta(0)| is the same at rest
    assert float(j["e_theta0"]) == float(at_rest["e_theta0"])
