"""Finite-history least squares over the last N samples: ``window`` (MATLAB's recursiveLS
``History='Finite'``).

The estimate after sample t is the exact (prior-regularised) least squares over samples
``t - N + 1 .. t``::

    w_t = R_t^-1 r_t,   R_t = I / p0 + sum_{i in window} phi_i phi_i^T,   r_t = w0 / p0 + sum phi_i y_i

(both joints' rows of a sample summed). Each sample adds its rank-one terms and removes those of
the sample that leaves the window (update/downdate of the information). A downdate subtracts,
and rounding accumulates as ``eps |sum|`` per step however small the window's own information
has become (after a loss of excitation, say), so every ``recompute`` samples (default: N) the
sums are rebuilt from the stored window, exactly: the cost per sample stays bounded (O(m) for
the sums, O(m N / recompute) amortised for the rebuild, plus the covariance's O(L)). R is 2x2
and symmetric positive definite: it is solved by its closed-form Cholesky factor on the
diagonally equilibrated matrix, so the solution's error is ~eps times the condition number of
the equilibrated R (``tests/test_recursivels.py``: equal to ``numpy.linalg.lstsq`` over the same
rows to 1e-9 relative, through the rebuilds). Until the window is full this is the growing-window
least squares (exactly: ``rls`` with ``lam = 1`` reaches the same answer only once its start-up
safeguards have been outweighed by the data).

Covariance: the honest one of :mod:`estimators.rls`, ``R^-1 (I / p0 + f S(w)) R^-1`` with S the
Newey-West sum over the window of the scores ``phi_i (y_i - phi_i^T w)`` at the current estimate
and ``f = n / (n - 2)`` the degrees-of-freedom factor for n rows (the prior's ``p0 I`` while
``n <= 2``: the residuals of an exactly determined fit say nothing about the noise);
its sums are updated and downdated with the window (a sample leaving takes its pairs with the
L samples after it) and rebuilt with R.
"""

from __future__ import annotations

import math

import numpy as np

from microgrip._numba_cache import cached_jit
from microgrip.regressors import joint_rows

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register
from .rls import (
    QNW,
    _check_bandwidth,
    _check_joints,
    _check_w0,
    _number,
    bandwidth_for,
    batch_arrays,
    qnw_meat,
    qnw_pairs,
    regression_arrays,
    spd2,
)

__all__ = ["SlidingWindowLS", "window_kernel"]

_DMIN = 1e-300


@cached_jit()
def _sample_bm(buf, pos):
    """``b = sum_j phi_j y_j`` and ``M = sum_j phi_j phi_j^T`` of the stored sample at ``pos``."""
    m = buf.shape[1]
    b0 = 0.0
    b1 = 0.0
    a00 = 0.0
    a01 = 0.0
    a11 = 0.0
    for j in range(m):
        f0 = buf[pos, j, 0]
        f1 = buf[pos, j, 1]
        y = buf[pos, j, 2]
        b0 += f0 * y
        b1 += f1 * y
        a00 += f0 * f0
        a01 += f0 * f1
        a11 += f1 * f1
    return b0, b1, a00, a01, a11


@cached_jit()
def _neighbours(buf, pos, step, count, kw):
    """Kernel-weighted sums of b and M over the ``count`` stored samples after (``step`` = 1) or
    before (-1) position ``pos`` (ring of ``buf.shape[0]``)."""
    N = buf.shape[0]
    B0 = 0.0
    B1 = 0.0
    V00 = 0.0
    V01 = 0.0
    V11 = 0.0
    for lag in range(1, count + 1):
        q = pos + step * lag
        q %= N
        w = kw[lag - 1]
        b0, b1, a00, a01, a11 = _sample_bm(buf, q)
        B0 += w * b0
        B1 += w * b1
        V00 += w * a00
        V01 += w * a01
        V11 += w * a11
    return B0, B1, V00, V01, V11


@cached_jit()
def _rebuild(buf, meta, kw, sums, qacc):
    """Recompute the window's sums ``sums = [R00, R01, R11, r0, r1]`` (data part) and the
    Newey-West sums from the stored samples (oldest at ``meta[0]`` when full)."""
    N = buf.shape[0]
    count = meta[1]
    start = (meta[0] - count) % N
    for q in range(5):
        sums[q] = 0.0
    for q in range(qacc.shape[0]):
        qacc[q] = 0.0
    L = kw.shape[0]
    for k in range(count):
        pos = (start + k) % N
        b0, b1, a00, a01, a11 = _sample_bm(buf, pos)
        sums[0] += a00
        sums[1] += a01
        sums[2] += a11
        sums[3] += b0
        sums[4] += b1
        B0, B1, V00, V01, V11 = _neighbours(buf, pos, -1, min(L, k), kw)
        qnw_pairs(qacc, 1.0, b0, b1, a00, a01, a01, a11, B0, B1, V00, V01, V01, V11)


