"""Offline torque reconstruction: exact at the samples, band-limited accuracy between them, the same
trajectory as a finer record of the same analog torque, and an output-error fit and augmented
filters that are unbiased at 2 kHz (where the causal cubic biased c by 20-50 of OE's bound and
the filters' c by up to 13 of their sigma at 60 dB)."""

import numpy as np
import pytest

import estimators
from estimators.base import Context
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.errors import SettingError
from microgrip.integrate import default_substeps, simulate_record, torque_poly_fill
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.reconstruct import EDGE, SmoothTorque, simulate_sampled, smooth_torque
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


def test_smooth_torque_cubics_follow_the_analog_torque_between_samples():
    t, tau = _sampled(2000.0)
    tau2 = np.column_stack([tau, -0.5 * tau])
    st = SmoothTorque.from_record(t, tau2)
    assert st.cubics.shape == (len(t) - 1, 4, 2) and st.n == len(t) and st.dt == pytest.approx(5e-4)
    n = np.arange(EDGE, len(t) - EDGE - 1)
    causal = np.zeros((4, 2))
    worst, worst_causal = 0.0, 0.0
    for s_ in (0.0, 0.3, 0.7, 1.0):
        truth = np.array([EXC(v) for v in t[n] + s_ * 5e-4])
        cub = sum(st.cubics[n, i, 0] * s_ ** i for i in range(4))
        worst = max(worst, np.abs(cub - truth).max() / np.std(tau))
        cc = []
        for j in n:
            torque_poly_fill(3, tau2, j, 1.0, 1.0, causal)
            cc.append(sum(causal[i, 0] * s_ ** i for i in range(4)))
        worst_causal = max(worst_causal, np.abs(np.array(cc) - truth).max() / np.std(tau))
    assert worst < 5e-5                    # (the projection of the FIR reconstruction on cubics)
    assert worst_causal > 30 * worst       # the causal cubic an online filter has
    np.testing.assert_allclose(st.cubics[:, :, 1], -0.5 * st.cubics[:, :, 0], rtol=1e-12, atol=1e-30)
    assert (st.error < 5e-5 * np.std(tau2, axis=0)).all()


def _record_2k(seed):
    from microgrip.simulate import simulate

    df = simulate(TISSUE, OpenLoop(tau2=EXC), duration=1.0, rate=2000.0, noise=Noise.angles(60, seed=seed))
    return record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])


@pytest.mark.parametrize("method", ["ekf", "ukf"])
def test_augmented_filters_are_unbiased_at_2khz_offline(method):
    # run() gives the filters the record's band-limited torque; with the causal cubic their c was
    # 4-13 of its sigma off on such records
    rec = _record_2k(0)
    cal = calibrate(rec)
    last = run(estimators.create(method), rec, calibration=cal).iloc[-1]
    for name, truth in (("c", TISSUE.c), ("k", TISSUE.k)):
        assert last[f"{name}_std"] >= last[f"{name}_crlb"]
        assert abs(last[name] - truth) < 3.0 * last[f"{name}_std"], name


def test_filter_with_the_record_torque_equals_its_update_loop_and_refuses_other_samples():
    rec = _record_2k(1)
    cal = calibrate(rec)
    g = GripperParams()
    ctx = Context(gripper=g, dt=rec.dt, theta0=tuple(rec.theta[0]), calibration=cal,
                  smooth_torque=SmoothTorque.from_record(rec.t, rec.tau))
    n = 400
    a = estimators.create("ekf")
    a.reset(ctx)
    res = a.run_batch(rec.t[:n], rec.theta[:n], rec.tau[:n])
    b = estimators.create("ekf")
    b.reset(ctx)
    for i in range(n):
        b.update(rec.t[i], rec.theta[i], rec.tau[i])
    np.testing.assert_allclose(b.estimate, res.estimate[-1], rtol=1e-9)
    # ... and differs from the causal cubic's run (the cubics are used)
    c = estimators.create("ekf")
    c.reset(Context(gripper=g, dt=rec.dt, theta0=tuple(rec.theta[0]), calibration=cal))
    other = c.run_batch(rec.t[:n], rec.theta[:n], rec.tau[:n]).estimate[-1]
    assert np.abs(other / res.estimate[-1] - 1).max() > 1e-9
    # samples that are not the record's (here: shifted by half a step) are refused
    d = estimators.create("ekf")
    d.reset(ctx)
    with pytest.raises(SettingError, match="smooth_torque"):
        d.run_batch(rec.t[:n] + 0.5 * rec.dt, rec.theta[:n], rec.tau[:n])
    with pytest.raises(SettingError, match="smooth_torque"):
        Context(gripper=g, dt=2 * rec.dt, smooth_torque=ctx.smooth_torque)
