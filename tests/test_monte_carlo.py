"""Monte-Carlo designs: the sample generator, Clopper-Pearson intervals, Sobol indices on an
analytic function, sampled sweeps end to end (dataset, summary, resume, identity, figures, bad input).

The sweeps here run the RK4 program of tests/test_sweep.py (fixed 2.5e-5 s, chunks of 3 lanes,
0.02 s): the numbers are not the point, the bookkeeping is.  The known-answer case against a
frontier is in tests/test_frontier.py, beside the frontier it reuses.
"""

import json
import os

import numpy as np
import pytest
import xarray as xr

import blfdsc_jax as bj
from blfdsc_jax.cli import main
from blfdsc_jax.sim.config import STATUS
from blfdsc_jax.sim.rollout import BARRIER_RULE
from blfdsc_jax.study import probability as PR
from blfdsc_jax.study import sampling as SM
from blfdsc_jax.study import sobol as SB

FAST = ["--horizon", "0.02", "--chunk", "3", "--quiet"]  # test_sweep.py's compiled program


# ----------------------------------------------------------------------------- the generator

DISTS = {"plant_mass": "uniform:0.374:0.562", "force_y": "normal:0:0.5", "theta0": "normal:0.6:0.4:0:1.4",
         "tau1": "loguniform:1e-5:1e-3"}


def _spec(method, n=256, seed=7, indices=()):
    return SM.SampleSpec(params={k: SM.parse_distribution(k, v) for k, v in DISTS.items()}, n=n, method=method,
                         seed=seed, indices=indices)


@pytest.mark.parametrize("method", SM.METHODS)
def test_samples_lie_in_their_support_follow_their_distribution_and_repeat(method):
    sp = _spec(method)
    d = sp.design()
    for name, dist in sp.params.items():
        v = d.values[name]
        lo, hi = dist.support
        assert v.shape == (256,) and np.all(np.isfinite(v)) and np.all((v >= lo) & (v <= hi)), name
        # each value is its distribution's quantile of its unit-cube coordinate (scipy's cdf inverts it)
        j = list(sp.params).index(name)
        np.testing.assert_allclose(dist.scipy().cdf(v), np.clip(d.unit[:, j], SM.U_EDGE, 1 - SM.U_EDGE),
                                   rtol=0, atol=1e-12, err_msg=name)
    again = _spec(method).design()  # a new spec, nothing cached: the same seed gives the same points
    for name in sp.params:
        np.testing.assert_array_equal(again.values[name], d.values[name])
    other = _spec(method, seed=8).design()
    assert not np.array_equal(other.values["plant_mass"], d.values["plant_mass"])
    if method != "random":  # Sobol (n = 2^8) and LHS: exactly one point in each 1/n stratum of each coordinate
        for j in range(len(sp.params)):
            assert sorted(np.floor(d.unit[:, j] * 256).astype(int)) == list(range(256))


def test_the_saltelli_design_is_a_b_and_each_ab_i():
    sp = _spec("sobol", n=64, indices=("success",))
    d = sp.design()
    names = list(sp.params)
    assert d.unit.shape == (64 * (len(names) + 2), len(names)) and sp.size == 64 * 6
    a, b = d.unit[d.block == "A"], d.unit[d.block == "B"]
    assert not np.array_equal(a, b)  # A and B: the two halves of one 2d-dimensional design
    for i, name in enumerate(names):
        ab = d.unit[d.block == f"AB:{name}"]
        np.testing.assert_array_equal(ab[:, i], b[:, i])
        np.testing.assert_array_equal(np.delete(ab, i, axis=1), np.delete(a, i, axis=1))


# ----------------------------------------------------------------------------- Clopper-Pearson


@pytest.mark.parametrize("k,n", [(474, 1024), (0, 10), (10, 10), (1, 2), (3, 17), (1000, 1000), (0, 1), (50, 2048)])
def test_clopper_pearson_against_scipys_exact_binomial_interval(k, n):
    from scipy.stats import binomtest

    want = binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    lo, hi = PR.clopper_pearson(k, n)
    assert abs(lo - want.low) < 1e-12 and abs(hi - want.high) < 1e-12


