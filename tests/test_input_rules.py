"""Bad input of the Python API and of study files (issue 23): every rule raises the project's
ParameterError (a ValueError) or StudyError with one line naming the parameter and the rule, before
any step is taken.  Nothing here runs a simulation."""

import numpy as np
import pytest

import blfdsc_jax as bj
from blfdsc_jax.model import params as P
from blfdsc_jax.sim import rollout as R


def test_parameter_error_is_a_value_error_and_a_bad_reference_raises_it():
    assert issubclass(bj.ParameterError, ValueError)
    with pytest.raises(bj.ParameterError, match="reference must be one of involute, involute_printed"):
        bj.rollout(reference="nope", horizon=0.05)
    with pytest.raises(bj.ParameterError, match="reference must be a name"):
        bj.get_reference(5)


def test_preset_error_names_the_presets_plainly():
    with pytest.raises(bj.ParameterError) as e:
        P.resolve({}, preset="nope")
    assert str(e.value) == "preset must be one of paper, level, got 'nope'"


def test_a_non_finite_lane_is_invalid_because_it_is_not_a_finite_number():
    """NaN and inf are not values: the lane's reason says so (the CLI's wording), not "must be > 0"
    (and an infinite gain, which is > 0, is invalid too)."""
    flat = P.broadcast(P.resolve({"k_zeta": np.array([np.nan, np.inf]), "theta0": np.array([0.0, np.nan])}))
    reasons = R.invalid_reasons({k: np.asarray(v) for k, v in flat.items()})
    assert reasons.tolist() == ["k_zeta must be a finite number", "k_zeta must be a finite number"]
    flat = P.broadcast(P.resolve({"theta0": np.array([np.nan, 2.0]), "x0": np.array([0.0, np.inf])}))
    reasons = R.invalid_reasons({k: np.asarray(v) for k, v in flat.items()})
    assert reasons.tolist() == ["theta0 must be a finite number",
                                "theta0 must satisfy |theta0| < pi/2 (Euler singularity)"]
    with pytest.raises(bj.ParameterError, match="^K_eta must be a finite number"):
        bj.make_params(K_eta=bj.per_axis(20.0, np.nan, 20.0))


def test_a_study_set_of_the_wrong_length_shows_the_whole_rule():
    from blfdsc_jax.study.spec import parse_set_value

    with pytest.raises(bj.StudyError) as e:
        parse_set_value("K_eta", [1.0, 2.0])
    assert str(e.value) == ("set K_eta: takes one number or three (the phi, theta, psi axes, e.g. "
                            "K_eta = [15, 20, 25]), got [1.0, 2.0]")


# ----------------------------------------------------------------------------- counts (int32)

def test_a_step_count_beyond_int32_is_refused_naming_it():
    """The run counts its steps (and the stiff scheme its metric samples) in int32: 60000 s of
    2.5e-5 s steps (2.4e9) or 1e9 s of 1e-12 s (1e21) are refused up front, the count named and
    what would fit suggested, instead of an OverflowError from inside the run."""
    from blfdsc_jax.sim.config import make_config

    with pytest.raises(bj.ParameterError) as e:
        make_config(horizon=60000)
    msg = str(e.value)
    assert "2400000000 RK4 steps" in msg and "--dt auto" in msg and "--scheme stiff" in msg and "\n" not in msg
    with pytest.raises(bj.ParameterError, match="1000000000000000000000 RK4 steps"):
        make_config(horizon=1e9, dt=1e-12)
    with pytest.raises(bj.ParameterError, match=r"^dt: 10000000000 steps of the stiff scheme .*--dt auto"):
        make_config(horizon=1e4, dt=1e-6, scheme="stiff")
    with pytest.raises(bj.ParameterError, match=r"^dt_max: at least 4000000000 RK4 steps .*--scheme stiff"):
        make_config(horizon=1e6, dt="auto")
    with pytest.raises(bj.ParameterError, match=r"^sample_dt: 10000000000 metric samples .*--sample-dt"):
        make_config(horizon=1e7, scheme="stiff")
    make_config(horizon=5e4)  # 2e9 steps still fit
    with pytest.raises(bj.ParameterError, match="2400000000 RK4 steps"):  # the API says it before running
        bj.rollout(horizon=60000)


