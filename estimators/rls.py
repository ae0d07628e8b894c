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

Honest covariance (``covariance='hac'``, the default)
-----------------------------------------------------
P is the parameter covariance only for white residuals of unit variance. The regression's
residuals are neither: ~1e-15 N m, not 1, and correlated over the differentiator's window, with
a spectrum far from flat (``c +- 4e5 N s/m`` was reported on data that pin c to 1e-9). The
estimators here are linear in the data, so their error ``delta = theta - theta_true`` follows
from the recursion exactly; only the noise's covariance has to be estimated, from the residuals,
Newey-West (Bartlett weights ``kappa(l) = 1 - l / (L + 1)`` for lags ``l <= L``):

* ``lam = 1``: the estimate is regularised least squares, ``delta = P (P0^-1
  delta_0 + sum_i phi_i eps_i)``, and the covariance is the sandwich::

      P (I / p0 + S(w)) P,   S(w) = sum_ij kappa(|i - j|) g_i(w) g_j(w)^T,   g_i = phi_i (y_i - phi_i^T w)

  at the *current* estimate w (not at the estimates of the past, which early on carry the
  start's error into the residuals). ``S(w)`` is a quadratic in w; the sums of
  ``kappa b_i b_j^T``, ``kappa b_i M_j``, ``kappa M_i M_j`` (``b = phi y``, ``M = phi phi^T``) are
  kept (:func:`qnw_push`, O(L) per sample) and S evaluated at any w exactly (:func:`qnw_meat`).
* ``lam < 1``: forgetting reweights the past, and with directional forgetting not by a scalar.
  The error is propagated in information form ``z = P^-1 delta``: forgetting maps it by
  ``M = P_new^-1 P_old`` (``lam I``, or ``I - (1 - mu) h (P h)^T / (h^T P h)`` for the directional
  inflation, Sherman-Morrison, with no cancellation), the rows add the scores
  ``g = sum_j h_j eps_j``. So ``Cov(z)`` is the propagated prior ``C = M C M^T`` plus
  ``S_t = M S_t-1 M^T + g g^T + g d^T + d g^T``, ``d = sum_l kappa(l) c_t-l``, with the last L
  propagated scores c in a ring (:func:`hac_step`), eps replaced by the a posteriori residuals,
  and the covariance is ``P (C + S) P``. (Propagating ``delta`` itself through
  ``F = I - k h^T`` would cancel catastrophically: F's small eigenvalue is ``1 / (1 + h^T P h)``,
  ~1e-42 for the first sample of a record.)

p0 is read as the prior variance of w0 (SI units squared): where the data never excite a
direction the covariance is the prior's (p0, "unknown"), and the shrinkage towards w0 counts as
error. When no data arrive (h = 0) nothing moves, as the estimate does not. The bandwidth L
defaults to :func:`default_bandwidth` (twice the default differentiator's window plus its
stencil: the residuals' autocorrelation reaches one window plus the stencil); pass
``bandwidth=`` with a non-default :class:`~microgrip.regressors.Differentiator`. The reported
matrix is kept numerically SPD and below the bound of P (:func:`spd2`). The same machinery
serves :mod:`estimators.kalman`. ``covariance='p'`` reports the recursion's matrix P (SI), as the
paper does.

What it does not cover is a bias: least squares on derived regressors is biased by their noise
(errors in variables, ~2 standard deviations of c at 40 dB on an elastic sample, hundreds on a
viscous one). And when a parameter's information sits at
low frequency while the residuals' power sits near the filter's corner (k of a viscous sample),
the Bartlett sum leaks that power into it and its sigma comes out too large (up to ~20 times):
conservative.

The inner loop is compiled with numba (cached per user, see :mod:`microgrip._numba_cache`);
:meth:`ForgettingFactorRLS.run_batch` runs it over a whole record and returns the history (the
estimator keeps none).
"""

from __future__ import annotations

import math

import numpy as np

from microgrip._numba_cache import cached_jit
from microgrip.regressors import JOINTS, Differentiator, joint_rows

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register

__all__ = ["ForgettingFactorRLS", "BatchResult", "rls_kernel", "default_bandwidth", "COVARIANCES", "HAC"]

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
    """Bierman update of theta, U-D (``ud = [d1, d2, u12]``) by one row h, unit noise variance.

    Returns the gain ``k`` (theta += k e), (0, 0) for a skipped row."""
    d1, d2, u = ud[0], ud[1], ud[2]
    f1 = h0
    f2 = u * h0 + h1
    v1 = d1 * f1
    v2 = d2 * f2
    a1 = 1.0 + v1 * f1
    a2 = a1 + v2 * f2
    if not (math.isfinite(a2) and math.isfinite(y)):
        return 0.0, 0.0  # an unrepresentably large row: skip it rather than poison the state
    e = y - (h0 * theta[0] + h1 * theta[1])
    b1 = v1 + u * v2
    k0 = b1 / a2
    k1 = v2 / a2
    theta[0] += k0 * e
    theta[1] += k1 * e
    ud[0] = max(d1 / a1, dmin)
    ud[1] = max(d2 * (a1 / a2), dmin)
    ud[2] = u - v1 * f2 / a1
    return k0, k1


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

    Returns ``M = P_new^-1 P_old`` (m00, m01, m10, m11), the map of the information-weighted
    error ``z = P^-1 delta`` (module docstring): ``lam I`` for exponential forgetting,
    ``I - (1 - mu) h (P h)^T / (h^T P h)`` with ``mu = |P h|^2 / (|P h|^2 + g h^T P h)`` for the
    directional one (Sherman-Morrison), computed without cancellation.
    """
    if lam >= 1.0:
        return 1.0, 0.0, 0.0, 1.0
    d1, d2, u = ud[0], ud[1], ud[2]
    if not directional:
        ud[0] = d1 / lam
        ud[1] = d2 / lam
        return lam, 0.0, 0.0, lam  # _condition keeps it finite
    f1 = h0
    f2 = u * h0 + h1
    eps = d1 * f1 * f1 + d2 * f2 * f2  # h^T P h
    if not (eps > 0.0 and math.isfinite(eps)):
        return 1.0, 0.0, 0.0, 1.0  # no excitation: nothing to forget
    v2 = d2 * f2  # v = P h = U D U^T h
    v1 = d1 * f1 + u * v2
    nv = math.hypot(v1, v2)
    if not (nv > 0.0 and math.isfinite(nv)):
        return 1.0, 0.0, 0.0, 1.0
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
    if not g > 0.0:
        return 1.0, 0.0, 0.0, 1.0
    _add_rank_one(ud, g, e1, e2)
    # 1 - mu = g eps / (nv^2 + g eps), divided by eps once more for h (P h)^T / (h^T P h)
    cm = g / (nv * nv + g * eps)
    return 1.0 - cm * h0 * v1, -cm * h0 * v2, -cm * h1 * v1, 1.0 - cm * h1 * v2


@cached_jit()
def _condition(ud, pmax, dmin):
    """Keep the P that the factors reconstruct numerically SPD and its largest eigenvalue <= pmax.

    If ``1 - rho^2 = det P / (P11 P22) = d1 / P11`` is below ``_ETA``, P is inflated along its
    least-variance eigenvector (its largest eigenvalue is left alone) until it is not. Then D is
    scaled so that ``lambda_max(P) <= pmax`` (guard on: 1, the prior; off: a finite bound) and
    floored at ``dmin``.

    Returns ``M = P_new^-1 P_old`` (m00, m01, m10, m11) as in :func:`_forget`: for the inflation
    ``P + g v v^T`` along the eigenvector v of ``lambda_min``, ``I - g / (lambda_min + g) v v^T``;
    for the scaling ``r P``, ``I / r`` (the floor at dmin is not mapped: it only acts on
    variances ~1e-300 SI).
    """
    d1, d2, u = ud[0], ud[1], ud[2]
    p11 = d1 + u * u * d2
    p12 = u * d2
    t = p11 + d2  # trace, >= lambda_max
    short = _ETA * p11 * d2 - d1 * d2  # det P must reach _ETA P11 P22
    if not (short > 0.0 or t > pmax):
        return 1.0, 0.0, 0.0, 1.0  # the common case: nothing to do (D >= dmin already)
    m00, m01, m10, m11 = 1.0, 0.0, 0.0, 1.0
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
            g = 2.0 * short / lmax
            v1 = -x2 / nx
            v2 = x1 / nx
            lmin = d1 * d2 / lmax  # det / lambda_max
            c = g / (lmin + g)
            m00, m01, m10, m11 = 1.0 - c * v1 * v1, -c * v1 * v2, -c * v1 * v2, 1.0 - c * v2 * v2
            _add_rank_one(ud, g, v1, v2)
            d1, d2 = ud[0], ud[1]
    if lmax > pmax * (1.0 + 1e-15):  # not for the rounding of lmax itself: no ratchet
        r = pmax / lmax
        d1 *= r
        d2 *= r
        m00 /= r
        m01 /= r
        m10 /= r
        m11 /= r
    ud[0] = max(d1, dmin)
    ud[1] = max(d2, dmin)
    return m00, m01, m10, m11


#: Reported covariances: the honest one (error propagation with a Newey-West noise term), or the
#: recursion's matrix P (unit residual variance, the paper's).
COVARIANCES = ("hac", "p")
#: Layout of the HAC state: propagated prior C (3: 11, 12, 22), the noise part S (3), the binary
#: exponent of both.
HAC = 7


#: Points of the Differentiator's central difference of the smoothed angles (savgol 5 points, order 4).
_STENCIL = 5


def default_bandwidth(dt: float) -> int:
    """Newey-West bandwidth (samples) of the honest covariance for data at sample period ``dt``.

    Twice the default :class:`~microgrip.regressors.Differentiator` window plus its stencil: the
    residuals' autocorrelation reaches one window plus the stencil; Bartlett weights fall
    linearly to zero at the bandwidth, so twice that keeps the weight on its support >= 1/2.
    """
    d = Differentiator()
    return 2 * d.window_samples(dt) + _STENCIL


def hac_state(bandwidth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fresh HAC state: ``hac`` (7,) = (C = I, S = 0, binary exponent 0), ring (L, 2), ring meta
    (head, count), Bartlett weights (L,)."""
    L = int(bandwidth)
    hac = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    kw = 1.0 - np.arange(1, L + 1) / (L + 1.0)
    return hac, np.zeros((L, 2)), np.zeros(2, dtype=np.int64), kw


#: The stored HAC sums are renormalised by a power of 4 when their size leaves [2^-_RENORM, 2^_RENORM]
#: (exponential forgetting shrinks the information-weighted error by lam^n while P grows: the
#: product is what is reported).
_RENORM = 400


@cached_jit()
def _sym_congruence(hac, base, f00, f01, f10, f11):
    """``X <- F X F^T`` for the symmetric 2x2 ``X = hac[base:base + 3]`` (11, 12, 22)."""
    p11 = hac[base]
    p12 = hac[base + 1]
    p22 = hac[base + 2]
    q11 = f00 * p11 + f01 * p12
    q12 = f00 * p12 + f01 * p22
    q21 = f10 * p11 + f11 * p12
    q22 = f10 * p12 + f11 * p22
    hac[base] = q11 * f00 + q12 * f01
    hac[base + 1] = q11 * f10 + q12 * f11
    hac[base + 2] = q21 * f10 + q22 * f11


@cached_jit()
def hac_step(hac, ring, rmeta, kw, f00, f01, f10, f11, a0, a1):
    """One sample of the error propagation: ``C <- F C F^T``, ``S <- F S F^T + a a^T + a d^T +
    d a^T`` with ``d = sum_l kw[l - 1] c_t-l`` over the ring (the last L vectors c, propagated
    by F here), then push ``a``. See the module docstring. The sums are stored divided by
    ``2^hac[6]`` (the ring by ``2^(hac[6] / 2)``)."""
    if not (f00 == 1.0 and f01 == 0.0 and f10 == 0.0 and f11 == 1.0):
        _sym_congruence(hac, 0, f00, f01, f10, f11)
        _sym_congruence(hac, 3, f00, f01, f10, f11)
        for i in range(rmeta[1]):
            x = ring[i, 0]
            y = ring[i, 1]
            ring[i, 0] = f00 * x + f01 * y
            ring[i, 1] = f10 * x + f11 * y
    if hac[6] != 0.0:
        sc = math.ldexp(1.0, -int(hac[6]) // 2)
        a0 *= sc
        a1 *= sc
    L = ring.shape[0]
    d0 = 0.0
    d1 = 0.0
    if a0 != 0.0 or a1 != 0.0:
        head = rmeta[0]
        for lag in range(1, rmeta[1] + 1):
            idx = head - lag
            if idx < 0:
                idx += L
            w = kw[lag - 1]
            d0 += w * ring[idx, 0]
            d1 += w * ring[idx, 1]
        hac[3] += a0 * a0 + 2.0 * a0 * d0
        hac[4] += a0 * a1 + a0 * d1 + d0 * a1
        hac[5] += a1 * a1 + 2.0 * a1 * d1
    if L > 0:
        head = rmeta[0]
        ring[head, 0] = a0
        ring[head, 1] = a1
        rmeta[0] = head + 1 if head + 1 < L else 0
        if rmeta[1] < L:
            rmeta[1] += 1
    size = abs(hac[0]) + abs(hac[2]) + abs(hac[3]) + abs(hac[5])
    if size > 0.0 and math.isfinite(size):
        ex = math.frexp(size)[1]
        if ex > _RENORM or ex < -_RENORM:
            j = -(ex // 2) * 2  # even: the ring scales by its half
            for q in range(6):
                hac[q] = math.ldexp(hac[q], j)
            for i in range(rmeta[1]):
                ring[i, 0] = math.ldexp(ring[i, 0], j // 2)
                ring[i, 1] = math.ldexp(ring[i, 1], j // 2)
            hac[6] -= j


# ----------------------------------------------------------------- Newey-West at the estimate
#: Size of the accumulators of :func:`qnw_push`: T_bb (2x2), T_bM (2x2x2), T_MM (2x2x2x2).
QNW = 28


def qnw_state(bandwidth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fresh state of :func:`qnw_push`: accumulators (28,), ring (L, 6) of (b, M), ring meta
    (head, count), Bartlett weights (L,)."""
    L = int(bandwidth)
    kw = 1.0 - np.arange(1, L + 1) / (L + 1.0)
    return np.zeros(QNW), np.zeros((L, 6)), np.zeros(2, dtype=np.int64), kw


@cached_jit()
def qnw_pairs(acc, sign, b0, b1, m00, m01, m10, m11, B0, B1, V00, V01, V10, V11):
    """Add (``sign`` = 1) or remove (-1) one sample's terms in the Newey-West sums of
    :func:`qnw_push`: its own ``(i, i)`` pair and its pairs with the samples whose kernel-weighted
    sums are ``B = sum_l k_l b_l`` and ``V = sum_l k_l M_l`` (its neighbours on one side)."""
    b = (b0, b1)
    Bv = (B0, B1)
    M = (m00, m01, m10, m11)
    Mv = (V00, V01, V10, V11)
    for a in range(2):
        for c in range(2):
            acc[2 * a + c] += sign * (b[a] * b[c] + b[a] * Bv[c] + Bv[a] * b[c])
            for d in range(2):
                acc[4 + 4 * a + 2 * c + d] += sign * (b[a] * M[2 * c + d] + b[a] * Mv[2 * c + d] + Bv[a] * M[2 * c + d])
                for e in range(2):
                    acc[12 + 8 * a + 4 * d + 2 * c + e] += sign * (M[2 * a + d] * M[2 * c + e]
                                                                    + M[2 * a + d] * Mv[2 * c + e]
                                                                    + Mv[2 * a + d] * M[2 * c + e])


@cached_jit()
def qnw_push(acc, ring, meta, kw, b0, b1, m00, m01, m10, m11):
    """Add one sample's score ``g(w) = b - M w`` (``b`` (2,), ``M`` (2, 2), SI) to the Newey-West
    sums ``T_bb = sum_ij k_ij b_i b_j^T``, ``T_bM[a, c, d] = sum k_ij b_i,a M_j,cd``, ``T_MM[a, d,
    c, e] = sum k_ij M_i,ad M_j,ce`` (Bartlett ``k_ij``, bandwidth L = the ring's length), from
    which :func:`qnw_meat` evaluates ``sum_ij k_ij g_i(w) g_j(w)^T`` exactly at any w: the
    sandwich of the residuals at the current estimate, not at the estimates of the past."""
    L = ring.shape[0]
    B0 = 0.0
    B1 = 0.0
    V00 = 0.0
    V01 = 0.0
    V10 = 0.0
    V11 = 0.0
    head = meta[0]
    for lag in range(1, meta[1] + 1):
        idx = head - lag
        if idx < 0:
            idx += L
        w = kw[lag - 1]
        B0 += w * ring[idx, 0]
        B1 += w * ring[idx, 1]
        V00 += w * ring[idx, 2]
        V01 += w * ring[idx, 3]
        V10 += w * ring[idx, 4]
        V11 += w * ring[idx, 5]
    qnw_pairs(acc, 1.0, b0, b1, m00, m01, m10, m11, B0, B1, V00, V01, V10, V11)
    if L > 0:
        ring[head, 0] = b0
        ring[head, 1] = b1
        ring[head, 2] = m00
        ring[head, 3] = m01
        ring[head, 4] = m10
        ring[head, 5] = m11
        meta[0] = head + 1 if head + 1 < L else 0
        if meta[1] < L:
            meta[1] += 1


@cached_jit()
def qnw_meat(acc, w0, w1):
    """``S(w) = sum_ij k_ij (b_i - M_i w)(b_j - M_j w)^T`` from :func:`qnw_push`'s sums: (s11, s12, s22)."""
    w = (w0, w1)
    out = np.zeros(3)
    k = 0
    for a, c in ((0, 0), (0, 1), (1, 1)):
        v = acc[2 * a + c]
        for d in range(2):
            v -= (acc[4 + 4 * a + 2 * c + d] + acc[4 + 4 * c + 2 * a + d]) * w[d]
            for e in range(2):
                v += acc[12 + 8 * a + 4 * d + 2 * c + e] * w[d] * w[e]
        out[k] = v
        k += 1
    return out[0], out[1], out[2]


@cached_jit()
def qnw_cov(acc, w0, w1, q00, q01, q10, q11, prior, pmax, dmin):
    """``Q (prior I + S(w)) Q^T`` (SI), made SPD and capped by :func:`spd2`: (v11, v12, v22)."""
    s11, s12, s22 = qnw_meat(acc, w0, w1)
    # S is positive semi-definite in exact arithmetic; rounding (exact data) may not be
    s11 = max(s11, 0.0)
    s22 = max(s22, 0.0)
    lim = math.sqrt(s11 * s22)
    s12 = min(max(s12, -lim), lim)
    x11 = prior + s11
    x12 = s12
    x22 = prior + s22
    t00 = q00 * x11 + q01 * x12
    t01 = q00 * x12 + q01 * x22
    t10 = q10 * x11 + q11 * x12
    t11 = q10 * x12 + q11 * x22
    return spd2(t00 * q00 + t01 * q01, t00 * q10 + t01 * q11, t10 * q10 + t11 * q11, pmax, dmin)


@cached_jit()
def spd2(v11, v12, v22, pmax, dmin):
    """A symmetric 2x2 made numerically SPD and capped, scale-free. Variances floored at
    ``dmin``; then, only if the largest eigenvalue exceeds ``pmax`` or ``1 - rho^2 = det /
    (v11 v22) < _ETA`` (the correlation bound of the RLS P), the eigenvalues are clamped, the
    largest to ``pmax``, the smallest to at least ``_ETA`` times the largest (which bounds
    ``1 - rho^2`` below by ``_ETA``), eigenvectors kept. Returns (v11, v12, v22); (pmax, 0, pmax)
    for non-finite input."""
    if not (math.isfinite(v11) and math.isfinite(v22) and math.isfinite(v12)):
        return pmax, 0.0, pmax
    v11 = max(v11, dmin)
    v22 = max(v22, dmin)
    t = v11 + v22
    a = max(v11 / t, 1e-300)
    b = v12 / t
    c = max(v22 / t, 1e-300)
    l1 = 0.5 + math.hypot(0.5 * (a - c), b)  # largest eigenvalue / t
    if not (l1 * t > pmax * (1.0 + 1e-15) or _ETA * a * c - (a * c - b * b) > 0.0):
        return v11, v12, v22
    l2 = (a * c - b * b) / l1
    x1, x2 = l1 - c, b
    y1, y2 = b, l1 - a
    if abs(y1) + abs(y2) > abs(x1) + abs(x2):
        x1, x2 = y1, y2
    nx = math.hypot(x1, x2)
    e1, e2 = (x1 / nx, x2 / nx) if nx > 0.0 else (1.0, 0.0)
    l1 = min(l1, pmax / t)
    l2 = min(max(l2, _ETA * l1), l1)
    a = l1 * e1 * e1 + l2 * e2 * e2
    b = (l1 - l2) * e1 * e2
    c = l1 * e2 * e2 + l2 * e1 * e1
    return a * t, b * t, c * t


@cached_jit()
def hac_cov(hac, pmax, dmin, s2, P, i):
    """Write the honest covariance ``s2 (C + S)`` (SI; error form, the state is delta) into ``P[i]``."""
    sc = math.ldexp(1.0, int(hac[6]))
    v11, v12, v22 = spd2((hac[0] + hac[3]) * sc, (hac[1] + hac[4]) * sc, (hac[2] + hac[5]) * sc, pmax, dmin)
    P[i, 0, 0] = v11 * s2
    P[i, 0, 1] = v12 * s2
    P[i, 1, 0] = v12 * s2
    P[i, 1, 1] = v22 * s2


@cached_jit()
def hac_cov_info(hac, p11, p12, p22, pmax, dmin, s2, P, i):
    """Write the honest covariance ``s2 Pm (C + S) Pm`` (SI; information form, the state is
    ``z = Pm^-1 delta``, ``Pm = [[p11, p12], [p12, p22]]``) into ``P[i]``."""
    x11 = hac[0] + hac[3]
    x12 = hac[1] + hac[4]
    x22 = hac[2] + hac[5]
    sc = math.ldexp(1.0, int(hac[6]) // 2)  # X is stored over 2^hac[6]: Pm 2^(e/2) X Pm 2^(e/2)
    p11 *= sc
    p12 *= sc
    p22 *= sc
    # Pm X
    q11 = p11 * x11 + p12 * x12
    q12 = p11 * x12 + p12 * x22
    q21 = p12 * x11 + p22 * x12
    q22 = p12 * x12 + p22 * x22
    v11 = q11 * p11 + q12 * p12
    v12 = q11 * p12 + q12 * p22
    v22 = q21 * p12 + q22 * p22
    v11, v12, v22 = spd2(v11, v12, v22, pmax, dmin)
    P[i, 0, 0] = v11 * s2
    P[i, 0, 1] = v12 * s2
    P[i, 1, 0] = v12 * s2
    P[i, 1, 1] = v22 * s2


@cached_jit()
def rls_kernel(Y, Phi, scale, lam, directional, pmax, dmin, theta, ud, W, P, E, honest, hac, ring, rmeta, kw, qacc,
               qring, qmeta):
    """Run the recursion over ``Y`` (n, m) and ``Phi`` (n, m, 2), updating ``theta``/``ud`` in place.

    ``scale`` = sqrt(p0): theta = w / scale. ``pmax``, ``dmin``: bounds of the scaled P (see
    :func:`_condition`). Writes the SI history into ``W`` (n, 2), ``P`` (n, 2, 2) and ``E`` (n, m):
    the honest covariance (``honest``; module docstring: for lam = 1 the Newey-West sums ``qacc``,
    ``qring``, ``qmeta`` of the residuals at the current estimate, else the information-weighted
    error propagation ``hac``, ``ring``, ``rmeta``) or the recursion's P. ``kw``: the kernel weights.
    """
    n, m = Y.shape
    s2 = scale * scale
    exact = lam >= 1.0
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
        m00, m01, m10, m11 = _forget(ud, lam, directional, Phi[i, best, 0] * scale, Phi[i, best, 1] * scale)
        used = 0
        for j in range(m):
            k0, k1 = _row_update(theta, ud, Phi[i, j, 0] * scale, Phi[i, j, 1] * scale, Y[i, j], dmin)
            if k0 != 0.0 or k1 != 0.0:
                used |= 1 << j
        n00, n01, n10, n11 = _condition(ud, pmax, dmin)
        W[i, 0] = theta[0] * scale
        W[i, 1] = theta[1] * scale
        d1, d2, u = ud[0], ud[1], ud[2]
        p11 = d1 + u * u * d2
        p12 = u * d2
        if honest and exact:
            b0 = 0.0
            b1 = 0.0
            a00 = 0.0
            a01 = 0.0
            a11 = 0.0
            for j in range(m):
                if used & (1 << j):
                    f0 = Phi[i, j, 0]
                    f1 = Phi[i, j, 1]
                    b0 += f0 * Y[i, j]
                    b1 += f1 * Y[i, j]
                    a00 += f0 * f0
                    a01 += f0 * f1
                    a11 += f1 * f1
            if used:
                qnw_push(qacc, qring, qmeta, kw, b0, b1, a00, a01, a01, a11)
            else:
                qnw_push(qacc, qring, qmeta, kw, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            v11, v12, v22 = qnw_cov(qacc, W[i, 0], W[i, 1], p11 * s2, p12 * s2, p12 * s2, d2 * s2, 1.0 / s2,
                                    pmax * s2, dmin * s2)
            P[i, 0, 0] = v11
            P[i, 0, 1] = v12
            P[i, 1, 0] = v12
            P[i, 1, 1] = v22
        elif honest:
            g0 = 0.0
            g1 = 0.0
            for j in range(m):  # the scores at the a posteriori estimate: g = sum_j h_j e_j
                if used & (1 << j):
                    h0 = Phi[i, j, 0] * scale
                    h1 = Phi[i, j, 1] * scale
                    e = Y[i, j] - (h0 * theta[0] + h1 * theta[1])
                    g0 += h0 * e
                    g1 += h1 * e
            if not (n00 == 1.0 and n01 == 0.0 and n10 == 0.0 and n11 == 1.0):  # _condition moved P
                m00, m01, m10, m11 = (n00 * m00 + n01 * m10, n00 * m01 + n01 * m11,
                                      n10 * m00 + n11 * m10, n10 * m01 + n11 * m11)
                g0, g1 = n00 * g0 + n01 * g1, n10 * g0 + n11 * g1
            hac_step(hac, ring, rmeta, kw, m00, m01, m10, m11, g0, g1)
            hac_cov_info(hac, p11, p12, d2, pmax, dmin, s2, P, i)
        else:
            P[i, 0, 0] = p11 * s2
            P[i, 0, 1] = p12 * s2
            P[i, 1, 0] = p12 * s2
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


def batch_arrays(owner: str, Y, Phi, m: int, joints: str) -> tuple[np.ndarray, np.ndarray]:
    """``(Y (n, m), Phi (n, m, 2))`` of a whole record's regression, contiguous floats, checked
    (shape for ``joints``, finite values): the one check of every regression estimator's ``run_batch``."""
    Y = np.ascontiguousarray(Y, dtype=float)
    Phi = np.ascontiguousarray(Phi, dtype=float)
    if Y.ndim != 2 or Y.shape[1] != m or Phi.shape != (Y.shape[0], m, 2):
        raise EstimatorError(f"{owner}.run_batch expects Y (n, {m}) and Phi (n, {m}, 2) for joints={joints!r}, got "
                             f"{Y.shape} and {Phi.shape}")
    if not (np.isfinite(Y).all() and np.isfinite(Phi).all()):
        raise EstimatorError(f"{owner}.run_batch: Y/Phi hold NaN or infinite values")
    return Y, Phi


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


def _check_covariance(owner: str, covariance) -> str:
    if covariance not in COVARIANCES:
        raise EstimatorError(f"{owner}.covariance must be one of {', '.join(map(repr, COVARIANCES))}, "
                             f"got {covariance!r}")
    return covariance


def _check_bandwidth(owner: str, bandwidth) -> int | None:
    if bandwidth is None:
        return None
    if isinstance(bandwidth, bool) or not isinstance(bandwidth, (int, np.integer)) or not 0 <= bandwidth <= 100_000:
        raise EstimatorError(f"{owner}.bandwidth must be None or an integer number of samples in [0, 100000], "
                             f"got {bandwidth!r}")
    return int(bandwidth)


def bandwidth_for(setting: int | None, context: Context) -> int:
    """The Newey-West bandwidth in samples: the setting, or :func:`default_bandwidth` at ``context.dt``."""
    return default_bandwidth(context.dt) if setting is None else int(setting)


@register("rls")
class ForgettingFactorRLS(RegressionEstimator):
    """Forgetting-factor RLS of (c, k), paper eqs (10)-(13), scaled and in U-D form.

    Parameters
    ----------
    lam : float
        Forgetting factor in (0, 1]; 1 (the default) for constant parameters, the case of a held
        sample (a change is caught by ``estimate --detect-changes``, which re-opens P). Memory
        ~ 1/(1 - lam) samples. The paper's 0.99 remembers 100 samples: on noisy angles its sigma
        is tens of times the Cramér-Rao bound and its error hundreds to thousands of times
        (``benchmarks/bench_coverage.py``), where ``lam=1`` with the vague ``p0=1e60`` comes
        within a few times of it. Defaults are for a user's record; ``paper()`` is the paper's.
    p0 : float
        Initial covariance ``P0 = p0 I`` of (c, k), SI units squared, relative to a unit residual
        variance (N m)^2 as in the paper. Any value in (0, 1e200] is handled soundly. The honest
        covariance reads it as the prior variance of ``w0`` (SI units squared): a direction the
        data never excite reports it, and the shrinkage towards ``w0`` it causes is part of the
        error. With ``lam=1`` the prior is never forgotten: the residuals are ~1e-15 N m, not 1,
        so the paper's 1e20 weighs ``w0`` like one sample of data while claiming a prior sigma of
        1e10, and the honest sigma is huge (rightly, for that prior); give ``p0=1e60`` (vague
        against any record) for ``lam=1``. With forgetting the prior fades and p0 matters little.
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    windup_guard : bool
        Capped directional forgetting (True, default: the covariance never exceeds P0) or the
        paper's exponential forgetting (False); see the module docstring.
    joints : {'both', '1', '2'}
        Regression rows consumed: joint 2's alone (default), joint 1's, or both stacked. The rows
        are weighted equally; jaw 4 moves ~20 times less than jaw 2, so at the same SNR joint 1's
        row is ~20 times noisier: stacked, it biases c (0 of 16 seeds covered at 40 dB, where
        joint 2 alone covers about as claimed). :class:`estimators.kalman.KalmanRLS`
        weights the rows by their estimated noise instead.
    covariance : {'hac', 'p'}
        What :attr:`covariance` reports: 'hac' (default), the error propagation of this
        recursion with a Newey-West estimate of the residuals' long-run covariance (module
        docstring); 'p', the recursion's matrix P (unit residual variance, the paper's).
    bandwidth : int, optional
        Newey-West bandwidth in samples; :func:`default_bandwidth` of the record's sample
        period by default (matching the default differentiator: give it when the regression
        uses another window).

    Notes
    -----
    The honest covariance accounts for the noise and its correlation, not for a bias: the
    derived regressors carry noise (errors in variables), which attenuates c at low SNR.
    ``ForgettingFactorRLS.paper()`` is the paper's recursion.
    """

    def __init__(self, *, lam: float = 1.0, p0: float = 1e60, w0: tuple[float, float] = (1e-9, 1e-7),
                 windup_guard: bool = True, joints: str = "2", covariance: str = "hac",
                 bandwidth: int | None = None) -> None:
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
                          "joints": _check_joints("ForgettingFactorRLS", joints),
                          "covariance": _check_covariance("ForgettingFactorRLS", covariance),
                          "bandwidth": _check_bandwidth("ForgettingFactorRLS", bandwidth)}
        self._theta: np.ndarray | None = None
        self._ud: np.ndarray | None = None
        self._residual: np.ndarray | None = None

    @classmethod
    def paper(cls, joints: str = "both") -> ForgettingFactorRLS:
        """The paper's settings (section 5), unchanged: lam = 0.99, P0 = 1e20 I, w0 = (1e-9, 1e-7),
        exponential forgetting (no guard), both joints, and the paper's P as the covariance
        (``covariance='p'``; it is not a parameter covariance, see the module docstring)."""
        return cls(lam=0.99, p0=1e20, w0=(1e-9, 1e-7), windup_guard=False, joints=joints, covariance="p")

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
        L = bandwidth_for(self._settings["bandwidth"], context)
        self._hac, self._ring, self._rmeta, self._kw = hac_state(L)
        self._qacc, self._qring, self._qmeta, _ = qnw_state(L)

    def _need_state(self) -> None:
        if self._theta is None:
            raise EstimatorError(f"{type(self).__name__}: call reset(context) before using the estimator")

    def reopen(self) -> None:
        """Re-open the covariance to the prior's, ``P = P0 = p0 I``, keeping the estimate (after a
        detected change, :mod:`estimators.detect`): what the recursion learnt before describes the
        old sample. From here on the estimator is exactly a fresh one started at the current
        estimate (``w0`` = it); the honest covariance restarts with it (prior ``p0`` about that
        point, empty Newey-West sums), so sigma is the prior's until new data arrive."""
        self._need_state()
        self._ud = np.array([1.0, 1.0, 0.0])
        L = len(self._kw)
        self._hac, self._ring, self._rmeta, self._kw = hac_state(L)
        self._qacc, self._qring, self._qmeta, _ = qnw_state(L)

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        P = np.empty((n, 2, 2))
        E = np.empty((n, m))
        s = self._settings
        rls_kernel(Y, Phi, self._scale, s["lam"], s["windup_guard"], self._pmax, self._dmin, self._theta,
                   self._ud, W, P, E, s["covariance"] == "hac", self._hac, self._ring, self._rmeta, self._kw,
                   self._qacc, self._qring, self._qmeta)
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
        Y, Phi = batch_arrays(type(self).__name__, Y, Phi, self._m, self.joints)
        return self._run(Y, Phi)

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return self._theta * self._scale

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        s2 = self._scale ** 2
        d1, d2, u = self._ud
        if self._settings["covariance"] == "hac":
            if self._settings["lam"] >= 1.0:
                w = self._theta * self._scale
                p11, p12, p22 = (d1 + u * u * d2) * s2, u * d2 * s2, d2 * s2
                v11, v12, v22 = qnw_cov(self._qacc, w[0], w[1], p11, p12, p12, p22, 1.0 / s2, self._pmax * s2,
                                        self._dmin * s2)
                return np.array([[v11, v12], [v12, v22]])
            out = np.empty((1, 2, 2))
            hac_cov_info(self._hac, d1 + u * u * d2, u * d2, d2, self._pmax, self._dmin, s2, out, 0)
            return out[0]
        return np.array([[(d1 + u * u * d2) * s2, u * d2 * s2], [u * d2 * s2, d2 * s2]])

    @property
    def P(self) -> np.ndarray:
        """The recursion's matrix P in SI units (the paper's covariance for unit residual variance)."""
        self._need_state()
        d1, d2, u = self._ud
        s2 = self._scale ** 2
        return np.array([[(d1 + u * u * d2) * s2, u * d2 * s2], [u * d2 * s2, d2 * s2]])

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
