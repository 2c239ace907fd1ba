"""The located constants of real runs against brute force and against the other scheme.

Independent of the location (sim/extrema.py): the brute-force reference samples the dense output
every 2 µs at rtol 1e-10 (the spike of α̂ on the paper case is 0.1 ms wide, so such samples alone
are within ~1e-4 of its top), and RK4 at 2.5e-5 s is another integrator with another interpolant.
"""

import numpy as np
import pytest

import blfdsc_jax as bj

CONSTANTS = ("c", "S_x", "S_y", "L_z", "max_abs_pitch", "max_abs_e_theta", "delta_hat", "alpha_hat", "eps1",
             "eps2", "filter_error", "eps_zdd")
TOL = {k: 1e-3 for k in CONSTANTS} | {"alpha_hat": 2e-3, "delta_hat": 2e-3, "k_req": 4e-3, "conditions_margin": 4e-3}
"""The targets: every constant within 1e-3 relative of its converged value, the ratios within 2e-3,
k_req and the margin (which go as α̂²) within 4e-3."""


def test_paper_case_alpha_hat_against_brute_force_sampling():
    """Over the first 1.2 s (Lemma 1's spike at t = 1.083 s): the stiff scheme at its defaults
    locates α̂ = 5.80 where its 1-ms samples alone see 2.9; brute force agrees to the targets."""
    run = bj.rollout(preset="paper", horizon=1.2, scheme="stiff")  # the defaults: rtol 1e-7, 1-ms samples
    brute = bj.rollout(preset="paper", horizon=1.2, scheme="stiff", rtol=1e-10, atol=1e-12, sample_dt=2e-6)
    assert bool(run["constants_converged"]) and bool(brute["constants_converged"])
    assert 5.79 < float(brute["alpha_hat"]) < 5.82  # the spike's top, not the 1-ms grid's 2.9
    assert float(run["refine_moved"]) > 0.4  # locating moved α̂ by half its value from the samples
    for k, tol in TOL.items():
        got, ref = float(run[k]), float(brute[k])
        assert abs(got - ref) <= tol * abs(ref), (k, got, ref)


@pytest.mark.slow  # 64 RK4 rollouts of 10 s at 2.5e-5 s: ~1 min on 2 cores
def test_both_schemes_agree_on_every_constant_of_the_default_study():
    """The default study (k_ζ × θ(0), 64 cells of 10 s): where both schemes resolve a cell and
    certify its constants, every constant agrees to the targets."""
    k = np.linspace(1.0, 15.0, 8)[:, None]  # studies/default.toml
    th = np.linspace(0.0, 1.4, 8)[None, :]
    p = {"k_zeta": k + 0 * th, "theta0": th + 0 * k}
    stiff = bj.rollout(p, preset="paper", horizon=10.0, scheme="stiff")
    rk4 = bj.rollout(p, preset="paper", horizon=10.0)
    both = (np.asarray(stiff["numerically_resolved"]) & np.asarray(rk4["numerically_resolved"])
            & np.asarray(stiff["constants_converged"]) & np.asarray(rk4["constants_converged"]))
    assert both.sum() >= 10
    for key, tol in TOL.items():
        a, b = np.asarray(stiff[key])[both], np.asarray(rk4[key])[both]
        np.testing.assert_allclose(a, b, rtol=2 * tol, err_msg=key)  # each within tol of the truth
