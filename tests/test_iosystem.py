"""Estimators as discrete python-control blocks (estimators.iosystem): the interconnected loop gives
the estimates of estimators.runner.run on the same record, the block's state is python-control's,
and bad settings are one-line SettingErrors."""

import warnings

import control as ct
import numpy as np
import pandas as pd
import pytest

from estimators import create, iosystem
from estimators.base import Context
from estimators.iosystem import estimating_loop
from estimators.runner import history_frame, run
from microgrip.calibrate import Calibration
from microgrip.controller import SafeGrip
from microgrip.errors import SettingError
from microgrip.measure import ChannelNoise, Noise
from microgrip.params import GripperParams, Tissue
from microgrip.records import record_from_frame
from microgrip.regressors import Differentiator, build_regression
from microgrip.simulate import simulate

DT = 1e-4
SIGMA = 1e-7
CAL = Calibration(sigma_theta=(SIGMA, SIGMA), hold="zoh", rate=1.0 / DT)


def _grid(n: int) -> np.ndarray:
    # the uniform grid a Record rebuilds from its first and last stamps (t0 + span i / (n - 1)):
    # python-control then hands the block the very time stamps run() sees
    return ((n - 1) * DT) * (np.arange(n, dtype=float) / (n - 1))


def _record_dt(n: int) -> float:
    """The sample period a Record of ``_grid(n)`` carries: span / (n - 1), which can be DT plus an ulp
    (n = 400: 1.0000000000000002e-4). The block must run at that very float: the derivative kernels
    scale with 1/dt and 1/dt^2, and kf's estimated noise level (~1e-30 (N m)^2 from its sample L + 1
    on) turns a 1-ulp difference in its rows into an O(1) one in its estimate (run() itself does the
    same between two records one ulp of dt apart)."""
    t = _grid(n)
    return record_from_frame(pd.DataFrame({"t": t, "theta2": 0 * t, "theta4": 0 * t, "tau2": 0 * t,
                                           "tau4": 0 * t})).dt


#: Estimators and settings of the equality tests: window short enough to slide (and to rebuild its
#: sums) within the records here; kf weighted by a given noise level (of the order of these records'),
#: as run() weights it by the record's own (Context.regression_noise), which a block fed sample by
#: sample cannot know: the block's learnt level is checked against the estimator's own online loop
#: (test_block_on_a_record_gives_runner_estimates_over_thousands_of_samples).
SETTINGS = {"rls": {}, "kf": {"r": (6e-28, 1.2e-27)}, "ng": {}, "gradient": {},
            "window": {"length": 150, "recompute": 64}}


def _loop_and_run(name: str, n: int, seed: int, settings: dict | None = None):
    settings = SETTINGS[name] if settings is None else settings
    noise = SIGMA * np.random.default_rng(seed).standard_normal((n, 2))
    dt = _record_dt(n)
    block = iosystem(create(name, **settings), dt, calibration=CAL, theta0=tuple(noise[0]))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Unused output")  # gripper.u_dot is not routed anywhere
        loop = estimating_loop(block, SafeGrip(discrete=True), dt=dt, noise=noise)
    x0 = np.concatenate([np.zeros(loop.nstates - block.nstates), block.x0])
    resp = ct.input_output_response(loop, _grid(n), 0.0, x0)
    out = pd.DataFrame(resp.outputs.T, columns=resp.output_labels)
    rec = record_from_frame(out[["theta2", "theta4", "tau2", "tau4"]].assign(t=resp.time))
    assert rec.dt == dt
    hist = run(create(name, **settings), rec, calibration=CAL, bound=False, audit=False)
    return block, out, hist


@pytest.fixture(scope="module", params=sorted(SETTINGS))
def loop_run(request):
    n = 400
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
        assert np.isfinite(blk).all()
        np.testing.assert_allclose(blk, ref, rtol=1e-9, atol=0)


@pytest.mark.filterwarnings("ignore:Unused output")
def test_loop_feeds_the_estimator_what_the_controller_read(loop_run):
    name, block, out, hist = loop_run
    # the measured angles (with noise) are what run() saw; the held torque is the controller's
    assert np.all(np.abs(out["tau2"].to_numpy()) > 0)
    assert np.array_equal(out["tau4"].to_numpy(), np.zeros(len(out)))


