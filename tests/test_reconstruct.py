"""Offline torque reconstruction: exact at the samples, band-limited accuracy between them, the same
trajectory as a finer record of the same analog torque, and an output-error fit that is unbiased
at 2 kHz (where the causal cubic biased c by 20-50 of its bound at 60 dB)."""

import numpy as np
import pytest

import estimators
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.integrate import default_substeps, simulate_record
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.reconstruct import EDGE, simulate_sampled, smooth_torque
from microgrip.records import record_from_frame
from microgrip.signals import Multisine

EXC = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=3)
TISSUE = Tissue(2e-5, 1.2e-3)


def _sampled(rate, duration=0.5, ramp=0.0):
    """The multisine at ``rate``; with ``ramp`` (s) faded in smoothly from 0 (a record at rest)."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    w = np.where(t < ramp, np.sin(np.pi * t / (2 * ramp)) ** 2, 1.0) if ramp else np.ones_like(t)
    return t, w * np.array([EXC(v) for v in t])


def test_smooth_torque_is_exact_at_the_samples_and_band_limited_between():
    t, tau = _sampled(2000.0)
    m = 5
    fine = smooth_torque(np.column_stack([tau, 0.5 * tau]), m)
    assert fine.shape == ((len(t) - 1) * m + 1, 2)
    np.testing.assert_array_equal(fine[::m, 0], tau)
    truth = np.array([EXC(v) for v in np.arange(fine.shape[0]) / (m * 2000.0)])
    err = np.abs(fine[:, 0] - truth) / np.std(tau)
    inner = slice(EDGE * m, -EDGE * m)
    assert err[inner].max() < 2e-5          # the FIR reconstruction (the causal cubic: 2e-3 RMS)
    assert err.max() < 5e-3                 # the spline at the ends
    np.testing.assert_allclose(fine[:, 1], 0.5 * fine[:, 0], rtol=1e-12, atol=0)


def test_offline_simulation_matches_a_finer_record_of_the_same_torque():
    g = GripperParams()
    # a torque faded in from rest, so that both records start exactly (the ends use the spline)
    t2, tau2 = _sampled(2000.0, ramp=0.02)
    t10, tau10 = _sampled(10000.0, ramp=0.02)
    zeros = np.zeros(4)
    p = TISSUE.as_array()
    coarse, _ = simulate_sampled(zeros, np.column_stack([tau2, 0 * tau2]), "cubic", 1 / 2000.0,
                                 default_substeps(1 / 2000.0, g), TISSUE.model_id, p, g.as_array())
    ref, _ = simulate_record(zeros, np.column_stack([tau10, 0 * tau10]), "cubic", 1e-4, 4, TISSUE.model_id, p,
                             g.as_array())
    ref = ref[::5]
    # after the start's transient (the two records' different start-up interpolations ring in the
    # lightly damped jaw 4 for ~0.1 s) and before the end spline (2e-4 of the torque)
    inner = slice(200, -EDGE)
    scale = np.abs(ref[:, :2]).max(axis=0)
    err = np.abs(coarse[inner, :2] - ref[inner, :2]).max(axis=0) / scale
    assert (err < 2e-5).all()
    # the causal cubic on the coarse grid, for contrast, is two orders of magnitude further off
    causal, _ = simulate_record(zeros, np.column_stack([tau2, 0 * tau2]), "cubic", 1 / 2000.0, 5,
                                TISSUE.model_id, p, g.as_array())
    err_causal = np.abs(causal[inner, :2] - ref[inner, :2]).max(axis=0) / scale
    assert (err_causal > 100 * err).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_output_error_is_unbiased_at_2khz_on_a_smooth_torque(seed):
    from microgrip.simulate import simulate

    df = simulate(TISSUE, OpenLoop(tau2=EXC), duration=1.0, rate=2000.0, noise=Noise.angles(60, seed=seed))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
    cal = calibrate(rec)
    assert cal.hold == "cubic"
    last = run(estimators.create("oe"), rec, calibration=cal).iloc[-1]
    for name, truth in (("c", TISSUE.c), ("k", TISSUE.k)):
        assert last[f"{name}_std"] >= last[f"{name}_crlb"]
        assert abs(last[name] - truth) < 3.0 * last[f"{name}_std"], name
