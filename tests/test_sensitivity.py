"""Sensitivities (bj.rollout(sensitivities=...), blfdsc simulate --sensitivity) against central
finite differences of plain rollouts: a check written differently from the jvp it tests."""

import json

import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax.cli import main
from blfdsc_jax.model import params as P

NAMES = ("k_zeta", "theta0", "K_eta")
CHECKED = ("final_position_error", "rms_position_error", "max_abs_pitch", "filter_error", "c", "final_eta")
# The paper case at θ(0) = 1.2 over 0.1 s: 4,000 RK4 steps, long enough for the attitude loop to
# move pitch by most of its initial error, so every checked metric depends on every name.
RUN = dict(preset="paper", horizon=0.1, dt=2.5e-5)
REL_STEP = 1e-5


def _fd(name, kw):
    """Central difference of plain rollouts, step h = 1e-5 of the parameter x.  Truncation ~ h^2 of
    the derivative's scale (1e-10 of it); round-off ~ (the run's accumulated relative round-off,
    ~1e-13 over 4,000 steps) x |metric| / h = 1e-8 |metric| / x, which dominates where the derivative
    is small beside |metric| / x (K_eta): :func:`_check` allows 1e-7 |metric| / x for it."""
    base = P.resolve({}, preset="paper")
    x = float(np.max(base[name]))
    h = REL_STEP * x
    lanes = np.array([x + h, x - h])
    value = bj.per_axis(lanes + (base[name][0] - x), lanes + (base[name][1] - x), lanes + (base[name][2] - x)) \
        if name in P.VECTOR_NAMES else lanes
    r = bj.rollout({name: value}, **kw)
    return {m: (np.asarray(r[m])[0] - np.asarray(r[m])[1]) / (2 * h) for m in CHECKED}, x


SUPS = ("max_abs_pitch", "filter_error", "c")  # sups over the sampled instants


def _check(res, name, kw, rel, sup_rel=None, elastic=1e-7):
    """|ad - fd| <= rel x |fd| + elastic x |metric| / x: the second term is the floor of the
    comparison in elasticity units (d metric / d ln x against the metric itself)."""
    fd, x = _fd(name, kw)
    for m in CHECKED:
        rel_m = sup_rel if sup_rel is not None and m in SUPS else rel
        ad = np.asarray(res[f"d_{m}_d_{name}"])
        scale = np.max(np.abs(fd[m]))
        roundoff = elastic * np.max(np.abs(res[m])) / abs(x)
        np.testing.assert_allclose(ad, fd[m], rtol=0, atol=rel_m * scale + roundoff, err_msg=f"d {m} / d {name}")


@pytest.fixture(scope="module")
def fixed_step():
    return bj.rollout(sensitivities=NAMES, **RUN)


@pytest.mark.parametrize("name", NAMES)
def test_rk4_fixed_matches_central_differences(fixed_step, name):
    """Fixed-step RK4: the jvp is the exact derivative of the discrete map, so it meets the finite
    difference to the difference's own error (1e-6 of each derivative's scale, see _fd)."""
    _check(fixed_step, name, RUN, 1e-6)


def test_primal_is_the_plain_rollout(fixed_step):
    """The run that carries the tangents is the run itself (to round-off, 1e-12 of each metric)."""
    plain = bj.rollout(**RUN)
    for m in ("final_position_error", "barrier_ratio", "c", "status", "n_steps"):
        np.testing.assert_allclose(fixed_step[m], plain[m], rtol=1e-12, err_msg=m)


def test_names_are_checked():
    with pytest.raises(P.ParameterError, match="sensitivity: unknown parameter 'kzeta'"):
        bj.rollout(sensitivities=("kzeta",), **RUN)
    with pytest.raises(P.ParameterError, match="not with record=True"):
        bj.rollout(sensitivities=("k_zeta",), record=True, **RUN)


def test_cli_sensitivity(capsys):
    assert main(["simulate", "--scheme", "rk4", "--horizon", "0.1", "--dt", "2.5e-5", "--sensitivity", "k_zeta",
                 "--json"]) == 0  # RK4's sensitivity program (simulate's default is the stiff scheme)
    out = json.loads(capsys.readouterr().out)
    d = out["sensitivities"]["k_zeta"]
    assert set(d) >= {"final_position_error", "barrier_ratio", "c"}
    assert np.isfinite(d["final_position_error"])


