"""Gradient estimator of (c, k): ``gradient`` (fixed gain, LMS; MATLAB's recursiveLS ``'Gradient'``).

The shared machinery of the gradient family lives here (:func:`gradient_kernel`,
:class:`GradientFamily`); the normalised variant ``ng`` is :mod:`estimators.ng`.

Scaling. The two columns of the regressor differ by decades (u' ~ 1e-5 m/s against u ~ 1e-7 m,
times s ~ 1e-3 m: ~1e-8 m^2/s and ~1e-10 m^2; the rows are ~1e-6 .. 1e-9 at most), so an SI
gradient step would move c almost alone, and a fixed SI gain would be meaningless from one
record to the next. Both estimators therefore step in the coordinates in which each column has
unit size, ``Gamma = diag(1 / s_c, 1 / s_k)``, with ``s`` a running statistic of that column's
squares over all rows seen so far (never of the future):

* ``gradient`` uses the running **peak** ``s = max phi^2``, so that ``phi^T Gamma phi <= 2`` for
  every row: the fixed-gain step ::

      w <- w + gain Gamma phi e,    e = y - phi^T w

  contracts the error along phi by ``1 - gain phi^T Gamma phi`` in ``(-1, 1]`` for every row when
  ``0 < gain < 1``: stable whatever the data (``gain`` is dimensionless; MATLAB's
  ``Gradient`` is this with ``Gamma = I`` in the user's units).
* ``ng`` uses the running **mean square** (``phi^T Gamma phi`` ~ 2 on average), see
  :mod:`estimators.ng`: normalised, it is stable for ``0 < mu < 2`` with any positive Gamma.

Rows of a sample (``joints='both'``) are applied one after the other. A column that has been
exactly zero so far is not stepped (its Gamma is 0). Both forget their start and the noise
alike, geometrically: cheap (O(1) per row for the estimate) and robust, but noisier than least
squares over the whole record by roughly the ratio of the record to their memory.

Covariance (honest, not a bound)
--------------------------------
The recursions are linear in the data: the error obeys ``delta_t = F_t delta_t-1 + a_t``,
``F = prod_rows (I - k phi^T)`` (k the step's gain vector), ``a_t`` the propagated gain-weighted
noise. Its covariance is the prior ``diag(d^2)`` propagated by F (what the estimator has not yet
forgotten of its start: ~d^2 until it has converged; ``d`` from the calibration, see ``p0``)
plus the Newey-West (Bartlett) sum of the propagated noise terms, with the noise replaced by the a posteriori residuals
(:func:`estimators.rls.hac_step`, error form; O(L) per sample, L the bandwidth). It is the
covariance of *this* estimator's error, larger than least squares' (it says what the short
memory costs). Caveats: the residuals early in a run still carry the unconverged error (they are
forgotten with it); like every estimator on derived regressors it does not cover the
errors-in-variables bias. The prior (``p0``) enters only the covariance.
"""

from __future__ import annotations

import math

import numpy as np

from microgrip._numba_cache import cached_jit
from microgrip.regressors import joint_rows

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register
from .rls import (
    _check_bandwidth,
    _check_joints,
    _check_w0,
    _number,
    bandwidth_for,
    batch_arrays,
    hac_cov,
    hac_state,
    hac_step,
    regression_arrays,
)

__all__ = ["Gradient", "GradientFamily", "gradient_kernel"]

_DMIN = 1e-300