#: The pure-function test: window short enough to slide and rebuild within its 16 rows.
PURE = {**SETTINGS, "window": {"length": 8, "recompute": 5}}


@pytest.mark.parametrize("name", sorted(PURE))
def test_update_is_a_pure_function_of_the_state(name):
    rng = np.random.default_rng(3)
    block = iosystem(create(name, **PURE[name]), DT, calibration=CAL)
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


@pytest.fixture(scope="module")
def long_record():
    """2400 samples (0.24 s) of the digital safe grip on paper case 1, angle noise 1e-7 rad."""
    n = 2400
    df = simulate(Tissue(8.4e-6, 2.5e-3), SafeGrip(discrete=True), duration=(n - 1) * DT,
                  noise=Noise(theta2=ChannelNoise(sigma=SIGMA), theta4=ChannelNoise(sigma=SIGMA), seed=5))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
    assert rec.n == n
    return rec


def _online(name: str, settings: dict, rec) -> pd.DataFrame:
    """The estimator's own history on ``rec`` fed as a block is, without the record's noise level
    that run() gives it (Context.regression_noise)."""
    est = create(name, **settings)
    est.reset(Context(gripper=GripperParams(), dt=rec.dt, theta0=tuple(rec.theta[0]), calibration=CAL))
    reg = build_regression(rec, GripperParams(), joints=est.joints, hold=CAL.hold)
    return history_frame(reg.t, est.param_names, est.run_batch(reg.y, reg.phi))


@pytest.mark.parametrize("name", ["kf", "window"])
def test_block_on_a_record_gives_runner_estimates_over_thousands_of_samples(name, long_record):
    # kf learning its noise level (from sample L + 1, ~108): the block follows the online filter
    # through it and ~2300 samples beyond; window's default length does not slide here, a 500-sample
    # one does
    rec = long_record
    settings = {"length": 500} if name == "window" else {}
    block = iosystem(create(name, **settings), rec.dt, calibration=CAL, theta0=tuple(rec.theta[0]))
    resp = ct.input_output_response(block, rec.t, np.column_stack([rec.theta, rec.tau]).T, block.x0)
    hist = (_online(name, settings, rec) if name == "kf"
            else run(create(name, **settings), rec, calibration=CAL, bound=False, audit=False))
    out = pd.DataFrame(resp.outputs.T, columns=resp.output_labels)
    for col in ("c", "k", "c_std", "k_std"):
        blk, ref = _aligned(block, out, hist, col)
        assert len(blk) == len(hist) - 1 >= 2000
        assert np.isfinite(blk).all()
        np.testing.assert_allclose(blk, ref, rtol=1e-9, atol=0)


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


@pytest.mark.parametrize("dt, diff", [(DT, Differentiator()), (5e-4, Differentiator()),
                                      (DT, Differentiator(window_s=2e-3, polyorder=2))])
def test_compiled_centre_is_differentiator_centre_bit_for_bit(dt, diff):
    # the block's compiled front end repeats scipy.ndimage's sums in their order: any other order
    # would move kf's rows by an ulp, and its estimate by O(1) (module docstring)
    from estimators.iosystem import _centre, _correlation_weights

    rng = np.random.default_rng(6)
    m = diff.margin(dt)
    kern = diff.centre_kernels(dt)
    (ws, ks), (w1, k1), (w2, k2) = (_correlation_weights(k) for k in kern)
    smooth, out = np.empty((5, 4)), np.empty((3, 4))
    for _ in range(300):
        scale = 10.0 ** rng.uniform(-12, 0, size=4)
        win = np.cumsum(rng.standard_normal((2 * m + 1, 4)), axis=0) * scale + rng.standard_normal(4) * scale
        _centre(win, ws, ks, w1, k1, w2, k2, smooth, out)
        for a, b in zip(out, diff.centre(win, kern), strict=True):
            assert np.array_equal(a, b)