@cached_jit()
def window_cov(qacc, w0, w1, q00, q01, q11, prior, rows, p0, dmin):
    """The honest covariance of the window estimate: ``Q (prior I + rows / (rows - 2) S(w)) Q``
    (``Q = R^-1``, S the Newey-West sum of the scores at ``w``, with the degrees-of-freedom factor
    of two fitted parameters), made SPD by :func:`estimators.rls.spd2`. With ``rows <= 2`` the
    residuals say nothing about the noise (an exactly determined fit): the prior's ``p0 I``
    ("unknown") is reported. Returns (v11, v12, v22), SI."""
    if rows <= 2:
        return p0, 0.0, p0
    s11, s12, s22 = qnw_meat(qacc, w0, w1)
    f = rows / (rows - 2.0)
    s11 = max(s11, 0.0) * f
    s22 = max(s22, 0.0) * f
    lim = math.sqrt(s11 * s22)
    s12 = min(max(s12 * f, -lim), lim)
    x11 = prior + s11
    x22 = prior + s22
    t00 = q00 * x11 + q01 * s12
    t01 = q00 * s12 + q01 * x22
    t10 = q01 * x11 + q11 * s12
    t11 = q01 * s12 + q11 * x22
    return spd2(t00 * q00 + t01 * q01, t00 * q01 + t01 * q11, t10 * q01 + t11 * q11, math.inf, dmin)


@cached_jit()
def window_kernel(Y, Phi, buf, meta, kw, sums, qacc, prior, w0, recompute, w, W, C, E, dmin):
    """The sliding window over ``Y`` (n, m), ``Phi`` (n, m, 2) (SI): ``buf`` (N, m, 3) the stored
    window (phi, y per row), ``meta`` = (next position, count, samples since the last rebuild),
    ``sums`` its data sums, ``qacc`` the Newey-West sums, ``prior`` = 1 / p0, ``w0`` (2,), ``w`` (2,)
    the estimate (in place); writes the history into ``W``, ``C``, ``E``."""
    n, m = Y.shape
    N = buf.shape[0]
    L = kw.shape[0]
    for i in range(n):
        for j in range(m):
            E[i, j] = Y[i, j] - (Phi[i, j, 0] * w[0] + Phi[i, j, 1] * w[1])
        head = meta[0]
        if meta[1] == N:  # the oldest sample (at head) leaves: its sums and its pairs with the L after it
            b0, b1, a00, a01, a11 = _sample_bm(buf, head)
            sums[0] -= a00
            sums[1] -= a01
            sums[2] -= a11
            sums[3] -= b0
            sums[4] -= b1
            B0, B1, V00, V01, V11 = _neighbours(buf, head, 1, min(L, N - 1), kw)
            qnw_pairs(qacc, -1.0, b0, b1, a00, a01, a01, a11, B0, B1, V00, V01, V01, V11)
            meta[1] -= 1
        for j in range(m):
            buf[head, j, 0] = Phi[i, j, 0]
            buf[head, j, 1] = Phi[i, j, 1]
            buf[head, j, 2] = Y[i, j]
        b0, b1, a00, a01, a11 = _sample_bm(buf, head)
        sums[0] += a00
        sums[1] += a01
        sums[2] += a11
        sums[3] += b0
        sums[4] += b1
        B0, B1, V00, V01, V11 = _neighbours(buf, head, -1, min(L, meta[1]), kw)
        qnw_pairs(qacc, 1.0, b0, b1, a00, a01, a01, a11, B0, B1, V00, V01, V01, V11)
        meta[0] = head + 1 if head + 1 < N else 0
        meta[1] += 1
        meta[2] += 1
        if meta[2] >= recompute:
            _rebuild(buf, meta, kw, sums, qacc)
            meta[2] = 0
        # solve (prior I + R) w = prior w0 + r by the Cholesky factor of the equilibrated matrix
        r00 = prior + sums[0]
        r01 = sums[1]
        r11 = prior + sums[2]
        t0 = prior * w0[0] + sums[3]
        t1 = prior * w0[1] + sums[4]
        d0 = 1.0 / math.sqrt(r00)
        d1 = 1.0 / math.sqrt(r11)
        c01 = r01 * d0 * d1  # equilibrated: [[1, c01], [c01, 1]]
        l11 = math.sqrt(max(1.0 - c01 * c01, 1e-300))
        u0 = t0 * d0
        u1 = (t1 * d1 - c01 * u0) / l11
        x1 = u1 / l11
        x0 = u0 - c01 * x1
        w[0] = x0 * d0
        w[1] = x1 * d1
        W[i, 0] = w[0]
        W[i, 1] = w[1]
        # R^-1 = D (E^-1) D, E^-1 = [[1, -c01], [-c01, 1]] / (1 - c01^2)
        den = l11 * l11
        q00 = d0 * d0 / den
        q01 = -c01 * d0 * d1 / den
        q11 = d1 * d1 / den
        v11, v12, v22 = window_cov(qacc, w[0], w[1], q00, q01, q11, prior, meta[1] * m, 1.0 / prior, dmin)
        C[i, 0, 0] = v11
        C[i, 0, 1] = v12
        C[i, 1, 0] = v12
        C[i, 1, 1] = v22


