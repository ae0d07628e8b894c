"""Forgetting-factor RLS: the paper's recursion, its batch path, and its numerical safety."""

import pickle

import numpy as np
import pytest
from conftest import record

from estimators import Context, EstimatorError, create
from estimators.rls import ForgettingFactorRLS, _add_rank_one, _condition, _forget
from microgrip.controller import OpenLoop
from microgrip.params import GripperParams, paper_case
from microgrip.regressors import build_regression
from microgrip.signals import Multisine
from microgrip.simulate import simulate

CTX = Context(GripperParams(), 1e-4)


def textbook(Y, Phi, lam, p0, w0):
    """Eqs (10)-(13) literally, for one regression row per sample (well-conditioned data only)."""
    w = np.array(w0, float)
    P = p0 * np.eye(2)
    out = []
    for y, phi in zip(Y[:, 0], Phi[:, 0], strict=True):
        den = lam + phi @ P @ phi
        e = y - phi @ w
        w = w + P @ phi / den * e
        P = (P - np.outer(P @ phi, phi @ P) / den) / lam
        out.append((w.copy(), P.copy()))
    return out


def _random_regression(n, m, seed, scale=1.0):
    rng = np.random.default_rng(seed)
    Phi = scale * rng.standard_normal((n, m, 2))
    Y = Phi @ np.array([0.7, -1.3]) + 0.01 * scale * rng.standard_normal((n, m))
    return Y, Phi


def _fresh(**kw):
    kw.setdefault("joints", "both")  # these tests feed both joints' rows (the default is joint 2 alone)
    e = ForgettingFactorRLS(**kw)
    e.reset(CTX)
    return e


