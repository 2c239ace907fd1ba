"""What a heatmap shows (blfdsc_jax.study.views, canvas): the rules of a request, reductions that say
what they left out, the worst status by a stated order, file names, tick labels, footers, and the
decimal grid values of range axes.  Synthetic datasets: nothing is simulated here."""

import json
import re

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


def _balanced(line: str) -> bool:
    """No ``$...$`` span and no parenthesis of ``line`` is cut by a line break."""
    outside = re.sub(r"(?<!\\)\$.*?(?<!\\)\$", "", line)
    depth = 0
    for ch in outside:
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if depth < 0:
            return False
    return line.replace(r"\$", "").count("$") % 2 == 0 and depth == 0


def _draw(ds, v, path, prefix=""):
    from blfdsc_jax.study import heatmaps

    heatmaps.heatmap(ds, v, str(path), title_prefix=prefix)


def test_titles_wrap_between_phrases_never_inside_math_or_parentheses(tmp_path, drawn_figures):
    """Issue 23: blf_held.png showed raw LaTeX (the wrap split its `$...$`); the sensitivity map's long
    title wrapped inside a parenthesis.  Every title and label goes through canvas.wrap."""
    ds = dataset()
    ds["blf_held"] = ds["held"]
    ds["d_rms_position_error_d_k_zeta"] = (ds["margin"].dims, ds["margin"].values,
                                           V.attributes("d_rms_position_error_d_k_zeta"))
    _draw(ds, view(ds, "blf_held", at={"b": 10.0}), tmp_path / "b.png",
          "Default study: k_zeta x theta(0), paper vehicle")
    _draw(ds, view(ds, "d_rms_position_error_d_k_zeta", at={"b": 10.0}), tmp_path / "d.png",
          "Sensitivities: the tracking error against the position gain, at the paper's vehicle and gains")
    titles = [fig.axes[0].get_title() for fig in drawn_figures]
    assert len(titles) == 2 and all(t.count("\n") >= 2 for t in titles)  # long enough to be wrapped
    colour_bar = drawn_figures[1].axes[1].get_ylabel()
    for text in titles + [colour_bar]:
        for line in text.splitlines():
            assert _balanced(line), line
    assert r"barrier held: $|e_\theta(0)| < k_\theta$ and $\max|e_\theta| < k_\theta$" in titles[0]
    # the rules of the helper: phrase ends first (":" before ","), a $...$ span never split
    assert canvas.wrap("Study title, with a comma: the metric, its detail $a + b + c$", 40).splitlines() == \
        ["Study title, with a comma:", "the metric, its detail $a + b + c$"]
    assert canvas.wrap("x $a b c d e f g h$", 6).splitlines() == ["x", "$a b c d e f g h$"]
    assert canvas.wrap("a (b c d e f) g", 8).splitlines() == ["a (b c d", "e f) g"]  # longer than a line
    assert canvas.wrap("an (unpaired parenthesis is plain text", 12).splitlines() == \
        ["an (unpaired", "parenthesis", "is plain", "text"]


def test_the_margin_title_says_its_rule_once():
    """Issue 23: "((46)-(48) hold where >= 1)": a doubled parenthesis."""
    from blfdsc_jax.study import heatmaps

    ds = dataset()
    ds["conditions_margin"] = ds["margin"]
    ds["conditions_margin_hat"] = ds["margin"]
    title, quantity, kind, level = heatmaps.style(ds, view(ds, "conditions_margin", at={"b": 10.0}))
    assert title == r"gain-condition margin $k_\zeta / k_{req}$ with $\bar\delta$: (46)-(48) hold where $\geq 1$"
    assert quantity == r"gain-condition margin $k_\zeta / k_{req}$ with $\bar\delta$" and (kind, level) == ("log", 1.0)
    for name, (q, rule, _, _) in heatmaps.METRICS.items():
        assert "((" not in q + (rule or "") and "))" not in q + (rule or ""), name


