"""Sharding the lane axis over local devices (two host CPU devices here, see conftest.py)."""

import jax
import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax import ParameterError
from blfdsc_jax.sim import config as runner, devices as D
from blfdsc_jax.sim.devices import lane_devices, use_cpu_devices

# Round-off only: where a lane lands changes its vectorisation, not its arithmetic; the batch size
# alone moves results by ~1e-15 relative, and 10 s of a stiff loop amplifies that to ~1e-13.
RTOL, ATOL = 1e-10, 1e-12


def test_two_host_devices_are_in_use():
    assert jax.local_device_count() == 2
    assert D.split_plan(1, 2) == (1, 1)  # one lane: one device, no copies
    assert D.split_plan(3, 2) == (1, 8)  # small batches stay on one device, padded to 8 lanes at least
    assert D.split_plan(17, 2) == (2, 16)  # 9 per device, padded to 16
    assert D.split_plan(1024, 2) == (2, 512)
    assert D.split_plan(5000, 2) == (2, 3072)  # above 1024 per device: multiples of 1024
    assert [D.bucket(n) for n in (1, 2, 3, 8, 9, 1024, 1025)] == [1, 8, 8, 8, 16, 1024, 2048]


def _assert_same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if x.dtype.kind in "fc":
            np.testing.assert_allclose(x, y, rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=k)
        else:
            np.testing.assert_array_equal(x, y, err_msg=k)


def test_a_fresh_interpreter_of_the_session_sees_the_same_two_devices():
    """The CLI commands, scripts and README snippets the tests start inherit the session's XLA_FLAGS
    (conftest.py): the same two host devices set the same way, so JAX's compilation cache (which keys
    a program by the device topology and XLA_FLAGS) loads what this process compiled."""
    import os
    import subprocess
    import sys

    code = "import os, jax; print(jax.local_device_count(), os.environ['XLA_FLAGS'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split(None, 1)
    assert int(out[0]) == jax.local_device_count() == 2
    assert out[1].strip() == os.environ["XLA_FLAGS"] and "xla_force_host_platform_device_count=2" in out[1]


def test_sharded_rollout_matches_one_device_with_a_poisoned_lane():
    # 16 lanes (8 + 8 over two devices); lane 2 is a NaN gain, lane 4 escapes the filter; without
    # lane 2, 15 lanes stay on one device, padded to 16 (the program of the one-device run)
    kz = np.array([6.0, 8.0, np.nan, 10.0, 1.0] + list(np.linspace(3, 12, 11)))
    one = bj.rollout({"k_zeta": kz}, preset="paper", horizon=0.3, devices=1)
    two = bj.rollout({"k_zeta": kz}, preset="paper", horizon=0.3, devices=2)
    _assert_same(one, two)
    assert two["status"][2] == runner.STATUS.index("invalid_config")
    # the healthy lanes are untouched by the poisoned one, on either device
    keep = [i for i in range(len(kz)) if i != 2]
    clean = bj.rollout({"k_zeta": kz[keep]}, preset="paper", horizon=0.3, devices=2)
    assert D.split_plan(len(keep), 2) == (1, 16) and D.split_plan(len(kz), 2) == (2, 8)
    for k in ("final_zeta", "final_eta", "max_abs_e_theta", "rk4_excess"):
        np.testing.assert_allclose(two[k][keep], clean[k], rtol=RTOL, atol=ATOL, err_msg=k)


def test_sweep_dataset_does_not_depend_on_device_count(tmp_path):
    from blfdsc_jax.study import spec as S

    def study():
        st = S.Study(name="dev")
        st.axes = [S.parse_axis("k_zeta", "4:10:9"), S.parse_axis("theta0", "0,0.5")]
        st.horizon, st.chunk = 0.2, 16  # 18 cells: two chunks of 16 lanes (on two devices: 8 + 8), the second padded
        return st

    a = bj.run_study(study(), str(tmp_path / "one"), progress=False, heatmaps=False, devices=1)
    b = bj.run_study(study(), str(tmp_path / "two"), progress=False, heatmaps=False, devices=2)
    assert a.attrs["device"].endswith("x1") and b.attrs["device"].endswith("x2")
    for k in a.data_vars:
        if a[k].dtype.kind in "fc":
            np.testing.assert_allclose(a[k].values, b[k].values, rtol=RTOL, atol=ATOL, equal_nan=True, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k].values, b[k].values, err_msg=k)