def test_clopper_pearson_known_values():
    # k = 0: the upper end solves (1 - p)^n = alpha/2; k = n: the lower end p^n = alpha/2
    assert PR.clopper_pearson(0, 10) == (0.0, pytest.approx(1 - 0.025 ** 0.1, abs=1e-14))
    assert PR.clopper_pearson(10, 10) == (pytest.approx(0.025 ** 0.1, abs=1e-14), 1.0)
    lo, hi = PR.clopper_pearson(474, 1024)  # the example
    assert (round(lo, 3), round(hi, 3)) == (0.432, 0.494)
    assert all(np.isnan(PR.clopper_pearson(0, 0)))
    with pytest.raises(ValueError):
        PR.clopper_pearson(5, 4)


# ----------------------------------------------------------------------------- Sobol indices

ISHIGAMI_A, ISHIGAMI_B = 7.0, 0.1


def _ishigami(x):
    return np.sin(x[..., 0]) + ISHIGAMI_A * np.sin(x[..., 1]) ** 2 + ISHIGAMI_B * x[..., 2] ** 4 * np.sin(x[..., 0])


def _ishigami_indices():
    """The analytic indices of the Ishigami function on [-pi, pi]^3 (Sobol' and Levitan 1999)."""
    a, b, pi = ISHIGAMI_A, ISHIGAMI_B, np.pi
    v = a ** 2 / 8 + b * pi ** 4 / 5 + b ** 2 * pi ** 8 / 18 + 0.5
    v1, v2, v13 = 0.5 * (1 + b * pi ** 4 / 5) ** 2, a ** 2 / 8, b ** 2 * pi ** 8 * (1 / 18 - 1 / 50)
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


def test_sobol_indices_of_the_ishigami_function():
    """The design of a sampled study (three uniform parameters, Saltelli, n = 1024) on the Ishigami
    function: every analytic index inside its 95 % bootstrap interval and within 0.05 of the estimate
    (the intervals' half-widths at this n are 0.03-0.07); and the estimator is scipy's."""
    from scipy.stats import sobol_indices

    names = ["x1", "x2", "x3"]
    sp = SM.SampleSpec(params={k: SM.parse_distribution("theta0", f"uniform:{-np.pi}:{np.pi}") for k in names},
                       n=1024, method="sobol", seed=11, indices=("success",))
    d = sp.design()
    x = np.stack([d.values[k] for k in names], axis=-1)
    y = _ishigami(x)
    res = SB.design_indices(y, d.block, names, seed=11)
    first, total = _ishigami_indices()
    assert res["n_used"] == 1024 and res["dropped"] == 0
    for i, k in enumerate(names):
        for key, want in (("first_order", first[i]), ("total_order", total[i])):
            e = res[key][k]
            assert e["ci95"][0] <= want <= e["ci95"][1], (key, k, e, want)
            assert abs(e["value"] - want) < 0.05, (key, k, e, want)
    ref = sobol_indices(func={"f_A": y[d.block == "A"][None], "f_B": y[d.block == "B"][None],
                              "f_AB": np.stack([y[d.block == f"AB:{k}"] for k in names])[:, None]}, n=1024)
    for key, theirs in (("first_order", ref.first_order), ("total_order", ref.total_order)):
        np.testing.assert_allclose([res[key][k]["value"] for k in names], np.ravel(theirs), rtol=0, atol=1e-12)
    again = SB.design_indices(y, d.block, names, seed=11)  # seeded bootstrap: the same intervals
    assert again == res


def test_sobol_rows_without_output_are_dropped_and_a_constant_has_no_indices():
    rng = np.random.default_rng(0)
    f_a, f_b, f_ab = rng.random(64), rng.random(64), rng.random((2, 64))
    f_ab[1, 5] = np.nan  # an undecided run in AB_2: row 5 goes from A, B and every AB_i
    f_a[9] = np.nan
    res = SB.indices(f_a, f_b, f_ab, ["p", "q"], n_resamples=99)
    assert res["n_used"] == 62 and res["dropped"] == 2
    keep = np.ones(64, bool)
    keep[[5, 9]] = False
    s, st = SB.saltelli_2010(f_a[keep], f_b[keep], f_ab[:, keep])
    assert res["first_order"]["q"]["value"] == pytest.approx(s[1], abs=1e-15)
    const = SB.indices(np.ones(8), np.ones(8), np.ones((2, 8)), ["p", "q"])
    assert const["first_order"]["p"]["value"] is None and "constant" in const["note"]
    # a parameter with no effect (f(AB_p) = f(A)) and one carrying everything (f(AB_q) = f(B))
    none = SB.indices(f_b, f_a[::-1], np.stack([f_b, f_a[::-1]]), ["p", "q"], n_resamples=99)
    for key in ("first_order", "total_order"):
        assert none[key]["p"] == {"value": 0.0, "ci95": [0.0, 0.0]}  # every resample 0: the interval is [0, 0]


