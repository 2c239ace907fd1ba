"""Frontiers (study/frontier.py, blfdsc frontier): the bracket logic, the independent reference,
unresolved brackets, resume, and bad input."""

import os

import numpy as np
import pytest

import blfdsc_jax as bj
import reference_impl as ref
from blfdsc_jax.cli import main
from blfdsc_jax.sim.config import STATUS
from blfdsc_jax.study import frontier as F

OK, ESC, UNR, INV = 0, STATUS.index("filter_escaped"), STATUS.index("numerically_unresolved"), STATUS.index("invalid_config")


def test_outcome_specs_parse_and_evaluate():
    names, bools = F.metric_names()
    assert {"blf_held", "pitch_held", "numerically_resolved"} <= bools and "rms_position_error" in names
    terms = F.parse_outcome("ok, rms_position_error<0.01,blf_held", names, bools)
    assert [t.text() for t in terms] == ["ok", "rms_position_error<0.01", "blf_held"]
    out = {"status": np.array([OK, OK, ESC, UNR, INV]), "rms_position_error": np.array([0.005, 0.02, 0.001, 0.0, 0.0]),
           "blf_held": np.array([True, True, True, True, True])}
    holds, known = F.evaluate(terms, out)
    assert holds.tolist() == [True, False, False, False, False] and known.tolist() == [True, True, True, False, False]
    for bad, msg in (("rms<0.1", "unknown metric"), ("c", "not 'ok' or a boolean metric"), ("ok<1", "unknown metric"),
                     ("c<<1", "is not NAME"), ("c<abc", "is not a number"), ("", "outcome must be")):
        with pytest.raises(bj.StudyError, match=msg):
            F.parse_outcome(bad, names, bools)


def test_brackets_from_a_scan():
    """Every change between known neighbours is a resolved bracket; unknown points across a change
    (or at an end) give an unresolved one; invalid points at an end only bound the search."""
    v = np.arange(6.0)
    holds = np.array([[1, 1, 0, 0, 1, 1], [1, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1], [0, 0, 0, 0, 0, 0]], bool)
    status = np.array([[OK] * 6, [OK, UNR, UNR, ESC, ESC, ESC], [OK] * 4 + [UNR] * 2, [INV, INV, ESC, ESC, ESC, INV]])
    known = (status != UNR) & (status != INV)
    cell, cross, lo, hi, hlo, slo, shi, res = F.brackets_from_scan(holds & known, known, status, v)
    got = [(int(c), int(k), float(a), float(b), bool(r)) for c, k, a, b, r in zip(cell, cross, lo, hi, res)]
    assert got == [(0, 0, 1.0, 2.0, True), (0, 1, 3.0, 4.0, True),  # two crossings in cell 0
                   (1, 0, 0.0, 3.0, False),  # the change hides behind two unresolved points
                   (2, 0, 3.0, 5.0, False)]  # unresolved at the end: beyond them is unknown
    assert hlo.tolist() == [True, False, True, True]  # cell 3 (all ESC, invalid at both ends): nothing


def test_a_bracket_never_ends_on_an_invalid_value():
    """Issue 23: theta0 = 0:2 with RK4 scans ok up to 1.25, unresolved at 1.5, invalid from 1.75 (|theta0| <
    pi/2): the unresolved bracket is [1.25, 1.5], ending on the last valid value, not [1.25, 2.0] with an
    invalid end and an invalid midpoint 1.625.  Invalid values only bound the search, on either side or
    inside (no bracket across them)."""
    v = np.linspace(0.0, 2.0, 9)
    status = np.array([[OK] * 6 + [UNR, INV, INV],
                       [INV, INV, UNR, OK, OK, OK, OK, OK, OK],
                       [INV, INV, OK, OK, OK, OK, OK, OK, OK],
                       [OK, OK, OK, INV, ESC, ESC, ESC, OK, OK],
                       [INV] * 9])
    known = (status != UNR) & (status != INV)
    cell, cross, lo, hi, hlo, slo, shi, res = F.brackets_from_scan((status == OK) & known, known, status, v)
    got = [(int(c), int(k), float(a), float(b), bool(r)) for c, k, a, b, r in zip(cell, cross, lo, hi, res)]
    assert got == [(0, 0, 1.25, 1.5, False),  # the unresolved end, not the invalid one
                   (1, 0, 0.5, 0.75, False),  # from the first valid value
                   (3, 0, 1.5, 1.75, True)]  # the change inside the valid part after the invalid point; none across it
    assert slo.tolist() == [OK, UNR, ESC] and shi.tolist() == [UNR, OK, OK]
    assert INV not in slo.tolist() + shi.tolist()


