"""The stiff scheme (sim/stiff.py): the reduced elimination, the certificate, events, agreement
with RK4 at dt = 2.5e-5 s, per-lane independence.  The independent-reference test of its final
state is in test_reference.py.

Most rollouts here share one compiled program (involute, 8-lane bucket, float64) to keep the
suite short; horizons are traced, so they vary freely.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax.model import closed_loop as CL
from blfdsc_jax.model.references import get_reference
from blfdsc_jax.sim import extrema, linsolve as LS, stiff
from blfdsc_jax.sim.config import STATUS

KZ = np.linspace(4.0, 12.0, 8)  # the 8-lane program


def test_jacobian_pattern_is_the_numerical_one():
    """The structural sparsity read from the jaxpr contains every nonzero of J at random states and
    parameters (an entry missed would make the reduced elimination wrong), and on the helix it is
    exactly the numerical pattern (not needlessly conservative; on the involute ψ_d = 0 makes six
    entries vanish at every state, e.g. ∂θ_d/∂y = T_y sin ψ_d ..., which no structure can know)."""
    rng = np.random.default_rng(1)
    for name in ("involute", "helix"):
        ref = get_reference(name)
        p = bj.make_params("paper")
        x0 = CL.as_vec3(CL.initial_state(p, ref))
        pattern = np.array(LS.jacobian_pattern(lambda t, x: CL.vector_field(t, x, p, ref), jnp.asarray(0.3), x0))
        seen = np.zeros_like(pattern)
        for _ in range(4):
            p = bj.make_params("paper", theta0=rng.uniform(-1, 1), phi0=rng.uniform(-0.5, 0.5),
                               K_eta=float(rng.uniform(5, 30)), A_eta=float(rng.uniform(10, 60)), k_theta=1.55)
            x = CL.as_vec3(CL.State(*(jnp.asarray(rng.normal(size=3) * 0.3) for _ in range(7))))
            _, J, _ = stiff.derivatives(p, ref, jnp.asarray(rng.uniform(0, 5)), x)
            seen |= np.asarray(J) != 0
        assert not np.any(seen & ~pattern), np.argwhere(seen & ~pattern)
        assert pattern.sum() == 116  # of 441: e.g. (11) is componentwise and psi_d depends on t only
        if name == "helix":
            np.testing.assert_array_equal(pattern, seen)


def test_reduced_elimination_matches_a_pivoted_dense_solve():
    """W x = r by the scalar-form reduced elimination (both the sparse plan and the dense one)
    against LAPACK's pivoted LU of the full 21 x 21 W, at states of real trajectories (pitch up
    to 1.45 rad, a filter close to escaping) and steps from 1e-5 to 0.05 s.  Tolerance: 1e-12
    relative to the solution; measured ≤ 7e-14 (W's condition number reaches ~1e3 here)."""
    ref = get_reference("involute")
    rng = np.random.default_rng(0)
    sparse = stiff.elimination_plan(ref, "float64")
    lanes = {"theta0": np.array([0.0, 1.2, 1.45, 0.6] * 2), "k_zeta": np.array([10.0, 10.0, 10.0, 1.0] * 2),
             "k_theta": 1.5}
    solves = {pl: jax.jit(lambda J, sigma, rhs, pl=pl: jnp.stack(LS.solve(LS.factor(J, sigma, pl), list(rhs))))
              for pl in (sparse, LS.DENSE_PLAN)}
    worst = 0.0
    for horizon in (0.01, 0.3, 1.55):  # the final states of runs of several lengths (one compiled program)
        r = bj.rollout(lanes, horizon=horizon, scheme="stiff")
        for lane in range(4):
            p = bj.make_params("paper", theta0=lanes["theta0"][lane], k_zeta=lanes["k_zeta"][lane], k_theta=1.5)
            x = CL.as_vec3(CL.State(*(jnp.asarray(r[f"final_{n}"][lane]) for n in CL.STATE_NAMES)))
            _, J, _ = stiff.derivatives(p, ref, jnp.asarray(r["t_end"][lane]), x)
            for h in (1e-5, 1e-3, 0.05):
                sigma = 1.0 / (h * 0.21)
                rhs = jnp.asarray(rng.normal(size=21))
                want = jnp.linalg.solve(sigma * jnp.eye(21) - J, rhs)
                for solve in solves.values():
                    got = solve(J, sigma, rhs)
                    worst = max(worst, float(jnp.max(jnp.abs(got - want)) / jnp.max(jnp.abs(want))))
    assert worst < 1e-12, worst


@pytest.fixture(scope="module")
def paper_pair():
    """The paper gains over 2 s for 8 values of k_zeta: the stiff scheme and RK4 at 2.5e-5 s."""
    kw = dict(preset="paper", horizon=2.0)
    return bj.rollout({"k_zeta": KZ}, scheme="stiff", **kw), bj.rollout({"k_zeta": KZ}, **kw)


def test_stiff_agrees_with_rk4_state_status_and_metrics(paper_pair):
    s, r = paper_pair
    assert (s["status"] == 0).all() and (r["status"] == 0).all() and s["numerically_resolved"].all()
    # RK4 is accurate to ~1e-11 m here, the stiff scheme at its default tolerances (rtol 1e-5,
    # atol 1e-7) to ~3e-8 m (measured against LSODA at 1e-12, test_reference.py): 1e-7 apart at most
    np.testing.assert_allclose(s["final_zeta"], r["final_zeta"], atol=1e-7)
    np.testing.assert_allclose(s["final_eta"], r["final_eta"], atol=1e-7)
    assert (s["n_steps"] < 600).all() and (r["n_steps"] == 80_000).all()
    # sups sampled every 1e-3 s (stiff) vs every 2.5e-5 s (RK4): a sup of a smooth signal differs by
    # <= |s''| (dt/2)^2 / 2, measured on this case below 2e-6 relative for these metrics
    for k in ("c", "S_x", "S_y", "L_z", "max_abs_pitch", "max_abs_e_theta", "eps1", "eps2", "delta_hat"):
        np.testing.assert_allclose(s[k], r[k], rtol=2e-5, err_msg=k)
    # the DSC filter error peaks in its 100 rad/s oscillation right after t = 0: (0.1)^2/8 ~ 1e-3
    np.testing.assert_allclose(s["filter_error"], r["filter_error"], rtol=3e-3)
    # the RMS error is a trapezoid time average either way: O(dt^2) apart
    np.testing.assert_allclose(s["rms_position_error"], r["rms_position_error"], rtol=1e-6)


def test_denser_samples_converge_to_rk4(paper_pair):
    """Sampling the dense output every 1e-4 s instead of 1e-3 s brings the filter-error sup 100x
    closer to RK4's every-step value (the sampling error is O(dt_sample^2)), same steps taken."""
    s, r = paper_pair
    fine = bj.rollout({"k_zeta": KZ}, preset="paper", horizon=2.0, scheme="stiff", sample_dt=1e-4)
    np.testing.assert_array_equal(fine["n_steps"], s["n_steps"])  # the steps do not depend on the samples
    coarse_gap = np.abs(s["filter_error"] - r["filter_error"]) / r["filter_error"]
    fine_gap = np.abs(fine["filter_error"] - r["filter_error"]) / r["filter_error"]
    # (lanes whose sup fell on a sample point are already close; the rest is the integrators' own
    # difference, ~1e-6 relative here)
    assert fine_gap.max() < coarse_gap.max() / 20 and fine_gap.max() < 1e-5


def test_lane_is_independent_of_its_batch_and_nan_lanes(paper_pair):
    """Per-lane steps: a lane alone gives the numbers it gives in a batch (round-off), and a NaN
    lane changes nothing for the others."""
    s, _ = paper_pair
    kz = KZ.copy()
    kz[3] = np.nan
    mixed = bj.rollout({"k_zeta": kz}, preset="paper", horizon=2.0, scheme="stiff")
    assert mixed["status"][3] == STATUS.index("invalid_config")
    keep = [i for i in range(8) if i != 3]
    for k in ("final_zeta", "n_steps", "max_abs_e_theta", "c", "rms_position_error", "err_max"):
        np.testing.assert_allclose(mixed[k][keep], s[k][keep], rtol=1e-12, atol=1e-15, err_msg=k)
    alone = bj.rollout({"k_zeta": KZ[5]}, preset="paper", horizon=2.0, scheme="stiff")
    assert int(alone["n_steps"]) == int(s["n_steps"][5])
    np.testing.assert_allclose(alone["final_zeta"], s["final_zeta"][5], rtol=0, atol=1e-12)


def test_filter_escape_is_found_by_the_stiff_scheme(escape_reference):
    """k_zeta = 1 on the involute: (11) escapes at t ~ 1.739 s (the independent reference).  The
    adaptive steps follow the blow-up until they fall below the floor with |e_f| >= 4: that is the
    escape, at the step's time (not the sample grid's); measured 2.5e-6 s after the reference's
    |e_f| > 10 (the blow-up is finite-time: 4 to 10 takes far less than the tolerance)."""
    from conftest import ESCAPE_CASE

    r = bj.rollout({k: np.full(8, v) for k, v in ESCAPE_CASE.items()}, horizon=2.0, scheme="stiff")
    assert STATUS[int(r["status"][0])] == "filter_escaped" and bool(r["numerically_resolved"][0])
    assert abs(float(r["t_filter_escaped"][0]) - escape_reference) < 5e-5
    assert not bool(r["stalled"][0]) and float(r["t_end"][0]) <= float(r["t_filter_escaped"][0])


def test_fixed_step_certificate():
    """A fixed stiff step is certified only where its error estimate is within rtol/atol: 2 ms
    cannot resolve the attitude transient at t = 0 (pitch rate 0 -> -27 rad/s in 2 ms)."""
    coarse = bj.rollout({"k_zeta": KZ}, horizon=0.5, scheme="stiff", dt=2e-3)
    assert (coarse["err_max"] > 1).all() and not coarse["numerically_resolved"].any()
    assert (coarse["status"] == STATUS.index("numerically_unresolved")).all()
    # 20 us steps through the same transient at t = 0, over its first 50 ms: 2,500 steps (25,000
    # over 0.5 s cost the suite ~18 s and certified nothing more: the rest of the run is calm)
    loose = bj.rollout({"k_zeta": KZ}, horizon=0.05, scheme="stiff", dt=2e-5, rtol=1e-3, atol=1e-3)
    assert (loose["err_max"] <= 1).all() and loose["numerically_resolved"].all()
    assert (loose["n_steps"] == 2_500).all() and (loose["n_rejected"] == 0).all()


def test_stiff_scheme_resolves_what_rk4_auto_cannot():
    """theta(0) = 1.56: K_eta/(I cos^2) ~ 5e7 1/s.  RK4's dt auto stalls (test_auto_dt.py); the
    L-stable scheme has no stability bound and resolves it in ~130 steps."""
    r = bj.rollout({"theta0": np.full(8, 1.56), "k_theta": 1.565}, horizon=0.3, scheme="stiff")
    assert r["numerically_resolved"].all() and (r["status"] == 0).all()
    assert (r["n_steps"] < 400).all()


def test_stiff_config_is_checked():
    with pytest.raises(bj.ParameterError, match="rtol must be > 0"):
        bj.rollout({}, horizon=0.1, scheme="stiff", rtol=0.0)
    with pytest.raises(bj.ParameterError, match="sample_dt must be <= horizon"):
        bj.rollout({}, horizon=0.1, scheme="stiff", sample_dt=1.0)
    with pytest.raises(bj.ParameterError, match="scheme must be one of"):
        bj.rollout({}, horizon=0.1, scheme="euler")


def _one_lane_each(kz, **kw):
    """``bj.rollout`` of every k_ζ of ``kz`` as its own one-lane run, stacked: the recording stiff
    program of one lane is the one `blfdsc simulate --plot` compiles (the README's first command),
    so the record tests share it instead of compiling an 8-lane one of their own (~35 s)."""
    runs = [bj.rollout({"k_zeta": np.array([k])}, **kw) for k in kz]
    out = {key: np.concatenate([np.asarray(r[key]) for r in runs]) for key in runs[0].keys()}
    out["t"] = np.concatenate([np.asarray(r.t) for r in runs])
    out["eta"] = np.concatenate([np.asarray(r.trajectory.eta) for r in runs])
    out["zeta"] = np.concatenate([np.asarray(r.trajectory.zeta) for r in runs])
    return out


def test_stiff_records_its_dense_output():
    r = _one_lane_each(KZ[::3], horizon=0.1, scheme="stiff", record=True, record_every=0.01)
    for t in r["t"]:
        np.testing.assert_allclose(t, np.arange(11) * 0.01, atol=1e-12)  # exact grid times (dense output)
    np.testing.assert_allclose(r["zeta"][:, -1], r["final_zeta"], atol=0)
    assert np.isfinite(r["eta"]).all()


def test_steps_covering_many_samples_fold_them_all():
    """Loose tolerances make the steps long (1 s in < 100 steps: many cover more grid points than
    the SAMPLE_SLOTS of one sampling pass).  Sampling every 1 ms or every 50 ms changes nothing of
    the steps (the same final state, bit for bit), the trajectory recorded at t = 0.1 k is the same
    dense output either way (round-off of the grid times only), and the sups located from the
    1-ms samples agree with those from the 50-ms ones (refined on the same dense output), and are
    never below the 50-ms ones' samples: no pass skips or repeats a grid point."""
    kw = dict(horizon=1.0, scheme="stiff", rtol=1e-2, atol=1e-2, record=True, record_every=0.1)  # the program above
    fine = _one_lane_each(KZ, sample_dt=1e-3, **kw)
    coarse = _one_lane_each(KZ, sample_dt=0.05, **kw)
    assert (fine["n_steps"] < 1.0 / (2 * stiff.SAMPLE_SLOTS * 1e-3)).all()  # steps average > 2 passes
    np.testing.assert_array_equal(fine["n_steps"], coarse["n_steps"])
    np.testing.assert_array_equal(fine["final_zeta"], coarse["final_zeta"])
    np.testing.assert_allclose(fine["t"], coarse["t"], atol=1e-15)
    np.testing.assert_allclose(fine["eta"], coarse["eta"], rtol=0, atol=1e-12)
    assert (fine["locate_gap"] <= extrema.LOCATE_TOL).all()  # 1-ms samples: every constant located
    # 50-ms samples: where a constant could not be located the run says so (gap > tol, the cells are
    # not converged); where it could, it agrees with the 1-ms one to twice the tolerance
    ok = coarse["locate_gap"] <= extrema.LOCATE_TOL
    assert ok.any() and not coarse["constants_converged"][~ok].any()
    for k in ("c", "max_abs_pitch", "max_abs_e_theta", "filter_error", "eps1", "L_z"):
        np.testing.assert_allclose(fine[k][ok], coarse[k][ok], rtol=2 * extrema.LOCATE_TOL, err_msg=k)


@pytest.mark.slow  # a float32 program of its own (~20 s of compile)
def test_float32_stiff_runs_and_stays_close(paper_pair):
    """float32 through the stiff scheme: its own compiled program, same statuses, final position
    within 1e-3 m of float64 over 2 s.  The error norm cannot go below float32's round-off
    (~1e-7 relative), so rtol 1e-4 / atol 1e-5 (above that floor) rather than the float64
    defaults; the difference then is the two tolerances' errors (~1e-4 m)."""
    s, _ = paper_pair
    r = bj.rollout({"k_zeta": KZ}, preset="paper", horizon=2.0, scheme="stiff", dtype="float32", rtol=1e-4, atol=1e-5)
    assert r["final_zeta"].dtype == np.float32
    np.testing.assert_array_equal(r["status"], s["status"])
    assert r["numerically_resolved"].all()
    np.testing.assert_allclose(r["final_zeta"], s["final_zeta"], rtol=0, atol=1e-3)
