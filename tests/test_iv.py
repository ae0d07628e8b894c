"""The errors-in-variables-free RLS ``iv``: bias against plain rls, honest sigma, settings, reopen.

Margins measured on these seeds (1 s, 10 kHz, 40 dB, viscous c = 3e-3 N s/m, k = 8e-5 N/m, open
loop): plain rls is 5.1-5.9 % low on c (z = -10 .. -11 of its own sigma), iv ('bc') within 0.2 %
(|z| <= 0.6), the 'delayed' instrument within 0.6 % (|z| <= 0.6).
"""

import numpy as np
import pytest

from estimators import Context, EstimatorError, create
from estimators.calibration import calibrate
from estimators.iv import InstrumentalVariableRLS, filter_grams
from estimators.rls import ForgettingFactorRLS
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.records import record_from_frame
from microgrip.regressors import Differentiator, build_regression
from microgrip.signals import Multisine
from microgrip.simulate import simulate

VISCOUS = Tissue(3e-3, 8e-5)
TRUTH = np.array([VISCOUS.c, VISCOUS.k])
SEEDS = (0, 1, 2)


def _record(seed, snr=40.0, duration=1.0):
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed))
    noise = None if snr is None else Noise.angles(snr, seed=seed)
    return record_from_frame(simulate(VISCOUS, ctrl, duration=duration, noise=noise))


@pytest.fixture(scope="module")
def finals():
    """Final (c, k, c_std, k_std) of rls, iv and iv(delayed) on each seed's record."""
    out = {"rls": [], "iv": [], "delayed": []}
    for s in SEEDS:
        rec = _record(s)
        cal = calibrate(rec, fit=False)  # the model-free noise floor: what 'bc' needs
        for name, est in (("rls", ForgettingFactorRLS()), ("iv", InstrumentalVariableRLS()),
                          ("delayed", InstrumentalVariableRLS(method="delayed"))):
            last = run(est, rec, calibration=cal, bound=False).iloc[-1]
            out[name].append(last[["c", "k", "c_std", "k_std"]].to_numpy(float))
    return {k: np.array(v) for k, v in out.items()}


def test_iv_removes_the_errors_in_variables_bias_on_c(finals):
    rel = {k: v[:, 0] / TRUTH[0] - 1.0 for k, v in finals.items()}
    assert np.all(rel["rls"] < -0.04)  # plain rls: attenuated (measured -5.1 .. -5.9 %)
    assert np.all(np.abs(rel["iv"]) < 0.005)  # measured <= 0.2 %
    assert np.all(np.abs(rel["delayed"]) < 0.012)  # measured <= 0.6 %
    assert abs(rel["iv"].mean()) < abs(rel["rls"].mean()) / 10.0


def test_iv_sigma_covers_where_rls_does_not(finals):
    for name in ("iv", "delayed"):
        z = (finals[name][:, :2] - TRUTH) / finals[name][:, 2:]
        assert np.all(np.abs(z) <= 2.5), (name, z)
    z_rls = (finals["rls"][:, 0] - TRUTH[0]) / finals["rls"][:, 2]
    assert np.all(z_rls < -5.0)  # rls's honest sigma is honest about noise, not about its bias


def test_noise_free_bc_with_zero_noise_is_least_squares():
    rec = _record(0, snr=None, duration=0.5)
    ctx = Context(GripperParams(), rec.dt, (0.0, 0.0))
    reg = build_regression(rec, joints="2")
    iv = InstrumentalVariableRLS(sigma_theta=(0.0, 0.0))
    iv.reset(ctx)
    ls = ForgettingFactorRLS()
    ls.reset(ctx)
    a = iv.run_batch(reg.y, reg.phi).estimate[-1]
    b = ls.run_batch(reg.y, reg.phi).estimate[-1]
    # the same estimator; the 2x2 normal equations are solved directly here, by U-D in rls: the
    # two agree to the conditioning of the normal matrix (k of a viscous sample: ~1e-4)
    np.testing.assert_allclose(a, b, rtol=3e-4)
    assert a[0] == pytest.approx(TRUTH[0], rel=1e-5)  # measured 6e-7
    assert a[1] == pytest.approx(TRUTH[1], rel=1e-2)  # the smoothed regression's own error: 5e-3


def test_bc_needs_the_noise_level():
    est = InstrumentalVariableRLS()
    with pytest.raises(EstimatorError, match="sigma_theta"):
        est.reset(Context(GripperParams(), 1e-4))
    InstrumentalVariableRLS(method="delayed").reset(Context(GripperParams(), 1e-4))  # needs none


@pytest.mark.parametrize("kw", [{"method": "ls"}, {"p0": 0.0}, {"p0": float("nan")}, {"delay": 0},
                                {"delay": 2.5}, {"delay": True}, {"sigma_theta": (-1e-6, 0.0)},
                                {"sigma_theta": (1e-6,)}, {"window_s": -1.0}, {"joints": "3"},
                                {"bandwidth": -1}, {"w0": (1.0,)}])
def test_settings_are_validated(kw):
    with pytest.raises(EstimatorError):
        InstrumentalVariableRLS(**kw)


@pytest.mark.parametrize("method", ["bc", "delayed"])
def test_reopen_is_a_fresh_start_at_the_current_estimate(method):
    rec = _record(1, duration=0.5)
    reg = build_regression(rec, joints="2")
    ctx = Context(GripperParams(), rec.dt, (0.0, 0.0), calibrate(rec, fit=False))
    n = len(reg.y) // 2
    est = InstrumentalVariableRLS(method=method)
    est.reset(ctx)
    est.run_batch(reg.y[:n], reg.phi[:n])
    w = est.estimate
    est.reopen()
    np.testing.assert_allclose(est.covariance, 1e60 * np.eye(2))
    tail = est.run_batch(reg.y[n:], reg.phi[n:])
    fresh = InstrumentalVariableRLS(method=method, w0=tuple(w))
    fresh.reset(ctx)
    ref = fresh.run_batch(reg.y[n:], reg.phi[n:])
    np.testing.assert_allclose(tail.estimate, ref.estimate, rtol=1e-12)
    np.testing.assert_allclose(tail.covariance, ref.covariance, rtol=1e-9)


def test_registered_and_filter_grams_match_white_noise_through_the_filter():
    assert isinstance(create("iv"), InstrumentalVariableRLS)
    dt = 1e-4
    d = Differentiator()
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40_000, 1))
    s, r, _ = d.apply(x, dt)
    m = d.margin(dt)
    G00, G11, _, _ = filter_grams(d, dt)
    assert np.var(s[m:-m]) == pytest.approx(G00, rel=0.05)
    assert np.var(r[m:-m]) == pytest.approx(G11, rel=0.05)