@cached_jit()
def gradient_kernel(Y, Phi, normalised, step, eps, w, colsum, hac, ring, rmeta, kw, p0, W, C, E, gains):
    """The gradient recursion over ``Y`` (n, m), ``Phi`` (n, m, 2) (SI).

    ``w`` (2,) the estimate and ``colsum`` (sum phi_c^2, sum phi_k^2, rows, max phi_c^2,
    max phi_k^2) the column statistics, both in place. ``normalised``: ng (Gamma from the mean
    square, step ``mu / (eps + phi^T Gamma phi)``) or gradient (Gamma from the peak, fixed
    ``step``). The honest covariance in error form (``hac`` with ``C_0 = I`` read as ``p0 I``);
    ``gains`` (m, 2) scratch. Writes the history into ``W``, ``C``, ``E``."""
    n, m = Y.shape
    for i in range(n):
        for j in range(m):
            E[i, j] = Y[i, j] - (Phi[i, j, 0] * w[0] + Phi[i, j, 1] * w[1])
        for j in range(m):
            f0 = Phi[i, j, 0]
            f1 = Phi[i, j, 1]
            colsum[0] += f0 * f0
            colsum[1] += f1 * f1
            colsum[2] += 1.0
            colsum[3] = max(colsum[3], f0 * f0)
            colsum[4] = max(colsum[4], f1 * f1)
            if normalised:
                g0 = colsum[2] / colsum[0] if colsum[0] > 0.0 else 0.0
                g1 = colsum[2] / colsum[1] if colsum[1] > 0.0 else 0.0
            else:
                g0 = 1.0 / colsum[3] if colsum[3] > 0.0 else 0.0
                g1 = 1.0 / colsum[4] if colsum[4] > 0.0 else 0.0
            v0 = g0 * f0
            v1 = g1 * f1
            if normalised:
                c = step / (eps + f0 * v0 + f1 * v1)
            else:
                c = step
            k0 = c * v0
            k1 = c * v1
            if not (math.isfinite(k0) and math.isfinite(k1)):
                k0 = 0.0
                k1 = 0.0
            e = Y[i, j] - (f0 * w[0] + f1 * w[1])
            w[0] += k0 * e
            w[1] += k1 * e
            gains[j, 0] = k0
            gains[j, 1] = k1
        W[i, 0] = w[0]
        W[i, 1] = w[1]
        # error propagation of the sample: F = prod_j (I - k_j phi_j^T), a from a posteriori residuals
        f00, f01, f10, f11 = 1.0, 0.0, 0.0, 1.0
        a0 = 0.0
        a1 = 0.0
        for j in range(m):
            k0 = gains[j, 0]
            k1 = gains[j, 1]
            if k0 == 0.0 and k1 == 0.0:
                continue
            h0 = Phi[i, j, 0]
            h1 = Phi[i, j, 1]
            e = Y[i, j] - (h0 * w[0] + h1 * w[1])
            t0 = h0 * f00 + h1 * f10
            t1 = h0 * f01 + h1 * f11
            f00 -= k0 * t0
            f01 -= k0 * t1
            f10 -= k1 * t0
            f11 -= k1 * t1
            ta = h0 * a0 + h1 * a1
            a0 += k0 * (e - ta)
            a1 += k1 * (e - ta)
        # the sums are stored in units of p0 (C_0 = I): scale a accordingly
        sp = math.sqrt(p0)
        hac_step(hac, ring, rmeta, kw, f00, f01, f10, f11, a0 / sp, a1 / sp)
        hac_cov(hac, math.inf, _DMIN / p0, p0, C, i)


class GradientFamily(RegressionEstimator):
    """Shared state and plumbing of :class:`Gradient` and :class:`estimators.ng.NormalisedGradient`."""

    _normalised = True
    _owner = ""

    def _common(self, p0, w0, joints, bandwidth) -> dict:
        if p0 is not None:
            p0 = _number(f"{self._owner}.p0", p0)
            if not 0.0 < p0 <= 1e200:
                raise EstimatorError(f"{self._owner}.p0 must be in (0, 1e200] (SI units squared) or None, got {p0!r}")
        return {"p0": p0, "w0": _check_w0(self._owner, w0), "joints": _check_joints(self._owner, joints),
                "bandwidth": _check_bandwidth(self._owner, bandwidth)}

    @property
    def joints(self) -> str:
        """The regression rows this estimator consumes ('1', '2' or 'both')."""
        return self._settings["joints"]

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        s = self._settings
        self._m = m = len(joint_rows(s["joints"]))
        self._w = np.asarray(s["w0"], dtype=float).copy()
        self._colsum = np.zeros(5)
        self._hac, self._ring, self._rmeta, self._kw = hac_state(bandwidth_for(s["bandwidth"], context))
        self._gains = np.zeros((m, 2))
        self._d = self._prior_std(context)
        self._cov = np.diag(self._d ** 2)
        self._residual = np.full(m, np.nan)

    def _prior_std(self, context: Context) -> np.ndarray:
        """Prior std of the start's error per parameter (N s/m, N/m): sqrt(p0) if given; else from
        the calibration's first estimate (how far the start ``w0`` is from it, plus 3 of its
        sigmas), the only scale the record offers; without one, 1 N s/m and 1 N/m."""
        s = self._settings
        if s["p0"] is not None:
            return np.full(2, math.sqrt(s["p0"]))
        cal = context.calibration
        if cal is not None and cal.model == "kelvin-voigt" and cal.initial is not None and cal.initial_cov is not None:
            sd = np.sqrt(np.diag(np.asarray(cal.initial_cov, float)))
            d = np.abs(np.asarray(cal.initial, float) - self._w) + 3.0 * sd
            if np.all(np.isfinite(d)) and np.all(d > 0.0):
                return d
        return np.ones(2)

    def _need_state(self) -> None:
        if getattr(self, "_w", None) is None:
            raise EstimatorError(f"{type(self).__name__}: call reset(context) before using the estimator")

    def reopen(self) -> None:
        """Re-open the covariance to the prior's (``p0 I`` about the current estimate, empty
        Newey-West sums), keeping the estimate and the column scaling (after a detected change:
        what the error propagation learnt describes the old sample). The gain does not depend on
        a covariance, so the recursion itself goes on unchanged."""
        self._need_state()
        self._hac, self._ring, self._rmeta, self._kw = hac_state(len(self._kw))
        self._cov = np.diag(self._d ** 2)

    def _step(self) -> tuple[float, float]:
        raise NotImplementedError

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        C = np.empty((n, 2, 2))
        E = np.empty((n, m))
        step, eps = self._step()
        # the kernel's prior is p0 I: it runs in the coordinates w / d, where the prior is I (the
        # column-normalised recursion is the same in them: Gamma scales by 1 / d^2, phi by d)
        d = self._d
        w = self._w / d
        gradient_kernel(Y, Phi * d, self._normalised, step, eps, w, self._colsum, self._hac, self._ring,
                        self._rmeta, self._kw, 1.0, W, C, E, self._gains)
        self._w = w * d
        W *= d
        C *= np.outer(d, d)
        if n:
            self._residual = E[-1].copy()
            self._cov = C[-1].copy()
        return BatchResult(W, C, E)

    def update(self, y, phi) -> None:
        """Absorb one sample: ``y`` (m,) N m, ``phi`` (m, 2) (columns multiply c N s/m and k N/m)."""
        self._need_state()
        Y, Phi = regression_arrays(type(self).__name__, y, phi, self._m)
        self._run(Y, Phi)

    def run_batch(self, Y, Phi) -> BatchResult:
        """Absorb a whole record (``Y`` (n, m) N m, ``Phi`` (n, m, 2)) at compiled speed; identical
        to looping :meth:`update`."""
        self._need_state()
        Y, Phi = batch_arrays(type(self).__name__, Y, Phi, self._m, self.joints)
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


