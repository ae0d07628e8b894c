"""Random-walk Kalman RLS: equality with RLS (lam = 1), calibrated sigma on noisy data."""

import numpy as np
import pytest
from conftest import record

from estimators import Context, EstimatorError
from estimators.kalman import KalmanRLS
from estimators.rls import ForgettingFactorRLS
from estimators.runner import regression_noise, run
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
    kf = _loop(KalmanRLS(q=0.0, r=1.0, p0=p0, joints="both"), exact, 1500)
    rls = _loop(ForgettingFactorRLS(lam=1.0, p0=p0, windup_guard=False, joints="both"), exact, 1500)
    for (wk, pk, ek), (wr, pr, er) in zip(kf[1:], rls[1:], strict=True):
        np.testing.assert_allclose(wk, wr, rtol=1e-9)
        scale = np.sqrt(np.outer(np.diag(pr), np.diag(pr)))  # relative to the covariance's own scale
        assert np.max(np.abs(pk - pr) / scale) <= 1e-9
        # a residual is a difference of nearly equal terms: compare it on the scale of y
        np.testing.assert_allclose(ek, er, rtol=0, atol=1e-9 * np.max(np.abs(exact.y)))


def test_process_noise_inflates_covariance(exact):
    still = _loop(KalmanRLS(q=0.0, joints="both"), exact, 500)[-1][1]
    drift = _loop(KalmanRLS(q=1e-8, joints="both"), exact, 500)[-1][1]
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
    from estimators.calibration import calibrate

    cal = calibrate(noisy, fit=False)
    reg = build_regression(noisy, joints="2", hold=cal.hold)
    # r estimated from the data (r=None): the residuals' long-run variance, the order of a pilot
    # Newey-West calibration (which takes the worse of the two parameters' sandwich ratios)
    lag = 4 * Differentiator().window_samples(1e-4)
    r_pilot = float(effective_noise_variance(reg.y, reg.phi, max_lag=lag)[0])
    kf = KalmanRLS(joints="2")
    last = run(kf, noisy, calibration=cal, bound=False).iloc[-1]
    assert 0.25 < kf.noise_variance[0] / r_pilot < 1.0
    est = last[["c", "k"]].to_numpy(float)
    sd = last[["c_std", "k_std"]].to_numpy(float)
    assert np.all(np.abs(est / TRUTH - 1) <= [0.02, 0.01])
    assert np.all(sd / TRUTH < 0.01)  # informative
    # at 40 dB plain least squares attenuates c (errors in variables) by ~2 of its sigmas, which
    # the covariance does not cover: the 2.5-sigma interval still does
    assert np.all(np.abs(est - TRUTH) <= 2.5 * sd)
    # the filter's own P with the plain residual variance is overconfident: its 2-sigma interval
    # misses c
    plain = float(np.var(reg.y[:, 0] - reg.phi[:, 0] @ est))
    naive = run(KalmanRLS(joints="2", r=plain, covariance="p"), noisy, calibration=cal, bound=False).iloc[-1]
    sd_naive = naive[["c_std", "k_std"]].to_numpy(float)
    assert abs(naive["c"] - TRUTH[0]) > 2 * sd_naive[0]
    assert sd[0] > 1.5 * sd_naive[0] and sd[1] > sd_naive[1]
    # a tiny random walk (q) changes nothing: the q > 0 error propagation joins the q = 0 sandwich
    tiny = run(KalmanRLS(joints="2", q=1e-70), noisy, calibration=cal, bound=False).iloc[-1]
    np.testing.assert_allclose(tiny[["c_std", "k_std"]].to_numpy(float), sd, rtol=0.05)