def _fake_frontier(monkeypatch, tmp_path, capsys, statuses, *argv):
    """Run `blfdsc frontier` with rollouts replaced by a table of statuses along the searched value
    (no JAX program), returning (summary lines, dataset)."""
    def fake_run_flat(flat, cfg, devices=None, progress=None):
        vals = next(np.asarray(flat[k]) for k in ("theta0", "k_zeta") if k in argv[1])
        return {"status": np.array([statuses(x) for x in vals], np.int32)}, None

    monkeypatch.setattr(F.R, "run_flat", fake_run_flat)
    out = tmp_path / "fr"
    code = main(["frontier", *argv, "--quiet", "--out", str(out)])
    assert code == 0
    return capsys.readouterr().out.splitlines(), bj.load_frontier(str(out))


def test_the_summary_says_where_invalid_values_bound_the_search(monkeypatch, tmp_path, capsys):
    """docs/guide/frontiers.md promises invalid values inside the range "bound the search and are said so": the cell's
    line says where, also when nothing changes in the valid part (k_zeta = -1:4, or theta0 = 0:2 with the
    stiff scheme, said "the cell: no change" with bounded_by_invalid True)."""
    rk4 = lambda th: OK if th <= 1.25 else UNR if th < np.pi / 2 else INV  # noqa: E731  (the issue's scan)
    lines, ds = _fake_frontier(monkeypatch, tmp_path, capsys, rk4, "--along", "theta0=0:2", "--horizon", "0.1")
    first = ds.isel(crossing=0)
    assert (float(first["frontier_lo"]), float(first["frontier_hi"]), float(first["frontier"])) == (1.25, 1.5, 1.375)
    assert int(first["status_hi"]) == UNR and not bool(first["resolved"]) and bool(ds["bounded_by_invalid"])
    assert lines[-1] == ("  the cell: unresolved theta0 in [1.25, 1.5]; the scan's theta0 >= 1.75 are invalid "
                         "configurations (they bound the search)")
    assert "1 bounded by invalid configurations" in lines[1]

    lines, ds = _fake_frontier(monkeypatch, tmp_path, capsys, lambda k: OK if k > 0 else INV,
                               "--along", "k_zeta=-1:4", "--horizon", "0.1", "--force")
    assert int(ds["n_crossings"]) == 0 and bool(ds["bounded_by_invalid"])
    assert lines[-1] == ("  the cell: no change in k_zeta in [0.25, 4]; the scan's k_zeta <= -0.375 are invalid "
                         "configurations (they bound the search)")

    lines, ds = _fake_frontier(monkeypatch, tmp_path, capsys, lambda k: INV, "--along", "k_zeta=-2:-1",
                               "--horizon", "0.1", "--force")
    assert lines[-1] == "  the cell: no valid k_zeta in the range (every scanned value is an invalid configuration)"


def test_a_real_scan_ending_in_invalid_values(tmp_path, capsys):
    """The issue's RK4 case for real (the 5-lane RK4 program of the unresolved-runs test below): ok up
    to theta0 = 1, unresolved at 1.5 (RK4 at 2.5e-5 s), invalid at 2."""
    out = tmp_path / "th"
    code = main(["frontier", "--along", "theta0=0:2", "--horizon", "0.1", "--scan", "5", "--quiet", "--out", str(out)])
    assert code == 0
    ds = bj.load_frontier(str(out))
    assert ds["scan_status"].values.tolist() == [OK, OK, OK, UNR, INV]
    first = ds.isel(crossing=0)
    assert (float(first["frontier_lo"]), float(first["frontier_hi"])) == (1.0, 1.5) and int(first["status_hi"]) == UNR
    assert capsys.readouterr().out.splitlines()[-1].endswith("the scan's theta0 >= 2 are invalid configurations "
                                                             "(they bound the search)")


@pytest.fixture(scope="module")
def escape_frontier(tmp_path_factory):
    """The filter-escape boundary in k_zeta over 2 s at theta0 = 0 (paper gains), stiff scheme."""
    out = tmp_path_factory.mktemp("frontier") / "kz"
    code = main(["frontier", "--along", "k_zeta=0.5:4", "--set", "theta0=0", "--horizon", "2", "--scheme", "stiff",
                 "--scan", "5", "--quiet", "--out", str(out)])
    assert code == 0
    return out, bj.load_frontier(str(out))