# ----------------------------------------------------------------------------- sampled sweeps


def _sweep(capsys, out, *argv):
    code = main(["sweep", *argv, *FAST, "--out", str(out)])
    o, e = capsys.readouterr()
    return code, o, e


# theta0 on [-1.5, 1.5] with LHS: the first of 6 strata, [-1.5, -1), always holds a point, and every
# theta0 < theta_d(0) - k_theta = 0.62 - 1.3 breaks |e_theta(0)| < k_theta (an invalid sample)
SAMPLED = ["--axis", "k_zeta=4,7", "--sample", "theta0=uniform:-1.5:1.5", "--sample", "plant_mass=normal:0.468:0.03",
           "--samples", "6", "--sample-method", "lhs", "--seed", "3"]


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "grid"
    assert main(["sweep", *SAMPLED, *FAST, "--out", str(out)]) == 0
    return out


def test_a_sampled_grid_has_a_sample_dimension_with_the_same_points_in_every_cell(sampled):
    ds = bj.load_results(str(sampled))
    assert ds["status"].dims == ("k_zeta", "sample") and ds.sizes["sample"] == 6
    for name in ("theta0", "plant_mass"):
        assert ds[name].dims == ("sample",) and ds[name].attrs["distribution"] and ds[name].attrs["units"]
    assert ds.attrs["sample_method"] == "lhs" and int(ds.attrs["sample_seed"]) == 3 and int(ds.attrs["sample_n"]) == 6
    assert json.loads(ds.attrs["sample_distributions"])["plant_mass"] == {"kind": "normal", "mean": 0.468, "std": 0.03}
    assert "theta0" not in json.loads(ds.attrs["fixed_parameters"])
    # the points are the design's (the same seed: the same points), and a run is a direct rollout of its values
    design = SM.SampleSpec(params={"theta0": SM.parse_distribution("theta0", "uniform:-1.5:1.5"),
                                   "plant_mass": SM.parse_distribution("plant_mass", "normal:0.468:0.03")},
                           n=6, method="lhs", seed=3).design()
    np.testing.assert_array_equal(ds["theta0"].values, design.values["theta0"])
    j = int(np.argmax(ds["theta0"].values))
    one = bj.rollout({"k_zeta": 7.0, "theta0": float(ds["theta0"][j]), "plant_mass": float(ds["plant_mass"][j])},
                     horizon=0.02)
    assert float(ds["max_abs_pitch"].sel(k_zeta=7.0).isel(sample=j)) == float(one["max_abs_pitch"])
    # |e_theta(0)| < k_theta is checked per sample: the low theta0 are invalid with the barrier rule
    bad = ds["theta0"].values < 0.62 - 1.3
    assert bad.any() and not bad.all()
    assert np.all(ds["status"].values[:, bad] == STATUS.index("invalid_config"))
    assert np.all(ds["invalid_reason"].values[:, bad] == BARRIER_RULE)


