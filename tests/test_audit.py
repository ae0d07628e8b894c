"""The parametric-bootstrap audit of regression estimators: it finds the errors-in-variables bias
that no covariance formula sees, the error bar then covers the truth, and it is reproducible."""

import numpy as np
import pytest

import estimators
from estimators.audit import audit_regression
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.errors import SettingError
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine

VISCOUS = Tissue(3e-3, 8e-4)  # c 5 % low under plain least squares at 40 dB (hundreds of its bound)


@pytest.fixture(scope="module")
def viscous():
    from microgrip.simulate import simulate

    df = simulate(VISCOUS, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=2)), duration=0.5,
                  rate=10000.0, noise=Noise.angles(40, seed=11))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
    return rec, calibrate(rec)


def test_the_audit_finds_the_bias_and_the_error_bar_covers_it(viscous):
    rec, cal = viscous
    plain = run(estimators.create("rls"), rec, calibration=cal, audit=False).iloc[-1]
    audited = run(estimators.create("rls"), rec, calibration=cal).iloc[-1]
    err = plain["c"] - VISCOUS.c
    # the covariance alone is dishonest here: the error is many of its sigmas ...
    assert abs(err) > 5 * plain["c_std"]
    # ... the audit predicts the bias (same sign, within 30 %), and the audited sigma covers the error
    assert audited["c_bias"] == pytest.approx(err, rel=0.3)
    assert abs(err) <= 2 * audited["c_std"]
    # the estimate itself is the estimator's, untouched
    assert audited["c"] == plain["c"] and audited["k"] == plain["k"]
    assert audited["c_std"] >= audited["c_crlb"]


def test_the_audit_is_reproducible_and_leaves_the_estimator_alone(viscous):
    rec, cal = viscous
    est = estimators.create("kf")
    hist = run(est, rec, calibration=cal, audit=False)
    before = est.estimate.copy()
    a = audit_regression(est, rec, GripperParams(), cal, replicas=4)
    b = audit_regression(est, rec, GripperParams(), cal, replicas=4)
    np.testing.assert_array_equal(a.bias, b.bias)
    np.testing.assert_array_equal(a.spread, b.spread)
    np.testing.assert_array_equal(est.estimate, before)
    assert a.bias.shape == a.spread.shape == (len(hist), 2) and (a.spread[-1] > 0).all()


def test_the_audit_is_skipped_without_a_fit_and_says_so(viscous):
    rec, _ = viscous
    hist = run(estimators.create("rls"), rec, calibration=calibrate(rec, fit=False), bound=False)
    assert "c_bias" not in hist.columns
    assert hist.attrs["audit"].startswith("skipped")


def test_a_replica_needs_angles_of_the_record_shape(viscous):
    rec, _ = viscous
    with pytest.raises(SettingError, match="shape"):
        rec.with_theta(np.zeros((3, 2)))
    with pytest.raises(SettingError, match="finite"):
        rec.with_theta(np.full(rec.theta.shape, np.nan))
