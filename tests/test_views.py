"""What a heatmap shows (blfdsc_jax.study.views, canvas): the rules of a request, reductions that say
what they left out, the worst status by a stated order, file names, tick labels, footers, and the
decimal grid values of range axes.  Synthetic datasets: nothing is simulated here."""

import json

import numpy as np
import pytest
import xarray as xr

from blfdsc_jax.sim.config import STATUS
from blfdsc_jax.study import canvas, spec as S, variables as V, views

OK, BREACH, ESCAPE, PITCH, UNRES, INVALID = range(6)


def dataset():
    """k (3) x a (2) x b (3) cells with hand-set statuses and values."""
    k, a, b = [1.0, 2.0, 3.0], [0.0, 0.5], [10.0, 20.0, 30.0]
    status = np.full((3, 2, 3), OK, np.int32)
    status[0, 0, 1] = INVALID  # k=1, a=0: one of three b cells invalid
    status[1, 0, :] = [OK, UNRES, ESCAPE]  # k=2, a=0: unresolved and escaped
    status[2, 1, :] = [ESCAPE, PITCH, BREACH]  # k=3, a=0.5: three failures
    status[0, 1, :] = INVALID  # k=1, a=0.5: all invalid
    margin = np.arange(18, dtype=float).reshape(3, 2, 3)
    margin[status == INVALID] = np.nan
    margin[2, 0, 2] = np.nan  # valid and resolved, but no value
    held = np.ones((3, 2, 3), bool)
    held[2, 0, 0] = False
    ds = xr.Dataset({"status": (("k", "a", "b"), status, V.attributes("status")),
                     "margin": (("k", "a", "b"), margin), "held": (("k", "a", "b"), held),
                     "final_zeta": (("k", "a", "b", "xyz"), np.arange(54.0).reshape(3, 2, 3, 3)),
                     "invalid_reason": (("k", "a", "b"), np.where(status == INVALID, "rule", ""))},
                    coords={"k": k, "a": a, "b": b, "xyz": ["x", "y", "z"]})
    ds.attrs.update(preset="paper", reference="involute", horizon=0.5, dt=2.5e-5, dtype="float64",
                    study=json.dumps({"set": {"theta0": 0.6, "k_theta": 1.3, "alpha_tau": "eq19"}}))
    return ds


def view(ds, metric, x="k", y="a", at=None, reduce=None):
    axes = {d: ds[d].values for d in ds["status"].dims}
    return views.check_view(metric, x, y, at, reduce, axes, views.dataset_kind(ds))


def test_a_mean_says_how_many_cells_it_left_out():
    ds = dataset()
    sl = views.slice_view(ds, view(ds, "margin", reduce="mean"))
    # [a, k]: k=1, a=0 is a mean of 2 of 3 cells (one invalid); k=3, a=0 of 2 of 3 (one without value)
    np.testing.assert_array_equal(sl.partial, [[True, False, True], [False, False, False]])
    assert sl.values[0, 0] == np.mean([0.0, 2.0]) and sl.invalid[1, 0] and sl.unresolved[0, 1]
    assert "mean over b (3 cells each; 2 shown cells over fewer, marked +)" in sl.text


def test_boolean_reductions_are_for_booleans_only():
    ds = dataset()
    for r in ("any", "all"):
        with pytest.raises(views.PlotError, match=f"--reduce: {r} needs a boolean metric; margin is a number"):
            view(ds, "margin", reduce=r)
    sl = views.slice_view(ds, view(ds, "held", reduce="all"))
    assert sl.values[0, 2] == 0.0 and sl.values[1, 2] == 1.0
    frac = views.slice_view(ds, view(ds, "held", reduce="mean"))
    assert frac.values[0, 2] == pytest.approx(2 / 3)  # the fraction holding: k=3, a=0 fails in one of three cells


def test_boolean_maps_mark_runs_that_ended_at_an_event():
    ds = dataset()
    sl = views.slice_view(ds, view(ds, "held", at={"b": 30.0}))
    # at b = 30: (k=2, a=0) escaped, (k=3, a=0.5) breached: "held" there only up to the event
    np.testing.assert_array_equal(sl.events, [[False, True, False], [False, False, True]])


def test_a_reduced_status_is_the_worst_by_the_stated_order():
    ds = dataset()
    v = view(ds, "status")
    assert v.reduction == "worst"
    sl = views.slice_view(ds, v)
    # [a, k]: k=2, a=0 has ok, unresolved, escaped -> escaped (a failure outranks not knowing);
    # k=3, a=0.5 has escaped, pitch, breach -> pitch; k=1, a=0: ok beats invalid; k=1, a=0.5: invalid
    np.testing.assert_array_equal(sl.values, [[OK, ESCAPE, OK], [INVALID, OK, PITCH]])
    assert "worst over b (pitch exceeded > barrier breached > filter escaped > numerically unresolved > ok" in sl.text
    assert V.STATUS_SEVERITY[-2:] == ("ok", "invalid_config") and sorted(V.STATUS_SEVERITY) == sorted(STATUS)
    with pytest.raises(views.PlotError, match="status is a category, reduced to the worst status"):
        view(ds, "status", reduce="max")


