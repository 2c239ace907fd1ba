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
