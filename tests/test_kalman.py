"""Random-walk Kalman RLS: equality with RLS (lam = 1), calibrated sigma on noisy data."""

import numpy as np
import pytest
from conftest import record

from estimators import Context, EstimatorError
from estimators.kalman import KalmanRLS
from estimators.rls import ForgettingFactorRLS
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue, paper_case
from microgrip.regressors import Differentiator, build_regression, effective_noise_variance
from microgrip.signals import Multisine
from microgrip.simulate import simulate

CTRL = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10))
CTX = Context(GripperParams(), 1e-4)


@pytest.fixture(scope="module")
def exact():
    rec = record(simulate(paper_case(1), CTRL, duration=0.3, rate_sensor=True))
    return build_regression(rec, joints="both", derivatives="measured")


def _loop(est, reg, n=None):
    est.reset(CTX)
    out = []
    for i in range(len(reg.t) if n is None else n):
        est.update(reg.y[i], reg.phi[i])
        out.append((est.estimate, est.covariance, est.residual))
    return out


@pytest.mark.parametrize("p0", [1e20, 1e12])
def test_equals_rls_with_lam_one(exact, p0):
    kf = _loop(KalmanRLS(q=0.0, r=1.0, p0=p0), exact, 1500)
    rls = _loop(ForgettingFactorRLS(lam=1.0, p0=p0, windup_guard=False), exact, 1500)
    for (wk, pk, ek), (wr, pr, er) in zip(kf[1:], rls[1:], strict=True):
        np.testing.assert_allclose(wk, wr, rtol=1e-9)
        scale = np.sqrt(np.outer(np.diag(pr), np.diag(pr)))  # relative to the covariance's own scale
        assert np.max(np.abs(pk - pr) / scale) <= 1e-9
        # a residual is a difference of nearly equal terms: compare it on the scale of y
        np.testing.assert_allclose(ek, er, rtol=0, atol=1e-9 * np.max(np.abs(exact.y)))


def test_process_noise_inflates_covariance(exact):
    still = _loop(KalmanRLS(q=0.0), exact, 500)[-1][1]
    drift = _loop(KalmanRLS(q=1e-8), exact, 500)[-1][1]
    assert drift[0, 0] > still[0, 0] and drift[1, 1] > still[1, 1]


def test_filter_is_built_in_reset(exact):
    est = KalmanRLS()
    assert est._kf is None
    est.reset(CTX)
    first = est._kf
    est.reset(CTX)
    assert est._kf is not first
    np.testing.assert_array_equal(est.estimate, [1e-9, 1e-7])


@pytest.mark.parametrize("kw, match", [
    ({"q": -1.0}, "q"), ({"r": 0.0}, "r"), ({"r": (1.0, 2.0, 3.0)}, "r"),
    ({"r": (1.0, 2.0), "joints": "1"}, "r"),
    ({"p0": 0.0}, "p0"), ({"w0": (1.0, 2.0, 3.0)}, "w0"), ({"joints": "x"}, "joints"),
])
def test_bad_settings_are_named(kw, match):
    with pytest.raises(EstimatorError, match=match):
        KalmanRLS(**kw)


TISSUE = Tissue(3e-5, 8e-4)
TRUTH = np.array([TISSUE.c, TISSUE.k])


@pytest.fixture(scope="module")
def noisy():
    return record(simulate(TISSUE, CTRL, duration=4.0, noise=Noise.angles(40, seed=0)))


def test_realistic_accuracy_and_honest_sigma(noisy):
    # pilot calibration of r on the same record (Newey-West sandwich over 4 windows)
    reg = build_regression(noisy, joints="2")
    lag = 4 * Differentiator().window_samples(1e-4)
    r = float(effective_noise_variance(reg.y, reg.phi, max_lag=lag)[0])
    hist = run(KalmanRLS(r=r, joints="2"), noisy)
    last = hist.iloc[-1]
    est = last[["c", "k"]].to_numpy(float)
    sd = last[["c_std", "k_std"]].to_numpy(float)
    assert np.all(np.abs(est / TRUTH - 1) <= [0.02, 0.01])
    assert np.all(np.abs(est - TRUTH) <= 2 * sd)  # the 2-sigma interval covers the truth
    assert np.all(sd / TRUTH < 0.01)  # and is informative
    # the plain residual variance would be overconfident (that is why r is calibrated)
    plain = float(np.var(reg.y[:, 0] - reg.phi[:, 0] @ est))
    assert r > 3 * plain
