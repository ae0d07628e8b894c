"""hc-rls: the log-linearised RLS of Hunt-Crossley (k, b, n) (estimators/hc_rls.py)."""

import warnings

import numpy as np
import pytest

import estimators
from estimators.calibration import calibrate
from estimators.checks import TISSUE_HC, reference_record_hc
from estimators.hc_rls import DELTA_REF, V_REF, HuntCrossleyRLS, log_rows
from estimators.runner import run
from microgrip.calibrate import Calibration
from microgrip.controller import OpenLoop
from microgrip.errors import SettingError
from microgrip.measure import Noise
from microgrip.params import GripperParams
from microgrip.records import record_from_frame
from microgrip.regressors import build_regression
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TRUTH = TISSUE_HC.as_array()


def _record(seed, snr=40.0, duration=1.0):
    """TISSUE_HC always in contact (|b delta_dot / k| <~ 1), open loop, 10 kHz."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = simulate(TISSUE_HC, OpenLoop(tau2=Multisine(1e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed)),
                      duration=duration, noise=None if snr is None else Noise.angles(snr, seed=seed))
    return df, record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"hc {seed}")


def test_haddadi_rows_equal_batch_least_squares():
    """With the paper's linearisation and no weights the rows are fixed: the recursion is the
    regularised least squares of log_rows to rounding."""
    _, rec = _record(0)
    est = HuntCrossleyRLS(linearisation="haddadi", weighting="none", growth=0.0, sigma_force=2e-11, p0=1e4)
    reg = build_regression(rec, joints="2", differentiator=est.differentiator, hold="cubic", rows="force")
    est.reset(estimators.Context(GripperParams(), rec.dt))
    est.run_batch(reg.y, reg.phi)
    margin = est.differentiator.margin(rec.dt)
    z, H, _ = log_rows(reg.y, reg.phi[:, :, 1], reg.phi[:, :, 0], [2e-11], 5.0, margin)
    assert len(z) == est.rows_used > 1000
    k0, b0, n0 = est.settings["w0"]
    th0 = np.array([np.log(k0) + n0 * np.log(DELTA_REF), n0, b0 / k0 * V_REF])
    R = np.eye(3) / 1e4 + H.T @ H
    theta = np.linalg.solve(R, th0 / 1e4 + H.T @ z)
    k = np.exp(theta[0] - theta[1] * np.log(DELTA_REF))
    want = np.array([k, theta[2] / V_REF * k, theta[1]])
    np.testing.assert_allclose(est.estimate, want, rtol=1e-9)
    cov = HuntCrossleyRLS(linearisation="haddadi", weighting="none", growth=0.0, sigma_force=2e-11, p0=1e4,
                          covariance="p")
    cov.reset(estimators.Context(GripperParams(), rec.dt))
    cov.run_batch(reg.y, reg.phi)
    J = np.array([[k, -k * np.log(DELTA_REF), 0], [want[1], -want[1] * np.log(DELTA_REF), k / V_REF], [0, 1, 0]])
    np.testing.assert_allclose(cov.covariance, J @ np.linalg.inv(R) @ J.T, rtol=1e-7)


def test_noise_free_recovery():
    """Exact rates (no smoothing): (k, b, n) to 1e-4; derived rates on exact angles: to 2 % (the
    smoothed force is not the model at the smoothed states, the estimator's floor)."""
    rec = reference_record_hc()
    reg = build_regression(rec, joints="2", derivatives="measured", rows="force")
    est = HuntCrossleyRLS()
    est.reset(estimators.Context(GripperParams(), rec.dt, calibration=Calibration((0.0, 0.0), "cubic", rec.rate)))
    est.run_batch(reg.y, reg.phi)
    np.testing.assert_allclose(est.estimate, TRUTH, rtol=1e-4)
    _, clean = _record(0, snr=None)
    h = run(HuntCrossleyRLS(), clean, calibration=calibrate(clean, hold="cubic", fit=False), bound=False)
    np.testing.assert_allclose(h.iloc[-1][["k", "b", "n"]].to_numpy(float), TRUTH, rtol=2e-2)


def test_covers_the_truth_on_noisy_records():
    """40 dB, four seeds: every parameter within 2 reported sigma (measured |z| <= 1.6)."""
    for seed in range(4):
        _, rec = _record(seed)
        h = run(estimators.create("hc-rls"), rec, calibration=calibrate(rec, hold="cubic", fit=False), bound=False)
        last = h.iloc[-1]
        for p, v in zip(("k", "b", "n"), TRUTH, strict=True):
            assert abs(last[p] - v) <= 2 * last[f"{p}_std"], (seed, p, last[p], v, last[f"{p}_std"])


def test_runner_adds_the_hunt_crossley_bound():
    df, rec = _record(1, duration=0.5)
    x0 = tuple(df[["theta2_true", "theta4_true"]].iloc[0]) + (0.0, 0.0)
    cal = Calibration(calibrate(rec, hold="cubic", fit=False).sigma_theta, "cubic", rec.rate, initial=tuple(TRUTH),
                      initial_state=x0, model="hunt-crossley")
    h = run(estimators.create("hc-rls"), rec, calibration=cal)
    for p in ("k", "b", "n"):
        bound = h[f"{p}_crlb"].to_numpy()
        assert np.isfinite(bound[-1]) and 0 < bound[-1] < 0.1 * abs(h[p].iloc[-1])
        assert h[f"{p}_std"].iloc[-1] >= bound[-1]


def test_detection_residual_is_the_force_residual():
    _, rec = _record(2, duration=0.3)
    h = run(estimators.create("hc-rls"), rec, calibration=calibrate(rec, hold="cubic", fit=False), bound=False)
    r = h["residual"].to_numpy()[-1000:]
    sigma = estimators.create("hc-rls")
    sigma.reset(estimators.Context(GripperParams(), rec.dt, calibration=calibrate(rec, hold="cubic", fit=False)))
    # converged: the a priori force residual is the force noise plus the smoothing mismatch, not the force
    assert np.std(r) < 10 * sigma._sigma[0]


@pytest.mark.parametrize("bad", [
    {"joints": "3"}, {"linearisation": "taylor"}, {"weighting": "measured"}, {"snr_min": 0.5},
    {"snr_min": float("nan")}, {"window_s": -1e-3}, {"sigma_force": -1.0}, {"sigma_force": (1e-11, 1e-11)},
    {"p0": 0.0}, {"w0": (1.0, 0.0)}, {"w0": (-1.0, 0.0, 1.5)}, {"w0": (1.0, 0.0, 3.0)}, {"growth": -1.0},
    {"start": -1}, {"covariance": "sandwich"}, {"bandwidth": 1.5},
])
def test_bad_settings_raise(bad):
    with pytest.raises(SettingError):
        HuntCrossleyRLS(**bad)


def test_needs_reset_and_calibration():
    est = HuntCrossleyRLS()
    with pytest.raises(SettingError, match="reset"):
        est.estimate  # noqa: B018
    with pytest.raises(SettingError, match="sigma_force"):
        est.reset(estimators.Context(GripperParams(), 1e-4))