# ----------------------------------------------------------------------------- recording

def test_record_every_below_what_the_scheme_records_at_is_refused():
    """RK4 records at its step points (one sample per step at most) and the stiff scheme on its
    metric sample grid: a record_every below the step (or sample_dt) would only allocate slots
    that are never filled (1e-7 s over 0.5 s: 5e6 of them, 6 GB in the issue)."""
    from blfdsc_jax.sim.config import make_config

    with pytest.raises(bj.ParameterError) as e:
        make_config(horizon=0.5, record=True, record_every=1e-7)
    assert str(e.value) == ("record_every must be >= the step (2.5e-05 s): RK4 records at its step points, "
                            "got 1e-07")
    with pytest.raises(bj.ParameterError, match=r"^record_every must be >= sample_dt \(0.001 s\): the stiff scheme"):
        make_config(horizon=0.5, scheme="stiff", record=True, record_every=1e-4)
    with pytest.raises(bj.ParameterError, match=r"^record_every must be >= sample_dt \(0.01 s\)"):
        make_config(horizon=0.5, scheme="stiff", dt=1e-3, sample_dt=0.01, record=True, record_every=5e-3)
    make_config(horizon=0.5, record=True, record_every=2.5e-5)  # every step
    make_config(horizon=0.5, scheme="stiff", record=True, record_every=1e-3)  # every sample


def test_the_trajectory_buffer_is_bounded_naming_its_size():
    """Samples x runs x 22 numbers (t and the 21 of the state) of the dtype, in the compiled buffer
    (powers of two): at most RECORD_MEMORY_MAX, else one line naming the parameter, the samples, the
    memory and the record_every that fits."""
    from blfdsc_jax.model.closed_loop import STATE_NAMES
    from blfdsc_jax.sim import config as C

    assert C.RECORD_NUMBERS == 1 + 3 * len(STATE_NAMES)
    with pytest.raises(bj.ParameterError) as e:
        C.make_config(horizon=100.0, record=True, record_every=2.5e-5)  # 4e6 samples: 2^22 slots, 0.69 GiB
    assert str(e.value) == ("record_every: 4000001 samples (one every 2.5e-05 s over 100 s) x 1 run need a "
                            "0.688 GiB trajectory buffer, over its 0.5 GiB limit: use record_every >= 4.77e-05 s")
    C.make_config(horizon=100.0, record=True, record_every=4.77e-5)  # what it says fits
    C.make_config(horizon=100.0, record=True, record_every=2.5e-5, dtype="float32")  # half the bytes
    cfg = C.make_config(horizon=0.05, record=True)
    assert cfg.record_bytes(10) == 10 * 1024 * 22 * 8
    with pytest.raises(bj.ParameterError, match=r"^record: 3000 runs x 1001 samples need a 0.504 GiB trajectory "
                                                r"buffer, over its 0.5 GiB limit: record fewer runs at once$"):
        cfg.check_record_memory(3000)


def test_rollout_checks_the_buffer_of_all_its_lanes_before_running(monkeypatch):
    def never(*a, **k):
        raise AssertionError("ran")

    monkeypatch.setattr(R, "run_flat", never)
    with pytest.raises(bj.ParameterError, match="^record: 3000 runs x 1001 samples"):
        bj.rollout({"k_zeta": np.full(3000, 10.0)}, horizon=0.05, record=True)


# ----------------------------------------------------------------------------- options that change nothing