def test_estimated_r_weights_the_noisier_joint_down(noisy):
    # joints='both' with r estimated per row: joint 1's row (noise ~20x) is weighted down, so
    # stacking does not spoil joint 2's estimate as equal weights (rls) do
    from estimators.calibration import calibrate
    from estimators.rls import ForgettingFactorRLS

    cal = calibrate(noisy, fit=False)
    kf = KalmanRLS(joints="both")
    both = run(kf, noisy, calibration=cal, bound=False).iloc[-1]
    r1, r2 = kf.noise_variance
    assert r1 > 30 * r2
    two = run(KalmanRLS(joints="2"), noisy, calibration=cal, bound=False).iloc[-1]
    equal = run(ForgettingFactorRLS(lam=1.0, p0=1e60, joints="both"), noisy, calibration=cal, bound=False).iloc[-1]
    for p in ("c", "k"):
        assert both[f"{p}_std"] <= 1.15 * two[f"{p}_std"]  # within the sampling error of the HAC sigma
        assert equal[f"{p}_std"] > 1.5 * both[f"{p}_std"]


def test_offline_weights_are_the_records_noise_level_not_an_overfitted_start():
    # paper sample 3 at 2 kHz, 40 dB (bench_fidelity's open-loop record, seed 0): learning r from
    # its own residuals, the filter's first few dozen samples (r ~1e-24 from an overfitted start)
    # outweighed the rest and kept c = -5.2e-8 +- 1.6e-9 N s/m for a true 8.4e-11 (z = -32). run()
    # weights each row by the record's level (Context.regression_noise) from the first sample.
    from estimators.calibration import calibrate

    tissue = paper_case(3)
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=0))
    rec = record(simulate(tissue, ctrl, duration=1.0, rate=2000.0, noise=Noise.angles(40.0, seed=2408827762)))
    cal = calibrate(rec)
    kf = KalmanRLS()
    last = run(kf, rec, calibration=cal, audit=False).iloc[-1]
    reg = build_regression(rec, joints="both", hold=cal.hold)
    np.testing.assert_array_equal(kf.noise_variance, regression_noise(reg, rec.dt))
    for p, true in (("c", tissue.c), ("k", tissue.k)):
        assert abs(last[p] - true) <= 3 * last[f"{p}_std"], p
        assert last[f"{p}_std"] >= last[f"{p}_crlb"]


def test_compiled_kernel_is_filterpys_update():
    # the kernel run by update()/run_batch() against filterpy's own predict()/update()
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(3)
    n = 300
    Phi = rng.standard_normal((n, 2, 2))
    Y = Phi @ np.array([0.3, -0.7]) + 0.05 * rng.standard_normal((n, 2))
    est = KalmanRLS(q=1e-3, r=(0.01, 0.04), p0=4.0, w0=(0.0, 0.0), covariance="p", joints="both")
    est.reset(CTX)
    res = est.run_batch(Y, Phi)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.zeros((2, 1))
    kf.P = np.eye(2)
    kf.F = np.eye(2)
    kf.Q = 1e-3 * np.eye(2)
    sd = np.sqrt([0.01, 0.04])
    for i in range(n):
        kf.predict()
        for j in range(2):
            kf.update(np.array([[Y[i, j] / sd[j]]]), H=Phi[i, j:j + 1] * (2.0 / sd[j]))
    np.testing.assert_allclose(res.estimate[-1], kf.x[:, 0] * 2.0, rtol=1e-12)
    np.testing.assert_allclose(res.covariance[-1], kf.P * 4.0, rtol=1e-12)