def test_the_summary_counts_each_cell_with_exact_intervals_and_undecided_runs_apart(sampled, capsys):
    summary = json.loads((sampled / "summary.json").read_text())
    ds = bj.load_results(str(sampled))
    assert json.loads(ds.attrs["summary"]) == summary  # the same summary in the dataset
    assert summary["interval"].startswith("Clopper-Pearson") and summary["axes"] == {"k_zeta": [4.0, 7.0]}
    assert [c["at"] for c in summary["cells"]] == [{"k_zeta": 4.0}, {"k_zeta": 7.0}]
    for cell, kz in zip(summary["cells"], (4.0, 7.0)):
        status = ds["status"].sel(k_zeta=kz).values
        n_inv = int((status == STATUS.index("invalid_config")).sum())
        n_unr = int((status == STATUS.index("numerically_unresolved")).sum())
        assert (cell["n"], cell["invalid"], cell["unresolved"], cell["decided"]) == (6, n_inv, n_unr, 6 - n_inv - n_unr)
        ok = cell["status"]["ok"]
        assert ok["of"] == cell["decided"] and ok["count"] == int((status == 0).sum())
        assert ok["ci95"] == list(PR.clopper_pearson(ok["count"], ok["of"]))
        assert cell["status"]["invalid_config"]["of"] == 6  # counted apart, over all samples
        held = ds["blf_held"].sel(k_zeta=kz).values
        assert cell["metrics"]["blf_held"]["count"] == int(held.sum()) and cell["metrics"]["blf_held"]["of"] == ok["of"]
        assert {"blf_held", "pitch_held", "conditions_hold", "numerically_resolved"} <= set(cell["metrics"])
        assert cell["invalid_reasons"] == {BARRIER_RULE: n_inv}


def test_undecided_runs_are_never_successes_or_failures():
    """A cell of 10 runs: 6 ok, 1 breach, 2 unresolved, 1 invalid (a dataset made by hand)."""
    codes = [0, 0, 0, 0, 0, 0, STATUS.index("barrier_breached")] + [STATUS.index("numerically_unresolved")] * 2 \
        + [STATUS.index("invalid_config")]
    held = np.array([1, 1, 1, 1, 1, 1, 0, 0, 0, 0], bool)  # an unresolved run's booleans carry no verdict
    ds = xr.Dataset({"status": ("sample", np.array(codes, np.int32)), "blf_held": ("sample", held),
                     "invalid_reason": ("sample", np.array([""] * 9 + ["k_theta must be > 0"]))})
    cell = PR.cell_summary(ds, np.ones(10, bool))
    assert (cell["decided"], cell["unresolved"], cell["invalid"]) == (7, 2, 1)
    assert cell["status"]["ok"]["count"] == 6 and cell["status"]["ok"]["of"] == 7
    assert cell["status"]["barrier_breached"]["count"] == 1 and cell["status"]["barrier_breached"]["of"] == 7
    assert cell["status"]["numerically_unresolved"] == PR.proportion(2, 10)
    b = cell["metrics"]["blf_held"]
    assert (b["count"], b["of"]) == (6, 7)
    assert b["ci95_unresolved_either_way"] == [PR.clopper_pearson(6, 9)[0], PR.clopper_pearson(8, 9)[1]]
    assert cell["status"]["ok"]["ci95_unresolved_either_way"] == b["ci95_unresolved_either_way"]
    assert "P(ok) in [0.2993, 0.9972] whichever way the unresolved went" in PR.headline(cell)


def test_a_sampled_sweep_resumes_and_refuses_another_design(sampled, tmp_path, capsys):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(sampled, out)
    os.remove(out / "chunks" / "chunk_00001.npz")
    with open(out / "chunks" / "chunk_00002.npz", "r+b") as fh:  # a damaged chunk: recomputed, with a warning
        fh.seek(200)
        fh.write(b"garbage")
    code, o, e = _sweep(capsys, out, *SAMPLED)
    assert code == 0 and "chunk 3/4" in e and "recomputing it" in e
    xr.testing.assert_identical(bj.load_results(str(out)), bj.load_results(str(sampled)))
    assert (out / "summary.json").read_text() == (sampled / "summary.json").read_text()
    for argv, differs in ((["--seed", "4"], "sample.seed 3 there, 4 here"),
                          (["--samples", "7"], "sample.n 6 there, 7 here")):
        code, o, e = _sweep(capsys, out, *SAMPLED, *argv)
        assert code == 2 and "holds a different study" in e and differs in e, e
    code, o, e = _sweep(capsys, out, *SAMPLED, "--seed", "4", "--force")  # --force replaces it
    assert code == 0 and int(bj.load_results(str(out)).attrs["sample_seed"]) == 4