@register("gradient")
class Gradient(GradientFamily):
    """Fixed-gain (LMS) gradient of (c, k), each column scaled by its running peak (module docstring).

    Parameters
    ----------
    gain : float
        Dimensionless gain in (0, 1): the step is ``gain Gamma phi e`` with
        ``Gamma = diag(1 / max phi_c^2, 1 / max phi_k^2)`` (peaks so far, (m^2/s)^-2 and
        (m^2)^-2), so ``phi^T Gamma phi <= 2`` and every gain below 1 is stable. Default 0.012: a
        memory of ~80 / (mean of ``phi^T Gamma phi``) rows along each excited direction, a few
        hundred samples for a multisine (crest factor ~2-3): from the default start (decades
        off) it is within 1 % after 0.6 s of the multisine at 10 kHz on exact data (the
        conformance record), and on 6 seeded 4 s, 40 dB records its error at the end was ~9 (c)
        and ~8 (k) times the Cramér-Rao bound. Smaller gains come closer to the bound on long
        records (0.005: ~5 and ~4) but converge more slowly (0.005: 14 % off after 0.6 s).
    p0 : float, optional
        Prior variance of the start's error for the honest covariance, SI units squared, both
        parameters (the recursion does not use it). Default: per parameter from the record, the
        squared distance of ``w0`` from the calibration's first estimate plus 3 of its sigmas
        (the start is that far off; a fixed p0 = 1, a hundred times the stiffest sample, kept
        sigma 1e3-1e6 times the bound after a 1 s record, because the start is forgotten slowly
        in the less excited direction); 1 when the calibration has no Kelvin-Voigt estimate.
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    joints : {'2', '1', 'both'}
        Regression rows consumed (default '2', as for ``rls``).
    bandwidth : int, optional
        Newey-West bandwidth of the honest covariance, samples; default
        :func:`estimators.rls.default_bandwidth` of the record's sample period.
    """

    _normalised = False
    _owner = "Gradient"

    def __init__(self, *, gain: float = 0.012, p0: float | None = None, w0: tuple[float, float] = (1e-9, 1e-7),
                 joints: str = "2", bandwidth: int | None = None) -> None:
        gain = _number("Gradient.gain", gain)
        if not 0.0 < gain < 1.0:
            raise EstimatorError(f"Gradient.gain must be in (0, 1) (dimensionless; peak-normalised), got {gain!r}")
        self._settings = {"gain": gain, **self._common(p0, w0, joints, bandwidth)}
        self._w = None

    def _step(self) -> tuple[float, float]:
        return self._settings["gain"], 0.0