def test_options_that_change_nothing_are_refused_by_one_rule():
    """rtol, atol and sample_dt only with the stiff scheme (its tolerances also certify its fixed
    steps); dt_max only with dt = auto (it caps the adaptive step)."""
    from blfdsc_jax.sim.config import make_config

    for name in ("rtol", "atol", "sample_dt"):
        with pytest.raises(bj.ParameterError) as e:
            make_config(horizon=1.0, **{name: 1e-3})
        assert str(e.value) == (f"{name} applies only to the stiff scheme, and this run's scheme is rk4: "
                                f"leave {name} out or use the stiff scheme")
    for kw in ({}, {"scheme": "stiff", "dt": 1e-3}):
        with pytest.raises(bj.ParameterError, match=r"^dt_max applies only with dt = auto, and this run's dt is "
                                                    r"fixed \(.* s\): leave dt_max out or use dt auto$"):
            make_config(horizon=1.0, dt_max=1e-4, **kw)
    make_config(horizon=1.0, scheme="stiff", dt=1e-3, rtol=1e-3, atol=1e-3, sample_dt=1e-2)  # fixed steps' certificate
    make_config(horizon=1.0, dt="auto", dt_max=1e-4)
    make_config(horizon=1.0, scheme="stiff", dt_max=1e-2)  # the stiff scheme's default dt is auto
    with pytest.raises(bj.ParameterError, match="^rtol applies only to the stiff scheme"):
        bj.rollout(horizon=0.05, rtol=1e-3)


def test_a_study_file_with_an_option_that_changes_nothing_is_refused(tmp_path, capsys):
    """docs/guide/study-files.md: dt_max "only with dt = auto": a study file saying otherwise is bad input (exit 2,
    nothing written); an option the command line makes moot (another scheme family, a fixed --dt)
    drops the file's, as --scheme already dropped the file's dt."""
    from blfdsc_jax.cli import main
    from blfdsc_jax.study.spec import apply_overrides, check_study, study_from_dict

    for raw, msg in (({"dt": 2.5e-5, "dt_max": 2.5e-4}, "dt_max applies only with dt = auto"),
                     ({"rtol": 1e-6}, "rtol applies only to the stiff scheme")):
        with pytest.raises(bj.StudyError, match=msg):
            check_study(study_from_dict({**raw, "axes": {"k_zeta": "1:2:2"}}))
        path = tmp_path / "s.toml"
        path.write_text("\n".join(f"{k} = {v!r}" for k, v in raw.items()) + '\n[axes]\nk_zeta = "1:2:2"\n')
        code = main(["sweep", str(path), "--horizon", "0.01", "--out", str(tmp_path / "o"), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and msg in err[0] and not (tmp_path / "o").exists()
    code = main(["sweep", "--axis", "k_zeta=1:2:2", "--dt-max", "1e-4", "--horizon", "0.01", "--out",
                 str(tmp_path / "o"), "--quiet"])
    assert code == 2 and "dt_max applies only with dt = auto" in capsys.readouterr().err
    st = apply_overrides(study_from_dict({"scheme": "stiff", "rtol": 1e-6, "sample_dt": 1e-2}), scheme="rk4")
    assert (st.rtol, st.sample_dt) == (None, None)
    check_study(st)
    st = apply_overrides(study_from_dict({"dt": "auto", "dt_max": 1e-4}), dt=2.5e-5)
    assert st.dt_max is None
    check_study(st)
    st = apply_overrides(study_from_dict({"scheme": "stiff", "rtol": 1e-6}), scheme="rodas4")  # same family: kept
    assert st.rtol == 1e-6


def test_a_relative_tolerance_below_the_dtype_resolution_is_refused():
    """float32 resolves 1.2e-7 relative: rtol 1e-12 could never be met (every step rejected until the
    floor); refused up front, below 10 eps of the dtype."""
    from blfdsc_jax.sim.config import make_config

    with pytest.raises(bj.ParameterError) as e:
        make_config(horizon=1.0, scheme="stiff", dtype="float32", rtol=1e-12)
    assert str(e.value) == ("rtol must be >= 10 eps of float32 (1.19e-06): a finer relative tolerance is below "
                            "what float32 resolves, got 1e-12")
    with pytest.raises(bj.ParameterError, match=r"^rtol must be >= 10 eps of float64 \(2.22e-15\)"):
        make_config(horizon=1.0, scheme="stiff", rtol=1e-16)
    make_config(horizon=1.0, scheme="stiff", dtype="float32", rtol=1e-4)  # the float32 example of docs/guide/schemes.md
    make_config(horizon=1.0, scheme="stiff", rtol=1e-12)
