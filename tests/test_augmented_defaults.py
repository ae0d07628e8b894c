"""The EKF/UKF with their defaults: started from the calibration, honest sigmas, divergence is a DivergedError.

Short (0.5 s) noisy open-loop and closed-loop records: the figures of issue 7 on 4 s records are
``benchmarks/bench_augmented.py accuracy``; here the same properties, fast.
"""

import numpy as np
import pytest

from benchmarks._filter_records import make_record
from estimators import create
from estimators.augmented import LOG_STD_MAX
from estimators.base import Context
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.calibrate import Calibration
from microgrip.errors import DivergedError
from microgrip.params import GripperParams, Tissue

TISSUE = Tissue(1e-6, 4e-5)  # soft: k of the order of the issue's "k = 3.7e-22 +- 8.5e-22 for 4e-5"
TRUTH = np.array([TISSUE.c, TISSUE.k])


@pytest.fixture(scope="module", params=["open", "grip"])
def calibrated(request):
    rec = make_record(request.param, TISSUE, 10_000.0, 0.5, 40.0, seed=11)
    return rec, calibrate(rec, hold="cubic")


@pytest.fixture(scope="module")
def runs(calibrated):
    rec, cal = calibrated
    out = {}
    for name in ("ekf", "ukf"):
        est = create(name)
        hist = run(est, rec, calibration=cal, bound=True)
        out[name] = est, hist
    return out


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_default_start_is_the_calibrations_estimate(name, calibrated, runs):
    rec, cal = calibrated
    est, hist = runs[name]
    ini = est.initialisation
    assert ini["how"].startswith("the calibration's first estimate")
    np.testing.assert_allclose(ini["params"], cal.initial, rtol=1e-12)
    # the prior: the fit's covariance in log units, inflated 100 times (capped at the broad std)
    want = np.minimum(np.sqrt(np.diag(cal.initial_cov)) / np.asarray(cal.initial) * 10.0, LOG_STD_MAX)
    np.testing.assert_allclose(ini["prior_log_std"], want, rtol=1e-9)
    # before the first window completes, the read-out is that prior's median, never a preset
    np.testing.assert_allclose(hist[["c", "k"]].iloc[0].to_numpy(), cal.initial, rtol=1e-12)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_sigma_is_honest_and_near_the_crlb(name, runs):
    est, hist = runs[name]
    w = est.estimate
    sd = np.sqrt(np.diag(est.covariance))          # the filter's own, not the runner's floored std
    crlb = hist[["c_crlb", "k_crlb"]].iloc[-1].to_numpy()
    assert np.all(hist[["c", "k"]].to_numpy() > 0)  # log-parametrised: never a negative or 1e-22 stiffness
    assert np.all(np.abs(w - TRUTH) <= 3 * sd), (w, sd)
    assert np.all((0.7 * crlb <= sd) & (sd <= 1.5 * crlb)), (sd, crlb)  # efficient, not overconfident


def test_ekf_and_ukf_agree(runs):
    (e, _), (u, _) = runs["ekf"], runs["ukf"]
    sd = np.sqrt(np.diag(e.covariance))
    assert np.all(np.abs(e.estimate - u.estimate) <= 0.2 * sd)
    np.testing.assert_allclose(np.diag(u.covariance), np.diag(e.covariance), rtol=0.1)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_wrong_units_never_end_in_a_traceback(name, calibrated):
    """Torques in uN m taken for N m: a DivergedError of one line with a hint, or (the outlier gate
    absorbing the misfit into the jaw state) finite, positive estimates with the misfit flagged."""
    rec, cal = calibrated
    est = create(name)
    est.reset(Context(GripperParams(), rec.dt, tuple(rec.theta[0]), cal))
    try:
        est.run_batch(rec.t, rec.theta, rec.tau * 1e6)
    except DivergedError as exc:
        msg = str(exc)
        assert "\n" not in msg and "try:" in msg and "diverged at t =" in msg
        return
    assert np.all(np.isfinite(est.estimate) & (est.estimate > 0))
    assert est.outliers > 100  # the innovations said the model does not fit


def test_calibration_without_first_estimate_falls_back_to_the_window_fit(calibrated):
    rec, cal = calibrated
    bare = Calibration(sigma_theta=cal.sigma_theta, hold=cal.hold, rate=cal.rate)
    est = create("ekf")
    est.reset(Context(GripperParams(), rec.dt, tuple(rec.theta[0]), bare))
    est.run_batch(rec.t, rec.theta, rec.tau)
    assert est.initialisation["how"].startswith("output-error fit of the first")
    sd = np.sqrt(np.diag(est.covariance))
    assert np.all(np.abs(est.estimate - TRUTH) <= 3 * sd)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_reopen_restarts_from_a_window_fit_and_keeps_the_estimate_meanwhile(name, calibrated):
    rec, cal = calibrated
    est = create(name)
    est.reset(Context(GripperParams(), rec.dt, tuple(rec.theta[0]), cal))
    n = rec.n // 2
    est.run_batch(rec.t[:n], rec.theta[:n], rec.tau[:n])
    assert est.initialisation["how"].startswith("the calibration's first estimate")
    w, narrow = est.estimate, est.log_covariance
    est.reopen()
    # meanwhile: the estimate kept, the broad prior's covariance (the new sample is unknown)
    np.testing.assert_allclose(est.estimate, w, rtol=1e-12)
    assert not est.started
    np.testing.assert_allclose(np.diag(est.log_covariance), LOG_STD_MAX ** 2, rtol=1e-12)
    assert np.all(np.diag(est.log_covariance) > 10 * np.diag(narrow))
    # then a fresh start from the next window's own fit (not the whole record's calibration),
    # and the rest of the record narrows it as before
    est.run_batch(rec.t[n:], rec.theta[n:], rec.tau[n:])
    assert est.started
    assert est.initialisation["how"].startswith("output-error fit of the first")
    sd = np.sqrt(np.diag(est.covariance))
    assert np.all(np.abs(est.estimate - TRUTH) <= 3 * sd)


