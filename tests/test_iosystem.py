"""Estimators as discrete python-control blocks (estimators.iosystem): the interconnected loop gives
the estimates of estimators.runner.run on the same record, the block's state is python-control's,
and bad settings are one-line SettingErrors."""

import warnings

import control as ct
import numpy as np
import pandas as pd
import pytest

from estimators import create, iosystem
from estimators.iosystem import estimating_loop
from estimators.runner import run
from microgrip.calibrate import Calibration
from microgrip.controller import SafeGrip
from microgrip.errors import SettingError
from microgrip.records import record_from_frame
from microgrip.regressors import Differentiator

DT = 1e-4
SIGMA = 1e-7
CAL = Calibration(sigma_theta=(SIGMA, SIGMA), hold="zoh", rate=1.0 / DT)


def _grid(n: int) -> np.ndarray:
    # the uniform grid a Record rebuilds from its first and last stamps (t0 + span i / (n - 1)):
    # python-control then hands the block the very time stamps run() sees
    return ((n - 1) * DT) * (np.arange(n, dtype=float) / (n - 1))


def _loop_and_run(name: str, n: int, seed: int):
    noise = SIGMA * np.random.default_rng(seed).standard_normal((n, 2))
    block = iosystem(name, DT, calibration=CAL, theta0=tuple(noise[0]))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Unused output")  # gripper.u_dot is not routed anywhere
        loop = estimating_loop(block, SafeGrip(discrete=True), dt=DT, noise=noise)
    x0 = np.concatenate([np.zeros(loop.nstates - block.nstates), block.x0])
    resp = ct.input_output_response(loop, _grid(n), 0.0, x0)
    out = pd.DataFrame(resp.outputs.T, columns=resp.output_labels)
    rec = record_from_frame(out[["theta2", "theta4", "tau2", "tau4"]].assign(t=resp.time))
    hist = run(create(name), rec, calibration=CAL, bound=False)
    return block, out, hist


@pytest.fixture(scope="module", params=["rls", "ekf"])
def loop_run(request):
    n = 400 if request.param == "rls" else 200
    return request.param, *_loop_and_run(request.param, n, seed=10)


def _aligned(block, out, hist, col):
    """(block output, run history) of the same record samples: the block's output lags the
    history by block.delay samples, and regression histories start at record row M."""
    d = block.delay
    m = d - 1  # regression: the first history row is record row M; state estimators: M = 0
    blk = out[col].to_numpy()[m + d:]
    ref = hist[col].to_numpy()[:len(blk)]
    return blk, ref


@pytest.mark.filterwarnings("ignore:Unused output")
def test_interconnected_loop_gives_runner_estimates(loop_run):
    name, block, out, hist = loop_run
    w0 = np.asarray(create(name).settings["w0"])
    for j, col in enumerate(("c", "k")):
        blk, ref = _aligned(block, out, hist, col)
        assert len(blk) == len(hist) - 1  # the last sample's estimate is in the final state only
        assert np.isfinite(blk).all()
        np.testing.assert_allclose(blk, ref, rtol=1e-9, atol=0)
        assert abs(ref[-1] - w0[j]) > 1e-3 * abs(w0[j])  # the estimate moved: not a trivial equality
    for col in ("c_std", "k_std"):
        blk, ref = _aligned(block, out, hist, col)
        np.testing.assert_allclose(blk, ref, rtol=1e-9, atol=0)


@pytest.mark.filterwarnings("ignore:Unused output")
def test_loop_feeds_the_estimator_what_the_controller_read(loop_run):
    name, block, out, hist = loop_run
    # the measured angles (with noise) are what run() saw; the held torque is the controller's
    assert np.all(np.abs(out["tau2"].to_numpy()) > 0)
    assert np.array_equal(out["tau4"].to_numpy(), np.zeros(len(out)))


# ukf has a packer too, left out here: its kernels compile for ~20 s per process
@pytest.mark.parametrize("name", ["rls", "kf", "ekf"])
def test_update_is_a_pure_function_of_the_state(name):
    rng = np.random.default_rng(3)
    block = iosystem(name, DT, calibration=CAL)
    u = np.array([1e-6, -2e-7, -5e-10, 0.0])
    n = 70  # > 2 M + 1 = 55: the regression block absorbs rows too
    x = block.x0
    states = [x]
    for k in range(n):
        x = block._rhs(k * DT, x, u + 1e-7 * rng.standard_normal(4) * np.array([1, 1, 0, 0]))
        states.append(x)
    k = n - 3
    again = block._rhs(k * DT, states[k], u)
    block._rhs(5 * DT, states[5], -u)  # other states through the same closure in between
    block._rhs(n * DT, states[n], 2 * u)
    assert np.array_equal(block._rhs(k * DT, states[k], u), again)
    assert np.array_equal(block._out(0.0, states[n], u), states[n][:4])  # outputs: the read-out
    assert not np.array_equal(states[n][:2], block.x0[:2])  # the estimate moved


def test_centre_is_the_interior_of_apply():
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.standard_normal((300, 4)), axis=0) * 1e-6
    diff = Differentiator()
    m = diff.margin(DT)
    full = diff.apply(x, DT)
    kern = diff.centre_kernels(DT)
    for k in (m, 150, 300 - m - 1):
        got = diff.centre(x[k - m:k + m + 1], kern)
        for a, b in zip(got, full, strict=True):
            assert np.array_equal(a, b[k])


def _one_line(exc):
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


