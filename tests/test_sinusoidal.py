"""The sinusoidal-excitation viscosity baseline: the lock-in against the phase-lag formula, the
frequency it finds, the estimate on a sine record against the truth and its audited sigma, and the
records it refuses."""

import math

import numpy as np
import pytest

import estimators
from estimators.calibration import calibrate
from estimators.runner import run
from estimators.sinusoidal import dominant_frequency, lock_in
from microgrip.controller import OpenLoop
from microgrip.errors import NotIdentifiableError, SettingError
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Sine

TISSUE = Tissue(2e-5, 1e-3)


def test_lock_in_gives_the_phase_lag_of_a_kelvin_voigt_force():
    # F = c u' + k u for u = a sin(w t): F / u = k + i w c at w, whatever the trend and offset
    w, a = 2 * math.pi * 17.0, 3e-6
    t = np.arange(0, 1.0, 1e-4)[: int(17 * 1e4 / 17.0 * 1.0)]
    t = t[t * 17.0 <= 17]  # whole periods
    u = a * np.sin(w * t) + 1e-6 + 2e-7 * t
    ud = a * w * np.cos(w * t) + 2e-7
    f = TISSUE.c * ud + TISSUE.k * u
    amp = lock_in(t, np.column_stack([f, u]), w)
    ratio = amp[0] / amp[1]
    assert ratio.real == pytest.approx(TISSUE.k, rel=1e-6)
    assert ratio.imag / w == pytest.approx(TISSUE.c, rel=1e-6)
    assert math.degrees(math.atan2(ratio.imag, ratio.real)) == pytest.approx(
        math.degrees(math.atan(w * TISSUE.c / TISSUE.k)), abs=1e-6)


def test_dominant_frequency_finds_the_sine_between_bins():
    dt = 1e-4
    t = np.arange(20000) * dt
    rng = np.random.default_rng(4)
    x = np.sin(2 * math.pi * 23.37 * t + 0.3) + 0.3 * np.sin(2 * math.pi * 71.0 * t) + 0.1 * rng.standard_normal(t.size)
    assert dominant_frequency(x, dt, 1.0) == pytest.approx(23.37, abs=0.01)
    assert math.isnan(dominant_frequency(x[:8], dt, 1.0))


@pytest.fixture(scope="module")
def sine_record():
    from microgrip.simulate import simulate

    df = simulate(TISSUE, OpenLoop(tau2=Sine(5e-11, 20.0, offset=-1e-10)), duration=1.0, rate=10000.0,
                  noise=Noise.angles(40, seed=8))
    return record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])


def test_a_sine_record_gives_the_tissue_within_its_audited_sigma(sine_record):
    cal = calibrate(sine_record)
    est = estimators.create("sinusoidal")
    last = run(est, sine_record, calibration=cal).iloc[-1]
    assert est.frequency == pytest.approx(20.0, rel=1e-3)
    for p in ("c", "k"):
        truth = getattr(TISSUE, p)
        assert abs(last[p] - truth) <= 3 * last[f"{p}_std"], p
        assert last[f"{p}_std"] >= last[f"{p}_crlb"]
        assert abs(last[p] - truth) < 0.02 * truth  # a 20 Hz sine at 40 dB pins both to ~1 %
    assert "c_bias" in last.index  # audited like the regressions


def test_records_it_cannot_read(sine_record):
    short = sine_record.window(0, 600)  # 60 ms: about one period of 20 Hz
    est = estimators.create("sinusoidal", frequency=20.0)
    with pytest.raises(NotIdentifiableError, match="periods"):
        run(est, short, calibration=calibrate(short, fit=False), bound=False)
    with pytest.raises(SettingError, match="frequency"):
        estimators.create("sinusoidal", frequency=-3.0)
    with pytest.raises(SettingError, match="blocks"):
        estimators.create("sinusoidal", blocks=1)
