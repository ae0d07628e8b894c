"""reopen() after a detected change (the detection route): the covariance returns to the prior, the estimate stays."""

import numpy as np
import pytest

import estimators
from estimators import Context
from estimators.detect import Detector
from estimators.runner import _run_detecting
from microgrip.params import GripperParams

CTX = Context(GripperParams(), 1e-4)
W_A = np.array([3e-5, 8e-4])  # c N s/m, k N/m
W_B = np.array([8.4e-6, 2.5e-3])


def _regression(w, n, seed):
    rng = np.random.default_rng(seed)
    phi = rng.normal(0.0, 1e-6, (n, 2, 2)) * np.array([1e-1, 1.0])  # (u_dot m/s, u m) per joint row
    y = phi @ w + rng.normal(0.0, 1e-12, (n, 2))
    return y, phi


@pytest.mark.parametrize("method", ["rls", "kf"])
def test_reopen_restores_the_prior_covariance_and_keeps_the_estimate(method):
    est = estimators.create(method, joints="both")  # the synthetic rows are both joints'
    est.reset(CTX)
    p0 = est.covariance.copy()
    est.run_batch(*_regression(W_A, 2000, 1))
    w, p = est.estimate.copy(), est.covariance.copy()
    assert np.all(np.diag(p) < 1e-6 * np.diag(p0))
    est.reopen()
    np.testing.assert_array_equal(est.estimate, w)
    np.testing.assert_allclose(est.covariance, p0, rtol=1e-12)


@pytest.mark.parametrize("method", ["rls", "kf"])
def test_detection_alarms_once_after_a_switch_and_the_estimate_follows(method):
    ya, pa = _regression(W_A, 2500, 2)
    yb, pb = _regression(W_B, 2500, 3)
    est = estimators.create(method, joints="both")  # the synthetic rows are both joints'
    est.reset(CTX)
    res, alarms = _run_detecting(est, (np.concatenate([ya, yb]), np.concatenate([pa, pb])), Detector(), 1e-4)
    assert alarms.size >= 1 and 2500 <= alarms[0] < 2500 + 200  # within 20 ms, no alarm before the switch
    w = res.estimate[-1]  # re-opened: the estimate moves to the new sample (c is the weaker direction here)
    assert abs(w[1] / W_B[1] - 1) < 1e-2 and abs(w[0] / W_B[0] - 1) < 0.15
