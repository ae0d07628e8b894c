"""Change detection (estimators.detect): the false-alarm rate it promises, on white and on coloured
Gaussian residuals; a clear change found quickly; no alarm on simulated constant tissue."""

import math
import warnings

import numpy as np
import pytest
import scipy.signal

import estimators
from estimators.calibration import calibrate
from estimators.detect import Detector, cusum, fit_whitener
from estimators.runner import run
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

DT = 1e-3  # 1 kHz keeps the statistical tests cheap: the threshold scales with log(rate / false-alarm rate)


def _noise(n, m, coloured, seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n + 40, m))
    if coloured:  # a differentiator's output: correlated over 11 lags, nulled at DC (as the regressions')
        k = scipy.signal.savgol_coeffs(11, 3, deriv=1)
        x = np.stack([np.convolve(x[:, j], k, mode="same") for j in range(m)], axis=1)
        if m > 1:
            x[:, 1] += 0.5 * x[:, 0]  # and correlated columns
    return x[40:] * 1e-15  # N m: the statistic must not depend on units


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("coloured", [False, True], ids=["white", "coloured"])
def test_false_alarm_rate_is_at_most_the_chosen_one(m, coloured):
    # Lorden: mean time between false alarms >= e^h samples, h = log(rate / chosen rate). With a
    # chosen rate of 1/s, 400 s of noise may raise at most ~400 alarms (Poisson, +4 sigma); the
    # bound is conservative, so far fewer are expected (17-50 measured), but the test asks only
    # for what is promised.
    det = Detector(false_alarms_per_s=1.0, warmup_s=0.01, reference_s=2.0)
    n = 400_000
    alarms = det.alarms(_noise(n, m, coloured, seed=10 * m + coloured), DT)
    expected = det.false_alarms_per_s * n * DT
    assert alarms.size <= expected + 4 * math.sqrt(expected), alarms.size


def test_the_default_rate_raises_no_alarm_on_long_coloured_noise():
    # 1 per 1000 s chosen; 1000 s of coloured noise at 1 kHz: P(any alarm) is small (~10 % by the
    # bound, far less in fact: the bound is ~10 times conservative here)
    alarms = Detector().alarms(_noise(1_000_000, 2, True, seed=3), DT)
    assert alarms.size <= 1, alarms


def test_whitened_statistic_is_chi_square_on_coloured_noise():
    x = _noise(200_000, 2, True, seed=5)
    s = Detector(reference_s=20.0).statistic(x, DT)
    s = s[np.isfinite(s)]
    assert abs(np.mean(s) / 2 - 1) < 0.05  # E chi2_m = m
    assert abs(np.var(s) / 4 - 1) < 0.1  # Var chi2_m = 2 m
    # the old blocks (the lag where the autocorrelation falls below 0.2) would have left it correlated:
    # the whitened statistic's lag-1 autocorrelation is ~0
    c = s - s.mean()
    assert abs(np.dot(c[1:], c[:-1]) / np.dot(c, c)) < 0.02


def test_fit_whitener_recovers_an_autoregression():
    rng = np.random.default_rng(7)
    e = scipy.signal.lfilter([1.0], [1.0, -0.9], rng.normal(size=50_000))[:, None]
    w = fit_whitener(e, 20)
    z = w(e)[w.order:, 0]
    assert w.order >= 1
    assert abs(w.coef[0, 0, 0] - 0.9) < 0.02
    assert abs(np.var(z) - 1) < 0.03
    assert abs(np.corrcoef(z[1:], z[:-1])[0, 1]) < 0.02


def test_cusum_matches_the_recursion():
    rng = np.random.default_rng(1)
    llr = rng.normal(-0.2, 1.0, 5000)
    for g0 in (0.0, 3.0):
        g, ref = g0, []
        for x in llr:
            g = max(0.0, g + x)
            ref.append(g)
        hit = np.flatnonzero(np.array(ref) > 6.0)
        a, last = cusum(llr, 6.0, g0)
        assert a == (int(hit[0]) if hit.size else None)
        a, last = cusum(llr, 1e9, g0)
        assert a is None and last == pytest.approx(ref[-1])


def test_a_clear_change_is_found_within_20_ms():
    # coloured noise, then a tone in the noise's weak band (a change adds phi^T dw, in the
    # excitation's band) with the noise's RMS: found within 20 ms, and no alarm before
    n, at = 20_000, 12_000
    x = _noise(n, 1, True, seed=9)
    t = np.arange(n) * DT
    x[at:, 0] += np.std(x) * np.sqrt(2) * np.sin(2 * np.pi * 20 * t[at:])
    alarms = Detector().alarms(x, DT)
    assert alarms.size >= 1 and at <= alarms[0] < at + 20, alarms


def test_a_nan_gap_is_skipped():
    x = _noise(20_000, 1, True, seed=11)
    x[5000:5100] = np.nan
    assert Detector().alarms(x, DT).size == 0


@pytest.mark.parametrize("field, value", [("false_alarms_per_s", 0.0), ("ratio", 1.0), ("warmup_s", -1.0),
                                          ("reference_s", float("nan")), ("max_order_s", 0.0)])
def test_bad_settings_are_one_error(field, value):
    with pytest.raises(MicrogripError):
        Detector(**{field: value})


@pytest.mark.parametrize("loop", ["open-loop", "digital-grip"])
def test_constant_tissue_raises_no_alarm(loop):
    # 3 s of constant Kelvin-Voigt tissue at 40 dB (the benchmark's records): the old detector
    # raised 2-3 false alarms in such a record, this one none (0 in 300 s in bench_false_alarms)
    ctrl = (OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=3)) if loop == "open-loop"
            else SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=3), discrete=True))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        df = simulate(Tissue(3e-5, 8e-4), ctrl, duration=3.0, noise=Noise.angles(40, seed=13))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=loop)
    cal = calibrate(rec, hold="cubic" if loop == "open-loop" else "zoh", fit=False)
    for method in ("rls", "kf"):
        h = run(estimators.create(method), rec, calibration=cal, detect=Detector(), bound=False)
        assert h.attrs["alarms_s"] == [], (method, h.attrs["alarms_s"])
        assert h.change.sum() == 0