@pytest.mark.parametrize("joints", ["1", "2", "both"])
def test_compiled_rows_are_regression_rows_bit_for_bit(joints):
    from estimators.iosystem import _rows
    from microgrip.kinematics import chain_core
    from microgrip.params import GripperParams
    from microgrip.regressors import joint_rows, regression_rows

    rng = np.random.default_rng(7)
    g = GripperParams()
    rows = joint_rows(joints)
    consts = np.array([g.I2, g.c2, g.k2, g.I4, g.c4, g.k4])
    Y, Phi = np.empty((1, len(rows))), np.empty((1, len(rows), 2))
    for _ in range(300):
        cen = rng.standard_normal((3, 4)) * np.array([[1e-3, 1e-4, 1e-9, 1e-10], [1e-1, 1e-2, 0, 0],
                                                     [1e2, 1e1, 0, 0]]) * 10.0 ** rng.uniform(-3, 1)
        _, _, u, s2, s4 = chain_core(cen[0, 0:1], cen[0, 1:2], g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)
        _rows(cen, s2[0], s4[0], u[0], consts, np.array(rows, dtype=np.int64), Y, Phi)
        y, phi = regression_rows(*(cen[i, j:j + 1] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1),
                                                                (0, 2), (0, 3))), g, rows)
        assert np.array_equal(Y, y) and np.array_equal(Phi, phi)


def _one_line(exc):
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


@pytest.mark.parametrize("dt", [0.0, -1e-4, float("nan"), float("inf")])
def test_non_positive_dt_is_a_setting_error(dt):
    with pytest.raises(SettingError) as exc:
        iosystem("rls", dt)
    assert "dt" in _one_line(exc)


@pytest.mark.parametrize("name", [5, "", None])
def test_a_name_that_is_not_a_string_is_a_setting_error(name):
    with pytest.raises(SettingError) as exc:  # 5 was python-control's TypeError
        iosystem("rls", DT, name=name)
    assert "name" in _one_line(exc)


def test_dt_that_does_not_match_is_a_setting_error():
    with pytest.raises(SettingError) as exc:
        iosystem("kf", 2e-4, calibration=CAL)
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


# ---------------------------------------------------------------------------------------------
# The augmented filters (ekf, ukf) as blocks
# ---------------------------------------------------------------------------------------------
def _direct(name: str, settings: dict, rec, calibration=CAL):
    """The filter's own batch path on the record, on a Context *without* the record's smooth torque
    (a causal block has none; run() offline adds it, for the cubic hold only)."""
    est = create(name, **settings)
    est.reset(Context(GripperParams(), rec.dt, tuple(rec.theta[0]), calibration))
    return est, est.run_batch(rec.t, rec.theta, rec.tau)


def _compare_state_block(out: pd.DataFrame, res, hist=None):
    """The block's output at k + 1 is the history row k (c, k, c_std, k_std), to 1e-9."""
    std = np.sqrt(np.diagonal(res.covariance, axis1=1, axis2=2))
    for j, col in enumerate(("c", "k")):
        blk = out[col].to_numpy()[1:]
        assert len(blk) == len(res.estimate) - 1
        np.testing.assert_allclose(blk, res.estimate[:-1, j], rtol=1e-9, atol=0)
        np.testing.assert_allclose(out[f"{col}_std"].to_numpy()[1:], std[:-1, j], rtol=1e-9, atol=0)
        if hist is not None:
            for c in (col, f"{col}_std"):
                np.testing.assert_allclose(out[c].to_numpy()[1:], hist[c].to_numpy()[:-1], rtol=1e-9, atol=0)


#: Augmented filters in the 400-sample loop: a 5 ms initial window (50 samples), so the block goes
#: through the start-up (buffer, output-error fit of the window, the window through the filter).
AUG = {"ekf": {"init_window": 0.005}, "ukf": {"init_window": 0.005}}


