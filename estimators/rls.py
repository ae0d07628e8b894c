"""Forgetting-factor recursive least squares, paper eqs (10)-(13), made numerically sound.

The paper's recursion, per regression row ``y = phi^T w`` with unit residual variance::

    e = y - phi^T w_prev,   K = P_prev phi / (lam + phi^T P_prev phi),   w = w_prev + K e
    P = (P_prev - P_prev phi phi^T P_prev / (lam + phi^T P_prev phi)) / lam

is algebraically the same as: divide P by lam (forgetting), then a Kalman measurement update
with unit noise. This is how it is computed here, with three safeguards:

* **Scaling.** The estimator works in scaled parameters ``theta = w / sqrt(p0)``, an exact
  reparametrisation in which the initial covariance is the identity, so the recursion sees
  numbers of order one however large p0 is (1e20 in the paper) and however small the
  regressors (~1e-8 .. 1e-12 in SI).
* **Bierman's U-D update.** P = U D U^T is updated through its factors; D stays positive by
  construction, so P is symmetric positive definite at every step, where the textbook
  subtraction above cancels catastrophically (``phi^T P phi / lam`` ~ 1e4 .. 1e30 at start).
* **Windup guard** (on by default). Exponential forgetting divides the whole of P by lam at
  every sample; when the jaws are at rest (no excitation) nothing is learnt back and P grows
  as ``lam^-n`` (1e43 after 1 s at 10 kHz and lam = 0.99). With the guard on, forgetting is
  *directional* (Kulhavy 1987): P is divided by lam only along the direction the current
  sample excites, ``P <- P + (1 - lam)/lam P phi phi^T P / (phi^T P phi)``, so information about
  directions the data no longer excites is kept and P stays bounded. With the guard off the
  paper's exponential forgetting is used; D is then clipped at a huge finite bound so P never
  overflows to inf.

Stacked joints (``joints='both'``) are processed as sequential scalar updates of the two rows of
a sample, forgetting applied once per sample (along the most informative row, when
directional).

The inner loop is compiled with numba; :meth:`ForgettingFactorRLS.run_batch` runs it over a whole
record and returns the history (the estimator keeps none).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from microgrip.regressors import JOINTS, joint_rows

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register

__all__ = ["ForgettingFactorRLS", "BatchResult", "rls_kernel"]

_D_MIN = 1e-300  # floor of the U-D diagonal: keeps P strictly positive definite at any input


@numba.njit(cache=True)
def _row_update(theta, ud, h0, h1, y):
    """Bierman update of theta, U-D (``ud = [d1, d2, u12]``) by one row h, unit noise variance."""
    d1, d2, u = ud[0], ud[1], ud[2]
    f1 = h0
    f2 = u * h0 + h1
    v1 = d1 * f1
    v2 = d2 * f2
    a1 = 1.0 + v1 * f1
    a2 = a1 + v2 * f2
    if not (math.isfinite(a2) and math.isfinite(y)):
        return  # an unrepresentably large row: skip it rather than poison the state
    e = y - (h0 * theta[0] + h1 * theta[1])
    b1 = v1 + u * v2
    theta[0] += b1 / a2 * e
    theta[1] += v2 / a2 * e
    ud[0] = max(d1 / a1, _D_MIN)
    ud[1] = max(d2 * (a1 / a2), _D_MIN)
    ud[2] = u - v1 * f2 / a1


@numba.njit(cache=True)
def _forget(ud, lam, directional, dmax, h0, h1):
    """Forgetting before a sample: P/lam, or P/lam along the row h only (directional)."""
    if lam >= 1.0:
        return
    d1, d2, u = ud[0], ud[1], ud[2]
    if not directional:
        ud[0] = min(d1 / lam, dmax)
        ud[1] = min(d2 / lam, dmax)
        return
    # v = P h; P + c v v^T / eps with eps = h^T P h, done as an Agee-Turner rank-one U-D update
    f1 = h0
    f2 = u * h0 + h1
    eps = d1 * f1 * f1 + d2 * f2 * f2
    if not (eps > 0.0 and math.isfinite(eps)):
        return  # no excitation: nothing to forget
    s = math.sqrt(eps)
    a2 = d2 * f2 / s
    a1 = (d1 * f1 + u * d2 * f2) / s
    c = (1.0 - lam) / lam
    d2n = min(d2 + c * a2 * a2, dmax)
    b = c * a2 / d2n
    c = c * d2 / d2n
    a1 = a1 - a2 * u
    ud[2] = u + b * a1
    ud[1] = d2n
    ud[0] = min(d1 + c * a1 * a1, dmax)


@numba.njit(cache=True)
def rls_kernel(Y, Phi, scale, lam, directional, dmax, theta, ud, W, P, E):
    """Run the recursion over ``Y`` (n, m) and ``Phi`` (n, m, 2), updating ``theta``/``ud`` in place.

    ``scale`` = sqrt(p0): theta = w / scale. Writes the SI history into ``W`` (n, 2),
    ``P`` (n, 2, 2) and ``E`` (n, m).
    """
    n, m = Y.shape
    s2 = scale * scale
    for i in range(n):
        best = 0
        best_eps = -1.0
        for j in range(m):
            h0 = Phi[i, j, 0] * scale
            h1 = Phi[i, j, 1] * scale
            E[i, j] = Y[i, j] - (h0 * theta[0] + h1 * theta[1])
            f2 = ud[2] * h0 + h1
            eps = ud[0] * h0 * h0 + ud[1] * f2 * f2
            if eps > best_eps:
                best_eps = eps
                best = j
        _forget(ud, lam, directional, dmax, Phi[i, best, 0] * scale, Phi[i, best, 1] * scale)
        for j in range(m):
            _row_update(theta, ud, Phi[i, j, 0] * scale, Phi[i, j, 1] * scale, Y[i, j])
        W[i, 0] = theta[0] * scale
        W[i, 1] = theta[1] * scale
        d1, d2, u = ud[0], ud[1], ud[2]
        P[i, 0, 0] = (d1 + u * u * d2) * s2
        P[i, 0, 1] = u * d2 * s2
        P[i, 1, 0] = u * d2 * s2
        P[i, 1, 1] = d2 * s2


def _number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise EstimatorError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise EstimatorError(f"{name} must be finite, got {value!r}")
    return value


def _check_w0(owner: str, w0) -> tuple[float, float]:
    try:
        vals = tuple(w0)
    except TypeError:
        raise EstimatorError(f"{owner}.w0 must be a pair (c0 N s/m, k0 N/m), got {w0!r}") from None
    if len(vals) != 2:
        raise EstimatorError(f"{owner}.w0 must be a pair (c0 N s/m, k0 N/m), got {w0!r}")
    return tuple(_number(f"{owner}.w0", v) for v in vals)


def _check_joints(owner: str, joints) -> str:
    if joints not in JOINTS:
        raise EstimatorError(f"{owner}.joints must be one of {', '.join(map(repr, JOINTS))}, got {joints!r}")
    return joints


def regression_arrays(owner: str, y, phi, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(y (1, m), phi (1, m, 2))`` of one regression sample, checked (shared by the estimators)."""
    try:
        y = np.array(y, dtype=float).reshape(-1)
        phi = np.array(phi, dtype=float)
    except (TypeError, ValueError):
        raise EstimatorError(f"{owner}.update needs numeric y (m,) and phi (m, 2)") from None
    if y.shape != (m,) or phi.shape != (m, 2):
        raise EstimatorError(f"{owner} expects y of shape ({m},) and phi of shape ({m}, 2) for its joints "
                             f"setting, got {y.shape} and {phi.shape}")
    if not (np.isfinite(y).all() and np.isfinite(phi).all()):
        raise EstimatorError(f"{owner}.update: y or phi holds NaN or infinite values")
    return y.reshape(1, m), phi.reshape(1, m, 2)


