"""The vectorised rollout: batching, NaN isolation, the numerical certificate, event detection."""

import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax.sim.config import STATUS

SHORT = dict(horizon=0.05, dt=2.5e-5)  # one shared compiled config for the quick tests


def _same(a, b):
    """Equal up to round-off: 1e-12 of each quantity's scale (a state vector's largest component:
    e.g. the yaw rate is round-off itself, ~1e-8 of the pitch rate, so elementwise relative tests
    of it mean nothing; the located constants' error estimates are relative differences of two
    values that agree to ~1e-5, so their scale is 1, not themselves)."""
    from blfdsc_jax.model.closed_loop import STATE_NAMES

    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if x.dtype.kind not in "fc":
            np.testing.assert_array_equal(x, y, err_msg=k)
            continue
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=k)
        vector = k.startswith("final_") and k[6:] in STATE_NAMES
        scale = np.nanmax(np.abs(y), axis=-1, keepdims=True) if vector else np.abs(y)
        if k in ("refine_moved", "locate_gap", "ratio_int_error"):
            scale = np.ones_like(y)
        with np.errstate(invalid="ignore"):
            bad = np.abs(x - y) > 1e-12 * scale
        assert not np.any(bad & ~np.isnan(y)), (k, x, y)


def test_batched_equals_single_lane():
    """A lane's numbers do not depend on its batch beyond round-off (1, 3 and 16 lanes below, one
    device; 3 run as the 8-lane bucket): XLA vectorises a lane axis of 8 differently from one of 16
    (and a single lane not at all), which reorders no arithmetic but may contract a multiply-add
    differently (measured ~1e-15 of each quantity over these 2000 steps, also at 512 lanes; 1e-12
    leaves a margin for the stiff loop).  16 lanes on one device is test_devices.py's program."""
    kz = np.array([4.0, 7.0, 10.0])
    th = np.array([0.3, 1.2, -0.4])
    batch = bj.rollout({"k_zeta": kz, "theta0": th}, devices=1, **SHORT)
    big = bj.rollout({"k_zeta": np.resize(kz, 16), "theta0": np.resize(th, 16)}, devices=1, **SHORT)
    _same({k: v[:3] for k, v in big.items()}, batch)
    assert batch["final_position_error"].shape == (3,)
    assert batch["final_zeta"].shape == (3, 3)
    for i in range(3):
        one = bj.rollout({"k_zeta": kz[i], "theta0": th[i]}, devices=1, **SHORT)
        _same({k: v[i] for k, v in batch.items()}, one)


def test_grid_broadcasting_shapes():
    res = bj.rollout({"k_zeta": np.array([5.0, 8.0])[:, None], "theta0": np.array([0.0, 0.5, 1.0])[None, :],
                      "K_eta": bj.per_axis(15.0, 20.0, 25.0)}, **SHORT)
    assert res.batch_shape == (2, 3)
    assert res["max_abs_pitch"].shape == (2, 3)
    assert res["final_eta"].shape == (2, 3, 3)


def test_nan_in_one_lane_leaves_others_untouched():
    good = bj.rollout({"k_zeta": np.array([5.0, 9.0])}, **SHORT)
    mixed = bj.rollout({"k_zeta": np.array([5.0, np.nan, 9.0])}, **SHORT)
    assert not bool(mixed["finite"][1])
    assert STATUS[int(mixed["status"][1])] == "invalid_config"
    _same({k: v[[0, 2]] for k, v in mixed.items()}, good)


def test_paper_case_short_horizon_values():
    r = bj.rollout(**SHORT)
    # MODEL.md: |e_θ(0)| ≈ 0.58 (θ_d(0) ≈ 0.62) on the paper case
    assert abs(float(r["e_theta0"]) - 0.58) < 0.005
    assert bool(r["numerically_resolved"]) and bool(r["finite"]) and STATUS[int(r["status"])] == "ok"
    assert float(r["delta_hat"]) <= float(r["delta_bar"])


def test_delta_hat_never_exceeds_delta_bar(rng):
    n = 16
    vals = {"k_zeta": rng.uniform(1, 12, n), "alpha_zeta": rng.uniform(0.2, 3, n), "gamma_zeta": rng.uniform(0.2, 3, n),
            "theta0": rng.uniform(-1.2, 1.2, n), "x0": rng.normal(size=n), "y0": rng.normal(size=n)}
    r = bj.rollout(vals, preset="level", devices=1, **SHORT)  # test_batched_equals_single_lane's 16-lane program
    ok = np.isfinite(r["delta_hat"])
    assert ok.sum() >= n // 2
    # the analytic bound holds at every state, so the measured sup cannot exceed it (round-off 1e-12)
    assert np.all(r["delta_hat"][ok] <= r["delta_bar"][ok] * (1 + 1e-12))


def test_rk4_blowup_is_reported_as_numerical_not_controller_failure():
    """MODEL.md: RK4 at dt = 1e-4 diverges near t ≈ 4.9 s on the paper case; 2.5e-5 is stable."""
    bad = bj.rollout(horizon=6.0, dt=1e-4)
    assert not bool(bad["numerically_resolved"])
    assert STATUS[int(bad["status"])] == "numerically_unresolved"
    assert float(bad["rk4_stiffness_ratio"]) > 1.0


