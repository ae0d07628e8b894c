"""Forgetting-factor recursive least squares, paper eqs (10)-(13), made numerically sound.

The paper's recursion, per regression row ``y = phi^T w`` with unit residual variance::

    e = y - phi^T w_prev,   K = P_prev phi / (lam + phi^T P_prev phi),   w = w_prev + K e
    P = (P_prev - P_prev phi phi^T P_prev / (lam + phi^T P_prev phi)) / lam

is algebraically the same as: divide P by lam (forgetting), then a Kalman measurement update
with unit noise. This is how it is computed here, with these safeguards:

* **Scaling.** The estimator works in scaled parameters ``theta = w / sqrt(p0)``, an exact
  reparametrisation in which the initial covariance is the identity, so the recursion sees
  numbers of order one however large p0 is (1e20 in the paper) and however small the
  regressors (~1e-8 .. 1e-12 in SI). Below, P is the scaled covariance (``P_SI = p0 P``) and
  ``h = sqrt(p0) phi`` the scaled regressor; the prior is ``P0 = I``.
* **Bierman's U-D update.** ``P = U D U^T`` (``U = [[1, u], [0, 1]]``, ``D = diag(d1, d2)``) is
  updated through its factors, where the textbook subtraction above cancels catastrophically
  (``phi^T P phi / lam`` ~ 1e4 .. 1e30 at start). D stays positive by construction.
* **Windup guard** (on by default): capped directional forgetting. Exponential forgetting
  divides the whole of P by lam at every sample; when the jaws are at rest nothing is learnt
  back and P grows as ``lam^-n`` (1e43 after 1 s at 10 kHz and lam = 0.99). Directional
  forgetting (Kulhavy 1987) inflates P only along the direction the current sample excites::

      P <- P + g e e^T,   e = P h / |P h|,   g_K = (1 - lam)/lam |P h|^2 / (h^T P h)

  i.e. in information form ``R = P^-1 <- R - (1 - lam) h h^T / (h^T P h)``: the information
  seen through h decays by lam, the rest is kept. On its own this still winds up when the
  excitation is weak against the prior: along h it settles at ``(1 - lam) / |h|^2``, far above
  the prior when ``|h|^2 << 1 - lam`` (2.8e18 P0 for SI regressors of 1e-12 and p0 = 1e4):
  forgetting would make the estimator less certain than it was before any data. So the
  inflation is capped, ``g = min(g_K, g_max)``, with ``g_max`` the largest g for which
  ``P + g e e^T <= (1 + tol) I`` (``tol = 1e-13``). In the orthonormal basis ``(e, w)``, with
  ``a = e^T P e``, ``b = w^T P e``, ``c = w^T P w``, that is, by the Schur complement,
  ``g_max = (1 + tol - a) - b^2 / (1 + tol - c)``. Forgetting thus removes data information
  along h but none of the prior's, and the measurement update only ever decreases P: hence
  ``P <= (1 + tol) P0`` at every step. Where the data dominate the prior (the usual case) the
  cap is inactive and this is Kulhavy's rule exactly. The slack ``tol`` matters: when h lies
  along a direction that P knows ~1e12 times better than its prior-level one, ``P h`` carries
  a rounding error of relative size up to ~1e-3 towards the prior-level direction, and the
  exact cap (``tol = 0``) would then forbid any forgetting. With the guard off, the paper's
  exponential forgetting is used and P grows by design; D is then rescaled (the shape of P
  kept) so that the largest eigenvalue stays below 1e150 SI units: P and the product of two of
  its entries stay finite. Without forgetting (lam = 1) P is kept <= (1 + tol) P0 either way.
* **Positive definite as the user sees it.** ``covariance`` reports the entries
  ``P11 = d1 + u^2 d2``, ``P12 = u d2``, ``P22 = d2``. Positive d1, d2 are not enough: when
  ``d1 < 2.2e-16 u^2 d2`` the term d1 is lost in P11 and the reconstructed matrix is singular
  or indefinite in floating point (seen with d1 ~ 1e-300 under constant one-direction
  excitation). As ``1 - rho^2 = det P / (P11 P22) = d1 / P11`` (rho the correlation of c and
  k), the U-D diagonal is kept from falling that far below the other factor: whenever
  ``d1 < eta P11`` (``eta = 1e-12``), P is inflated along its least-variance eigenvector by
  just enough to restore ``det P >= eta P11 P22`` (its largest eigenvalue, hence the bound
  above, is left alone). The correlation matrix ``diag(P)^-1/2 P diag(P)^-1/2`` then keeps a
  condition number below ``4 / eta``, so Cholesky and the eigenvalues of P (scaled or SI: the
  same matrix up to a positive factor) come out positive, ``eta`` being ~4500 times the
  rounding unit. The variances themselves may differ by any factor (a diagonal P is exact). The
  price: if the data pin one combination of (c, k) more than ~1e12 times better than the
  orthogonal one, its reported variance is held there: pessimistic, never over-confident. D is
  also floored at ``1e-300 / p0`` so that no SI variance underflows to zero, and rescaled if
  rounding pushed the largest eigenvalue past its bound.

Stacked joints (``joints='both'``) are processed as sequential scalar updates of the two rows of
a sample, forgetting applied once per sample (along the most informative row, when
directional).

The inner loop is compiled with numba (cached per user, see :mod:`microgrip._numba_cache`);
:meth:`ForgettingFactorRLS.run_batch` runs it over a whole record and returns the history (the
estimator keeps none).
"""