@pytest.mark.parametrize("metric,kw,msg", [
    ("invalid_reason", {}, "--metric: 'invalid_reason' is text"),
    ("nope", {}, "--metric: 'nope' is not a variable of the results"),
    ("final_zeta", {}, r"final_zeta' is a vector: choose a component, e.g. final_zeta\[x\]"),
    ("final_zeta[w]", {}, r"final_zeta\[w\]: the components are x, y, z"),
    ("margin[x]", {}, "'margin' is not a vector"),
    ("margin", {"y": "k"}, "--y: must be another axis than --x"),
    ("margin", {"y": "c"}, "--y: 'c' is not an axis of the results"),
    ("margin", {"at": {"k": 2.0}}, "--at: 'k' is already shown on --x"),
    ("margin", {"at": {"b": 99.0}}, r"--at: b = 99 is outside the axis \(10 to 30\)"),
    ("margin", {"reduce": "median"}, "--reduce: must be one of"),
])
def test_bad_requests_name_the_option(metric, kw, msg):
    with pytest.raises(views.PlotError, match=msg):
        view(dataset(), metric, **kw)


def test_study_entries_name_their_toml_key_and_never_share_a_file():
    axes = {"k": np.array([1.0, 2.0]), "a": np.array([0.0, 1.0]), "b": np.array([1.0, 2.0])}
    with pytest.raises(views.PlotError, match="heatmap 2: at: 'q' is not an axis"):
        views.study_plots([{"metrics": ["status"]}, {"at": {"q": 1.0}}], axes)
    with pytest.raises(views.PlotError, match="heatmap 1: reduce: any needs a boolean metric"):
        views.study_plots([{"metrics": ["rms_position_error"], "reduce": "any"}], axes)
    with pytest.raises(views.PlotError, match="heatmap 2: draws status_a_vs_k.png, as heatmap 1 does"):
        views.study_plots([{"metrics": ["status"]}, {"metrics": ["status"]}], axes)
    names = [n for n, _ in views.study_plots([{"metrics": ["status"], "at": {"b": 1.0}},
                                              {"metrics": ["status"], "at": {"b": 2.0}}], axes)]
    assert names == ["status_a_vs_k_at_b=1.png", "status_a_vs_k_at_b=2.png"]
    assert [n for n, _ in views.study_plots([], {"k": axes["k"]})][-1] == "status.png"  # 1-D: a status strip too


def test_a_vector_component_is_drawn_by_label_or_index():
    ds = dataset()
    for text in ("final_zeta[z]", "final_zeta[2]"):
        v = view(ds, text, at={"b": 20.0})
        assert (v.metric, v.component) == ("final_zeta", "z") and views.filename(v) == "final_zeta_z_a_vs_k_at_b=20.png"
    sl = views.slice_view(ds, view(ds, "final_zeta[z]", at={"b": 20.0}))
    assert sl.values[1, 2] == ds["final_zeta"].sel(k=3.0, a=0.5, b=20.0, xyz="z")


def test_tick_labels_are_distinct():
    assert canvas.tick_labels([1.0, 1.00001, 1.00002]) == ["1", "1.00001", "1.00002"]
    assert canvas.tick_labels([0.2, 0.4]) == ["0.2", "0.4"]


def test_the_footer_says_what_was_run():
    text = canvas.footer(dataset())
    assert text.startswith("paper preset, involute reference, horizon 0.5 s, dt 2.5e-05 s, float64")
    # only the fixed parameters that differ from the preset (k_theta = 1.3 is the paper preset's)
    assert text.endswith("; fixed: theta0 = 0.6, alpha_tau = eq19")


def test_range_axes_hold_the_decimals_they_stand_for():
    a = S.parse_axis("theta0", "0:1.4:8")
    assert a.values.tolist() == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2, 1.4]  # linspace gives 0.19999999999999998
    assert S.parse_axis("A_eta", "log:2:200:5").values.tolist()[2] == 20.0  # logspace: 20.000000000000004
    third = S.parse_axis("k_zeta", "0:1:4").values[1]
    assert third != 1 / 3 and abs(third - 1 / 3) < 1e-12  # no short decimal: 12 significant digits suffice
    s = S.parse_axis("k_zeta", "1,15,8")
    assert s.values.tolist() == [1.0, 8.0, 15.0] and s.note == "axis k_zeta: values sorted ascending (given 1,15,8)"
    assert S.parse_axis("k_zeta", "1,8,15").note == ""


def test_cells_whose_constants_were_not_located_are_marked_on_the_metrics_made_of_them(tmp_path, monkeypatch):
    from blfdsc_jax.study import heatmaps

    ds = dataset()
    ds["conditions_margin"] = ds["margin"]
    conv = np.ones((3, 2, 3), bool)
    conv[1, 1, 2] = False  # k=2, a=0.5, b=30
    ds["constants_converged"] = (("k", "a", "b"), conv)
    sl = views.slice_view(ds, view(ds, "conditions_margin", at={"b": 30.0}))
    np.testing.assert_array_equal(sl.unlocated, [[False, False, False], [False, True, False]])
    sl = views.slice_view(ds, view(ds, "conditions_margin", reduce="max"))  # any reduced cell unlocated
    assert sl.unlocated[1, 1] and sl.unlocated.sum() == 1
    assert not views.slice_view(ds, view(ds, "margin", at={"b": 30.0})).unlocated.any()  # not made of constants
    drawn, mark = [], canvas.mark_cells
    monkeypatch.setattr(canvas, "mark_cells", lambda ax, mask, xe, ye, **st: (drawn.append((np.asarray(mask), st)),
                                                                             mark(ax, mask, xe, ye, **st)))
    heatmaps.heatmap(ds, view(ds, "conditions_margin", at={"b": 30.0}), str(tmp_path / "m.png"))
    dotted = [m for m, st in drawn if st.get("hatch") == "..."]
    assert len(dotted) == 1 and dotted[0].sum() == 1 and dotted[0][1, 1]
    assert (tmp_path / "m.png").stat().st_size > 0