def test_device_arguments_are_checked():
    with pytest.raises(ParameterError, match="devices must be an integer from 1 to 2"):
        lane_devices(3)
    with pytest.raises(ParameterError, match="devices must be a positive integer or 'auto'"):
        use_cpu_devices(0)
    with pytest.raises(ParameterError, match="cannot switch to 3"):
        use_cpu_devices(3)  # JAX is running on 2 already
    assert use_cpu_devices("auto") == 2  # too late to change: keeps what runs


def test_cli_rejects_a_bad_device_count(capsys):
    from blfdsc_jax.cli import main

    assert main(["sweep", "--axis", "k_zeta=4,6", "--horizon", "0.01", "--devices", "two", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["blfdsc: error: devices must be a positive integer or 'auto', got 'two'"]
    assert main(["sweep", "--axis", "k_zeta=4,6", "--horizon", "0.01", "--devices", "4", "--quiet"]) == 2
    assert "cannot switch to 4" in capsys.readouterr().err


def test_cli_refuses_more_cpu_devices_than_cores(tmp_path):
    """--devices N with N above the cores cannot be honoured (the host devices would take turns)."""
    import os
    import subprocess
    import sys

    from blfdsc_jax.sim.devices import cpu_cores

    n = cpu_cores() + 1
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    proc = subprocess.run([sys.executable, "-m", "blfdsc_jax.cli", "sweep", "--axis", "k_zeta=4,6", "--horizon", "0.01",
                           "--devices", str(n), "--quiet", "--out", str(tmp_path / "o")],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"blfdsc: error: devices: {n} requested, but this process may run on {n - 1} CPU "
                                   f"core(s), one host device each: use --devices {n - 1} or auto")
    assert not (tmp_path / "o").exists()


def _fresh(code, **env):
    """Run ``code`` in a fresh interpreter without the session's device flags (XLA_FLAGS unset,
    as a user's Python is), with ``env`` added; its stdout and stderr."""
    import os
    import subprocess
    import sys

    e = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", D.ENV)}
    e.update(env)
    r = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout, r.stderr


def test_importing_the_package_claims_one_cpu_device_per_core():
    """``import blfdsc_jax`` before JAX runs gives bj.rollout every core (one host device each);
    BLFDSC_CPU_DEVICES=1 keeps JAX's one device, ``off`` leaves JAX's settings alone, and a count
    the user chose through XLA_FLAGS is kept."""
    show = "import blfdsc_jax as bj, jax; print(bj.CPU_DEVICES, jax.local_device_count('cpu'))"
    cores = D.cpu_cores()
    assert _fresh(show)[0].split() == [str(cores), str(cores)]
    assert _fresh(show, BLFDSC_CPU_DEVICES="1")[0].split() == ["1", "1"]
    assert _fresh(show, BLFDSC_CPU_DEVICES="off")[0].split() == ["None", "1"]
    assert _fresh(show, XLA_FLAGS="--xla_force_host_platform_device_count=3")[0].split() == ["None", "3"]
    out, err = _fresh(show, BLFDSC_CPU_DEVICES="many")
    assert out.split() == ["None", "1"] and "BLFDSC_CPU_DEVICES='many'" in err


def test_a_late_import_warns_once_how_to_get_the_cores():
    """JAX already running when the package is imported: its devices are fixed, and the first
    rollout on fewer devices than cores warns once, in one line, saying what to do."""
    code = ("import warnings, jax, jax.numpy as jnp; jnp.ones(1)\n"
            "import blfdsc_jax as bj\n"
            "from blfdsc_jax.sim import devices as D\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    D.warn_if_cores_idle(D.lane_devices()); D.warn_if_cores_idle(D.lane_devices())\n"
            "print(len(w)); print(w[0].message if w else '')")
    out = _fresh(code)[0].splitlines()
    if D.cpu_cores() == 1:  # nothing is idle on one core
        assert out[0] == "0"
    else:
        assert out[0] == "1" and "import blfdsc_jax" in out[1] and "BLFDSC_CPU_DEVICES=1" in out[1]


def test_rollout_checks_for_idle_cores(monkeypatch):
    """bj.rollout without ``devices`` asks whether cores sit idle (the check above); with an explicit
    device choice it does not (the user chose)."""
    seen = []
    monkeypatch.setattr("blfdsc_jax.sim.rollout.warn_if_cores_idle", lambda devs: seen.append(len(devs)))
    bj.rollout({"k_zeta": [4.0]}, horizon=0.002, scheme="stiff")
    bj.rollout({"k_zeta": [4.0]}, horizon=0.002, scheme="stiff", devices=1)
    assert seen == [2]
