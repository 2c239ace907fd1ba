"""K_eta / A_eta: a plain value is always lanes, bj.per_axis is one value per Euler axis.

``{"A_eta": np.array([10., 50., 200.])}`` is three lanes (one value on all three axes each),
``{"A_eta": bj.per_axis(10., 50., 200.)}`` one lane with A_η = diag(10, 50, 200); the CLI's
``--set A_eta=10,50,200`` is the per-axis form.  Params → canonical dict → Params round-trips.
"""

import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax.cli.common import parse_sets
from blfdsc_jax.model import params as P

SHORT = dict(horizon=0.05, dt=2.5e-5)  # the compiled config the other quick tests use


def test_plain_array_is_lanes_per_axis_is_one_lane():
    lanes = P.resolve({"A_eta": np.array([10.0, 50.0, 200.0])})
    assert P.batch_shape(lanes) == (3,)
    np.testing.assert_array_equal(lanes["A_eta"], [[10.0] * 3, [50.0] * 3, [200.0] * 3])
    one = P.resolve({"A_eta": bj.per_axis(10.0, 50.0, 200.0)})
    assert P.batch_shape(one) == ()
    np.testing.assert_array_equal(one["A_eta"], [10.0, 50.0, 200.0])
    # a list and a dict built on the defaults are plain values too: no trailing axis is read as the axes
    assert P.batch_shape(P.resolve({"K_eta": [15.0, 20.0, 25.0]})) == (3,)
    assert P.batch_shape(P.resolve(dict(bj.DEFAULTS, K_eta=np.array([15.0, 20.0, 25.0])))) == (3,)
    assert P.batch_shape(P.resolve({"K_eta": np.full((4, 3), 20.0)})) == (4, 3)


def test_per_axis_components_may_be_lanes():
    r = P.broadcast(P.resolve({"k_zeta": np.array([4.0, 8.0]), "K_eta": bj.per_axis(np.array([10.0, 30.0]), 20.0, 25.0)}))
    assert P.batch_shape(r) == (2,)
    np.testing.assert_array_equal(r["K_eta"], [[10.0, 20.0, 25.0], [30.0, 20.0, 25.0]])
    np.testing.assert_array_equal(np.asarray(bj.per_axis(1.0, 2.0, 3.0)), [1.0, 2.0, 3.0])


@pytest.mark.parametrize("values,match", [
    ({"k_zeta": bj.per_axis(1.0, 2.0, 3.0)}, "k_zeta takes one value per lane; per_axis is for K_eta and A_eta"),
    ({"K_eta": bj.per_axis([1.0, 2.0], [1.0, 2.0, 3.0], 3.0)}, "K_eta: the per_axis components do not broadcast"),
    ({"A_eta": bj.per_axis(1.0, "fast", 3.0)}, r"A_eta \(theta\) must be a number"),
])
def test_per_axis_errors(values, match):
    with pytest.raises(bj.ParameterError, match=match):
        P.resolve(values)


def test_resolve_is_idempotent_on_its_own_output():
    """resolve's output (every name, NumPy arrays, K_eta/A_eta with their axes) is read as resolved,
    so the library can re-check resolved lanes; a partial or edited mapping is read by the rules."""
    first = P.broadcast(P.resolve({"k_zeta": np.array([4.0, 8.0]), "A_eta": bj.per_axis(10.0, 50.0, 200.0)}))
    assert P.is_resolved(first)
    again = P.resolve(first, preset="level")  # a complete mapping: the preset contributes nothing
    assert all(np.array_equal(again[k], first[k]) for k in first)
    edited = dict(first, k_zeta=5.0)  # no longer resolve's output: its (2, 3) A_eta is read as lanes
    assert not P.is_resolved(edited)
    with pytest.raises(bj.ParameterError, match="do not broadcast together"):
        P.broadcast(P.resolve(edited))
    edited_input = dict(P.as_input(first), k_zeta=5.0)  # as_input keeps the axes explicit
    np.testing.assert_array_equal(P.broadcast(P.resolve(edited_input))["A_eta"], [[10.0, 50.0, 200.0]] * 2)


def test_from_params_round_trips():
    p = bj.make_params("paper", K_eta=bj.per_axis(15.0, 20.0, 25.0), k_zeta=np.array([4.0, 8.0]))
    d = P.from_params(p)
    assert isinstance(d["K_eta"], bj.per_axis) and isinstance(d["A_eta"], bj.per_axis)  # equal axes too
    back = P.to_params(P.broadcast(P.resolve(d)))
    import jax

    for a, b in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert repr(P.from_params(bj.make_params("paper"))["A_eta"]) == "per_axis(50.0, 50.0, 50.0)"


def test_rollout_reads_per_axis_and_params_alike():
    """One lane with per-axis gains, given as a dict, as Params and as the CLI form, gives the same
    numbers; a plain array of three gives three lanes, the middle one the scalar run."""
    gains = bj.per_axis(20.0, 15.0, 25.0)
    as_dict = bj.rollout({"K_eta": gains}, **SHORT)
    assert as_dict.batch_shape == ()
    as_params = bj.rollout(bj.make_params("paper", K_eta=gains), **SHORT)
    as_cli = bj.rollout(parse_sets(["K_eta=20,15,25"]), **SHORT)
    for k in ("final_zeta", "final_eta", "c", "alpha_hat"):
        np.testing.assert_array_equal(as_params[k], as_dict[k], err_msg=k)
        np.testing.assert_array_equal(as_cli[k], as_dict[k], err_msg=k)
    np.testing.assert_array_equal(as_dict.params["K_eta"], [20.0, 15.0, 25.0])
    lanes = bj.rollout({"K_eta": np.array([15.0, 20.0, 25.0])}, **SHORT)
    assert lanes.batch_shape == (3,)
    np.testing.assert_array_equal(np.asarray(lanes.params["K_eta"])[2], [25.0, 25.0, 25.0])  # per_axis: editable
    # the middle lane is the run with K_eta = 20 on every axis: equal up to round-off (a lane's numbers
    # depend on its batch by ~1e-15 relative, test_rollout.py)
    scalar = bj.rollout({"K_eta": 20.0}, **SHORT)
    np.testing.assert_allclose(lanes["final_eta"][1], scalar["final_eta"], rtol=0,
                               atol=1e-12 * np.max(np.abs(scalar["final_eta"])))
    # and no lane is the per-axis run: each differs on the roll or the pitch gain, which moves the
    # final Euler rates by 4e-5 rad/s or more over these 0.05 s (measured; round-off is ~1e-14)
    for i in range(3):
        assert np.max(np.abs(lanes["final_eta_dot"][i] - as_dict["final_eta_dot"])) > 1e-6, i


def test_cli_set_is_per_axis():
    sets = parse_sets(["K_eta=15,20,25", "A_eta=40"])
    assert isinstance(sets["K_eta"], bj.per_axis) and sets["K_eta"].components == (15.0, 20.0, 25.0)
    assert sets["A_eta"] == 40.0


def test_result_params_can_be_edited_and_passed_back():
    """Result.params keeps K_eta/A_eta as per_axis, so changing another entry and rerunning reads
    them as the same per-axis gains, not as three lanes."""
    res = bj.rollout({"K_eta": bj.per_axis(20.0, 15.0, 25.0)}, **SHORT)
    again = dict(res.params)
    again["k_zeta"] = 5.0
    rerun = bj.rollout(again, preset=None, **SHORT)
    assert rerun.batch_shape == ()
    np.testing.assert_array_equal(np.asarray(rerun.params["K_eta"]), [20.0, 15.0, 25.0])
