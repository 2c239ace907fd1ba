"""Sweeps end to end: CLI on a 3x3 grid, the dataset, heatmaps, resume after kill -9, bad input."""

import json
import os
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
    assert code == 2 and "metric 'nope'" in capsys.readouterr().err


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
    ds = bj.load_results(str(out))
    assert list(ds["config_valid"].values) == [False, True]
    assert "alpha_tau must be > 0" in str(ds["invalid_reason"].values[0]) and ds["invalid_reason"].values[1] == ""
    assert np.isnan(ds["final_position_error"].values[0]) and np.isfinite(ds["final_position_error"].values[1])


def test_study_files_in_repo_are_valid():
    for name in sorted(os.listdir(os.path.join(REPO, "studies"))):
        if name.endswith(".toml"):
            st = S.load_study(os.path.join(REPO, "studies", name))
            S.check_study(st)
            assert st.axes


def test_axis_spec_parsing():
    np.testing.assert_allclose(S.parse_axis("k_zeta", "1:3:3").values, [1, 2, 3])
    np.testing.assert_allclose(S.parse_axis("k_zeta", "log:1:100:3").values, [1, 10, 100])
    np.testing.assert_allclose(S.parse_axis("k_zeta", "5, 7").values, [5, 7])
    np.testing.assert_allclose(S.parse_axis("k_zeta", [1, 2]).values, [1, 2])
