"""Static-stiffness baseline (safe-grip scheme): k from samples at rest, no c."""

import math

import numpy as np
import pytest
from conftest import motion_then_rest, record

from estimators import Context, EstimatorError
from estimators.baselines import StaticStiffness
from estimators.calibration import calibrate
from estimators.runner import run as run_estimator
from microgrip.params import GripperParams, Tissue

TISSUE = Tissue(3e-5, 8e-4)


@pytest.fixture(scope="module")
def moving_then_rest():
    a, b = motion_then_rest(TISSUE, 0.3, 0.3)
    return record(a), record(b)


def run(est, rec):
    # the estimator's own uncertainty: no calibration fit, no Cramer-Rao floor
    return run_estimator(est, rec, derivatives="measured", calibration=calibrate(rec, fit=False), bound=False)


def test_static_k_at_rest(moving_then_rest):
    moving, both = moving_then_rest
    h = run(StaticStiffness(), both)
    assert np.isnan(h["c"]).all() and np.isinf(h["c_std"]).all()
    assert h["k"].iloc[-1] == pytest.approx(TISSUE.k, rel=1e-5)
    assert np.isfinite(h["k_std"].iloc[-1]) and h["k_std"].iloc[-1] < 1e-3 * TISSUE.k


def test_no_rest_no_estimate(moving_then_rest):
    moving, _ = moving_then_rest
    fresh = StaticStiffness()
    fresh.reset(Context(GripperParams(), 1e-4))
    assert np.isnan(fresh.estimate).all() and math.isinf(fresh.covariance[1, 1])
    h = run(StaticStiffness(), moving)
    # under the multisine only the turning points of u (u_dot ~ 0) count, and they are exact too
    assert h["k"].iloc[-1] == pytest.approx(TISSUE.k, rel=1e-2)


def test_matches_the_safe_grip_formula(moving_then_rest):
    # k = (k4 th4 - tau4) / (s4 u) on the last (rest) sample, from the kinematics directly
    from microgrip.kinematics import chain

    _, both = moving_then_rest
    g = GripperParams()
    th2, th4 = both.theta[-1]
    ch = chain(th2, th4, g)
    k_formula = (g.k4 * th4 - both.tau[-1, 1]) / (ch.s4 * ch.u)
    h = run(StaticStiffness(window_s=0.01), both)
    assert h["k"].iloc[-1] == pytest.approx(float(k_formula), rel=1e-5)


def test_declares_no_c():
    assert StaticStiffness.estimates_c is False
    assert StaticStiffness().joints == "2"


@pytest.mark.parametrize("kw, match", [({"window_s": 0.0}, "window_s"), ({"rest_tol": 1.0}, "rest_tol"),
                                       ({"rest_tol": "x"}, "rest_tol")])
def test_bad_settings(kw, match):
    with pytest.raises(EstimatorError, match=match):
        StaticStiffness(**kw)