def test_log_ticks_are_enough_in_one_style():
    """Issue 23: log colour bars had 2 labelled ticks over 0.4-1.5 decades, and "4.2x10^0, 4.18x10^0"
    on a narrow range."""
    ticks, texts = canvas.log_ticks(0.0045, 0.0122)  # rms_position_error of the default study
    assert texts == ["0.005", "0.006", "0.007", "0.008", "0.009", "0.01"]
    assert canvas.log_ticks(0.0078, 0.026)[1] == ["0.008", "0.009", "0.01", "0.02"]  # its filter_error
    assert canvas.log_ticks(0.1, 10.0)[1] == ["0.1", "0.2", "0.5", "1", "2", "5", "10"]
    assert canvas.log_ticks(4.17, 4.21)[1] == ["4.17", "4.18", "4.19", "4.20", "4.21"]  # plain, one format
    assert canvas.log_ticks(1e-9, 1e-2)[1] == [f"$10^{{{e}}}$" for e in range(-9, -1)]  # decades, powers
    assert canvas.log_ticks(1e-7, 4e-7)[1] == ["$10^{-7}$", r"$2\times10^{-7}$", r"$3\times10^{-7}$",
                                               r"$4\times10^{-7}$"]
    assert canvas.log_ticks(4.161e-6, 4.199e-6)[1] == [rf"${m}\times10^{{-6}}$" for m in ("4.165", "4.170", "4.175",
                                                                                            "4.180", "4.185", "4.190",
                                                                                            "4.195")]
    assert canvas.log_ticks(0.00903, 0.01175)[1] == ["0.0095", "0.0100", "0.0105", "0.0110", "0.0115"]
    assert len(canvas.log_ticks(1e-12, 1e12)[0]) <= 10
    for lo, hi in ((0.0045, 0.0122), (4.17, 4.21), (1e-9, 1e-2), (0.3, 300.0)):
        ticks, _ = canvas.log_ticks(lo, hi)
        assert len(ticks) >= 3 and all(lo <= t <= hi for t in ticks)


def test_a_log_colour_bar_and_a_log_line_use_those_ticks(tmp_path, drawn_figures):
    ds = dataset()
    ds["rms_position_error"] = ds["margin"] * 0 + np.linspace(0.0045, 0.0122, 18).reshape(3, 2, 3)
    _draw(ds, view(ds, "rms_position_error", at={"b": 20.0}), tmp_path / "r.png")
    bar = drawn_figures[0].axes[1]
    labels = [t.get_text() for t in bar.get_yticklabels()]
    assert len(labels) >= 4 and all(r"\times" not in t for t in labels), labels
    assert not [t for t in bar.yaxis.get_minorticklabels() if t.get_text()]
    ds["rms_position_error"] = 10.0 ** (1.5 * ds["k"] - 6.5) + 0 * ds["margin"].fillna(0)  # 1e-5 to 1e-2 along k
    _draw(ds, view(ds, "rms_position_error", y=None, at={"a": 0.0, "b": 30.0}), tmp_path / "l.png")
    ax = drawn_figures[1].axes[0]
    assert ax.get_yscale() == "log" and all(t.get_text().startswith("$") for t in ax.get_yticklabels())


def test_every_parameter_axis_is_labelled_in_one_style():
    """Issue 23: "position gain $k_zeta$ (1/s)" beside raw "force_y (N)" and "plant_mass (kg)"."""
    from blfdsc_jax.model import params as P

    assert set(canvas.PARAMETER_LABELS) == set(P.CANONICAL_NAMES)
    for name in P.CANONICAL_NAMES:
        text, unit = canvas.label(name), P.INFO[name][2]
        assert re.fullmatch(r"[a-zA-Z][a-zA-Z -]+ \$[^$ ]+\$( \(.+\))?", text), text
        assert text.endswith(f" ({unit.replace('^2', '$^2$')})") if unit and unit != "1" else "(" not in text, text
        assert "_" not in re.sub(r"\$.*?\$", "", text), text  # words, not the raw name
    assert canvas.label("force_y") == "disturbance force $F_y$ (N)"
    assert canvas.label("plant_mass") == "plant mass $m_p$ (kg)"
    assert canvas.label("Ixx") == "inertia $I_{xx}$ (kg m$^2$)"
    assert canvas.label("theta0") == r"initial pitch $\theta(0)$ (rad)"
    assert canvas.value_label("theta0", 0.6) == r"initial pitch $\theta(0)$ = 0.6 rad"


def test_a_line_plot_labels_its_y_axis(tmp_path, drawn_figures):
    """Issue 23: the 1-D line plot had no y-axis label: it says the quantity and its unit."""
    ds = dataset()
    ds["rms_position_error"] = ds["margin"] * 1e-3
    _draw(ds, view(ds, "rms_position_error", y=None, at={"a": 0.0, "b": 20.0}), tmp_path / "l.png")
    _draw(ds, view(ds, "margin", y=None, at={"a": 0.0}), tmp_path / "m.png")
    assert drawn_figures[0].axes[0].get_ylabel() == r"RMS tracking error $\|e_\zeta\|$, last quarter (m)"
    assert drawn_figures[0].axes[0].get_xlabel() == "k"  # not a parameter: its name
    assert drawn_figures[1].axes[0].get_ylabel() == "margin"
