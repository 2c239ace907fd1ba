"""dt = "auto": the stiffness-controlled RK4 step (blfdsc_jax.sim.auto) and its sweeps."""

import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax import ParameterError
from blfdsc_jax.sim import config as runner, devices as D

# The shared step changes a lane's round-off with its batch-mates only through the batch size
# (1e-15 relative, amplified to ~1e-13 over 1 s of the stiff loop): 1e-10 is far above that and
# far below any integrator error (~1e-8 at dt_max).
RTOL, ATOL = 1e-10, 1e-12


def test_auto_matches_the_fixed_step_and_takes_fewer_steps():
    kz = np.array([6.0, 10.0])
    fixed = bj.rollout({"k_zeta": kz}, preset="paper", horizon=1.0)
    auto = bj.rollout({"k_zeta": kz}, preset="paper", horizon=1.0, dt="auto")
    assert auto["numerically_resolved"].all() and (auto["status"] == 0).all()
    assert (auto["n_steps"] < fixed["n_steps"] / 5).all()  # 2.6k instead of 40k steps
    assert np.all(auto["min_dt"] > runner.DEFAULT_DT) and np.all(auto["t_end"] == 1.0)
    # RK4 global errors at both steps are < 1e-8 m here (test_reference); sups are sampled at step points
    np.testing.assert_allclose(auto["final_zeta"], fixed["final_zeta"], atol=1e-8)
    np.testing.assert_allclose(auto["final_eta"], fixed["final_eta"], atol=1e-8)
    for k in ("c", "L_z", "delta_hat", "max_abs_e_theta"):
        np.testing.assert_allclose(auto[k], fixed[k], rtol=1e-5, err_msg=k)


def test_stalled_and_dead_lanes_neither_set_the_step_nor_change_the_others():
    # lane 1 starts at theta0 = 1.56 (K_eta/(I cos^2) ~ 5e7 /s: needs a step < dt_max/1000): it stalls;
    # lane 2 has a NaN gain (dead from t = 0)
    vals = {"theta0": np.array([0.2, 1.56, 0.2]), "k_theta": 1.55, "k_zeta": np.array([8.0, 8.0, np.nan])}
    mixed = bj.rollout(vals, preset="paper", horizon=0.3, dt="auto")
    alone = bj.rollout({"theta0": np.array([0.2, 0.2]), "k_theta": 1.55, "k_zeta": 8.0}, preset="paper",
                       horizon=0.3, dt="auto")
    assert bool(mixed["stalled"][1]) and not bool(mixed["numerically_resolved"][1])
    assert mixed["status"][1] == runner.STATUS.index("numerically_unresolved")
    assert mixed["status"][2] == runner.STATUS.index("invalid_config")
    assert mixed["n_steps"][0] == alone["n_steps"][0]
    for k in ("final_zeta", "final_eta", "rms_position_error", "max_abs_e_theta", "rk4_excess", "min_dt"):
        np.testing.assert_allclose(mixed[k][0], alone[k][0], rtol=RTOL, atol=ATOL, err_msg=k)


def test_auto_config_is_checked():
    with pytest.raises(ParameterError, match="dt_max must be > 0"):
        bj.rollout({}, horizon=1.0, dt="auto", dt_max=-1.0)
    with pytest.raises(ParameterError, match="dt must be a number or 'auto'"):
        bj.rollout({}, horizon=1.0, dt="fast")


def test_auto_sweep_groups_cells_and_returns_them_in_grid_order(tmp_path):
    from blfdsc_jax.study import spec as S

    st = S.Study(name="auto")
    # the stable step at t = 0 shrinks with |theta0| (stiffness ~ K_eta/(I cos^2 theta)): packing order
    # theta0 = 0, -0.3, 0.6, 1.2 differs from the (sorted) grid order -0.3, 0, 0.6, 1.2
    st.axes = [S.parse_axis("theta0", "1.2,0,0.6,-0.3"), S.parse_axis("k_zeta", "6,10")]
    st.horizon, st.dt, st.chunk = 0.2, "auto", 2  # a chunk shares one time grid
    ds = bj.run_study(st, str(tmp_path / "out"), progress=False, heatmaps=False)
    order = np.load(tmp_path / "out" / "order.npy")
    assert sorted(order.tolist()) == list(range(8))
    # the theta0 = 0 cells are packed first, the theta0 = 1.2 cells (stiffest at t = 0) last, together
    assert set(order[:2].tolist()) == {2, 3} and set(order[6:].tolist()) == {6, 7}
    assert ds.attrs["dt"] == "auto"
    direct = bj.rollout({"theta0": np.array([-0.3, 0.0, 0.6, 1.2])[:, None], "k_zeta": np.array([6.0, 10.0])},
                        preset="paper", horizon=0.2, dt="auto")
    # same cells, but grouped differently (shared step): agreement at the integrator-error level
    np.testing.assert_allclose(ds["final_zeta"].values, direct["final_zeta"], atol=1e-8)
    steps = ds["n_steps"].values
    assert steps[:-1].max() < steps[-1].min()  # the calm cells ran with fewer steps than the theta0 = 1.2 ones


def test_auto_records_per_lane_sample_times():
    """With dt = "auto" a lane records at the first step point at or after each grid time."""
    r = bj.rollout({"theta0": np.array([0.0, 1.2])}, preset="paper", horizon=0.1, dt="auto", record=True,
                   record_every=0.01)
    assert r.t.shape == (2, 11) and r.trajectory.eta.shape == (2, 11, 3)
    grid = np.arange(11) * 0.01
    assert np.all(r.t >= grid - 1e-12) and np.all(r.t - grid < 2.5e-4 + 1e-12)  # within one step (<= dt_max)
    np.testing.assert_allclose(r.t[:, -1], 0.1)
    np.testing.assert_allclose(r.trajectory.zeta[:, -1], r["final_zeta"])


def test_cli_dt_auto(capsys):
    from blfdsc_jax.cli import main

    assert main(["simulate", "--dt", "auto", "--dt-max", "0"]) == 2
    assert capsys.readouterr().err.strip() == "blfdsc: error: dt_max must be > 0, got '0'"
