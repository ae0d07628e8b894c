"""Regression of paper eqs (7)-(8): exact identity on simulated states, consistent filtering."""

import numpy as np
import pandas as pd
import pytest
from conftest import record

from microgrip.controller import OpenLoop
from microgrip.errors import NotIdentifiableError, SettingError
from microgrip.params import GripperParams, Tissue
from microgrip.regressors import Differentiator, build_regression, effective_noise_variance, held_torque
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TISSUE = Tissue(3e-5, 8e-4)
TRUTH = np.array([TISSUE.c, TISSUE.k])


@pytest.fixture(scope="module")
def clean():
    df = simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=0.6,
                  rate_sensor=True)
    return record(df)


def regressors(rec, joints="both", derivatives="measured", **kw):
    reg = build_regression(rec, joints=joints, derivatives=derivatives, **kw)
    return reg.y, reg.phi


def _ls(y, phi):
    return np.linalg.lstsq(phi.reshape(-1, 2), y.reshape(-1), rcond=None)[0]


def test_exact_states_satisfy_the_regression(clean):
    y, phi = regressors(clean, joints="both")
    assert y.shape == (clean.n, 2) and phi.shape == (clean.n, 2, 2)
    pred = phi @ TRUTH
    assert np.max(np.abs(pred - y)) <= 1e-9 * np.max(np.abs(y))


def test_joint_rows_match_the_stack(clean):
    y, phi = regressors(clean, joints="both")
    for j, row in (("1", 0), ("2", 1)):
        yj, pj = regressors(clean, joints=j)
        assert yj.shape == (clean.n, 1) and pj.shape == (clean.n, 1, 2)
        np.testing.assert_array_equal(yj[:, 0], y[:, row])
        np.testing.assert_array_equal(pj[:, 0], phi[:, row])


def test_joint_signs_follow_the_model(clean):
    # phi1 = -s2 (u_dot, u), phi2 = +s4 (u_dot, u) with s2, s4 > 0 near neutral
    _, phi = regressors(clean, joints="both")
    ratio = phi[:, 0, 1] / phi[:, 1, 1]
    assert np.all(ratio[np.abs(phi[:, 1, 1]) > 0] < 0)


def test_derived_regression_is_consistent_on_clean_data(clean):
    # the same filter on every term: a clean record fits the truth to ~1e-4 relative
    reg = build_regression(clean, joints="2")
    assert reg.derived
    w = _ls(reg.y, reg.phi)
    np.testing.assert_allclose(w, TRUTH, rtol=1e-3)


def test_independent_savgol_fits_would_bias_c(clean):
    # cross-check of the design: per-derivative Savitzky-Golay fits (not one smoothing filter)
    # give a visibly worse c than the consistent differentiator, at the same window
    import scipy.signal as ss

    from microgrip.kinematics import chain, deformation_rate

    g, dt, n = GripperParams(), 1e-4, 81
    th = clean.theta
    sm = ss.savgol_filter(th, n, 3, axis=0)
    w = ss.savgol_filter(th, n, 3, deriv=1, delta=dt, axis=0)
    a = ss.savgol_filter(th, n, 3, deriv=2, delta=dt, axis=0)
    ch = chain(sm[:, 0], sm[:, 1], g)
    ud = deformation_rate(sm[:, 0], sm[:, 1], w[:, 0], w[:, 1], g)
    y = (g.I4 * a[:, 1] + g.c4 * w[:, 1] + g.k4 * sm[:, 1])[n:-n]
    phi = np.column_stack([ch.s4 * ud, ch.s4 * ch.u])[n:-n]
    naive = np.linalg.lstsq(phi, y, rcond=None)[0]
    reg = build_regression(clean, joints="2", differentiator=Differentiator(n * dt, 3))
    good = _ls(reg.y, reg.phi)
    assert abs(good[0] / TISSUE.c - 1) < 0.1 * abs(naive[0] / TISSUE.c - 1)


