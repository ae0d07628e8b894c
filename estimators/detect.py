"""Change detection on normalised innovations: CUSUM with a threshold set by the false-alarm rate.

When the jaws slide onto other tissue, every estimator's innovations (a priori residuals) grow: the
model it has converged to no longer predicts the data. The detector (Gustafsson, *Adaptive
Filtering and Change Detection*, ch. 6) works on any estimator's residual columns:

1. **Normalise.** Each residual column is divided by a reference scale: the RMS of its block
   means over a reference period (an exponential average with time constant :attr:`Detector.memory_s`,
   frozen while an alarm is pending), so the statistic does not depend on units or on how an
   estimator scales its residuals.
2. **Whiten.** Smoothed regressions have residuals correlated over the smoothing window; they are
   averaged over blocks of their correlation length (the first lag at which the autocorrelation of
   the first reference period falls below 0.2, at least 1 sample), so block means are close to
   independent. Kalman innovations are white already: blocks of one sample.
3. **CUSUM** for an increase of the variance of the normalised block means z (m columns) by a factor
   ``ratio`` (default 4: the residual RMS doubles)::

       s_k = z_k^T z_k,   llr_k = 0.5 ((1 - 1/ratio) s_k - m log ratio),   g_k = max(0, g_{k-1} + llr_k)

   with an alarm when g_k > h. Lorden's bound gives a mean time between false alarms of at least
   e^h blocks, so ``h = log(block rate / false-alarm rate)``: the threshold follows from the chosen
   false-alarm rate (default 1 per 1000 s, ten times below the target of 1 per 100 s, because real
   residuals are never exactly Gaussian), not from tuning.

After an alarm the statistic and the reference restart. :func:`run_with_detection` (in the runner)
re-opens the estimator's covariance there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from microgrip.validation import number

__all__ = ["Detector", "correlation_length"]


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
class Detector:
    """CUSUM change detector on residual columns (see the module docstring).

    Parameters
    ----------
    false_alarms_per_s : float
        Chosen false-alarm rate, 1/s (sets the threshold). Default 1e-3 (one per 1000 s).
    ratio : float
        Variance increase the CUSUM is tuned to detect (> 1). Default 4.
    memory_s : float
        Time constant of the reference scale, s. Default 0.5.
    warmup_s : float
        Time before the first decision (the reference and the correlation length are learnt), s.
    """

    false_alarms_per_s: float = 1e-3
    ratio: float = 4.0
    memory_s: float = 0.5
    warmup_s: float = 0.1

    def __post_init__(self) -> None:
        number("Detector.false_alarms_per_s", self.false_alarms_per_s, positive=True, unit="1/s")
        number("Detector.ratio", self.ratio, lo=1.0, lo_open=True)
        number("Detector.memory_s", self.memory_s, positive=True, unit="s")
        number("Detector.warmup_s", self.warmup_s, positive=True, unit="s")

    def threshold(self, block_rate: float) -> float:
        """h = log(mean time between false alarms, in blocks)."""
        return math.log(max(block_rate / self.false_alarms_per_s, math.e))

    def alarms(self, residual: np.ndarray, dt: float) -> np.ndarray:
        """Sample indices of the alarms in ``residual`` (n, m) sampled every ``dt`` s.

        Each alarm restarts the detector (a new reference is learnt from the samples after it).
        """
        r = np.asarray(residual, dtype=float)
        if r.ndim == 1:
            r = r[:, None]
        n, m = r.shape
        ok = np.all(np.isfinite(r), axis=1)
        warm = max(4, int(round(self.warmup_s / dt)))
        out: list[int] = []
        start = 0
        while start + 2 * warm < n:
            a = self._first_alarm(r[start:], ok[start:], dt, warm, m)
            if a is None:
                break
            out.append(start + a)
            start = start + a + 1
        return np.array(out, dtype=int)

    def _first_alarm(self, r: np.ndarray, ok: np.ndarray, dt: float, warm: int, m: int) -> int | None:
        ref = r[:warm][ok[:warm]]
        if len(ref) < 4:
            return None
        L = min(correlation_length(ref), max(1, warm // 4))
        nb = len(r) // L
        blocks = np.nanmean(np.where(ok[: nb * L, None], r[: nb * L], np.nan).reshape(nb, L, m), axis=1)
        h = self.threshold(1.0 / (L * dt))
        lam = math.exp(-L * dt / self.memory_s)
        k0 = max(1, warm // L)
        var = np.mean(blocks[:k0] ** 2, axis=0)
        var = np.where(var > 0, var, np.finfo(float).tiny)
        g = 0.0
        c1 = 0.5 * (1.0 - 1.0 / self.ratio)
        c0 = 0.5 * m * math.log(self.ratio)
        for k in range(k0, nb):
            z = blocks[k]
            if not np.all(np.isfinite(z)):
                continue
            s = float(np.sum(z * z / var))
            g = max(0.0, g + c1 * s - c0)
            if g > h:
                return k * L + L - 1
            if g == 0.0:  # the reference follows slow drifts only while no change is building up
                var = lam * var + (1 - lam) * z * z
        return None