@pytest.mark.parametrize("lam", [0.95, 0.99, 1.0])
def test_matches_the_textbook_recursion_when_well_conditioned(lam):
    Y, Phi = _random_regression(300, 1, seed=3)
    est = _fresh(lam=lam, p0=10.0, w0=(0.1, 0.2), windup_guard=False, joints="1", covariance="p")
    res = est.run_batch(Y, Phi)
    ref = textbook(Y, Phi, lam, 10.0, (0.1, 0.2))
    for i in (0, 1, 10, 299):
        np.testing.assert_allclose(res.estimate[i], ref[i][0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(res.covariance[i], ref[i][1], rtol=1e-9, atol=1e-12)


def test_lam_one_is_regularised_least_squares():
    Y, Phi = _random_regression(500, 2, seed=4, scale=1e-9)
    p0, w0 = 1e16, np.array([1e-3, 2e-3])
    est = _fresh(lam=1.0, p0=p0, w0=tuple(w0), windup_guard=False, covariance="p")
    est.run_batch(Y, Phi)
    A = Phi.reshape(-1, 2)
    info = np.eye(2) / p0 + A.T @ A
    w_ls = np.linalg.solve(info, w0 / p0 + A.T @ Y.reshape(-1))
    np.testing.assert_allclose(est.estimate, w_ls, rtol=1e-9)
    np.testing.assert_allclose(est.covariance, np.linalg.inv(info), rtol=1e-7)


@pytest.mark.parametrize("guard", [True, False])
@pytest.mark.parametrize("joints", ["both", "1"])
def test_batch_equals_looping_update(guard, joints):
    m = 2 if joints == "both" else 1
    Y, Phi = _random_regression(400, m, seed=5, scale=1e-10)
    Phi[150:250] *= 1e-6  # a stretch of weak excitation
    a = _fresh(lam=0.98, windup_guard=guard, joints=joints)
    b = _fresh(lam=0.98, windup_guard=guard, joints=joints)
    res = a.run_batch(Y, Phi)
    for i in range(len(Y)):
        b.update(Y[i], Phi[i])
        np.testing.assert_allclose(b.estimate, res.estimate[i], rtol=1e-12, atol=0)
        np.testing.assert_allclose(b.covariance, res.covariance[i], rtol=1e-12, atol=0)
        np.testing.assert_allclose(b.residual, res.residual[i], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(a.estimate, b.estimate)


def _assert_spd(P):
    assert np.isfinite(P).all()
    assert P[0, 0] > 0 and P[1, 1] > 0
    assert P[0, 1] == P[1, 0]
    assert abs(P[0, 1]) <= np.sqrt(P[0, 0]) * np.sqrt(P[1, 1]) * (1 + 1e-12)


@pytest.mark.parametrize("p0", [1e4, 1e12, 1e20])
@pytest.mark.parametrize("lam", [0.95, 0.99, 1.0])
@pytest.mark.parametrize("guard", [True, False])
@pytest.mark.parametrize("scale", [1e-12, 1e-20, 1e-30])
def test_hostile_inputs_keep_p_positive_definite(p0, lam, guard, scale):
    rng = np.random.default_rng(6)
    n = 3000
    Phi = scale * rng.standard_normal((n, 2, 2))
    Phi[:, 1] = -3.0 * Phi[:, 0]  # the two joints' rows are parallel, as in the gripper
    Phi[1000:2500] = 0.0  # lost excitation
    Phi[2500:2600, :, 0] = 0.0  # excitation in one direction only
    Y = Phi @ np.array([8.4e-6, 2.5e-3]) + 1e-3 * scale * rng.standard_normal((n, 2))
    est = _fresh(lam=lam, p0=p0, windup_guard=guard)
    res = est.run_batch(Y, Phi)
    assert np.isfinite(res.estimate).all() and np.isfinite(res.residual).all()
    for P in res.covariance[::50]:
        _assert_spd(P)
    assert (est._ud[:2] > 0).all()  # the U-D diagonal: positive by construction


def test_no_overflow_under_long_rest_without_guard():
    Y, Phi = _random_regression(200_000, 1, seed=7, scale=1e-10)
    Phi[100:] = 0.0
    est = _fresh(lam=0.95, windup_guard=False, joints="1")
    res = est.run_batch(Y, Phi)  # 0.95^-200000: far beyond float range
    _assert_spd(res.covariance[-1])


def test_windup_guard_bounds_p_when_excitation_is_lost():
    rng = np.random.default_rng(8)
    n_rich, n_rest = 2000, 20000
    Phi = np.empty((n_rich + n_rest, 1, 2))
    Phi[:n_rich, 0] = 1e-9 * rng.standard_normal((n_rich, 2))
    Phi[n_rich:, 0] = (0.0, 1e-9)  # jaws at rest: u_dot = 0, only the k column is excited
    Y = Phi @ np.array([1e-5, 1e-3])
    guarded = _fresh(lam=0.99, windup_guard=True, joints="1", covariance="p").run_batch(Y, Phi)
    plain = _fresh(lam=0.99, windup_guard=False, joints="1", covariance="p").run_batch(Y, Phi)
    p_c_rich = guarded.covariance[n_rich - 1, 0, 0]
    assert guarded.covariance[-1, 0, 0] <= 1.01 * p_c_rich  # c is not forgotten without excitation
    assert plain.covariance[-1, 0, 0] > 1e10 * p_c_rich  # exponential forgetting winds up
    np.testing.assert_allclose(guarded.estimate[-1], [1e-5, 1e-3], rtol=1e-6)


def _p_of(ud):
    d1, d2, u = ud
    return np.array([[d1 + u * u * d2, u * d2], [u * d2, d2]])


def _ud_of(P):
    u = P[0, 1] / P[1, 1]
    return np.array([P[0, 0] - u * u * P[1, 1], P[1, 1], u])


def test_rank_one_update_of_the_factors():
    rng = np.random.default_rng(10)
    for _ in range(200):
        A = rng.standard_normal((2, 2))
        P = A @ A.T + 1e-3 * np.eye(2)
        a, g = rng.standard_normal(2), rng.exponential()
        ud = _ud_of(P)
        _add_rank_one(ud, g, a[0], a[1])
        np.testing.assert_allclose(_p_of(ud), P + g * np.outer(a, a), rtol=1e-10, atol=1e-12)


def test_directional_forgetting_is_kulhavy_capped_at_the_prior():
    """Scaled P <= I, any h: Kulhavy's inflation where it stays below the prior, else the
    inflation along P h that brings the largest eigenvalue exactly to the prior."""
    rng = np.random.default_rng(11)
    n_capped = 0
    for _ in range(3000):
        Q = np.linalg.qr(rng.standard_normal((2, 2)))[0]
        ev = np.sort(rng.uniform(0.0, 1.0, 2) ** rng.choice([1, 5, 20]))
        if rng.random() < 0.3:
            ev[1] = 1.0  # one direction still at the prior
        ud = _ud_of(Q @ np.diag(ev) @ Q.T)
        P = _p_of(ud)
        h = rng.standard_normal(2) * 10.0 ** rng.uniform(-8, 8)
        lam = rng.choice([0.5, 0.95, 0.99, 0.999])
        _forget(ud, lam, True, h[0], h[1])
        new = _p_of(ud)
        v = P @ h
        kulhavy = P + (1 - lam) / lam * np.outer(v, v) / (h @ v)
        top = np.linalg.eigvalsh(new)[-1]
        assert top <= 1.0 + 2e-13
        if np.linalg.eigvalsh(kulhavy)[-1] <= 1.0 - 1e-9:
            np.testing.assert_allclose(new, kulhavy, rtol=1e-8, atol=1e-14)
        else:
            n_capped += 1
            assert top >= 1.0 - 1e-12  # capped at the prior, not below
            added = new - P  # a rank-one inflation along P h
            assert np.linalg.eigvalsh(added)[0] >= -1e-9 * np.abs(added).max() - 1e-15
            w = np.array([-v[1], v[0]]) / np.hypot(*v)  # orthogonal to P h: untouched
            np.testing.assert_allclose(added @ w, 0.0, atol=1e-9 * np.abs(added).max() + 1e-15)
    assert n_capped > 500  # the cap was exercised


def test_reconstructed_p_stays_numerically_positive_definite():
    ud = np.array([1e-300, 0.4, 1.2])  # d1 lost in P11 = d1 + u^2 d2: singular as entries
    top = np.linalg.eigvalsh(_p_of(ud))[-1]
    _condition(ud, 1.0 + 1e-13, 1e-300)
    P = _p_of(ud)
    np.linalg.cholesky(P)
    lo, hi = np.linalg.eigvalsh(P)
    assert 0 < lo and hi == pytest.approx(top, rel=1e-14)  # only the least-known direction moved
    assert np.linalg.det(P) / (P[0, 0] * P[1, 1]) >= 1e-12 * (1 - 1e-3)


@pytest.fixture(scope="module")
def paper1():
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10))
    return record(simulate(paper_case(1), ctrl, duration=2.0, rate_sensor=True))


def test_paper_case_1_reproduction(paper1):
    tis = paper_case(1)
    reg = build_regression(paper1, joints="both", derivatives="measured")
    est = ForgettingFactorRLS.paper()
    est.reset(CTX)
    res = est.run_batch(reg.y, reg.phi)
    late = reg.t >= 1.0
    assert np.max(np.abs(res.estimate[late, 0] - tis.c)) <= 1e-14
    assert np.max(np.abs(res.estimate[late, 1] - tis.k)) <= 1e-13


def test_paper_preset():
    e = ForgettingFactorRLS.paper()
    assert e.settings == {"lam": 0.99, "p0": 1e20, "w0": (1e-9, 1e-7), "windup_guard": False,
                          "joints": "both", "covariance": "p", "bandwidth": None}
    d = create("rls").settings
    assert d["windup_guard"] is True and d["covariance"] == "hac"


@pytest.mark.parametrize("kw, match", [
    ({"lam": 0.0}, "lam"), ({"lam": 1.01}, "lam"), ({"lam": float("nan")}, "lam"),
    ({"p0": 0.0}, "p0"), ({"p0": -1.0}, "p0"), ({"p0": 1e300}, "p0"),
    ({"w0": (1.0,)}, "w0"), ({"w0": "ab"}, "w0"), ({"windup_guard": 1}, "windup_guard"),
    ({"joints": "12"}, "joints"), ({"covariance": "P"}, "covariance"), ({"bandwidth": -1}, "bandwidth"),
    ({"bandwidth": 2.5}, "bandwidth"),
])
def test_bad_settings_are_named(kw, match):
    with pytest.raises(EstimatorError, match=match):
        ForgettingFactorRLS(**kw)


def test_state_is_read_only_and_picklable():
    Y, Phi = _random_regression(50, 2, seed=9, scale=1e-9)
    e = _fresh()
    with pytest.raises(EstimatorError, match="reset"):
        ForgettingFactorRLS().estimate  # noqa: B018
    e.run_batch(Y[:25], Phi[:25])
    e.estimate[:] = 0.0
    e.covariance[:] = 0.0
    assert np.all(e.estimate != 0) and np.all(e.covariance != 0)
    f = pickle.loads(pickle.dumps(e))
    np.testing.assert_array_equal(e.run_batch(Y[25:], Phi[25:]).estimate,
                                  f.run_batch(Y[25:], Phi[25:]).estimate)


def test_bad_samples_are_rejected():
    e = _fresh(joints="both")
    with pytest.raises(EstimatorError, match="shape"):
        e.update(np.zeros(1), np.zeros((1, 2)))
    with pytest.raises(EstimatorError, match="NaN"):
        e.update(np.array([np.nan, 0.0]), np.zeros((2, 2)))
    with pytest.raises(EstimatorError, match="numeric"):
        e.update("y", np.zeros((2, 2)))


# ------------------------------------------------------------------ the honest covariance ('hac')
def _ma_noise(rng, n, width, scale):
    """Moving-average noise: correlated over ``width`` samples, like a smoothed regression's."""
    return scale * np.convolve(rng.standard_normal(n + width), np.ones(width) / np.sqrt(width), mode="valid")[:n]


def test_honest_covariance_is_the_newey_west_sandwich_for_lam_one():
    # lam = 1: the error is P (P0^-1 delta0 + sum h e), so the covariance is
    # P (I / p0 + sum_ij kappa_ij g_i g_j^T) P with g = phi e, the residuals at the final estimate
    rng = np.random.default_rng(20)
    n, L, p0 = 600, 7, 1e60
    Phi = 1e-9 * rng.standard_normal((n, 1, 2))
    Y = Phi @ np.array([3e-5, 8e-4]) + _ma_noise(rng, n, 5, 1e-15)[:, None]
    est = _fresh(lam=1.0, p0=p0, joints="1", bandwidth=L)
    res = est.run_batch(Y, Phi)
    ref = _fresh(lam=1.0, p0=p0, joints="1", covariance="p")
    P = ref.run_batch(Y, Phi).covariance[-1]
    e_post = Y[:, 0] - Phi[:, 0] @ res.estimate[-1]
    g = Phi[:, 0] * e_post[:, None]
    S = g.T @ g
    for lag in range(1, L + 1):
        c = g[lag:].T @ g[:-lag]
        S += (1 - lag / (L + 1)) * (c + c.T)
    V = P @ (np.eye(2) / p0 + S) @ P
    # 1e-7: the recursion over 600 rows and numpy's batch sums round apart by ~1e-8 (1.02e-8 with
    # numpy 2.4.6's matmul), the condition of P S P
    np.testing.assert_allclose(res.covariance[-1], V, rtol=1e-7)
    np.testing.assert_allclose(est.covariance, V, rtol=1e-7)
    assert np.linalg.eigvalsh(P @ (np.eye(2) / p0) @ P).max() < 1e-6 * np.linalg.eigvalsh(V).min()  # data-dominated


@pytest.mark.parametrize("lam, guard", [(1.0, True), (0.999, True), (0.999, False)])
def test_honest_sigma_matches_the_spread_over_seeds(lam, guard):
    # correlated noise (MA over 20 samples): the reported sigma is the Monte-Carlo spread within
    # sampling error; P scaled by the plain residual variance would be ~4x too small
    n, seeds = 3000, 150
    rng = np.random.default_rng(21)
    Phi = np.empty((n, 1, 2))
    t = np.arange(n)
    Phi[:, 0, 0] = 1e-9 * np.sin(2 * np.pi * t / 300)
    Phi[:, 0, 1] = 1e-9 * (1 + 0.5 * np.cos(2 * np.pi * t / 170))
    w = np.array([3e-5, 8e-4])
    est, sd = [], []
    for _ in range(seeds):
        Y = Phi @ w + _ma_noise(rng, n, 20, 1e-15)[:, None]
        e = _fresh(lam=lam, p0=1e60, windup_guard=guard, joints="1", bandwidth=60)
        e.run_batch(Y, Phi)
        est.append(e.estimate)
        sd.append(np.sqrt(np.diag(e.covariance)))
    spread = np.std(est, axis=0)
    reported = np.sqrt(np.mean(np.square(sd), axis=0))
    np.testing.assert_allclose(reported, spread, rtol=0.2)
    z = (np.array(est) - w) / np.array(sd)
    cover = np.mean(np.abs(z) <= 2, axis=0)  # 2-sigma coverage of c and of k: 95.4 % if honest
    assert np.all(cover >= 0.88) and np.all(cover <= 1.0), cover


def test_honest_covariance_keeps_still_when_no_data_arrive_and_reports_the_prior_unexcited():
    rng = np.random.default_rng(22)
    n = 400
    Phi = np.zeros((n, 1, 2))
    Phi[:200, 0, 1] = 1e-9 * (1 + rng.random(200))  # only k excited (jaws at rest: u_dot = 0)
    Y = Phi @ np.array([3e-5, 8e-4]) + 1e-15 * rng.standard_normal((n, 1))
    e = _fresh(lam=1.0, p0=1e60, joints="1")
    res = e.run_batch(Y, Phi)
    C = res.covariance
    np.testing.assert_array_equal(C[200:], np.broadcast_to(C[199], C[200:].shape))
    assert C[-1, 0, 0] == pytest.approx(1e60, rel=1e-14)  # c never excited: the prior (p0), "unknown"
    assert C[-1, 1, 1] < 1e-10  # k: its noise-level variance
    np.linalg.cholesky(C[-1])


# ------------------------------------------------------------------------------------- reopen()
def _switch_regression(n, seed, w1, w2):
    """One regression row per sample, the parameters jumping from w1 to w2 half-way."""
    rng = np.random.default_rng(seed)
    Phi = 1e-9 * rng.standard_normal((n, 1, 2))
    W = np.where(np.arange(n)[:, None] < n // 2, w1, w2)
    Y = np.einsum("nij,nj->ni", Phi, W) + _ma_noise(rng, n, 5, 1e-15)[:, None]
    return Y, Phi


@pytest.mark.parametrize("lam, covariance", [(1.0, "hac"), (1.0, "p"), (0.999, "hac"), (0.999, "p")])
def test_reopen_is_a_fresh_start_at_the_current_estimate(lam, covariance):
    w1, w2 = np.array([3e-5, 8e-4]), np.array([6e-5, 2e-3])
    Y, Phi = _switch_regression(1200, 23, w1, w2)
    h = 600
    p0 = 1e60
    e = _fresh(lam=lam, p0=p0, joints="1", covariance=covariance, bandwidth=7)
    e.run_batch(Y[:h], Phi[:h])
    w_change = e.estimate
    e.reopen()
    np.testing.assert_array_equal(e.estimate, w_change)  # the estimate is kept
    np.testing.assert_allclose(e.covariance, p0 * np.eye(2), rtol=1e-12)  # the prior's covariance
    after = e.run_batch(Y[h:], Phi[h:])
    fresh = _fresh(lam=lam, p0=p0, joints="1", covariance=covariance, bandwidth=7, w0=tuple(w_change))
    ref = fresh.run_batch(Y[h:], Phi[h:])
    np.testing.assert_allclose(after.estimate, ref.estimate, rtol=1e-12)
    np.testing.assert_allclose(after.covariance, ref.covariance, rtol=1e-9)
    # and it tracks the change: the new parameters within a few honest sigmas
    sd = np.sqrt(np.diag(after.covariance[-1]))
    if covariance == "hac":
        assert np.all(np.abs(after.estimate[-1] - w2) < 4 * sd)
    # without reopening, lam = 1 averages the two samples
    if lam == 1.0:
        stale = _fresh(lam=lam, p0=p0, joints="1", covariance=covariance, bandwidth=7).run_batch(Y, Phi)
        assert np.all(np.abs(stale.estimate[-1] - w2) > 10 * np.abs(after.estimate[-1] - w2))


def test_reopen_needs_reset():
    with pytest.raises(EstimatorError, match="reset"):
        ForgettingFactorRLS().reopen()
