"""The compiled EKF and UKF against filterpy, the reference implementation of their formulas.

filterpy's ``ExtendedKalmanFilter`` and ``UnscentedKalmanFilter`` (``MerweScaledSigmaPoints`` with
the same alpha, beta, kappa, or ``SimplexSigmaPoints``) are driven by the same fx (the compiled
Radau step of the filters, with its exact Jacobian as F for the EKF, the batched sigma-point
step for the UKF), hx (the two scaled angles), Q (written out here from the documented formula)
and R (the identity: angles scaled by their noise std), on a short noisy record; the compiled
filters (outlier gate and trust region off: filterpy has neither) must give the same estimates,
innovations and covariances.
"""

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, SimplexSigmaPoints, UnscentedKalmanFilter

from estimators import _augmented_kernels as K
from estimators.augmented import AugmentedEKF, AugmentedUKF
from estimators.base import Context
from microgrip.calibrate import Calibration
from microgrip.controller import OpenLoop
from microgrip.integrate import HOLD_IDS, torque_poly
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

G = GripperParams()
TISSUE = Tissue(3e-5, 8e-4)
N = 400
TORQUE_NOISE = 1e-14  # N m: large enough that Q matters in the comparison


@pytest.fixture(scope="module")
def record():
    df = simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=(N - 1) / 1e4,
                  noise=Noise.angles(40, seed=3))
    return record_from_frame(df)


def _context(rec, sigma):
    cal = Calibration(sigma_theta=(sigma, sigma), hold="cubic", rate=rec.rate)
    return Context(G, rec.dt, (float(rec.theta[0, 0]), float(rec.theta[0, 1])), cal)


def _q(h, run):
    """Process noise of one interval (the documented formula of _augmented_kernels._add_q), scaled."""
    q = np.zeros((run.n, run.n))
    sc = run.sc
    for j in range(2):
        a, w = j, j + 2
        v = run.qa[j] * h
        q[a, a] = v * h ** 3 / 3 / sc[a] ** 2
        q[a, w] = q[w, a] = v * h ** 2 / 2 / (sc[a] * sc[w])
        q[w, w] = v * h / sc[w] ** 2
    q[run.nx:, run.nx:] += np.diag(run.qw * h)
    return q


def _start(cls, rec, **kw):
    sigma = float(np.std(rec.theta[:, 0] - rec.truth["theta2"]))
    est = cls(w0=(2e-5, 1e-3), log_std0=(1.0, 0.5), torque_noise=TORQUE_NOISE, param_walk=(0.05, 0.02),
              outlier_gate=None, **kw)
    est.reset(_context(rec, sigma))  # with w0: started at reset (scales, x0, P0)
    run = est._run
    x0 = np.concatenate([rec.theta[0] / run.sc[:2], np.zeros(2), np.log([2e-5, 1e-3])])
    p0 = np.diag(np.concatenate([[1.0, 1.0], (1.0 / run.sc[2:4]) ** 2, [1.0, 0.25]]))
    return est, run, x0, p0


def _torque(rec, i):
    return torque_poly(HOLD_IDS["cubic"], np.ascontiguousarray(rec.tau), i - 1)


def _compare(est, run, rec, xs, Ps, ys):
    """The compiled filter's history against filterpy's (x, P, innovation after each sample)."""
    fresh = type(est)(**est.settings)
    fresh.reset(_context(rec, float(run.sigma[0])))
    res = fresh.run_batch(rec.t, rec.theta, rec.tau)
    W = np.exp(np.array(xs)[:, run.nx:])
    np.testing.assert_allclose(res.estimate, W, rtol=1e-9, atol=0)
    E = np.array(ys) * run.sc[:2]
    scale = np.abs(E).max()
    np.testing.assert_allclose(res.residual, E, rtol=0, atol=1e-9 * scale)
    # the final covariance, element by element relative to sqrt(P_ii P_jj)
    P = Ps[-1]
    d = np.sqrt(np.diag(P))
    np.testing.assert_allclose(fresh._run.P / np.outer(d, d), P / np.outer(d, d), rtol=0, atol=1e-9)
    np.testing.assert_allclose(fresh._run.x, xs[-1], rtol=1e-9, atol=1e-9 * np.abs(xs[-1]).max())


def test_ekf_is_filterpys_extended_kalman_filter(record):
    rec = record
    est, run, x0, p0 = _start(AugmentedEKF, rec, max_log_step=None)
    wk = K.make_work(run.nx, run.np)  # the fx's own workspace: the same Newton history as the filter's
    H = np.zeros((2, run.n))
    H[0, 0] = H[1, 1] = 1.0

    class GripperEKF(ExtendedKalmanFilter):
        def predict_x(self, u=0):  # filterpy's documented override point
            tp, h = u
            x = self.x[:, 0].copy()
            F = np.empty((run.n, run.n))
            assert K.ekf_transition(x, tp, h, run.nsub, run.model_id, run.gp, run.sc, wk, F) == K.ST_OK
            self.x = x.reshape(-1, 1)
            self.F = F

    f = GripperEKF(dim_x=run.n, dim_z=2)
    f.x = x0.reshape(-1, 1)
    f.P = p0.copy()
    f.R = np.eye(2)
    xs, Ps, ys = [], [], []
    for i in range(rec.n):
        if i > 0:
            h = rec.t[i] - rec.t[i - 1]
            f.Q = _q(h, run)
            f.predict(u=(_torque(rec, i), h))
        f.update((rec.theta[i] / run.sc[:2]).reshape(2, 1), HJacobian=lambda x: H, Hx=lambda x: x[:2],
                 R=np.eye(2))
        xs.append(f.x[:, 0].copy())
        Ps.append(f.P.copy())
        ys.append(f.y[:, 0].copy())
    _compare(est, run, rec, xs, Ps, ys)


