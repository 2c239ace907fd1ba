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
    assert main(["simulate", "--horizon", "0.1", "--dt", "2.5e-5", "--sensitivity", "k_zeta", "--json"]) == 0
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
    far smaller than the others (d filter_error / d K_eta: 3e-7 rad per N m s, off by 4%)."""
    kw = dict(RUN, scheme="stiff", dt=5e-4)
    res = bj.rollout(sensitivities=NAMES, **kw)
    for name in NAMES:
        _check(res, name, kw, 5e-3, elastic=1e-3)