@pytest.mark.slow  # the reference's bisection: ~35 s of Python LSODA rollouts
def test_frontier_matches_the_independent_reference(escape_frontier):
    """The same boundary found by bisection with the NumPy/SciPy reference (LSODA 1e-10, its own
    escape test |e_f| > 10): the two brackets, each at most 1e-3 * max(1, k) wide, must overlap
    (the escape detection thresholds differ, |e_f| 14 or a stalled step vs 10, but the blow-up
    goes from one to the other in far less than 1e-9 s, which moves the boundary by ~1e-9)."""
    _, ds = escape_frontier
    ours = ds.isel(crossing=0)
    lo, hi = float(ours["frontier_lo"]), float(ours["frontier_hi"])
    assert bool(ours["resolved"]) and int(ds["n_crossings"]) == 1 and hi - lo <= 1e-3 * max(1.0, hi)
    assert int(ours["outcome_below"]) == 0 and int(ours["status_lo"]) == ESC and int(ours["status_hi"]) == OK
    r = ref.reference_boundary(dict(ref.PAPER, theta0=0.0), "involute", 2.0, "k_zeta", 0.5, 4.0, tol=1e-3, scan=5,
                               method="LSODA", rtol=1e-10, atol=1e-10)
    assert not r["outcome_lo"] and r["outcome_hi"]
    assert max(lo, r["lo"]) <= min(hi, r["hi"]), (lo, hi, r["lo"], r["hi"])


def test_the_readme_states_the_bracket_the_frontier_finds(escape_frontier):
    """The docs' frontier example (docs/guide/frontiers.md) gives the boundary its command found (scan 9, 8 bisections): this
    run of the same search (scan 5, fewer rollouts) must find an overlapping bracket, each within
    its tolerance (before: the README said "k_ζ ≈ 1.9", outside both)."""
    import re

    readme = open(os.path.join(os.path.dirname(os.path.dirname(__file__)), "docs", "guide", "frontiers.md"),
                  encoding="utf-8").read()
    cmd = "`blfdsc frontier --along k_zeta=0.5:4 --set theta0=0 --horizon 2 --scheme stiff`"
    said = re.search(re.escape(cmd) + r' finds the\s+filter-escape boundary of the paper gains: "boundary k_zeta in '
                     r'\[([0-9.]+), ([0-9.]+)\]" over 2 s', readme)
    assert said, "the docs' frontier example"
    lo, hi = float(said.group(1)), float(said.group(2))
    _, ds = escape_frontier
    ours = ds.isel(crossing=0)
    a, b = float(ours["frontier_lo"]), float(ours["frontier_hi"])
    assert hi - lo <= 1e-3 * max(1.0, hi) and b - a <= 1e-3 * max(1.0, b)
    assert max(lo, a) <= min(hi, b), (lo, hi, a, b)


def test_frontier_resumes_from_its_state(escape_frontier, tmp_path):
    """A finished frontier rerun does no rollout; with frontier.nc gone it is rebuilt from state.npz."""
    out, ds = escape_frontier
    os.remove(out / "frontier.nc")
    code = main(["frontier", "--along", "k_zeta=0.5:4", "--set", "theta0=0", "--horizon", "2", "--scheme", "stiff",
                 "--scan", "5", "--quiet", "--out", str(out)])
    assert code == 0
    rebuilt = bj.load_frontier(str(out))
    assert rebuilt.attrs["rollouts"] == ds.attrs["rollouts"]
    for k in ("frontier", "frontier_lo", "frontier_hi", "resolved", "scan_outcome"):
        np.testing.assert_array_equal(rebuilt[k].values, ds[k].values, err_msg=k)


def test_unresolved_runs_never_make_a_boundary(tmp_path, capsys):
    """RK4 at 1e-4 s is unstable from theta0 ~ 1.1 (the attitude rate K/(I cos^2) dt > 2.785): the
    change from ok to unresolved is an unresolved bracket, not a frontier."""
    out = tmp_path / "th"
    code = main(["frontier", "--along", "theta0=0:1.3", "--horizon", "0.3", "--dt", "1e-4", "--scan", "5", "--quiet",
                 "--out", str(out)])
    assert code == 0 and "unresolved" in capsys.readouterr().out
    ds = bj.load_frontier(str(out)).isel(crossing=0)
    assert not bool(ds["resolved"]) and int(ds["status_hi"]) == UNR
    scan = bj.load_frontier(str(out))["scan_status"].values
    assert scan[0] == OK and scan[-1] == UNR


