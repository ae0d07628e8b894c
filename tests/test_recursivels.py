"""The rest of MATLAB's recursiveLS: ``window`` (finite history), ``ng`` and ``gradient``."""

import numpy as np
import pytest

from estimators import Context, create
from estimators.gradient import Gradient
from estimators.ng import NormalisedGradient
from estimators.window import SlidingWindowLS
from microgrip.errors import MicrogripError, SettingError
from microgrip.params import GripperParams

CTX = Context(GripperParams(), 1e-4)
TRUTH = np.array([3e-5, 8e-4])


def _regression(n, m=1, seed=0, noise=0.0, drift=False):
    """Rows scaled like the gripper's (c column ~1e-8, k column ~1e-10, correlated), SI."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-4
    base = rng.standard_normal((n, m, 2))
    Phi = np.empty((n, m, 2))
    Phi[..., 0] = 1e-8 * (base[..., 0] + 0.3 * base[..., 1])
    Phi[..., 1] = 1e-10 * base[..., 1]
    if drift:  # the excitation grows by a decade over the record: stresses the downdate
        Phi *= (1.0 + 9.0 * t / t[-1])[:, None, None]
    Y = Phi @ TRUTH
    Y = Y + noise * np.std(Y) * rng.standard_normal(Y.shape)
    return Y, Phi


def _lstsq(Y, Phi):
    A = Phi.reshape(-1, 2)
    return np.linalg.lstsq(A, Y.reshape(-1), rcond=None)[0]


def _fresh(cls, **kw):
    e = cls(**kw)
    e.reset(CTX)
    return e


# --------------------------------------------------------------------------------- window
@pytest.mark.parametrize("recompute", [None, 7, 100_000])
@pytest.mark.parametrize("m", [1, 2])
def test_window_equals_batch_least_squares_over_the_last_n_rows(recompute, m):
    N = 400
    Y, Phi = _regression(3000, m, seed=1, noise=0.05, drift=True)
    est = _fresh(SlidingWindowLS, length=N, joints="both" if m == 2 else "2", recompute=recompute, bandwidth=5)
    res = est.run_batch(Y, Phi)
    for i in (0, 1, 50, N - 2, N - 1, N, N + 1, 2 * N + 17, 2999):
        lo = max(0, i - N + 1)
        ref = _lstsq(Y[lo:i + 1], Phi[lo:i + 1]) if i >= 1 else None
        if ref is None:
            continue
        np.testing.assert_allclose(res.estimate[i], ref, rtol=1e-9, atol=0, err_msg=f"sample {i}")


def _sandwich(Y, Phi, w, L, p0):
    """R^-1 (I / p0 + sum_ij kappa(|i-j|) g_i g_j^T) R^-1 over the rows given, directly."""
    R = np.eye(2) / p0 + np.einsum("nja,njb->ab", Phi, Phi)
    g = np.einsum("nja,nj->na", Phi, Y - Phi @ w)
    S = g.T @ g
    n = Phi.shape[0] * Phi.shape[1]
    for lag in range(1, L + 1):
        k = 1.0 - lag / (L + 1.0)
        X = g[lag:].T @ g[:-lag]
        S += k * (X + X.T)
    Ri = np.linalg.inv(R)
    return Ri @ (np.eye(2) / p0 + n / (n - 2.0) * S) @ Ri


def test_window_covariance_is_the_newey_west_sandwich_of_the_window():
    N, L = 300, 4
    Y, Phi = _regression(1000, 1, seed=2, noise=0.2)
    est = _fresh(SlidingWindowLS, length=N, recompute=53, bandwidth=L)
    res = est.run_batch(Y, Phi)
    for i in (100, 299, 300, 611, 999):
        lo = max(0, i - N + 1)
        ref = _sandwich(Y[lo:i + 1], Phi[lo:i + 1], res.estimate[i], L, 1e60)
        np.testing.assert_allclose(res.covariance[i], ref, rtol=1e-6, atol=0, err_msg=f"sample {i}")
    # and it is honest: the spread of the window estimate over seeds matches it
    errs, sig = [], []
    for seed in range(40):
        Y, Phi = _regression(N, 1, seed=100 + seed, noise=0.2)
        e = _fresh(SlidingWindowLS, length=N, bandwidth=L)
        r = e.run_batch(Y, Phi)
        errs.append(r.estimate[-1] - TRUTH)
        sig.append(np.sqrt(np.diag(r.covariance[-1])))
    ratio = np.std(errs, axis=0) / np.mean(sig, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio


def test_window_update_loop_equals_batch_past_the_rebuilds():
    Y, Phi = _regression(700, 2, seed=4, noise=0.1)
    a = _fresh(SlidingWindowLS, length=150, joints="both", recompute=40, bandwidth=3)
    b = a.clone()
    b.reset(CTX)
    ra = a.run_batch(Y, Phi)
    for i in range(700):
        b.update(Y[i], Phi[i])
    np.testing.assert_array_equal(ra.estimate[-1], b.estimate)
    np.testing.assert_array_equal(ra.covariance[-1], b.covariance)


def test_window_reopen_forgets_the_old_sample():
    N = 200
    Y1, Phi1 = _regression(600, 1, seed=5)
    Y2, Phi2 = _regression(300, 1, seed=6)
    Y2 = Phi2 @ (2.0 * TRUTH)  # the sample changed
    est = _fresh(SlidingWindowLS, length=N)
    est.run_batch(Y1, Phi1)
    w = est.estimate
    est.reopen()
    np.testing.assert_array_equal(est.estimate, w)
    np.testing.assert_array_equal(est.covariance, 1e60 * np.eye(2))
    est.run_batch(Y2[:50], Phi2[:50])  # the window holds only post-reopen rows
    np.testing.assert_allclose(est.estimate, 2.0 * TRUTH, rtol=1e-9)


# ------------------------------------------------------------------------------ gradients
@pytest.mark.parametrize("cls, kw", [(NormalisedGradient, {}), (NormalisedGradient, {"mu": 1.0}),
                                     (Gradient, {}), (Gradient, {"gain": 0.5})])
def test_gradients_converge_on_exact_data(cls, kw):
    Y, Phi = _regression(60_000, 1, seed=7)
    est = _fresh(cls, **kw)
    res = est.run_batch(Y, Phi)
    np.testing.assert_allclose(res.estimate[-1], TRUTH, rtol=1e-6)
    assert np.all(np.isfinite(res.estimate))


@pytest.mark.parametrize("cls, kw", [(NormalisedGradient, {"mu": 1.9}), (Gradient, {"gain": 0.95})])
def test_gradients_stay_stable_when_the_excitation_jumps(cls, kw):
    Y, Phi = _regression(6000, 2, seed=8)
    Phi[:3000] *= 1e-6  # near rest, then full excitation: a mean- or peak-normalised step must not blow up
    Y[:3000] *= 1e-6
    est = _fresh(cls, joints="both", **kw)
    res = est.run_batch(Y, Phi)
    assert np.all(np.isfinite(res.estimate))
    np.testing.assert_allclose(res.estimate[-1], TRUTH, rtol=1e-6)


@pytest.mark.parametrize("cls", [NormalisedGradient, Gradient])
def test_gradient_covariance_is_honest(cls):
    # the noise part: started at the truth with a negligible prior, sigma matches the spread
    errs, sig = [], []
    for seed in range(30):
        Y, Phi = _regression(8000, 1, seed=200 + seed, noise=0.1)
        res = _fresh(cls, bandwidth=3, w0=tuple(TRUTH), p0=1e-30).run_batch(Y, Phi)
        errs.append(res.estimate[-1] - TRUTH)
        sig.append(np.sqrt(np.diag(res.covariance[-1])))
    ratio = np.std(errs, axis=0) / np.mean(sig, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio
    # the prior part: from the default start (decades off) the prior p0 = 1 is propagated, not
    # kept (F = I - k phi^T is oblique), stays of its order at first, and covers the error after
    Y, Phi = _regression(8000, 1, seed=1, noise=0.1)
    res = _fresh(cls).run_batch(Y, Phi)
    assert np.all(np.diag(res.covariance[0]) > 0.1)
    v = res.covariance[-1]
    np.testing.assert_array_equal(v, v.T)
    assert np.all(np.abs(res.estimate[-1] - TRUTH) < 3 * np.sqrt(np.diag(v)))


@pytest.mark.parametrize("cls", [NormalisedGradient, Gradient])
def test_gradient_reopen_keeps_the_estimate_and_reopens_sigma(cls):
    Y, Phi = _regression(4000, 1, seed=10)
    est = _fresh(cls, **({"mu": 0.05} if cls is NormalisedGradient else {"gain": 0.1}))
    est.run_batch(Y, Phi)
    w = est.estimate
    est.reopen()
    np.testing.assert_array_equal(est.estimate, w)
    np.testing.assert_array_equal(est.covariance, np.eye(2))
    Y2 = Phi @ (3.0 * TRUTH)
    est.run_batch(Y2, Phi)
    est.run_batch(Y2, Phi)
    np.testing.assert_allclose(est.estimate, 3.0 * TRUTH, rtol=1e-3)
    assert est.covariance[0, 0] < 1e20


# --------------------------------------------------------------------------------- hostile
@pytest.mark.parametrize("name, bad", [
    ("window", {"length": 1}), ("window", {"length": 2.5}), ("window", {"length": True}),
    ("window", {"p0": 0.0}), ("window", {"p0": float("nan")}), ("window", {"recompute": 0}),
    ("window", {"joints": "3"}), ("window", {"w0": (1.0,)}), ("window", {"bandwidth": -1}),
    ("ng", {"mu": 0.0}), ("ng", {"mu": 2.0}), ("ng", {"mu": "0.1"}), ("ng", {"eps": -1e-9}),
    ("ng", {"p0": float("inf")}), ("gradient", {"gain": 1.0}), ("gradient", {"gain": -0.1}),
    ("gradient", {"gain": float("nan")}), ("gradient", {"w0": (1.0, float("inf"))}),
])
def test_bad_settings_are_one_setting_error(name, bad):
    with pytest.raises(SettingError):
        create(name, **bad)


@pytest.mark.parametrize("name", ["window", "ng", "gradient"])
def test_hostile_samples_are_refused_and_leave_the_state(name):
    est = create(name, joints="both")
    with pytest.raises(MicrogripError):
        est.estimate  # noqa: B018  (before reset)
    est.reset(CTX)
    Y, Phi = _regression(100, 2, seed=11)
    est.run_batch(Y, Phi)
    before = (est.estimate, est.covariance, est.residual)
    for y, phi in [(np.array([np.nan, 0.0]), Phi[0]), (Y[0], np.full((2, 2), np.inf)), (Y[0, :1], Phi[0]),
                   (Y[0], Phi[0, :, :1]), ("abc", Phi[0])]:
        with pytest.raises(MicrogripError):
            est.update(y, phi)
    with pytest.raises(MicrogripError):
        est.run_batch(Y[:, :1], Phi)
    bad = Y.copy()
    bad[5, 1] = np.inf
    with pytest.raises(MicrogripError):
        est.run_batch(bad, Phi)
    for a, b in zip(before, (est.estimate, est.covariance, est.residual), strict=True):
        np.testing.assert_array_equal(a, b)