@pytest.mark.parametrize("dt", [0.0, -1e-4, float("nan"), float("inf")])
def test_non_positive_dt_is_a_setting_error(dt):
    with pytest.raises(SettingError) as exc:
        iosystem("rls", dt)
    assert "dt" in _one_line(exc)


def test_dt_that_does_not_match_is_a_setting_error():
    with pytest.raises(SettingError) as exc:
        iosystem("ekf", 2e-4, calibration=CAL)
    assert "does not match" in _one_line(exc)
    block = iosystem("rls", DT)
    with pytest.raises(SettingError) as exc:
        estimating_loop(block, SafeGrip(discrete=True), dt=2e-4)
    assert "does not match" in _one_line(exc)


def test_unknown_or_unsuitable_estimator_is_a_setting_error():
    with pytest.raises(SettingError) as exc:
        iosystem("no-such-estimator", DT)
    assert "unknown estimator" in _one_line(exc)
    with pytest.raises(SettingError) as exc:
        iosystem("oe", DT, calibration=CAL)
    assert "whole record" in _one_line(exc)
    with pytest.raises(SettingError) as exc:
        iosystem(object(), DT)
    _one_line(exc)


def _ekf_against_linear_kf(tau2: float, n: int = 300):
    """The ekf block with the parameters known (log prior std 1e-9) against python-control's
    create_estimator_iosystem on the gripper linearised at rest (zoh), same Q, R, P0, same data.
    Returns the largest difference of the corrected jaw estimates (per state, over that state's
    largest value) and of the covariance diagonal (relative)."""
    from estimators.augmented import _Model
    from microgrip.dynamics import gripper_system
    from microgrip.params import GripperParams, Tissue

    g, tis, tn = GripperParams(), Tissue(8.4e-6, 2.5e-3), 1e-13
    lin = ct.linearize(gripper_system(g, tis), np.zeros(4), np.zeros(2), params=tis.as_params())
    sysd = ct.c2d(ct.ss(lin.A, lin.B, lin.C[:2], lin.D[:2]), DT, "zoh")
    # the jaws' process noise enters as 4 extra inputs (G = I) with the EKF's discrete Q
    sysa = ct.ss(sysd.A, np.hstack([sysd.B, np.eye(4)]), sysd.C, np.hstack([sysd.D, np.zeros((2, 4))]), DT)
    v = (tn / np.array([g.I2, g.I4])) ** 2
    Q = np.zeros((4, 4))
    for j in range(2):
        Q[j, j], Q[j, j + 2], Q[j + 2, j + 2] = v[j] * DT ** 4 / 3, v[j] * DT ** 3 / 2, v[j] * DT ** 2
        Q[j + 2, j] = Q[j, j + 2]
    R = SIGMA ** 2 * np.eye(2)
    P0 = np.diag([SIGMA ** 2, SIGMA ** 2, 1.0, 1.0])  # the EKF's prior: theta0 +- sigma, rates 0 +- 1 rad/s
    kf = ct.create_estimator_iosystem(sysa, Q, R, P0=P0, control_indices=[0, 1], disturbance_indices=[2, 3, 4, 5])
    # a constant torque: the EKF's linear torque interpolation is then the zero-order hold of c2d
    est = create("ekf", w0=(tis.c, tis.k), log_std0=1e-9, max_log_step=None, torque_noise=tn, sigma_theta=SIGMA,
                 substeps=4, torque_interp="linear")
    block = iosystem(est, DT)
    T = np.arange(n) * DT
    tau = np.vstack([np.full(n, tau2), np.zeros(n)])
    plant = ct.input_output_response(gripper_system(g, tis, dt=DT), T, tau, np.zeros(4), params=tis.as_params())
    y = np.asarray(plant.outputs)[:2] + SIGMA * np.random.default_rng(5).standard_normal((2, n))
    xb = np.asarray(ct.input_output_response(block, T, np.vstack([y, tau]), block.x0).states)
    scale = _Model(g, (SIGMA, SIGMA), (tn, tn), (0.0, 0.0), 4).scale
    x_ekf = xb[4:8, 1:] * scale[:, None]  # x[k|k] after the update of sample k, k = 0..n-2
    P_ekf = xb[10:46, 1:].reshape(6, 6, -1)[:4, :4] * np.outer(scale, scale)[:, :, None]
    xs = np.asarray(ct.input_output_response(kf, T, np.vstack([y, tau]), [np.zeros(4), P0.ravel()]).states)
    C = sysd.C
    x_kf, P_kf = np.empty((4, n - 1)), np.empty((4, 4, n - 1))
    for k in range(n - 1):  # python-control's is the predictor x[k|k-1]: correct it with y[k]
        xh, P = xs[:4, k], xs[4:, k].reshape(4, 4)
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        x_kf[:, k] = xh + K @ (y[:, k] - C @ xh)
        P_kf[:, :, k] = (np.eye(4) - K @ C) @ P
    dx = np.max(np.abs(x_ekf - x_kf), axis=1) / np.max(np.abs(x_kf), axis=1)
    dP = max(np.max(np.abs(P_ekf[i, i] - P_kf[i, i]) / P_kf[i, i]) for i in range(4))
    return float(np.max(dx)), float(dP)


def test_ekf_with_known_parameters_is_python_controls_linear_kalman_filter():
    dx, dP = _ekf_against_linear_kf(-1e-10)  # ~5e-4 rad of jaw 2
    assert dx < 1e-4 and dP < 1e-4
    dx_small, _ = _ekf_against_linear_kf(-1e-11)
    # what is left is the gripper's nonlinearity (first order in the angles), not the filters
    assert dx_small < dx / 5