def test_filter_escape_detected_with_printed_reference():
    """The printed y_d (ẏ_d(0) = −5) makes the filter (11) escape at t ≈ 0.0228 s; the trajectory is
    kept up to the event and NaN after it.  (Recorded, and at the CLI test's horizon: the same
    compiled program as test_cli_simulate.py's ESCAPE run.)"""
    r = bj.rollout({"theta0": 0.0}, reference="involute_printed", horizon=0.05, record=True)
    assert bool(r["filter_escaped"])
    assert STATUS[int(r["status"])] == "filter_escaped"
    t_esc = float(r["t_filter_escaped"])
    assert 0.0 < t_esc < 0.05
    kept = np.isfinite(r.t)
    assert kept[0] and not kept[-1] and np.all(r.t[kept] <= t_esc)
    assert np.all(np.isfinite(r.trajectory.zeta[kept])) and np.all(np.isnan(r.trajectory.zeta[~kept]))


def test_invalid_lanes_are_masked_not_raised():
    r = bj.rollout({"tau1": np.array([1e-4, -1.0]), "k_theta": np.array([1.3, 0.1])}, **SHORT)
    assert [STATUS[int(s)] for s in r["status"]] == ["ok", "invalid_config"]
    r = bj.rollout({"k_theta": np.array([1.3, 0.3])}, **SHORT)  # |e_θ(0)| ≈ 0.58 ≥ 0.3
    assert [bool(v) for v in r["config_valid"]] == [True, False]
    assert list(r["invalid_reason"]) == ["", "k_theta must exceed |e_theta(0)| (barrier constraint |e_theta(0)| < k_theta)"]


def test_invalid_lanes_carry_no_numbers():
    """An invalid lane looks invalid everywhere: NaN floats, False flags, 0 counts, its reason."""
    r = bj.rollout({"k_zeta": np.array([-1.0, 5.0]), "y0": np.array([0.0, 0.0])}, **SHORT)
    assert list(r["invalid_reason"]) == ["k_zeta must be > 0", ""]
    assert np.isnan(r["final_position_error"][0]) and np.isfinite(r["final_position_error"][1])
    assert np.all(np.isnan(r["final_zeta"][0])) and np.all(np.isnan(r["c"][0:1]))
    for flag in ("numerically_resolved", "blf_held", "pitch_held", "finite", "conditions_hold", "config_valid"):
        assert not bool(r[flag][0]), flag
    assert r["n_steps"][0] == 0 and r["n_steps"][1] == 2000
    assert bool(r["blf_held"][1]) and bool(r["numerically_resolved"][1])
    r = bj.rollout({"x0": np.array([np.inf, 0.0])}, **SHORT)
    assert list(r["invalid_reason"]) == ["x0 must be a finite number", ""] and r["status"][0] == STATUS.index("invalid_config")


def test_float32_is_selectable_and_close():
    r64 = bj.rollout(**SHORT)
    r32 = bj.rollout(dtype="float32", **SHORT)
    assert r32["final_zeta"].dtype == np.float32
    # 2000 float32 steps: relative agreement ~1e-4 of the position scale (ulp 6e-8 × step count growth)
    np.testing.assert_allclose(r32["final_zeta"], r64["final_zeta"], atol=1e-4)


def test_recorded_trajectory_and_signals():
    from blfdsc_jax.sim.rollout import trajectory_signals

    r = bj.rollout(record=True, record_every=0.0025, **SHORT)
    assert r.t.shape == (21,) and r.trajectory.zeta.shape == (21, 3)
    np.testing.assert_allclose(r.t, np.arange(21) * 0.0025, atol=1e-12)
    np.testing.assert_allclose(r.trajectory.zeta[-1], r["final_zeta"])
    sig = trajectory_signals(r)
    np.testing.assert_allclose(sig["eta_d"][0], r.trajectory.eta_c[0])  # η_c(0) = η_d(0)
    # one compiled program for every sampling up to 1,024 samples (the buffer's length is static,
    # the count is not): the default 1,001 samples and these 21 are the same program
    every = bj.rollout(record=True, record_every=0.0025, horizon=0.05, dt=5e-5)  # 1,000 steps: a sample every 50
    assert every.t.shape == (21,)
    np.testing.assert_allclose(every.t, r.t, atol=1e-12)
    default = bj.rollout(record=True, **SHORT)
    assert default.t.shape == (1001,) and np.isfinite(default.t).all()
    np.testing.assert_allclose(default.trajectory.zeta[::50], r.trajectory.zeta, rtol=0, atol=1e-15)


def test_record_buffer_lengths():
    from blfdsc_jax.sim.config import make_config, record_buffer

    assert [record_buffer(n) for n in (0, 1, 21, 1001, 1024, 1025, 5001)] == [0, 1024, 1024, 1024, 1024, 2048, 8192]
    prog = lambda **kw: make_config(horizon=1.0, record=True, **kw).program  # noqa: E731
    assert prog() == prog(record_every=0.1) == prog(record_every=1e-3) != prog(record_every=1e-4)
    assert make_config(horizon=1.0).program.n_record == 0


@pytest.mark.parametrize("bad,match", [({"mass": -1.0}, "mass must be > 0"), ({"nope": 1.0}, "unknown parameter"),
                                       ({"k_zeta": "abc"}, "k_zeta must be a number")])
def test_make_params_errors(bad, match):
    with pytest.raises(bj.ParameterError, match=match):
        bj.make_params("paper", **bad)