def test_default_step_does_not_read_numerical_damping_as_tissue_damping():
    # a lightly damped sample (c ~ 4e-9 N s/m): at one Radau step per sample (10 kHz) Radau IIA's
    # numerical damping of the jaw modes took the place of c, which came out 14 sigma low at 60 dB;
    # at the output-error fit's step (the default, 2 per sample) the filter covers the truth
    tissue = Tissue(3.7e-9, 1.4e-3)
    rec = make_record("open", tissue, 10_000.0, 1.0, 60.0, seed=5)
    cal = calibrate(rec)
    z = {}
    for ns in (None, 1):
        last = run(create("ekf", substeps=ns), rec, calibration=cal, audit=False).iloc[-1]
        z[ns] = (last["c"] - tissue.c) / last["c_std"]
    assert abs(z[None]) < 3.0
    assert z[1] < -5.0


def test_zener_filter_without_a_fit_in_its_calibration_starts_at_the_truth():
    # a Zener sample (the recognition benchmark's kidney class), open loop, 40 dB, the calibration
    # holding the noise level only: the filter's first-window output-error fit, given that noise
    # level, used to run out of its budget at a wrong point (k_e 5e-3, c_m 1e-11 for 8e-4, 3e-5),
    # and the filter stayed off with residuals 1.6-7 times the noise; a fit stopped far from the
    # noise now retries from the grid of starts
    from microgrip.controller import OpenLoop
    from microgrip.measure import Noise
    from microgrip.records import record_from_frame
    from microgrip.signals import Multisine
    from microgrip.simulate import simulate
    from microgrip.tissue import Zener

    tissue = Zener(k_e=8e-4, k_m=3e-5 / 5e-3, c_m=3e-5)
    df = simulate(tissue, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=0)), duration=0.5,
                  rate=10_000.0, noise=Noise.angles(40.0, seed=1000))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
    cal = calibrate(rec, hold="cubic", fit=False)
    assert cal.initial is None
    est = create("ekf", model="zener")
    hist = run(est, rec, calibration=cal, bound=False, audit=False)
    assert est.initialisation["how"].startswith("output-error fit of the first")
    sd = np.sqrt(np.diag(est.covariance))
    assert np.all(np.abs(est.estimate - tissue.as_array()) <= 3 * sd)
    noise = np.array([(df.theta2 - df.theta2_true).std(), (df.theta4 - df.theta4_true).std()])
    late = hist[["residual_1", "residual_2"]].to_numpy()[2000:]
    np.testing.assert_allclose(late.std(axis=0), noise, rtol=0.15)  # the filter follows the angles


def test_the_hunt_crossley_ukf_agrees_with_the_output_error_fit():
    # the simplex's points (points='auto' on a narrow start) ran along the k delta^n ridge: on this
    # sample (2 s) k was 18 of its sigmas off (-8 %) with the sigma at the bound, on 0.5 s 5 of them;
    # Merwe's stay with the fit
    from microgrip.controller import OpenLoop
    from microgrip.measure import Noise
    from microgrip.records import record_from_frame
    from microgrip.signals import Multisine
    from microgrip.simulate import simulate
    from microgrip.tissue import HuntCrossley

    tis = HuntCrossley(k=4.07, b=4.13e4, n=1.509)
    df = simulate(tis, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=0)), duration=0.5,
                  rate=10_000.0, noise=Noise.angles(40, seed=300))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
    cal = calibrate(rec, model="hunt-crossley", hold="cubic")  # a continuous torque: the hold known
    auto = run(create("ukf", model="hunt-crossley"), rec, calibration=cal, audit=False).iloc[-1]
    merwe = run(create("ukf", model="hunt-crossley", points="merwe"), rec, calibration=cal, audit=False).iloc[-1]
    simplex = run(create("ukf", model="hunt-crossley", points="simplex"), rec, calibration=cal, audit=False).iloc[-1]
    for p, v in zip(("k", "b", "n"), cal.initial, strict=True):
        assert auto[p] == merwe[p]
        assert abs(auto[p] - v) < 0.5 * auto[f"{p}_std"], (p, auto[p], v)  # the record's ML fit
        assert abs(auto[p] - getattr(tis, p)) < 3 * auto[f"{p}_std"]
    assert abs(simplex["k"] - cal.initial[0]) > 3 * simplex["k_std"]  # what 'auto' was: why it is not
