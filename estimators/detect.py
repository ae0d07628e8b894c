"""Change detection on prewhitened innovations: CUSUM with a threshold set by the false-alarm rate.

When the jaws slide onto other tissue, every estimator's innovations (a priori residuals) grow: the
model it has converged to no longer predicts the data. The detector (Gustafsson, *Adaptive
Filtering and Change Detection*, ch. 5-6) works on any estimator's residual columns (m of them):

1. **Reference.** After :attr:`Detector.warmup_s` (the estimator's own transient: a re-opened
   regression's a priori residuals are back at the noise level within ~20 ms), the next
   :attr:`Detector.reference_s` of residuals are the reference: constant tissue, by assumption.
2. **Prewhiten.** A vector autoregression ``e_k = sum_j A_j e_{k-j} + eps_k`` (least squares, order
   by BIC up to :attr:`Detector.max_order_s`) is fitted on the reference, and every later residual
   is replaced by its one-step prediction error, scaled by the reference's innovation covariance:
   ``z_k = Sigma^(-1/2) (e_k - sum_j A_j e_{k-j})``, close to independent N(0, I) under constant
   tissue. This is what the residuals need: a smoothed, differentiated regression's residuals are
   the angle noise through the regression's filters, Gaussian and stationary but correlated over
   the smoothing window (~55 lags at 10 kHz) with a spectrum far from flat (the differentiator
   nulls it at DC).
3. **CUSUM** for an increase of the variance of z by a factor ``ratio`` (default 4)::

       s_k = z_k^T z_k,   llr_k = 0.5 ((1 - 1/ratio) s_k - m log ratio),   g_k = max(0, g_{k-1} + llr_k)

   with an alarm when g_k > h. Under H0 the llr_k are the log-likelihood ratios of independent
   samples, so Lorden's bound gives a mean time between false alarms of at least e^h samples:
   ``h = log(sample rate / false-alarm rate)`` follows from the chosen rate (default 1 per 1000 s,
   ten times below the target of 1 per 100 s: the whitened residuals are only close to
   independent). A change adds ``phi^T (w_old - w_new)``, a signal in the excitation's band, to
   the residuals; the whitening filter, the inverse of the noise spectrum, raises it where the
   noise is weakest, so a factor-2 change of c or k at 40 dB raises the whitened variance 10-1000
   times and the CUSUM crosses h within a few ms.

The reference grows while no change is building up (the CUSUM at 0 at the end of a 1 s chunk): it
is refitted each time the data since the warm-up have doubled, up to 20000 samples, with the
innovation covariance corrected for the fit's degrees of freedom. A short reference's noise level
is uncertain by ``sqrt(2 / n)`` and the false-alarm rate is sensitive to it: a level 10 % low
multiplies the rate by ~16 at h = 16 (the CUSUM's exponent e^(theta h) has theta = 0.82 instead of
1). A drift of the noise level by less than ``log(ratio) / (1 - 1/ratio)`` (x1.85 for ratio 4) does
not raise the statistic on average. After an alarm the statistic and the reference restart, so no
decision is made for ``warmup_s + reference_s`` after it.
:func:`estimators.runner.run` re-opens the estimator's covariance at each alarm, and once more a
smoothing window later (a smoothed regression's rows around the switch mix the two samples).

Why not the previous design (a running RMS of block means, blocks of the lag where the
autocorrelation falls below 0.2): those blocks were 1-2 samples long, while the residuals stay
correlated over ~55 lags (the long-run variance of the Kalman residuals is 7-9 times their
variance), so the CUSUM's increments were far from independent and Lorden's bound did not apply:
70-90 false alarms per 100 s on constant tissue (``benchmarks/bench_false_alarms.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from microgrip.validation import number

__all__ = ["Detector", "Whitener", "correlation_length", "fit_whitener"]

#: The reference grows to at most this many samples (the regression of the fit is samples x m x order).
_LONGEST_REFERENCE = 20_000


def correlation_length(x: np.ndarray, limit: float = 0.2, max_lag: int = 2000) -> int:
    """First lag at which the autocorrelation of every column of ``x`` (n, m) is below ``limit``."""
    x = np.asarray(x, float)
    x = x - np.mean(x, axis=0)
    n = x.shape[0]
    best = 1
    for j in range(x.shape[1]):
        v = float(np.dot(x[:, j], x[:, j]))
        if v <= 0:
            continue
        f = np.fft.rfft(x[:, j], 2 * n)
        acf = np.fft.irfft(f * np.conj(f))[: min(n, max_lag)] / v
        below = np.nonzero(np.abs(acf) < limit)[0]
        best = max(best, int(below[0]) if below.size else min(n, max_lag))
    return max(1, best)


@dataclass(frozen=True)
class Whitener:
    """A prewhitening filter fitted on a reference: ``z_k = W (e_k / d - sum_j A_j e_{k-j} / d)``.

    ``scale`` (m,) the reference's column RMS ``d``, ``coef`` (p, m, m) the autoregression's
    matrices ``A_j`` (row vectors: ``e_k = sum_j e_{k-j} @ coef[j-1]``), ``transform`` (m, m) the
    inverse Cholesky factor of the innovation covariance.
    """

    scale: np.ndarray
    coef: np.ndarray
    transform: np.ndarray

    @property
    def order(self) -> int:
        return int(self.coef.shape[0])

    def __call__(self, e: np.ndarray) -> np.ndarray:
        """Whitened innovations (n, m) of the residuals ``e`` (n, m); NaN where ``e`` or one of the
        ``order`` samples before it is not finite (and for the first ``order`` rows)."""
        e = np.asarray(e, float)
        n, m = e.shape
        ok = np.all(np.isfinite(e), axis=1)
        x = np.where(ok[:, None], e, 0.0) / self.scale
        eps = x.copy()
        for j, a in enumerate(self.coef, start=1):
            eps[j:] -= x[: n - j] @ a
        z = eps @ self.transform.T
        bad = np.convolve(~ok, np.ones(self.order + 1), mode="full")[:n] > 0
        bad[: self.order] = True
        z[bad] = np.nan
        return z


def fit_whitener(e: np.ndarray, max_order: int) -> Whitener:
    """Least-squares vector autoregression of the reference residuals ``e`` (n, m, finite), order
    0..``max_order`` chosen by BIC (all orders fitted on the same samples)."""
    e = np.asarray(e, float)
    n, m = e.shape
    scale = np.sqrt(np.mean(e * e, axis=0))
    scale = np.where(scale > 0, scale, 1.0)
    x = e / scale
    pmax = int(max(0, min(max_order, (n // 10) // m)))
    y = x[pmax:]
    N = len(y)
    X = np.hstack([x[pmax - j: n - j] for j in range(1, pmax + 1)]) if pmax else np.zeros((N, 0))
    G, b, yy = X.T @ X, X.T @ y, y.T @ y
    # nested orders share one Cholesky factor (the lags of order p are the leading m p columns):
    # with G = L L^T and c = L^-1 b, order p leaves the residual covariance (yy - c_q^T c_q) / N
    q_max = m * pmax
    L = np.linalg.cholesky(G + 1e-12 * np.trace(G) / max(1, q_max) * np.eye(q_max)) if q_max else G
    c = solve_triangular(L, b, lower=True) if q_max else b
    best = None
    for p in range(pmax + 1):
        q = m * p
        S = (yy - c[:q].T @ c[:q]) / N
        S = 0.5 * (S + S.T)
        sign, logdet = np.linalg.slogdet(S)
        if sign <= 0:
            continue
        bic = N * logdet + math.log(N) * m * q
        if best is None or bic < best[0]:
            best = (bic, p, S)
    if best is None:  # degenerate reference (e.g. constant columns): normalise only
        return Whitener(scale, np.zeros((0, m, m)), np.eye(m))
    _, p, S = best
    q = m * p
    S = S * N / max(N - q, 1)  # the residual covariance of the fitted rows is biased low by q of N degrees of freedom
    a = solve_triangular(L[:q, :q].T, c[:q], lower=False) if q else np.zeros((0, m))
    coef = a.reshape(p, m, m)
    return Whitener(scale, coef, np.linalg.inv(np.linalg.cholesky(S)))


def cusum(llr: np.ndarray, h: float, g0: float = 0.0) -> tuple[int | None, float]:
    """First index at which ``g_k = max(0, g_{k-1} + llr_k)`` (``g_-1 = g0``) exceeds ``h`` (or None),
    and the last ``g``.

    Vectorised: ``g_k = S_k - min(-g0, min_{j<=k} S_j)`` with ``S`` the cumulative sum."""
    if llr.size == 0:
        return None, g0
    S = np.cumsum(llr)
    g = S - np.minimum(np.minimum.accumulate(S), -g0)
    hit = np.flatnonzero(g > h)
    return (int(hit[0]) if hit.size else None), float(g[-1])


@dataclass(frozen=True)
class Detector:
    """CUSUM change detector on prewhitened residual columns (see the module docstring).

    Parameters
    ----------
    false_alarms_per_s : float
        Chosen false-alarm rate, 1/s (sets the threshold). Default 1e-3 (one per 1000 s).
    ratio : float
        Variance increase of the whitened residuals the CUSUM is tuned to detect (> 1). Default 4.
    warmup_s : float
        The estimator's transient, skipped before the reference (at the start and after each
        alarm), s. Default 0.05.
    reference_s : float
        Length of the reference period on which the whitening filter and the noise level are
        learnt, s. Default 0.2. No decision is made during ``warmup_s + reference_s``.
    max_order_s : float
        Longest memory of the whitening autoregression, s (its order is chosen by BIC up to
        ``max_order_s / dt`` lags, and at most a tenth of the reference's samples per column).
        Default 0.01: twice the default smoothing window.
    """

    false_alarms_per_s: float = 1e-3
    ratio: float = 4.0
    warmup_s: float = 0.05
    reference_s: float = 0.2
    max_order_s: float = 0.01

    def __post_init__(self) -> None:
        number("Detector.false_alarms_per_s", self.false_alarms_per_s, positive=True, unit="1/s")
        number("Detector.ratio", self.ratio, lo=1.0, lo_open=True)
        number("Detector.warmup_s", self.warmup_s, positive=True, unit="s")
        number("Detector.reference_s", self.reference_s, positive=True, unit="s")
        number("Detector.max_order_s", self.max_order_s, positive=True, unit="s")

    def threshold(self, rate: float) -> float:
        """h = log(mean time between false alarms, in samples at ``rate`` per s): Lorden's bound."""
        return math.log(max(rate / self.false_alarms_per_s, math.e))

    def alarms(self, residual: np.ndarray, dt: float) -> np.ndarray:
        """Sample indices of the alarms in ``residual`` (n, m) sampled every ``dt`` s.

        Each alarm restarts the detector (a new reference is learnt from the samples after it).
        """
        r = np.asarray(residual, dtype=float)
        if r.ndim == 1:
            r = r[:, None]
        n = r.shape[0]
        warm = max(1, int(round(self.warmup_s / dt)))
        ref = max(8, int(round(self.reference_s / dt)))
        out: list[int] = []
        start = 0
        while start + warm + ref < n:
            a = self._first_alarm(r[start:], dt, warm, ref)
            if a is None:
                break
            out.append(start + a)
            start = start + a + 1
        return np.array(out, dtype=int)

    def statistic(self, residual: np.ndarray, dt: float) -> np.ndarray:
        """The whitened ``s_k = z_k^T z_k`` from the start of ``residual``, with the first reference
        only (no growth; NaN up to the end of the reference and where the residuals are not
        finite); chi-square with m degrees of freedom under constant tissue. For diagnosis."""
        r = np.asarray(residual, dtype=float)
        if r.ndim == 1:
            r = r[:, None]
        warm = max(1, int(round(self.warmup_s / dt)))
        ref = max(8, int(round(self.reference_s / dt)))
        s = np.full(r.shape[0], np.nan)
        if warm + ref >= r.shape[0]:
            return s
        w = self._whitener(r, dt, warm, ref)
        if w is not None:
            z = w(r)
            s = np.sum(z * z, axis=1)
            s[: warm + ref] = np.nan
        return s

    def _whitener(self, r: np.ndarray, dt: float, warm: int, ref: int) -> Whitener | None:
        x = r[warm: warm + ref]
        x = x[np.all(np.isfinite(x), axis=1)]
        if len(x) < 8 * r.shape[1]:
            return None
        return fit_whitener(x, max(1, int(round(self.max_order_s / dt))))

    def _first_alarm(self, r: np.ndarray, dt: float, warm: int, ref: int) -> int | None:
        w = self._whitener(r, dt, warm, ref)
        if w is None:
            return None
        n, m = r.shape
        c1 = 0.5 * (1.0 - 1.0 / self.ratio)
        c0 = 0.5 * m * math.log(self.ratio)
        h = self.threshold(1.0 / dt)
        # in chunks (with the filter's history), so an early alarm does not whiten the whole record
        step = max(ref, int(round(1.0 / dt)))
        longest = max(ref, _LONGEST_REFERENCE)
        fitted = ref
        g = 0.0
        for i0 in range(warm + ref, n, step):
            i1 = min(n, i0 + step)
            lo = max(0, i0 - w.order)
            z = w(r[lo:i1])[i0 - lo:]
            s = np.sum(z * z, axis=1)
            llr = np.where(np.isfinite(s), c1 * s - c0, 0.0)
            a, g = cusum(llr, h, g)
            if a is not None:
                return i0 + a
            # the reference grows (refitted each time it has doubled, up to the longest) while no
            # change is building up: a short reference's noise level is uncertain by sqrt(2 / n)
            # and the false-alarm rate is sensitive to it (x16 for a level 10 % low at h = 16)
            have = i1 - warm
            if g == 0.0 and fitted < longest and have >= 2 * fitted:
                fitted = min(have, longest)
                w = self._whitener(r, dt, i1 - fitted, fitted) or w
        return None