@register("rls")
class ForgettingFactorRLS(RegressionEstimator):
    """Forgetting-factor RLS of (c, k), paper eqs (10)-(13), scaled and in U-D form.

    Parameters
    ----------
    lam : float
        Forgetting factor in (0, 1]; 1 for constant parameters. Memory ~ 1/(1 - lam) samples.
    p0 : float
        Initial covariance ``P0 = p0 I`` of (c, k), SI units squared, relative to a unit residual
        variance (N m)^2 as in the paper: huge values (1e20) mean "unknown". Any value in
        (0, 1e200] is handled soundly.
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    windup_guard : bool
        Directional forgetting (True, default) or the paper's exponential forgetting (False);
        see the module docstring.
    joints : {'both', '1', '2'}
        Regression rows consumed: both joints stacked (default), or one.

    Notes
    -----
    ``covariance`` is the RLS matrix P scaled to SI. It is the parameter covariance only if the
    residual really has unit variance and is white; use :class:`estimators.kalman.KalmanRLS`
    with ``r`` set to the noise level for a calibrated sigma.
    """

    def __init__(self, *, lam: float = 0.99, p0: float = 1e20, w0: tuple[float, float] = (1e-9, 1e-7),
                 windup_guard: bool = True, joints: str = "both") -> None:
        lam = _number("ForgettingFactorRLS.lam", lam)
        if not 0.0 < lam <= 1.0:
            raise EstimatorError(f"ForgettingFactorRLS.lam must be in (0, 1], got {lam!r}")
        p0 = _number("ForgettingFactorRLS.p0", p0)
        if not 0.0 < p0 <= 1e200:
            raise EstimatorError(f"ForgettingFactorRLS.p0 must be in (0, 1e200] (SI units squared), "
                                 f"got {p0!r}")
        if not isinstance(windup_guard, (bool, np.bool_)):
            raise EstimatorError(f"ForgettingFactorRLS.windup_guard must be True or False, "
                                 f"got {windup_guard!r}")
        self._settings = {"lam": lam, "p0": p0, "w0": _check_w0("ForgettingFactorRLS", w0),
                          "windup_guard": bool(windup_guard),
                          "joints": _check_joints("ForgettingFactorRLS", joints)}
        self._theta: np.ndarray | None = None
        self._ud: np.ndarray | None = None
        self._residual: np.ndarray | None = None

    @classmethod
    def paper(cls, joints: str = "both") -> ForgettingFactorRLS:
        """The paper's settings (section 5): lam = 0.99, P0 = 1e20 I, w0 = (1e-9, 1e-7), no guard."""
        return cls(lam=0.99, p0=1e20, w0=(1e-9, 1e-7), windup_guard=False, joints=joints)

    @property
    def joints(self) -> str:
        """The regression rows this estimator consumes ('1', '2' or 'both')."""
        return self._settings["joints"]

    @property
    def _m(self) -> int:
        return len(joint_rows(self.joints))

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        self._scale = math.sqrt(self._settings["p0"])
        # keep P_SI = p0 * D below ~1e290: finite whatever the forgetting does
        self._dmax = min(1e250, 1e290 / self._settings["p0"])
        self._theta = np.asarray(self._settings["w0"], dtype=float) / self._scale
        self._ud = np.array([1.0, 1.0, 0.0])
        self._residual = np.full(self._m, np.nan)

    def _need_state(self) -> None:
        if self._theta is None:
            raise EstimatorError(f"{type(self).__name__}: call reset(context) before using the estimator")

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        P = np.empty((n, 2, 2))
        E = np.empty((n, m))
        s = self._settings
        rls_kernel(Y, Phi, self._scale, s["lam"], s["windup_guard"], self._dmax, self._theta, self._ud,
                   W, P, E)
        if n:
            self._residual = E[-1].copy()
        return BatchResult(W, P, E)

    def update(self, y, phi) -> None:
        self._need_state()
        Y, Phi = regression_arrays(type(self).__name__, y, phi, self._m)
        self._run(Y, Phi)

    def run_batch(self, Y, Phi) -> BatchResult:
        """Absorb a whole record at compiled speed; identical to looping :meth:`update`.

        Parameters
        ----------
        Y : array_like
            Shape (n, m), N m.
        Phi : array_like
            Shape (n, m, 2): columns multiply c (N s/m) and k (N/m).

        Returns
        -------
        BatchResult
            Estimates, covariances and a priori residuals after each sample (SI units). The
            estimator ends in the state after the last sample.
        """
        self._need_state()
        Y = np.ascontiguousarray(Y, dtype=float)
        Phi = np.ascontiguousarray(Phi, dtype=float)
        m = self._m
        if Y.ndim != 2 or Y.shape[1] != m or Phi.shape != (Y.shape[0], m, 2):
            raise EstimatorError(f"{type(self).__name__}.run_batch expects Y (n, {m}) and Phi (n, {m}, 2) "
                                 f"for joints={self.joints!r}, got {Y.shape} and {Phi.shape}")
        if not (np.isfinite(Y).all() and np.isfinite(Phi).all()):
            raise EstimatorError(f"{type(self).__name__}.run_batch: Y/Phi hold NaN or infinite values")
        return self._run(Y, Phi)

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return self._theta * self._scale

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        d1, d2, u = self._ud
        s2 = self._scale ** 2
        return np.array([[(d1 + u * u * d2) * s2, u * d2 * s2], [u * d2 * s2, d2 * s2]])

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
