"""Coloured angle noise (a sensor's bandwidth): the white-noise bound understates what an
estimator that assumes white noise reaches, and every method's sigma is floored at the bound times
the calibration fit's sandwich inflation (``estimators.calibration.residual_inflation``)."""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

import estimators
from estimators.calibration import calibrate, residual_inflation
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TISSUE = Tissue(3e-5, 8e-4)
PHI = 0.8  # AR(1) coefficient of the noise: correlation time ~4.5 samples


@pytest.fixture(scope="module")
def frame():
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=3))
    return simulate(TISSUE, ctrl, duration=1.0, rate=10_000.0)[["t", "theta2", "theta4", "tau2", "tau4"]]


def _noisy(frame, phi, seed):
    rng = np.random.default_rng(seed)
    df = frame.copy()
    for col in ("theta2", "theta4"):
        rms = float(np.sqrt(np.mean((df[col] - df[col].mean()) ** 2)))
        unit = lfilter([1.0], [1.0, -phi], rng.standard_normal(len(df))) * math.sqrt(1.0 - phi ** 2)
        df[col] = df[col] + 0.01 * rms * unit  # 40 dB, unit variance whatever phi
    return record_from_frame(df)


def test_coloured_noise_inflates_every_methods_floor_within_what_its_spectrum_allows(frame):
    rec = _noisy(frame, PHI, 7)
    cal = calibrate(rec)
    infl = residual_inflation(cal)
    assert infl is not None
    # the sandwich over the white bound is sqrt(S(f) / sigma^2) averaged over where the scores
    # live: AR(1) noise's spectrum over its variance runs from (1 - phi) / (1 + phi) at Nyquist to
    # (1 + phi) / (1 - phi) = 9 at 0, so the inflation is at most 3 (Bartlett weights shrink it)
    assert np.all(infl > 1.5) and np.all(infl < math.sqrt((1 + PHI) / (1 - PHI)) * 1.05), infl
    ekf = run(estimators.create("ekf"), rec, calibration=cal)
    oe = run(estimators.create("oe"), rec, calibration=cal)
    last, ref = ekf.iloc[-1], oe.iloc[-1]
    for j, p in enumerate(("c", "k")):
        assert last[f"{p}_std"] >= infl[j] * last[f"{p}_crlb"] * (1 - 1e-9)
        # two routes to the same honest sigma: oe's own sandwich on its refit and the floor
        assert last[f"{p}_std"] == pytest.approx(ref[f"{p}_std"], rel=0.1)
    assert ekf.attrs["floor_inflation"] == pytest.approx(list(infl))


def test_white_noise_leaves_the_floor_at_the_bound(frame):
    rec = _noisy(frame, 0.0, 7)
    cal = calibrate(rec)
    assert residual_inflation(cal) is None
    ekf = run(estimators.create("ekf"), rec, calibration=cal)
    assert "floor_inflation" not in ekf.attrs
    last = ekf.iloc[-1]
    for p in ("c", "k"):  # the ekf's own sigma is below the bound here: it sits on it
        assert last[f"{p}_std"] == pytest.approx(last[f"{p}_crlb"], rel=0.05)