BAD = [
    (["--along", "k_zeta"], "--along takes NAME=LO:HI"),
    (["--along", "kz=1:2"], "unknown parameter 'kz'"),
    (["--along", "k_zeta=2:1"], "need LO < HI"),
    (["--along", "k_zeta=1:x"], "range must be LO:HI with numbers"),
    (["--along", "k_zeta=1:2", "--tol", "0"], "tol must be in (0, 1)"),
    (["--along", "k_zeta=1:2", "--tol", "-1e-3"], "tol must be in (0, 1)"),  # a negative value, not an option
    (["--along", "k_zeta=1:2", "--scan", "1"], "scan must be an integer >= 2"),
    (["--along", "k_zeta=1:2", "--outcome", "rms<1"], "unknown metric 'rms'"),
    (["--along", "k_zeta=1:2", "--axis", "k_zeta=1:3:3"], "also an axis"),
    (["--along", "K_eta=1:2"], "one value per axis"),
    ([], "give the parameter and its range"),
]


@pytest.mark.parametrize("argv,msg", BAD, ids=[m for _, m in BAD])
def test_bad_frontier_input_one_line_exit_2_nothing_written(tmp_path, capsys, argv, msg):
    out = tmp_path / "o"
    code = main(["frontier", *argv, "--horizon", "0.01", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("blfdsc: error: ") and msg in err[0], err
    assert not out.exists()


def test_python_api_frontier_equals_the_cli(escape_frontier):
    """bj.frontier runs the same search from Python (in a temporary directory unless given one)."""
    _, ds = escape_frontier
    api = bj.frontier("k_zeta", 0.5, 4.0, sets={"theta0": 0.0}, horizon=2.0, scheme="stiff", scan=5)
    for k in ("frontier_lo", "frontier_hi", "resolved", "n_crossings"):
        np.testing.assert_array_equal(api[k].values, ds[k].values, err_msg=k)


def test_a_directory_with_other_files_is_refused(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    for force in ([], ["--force"]):
        code = main(["frontier", "--along", "k_zeta=1:2", "--horizon", "0.01", "--quiet", "--out", str(out), *force])
        assert code == 2 and "notes.txt" in capsys.readouterr().err
    assert (out / "notes.txt").read_text() == "mine" and sorted(os.listdir(out)) == ["notes.txt"]


def test_runs_go_in_padded_chunks_of_one_lane_count(monkeypatch):
    """Every batched run of a frontier has the same lane count, min(chunk, cells x scan) (one
    compiled program for the scan and all bisection iterations, memory bounded), and the pairs'
    results come back in order, the padding dropped."""
    from blfdsc_jax.study.spec import parse_axis

    st = bj.Study(name="t", horizon=0.1)
    st.axes, st.chunk = [parse_axis("theta0", "0:0.3:3")], 4
    fs = F.FrontierSpec(along="k_zeta", lo=1.0, hi=3.0, study=st, outcome="ok", tol=1e-3, scan=3)
    plan = F.plan_frontier(fs)
    assert plan.lanes == 4
    sizes = []

    def fake_run_flat(flat, cfg, devices=None, progress=None):
        sizes.append(len(flat["k_zeta"]))
        code = np.round(10 * flat["k_zeta"] + 100 * flat["theta0"]).astype(np.int32)  # says which pair it was
        return {"status": np.where(code % 2 == 0, OK, ESC)}, None

    monkeypatch.setattr(F.R, "run_flat", fake_run_flat)
    cells, values = np.array([0, 0, 1, 2, 2, 1, 0, 2, 1]), np.linspace(1.0, 3.0, 9)
    holds, known, status = F._run(fs, plan, cells, values, None, None)
    assert sizes == [4, 4, 4] and len(status) == 9 and known.all()
    code = np.round(10 * values + 100 * np.array([0.0, 0.15, 0.3])[cells]).astype(int)
    np.testing.assert_array_equal(status, np.where(code % 2 == 0, OK, ESC))
    np.testing.assert_array_equal(holds, code % 2 == 0)


def test_outcome_segments_place_each_change_at_its_bracket():
    """Where a cell's outcome holds along the searched parameter, from its scan and brackets: a change
    between known points at the bracket's midpoint, an unresolved bracket the bisection stopped in
    as an unresolved piece, a change to an unresolved or invalid point half-way (as heatmap cells)."""
    from blfdsc_jax.study.frontier_plots import outcome_segments

    v = np.arange(7.0)
    outcome = [0, 1, 1, -1, 0, 1, -1]
    status = [ESC, OK, OK, UNR, ESC, OK, INV]
    lo, hi, res = [0.4, 2.0, 4.25, np.nan], [0.5, 4.0, 4.5, np.nan], [True, False, False, False]
    assert outcome_segments(v, outcome, status, lo, hi, res) == [
        (0.0, 0.45, "fails"), (0.45, 2.5, "holds"), (2.5, 3.5, "unresolved"), (3.5, 4.25, "fails"),
        (4.25, 4.5, "unresolved"), (4.5, 5.5, "holds"), (5.5, 6.0, "invalid")]


def test_a_window_is_drawn_with_every_crossing_and_the_side_where_it_holds(monkeypatch, tmp_path, capsys,
                                                                           drawn_figures):
    """Issue 23: a frontier whose cells cross twice (studies/robustness_frontier: a plant-mass window) was
    drawn with its first crossing only, as a heatmap over an axis that changes nothing.  Every crossing
    is marked, pointing to the side where the outcome holds, over the outcome itself (no JAX program:
    the rollouts are a table, ok in a window of theta0 that depends on k_zeta only)."""
    from blfdsc_jax.study import canvas

    def window(flat, cfg, devices=None, progress=None):
        th, kz = np.asarray(flat["theta0"]), np.asarray(flat["k_zeta"])
        return {"status": np.where((th > 0.1 * kz) & (th < 0.9), OK, ESC).astype(np.int32)}, None

    monkeypatch.setattr(F.R, "run_flat", window)
    out = tmp_path / "w"
    assert main(["frontier", "--along", "theta0=0:1.4", "--axis", "k_zeta=1:3:3", "--axis", "A_eta=10,50",
                 "--horizon", "0.1", "--quiet", "--out", str(out)]) == 0
    ds = bj.load_frontier(str(out))
    assert (ds["n_crossings"].values == 2).all() and ds["resolved"].values[..., :2].all()
    fig = drawn_figures[-1]
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 2  # one per A_eta (the shorter axis), k_zeta across
    mids = ds["frontier"].transpose("A_eta", "k_zeta", "crossing").values
    for p, ax in enumerate(panels):
        marks = {m: sorted((float(line.get_xdata()[0]), round(float(line.get_ydata()[0]), 9)) for line in ax.lines
                           if line.get_marker() == m) for m in ("^", "v")}
        # the lower crossing: ok holds above it (^); the upper one: below it (v); every cell, both
        assert marks["^"] == [(k, round(float(mids[p, i, 0]), 9)) for i, k in enumerate((1.0, 2.0, 3.0))]
        assert marks["v"] == [(k, round(float(mids[p, i, 1]), 9)) for i, k in enumerate((1.0, 2.0, 3.0))]
        assert ax.get_ylim() == (0.0, 1.4) and ax.get_xlabel() == canvas.label("k_zeta")
    assert panels[0].get_ylabel() == canvas.label("theta0")
    assert [ax.get_title() for ax in panels] == [canvas.value_label("A_eta", a) for a in (10.0, 50.0)]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["'ok' holds", "'ok' fails", "crossing (its bracket): 'ok' holds above it",
                      "crossing (its bracket): 'ok' holds below it"]
    title = " ".join(fig.get_suptitle().split())
    assert r"where 'ok' holds along the initial pitch $\theta(0)$, every crossing marked" in title
    assert (out / "plots" / "frontier.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sampled_probability_agrees_with_the_frontier(escape_frontier, tmp_path, capsys):
    """A known answer for a Monte-Carlo design: with k_zeta ~ uniform(0.5, 4) (theta0 = 0, 2 s, stiff
    scheme, chunks of 5 lanes: the frontier's own program), the run is ok exactly above the filter-
    escape boundary k* the frontier located, so P(ok) = (4 - k*)/3.5.  Every sample must fall on its
    side of the bracket, and the Clopper-Pearson interval must hold the true probability."""
    import json

    _, ds = escape_frontier
    first = ds.isel(crossing=0)
    lo, hi = float(first["frontier_lo"]), float(first["frontier_hi"])
    out = tmp_path / "mc"
    code = main(["sweep", "--sample", "k_zeta=uniform:0.5:4", "--set", "theta0=0", "--horizon", "2", "--scheme",
                 "stiff", "--samples", "16", "--seed", "5", "--chunk", "5", "--quiet", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    res = bj.load_results(str(out))
    k, status = res["k_zeta"].values, res["status"].values
    assert np.all(status[k > hi] == OK) and np.all(status[k < lo] == ESC)
    assert not np.any((k >= lo) & (k <= hi))  # no sample inside the (1e-3 wide) bracket: every one is decided
    cell = json.loads((out / "summary.json").read_text())["cells"][0]
    ok = cell["status"]["ok"]
    assert ok["of"] == 16 and ok["count"] == int((k > hi).sum())
    p_lo, p_hi = (4 - hi) / 3.5, (4 - lo) / 3.5  # the true P(ok), to the bracket's width
    assert ok["ci95"][0] <= p_lo and p_hi <= ok["ci95"][1], (ok, p_lo, p_hi)
    capsys.readouterr()