def test_cli_sensitivity_bad_name(capsys):
    assert main(["simulate", "--horizon", "0.1", "--sensitivity", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensitivity: unknown parameter 'nope'" in err[0]


@pytest.mark.slow
def test_rk4_auto_matches_central_differences():
    """dt = "auto": the jvp holds the step sequence, the difference lets it move with the
    parameter; the two differ by the integration error's own sensitivity (~1e-11 m here), so the
    1e-6 of each derivative's scale still holds for the final and RMS metrics.  A sup over the
    sampled instants moves with its sample times, by up to h x its slope when the steps move
    (measured 1.2e-3 of d filter_error / d theta0): 5e-3 for those."""
    kw = dict(RUN, dt="auto")
    res = bj.rollout(sensitivities=NAMES, **kw)
    for name in NAMES:
        _check(res, name, kw, 1e-6, sup_rel=5e-3)


@pytest.mark.slow
def test_stiff_fixed_matches_central_differences():
    """The stiff scheme holds each step's Jacobian (a W-method on the tangent): the tangent is a
    consistent but lower-order discretisation of the variational equation, so at 0.5 ms steps it
    meets the difference to ~3e-4 of each derivative's scale (measured at 5 ms steps), not to
    round-off: 5e-3 asked, with a floor of 1e-3 of the metric in elasticity units for derivatives
    far smaller than the others (d filter_error / d K_eta: 3e-7 rad per N m s, off by 4%).  The
fixed step's certificate is judged against rtol = atol = 1e-3 (its error norm is 0.44 there; at
the default 1e-5 the run is unresolved and its derivatives NaN): tolerances do not move fixed steps."""
    kw = dict(RUN, scheme="stiff", dt=5e-4, rtol=1e-3, atol=1e-3)
    res = bj.rollout(sensitivities=NAMES, **kw)
    assert bool(res["numerically_resolved"])
    for name in NAMES:
        _check(res, name, kw, 5e-3, elastic=1e-3)


def test_unresolved_lanes_have_no_derivatives():
    """RK4 at 8x the paper step is unstable on the attitude loop: the certificate says unresolved,
    and the derivatives of such a run are NaN (not numbers nobody can trust)."""
    res = bj.rollout(sensitivities=("k_zeta",), **dict(RUN, dt=2e-4))
    assert not bool(res["numerically_resolved"])
    assert np.isnan(res["d_final_position_error_d_k_zeta"]) and np.all(np.isnan(res["d_final_eta_d_k_zeta"]))


STUDY = """
horizon = 0.1
dt = 2.5e-5
chunk = 1                 # one lane per chunk: the program of the fixture above, compiled once
sensitivities = ["k_zeta", "theta0"]

[axes]
k_zeta = "{k},{k2}"

[[heatmap]]
x = "k_zeta"
metrics = ["d_rms_position_error_d_k_zeta", "d_final_eta_d_theta0[theta]", "status"]
"""


def test_study_sensitivities_land_in_the_dataset(fixed_step, tmp_path):
    """A study's ``sensitivities`` put d_<metric>_d_<name> into results.nc, with long names and
    units, equal to the API's (the same program on the same lanes), and they can be drawn."""
    from blfdsc_jax.study.dataset import load_results

    k = float(P.resolve({}, preset="paper")["k_zeta"])
    path = tmp_path / "sens.toml"
    path.write_text(STUDY.format(k=k, k2=k + 1.0))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 0
    ds = load_results(str(out))
    for name in ("k_zeta", "theta0"):
        for m in ("final_position_error", "rms_position_error", "c", "final_eta"):
            v = ds[f"d_{m}_d_{name}"]
            np.testing.assert_allclose(v.sel(k_zeta=k).values, np.asarray(fixed_step[f"d_{m}_d_{name}"]),
                                       rtol=1e-12, atol=0, err_msg=f"d_{m}_d_{name}")
            assert v.attrs["long_name"].startswith("d(") and v.attrs["units"]
    assert "d_alpha_hat_d_k_zeta" not in ds  # not smooth: never differentiated
    assert ds["d_final_eta_d_theta0"].dims == ("k_zeta", "angle")
    assert ds["d_rms_position_error_d_k_zeta"].attrs["units"] == "m / (1/s)"
    other = bj.rollout({"k_zeta": k + 1.0}, sensitivities=("theta0",), **RUN)
    np.testing.assert_allclose(ds["d_final_position_error_d_theta0"].sel(k_zeta=k + 1.0).values,
                               other["d_final_position_error_d_theta0"], rtol=1e-12)
    assert (out / "heatmaps").is_dir() and any("d_rms_position_error_d_k_zeta" in f.name
                                              for f in (out / "heatmaps").iterdir())


@pytest.mark.parametrize("text, message", [
    ('sensitivities = ["kzeta"]', "sensitivities: unknown parameter 'kzeta'"),
    ('sensitivities = ["k_zeta", "k_zeta"]', "sensitivities: a parameter is named twice"),
    ('sensitivities = 3', "sensitivities: must be a list of parameter names"),
    ('[[heatmap]]\nx = "k_zeta"\nmetrics = ["d_c_d_k_zeta"]', "needs sensitivities = [\"k_zeta\"]"),
])
def test_study_sensitivities_bad_input(tmp_path, capsys, text, message):
    path = tmp_path / "bad.toml"
    path.write_text("horizon = 0.1\n" + text.replace("[[heatmap]]", '[axes]\nk_zeta = "4,8"\n[[heatmap]]') + "\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "o").exists()


def test_sweep_sensitivity_option_is_checked(tmp_path, capsys):
    assert main(["sweep", "--axis", "k_zeta=4,8", "--horizon", "0.1", "--sensitivity", "nope",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sensitivity: unknown parameter 'nope'" in err[0], err
    assert not (tmp_path / "o").exists()