@pytest.mark.parametrize("q, covariance", [(0.0, "hac"), (1e-3, "hac"), (0.0, "p"), (1e-3, "p")])
def test_reopen_is_a_fresh_start_at_the_current_estimate(q, covariance):
    rng = np.random.default_rng(5)
    n, h = 600, 300
    Phi = rng.standard_normal((n, 2, 2))
    W = np.where(np.arange(n)[:, None] < h, [0.3, -0.7], [0.9, 0.2])
    Y = np.einsum("nij,nj->ni", Phi, W) + 0.05 * rng.standard_normal((n, 2))
    kw = dict(q=q, r=(0.01, 0.04), p0=4.0, covariance=covariance, bandwidth=5, joints="both")
    est = KalmanRLS(**kw)
    est.reset(CTX)
    est.run_batch(Y[:h], Phi[:h])
    w = est.estimate
    est.reopen()
    np.testing.assert_array_equal(est.estimate, w)
    np.testing.assert_allclose(est.covariance, 4.0 * np.eye(2), rtol=1e-12)
    after = est.run_batch(Y[h:], Phi[h:])
    fresh = KalmanRLS(**kw, w0=tuple(w))
    fresh.reset(CTX)
    ref = fresh.run_batch(Y[h:], Phi[h:])
    np.testing.assert_allclose(after.estimate, ref.estimate, rtol=1e-12)
    np.testing.assert_allclose(after.covariance, ref.covariance, rtol=1e-9)
    assert np.all(np.abs(after.estimate[-1] - [0.9, 0.2]) < 4 * np.sqrt(np.diag(after.covariance[-1])))


def test_reopen_restarts_the_estimated_noise_level(noisy):
    from estimators.calibration import calibrate

    cal = calibrate(noisy, fit=False)
    reg = build_regression(noisy, joints="2", hold=cal.hold)
    kf = KalmanRLS(joints="2")
    kf.reset(Context(GripperParams(), noisy.dt))
    half = len(reg.t) // 2
    kf.run_batch(reg.y[:half], reg.phi[:half])
    r = kf.noise_variance
    kf.reopen()
    np.testing.assert_array_equal(kf.noise_variance, [1.0])  # as at the start of a record
    np.testing.assert_allclose(kf.covariance, 1e20 * np.eye(2), rtol=1e-12)
    fresh = KalmanRLS(joints="2", w0=tuple(kf.estimate))
    fresh.reset(Context(GripperParams(), noisy.dt))
    after = kf.run_batch(reg.y[half:], reg.phi[half:])
    ref = fresh.run_batch(reg.y[half:], reg.phi[half:])
    np.testing.assert_array_equal(after.estimate, ref.estimate)  # a fresh start at the estimate
    np.testing.assert_array_equal(after.covariance, ref.covariance)
    # re-estimated from the new rows alone: never below the sensors' level (the same sensors), so the
    # sigma stays honest. Not close to it: the 107 rows under the restart's placeholder r = 1 and the
    # re-learning after the switch to the estimate leave residuals of the estimate's error (the
    # grip's regressors are large) in the long-run variance, which keeps them: 100x the level here
    # (numpy 2.4.6, numba 0.68.1; within 2x on earlier builds, where the same transient rounded apart)
    assert 0.5 < kf.noise_variance[0] / r[0] < 1e3
    assert np.all(np.abs(kf.estimate / TRUTH - 1) <= [0.03, 0.02])
    assert np.all(np.abs(kf.estimate - TRUTH) <= 2 * np.sqrt(np.diag(kf.covariance)))


def test_reopen_needs_reset():
    with pytest.raises(EstimatorError, match="reset"):
        KalmanRLS().reopen()


@pytest.mark.parametrize("bad", [(0.0,), (-1e-24, 1e-28), (float("nan"),), (1e-24, 1e-28, 1e-28), ("1e-24",), ()])
def test_bad_regression_noise_is_one_setting_error(bad):
    with pytest.raises(EstimatorError, match="Context.regression_noise"):
        Context(GripperParams(), 1e-4, regression_noise=bad)


def test_a_noise_level_of_other_rows_is_refused():
    kf = KalmanRLS(joints="2")
    with pytest.raises(EstimatorError, match="consumes 1 regression row"):
        kf.reset(Context(GripperParams(), 1e-4, regression_noise=(1e-24, 1e-28)))
    kf.reset(Context(GripperParams(), 1e-4, regression_noise=(1e-28,)))
    np.testing.assert_array_equal(kf.noise_variance, [1e-28])