def test_the_closing_summary_gives_the_intervals(tmp_path, capsys):
    code, o, e = _sweep(capsys, tmp_path / "o", "--sample", "theta0=uniform:0:1.2", "--samples", "4")
    assert code == 0
    lines = o.splitlines()
    assert lines[0].startswith("wrote ") and "summary.json" in lines[0]
    assert lines[1].startswith("probabilities: Clopper-Pearson (exact binomial) 95 % intervals")
    assert lines[2] == "  " + PR.headline(json.loads((tmp_path / "o" / "summary.json").read_text())["cells"][0])
    assert "P(ok) 1.0000 [0.3976, 1.0000]" in lines[2]  # 4 of 4: the exact interval's lower end 0.025^(1/4)
    assert sorted(os.listdir(tmp_path / "o" / "plots")) == ["ecdf_barrier_ratio.png", "ecdf_max_abs_pitch.png",
                                                           "ecdf_rms_position_error.png",
                                                           "scatter_rms_position_error_vs_theta0.png"]


def test_a_saltelli_design_reports_indices_and_draws_them(tmp_path, capsys):
    out = tmp_path / "s"
    code, o, e = _sweep(capsys, out, "--sample", "theta0=uniform:0:1.2", "--sample", "plant_mass=uniform:0.45:0.49",
                        "--samples", "8", "--indices")
    assert code == 0 and "Sobol indices of rms_position_error" in o
    ds = bj.load_results(str(out))
    assert ds.sizes["sample"] == 32 and list(np.unique(ds["sample_block"].values)) == ["A", "AB:plant_mass",
                                                                                       "AB:theta0", "B"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == 16 and summary["counted"].startswith("the A and B points")
    ind = summary["cells"][0]["indices"]
    assert set(ind) == set(SM.DEFAULT_TARGETS) and set(ind["max_abs_pitch"]["total_order"]) == {"theta0", "plant_mass"}
    assert ind["success"]["first_order"]["theta0"]["value"] is None  # every run ok: nothing to share out
    # over 0.02 s max |theta| is set by the initial pitch: swapping theta0 (AB_theta0) moves it, swapping the
    # plant mass by up to 4 % (AB_plant_mass) hardly does (measured: 7e-9 against 0.38; with 8 rows the
    # estimates themselves are rough, so only their order is asserted)
    total = ind["max_abs_pitch"]["total_order"]
    assert total["theta0"]["value"] > 1e3 * abs(total["plant_mass"]["value"]), total
    assert "sobol_max_abs_pitch.png" in os.listdir(out / "plots")
    for argv in (["--kind", "sobol", "--metric", "max_abs_pitch", "--out", str(tmp_path / "b.png")],
                 ["--kind", "scatter", "--out", str(tmp_path / "s.svg")],
                 ["--kind", "ecdf", "--metric", "filter_error", "--out", str(tmp_path / "e.pdf")]):
        assert main(["plot", str(out), *argv]) == 0
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG" and (tmp_path / "e.pdf").read_bytes()[:4] == b"%PDF"
    capsys.readouterr()


PLOT_BAD = [
    (["--kind", "scatter", "--x", "mass"], "--x: 'mass' is not a sampled parameter"),
    (["--kind", "scatter", "--x", "theta0", "--y", "theta0"], "--y: must be another sampled parameter"),
    (["--kind", "scatter"], "--at: give every grid axis (k_zeta) a value"),
    (["--kind", "ecdf"], "--kind ecdf: give the metric"),
    (["--kind", "hist", "--metric", "status_x"], "--metric: 'status_x' is not a number metric"),
    (["--kind", "sobol", "--at", "k_zeta=4"], "the results hold no Sobol indices"),
    (["--kind", "probability", "--reduce", "mean"], "--reduce: does not apply"),
    (["--kind", "sobolx"], "invalid choice"),
]


@pytest.mark.parametrize("argv,msg", PLOT_BAD, ids=[m for _, m in PLOT_BAD])
def test_bad_plot_requests_of_a_sampled_study(sampled, tmp_path, capsys, argv, msg):
    out = tmp_path / "p" / "f.png"
    code = main(["plot", str(sampled), *argv, "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "p").exists()


def test_the_sampled_plots_look_at_the_right_cell(sampled, tmp_path, capsys):
    assert main(["plot", str(sampled), "--kind", "scatter", "--at", "k_zeta=7", "--out", str(tmp_path / "a.png")]) == 0
    assert main(["plot", str(sampled), "--kind", "probability", "--out", str(tmp_path / "p.png")]) == 0
    assert main(["plot", str(sampled), "--x", "k_zeta", "--metric", "blf_held", "--reduce", "mean",
                 "--out", str(tmp_path / "h.png")]) == 0  # a heatmap of the grid, the samples reduced
    capsys.readouterr()


BAD = [
    (["--sample", "plant_mass=uniform:0.5:0.3"], "sample plant_mass: reversed or empty bounds"),
    (["--sample", "force_y=normal:0:0"], "sample force_y: normal needs STD > 0"),
    (["--sample", "force_y=normal:0:-1"], "sample force_y: normal needs STD > 0"),
    (["--sample", "force_y=gauss:0:1"], "sample force_y: unknown distribution 'gauss'"),
    (["--sample", "force_y=normal:0:1:2:1"], "reversed or empty truncation bounds"),
    (["--sample", "force_y=normal:0:1:40:50"], "keeps no probability"),
    (["--sample", "force_y=normal:0:1:2"], "normal takes MEAN:STD or MEAN:STD:LO:HI"),
    (["--sample", "tau1=loguniform:0:1"], "loguniform needs LO > 0"),
    (["--sample", "tau1=uniform:0:x"], "sample tau1: 'x' is not a number"),
    (["--sample", "tau1=uniform:0:inf"], "is not a finite number"),
    (["--sample", "bogus=uniform:0:1"], "unknown sampled parameter 'bogus'"),
    (["--sample", "theta0"], "--sample takes NAME=DIST"),
    (["--sample", "theta0=uniform:0:1", "--axis", "theta0=0,1"], "theta0 is given both as --sample and as --axis"),
    (["--sample", "theta0=uniform:0:1", "--set", "theta0=1"], "theta0 is given both as --sample and as --axis or --set"),
    (["--sample", "theta0=uniform:0:1", "--sample", "theta0=uniform:0:2"], "--sample theta0 is given twice"),
    (["--sample", "theta0=uniform:0:1", "--samples", "1000"], "sample n: scrambled Sobol points keep their balance "
                                                               "only for a power of 2, got 1000 (use 512 or 1024"),
    (["--sample", "theta0=uniform:0:1", "--samples", "0"], "samples must be an integer >= 1"),
    (["--sample", "theta0=uniform:0:1", "--samples", "2.5"], "samples must be an integer >= 1"),
    (["--sample", "theta0=uniform:0:1", "--seed", "-1"], "seed must be an integer >= 0"),
    (["--sample", "theta0=uniform:0:1", "--sample-method", "halton"], "sample-method must be one of sobol, lhs"),
    (["--sample", "theta0=uniform:0:1", "--indices", "--samples", "1", "--sample-method", "lhs"],
     "the Sobol indices need n >= 2"),
    (["--samples", "16"], "--samples: the study samples no parameter"),
    (["--axis", "k_zeta=1,2", "--seed", "3"], "--seed: the study samples no parameter"),
    (["--sample", "theta0=uniform:2:3"], "all 1024 cells of the study are invalid: theta0 must satisfy"),
]


@pytest.mark.parametrize("argv,msg", BAD, ids=[m for _, m in BAD])
def test_bad_sample_specs_one_line_exit_2_nothing_written(tmp_path, capsys, argv, msg):
    out = tmp_path / "o"
    code = main(["sweep", *argv, "--horizon", "0.01", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("blfdsc: error: ") and msg in err[0], err
    assert not out.exists()


TOML_BAD = [
    ('[sample]\nn = 8\nmethod = "lhs"\nbogus = 1\n[sample.params]\ntheta0 = "uniform:0:1"\n', "unknown sample key 'bogus'"),
    ('[sample]\nn = 8\nmethod = "lhs"\n', "sample: no parameter is sampled"),
    ('[sample.params]\ntheta0 = { uniform = [0.0, 1.0], normal = [0.0, 1.0] }\n', "give exactly one distribution"),
    ('[sample.params]\ntheta0 = { uniform = 1.0 }\n', "uniform takes a list of numbers"),
    ('[sample.params]\ntheta0 = { uniform = [0.0, 1.0], lo = 0.1, hi = 0.5 }\n', "lo and hi truncate a normal"),
    ('[sample.params]\ntheta0 = 3\n', "is not a distribution"),
    ('[sample]\nindices = ["rms_err"]\n[sample.params]\ntheta0 = "uniform:0:1"\n', "'rms_err' is not \"success\""),
    ('[axes]\ntheta0 = "0:1:3"\n[sample.params]\ntheta0 = "uniform:0:1"\n', "sample theta0: is also an axis"),
    ('[set]\ntheta0 = 0.5\n[sample.params]\ntheta0 = "uniform:0:1"\n', "sample theta0: is also fixed in [set]"),
    ('[sample]\nn = true\n[sample.params]\ntheta0 = "uniform:0:1"\n', "sample n must be an integer >= 1"),
    ('[frontier]\nalong = "k_zeta"\nrange = "1:2"\n[sample.params]\ntheta0 = "uniform:0:1"\n', None),
]


@pytest.mark.parametrize("text,msg", TOML_BAD, ids=[m or "frontier" for _, m in TOML_BAD])
def test_bad_sample_tables(tmp_path, capsys, text, msg):
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = tmp_path / "o"
    cmd = ["sweep", str(path)] if msg else ["frontier", str(path)]
    code = main([*cmd, "--horizon", "0.01", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    msg = msg or "sample: a frontier searches along one parameter over a grid, not over sampled points"
    assert code == 2 and len(err) == 1 and msg in err[0], err
    assert not out.exists()


def test_command_line_options_override_the_files_samples(tmp_path):
    """--axis or --set NAME takes NAME off the file's sampled parameters (all of them: a grid study);
    --sample NAME takes it off the file's axes and [set], and replaces its distribution."""
    from blfdsc_jax.cli import build_parser
    from blfdsc_jax.cli.sampling import apply_sample_args
    from blfdsc_jax.cli.sweep import build_study

    path = tmp_path / "s.toml"
    path.write_text('[set]\nk_zeta = 8.0\n[axes]\nA_eta = "40,60"\n[sample]\nn = 8\n[sample.params]\n'
                    'theta0 = "uniform:0:1"\nplant_mass = "uniform:0.4:0.5"\n')

    def study(*argv):
        args = build_parser().parse_args(["sweep", str(path), *argv])
        return apply_sample_args(build_study(args), args)

    st = study("--axis", "theta0=0,0.6")
    assert list(st.sample.params) == ["plant_mass"] and [a.name for a in st.axes] == ["A_eta", "theta0"]
    st = study("--axis", "theta0=0,0.6", "--set", "plant_mass=0.45")
    assert st.sample is None and st.sets["plant_mass"] == 0.45
    st = study("--sample", "A_eta=uniform:30:70", "--sample", "k_zeta=loguniform:5:20", "--sample",
               "theta0=uniform:0:0.5", "--samples", "16")
    assert [a.name for a in st.axes] == [] and "k_zeta" not in st.sets and st.sample.n == 16
    assert st.sample.params["theta0"].b == 0.5 and list(st.sample.params) == ["theta0", "plant_mass", "A_eta",
                                                                                "k_zeta"]


def test_study_table_form_equals_the_cli_form():
    from blfdsc_jax.study import spec as S

    st = S.study_from_dict({"sample": {"n": 16, "seed": 2, "params": {
        "theta0": {"normal": [0.6, 0.3], "lo": 0.0, "hi": 1.4}, "force_y": {"normal": [0.0, 0.5, -1.5, 1.5]},
        "tau1": {"loguniform": [1e-5, 1e-3]}}}})
    assert st.sample.params["theta0"] == SM.parse_distribution("theta0", "normal:0.6:0.3:0:1.4")
    assert st.sample.params["force_y"] == SM.parse_distribution("force_y", "normal:0:0.5:-1.5:1.5")
    assert st.sample.params["tau1"].text == "loguniform:1e-05:0.001"
    assert st.shape == (16,) and st.n_cells == 16 and st.label == "Monte-Carlo over theta0, force_y, tau1"
    cfg = st.config_json()["sample"]
    assert cfg["seed"] == 2 and len(cfg["values_sha256"]) == 64
