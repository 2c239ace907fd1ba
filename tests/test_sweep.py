"""Sweeps end to end: CLI on a 3x3 grid, the dataset, heatmaps, resume after kill -9, bad input."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr

import blfdsc_jax as bj
from blfdsc_jax.study import spec as S
from blfdsc_jax.cli import main

AXES = ["--axis", "k_zeta=4:10:3", "--axis", "theta0=0,0.6,1.2"]
FAST = ["--horizon", "0.02", "--chunk", "3", "--quiet"]
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def sweep_cli(capsys, out, *extra):
    code = main(["sweep", *AXES, *FAST, "--out", str(out), *extra])
    o, e = capsys.readouterr()
    return code, o, e


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "full"
    assert main(["sweep", *AXES, *FAST, "--out", str(out)]) == 0
    return out


def test_sweep_dataset_dims_coords_variables(uninterrupted):
    ds = bj.load_results(str(uninterrupted))
    assert list(ds["status"].dims) == ["k_zeta", "theta0"]
    np.testing.assert_allclose(ds["k_zeta"].values, [4.0, 7.0, 10.0])
    np.testing.assert_allclose(ds["theta0"].values, [0.0, 0.6, 1.2])
    for v in ("c", "S_x", "S_y", "L_z", "rho", "k_theta_star", "cond16", "cond17", "eq19_residual", "delta_bar",
              "delta_hat", "alpha_hat", "beta", "k_req", "k_req_hat", "conditions_margin", "conditions_hold",
              "k_zeta1", "k_zeta2", "k_zeta3", "k_zeta4", "binding", "blf_held", "pitch_held", "eps1", "eps2",
              "filter_error", "numerically_resolved", "config_valid", "final_position_error", "invalid_reason"):
        assert v in ds.data_vars, v
    assert ds["final_zeta"].dims == ("k_zeta", "theta0", "xyz")
    cfg = json.loads(ds.attrs["study"])
    assert [a["name"] for a in cfg["axes"]] == ["k_zeta", "theta0"]
    for key in ("package_version", "jax_version", "dt", "dtype", "device"):
        assert key in ds.attrs
    assert ds.attrs["dtype"] == "float64"
    # the cell (k_zeta=7, theta0=1.2) equals a direct rollout of that cell
    one = bj.rollout({"k_zeta": 7.0, "theta0": 1.2}, horizon=0.02)
    assert float(ds["max_abs_pitch"].sel(k_zeta=7.0, theta0=1.2)) == float(one["max_abs_pitch"])


def test_sweep_writes_readable_heatmaps(uninterrupted):
    names = set(os.listdir(uninterrupted / "heatmaps"))
    for m in ("conditions_margin", "conditions_margin_hat", "blf_held", "pitch_held", "rms_position_error",
              "filter_error", "k_theta_margin", "status"):
        assert f"{m}.png" in names
        with open(uninterrupted / "heatmaps" / f"{m}.png", "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_plot_redraws_from_saved_results(uninterrupted, tmp_path, capsys):
    out = tmp_path / "m.png"
    assert main(["plot", str(uninterrupted), "--x", "theta0", "--y", "k_zeta", "--metric", "barrier_ratio",
                 "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    code = main(["plot", str(uninterrupted), "--x", "theta0", "--y", "k_zeta", "--metric", "nope"])
    assert code == 2 and "--metric: 'nope' is not a variable" in capsys.readouterr().err


def test_resume_after_kill_9_is_identical(uninterrupted, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "blfdsc_jax.cli", "sweep", *AXES, *FAST, "--out", str(out)]
    env = dict(os.environ, BLFDSC_TEST_KILL_AFTER_CHUNKS="1")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == -9  # really killed with SIGKILL after the first chunk was persisted
    assert sorted(os.listdir(out / "chunks")) == ["chunk_00000.npz"]
    assert not (out / "results.nc").exists()  # nothing that looks complete
    env.pop("BLFDSC_TEST_KILL_AFTER_CHUNKS")
    proc = subprocess.run(cmd[:-1] + [str(out)], env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    a = xr.open_dataset(out / "results.nc", engine="scipy").load()
    b = xr.open_dataset(uninterrupted / "results.nc", engine="scipy").load()
    xr.testing.assert_identical(a, b)


def test_other_study_in_out_dir_is_refused(uninterrupted, tmp_path, capsys):
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(uninterrupted, out)
    before = sorted(os.listdir(out))
    code = main(["sweep", "--axis", "k_zeta=4:10:3", "--axis", "theta0=0,0.6", *FAST, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "holds a different study" in err and "--force" in err
    assert sorted(os.listdir(out)) == before


BAD_AXES = [
    (["--axis", "k_zeta=5:1:3"], "reversed range"),
    (["--axis", "k_zeta=1:5:0"], "empty range"),
    (["--axis", "k_zeta=1:1:3"], "empty range"),
    (["--axis", "k_zeta=1,x,3"], "is not a number"),
    (["--axis", "kzeta=1:5:3"], "unknown axis parameter 'kzeta'"),
    (["--axis", "k_zeta=log:0:5:3"], "log range"),
    (["--axis", "k_zeta=1:5"], "not a:b:n"),
    (["--axis", "k_zeta=1:5:3", "--set", "k_zeta=2"], "both as --axis and --set"),
    (["--axis", "k_zeta=1:5:3", "--chunk", "0"], "chunk must be a positive integer"),
    (["--axis", "k_zeta=1:5:300", "--axis", "theta0=0:1:300", "--chunk", "1"], "chunks of 1 lanes"),
    (["--axis", "k_zeta=1:5:3", "--chunk", "10000000"], "the limit is"),
    (["--axis", "k_zeta=1:5:3", "--dt", "0"], "dt must be > 0"),
    (["--axis", "k_zeta=1:5:3", "--reference", "nope"], "reference must be one of"),
    (["--axis", "k_zeta=1:5:3", "--set", "mass=abc"], "mass must be a number"),
    (["--axis", "k_zeta=1:5:3", "--set", "bogus=1"], "unknown parameter 'bogus'"),
    (["--axis", "theta0=0,0.5", "--set", "k_zeta=-2"],
     "all 2 cells of the study are invalid: k_zeta must be > 0, got k_zeta = -2.0 (2 cells)"),
    (["--axis", "k_zeta=4,6", "--set", "theta0=2"], "theta0 must satisfy |theta0| < pi/2 (Euler singularity), got"),
    (["--axis", "k_zeta=-5:-1:3"], "all 3 cells of the study are invalid: k_zeta must be > 0 (3 cells)"),
    (["--axis", "k_zeta=1:5:3", "--dtype", "float16"], "dtype must be float64 or float32"),
]


@pytest.mark.parametrize("argv,msg", BAD_AXES, ids=[" ".join(a) for a, _ in BAD_AXES])
def test_bad_axes_one_line_exit_2_nothing_written(tmp_path, capsys, argv, msg):
    out = tmp_path / "o"
    code = main(["sweep", *argv, "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("blfdsc: error: "), err
    assert msg in lines[0], lines[0]
    assert not out.exists()


BAD_STUDIES = [
    ('colour = "red"\n', "unknown key 'colour'"),
    ('[axes]\nk_zeta = "3:1:4"\n', "reversed range"),
    ('[axes]\nnot_a_param = "1:2:3"\n', "unknown axis parameter"),
    ('[set]\nk_zeta = "fast"\n', "is not a number"),
    ('[axes]\nk_zeta = []\n', "empty list"),
    ('horizon = "long"\n', "is not a number"),
    ('[axes]\nk_zeta = "1:2:3"\n[[heatmap]]\nx = "k_zeta"\ny = "tau1"\n', "is not an axis"),
    ('[axes\n', "not valid TOML"),
    # [[heatmap]] entries are checked before anything runs, naming the TOML key
    ('[axes]\nk_zeta = "1:2:3"\ntheta0 = "0,0.5"\n[[heatmap]]\nmetrics = ["rms_err"]\n',
     "heatmap 1: metrics: 'rms_err' is not a variable"),
    ('[axes]\nk_zeta = "1:2:3"\ntheta0 = "0,0.5"\n[[heatmap]]\nx = "k_zeta"\ny = "k_zeta"\n',
     "heatmap 1: y: must be another axis than x"),
    ('[axes]\nk_zeta = "1:2:3"\ntheta0 = "0,0.5"\n[[heatmap]]\nat = { tau1 = 0.6 }\n', "heatmap 1: at: 'tau1' is not an axis"),
    ('[axes]\nk_zeta = "1:2:3"\ntheta0 = "0,0.5"\n[[heatmap]]\nreduce = "median"\n', "heatmap 1: reduce: must be one of"),
    ('[set]\nalpha_tau = "eq19"\n[axes]\nk_zeta = "1:2:3"\n', "all 3 cells of the study are invalid: alpha_tau must be > 0"),
    # an integer key given TOML's inf or nan (inf was an OverflowError traceback)
    ('chunk = inf\n[axes]\nk_zeta = "1:2:3"\n', "chunk must be a positive integer, got inf"),
    ('check_every = nan\n[axes]\nk_zeta = "1:2:3"\n', "check_every must be a positive integer, got nan"),
]


@pytest.mark.parametrize("text,msg", BAD_STUDIES, ids=[m for _, m in BAD_STUDIES])
def test_bad_study_files(tmp_path, capsys, text, msg):
    path = tmp_path / "s.toml"
    path.write_text(text)
    out = tmp_path / "o"
    code = main(["sweep", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and msg in err, err
    assert not out.exists()


def test_invalid_cells_are_masked_with_reason(tmp_path, capsys):
    out = tmp_path / "eq19"
    code = main(["sweep", "--axis", "tau2=0.5,1.5", "--set", "alpha_tau=eq19", "--set", "tau1=0.01",
                 "--horizon", "0.02", "--quiet", "--out", str(out)])
    assert code == 0
    summary = capsys.readouterr().out  # a partly invalid grid is fine, and the summary counts it per rule
    assert "cells: ok 1, invalid_config 1" in summary
    assert "invalid cells: 1 of 2 (alpha_tau must be > 0 (derived from (19) as (tau2-1)/tau1 if 'eq19'): 1)" in summary
    ds = bj.load_results(str(out))
    assert list(ds["config_valid"].values) == [False, True]
    assert "alpha_tau must be > 0" in str(ds["invalid_reason"].values[0]) and ds["invalid_reason"].values[1] == ""
    assert np.isnan(ds["final_position_error"].values[0]) and np.isfinite(ds["final_position_error"].values[1])


def test_study_files_in_repo_are_valid():
    for name in sorted(os.listdir(os.path.join(REPO, "studies"))):
        if name.endswith(".toml"):
            st = S.load_study(os.path.join(REPO, "studies", name))
            S.check_study(st)
            assert st.axes or st.sample  # a grid, or a Monte-Carlo design (then perhaps over a grid)


def test_axis_spec_parsing():
    np.testing.assert_allclose(S.parse_axis("k_zeta", "1:3:3").values, [1, 2, 3])
    np.testing.assert_allclose(S.parse_axis("k_zeta", "log:1:100:3").values, [1, 10, 100])
    np.testing.assert_allclose(S.parse_axis("k_zeta", "5, 7").values, [5, 7])
    np.testing.assert_allclose(S.parse_axis("k_zeta", [1, 2]).values, [1, 2])


def test_every_variable_and_coordinate_is_described(uninterrupted):
    ds = bj.load_results(str(uninterrupted))
    for k in list(ds.data_vars) + list(ds.coords):
        a = ds[k].attrs
        assert a.get("long_name"), k
        numeric = ds[k].dtype.kind in "fiu" and "flag_values" not in a
        assert ("units" in a) == numeric, k  # units for numbers; booleans, codes and text carry none
    assert list(ds["binding"].attrs["flag_values"]) == [0, 46, 47, 48]
    assert ds["binding"].attrs["flag_meanings"].split()[1:] == ["eq46_delta_coupling", "eq47_beta_position",
                                                              "eq48_beta_attitude"]
    assert ds["ub_tau2_term"].attrs["units"] == "rad^2"  # (tau2 [s] eps2 [rad/s])^2
    assert ds["k_zeta"].attrs["units"] == "1/s" and ds["k_zeta"].attrs["spec"] == "4:10:3"
    assert "dt_max" not in ds.attrs  # a fixed-step run has no step cap
    for key in ("source_hash", "jaxlib_version", "device_kind"):
        assert ds.attrs[key], key
    assert ds.attrs["title"] == "k_zeta x theta0 sweep"  # a sweep without a study file: titled by its axes


def test_list_axes_are_sorted_and_range_values_exact(tmp_path, capsys):
    out = tmp_path / "sorted"
    assert main(["sweep", "--axis", "k_zeta=10,4,7", "--axis", "theta0=0:0.4:3", "--horizon", "0.02", "--chunk", "3",
                 "--out", str(out)]) == 0  # chunks of 3 lanes: the fixture's compiled program
    assert "note: axis k_zeta: values sorted ascending (given 10,4,7)" in capsys.readouterr().err
    ds = bj.load_results(str(out))
    assert ds["k_zeta"].values.tolist() == [4.0, 7.0, 10.0]
    assert ds.sel(k_zeta=slice(4, 8), theta0=0.2).sizes["k_zeta"] == 2  # theta0 = 0.2 exactly, not 0.19999999999999998


def _plot(capsys, *argv):
    code = main(["plot", *argv])
    o, e = capsys.readouterr()
    return code, o.strip(), e.strip()


def test_plot_checks_the_request_and_names_files_by_what_they_show(uninterrupted, tmp_path, capsys):
    res = tmp_path / "r"
    res.mkdir()
    shutil.copy(uninterrupted / "results.nc", res / "results.nc")
    for argv, msg in ((["--metric", "invalid_reason"], "--metric: 'invalid_reason' is text"),
                      (["--metric", "conditions_margin", "--reduce", "any"], "--reduce: any needs a boolean metric"),
                      (["--metric", "final_zeta"], "final_zeta' is a vector: choose a component")):
        code, o, e = _plot(capsys, str(res), "--x", "theta0", *argv)
        assert code == 2 and len(e.splitlines()) == 1 and msg in e, e
    assert not (res / "heatmaps").exists()
    code, o, e = _plot(capsys, str(res), "--x", "theta0", "--metric", "status", "--at", "k_zeta=7")
    assert code == 0 and o.endswith(os.path.join("heatmaps", "status_vs_theta0_at_k_zeta=7.png"))
    code, o, e = _plot(capsys, str(res), "--x", "theta0", "--y", "k_zeta", "--metric", "final_zeta[z]")
    assert code == 0 and o.endswith("final_zeta_z_k_zeta_vs_theta0.png")
    code, o, e = _plot(capsys, str(res), "--x", "theta0", "--metric", "rms_position_error", "--reduce", "mean")
    assert code == 0 and o.endswith("rms_position_error_vs_theta0_mean.png")
    for p in os.listdir(res / "heatmaps"):
        assert (res / "heatmaps" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


STUDY_TWO_AT = """
title = "two fixed values"
horizon = 0.02
chunk = 3
[axes]
k_zeta = "4,7"
theta0 = "0,0.6"
A_eta = "10,50"
[[heatmap]]
metrics = ["status"]
at = { A_eta = 10 }
[[heatmap]]
metrics = ["status"]
at = { A_eta = 50 }
"""


def test_heatmaps_at_different_fixed_values_are_different_files(tmp_path, capsys):
    path = tmp_path / "two.toml"
    path.write_text(STUDY_TWO_AT)
    assert main(["sweep", str(path), "--quiet", "--out", str(tmp_path / "o")]) == 0
    assert sorted(os.listdir(tmp_path / "o" / "heatmaps")) == ["status_theta0_vs_k_zeta_at_A_eta=10.png",
                                                               "status_theta0_vs_k_zeta_at_A_eta=50.png"]


def test_one_axis_gets_lines_and_a_status_strip_and_no_axis_no_heatmaps(tmp_path, capsys):
    assert main(["sweep", "--axis", "k_zeta=4,7", "--horizon", "0.02", "--quiet", "--out", str(tmp_path / "one")]) == 0
    names = set(os.listdir(tmp_path / "one" / "heatmaps"))
    assert {"status.png", "blf_held.png", "conditions_margin.png"} <= names
    path = tmp_path / "cell.toml"
    path.write_text("horizon = 0.02\n")
    capsys.readouterr()
    assert main(["sweep", str(path), "--quiet", "--out", str(tmp_path / "cell")]) == 0
    assert "(one cell and no axes: no heatmaps)" in capsys.readouterr().out
    assert sorted(os.listdir(tmp_path / "cell")) == ["chunks", "manifest.json", "results.nc", "study.json"]


def test_ctrl_c_says_the_finished_chunks_are_kept(tmp_path, capsys, monkeypatch):
    from blfdsc_jax.study import engine as E

    real, calls = E._Chunks.compute, []

    def compute(self, c, progress):
        calls.append(c)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, c, progress)

    monkeypatch.setattr(E._Chunks, "compute", compute)
    out = tmp_path / "ctrl_c"
    assert main(["sweep", *AXES, *FAST, "--out", str(out)]) == 130
    err = capsys.readouterr().err.strip()
    assert err == (f"blfdsc: interrupted; the 1 finished chunk(s) of 3 in {out / 'chunks'} are kept: "
                   "run the same command again to resume")
    assert os.listdir(out / "chunks") == ["chunk_00000.npz"]


def test_sweep_dtype_option_reaches_the_study():
    from blfdsc_jax.cli import build_parser, sweep

    args = build_parser().parse_args(["sweep", "--axis", "k_zeta=1,2", "--dtype", "float32"])
    assert sweep.build_study(args).dtype == "float32"


def test_the_documented_study_example_is_a_valid_study():
    """The ```toml example of the study-file guide checks and has valid cells (test_readme.py runs it)."""
    import re
    import tomllib

    from blfdsc_jax.study import engine as E

    with open(os.path.join(REPO, "docs", "guide", "study-files.md")) as fh:
        text = fh.read()
    block = re.search(r"^```toml\n(.*?)^```", text, re.S | re.M).group(1)
    st = S.study_from_dict(tomllib.loads(block), name="example")
    plan = E.plan_study(st)
    assert (plan.reasons == "").all() and len(st.heatmaps) == 2


def test_a_scheme_of_the_other_family_drops_the_files_step():
    """--scheme stiff on a study written for RK4 (dt = 2.5e-5) runs the stiff scheme's adaptive steps,
    not fixed Rosenbrock steps of RK4's size; within a family, or with --dt, the step is kept."""
    st = S.Study(axes=[], dt=2.5e-5, scheme="rk4")
    S.apply_overrides(st, scheme="stiff")
    assert st.dt is None and st.sim_config().auto and st.sim_config().stiff
    st = S.Study(axes=[], dt=2.5e-5, scheme="rk4")
    S.apply_overrides(st, scheme="stiff", dt=1e-3)
    assert st.dt == 1e-3 and not st.sim_config().auto
    st = S.Study(axes=[], dt=1e-3, scheme="stiff")
    S.apply_overrides(st, scheme="rodas4")
    assert st.dt == 1e-3


def test_a_one_chunk_sweep_s_progress_ends_in_its_true_final_state(tmp_path, capsys):
    """The bar's last line says done, with a speed (before: "100% ... compiling/warming up  ETA --"
    when the only report came at the end); a report before the end says warming up, never compiling."""
    code = main(["sweep", "--axis", "k_zeta=4:10:3", "--set", "theta0=0", "--horizon", "0.02", "--chunk", "3",
                 "--out", str(tmp_path / "one")])
    assert code == 0
    bars = [line for line in capsys.readouterr().err.splitlines() if "%|" in line]
    assert bars and "100.0%" in bars[-1] and bars[-1].endswith("done"), bars
    assert "lane-steps/s" in bars[-1] and not any("compiling" in b for b in bars), bars

    import io

    from blfdsc_jax.study.progress import Progress, cells_speed

    stream = io.StringIO()
    bar = Progress(4, cells_speed(2.0), stream=stream)
    bar.update(4, note="chunk 1/1")  # done at its first report: no steady speed, the average instead
    assert stream.getvalue().strip().splitlines()[-1].endswith("cells/s on average  done"), stream.getvalue()


def test_a_cluster_bar_gives_the_average_speed_not_two_parallel_chunks_a_moment_apart(monkeypatch):
    """A cluster's chunks run in parallel: two finishing 0.01 s apart after 10 s said 400 cells/s
    (2 chunks of 2 cells / 0.01 s); the cluster's bar (average=True) says the run's 0.4."""
    import io

    from blfdsc_jax.study import progress as PR

    clock = iter([0.0, 10.0, 10.01])
    monkeypatch.setattr(PR.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    bar = PR.Progress(2, PR.cells_speed(2.0), stream=stream, average=True)
    bar.update(1, note="chunk 2/2")
    bar.update(2, note="chunk 1/2")
    assert "0.4 cells/s on average  done" in stream.getvalue(), stream.getvalue()
    assert "warming up" not in stream.getvalue() and "400" not in stream.getvalue()
