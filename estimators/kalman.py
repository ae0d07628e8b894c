"""Kalman-filter estimation of (c, k): the parameters as a random walk, ``filterpy`` underneath.

State ``w = (c, k)``, ``w_{t+1} = w_t + v`` (F = I), measurement ``y_t = phi_t^T w_t + e`` (H =
phi^T per sample). With no process noise and unit measurement variance this is exactly RLS with
lam = 1 (the paper's remark that forgetting-factor RLS is a special case of the Kalman filter).

The arithmetic is filterpy's ``KalmanFilter.predict()`` / ``update()`` (Joseph form), compiled
operation for operation in :func:`kf_kernel`, which :meth:`KalmanRLS.update` and
:meth:`KalmanRLS.run_batch` both run (so the two agree to the last bit; with the data weighted by
an estimated r ~1e-30 (N m)^2 the first updates cancel catastrophically in any Joseph-form
arithmetic, and two different operation orders drift apart by ~1e-7 relative); a
``filterpy.kalman.KalmanFilter`` holds the state (``x``, ``P``), and ``tests/test_kalman.py``
checks the kernel against filterpy's own update.

Scaling: the filter does plain arithmetic on P (1e20 in the paper's units) and on regressors
of ~1e-10, so it runs in scaled units: parameters ``theta = w / sqrt(p0)`` (P0 = I) and
each measurement row divided by its noise standard deviation ``sqrt(r_i)`` (R = I). Both are
exact changes of variables, so the answer is that of the unscaled filter.

Noise level (``r=None``, the default): offline (:func:`estimators.runner.run`, the CLI, the
harness) each row is weighted by the record's own level, ``Context.regression_noise``: the
white-noise variance equivalent to that row's residuals over the whole record
(:func:`estimators.runner.regression_noise`), fixed from the first sample. Online (``update()``
without it, the python-control block) each row's measurement variance is estimated from the data
as it arrives, the long-run (Newey-West, Bartlett) variance of that row's a posteriori residuals
``y - phi^T w_t`` since the start, over the same bandwidth as the honest covariance. That is the
white-noise level equivalent to the correlated residuals of a smoothed, differentiated
regression (their variance spread over the correlation length), so it weights the rows of
``joints='both'`` against each other (joint 1's noise is ~20 times joint 2's at the same SNR)
and the data against ``q`` the way a calibrated r would. Until a row has ``bandwidth + 1``
residuals its r is 1 (N m)^2, the paper's unit variance: those first samples then weigh ~1e-30 of
the later ones and are in effect discarded (a fraction ``bandwidth / n`` of the record). That
online level is fragile: the first residuals after an overfitted start are tiny, the samples they
weight dominate the rest of the record, and a wrong start can stay with a tight sigma (1 run in
240 of ``bench_fidelity``'s 10-seed grid, c = -5.2e-8 +- 1.6e-9 N s/m for a true 8.4e-11), which
is why the offline runs use the record's level.

Covariance (``covariance='hac'``, the default): the honest covariance of
:mod:`estimators.rls`. With ``q = 0`` the filter is weighted least squares and this is the
sandwich ``P (I / p0 + S) P`` with S the Newey-West sum of the weighted scores
``sum_j phi_j e_j / r_j`` at the current estimate. With ``q > 0`` the error of the recursion is
propagated in information form ``z = P^-1 delta``: the prediction maps ``z`` by
``M = (P + Q)^-1 P`` and adds the random walk's ``(P + Q)^-1 Q (P + Q)^-1``, the update adds the
scores (at the a posteriori estimates), whose long-run covariance is the Newey-West sum; the
report is ``P (C + S) P``. It does not rely on r being
right: with a wrong r the filter weighs the data less well, and the covariance says so.
``covariance='p'`` reports the filter's P (right only when r is the variance of white noise).
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from filterpy.kalman import KalmanFilter

from microgrip._numba_cache import cached_jit
from microgrip.regressors import joint_rows

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register
from .rls import (
    _check_bandwidth,
    _check_covariance,
    _check_joints,
    _check_w0,
    _number,
    bandwidth_for,
    batch_arrays,
    hac_cov_info,
    hac_state,
    hac_step,
    qnw_cov,
    qnw_push,
    qnw_state,
    regression_arrays,
)

__all__ = ["KalmanRLS", "lrv_push", "lrv_value"]

#: Variance floor of the reported covariance (scaled units), as in RLS.
_DMIN = 1e-300


@cached_jit()
def lrv_push(acc, ring, meta, kw, e):
    """Add the residual ``e`` to a running Bartlett long-run variance: ``acc = [sum e^2,
    sum_l kw[l-1] sum_i e_i e_i-l, count]``; ``ring`` (L,) the last L residuals, ``meta`` its
    (head, count)."""
    L = ring.shape[0]
    cross = 0.0
    head = meta[0]
    for lag in range(1, meta[1] + 1):
        idx = head - lag
        if idx < 0:
            idx += L
        cross += kw[lag - 1] * ring[idx]
    acc[0] += e * e
    acc[1] += e * cross
    acc[2] += 1.0
    if L > 0:
        ring[head] = e
        meta[0] = head + 1 if head + 1 < L else 0
        if meta[1] < L:
            meta[1] += 1


@cached_jit()
def lrv_value(acc):
    """The long-run variance per sample of :func:`lrv_push`'s sums (floored at 1e-3 of the plain
    variance: the Bartlett sum is >= 0, the floor only keeps rounding from reaching 0)."""
    if acc[2] <= 0.0:
        return math.nan
    plain = acc[0] / acc[2]
    return max((acc[0] + 2.0 * acc[1]) / acc[2], 1e-3 * plain, 1e-300)


@cached_jit()
def kf_hac_step(hac, ring, rmeta, kw, p11, p12, p22, q, g0, g1):
    """One sample of the information-form error propagation of the random-walk filter: the
    prediction from the posterior ``P = [[p11, p12], [p12, p22]]`` with ``Q = q I`` maps z by
    ``M = (P + qI)^-1 P = V diag(l / (l + q)) V^T`` and adds ``q (P + qI)^-2`` to the prior part;
    then the scores ``g`` (see :func:`estimators.rls.hac_step`)."""
    t = p11 + p22
    if q > 0.0 and not (t > 0.0 and math.isfinite(t)):
        # P not positive (the catastrophic cancellation of the first updates at a tiny r, module
        # docstring): its eigenvalues are noise, and (P + qI)^-1 P of them would be ~0 with a
        # 1/q random-walk term that never decays. Propagate as for q = 0 until P is sane again.
        hac_step(hac, ring, rmeta, kw, 1.0, 0.0, 0.0, 1.0, g0, g1)
    elif q > 0.0:
        lmax = t * (0.5 + math.hypot(0.5 * (p11 - p22) / t, p12 / t)) if t > 0.0 else 0.0
        lmin = (p11 * p22 - p12 * p12) / lmax if lmax > 0.0 else 0.0
        # the determinant of a stored P loses the small eigenvalue below ~eps lmax (the first
        # samples weighted by an estimated r ~1e-30 make P that ill-conditioned): rounding would
        # give lmin = 0, which reads as "q dominates" and adds ~1/q to the prior part
        lmin = max(lmin, 4.0 * 2.220446049250313e-16 * lmax)
        x1, x2 = lmax - p22, p12
        y1, y2 = p12, lmax - p11
        if abs(y1) + abs(y2) > abs(x1) + abs(x2):
            x1, x2 = y1, y2
        nx = math.hypot(x1, x2)
        e1, e2 = (x1 / nx, x2 / nx) if nx > 0.0 else (1.0, 0.0)
        a = lmax / (lmax + q)
        b = lmin / (lmin + q)
        m00 = a * e1 * e1 + b * e2 * e2
        m01 = (a - b) * e1 * e2
        m11 = a * e2 * e2 + b * e1 * e1
        hac_step(hac, ring, rmeta, kw, m00, m01, m01, m11, g0, g1)
        sc = math.ldexp(1.0, -int(hac[6]))  # the sums are stored over 2^hac[6]
        ca = sc * q / ((lmax + q) * (lmax + q))
        cb = sc * q / ((lmin + q) * (lmin + q))
        hac[0] += ca * e1 * e1 + cb * e2 * e2
        hac[1] += (ca - cb) * e1 * e2
        hac[2] += ca * e2 * e2 + cb * e1 * e1
    else:
        hac_step(hac, ring, rmeta, kw, 1.0, 0.0, 0.0, 1.0, g0, g1)


@cached_jit()
def kf_kernel(Y, Phi, w_scale, q, x, P, r, estimate_r, L, honest, hac, ring, rmeta, kw, lrv, lrv_ring, lrv_meta,
              W, C, E, p0, qacc, qring, qmeta):
    """:meth:`KalmanRLS.run_batch` compiled: filterpy's ``predict()`` (F = I, Q = q I) and
    ``update()`` (Joseph form, R = 1) per row in scaled units, in the same order of operations,
    with the honest covariance (q = 0: the Newey-West sums at the current estimate ``qacc``,
    ``qring``, ``qmeta``; else the error propagation ``hac``, ``ring``, ``rmeta``) and the
    estimated r (module docstring). ``x`` (2,), ``P`` (2, 2), ``r`` (m,) are updated in place; the
    SI history goes to ``W``, ``C``, ``E``."""
    n, m = Y.shape
    for i in range(n):
        pp11, pp12, pp22 = P[0, 0], 0.5 * (P[0, 1] + P[1, 0]), P[1, 1]
        P[0, 0] += q
        P[1, 1] += q
        for j in range(m):
            E[i, j] = Y[i, j] - (Phi[i, j, 0] * x[0] + Phi[i, j, 1] * x[1]) * w_scale
        for j in range(m):
            sd = math.sqrt(r[j])
            z = Y[i, j] / sd
            h0 = Phi[i, j, 0] * (w_scale / sd)
            h1 = Phi[i, j, 1] * (w_scale / sd)
            yres = z - (h0 * x[0] + h1 * x[1])
            pht0 = P[0, 0] * h0 + P[0, 1] * h1
            pht1 = P[1, 0] * h0 + P[1, 1] * h1
            S = (h0 * pht0 + h1 * pht1) + 1.0
            k0 = pht0 * (1.0 / S)
            k1 = pht1 * (1.0 / S)
            x[0] = x[0] + k0 * yres
            x[1] = x[1] + k1 * yres
            a00 = 1.0 - k0 * h0
            a01 = 0.0 - k0 * h1
            a10 = 0.0 - k1 * h0
            a11 = 1.0 - k1 * h1
            b00 = a00 * P[0, 0] + a01 * P[1, 0]
            b01 = a00 * P[0, 1] + a01 * P[1, 1]
            b10 = a10 * P[0, 0] + a11 * P[1, 0]
            b11 = a10 * P[0, 1] + a11 * P[1, 1]
            P[0, 0] = (b00 * a00 + b01 * a01) + k0 * k0
            P[0, 1] = (b00 * a10 + b01 * a11) + k0 * k1
            P[1, 0] = (b10 * a00 + b11 * a01) + k1 * k0
            P[1, 1] = (b10 * a10 + b11 * a11) + k1 * k1
        g0 = 0.0
        g1 = 0.0
        b0 = 0.0
        b1 = 0.0
        a00 = 0.0
        a01 = 0.0
        a11 = 0.0
        for j in range(m):
            h0 = Phi[i, j, 0] * w_scale
            h1 = Phi[i, j, 1] * w_scale
            e = Y[i, j] - (h0 * x[0] + h1 * x[1])
            if honest:
                g0 += h0 * (e / r[j])
                g1 += h1 * (e / r[j])
                f0 = Phi[i, j, 0]
                f1 = Phi[i, j, 1]
                b0 += f0 * (Y[i, j] / r[j])
                b1 += f1 * (Y[i, j] / r[j])
                a00 += f0 * (f0 / r[j])
                a01 += f0 * (f1 / r[j])
                a11 += f1 * (f1 / r[j])
            if estimate_r:
                lrv_push(lrv[j], lrv_ring[j], lrv_meta[j], kw, e)
        if honest:
            if q > 0.0:
                kf_hac_step(hac, ring, rmeta, kw, pp11, pp12, pp22, q, g0, g1)
            else:
                qnw_push(qacc, qring, qmeta, kw, b0, b1, a00, a01, a01, a11)
        if estimate_r:
            for j in range(m):
                if lrv[j, 2] > L:
                    r[j] = lrv_value(lrv[j])
        W[i, 0] = x[0] * w_scale
        W[i, 1] = x[1] * w_scale
        c01 = 0.5 * (P[0, 1] + P[1, 0])
        if honest and q > 0.0:
            hac_cov_info(hac, P[0, 0], c01, P[1, 1], math.inf, _DMIN, p0, C, i)
        elif honest:
            v11, v12, v22 = qnw_cov(qacc, W[i, 0], W[i, 1], P[0, 0] * p0, c01 * p0, c01 * p0, P[1, 1] * p0, 1.0 / p0,
                                    math.inf, _DMIN * p0)
            C[i, 0, 0] = v11
            C[i, 0, 1] = v12
            C[i, 1, 0] = v12
            C[i, 1, 1] = v22
        else:
            C[i, 0, 0] = P[0, 0] * p0
            C[i, 0, 1] = c01 * p0
            C[i, 1, 0] = c01 * p0
            C[i, 1, 1] = P[1, 1] * p0


@register("kf")
class KalmanRLS(RegressionEstimator):
    """Random-walk Kalman filter of (c, k) on the regression of paper eqs (7)-(8).

    Parameters
    ----------
    q : float
        Process-noise variance per sample in scaled units, ``Q = q I`` on ``w / sqrt(p0)``, i.e.
        ``Q_SI = q p0 I`` (dimensionless, >= 0). 0 (default) for constant parameters; a drift
        of ``sigma_k`` N/m per sample is ``q = sigma_k**2 / p0``.
    r : float or tuple of float, optional
        Measurement-noise variance of y, (N m)^2: one value for every row, or one per row in the
        order of ``joints`` ('both': joint 1, joint 2). ``None`` (default): estimated from the
        record (``Context.regression_noise``, which :func:`estimators.runner.run` gives) or, online,
        from each row's long-run residual variance as it arrives (module docstring). 1.0 is the paper's unit
        variance, for which the filter equals RLS with lam = 1.
    p0 : float
        Initial covariance ``P0 = p0 I`` of (c, k), SI units squared, in (0, 1e200]: the prior
        variance of ``w0`` (with r in (N m)^2 it is an absolute variance).
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    joints : {'both', '1', '2'}
        Regression rows consumed. Default 'both': with r estimated per row, joint 1's noisier
        row is weighted down by its own noise level (with equal weights, as in RLS, it would
        spoil joint 2's estimate; ``tests/test_kalman.py``). Its regressors carry ~20 times the
        noise, though, and the errors-in-variables bias they put on c is in no covariance: on
        4 s, 40 dB records of an elastic sample the 2-sigma interval of c covered the truth in
        0 of 16 seeds with 'both' (error ~19 Cramér-Rao sigmas) and 14 of 16 with '2' (~4);
        but on a viscous sample (c = 3e-3, k = 8e-5) '2' diverged (c off by ~500 %, the Joseph
        form's cancellation at the estimated r) where 'both' is off by ~5 % like RLS
        (``benchmarks/bench_coverage.py``).
    covariance : {'hac', 'p'}
        'hac' (default): the honest covariance (module docstring); 'p': the filter's P.
    bandwidth : int, optional
        Newey-West bandwidth in samples (honest covariance and the estimated r);
        :func:`estimators.rls.default_bandwidth` by default.

    Notes
    -----
    Rows of a sample are absorbed one at a time (sequential scalar updates, equivalent for
    independent rows). The covariance accounts for the noise and its correlation, not for the
    errors-in-variables bias of derived regressors.
    """

    #: each row weighted by its noise level: offline the record's (Context.regression_noise)
    row_weights: ClassVar[bool] = True

    def __init__(self, *, q: float = 0.0, r: float | tuple[float, ...] | None = None, p0: float = 1e20,
                 w0: tuple[float, float] = (1e-9, 1e-7), joints: str = "both", covariance: str = "hac",
                 bandwidth: int | None = None) -> None:
        q = _number("KalmanRLS.q", q)
        if q < 0:
            raise EstimatorError(f"KalmanRLS.q must be >= 0 (a variance), got {q!r}")
        joints = _check_joints("KalmanRLS", joints)
        m = len(joint_rows(joints))
        if r is not None:
            r_vals = (r,) if np.isscalar(r) else tuple(r)
            r_vals = tuple(_number("KalmanRLS.r", v) for v in r_vals)
            if len(r_vals) not in (1, m) or any(v <= 0 for v in r_vals):
                raise EstimatorError(f"KalmanRLS.r must be None (estimated), one positive variance (N m)^2 or {m} "
                                     f"of them for joints={joints!r}, got {r!r}")
            r = r_vals[0] if len(r_vals) == 1 else r_vals
        p0 = _number("KalmanRLS.p0", p0)
        if not 0.0 < p0 <= 1e200:
            raise EstimatorError(f"KalmanRLS.p0 must be in (0, 1e200] (SI units squared), got {p0!r}")
        self._settings = {"q": q, "r": r, "p0": p0, "w0": _check_w0("KalmanRLS", w0), "joints": joints,
                          "covariance": _check_covariance("KalmanRLS", covariance),
                          "bandwidth": _check_bandwidth("KalmanRLS", bandwidth)}
        self._kf: KalmanFilter | None = None
        self._residual: np.ndarray | None = None

    @property
    def joints(self) -> str:
        """The regression rows this estimator consumes ('1', '2' or 'both')."""
        return self._settings["joints"]

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        s = self._settings
        m = len(joint_rows(s["joints"]))
        self._m = m
        self._w_scale = math.sqrt(s["p0"])
        L = bandwidth_for(s["bandwidth"], context)
        self._L = L
        if s["r"] is None and context.regression_noise is not None:
            if len(context.regression_noise) != m:
                raise EstimatorError(f"KalmanRLS(joints={s['joints']!r}) consumes {m} regression row(s), but "
                                     f"Context.regression_noise gives {len(context.regression_noise)} levels: "
                                     "build it from this estimator's rows (estimators.runner.regression_noise)")
            # offline: the record's own level, fixed (Context.regression_noise; module docstring)
            self._r = np.array(context.regression_noise, dtype=float)
            self._lrv = None
        elif s["r"] is None:
            self._r = np.ones(m)
            self._lrv = np.zeros((m, 3))
            self._lrv_ring = np.zeros((m, L))
            self._lrv_meta = np.zeros((m, 2), dtype=np.int64)
        else:
            self._r = np.broadcast_to(np.asarray(s["r"], dtype=float), (m,)).copy()
            self._lrv = None
        # rows are processed one at a time (independent noise): the two joints' rows are nearly
        # parallel, and a joint 2x2 innovation matrix is numerically singular at the start
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x = (np.asarray(s["w0"], dtype=float) / self._w_scale).reshape(2, 1)
        kf.P = np.eye(2)
        kf.F = np.eye(2)
        kf.Q = s["q"] * np.eye(2)
        kf.R = np.eye(1)
        kf.H = np.zeros((1, 2))  # time-varying: passed to every update
        self._kf = kf
        self._residual = np.full(m, np.nan)
        self._hac, self._ring, self._rmeta, self._kw = hac_state(L)
        self._qacc, self._qring, self._qmeta, _ = qnw_state(L)

    def _need_state(self) -> None:
        if self._kf is None:
            raise EstimatorError("KalmanRLS: call reset(context) before using the estimator")

    def reopen(self) -> None:
        """Re-open the covariance to the prior's, ``P = P0 = p0 I``, keeping the estimate (after a
        detected change, :mod:`estimators.detect`). The filter is then exactly a fresh one
        started at the current estimate (``w0`` = it); the honest covariance restarts with it. An
        estimated r restarts too, as at the start of a record (1 (N m)^2 until ``bandwidth + 1``
        residuals have arrived, module docstring): keeping the old estimate (~1e-27 against P0 =
        1e20) would make the first update's Joseph form cancel to a P of ~0 in every direction,
        and the filter would stop learning. The price: the re-estimated r keeps the residuals of the
        restart's transient (the estimate's error times the regressors), so it is conservative, up
        to ~100x on a loaded grip (``tests/test_kalman.py``), never below the sensors' level. Offline
        (:func:`estimators.runner.run`, ``Context.regression_noise``) r is the record's, fixed."""
        self._need_state()
        self._kf.P = np.eye(2)
        L = self._L
        if self._lrv is not None:
            self._r = np.ones(self._m)
            self._lrv = np.zeros((self._m, 3))
            self._lrv_ring = np.zeros((self._m, L))
            self._lrv_meta = np.zeros((self._m, 2), dtype=np.int64)
        self._hac, self._ring, self._rmeta, self._kw = hac_state(L)
        self._qacc, self._qring, self._qmeta, _ = qnw_state(L)

    @property
    def noise_variance(self) -> np.ndarray:
        """The measurement variance r of each row in use now, (N m)^2 (estimated or given)."""
        self._need_state()
        return self._r.copy()

    def update(self, y, phi) -> None:
        self._need_state()
        Y, Phi = regression_arrays("KalmanRLS", y, phi, self._m)
        self._run(Y, Phi)

    def run_batch(self, Y, Phi) -> BatchResult:
        """Absorb a whole record at compiled speed; identical to looping :meth:`update` (both run
        :func:`kf_kernel`)."""
        self._need_state()
        Y, Phi = batch_arrays("KalmanRLS", Y, Phi, self._m, self.joints)
        return self._run(Y, Phi)

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        C = np.empty((n, 2, 2))
        E = np.empty((n, m))
        kf = self._kf
        x = np.ascontiguousarray(kf.x[:, 0], dtype=float).copy()
        P = np.array(kf.P, dtype=float)
        est_r = self._lrv is not None
        lrv = self._lrv if est_r else np.zeros((m, 3))
        lrv_ring = self._lrv_ring if est_r else np.zeros((m, self._L))
        lrv_meta = self._lrv_meta if est_r else np.zeros((m, 2), dtype=np.int64)
        kf_kernel(Y, Phi, self._w_scale, self._settings["q"], x, P, self._r, est_r, self._L,
                  self._settings["covariance"] == "hac", self._hac, self._ring, self._rmeta, self._kw, lrv, lrv_ring,
                  lrv_meta, W, C, E, self._settings["p0"], self._qacc, self._qring, self._qmeta)
        kf.x = x.reshape(2, 1)
        kf.P = P
        if n:
            self._residual = E[-1].copy()
        return BatchResult(W, C, E)

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return self._kf.x[:, 0] * self._w_scale

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        P = self._kf.P
        P = 0.5 * (P + P.T)
        if self._settings["covariance"] == "hac":
            p0 = self._settings["p0"]
            if self._settings["q"] > 0.0:
                out = np.empty((1, 2, 2))
                hac_cov_info(self._hac, P[0, 0], P[0, 1], P[1, 1], math.inf, _DMIN, p0, out, 0)
                return out[0]
            w = self.estimate
            v11, v12, v22 = qnw_cov(self._qacc, w[0], w[1], P[0, 0] * p0, P[0, 1] * p0, P[0, 1] * p0, P[1, 1] * p0,
                                    1.0 / p0, math.inf, _DMIN * p0)
            return np.array([[v11, v12], [v12, v22]])
        return P * self._settings["p0"]

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