from __future__ import annotations

import math

import numpy as np

from microgrip._numba_cache import cached_jit
from microgrip.regressors import JOINTS, joint_rows

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register

__all__ = ["ForgettingFactorRLS", "BatchResult", "rls_kernel"]

#: Correlation bound: 1 - rho^2 >= _ETA for the P the user sees (see the module docstring).
_ETA = 1e-12
#: Tolerance of "P <= P0": the scaled P is kept <= (1 + _TOL) I. The slack is what lets the cap
#: act on a forgetting direction computed with rounding errors (see the module docstring).
_TOL = 1e-13
_CAP = 1.0 + _TOL
#: Floor of ``_CAP - c`` in the cap: the rounding of an entry of order one.
_TINY = 1e-15
#: Smallest SI variance kept: the U-D diagonal is floored at _SI_MIN / p0 (never 0).
_SI_MIN = 1e-300
#: Largest SI variance that exponential forgetting (guard off) may reach: P_SI, and products of
#: two of its entries (its determinant), stay finite.
_SI_MAX = 1e150


@cached_jit()
def _row_update(theta, ud, h0, h1, y, dmin):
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
    ud[0] = max(d1 / a1, dmin)
    ud[1] = max(d2 * (a1 / a2), dmin)
    ud[2] = u - v1 * f2 / a1


@cached_jit()
def _add_rank_one(ud, g, a1, a2):
    """``U D U^T + g a a^T`` (g >= 0) in place: the Agee-Turner rank-one update of the U-D factors."""
    d1, d2, u = ud[0], ud[1], ud[2]
    d2n = d2 + g * a2 * a2
    b = g * a2 / d2n
    g1 = g * d2 / d2n
    a1 = a1 - a2 * u
    ud[2] = u + b * a1
    ud[1] = d2n
    ud[0] = d1 + g1 * a1 * a1


@cached_jit()
def _forget(ud, lam, directional, h0, h1):
    """Forgetting before a sample: P / lam, or the capped directional inflation along ``P h``.

    Directional (scaled P <= I on entry): ``P + g e e^T`` with ``e = P h / |P h|`` and
    ``g = min(g_K, g_max)``: ``g_K = (1 - lam)/lam |P h|^2 / (h^T P h)`` is Kulhavy's inflation,
    ``g_max`` the largest one that keeps P <= (1 + _TOL) I (the prior), the Schur complement of
    ``(1 + _TOL) I - P`` in the basis ``(e, w)``, ``w`` orthogonal to ``e``.
    """
    if lam >= 1.0:
        return
    d1, d2, u = ud[0], ud[1], ud[2]
    if not directional:
        ud[0] = d1 / lam
        ud[1] = d2 / lam
        return  # _condition keeps it finite
    f1 = h0
    f2 = u * h0 + h1
    eps = d1 * f1 * f1 + d2 * f2 * f2  # h^T P h
    if not (eps > 0.0 and math.isfinite(eps)):
        return  # no excitation: nothing to forget
    v2 = d2 * f2  # v = P h = U D U^T h
    v1 = d1 * f1 + u * v2
    nv = math.hypot(v1, v2)
    if not (nv > 0.0 and math.isfinite(nv)):
        return
    e1 = v1 / nv
    e2 = v2 / nv
    p11 = d1 + u * u * d2
    p12 = u * d2
    p22 = d2
    q1 = p11 * e1 + p12 * e2  # P e
    q2 = p12 * e1 + p22 * e2
    a = e1 * q1 + e2 * q2  # e^T P e
    b = e1 * q2 - e2 * q1  # w^T P e, w = (-e2, e1)
    c = p11 * e2 * e2 - 2.0 * p12 * e1 * e2 + p22 * e1 * e1  # w^T P w
    g = (1.0 - lam) / lam * (nv / eps) * nv
    g_max = (_CAP - a) - b * b / max(_CAP - c, _TINY)
    if g > g_max:
        g = g_max
    if g > 0.0:
        _add_rank_one(ud, g, e1, e2)


