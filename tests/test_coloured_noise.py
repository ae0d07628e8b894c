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


@pytest.fixture(scope="module")
def white(frame):
    rec = _noisy(frame, 0.0, 7)
    return rec, calibrate(rec)


def test_coloured_noise_inflates_every_methods_floor_within_what_its_spectrum_allows(frame):
    rec = _noisy(frame, PHI, 7)
    cal = calibrate(rec, hold="cubic")  # the simulator's smooth torque (the holds' choice: below)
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


def test_white_noise_leaves_the_floor_at_the_bound(white):
    rec, cal = white
    assert residual_inflation(cal) is None
    ekf = run(estimators.create("ekf"), rec, calibration=cal)
    assert "floor_inflation" not in ekf.attrs
    last = ekf.iloc[-1]
    for p in ("c", "k"):  # the ekf's own sigma is below the bound here: it sits on it
        assert last[f"{p}_std"] == pytest.approx(last[f"{p}_crlb"], rel=0.05)


def test_the_holds_weigh_by_their_likelihoods_and_their_spread_floors_every_sigma(white):
    from dataclasses import replace

    from estimators.calibration import _hold_std
    from estimators.oe import fit_output_error

    rec, cal = white
    sd = np.sqrt(np.diag(cal.initial_cov))
    # white noise at 10 kHz: the true 'cubic' ahead of 'linear' by tens, so the other holds weigh nothing
    assert cal.hold == "cubic" and np.all(np.array(cal.hold_std) < 1e-3 * sd)
    fits = {h: fit_output_error(rec, hold=h, start=cal.initial, start_state=cal.initial_state, fallback=False,
                                max_nfev=20, nsub=1) for h in ("linear", "cubic")}
    move = np.abs(fits["linear"].params - fits["cubic"].params)
    tie = {h: replace(f, loglik=0.0) for h, f in fits.items()}  # two holds the record cannot tell apart
    np.testing.assert_allclose(_hold_std(tie, tie["cubic"], None), move / math.sqrt(2), rtol=1e-12)
    gap = {"linear": replace(fits["linear"], loglik=-60.0), "cubic": tie["cubic"]}
    assert np.all(np.array(_hold_std(gap, gap["cubic"], None)) <= math.exp(-30) * move)
    # the runner floors every method's sigma at it
    wide = replace(cal, hold_std=(10 * sd[0], 0.0))
    last = run(estimators.create("ekf"), rec, calibration=wide).iloc[-1]
    assert last["c_std"] >= 10 * sd[0] and last["k_std"] == pytest.approx(last["k_crlb"], rel=0.05)