def test_differentiator_is_exact_on_polynomials():
    dt = 1e-4
    t = np.arange(2000) * dt
    x = 1e-4 * (1 + 3 * t - 5 * t**2 + 7 * t**3)
    d = Differentiator(0.005, 3)
    s, r, a = d.apply(x[:, None], dt)
    m = d.margin(dt)
    inner = slice(m, len(t) - m)
    np.testing.assert_allclose(s[inner, 0], x[inner], rtol=1e-10)
    np.testing.assert_allclose(r[inner, 0], 1e-4 * (3 - 10 * t + 21 * t**2)[inner], rtol=1e-7)
    np.testing.assert_allclose(a[inner, 0], 1e-4 * (-10 + 42 * t)[inner], rtol=1e-5, atol=1e-10)


def test_differentiator_window_and_validation():
    assert Differentiator(0.005, 3).window_samples(1e-4) == 51
    assert Differentiator(0.004, 3).window_samples(1e-4) % 2 == 1
    assert Differentiator(1e-9, 3).window_samples(1e-4) >= 5
    for bad in (0.0, -1.0, float("nan"), "5ms", True):
        with pytest.raises(SettingError, match="window_s"):
            Differentiator(bad)
    for bad in (-1, 9, 2.5):
        with pytest.raises(SettingError, match="polyorder"):
            Differentiator(0.005, bad)


def test_derived_rows_drop_one_sided_edges(clean):
    d = Differentiator()
    reg = build_regression(clean, differentiator=d)
    m = d.margin(1e-4)
    assert len(reg.t) == clean.n - 2 * m
    np.testing.assert_array_equal(reg.index, np.arange(m, clean.n - m))
    assert reg.t[0] == clean.t[m]


def _measurements(n=200):
    t = np.arange(n) * 1e-4
    return record(pd.DataFrame({"t": t, "theta2": 1e-4 * np.sin(50 * t), "theta4": -1e-6 * np.sin(50 * t),
                                "tau2": 1e-10 * np.cos(50 * t), "tau4": 0.0 * t}))


def test_too_short_for_the_window():
    with pytest.raises(NotIdentifiableError, match="window"):
        build_regression(_measurements(20))


def test_bad_joints():
    with pytest.raises(SettingError, match="joints"):
        build_regression(_measurements(), joints="3")


def test_held_torque_is_the_staircase_local_average():
    tau = np.column_stack([np.arange(5.0), np.zeros(5)])
    np.testing.assert_array_equal(held_torque(tau, "zoh")[:, 0], [0.0, 0.5, 1.5, 2.5, 3.5])
    np.testing.assert_array_equal(held_torque(tau, "cubic"), tau)
    with pytest.raises(SettingError, match="hold"):
        held_torque(tau, "spline")


def test_effective_noise_variance_white_and_correlated():
    rng = np.random.default_rng(1)
    n = 20000
    phi = np.stack([rng.standard_normal(n), 1.0 + rng.standard_normal(n)], axis=1)[:, None, :]
    e = 0.3 * rng.standard_normal(n)
    y = (phi[:, 0] @ np.array([2.0, -1.0]) + e)[:, None]
    r_white = effective_noise_variance(y, phi, max_lag=10)[0]
    assert r_white == pytest.approx(0.09, rel=0.1)
    # moving-average noise (correlated over 9 samples) with a slowly varying regressor
    slow = np.repeat(rng.standard_normal(n // 50), 50)
    phi2 = np.stack([slow, np.ones(n)], axis=1)[:, None, :]
    ec = np.convolve(rng.standard_normal(n), np.ones(9) / 3.0, mode="same")
    y2 = (phi2[:, 0] @ np.array([2.0, -1.0]) + ec)[:, None]
    r_corr = effective_noise_variance(y2, phi2, max_lag=40)[0]
    assert r_corr > 5 * np.var(ec)  # long-run variance 9 * var / 9 * 9 ~ 9x the plain one
