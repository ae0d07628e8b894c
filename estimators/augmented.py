"""Augmented-state Kalman filters: the jaws' state and the sample's (log c, log k) estimated together.

Both filters run on the state ``(theta2, theta4, theta2_dot, theta4_dot, log c, log k)`` with only
the two angles measured and the torques as known inputs (paper eqs 1-2, see
``/work/shared/reference/model.md``). They differ only in how they propagate the uncertainty:
:class:`AugmentedEKF` (``"ekf"``) linearises the discrete step with its exact Jacobian,
:class:`AugmentedUKF` (``"ukf"``) propagates Merwe-scaled sigma points.

Internal scaling (why): angles are ~1e-6..1e-3 rad, rates ~1 rad/s, c spans 1e-11..1e-2 N s/m.
The filters therefore work on

* ``theta_i / sigma_i`` and ``theta_i_dot / (sigma_i omega_i)``, where ``sigma_i`` is the angle
  measurement noise std (``sigma_theta``) and ``omega_i = sqrt(k_i / I_i)`` the jaw's natural
  frequency: the measurement noise is then the identity and the jaw covariances are O(1);
* ``log c`` and ``log k``: positive by construction, and one prior std covers decades.

The prediction integrates the nonlinear dynamics from one sample to the next with the shared
3-stage Radau IIA step of :mod:`microgrip.integrate` (order 5, L-stable, stiffly accurate:
paper case 2 has ``h lambda ~ -300`` at 10 kHz). The EKF's transition Jacobian is the exact
derivative of the converged discrete step (implicit function theorem on the collocation
equations, ``sensitivities='exact'`` there), built from the model's own kernels (no re-derived
dynamics).

Between samples only the sampled torques are known; the step uses the cubic through the last
four (``torque_interp``): the linear rule's error is a model error that biased k by ~1 % on a
200 Hz multisine. The EKF limits each update's move in (log c, log k) to a trust region
(``max_log_step``): far from the truth its linearisation in log c holds over a fraction of a
decade only, and the plain update jumps by decades and diverges on the first samples.

filterpy: the EKF's ``predict_x`` (filterpy's override point) runs the compiled step and sets F
and Q; filterpy's ``predict`` propagates P. The update and the UKF's predict/update are compiled
replicas of filterpy's formulas, set on the filterpy objects' own attributes: filterpy's generic
code costs 60 us (EKF) and 350 us (UKF) a sample here, against a budget of 100 us at 10 kHz.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from microgrip import integrate as _integrate
from microgrip._numba_cache import cached_jit
from microgrip.integrate import HOLD_IDS, torque_poly
from microgrip.layout import MODEL_KV, N_JAW
from microgrip.params import GripperParams

from .base import Context, EstimatorError, StateEstimator, register
from .rls import _check_w0

__all__ = ["AugmentedEKF", "AugmentedUKF", "radau_step", "STATE_NAMES"]

#: The filters' state, in this order (jaw states scaled internally, see the module docstring).
STATE_NAMES = ("theta2", "theta4", "theta2_dot", "theta4_dot", "log_c", "log_k")
N_X = 6

_jit = cached_jit(fastmath=False)  # cached per user: microgrip._numba_cache


# ---------------------------------------------------------------------------------------------
# The prediction step: microgrip.integrate's Radau IIA on the Kelvin-Voigt model, on the scaled
# augmented state x = (jaw state / sc, log c, log k). These kernels call microgrip.integrate, so
# they are not cached (numba keys its cache on the caller's file only).
# ---------------------------------------------------------------------------------------------
_jit_shared = numba.njit(cache=False, fastmath=False)


@_jit_shared
def _step(x, tp, h, nsub, gp, sc, want_jac, x_out, f_out, ws):
    """Propagate the scaled augmented state ``x`` (6,) over ``h`` s in ``nsub`` Radau steps.

    ``tp`` (4, 2): torque polynomial over the interval (:func:`microgrip.integrate.torque_poly`).
    ``f_out`` (6, 6) receives the transition Jacobian (the exact derivative of the discrete
    step) if ``want_jac``. ``ws``: an integrate workspace; Newton matrices it holds (from a
    nearby state) are used and refreshed if they no longer converge. Returns False on failure.
    """
    p = np.empty(2)
    p[0] = math.exp(x[4])
    p[1] = math.exp(x[5])
    ys = x[:N_JAW].copy()
    S = np.zeros((N_JAW, N_X))
    for r in range(N_JAW):
        S[r, r] = 1.0
    mode = _integrate.SENS_EXACT if want_jac else _integrate.SENS_NONE
    st = _integrate.step_core(ys, tp, h, nsub, MODEL_KV, p, gp, sc, mode, S, ws)
    if st != _integrate.STATUS_OK:
        return False
    for r in range(N_JAW):
        x_out[r] = ys[r]
    x_out[4] = x[4]
    x_out[5] = x[5]
    if want_jac:
        for r in range(N_X):
            for q in range(N_X):
                f_out[r, q] = S[r, q] if r < N_JAW else (1.0 if r == q else 0.0)
    return True


@_jit_shared
def _step_one(x, tp, h, nsub, gp, sc, want_jac, x_out, f_out):
    """:func:`_step` with its own Newton matrices (factored at ``x``)."""
    ws = _integrate._new_workspace(N_JAW, 2)
    return _step(x, tp, h, nsub, gp, sc, want_jac, x_out, f_out, ws)


@_jit_shared
def _step_many(xs, tp, h, nsub, gp, sc, out):
    """:func:`_step` for each row of ``xs`` (the UKF's sigma points) in one compiled call.

    The Newton matrices of the first row (the mean) are shared by all rows: they only set the
    convergence rate, and a row for which they do not converge gets its own.
    """
    dummy = np.empty((N_X, N_X))
    mean = _integrate._new_workspace(N_JAW, 2)
    x0 = xs[0]
    p = np.empty(2)
    p[0] = math.exp(x0[4])
    p[1] = math.exp(x0[5])
    hs = h / nsub
    if _integrate.factor_core(x0[:N_JAW].copy(), _integrate.torque_at(tp, 0.0, 0), _integrate.torque_at(tp, 0.0, 1),
                              hs, MODEL_KV, p, gp, sc, mean) != _integrate.STATUS_OK:
        return False
    ok = True
    row = _integrate._new_workspace(N_JAW, 2)
    for i in range(xs.shape[0]):
        _integrate.copy_factors(mean, row)
        ok = _step(xs[i], tp, h, nsub, gp, sc, False, out[i], dummy, row) and ok
    return ok


@_jit
def _ekf_update(x, P, z, r, x_out, P_out, K, SI):
    """Kalman update of scaled prior (x, P) by the scaled angles z (H = [I 0], R = I).

    The parameter rows of the optimal gain are scaled down when they would move log c or log k
    by more than ``r`` (a trust region; r = inf: the plain EKF update). The covariance is the
    Joseph form, exact for whichever gain is used. Returns the factor applied to those rows.
    """
    a, b, d = P[0, 0] + 1.0, P[0, 1], P[1, 1] + 1.0
    det = a * d - b * b
    si00, si01, si11 = d / det, -b / det, a / det
    SI[0, 0], SI[0, 1], SI[1, 0], SI[1, 1] = si00, si01, si01, si11
    y0, y1 = z[0] - x[0], z[1] - x[1]
    for i in range(N_X):
        K[i, 0] = P[i, 0] * si00 + P[i, 1] * si01
        K[i, 1] = P[i, 0] * si01 + P[i, 1] * si11
    step = max(abs(K[4, 0] * y0 + K[4, 1] * y1), abs(K[5, 0] * y0 + K[5, 1] * y1))
    scale = 1.0
    if step > r:
        scale = r / step
        for i in range(4, N_X):
            K[i, 0] *= scale
            K[i, 1] *= scale
    for i in range(N_X):
        x_out[i] = x[i] + K[i, 0] * y0 + K[i, 1] * y1
    # Joseph form: (I - K H) P (I - K H)^T + K K^T
    A = np.empty((N_X, N_X))
    for i in range(N_X):
        for j in range(N_X):
            A[i, j] = P[i, j] - K[i, 0] * P[0, j] - K[i, 1] * P[1, j]
    for i in range(N_X):
        for j in range(i, N_X):
            v = A[i, j] - A[i, 0] * K[j, 0] - A[i, 1] * K[j, 1] + K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1]
            P_out[i, j] = v
            P_out[j, i] = v
    return scale


@_jit
def _sqrt_upper(a, U):
    """Upper U with U^T U = a: Cholesky; a clipped eigen-factor if a is numerically semi-definite.

    Noise-free data make the covariance nearly singular (some state combinations become known
    to ~1e-8 of their neighbours' spread), where a plain Cholesky fails on round-off.
    """
    n = a.shape[0]
    L = np.zeros((n, n))
    ok = True
    for j in range(n):
        d = a[j, j]
        for q in range(j):
            d -= L[j, q] * L[j, q]
        if not d > 0.0:
            ok = False
            break
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            v = a[i, j]
            for q in range(j):
                v -= L[i, q] * L[j, q]
            L[i, j] = v / L[j, j]
    if ok:
        for i in range(n):
            for j in range(n):
                U[i, j] = L[j, i]
        return
    lam, vec = np.linalg.eigh(0.5 * (a + a.T))
    for i in range(n):
        sq = math.sqrt(lam[i]) if lam[i] > 0.0 else 0.0
        for j in range(n):
            U[i, j] = sq * vec[j, i]


@_jit
def _merwe_sigmas(x, P, spread, out):
    """Merwe sigma points (2n+1, n) as filterpy's: x, x + U[k], x - U[k], U^T U = spread * P."""
    n = x.shape[0]
    U = np.empty((n, n))
    _sqrt_upper(spread * P, U)
    for j in range(n):
        out[0, j] = x[j]
    for k in range(n):
        for j in range(n):
            out[k + 1, j] = x[j] + U[k, j]
            out[n + k + 1, j] = x[j] - U[k, j]


@_jit_shared
def _ukf_predict(x, P, Q, wm, wc, spread, tp, h, nsub, gp, sc, sig_f, x_out, P_out):
    """filterpy's UKF predict in one call: sigma points of (x, P), each through the Radau step,
    unscented transform + Q into (x_out, P_out), then sigma points of the prior into ``sig_f``."""
    m, n = sig_f.shape
    sig = np.empty((m, n))
    _merwe_sigmas(x, P, spread, sig)
    if not _step_many(sig, tp, h, nsub, gp, sc, sig_f):
        return False
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += wm[i] * sig_f[i, j]
        x_out[j] = acc
    for a in range(n):
        for b in range(a, n):
            acc = Q[a, b]
            for i in range(m):
                acc += wc[i] * (sig_f[i, a] - x_out[a]) * (sig_f[i, b] - x_out[b])
            P_out[a, b] = acc
            P_out[b, a] = acc
    _merwe_sigmas(x_out, P_out, spread, sig_f)
    return True


@_jit
def _ukf_update(x, P, sig_f, wm, wc, z, x_out, P_out, K, y, S, SI):
    """filterpy's UKF update for h(x) = x[:2], R = I (scaled), in one call; P kept symmetric."""
    m, n = sig_f.shape
    zp0 = 0.0
    zp1 = 0.0
    for i in range(m):
        zp0 += wm[i] * sig_f[i, 0]
        zp1 += wm[i] * sig_f[i, 1]
    s00, s01, s11 = 1.0, 0.0, 1.0
    pxz = np.zeros((n, 2))
    for i in range(m):
        d0 = sig_f[i, 0] - zp0
        d1 = sig_f[i, 1] - zp1
        s00 += wc[i] * d0 * d0
        s01 += wc[i] * d0 * d1
        s11 += wc[i] * d1 * d1
        for a in range(n):
            da = wc[i] * (sig_f[i, a] - x[a])
            pxz[a, 0] += da * d0
            pxz[a, 1] += da * d1
    det = s00 * s11 - s01 * s01
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    S[0, 0], S[0, 1], S[1, 0], S[1, 1] = s00, s01, s01, s11
    SI[0, 0], SI[0, 1], SI[1, 0], SI[1, 1] = i00, i01, i01, i11
    y[0] = z[0] - zp0
    y[1] = z[1] - zp1
    for a in range(n):
        K[a, 0] = pxz[a, 0] * i00 + pxz[a, 1] * i01
        K[a, 1] = pxz[a, 0] * i01 + pxz[a, 1] * i11
        x_out[a] = x[a] + K[a, 0] * y[0] + K[a, 1] * y[1]
    # P - K S K^T (= P - Pxz K^T), symmetrised
    for a in range(n):
        for b in range(a, n):
            v = P[a, b] - 0.5 * (pxz[a, 0] * K[b, 0] + pxz[a, 1] * K[b, 1]
                                 + pxz[b, 0] * K[a, 0] + pxz[b, 1] * K[a, 1])
            P_out[a, b] = v
            P_out[b, a] = v


def radau_step(state, tau_a, tau_b, h, tissue_log, gripper: GripperParams | None = None, *,
               scale=(1.0, 1.0, 1.0, 1.0), substeps: int = 1, jacobian: bool = False):
    """One prediction step of the filters' integrator, exposed for tests and studies.

    Parameters
    ----------
    state : array_like, shape (4,)
        Scaled jaw state ``(theta2, theta4, theta2_dot, theta4_dot) / scale``.
    tau_a, tau_b : array_like, shape (2,)
        Torques (tau2, tau4) at the start and end of the step, N m (linear in between).
    h : float
        Step length, s.
    tissue_log : array_like, shape (2,)
        (log c, log k) with c in N s/m, k in N/m.
    gripper : GripperParams, optional
        The paper's by default.
    scale : array_like, shape (4,)
        Scales of the jaw states (rad, rad, rad/s, rad/s).
    substeps : int
        Radau steps per ``h``.
    jacobian : bool
        Also return the (6, 6) Jacobian of the scaled augmented state map.

    Returns
    -------
    numpy.ndarray or (numpy.ndarray, numpy.ndarray)
        The new scaled augmented state (6,), and its Jacobian if asked.
    """
    gp = (gripper or GripperParams()).as_array()
    x = np.concatenate([np.asarray(state, float).ravel(), np.asarray(tissue_log, float).ravel()])
    x_out = np.empty(N_X)
    f_out = np.empty((N_X, N_X))
    ok = _step_one(x, _linear_torque(tau_a, tau_b), float(h), int(substeps), gp,
               np.asarray(scale, float), bool(jacobian), x_out, f_out)
    if not ok:
        raise RuntimeError("radau_step: the Newton iteration of the implicit step did not converge")
    return (x_out, f_out) if jacobian else x_out


# ---------------------------------------------------------------------------------------------
# Settings validation
# ---------------------------------------------------------------------------------------------
def _number(name: str, value, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise EstimatorError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise EstimatorError(f"{name} must be finite, got {value!r}")
    if positive and value <= 0:
        raise EstimatorError(f"{name} must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise EstimatorError(f"{name} must be >= 0, got {value!r}")
    return value


def _pair(name: str, value, what: str, *, positive: bool = False, nonneg: bool = False):
    """One number, or a pair (jaw 2 / jaw 4, or c / k): stored as given, returned as 2 floats."""
    if isinstance(value, (list, tuple, np.ndarray)):
        vals = tuple(value)
        if len(vals) != 2:
            raise EstimatorError(f"{name} must be one number or a pair ({what}), got {value!r}")
        out = tuple(_number(name, v, positive=positive, nonneg=nonneg) for v in vals)
        return out, out
    v = _number(name, value, positive=positive, nonneg=nonneg)
    return v, (v, v)


def _vector(name: str, value, n: int) -> np.ndarray:
    """A fresh float array of ``n`` finite numbers (the caller's array is never kept)."""
    try:
        arr = np.array(value, dtype=float).ravel()
    except (TypeError, ValueError):
        arr = None
    # math.isfinite per element: cheaper than numpy's reduction for n = 2, once per sample
    if arr is None or arr.shape != (n,) or not all(math.isfinite(v) for v in arr.tolist()):
        raise EstimatorError(f"{name} must hold {n} finite numbers, got {value!r}")
    return arr


# ---------------------------------------------------------------------------------------------
# The model as the filters see it: scaled state, compiled step, process noise.
# ---------------------------------------------------------------------------------------------
class _Model:
    """Everything the filters' prediction needs for one run (plain arrays: picklable)."""

    def __init__(self, gripper: GripperParams, sigma_theta, torque_noise, param_walk, substeps: int):
        g = gripper
        self.gp = g.as_array()
        omega = np.array([math.sqrt(g.k2 / g.I2), math.sqrt(g.k4 / g.I4)])  # jaw natural frequencies, rad/s
        sig = np.asarray(sigma_theta, float)
        self.scale = np.concatenate([sig, sig * omega])  # rad, rad, rad/s, rad/s
        self.substeps = int(substeps)
        # unmodelled torque: white, of std sigma_tau when averaged over one step -> acceleration
        # PSD (sigma_tau / I)^2 h, Q_jaw = (sigma_tau / I)^2 [[h^4/3, h^3/2], [h^3/2, h^2]]
        self._acc_var = (np.asarray(torque_noise, float) / np.array([g.I2, g.I4])) ** 2
        self._walk_var = np.asarray(param_walk, float) ** 2  # (log c, log k) variance per second
        self._q_h = math.nan
        self._q = np.zeros((N_X, N_X))

    def Q(self, h: float) -> np.ndarray:
        """Discrete process noise (6, 6) for a step of ``h`` s, in scaled units."""
        if not abs(h - self._q_h) <= 1e-9 * h:  # (also true while _q_h is NaN)
            q = np.zeros((N_X, N_X))
            sc = self.scale
            for j in range(2):
                a, w = j, j + 2
                v = self._acc_var[j]
                q[a, a] = v * h ** 4 / 3.0 / sc[a] ** 2
                q[a, w] = q[w, a] = v * h ** 3 / 2.0 / (sc[a] * sc[w])
                q[w, w] = v * h ** 2 / sc[w] ** 2
            q[4, 4], q[5, 5] = self._walk_var * h
            self._q, self._q_h = q, h
        return self._q

    def step(self, x, tp, h):
        """(x_new, F): the scaled augmented state after ``h`` s and the step's Jacobian."""
        x_out = np.empty(N_X)
        f_out = np.empty((N_X, N_X))
        if not _step_one(x, tp, h, self.substeps, self.gp, self.scale, True, x_out, f_out):
            raise _diverged(x, self.scale)
        return x_out, f_out

    def step_many(self, xs, tp, h):
        """Propagate every row of ``xs`` (sigma points) over ``h`` s in one compiled call."""
        out = np.empty_like(xs)
        if not _step_many(xs, tp, h, self.substeps, self.gp, self.scale, out):
            raise _diverged(xs[0], self.scale)
        return out


def _linear_torque(tau_a, tau_b) -> np.ndarray:
    return torque_poly(HOLD_IDS["linear"], np.array([tau_a, tau_b], dtype=float), 0)


def _diverged(x, scale) -> RuntimeError:
    return RuntimeError(
        "augmented filter: the implicit integration step failed (Newton did not converge) at "
        f"theta = {x[:2] * scale[:2]} rad, c = {math.exp(x[4]):.3g} N s/m, k = {math.exp(x[5]):.3g} N/m; "
        "the estimate has diverged: check sigma_theta, torque_noise and the torque units (N m), or "
        "raise substeps")


def _hx(x):
    """Measurement: the two (scaled) angles."""
    return x[:2]


def _fx_single(x, dt, model=None, tp=None):
    """filterpy's per-sigma-point transition (the subclass propagates all points at once instead)."""
    return model.step_many(x.reshape(1, N_X), tp, dt)[0]


class _GripperEKF(ExtendedKalmanFilter):
    """filterpy's EKF whose ``predict_x`` (filterpy's documented override point) is the compiled
    Radau step; it also sets F (exact step Jacobian) and Q (for the step length) for ``predict``."""

    def __init__(self, model: _Model):
        super().__init__(dim_x=N_X, dim_z=2)
        self.model = model

    def predict_x(self, u=0):
        tp, h = u
        x_new, self.F = self.model.step(self.x[:, 0], tp, h)
        self.x = x_new.reshape(N_X, 1)
        self.Q = self.model.Q(h)

    def update_trust(self, z, max_log_step):
        """filterpy's ``update`` for H = [I 0], R = I, with the trust region of
        :func:`_ekf_update` on the parameter gain, in one compiled call (filterpy's generic update
        costs ~40 us of numpy calls a sample)."""
        x = np.empty(N_X)
        P = np.empty((N_X, N_X))
        K = np.empty((N_X, 2))
        SI = np.empty((2, 2))
        _ekf_update(self.x[:, 0], self.P, z, max_log_step, x, P, K, SI)
        self.y = (z - self.x[:2, 0]).reshape(2, 1)
        self.K = K
        self.S = self.P[:2, :2] + self.R
        self.SI = SI
        self.x = x.reshape(N_X, 1)
        self.P = P
        self.z = z.reshape(2, 1).copy()
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None


class _GripperUKF(UnscentedKalmanFilter):
    """filterpy's UKF, with ``predict`` and ``update`` each done in one compiled call.

    Why: filterpy's generic UKF costs ~350 us a sample on this 6-state, 2-measurement problem
    even with a free fx (profiled: its Python loops over the 13 sigma points in
    ``sigma_points``, ``compute_process_sigmas`` and ``cross_variance``, plus ~20 small numpy
    calls), 3.5 times the 100 us a sample that 10 kHz allows. The overrides compute the same
    quantities by the same formulas (Merwe points from the Cholesky factor, unscented transform
    with Q, K = Pxz S^-1, P - K S K^T) and set the same attributes, so the object still works
    with the rest of filterpy (e.g. ``rts_smoother``). The generic ``fx``/``hx`` are kept for it.
    """

    def __init__(self, model: _Model, points: MerweScaledSigmaPoints, dt: float):
        super().__init__(dim_x=N_X, dim_z=2, dt=dt, hx=_hx, fx=_fx_single, points=points)
        self.model = model
        self._spread = points.alpha ** 2 * (N_X + points.kappa)  # lambda + n

    def prime(self):
        """Sigma points of the current (x, P), for an update before any predict."""
        _merwe_sigmas(self.x, self.P, self._spread, self.sigmas_f)

    def predict(self, dt=None, UT=None, fx=None, **fx_args):
        dt = self._dt if dt is None else dt
        m = self.model
        self.Q = m.Q(dt)
        x = np.empty(N_X)
        P = np.empty((N_X, N_X))
        if not _ukf_predict(self.x, self.P, self.Q, self.Wm, self.Wc, self._spread, fx_args["tp"], dt,
                            m.substeps, m.gp, m.scale, self.sigmas_f, x, P):
            raise _diverged(self.x, m.scale)
        self.x, self.P = x, P
        self.x_prior = x.copy()
        self.P_prior = P.copy()

    def update(self, z, R=None, UT=None, hx=None, **hx_args):
        x = np.empty(N_X)
        P = np.empty((N_X, N_X))
        K = np.empty((N_X, 2))
        y = np.empty(2)
        S = np.empty((2, 2))
        SI = np.empty((2, 2))
        _ukf_update(self.x, self.P, self.sigmas_f, self.Wm, self.Wc, z, x, P, K, y, S, SI)
        self.sigmas_h = self.sigmas_f[:, :2].copy()
        self.K, self.y, self.S, self.SI = K, y, S, SI
        self.x, self.P = x, P
        self.z = np.array(z, float)
        self.x_post = x.copy()
        self.P_post = P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None


# ---------------------------------------------------------------------------------------------
# The estimators
# ---------------------------------------------------------------------------------------------
_COMMON_DOC = """
    Parameters
    ----------
    w0 : (float, float)
        Prior median (c0 N s/m, k0 N/m). Default (1e-6, 1e-4): the geometric middle of the
        paper's cases (c 8.4e-11..8.4e-3, k 2.5e-6..2.5e-3).
    log_std0 : float or (float, float)
        Prior std of log c and log k (dimensionless). Default 4.0: every paper case lies within
        about 2.5 sigma of the default w0 (e**(2.5*4) ~ 2e4).
    sigma_theta : float or (float, float)
        Std of the white noise on the measured theta2, theta4, rad (one value, or one per jaw).
        Set it to the sensor's noise; the default 1e-7 rad suits exact or nearly exact angles.
        The jaw states are scaled by it internally (see the module docstring).
    torque_noise : float or (float, float)
        Std of an unmodelled torque on jaw 2 / jaw 4, N m, white, averaged over one sample:
        process noise on the jaw states for model error. Default 1e-15 N m (1e-5 of the
        ~1e-10 N m torques): the integrator's own error is far below it.
    param_walk : float or (float, float)
        Random-walk intensity of log c and log k, 1/sqrt(s) (var grows by ``param_walk**2`` per
        second). 0 (default) for a constant sample; e.g. 0.1 to track a tissue change within
        seconds, at the price of a noisier estimate.
    rate_std0 : float
        Prior std of the jaw rates around 0 (jaws at rest), rad/s. Default 1.0.
    substeps : int
        Radau steps per sample interval. Default 1 (order 5, L-stable: enough at 10 kHz).
    torque_interp : {'cubic', 'quadratic', 'linear'}
        How the torque is taken between samples (only samples are known): the interpolating
        polynomial through the two samples around the interval and, for 'quadratic'/'cubic', the
        one/two before. Default 'cubic': the interpolation error is a model error that biases
        the estimate (see ``microgrip.integrate.torque_poly``); use 'linear' for torques that jump (PRBS, steps).
"""


_INTERP = {"linear": 1, "quadratic": 2, "cubic": 3}


class _Augmented(StateEstimator):
    """Shared settings, validation, state handling and read-outs of the two filters."""

    def __init__(self, *, w0: tuple[float, float] = (1e-6, 1e-4), log_std0: float | tuple[float, float] = 4.0,
                 sigma_theta: float | tuple[float, float] = 1e-7, torque_noise: float | tuple[float, float] = 1e-15,
                 param_walk: float | tuple[float, float] = 0.0, rate_std0: float = 1.0, substeps: int = 1,
                 torque_interp: str = "cubic") -> None:
        owner = type(self).__name__
        w = tuple(_number(f"{owner}.w0", v, positive=True) for v in _check_w0(owner, w0))
        s_log, self._log_std0 = _pair(f"{owner}.log_std0", log_std0, "log c, log k", positive=True)
        s_sig, self._sigma = _pair(f"{owner}.sigma_theta", sigma_theta, "rad, jaw 2 and jaw 4", positive=True)
        s_tn, self._torque_noise = _pair(f"{owner}.torque_noise", torque_noise, "N m, jaw 2 and jaw 4",
                                         nonneg=True)
        s_pw, self._param_walk = _pair(f"{owner}.param_walk", param_walk, "1/sqrt(s), log c and log k",
                                       nonneg=True)
        rate_std0 = _number(f"{owner}.rate_std0", rate_std0, positive=True)
        if (isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer))
                or not 1 <= substeps <= 1000):
            raise EstimatorError(f"{owner}.substeps must be an integer in 1..1000, got {substeps!r}")
        if torque_interp not in _INTERP:
            raise EstimatorError(f"{owner}.torque_interp must be one of {', '.join(map(repr, _INTERP))}, "
                                 f"got {torque_interp!r}")
        self._settings = {"w0": w, "log_std0": s_log, "sigma_theta": s_sig, "torque_noise": s_tn,
                          "param_walk": s_pw, "rate_std0": rate_std0, "substeps": int(substeps),
                          "torque_interp": torque_interp}
        self._filter = None
        self._model: _Model | None = None

    # -- state --------------------------------------------------------------------------------
    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        s = self._settings
        model = _Model(context.gripper, self._sigma, self._torque_noise, self._param_walk, s["substeps"])
        theta0 = _vector(f"{type(self).__name__}.reset: Context.theta0", context.theta0, 2)
        x0 = np.concatenate([theta0 / model.scale[:2], [0.0, 0.0], np.log(s["w0"])])
        p0 = np.diag(np.concatenate([[1.0, 1.0], (s["rate_std0"] / model.scale[2:]) ** 2,
                                     np.square(self._log_std0)]))
        self._model = model
        self._dt = float(context.dt)
        self._filter = self._build(model, x0, p0)
        self._t_prev = math.nan
        self._tau_prev = np.zeros(2)
        self._tau_hist = ()  # up to two torques before the previous one, oldest first
        self._h_hist = ()
        self._order = _INTERP[s["torque_interp"]]
        self._residual = np.full(2, math.nan)

    def _build(self, model: _Model, x0: np.ndarray, p0: np.ndarray):
        raise NotImplementedError

    def _need_state(self) -> None:
        if self._filter is None:
            raise EstimatorError(f"{type(self).__name__}: call reset(context) before using the estimator")

    def update(self, t, theta, tau) -> None:
        self._need_state()
        name = type(self).__name__
        theta = _vector(f"{name}.update: theta", theta, 2)
        tau = _vector(f"{name}.update: tau", tau, 2)
        t = _number(f"{name}.update: t", t)
        z = theta / self._model.scale[:2]
        if math.isnan(self._t_prev):
            # first sample: no interval to integrate over, only the measurement
            self._correct(z)
        else:
            h = t - self._t_prev
            if not h > 0.0:
                raise EstimatorError(f"{name}.update: sample times must increase, got t = {t!r} after "
                                     f"{self._t_prev!r} s")
            hist = self._tau_hist
            hh = self._h_hist
            r1 = hh[-1] / h if hh else 1.0
            r2 = hh[0] / h if len(hh) == 2 else 1.0
            # the interpolating polynomial of degree self._order (lower at the record's start)
            taus = np.array([*hist, self._tau_prev, tau])
            self._predict(torque_poly(self._order, taus, len(hist), r1, r2), h)
            self._correct(z)
            self._tau_hist = (*hist[-1:], self._tau_prev)
            self._h_hist = (*hh[-1:], h)
        self._residual = self._innovation() * self._model.scale[:2]
        self._t_prev = t
        self._tau_prev = tau

    def _predict(self, tp, h):
        raise NotImplementedError

    def _correct(self, z):
        raise NotImplementedError

    def _innovation(self) -> np.ndarray:
        return np.asarray(self._filter.y, float).ravel()

    def _x(self) -> np.ndarray:
        return np.asarray(self._filter.x, float).ravel()

    # -- read-outs ----------------------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray:
        """(c N s/m, k N/m): exp of the filter's mean of (log c, log k), i.e. the posterior median."""
        self._need_state()
        return np.exp(self._x()[4:])

    @property
    def log_covariance(self) -> np.ndarray:
        """2x2 covariance of (log c, log k), dimensionless. A copy."""
        self._need_state()
        P = np.asarray(self._filter.P, float)[4:, 4:]
        return 0.5 * (P + P.T)

    @property
    def covariance(self) -> np.ndarray:
        """2x2 covariance of (c, k) in SI units, ``diag(c, k) log_covariance diag(c, k)`` (delta method)."""
        w = self.estimate
        with np.errstate(over="ignore"):  # a diverged estimate has an infinite covariance, and says so
            return self.log_covariance * np.outer(w, w)

    @property
    def residual(self) -> np.ndarray:
        """Innovation (theta2, theta4) of the last update, rad (NaN before the first)."""
        self._need_state()
        return self._residual.copy()

    @property
    def jaw_state(self) -> np.ndarray:
        """Filtered (theta2, theta4 rad, theta2_dot, theta4_dot rad/s)."""
        self._need_state()
        return self._x()[:4] * self._model.scale


@register("ekf")
class AugmentedEKF(_Augmented):
    __doc__ = """Extended Kalman filter on (theta2, theta4, theta2_dot, theta4_dot, log c, log k).

    ``filterpy.kalman.ExtendedKalmanFilter`` with the compiled Radau IIA step as the prediction and
    its exact Jacobian as F; measurements are theta2, theta4, torques are known inputs.
    """ + _COMMON_DOC + """    max_log_step : float or None
        Trust region of one update in log c and log k (dimensionless). Default 0.5. An update
        that would move either by more is made with the angle noise variance inflated just
        enough to stay within it (a Levenberg-style damping): far from the truth the step's
        linearisation in log c is only valid over a fraction of a decade, and the plain EKF
        jumps by many decades on the first samples and diverges. None disables it.
    """

    def __init__(self, *, max_log_step: float | None = 0.5, **settings) -> None:
        if max_log_step is not None:
            max_log_step = _number("AugmentedEKF.max_log_step", max_log_step, positive=True)
        super().__init__(**settings)
        self._settings.update(max_log_step=max_log_step)

    def _build(self, model, x0, p0):
        f = _GripperEKF(model)
        f.x = x0.reshape(N_X, 1)
        f.P = p0
        f.R = np.eye(2)  # angles scaled by their noise std
        f.Q = model.Q(self._dt)
        return f

    def _predict(self, tp, h):
        self._filter.predict(u=(tp, h))

    def _correct(self, z):
        r = self._settings["max_log_step"]
        self._filter.update_trust(z, math.inf if r is None else r)


@register("ukf")
class AugmentedUKF(_Augmented):
    __doc__ = """Unscented Kalman filter on (theta2, theta4, theta2_dot, theta4_dot, log c, log k).

    ``filterpy.kalman.UnscentedKalmanFilter`` with ``MerweScaledSigmaPoints``; every sigma point is
    propagated by the same compiled Radau IIA step as the EKF's.
    """ + _COMMON_DOC + """    alpha, beta, kappa : float
        Merwe sigma-point parameters. Defaults 1.0, 2.0, 0.0: the points sit sqrt(6) sigma from
        the mean, so they see the curvature in log c, and every covariance weight is >= 0 (the
        predicted covariance stays positive semi-definite; alpha < 1 makes the central weight
        negative). With the default prior the points span c ~ 6e-11..2e-2 N s/m at the start,
        which the L-stable integrator handles.
    """

    def __init__(self, *, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0, **settings) -> None:
        alpha = _number("AugmentedUKF.alpha", alpha, positive=True)
        if alpha > 1.0:
            raise EstimatorError(f"AugmentedUKF.alpha must be in (0, 1], got {alpha!r}")
        beta = _number("AugmentedUKF.beta", beta, nonneg=True)
        kappa = _number("AugmentedUKF.kappa", kappa)
        if alpha ** 2 * (N_X + kappa) <= 0:
            raise EstimatorError(f"AugmentedUKF: alpha**2 * (6 + kappa) must be > 0, got alpha={alpha!r}, "
                                 f"kappa={kappa!r}")
        super().__init__(**settings)
        self._settings.update(alpha=alpha, beta=beta, kappa=kappa)

    def _build(self, model, x0, p0):
        s = self._settings
        points = MerweScaledSigmaPoints(N_X, s["alpha"], s["beta"], s["kappa"])
        f = _GripperUKF(model, points, self._dt)
        f.x = x0.copy()
        f.P = p0
        f.R = np.eye(2)
        f.Q = model.Q(self._dt)
        f.prime()  # the first update() comes before any predict()
        return f

    def _predict(self, tp, h):
        self._filter.predict(dt=h, tp=tp)

    def _correct(self, z):
        self._filter.update(z)