@pytest.mark.parametrize("scheme", ["merwe", "simplex"])
def test_ukf_is_filterpys_unscented_kalman_filter(record, scheme):
    rec = record
    est, run, x0, p0 = _start(AugmentedUKF, rec, points=scheme)
    s = est.settings
    n = run.n
    kappa = 3.0 - n if s["kappa"] is None else s["kappa"]
    points = (MerweScaledSigmaPoints(n, alpha=s["alpha"], beta=s["beta"], kappa=kappa) if scheme == "merwe"
              else SimplexSigmaPoints(n))
    assert len(points.Wm) == (2 * n + 1 if scheme == "merwe" else n + 1)
    np.testing.assert_allclose(points.Wm, run.points.wm, rtol=1e-15)
    np.testing.assert_allclose(points.Wc, run.points.wc, rtol=1e-15)
    wk = K.make_work(run.nx, run.np)
    drawn = {}
    sigma_points = points.sigma_points

    def record_points(x, P):  # filterpy's own points; remembered so that fx can step them together
        drawn["sig"] = sigma_points(x, P)
        drawn["i"] = 0
        return drawn["sig"]

    points.sigma_points = record_points

    def fx(x, dt, tp):
        i = drawn["i"]
        if i == 0:  # the compiled fx steps the sigma points as one batch (sharing Newton matrices)
            out = np.empty_like(drawn["sig"])
            assert K.propagate_sigmas(drawn["sig"], tp, dt, run.nsub, run.model_id, run.gp, run.sc, wk,
                                      out) == K.ST_OK
            drawn["out"] = out
        drawn["i"] = i + 1
        np.testing.assert_array_equal(x, drawn["sig"][i])
        return drawn["out"][i]

    f = UnscentedKalmanFilter(dim_x=n, dim_z=2, dt=rec.dt, hx=lambda x: x[:2], fx=fx, points=points)
    f.x = x0.copy()
    f.P = p0.copy()
    f.R = np.eye(2)
    f.sigmas_f = sigma_points(f.x, f.P)  # the first update comes before any predict
    xs, Ps, ys = [], [], []
    for i in range(rec.n):
        if i > 0:
            h = rec.t[i] - rec.t[i - 1]
            f.Q = _q(h, run)
            f.predict(dt=h, tp=_torque(rec, i))
        f.update(rec.theta[i] / run.sc[:2], R=np.eye(2))
        xs.append(f.x.copy())
        Ps.append(f.P.copy())
        ys.append(np.array(f.y, float).copy())
    _compare(est, run, rec, xs, Ps, ys)


def test_r_is_honoured_not_ignored(record):
    """The filters' R is sigma_theta^2 (the identity in scaled units): a larger sigma_theta gives a
    larger innovation covariance S ~ P_theta + R, never silently the same."""
    rec = record
    got = {}
    for sigma in (1e-6, 1e-5):
        e = AugmentedEKF(w0=(2e-5, 1e-3), sigma_theta=sigma, hold="cubic", outlier_gate=None)
        e.reset(Context(G, rec.dt, tuple(rec.theta[0])))
        e.run_batch(rec.t, rec.theta, rec.tau)
        got[sigma] = e.innovation_cov[0, 0]
        assert sigma ** 2 < got[sigma] < 2 * sigma ** 2
    assert got[1e-5] > 50 * got[1e-6]


@pytest.mark.parametrize("log_std0, walk, same_as", [((1.0, 0.5), 3.0, "merwe"), ((0.01, 0.01), 0.02, "simplex"),
                                                      ((1.0, 0.5), 0.02, None)])
def test_auto_points_switch_on_the_log_parameter_spread(record, log_std0, walk, same_as):
    """points='auto' is Merwe's scheme while a log parameter's std exceeds SIMPLEX_LOG_STD (a broad
    start and a fast random walk keep it there), the simplex's where none does (a narrow start),
    and switches from the first to the second as the record narrows a broad start."""
    from estimators.augmented import SIMPLEX_LOG_STD

    rec = record
    ctx = _context(rec, float(np.std(rec.theta[:, 0] - rec.truth["theta2"])))
    out = {}
    for scheme in ("auto", "merwe", "simplex"):
        est = AugmentedUKF(points=scheme, w0=(2e-5, 1e-3), log_std0=log_std0, torque_noise=TORQUE_NOISE,
                           param_walk=walk, outlier_gate=None)
        est.reset(ctx)
        out[scheme] = (est.run_batch(rec.t, rec.theta, rec.tau).estimate, np.sqrt(np.diag(est.log_covariance)))
    assert (out["auto"][1] > SIMPLEX_LOG_STD).any() == (same_as == "merwe")
    auto = out["auto"][0]
    if same_as is None:  # Merwe's while broad: the first rows are Merwe's, the last differ from them
        np.testing.assert_array_equal(auto[:5], out["merwe"][0][:5])
        assert not np.array_equal(auto[-1], out["merwe"][0][-1]) and not np.array_equal(auto[-1], out["simplex"][0][-1])
        return
    other = "simplex" if same_as == "merwe" else "merwe"
    np.testing.assert_array_equal(auto, out[same_as][0])
    assert not np.array_equal(auto, out[other][0])