@pytest.mark.filterwarnings("ignore:Unused output")
@pytest.mark.parametrize("name", sorted(AUG))
def test_augmented_block_in_the_loop_gives_the_direct_history(name):
    n = 400
    block, out, hist = _loop_and_run(name, n, seed=11, settings=AUG[name])
    rec = record_from_frame(out[["theta2", "theta4", "tau2", "tau4"]].assign(t=_grid(n)))
    est, res = _direct(name, AUG[name], rec)
    assert est.initialisation["how"].startswith("output-error fit of the first 50 samples")
    assert block.delay == 1 and np.isfinite(out[["c", "k", "c_std", "k_std"]].to_numpy()).all()
    # zoh torques (the digital safe grip's): run()'s smooth torque is unused, run() is the same
    _compare_state_block(out, res, hist)
    w = res.estimate
    assert np.array_equal(w[:49], np.broadcast_to(w[0], (49, 2)))  # the prior while buffering
    assert not np.allclose(w[-1], w[0], rtol=1e-3)  # the filter moved it: not a trivial equality


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_augmented_block_on_a_record_gives_the_direct_history(name, long_record):
    # the default 0.1 s initial window: 1000 samples buffered, then 1400 filtered
    rec = long_record
    block = iosystem(name, rec.dt, calibration=CAL, theta0=tuple(rec.theta[0]))
    resp = ct.input_output_response(block, rec.t, np.column_stack([rec.theta, rec.tau]).T, block.x0)
    out = pd.DataFrame(resp.outputs.T, columns=resp.output_labels)
    est, res = _direct(name, {}, rec)
    assert est.initialisation["window"] == 1000
    hist = run(create(name), rec, calibration=CAL, bound=False, audit=False)
    _compare_state_block(out, res, hist)
    assert resp.states.shape[0] == block.nstates
    np.testing.assert_allclose(res.estimate[-1], (8.4e-6, 2.5e-3), rtol=0.05)  # near the truth: it ran


def test_ekf_block_started_from_a_calibration_gives_the_direct_history(long_record):
    from estimators.calibration import calibrate

    rec = long_record
    cal = calibrate(rec)  # a first estimate: the filter starts from it at the window's end
    block = iosystem("ekf", rec.dt, calibration=cal, theta0=tuple(rec.theta[0]))
    resp = ct.input_output_response(block, rec.t, np.column_stack([rec.theta, rec.tau]).T, block.x0)
    est, res = _direct("ekf", {}, rec, cal)
    assert est.initialisation["how"].startswith("the calibration's first estimate")
    _compare_state_block(pd.DataFrame(resp.outputs.T, columns=resp.output_labels), res)


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_augmented_update_is_a_pure_function_of_a_fixed_size_state(name, long_record):
    rec = long_record
    settings = {"init_window": 0.003}  # 30 samples: buffered, fitted and filtered within 60 steps
    block = iosystem(create(name, **settings), rec.dt, calibration=CAL, theta0=tuple(rec.theta[0]))
    U = np.column_stack([rec.theta, rec.tau])
    n = 60
    x = block.x0
    states = [x]
    for k in range(n):
        x = block._rhs(rec.t[k], x, U[k])
        assert x.shape == (block.nstates,)  # fixed length: buffering, at the start, filtering
        states.append(x)
    i_started = 4 + block.state_labels.index(f"{name}_started")
    started = [s[i_started] for s in states]
    assert started[29] == 0.0 and started[30] == 1.0  # the filter started at sample 29
    for k in (5, 29, 30, n - 3):  # buffering, the start (window fit), the first filtered, later
        again = block._rhs(rec.t[k], states[k], U[k])
        assert np.array_equal(again, states[k + 1], equal_nan=True)  # NaN: the innovation before the start
        block._rhs(rec.t[3], states[3], U[3])  # other states through the same closure in between
        block._rhs(rec.t[n - 1], states[n - 1], U[n - 1])
        block._rhs(rec.t[40], states[40], 2 * U[40])
        assert np.array_equal(block._rhs(rec.t[k], states[k], U[k]), again, equal_nan=True)
    assert np.array_equal(block._out(0.0, states[n], U[0]), states[n][:4])  # outputs: the read-out
    assert not np.array_equal(states[n][:2], block.x0[:2])  # the estimate moved
    # the same length from w0 (started at reset): the layout does not depend on the phase
    assert iosystem(create(name, w0=(1e-5, 1e-3), **settings), rec.dt, calibration=CAL).nstates == block.nstates


def test_augmented_state_layout_is_stale_after_reset():
    est = create("ekf")
    ctx = Context(GripperParams(), DT, (0.0, 0.0), CAL)
    est.reset(ctx)
    layout = est.state_layout()
    v = layout.pack()
    assert v.shape == (layout.size,) == (len(layout.names),)
    est.reset(ctx)
    with pytest.raises(SettingError) as exc:
        layout.load(v)
    assert "stale" in _one_line(exc)