@cached_jit()
def _condition(ud, pmax, dmin):
    """Keep the P that the factors reconstruct numerically SPD and its largest eigenvalue <= pmax.

    If ``1 - rho^2 = det P / (P11 P22) = d1 / P11`` is below ``_ETA``, P is inflated along its
    least-variance eigenvector (its largest eigenvalue is left alone) until it is not. Then D is
    scaled so that ``lambda_max(P) <= pmax`` (guard on: 1, the prior; off: a finite bound) and
    floored at ``dmin``.
    """
    d1, d2, u = ud[0], ud[1], ud[2]
    p11 = d1 + u * u * d2
    p12 = u * d2
    t = p11 + d2  # trace, >= lambda_max
    short = _ETA * p11 * d2 - d1 * d2  # det P must reach _ETA P11 P22
    if not (short > 0.0 or t > pmax):
        return  # the common case: nothing to do (D >= dmin already)
    # lambda_max = t/2 + sqrt(((P11 - P22)/2)^2 + P12^2), each term divided by t (no overflow)
    lmax = t * (0.5 + math.hypot(0.5 * (p11 - d2) / t, p12 / t))
    if short > 0.0 and lmax > 0.0 and math.isfinite(short):
        # eigenvector of lambda_max from the better-conditioned of its two formulas; add along
        # the orthogonal one: det grows by delta lambda_max, lambda_max does not move
        x1, x2 = lmax - d2, p12
        y1, y2 = p12, lmax - p11
        if abs(y1) + abs(y2) > abs(x1) + abs(x2):
            x1, x2 = y1, y2
        nx = math.hypot(x1, x2)
        if nx > 0.0:
            _add_rank_one(ud, 2.0 * short / lmax, -x2 / nx, x1 / nx)
            d1, d2 = ud[0], ud[1]
    if lmax > pmax * (1.0 + 1e-15):  # not for the rounding of lmax itself: no ratchet
        r = pmax / lmax
        d1 *= r
        d2 *= r
    ud[0] = max(d1, dmin)
    ud[1] = max(d2, dmin)


@cached_jit()
def rls_kernel(Y, Phi, scale, lam, directional, pmax, dmin, theta, ud, W, P, E):
    """Run the recursion over ``Y`` (n, m) and ``Phi`` (n, m, 2), updating ``theta``/``ud`` in place.

    ``scale`` = sqrt(p0): theta = w / scale. ``pmax``, ``dmin``: bounds of the scaled P (see
    :func:`_condition`). Writes the SI history into ``W`` (n, 2), ``P`` (n, 2, 2) and ``E`` (n, m).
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
        _forget(ud, lam, directional, Phi[i, best, 0] * scale, Phi[i, best, 1] * scale)
        for j in range(m):
            _row_update(theta, ud, Phi[i, j, 0] * scale, Phi[i, j, 1] * scale, Y[i, j], dmin)
        _condition(ud, pmax, dmin)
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
        Capped directional forgetting (True, default: the covariance never exceeds P0) or the
        paper's exponential forgetting (False); see the module docstring.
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
        p0 = self._settings["p0"]
        self._scale = math.sqrt(p0)
        # bounds of the scaled P: lambda_max <= 1 (= P0) with the guard or without forgetting
        # (there only rounding could exceed it), else finite in SI units; variances never below
        # _SI_MIN in SI units
        no_growth = self._settings["windup_guard"] or self._settings["lam"] == 1.0
        self._pmax = _CAP if no_growth else max(1.0, _SI_MAX / p0)
        self._dmin = min(1e-20, max(_SI_MIN, _SI_MIN / p0))
        self._theta = np.asarray(self._settings["w0"], dtype=float) / self._scale
        self._ud = np.array([1.0, 1.0, 0.0])
        self._residual = np.full(self._m, np.nan)

    def reopen(self) -> None:
        """Re-open P to the prior P0 I (SI units squared), keeping the estimate (after a detected change)."""
        self._need_state()
        self._ud = np.array([1.0, 1.0, 0.0])

    def _need_state(self) -> None:
        if self._theta is None:
            raise EstimatorError(f"{type(self).__name__}: call reset(context) before using the estimator")

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        P = np.empty((n, 2, 2))
        E = np.empty((n, m))
        s = self._settings
        rls_kernel(Y, Phi, self._scale, s["lam"], s["windup_guard"], self._pmax, self._dmin, self._theta,
                   self._ud, W, P, E)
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