@register("window")
class SlidingWindowLS(RegressionEstimator):
    """Exact least squares over the last ``length`` samples (module docstring).

    Parameters
    ----------
    length : int
        Window length N in samples (>= 2). Default 20000 (2 s at 10 kHz, 10 s at 2 kHz): long
        enough to average the noise of a constant sample, short enough to follow one that changes
        between grips.
    p0 : float
        Prior variance of ``w0`` (SI units squared), as in :class:`~estimators.rls.ForgettingFactorRLS`
        (default 1e60: vague); the prior is kept, not slid out.
    w0 : (float, float)
        Prior mean (c N s/m, k N/m).
    joints : {'2', '1', 'both'}
        Regression rows consumed (default '2', as for ``rls``).
    recompute : int, optional
        Rebuild the window's sums from the stored samples every this many samples (the guard
        against downdating drift); default ``length``.
    bandwidth : int, optional
        Newey-West bandwidth of the honest covariance, samples; default
        :func:`estimators.rls.default_bandwidth`, at most ``length - 1``.
    """

    def __init__(self, *, length: int = 20_000, p0: float = 1e60, w0: tuple[float, float] = (1e-9, 1e-7),
                 joints: str = "2", recompute: int | None = None, bandwidth: int | None = None) -> None:
        if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or not 2 <= length <= 10_000_000:
            raise EstimatorError(f"SlidingWindowLS.length must be an integer number of samples in [2, 1e7], "
                                 f"got {length!r}")
        p0 = _number("SlidingWindowLS.p0", p0)
        if not 0.0 < p0 <= 1e200:
            raise EstimatorError(f"SlidingWindowLS.p0 must be in (0, 1e200] (SI units squared), got {p0!r}")
        if recompute is not None and (isinstance(recompute, bool) or not isinstance(recompute, (int, np.integer))
                                      or recompute < 1):
            raise EstimatorError(f"SlidingWindowLS.recompute must be None or a positive integer, got {recompute!r}")
        self._settings = {"length": int(length), "p0": p0, "w0": _check_w0("SlidingWindowLS", w0),
                          "joints": _check_joints("SlidingWindowLS", joints),
                          "recompute": None if recompute is None else int(recompute),
                          "bandwidth": _check_bandwidth("SlidingWindowLS", bandwidth)}
        self._w: np.ndarray | None = None

    @property
    def joints(self) -> str:
        """The regression rows this estimator consumes ('1', '2' or 'both')."""
        return self._settings["joints"]

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        s = self._settings
        self._m = m = len(joint_rows(s["joints"]))
        N = s["length"]
        L = min(bandwidth_for(s["bandwidth"], context), N - 1)
        self._kw = 1.0 - np.arange(1, L + 1) / (L + 1.0)
        self._buf = np.zeros((N, m, 3))
        self._meta = np.zeros(3, dtype=np.int64)
        self._sums = np.zeros(5)
        self._qacc = np.zeros(QNW)
        self._prior = 1.0 / s["p0"]
        self._w0 = np.asarray(s["w0"], dtype=float)
        self._w = self._w0.copy()
        self._recompute = N if s["recompute"] is None else s["recompute"]
        self._cov = np.eye(2) * s["p0"]
        self._residual = np.full(m, np.nan)

    def reopen(self) -> None:
        """Re-open after a detected change: the stored window is emptied (it describes the old
        sample) and the prior mean becomes the current estimate, so from here on the estimator is
        exactly a fresh one started at it (``w0`` = the estimate, prior variance ``p0``); sigma is
        the prior's until new data arrive."""
        self._need_state()
        self._w0 = self._w.copy()
        self._buf[...] = 0.0
        self._meta[...] = 0
        self._sums[...] = 0.0
        self._qacc[...] = 0.0
        self._cov = np.eye(2) * self._settings["p0"]

    def _need_state(self) -> None:
        if getattr(self, "_w", None) is None:
            raise EstimatorError("SlidingWindowLS: call reset(context) before using the estimator")

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        C = np.empty((n, 2, 2))
        E = np.empty((n, m))
        window_kernel(Y, Phi, self._buf, self._meta, self._kw, self._sums, self._qacc, self._prior, self._w0,
                      self._recompute, self._w, W, C, E, _DMIN)
        if n:
            self._residual = E[-1].copy()
            self._cov = C[-1].copy()
        return BatchResult(W, C, E)

    def update(self, y, phi) -> None:
        self._need_state()
        Y, Phi = regression_arrays("SlidingWindowLS", y, phi, self._m)
        self._run(Y, Phi)

    def run_batch(self, Y, Phi) -> BatchResult:
        """Absorb a whole record at compiled speed; identical to looping :meth:`update`."""
        self._need_state()
        Y, Phi = batch_arrays("SlidingWindowLS", Y, Phi, self._m, self.joints)
        return self._run(Y, Phi)

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return self._w.copy()

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        return self._cov.copy()

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
