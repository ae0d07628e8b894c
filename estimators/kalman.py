"""Kalman-filter estimation of (c, k): the parameters as a random walk, ``filterpy`` underneath.

State ``w = (c, k)``, ``w_{t+1} = w_t + v`` (F = I), measurement ``y_t = phi_t^T w_t + e`` (H =
phi^T per sample). With no process noise and unit measurement variance this is exactly RLS with
lam = 1 (the paper's remark that forgetting-factor RLS is a special case of the Kalman filter).

Scaling: filterpy does plain numpy arithmetic on P (1e20 in the paper's units) and on regressors
of ~1e-10, so the filter runs in scaled units: parameters ``theta = w / sqrt(p0)`` (P0 = I) and
each measurement row divided by its noise standard deviation ``sqrt(r_i)`` (R = I). Both are
exact changes of variables, so the answer is that of the unscaled filter.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from microgrip.regressors import joint_rows

from .base import Context, EstimatorError, RegressionEstimator, register
from .rls import _check_joints, _check_w0, _number, regression_arrays

__all__ = ["KalmanRLS"]


@register("kf")
class KalmanRLS(RegressionEstimator):
    """Random-walk Kalman filter of (c, k) on the regression of paper eqs (7)-(8).

    Parameters
    ----------
    q : float
        Process-noise variance per sample in scaled units, ``Q = q I`` on ``w / sqrt(p0)``, i.e.
        ``Q_SI = q p0 I`` (dimensionless, >= 0). 0 (default) for constant parameters; a drift
        of ``sigma_k`` N/m per sample is ``q = sigma_k**2 / p0``.
    r : float or tuple of float
        Measurement-noise variance of y, (N m)^2: one value for every row, or one per row in the
        order of ``joints`` ('both': joint 1, joint 2). 1.0 (default) is the paper's unit
        variance, for which the filter equals RLS with lam = 1.
    p0 : float
        Initial covariance ``P0 = p0 I`` of (c, k), SI units squared, in (0, 1e200].
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    joints : {'both', '1', '2'}
        Regression rows consumed.

    Notes
    -----
    The reported covariance is the parameter covariance when ``r`` is the variance of
    independent noise on y. Regressions built from smoothed, differentiated angles have
    residuals correlated over about a filter window, with a spectrum far from flat, so the plain
    residual variance makes sigma several times too small; calibrate r on a pilot record with
    :func:`microgrip.regressors.effective_noise_variance` (a Newey-West sandwich) instead. There
    is no ``r='auto'``: an online estimate of r from the filter's own residuals would track the
    noise level but not its correlation, which is what makes the naive sigma overconfident.
    Rows of a sample are absorbed one at a time (sequential scalar updates, equivalent for
    independent rows).
    """

    def __init__(self, *, q: float = 0.0, r: float | tuple[float, ...] = 1.0, p0: float = 1e20,
                 w0: tuple[float, float] = (1e-9, 1e-7), joints: str = "both") -> None:
        q = _number("KalmanRLS.q", q)
        if q < 0:
            raise EstimatorError(f"KalmanRLS.q must be >= 0 (a variance), got {q!r}")
        joints = _check_joints("KalmanRLS", joints)
        m = len(joint_rows(joints))
        r_vals = (r,) if np.isscalar(r) else tuple(r)
        r_vals = tuple(_number("KalmanRLS.r", v) for v in r_vals)
        if len(r_vals) not in (1, m) or any(v <= 0 for v in r_vals):
            raise EstimatorError(f"KalmanRLS.r must be one positive variance (N m)^2 or {m} of them for "
                                 f"joints={joints!r}, got {r!r}")
        p0 = _number("KalmanRLS.p0", p0)
        if not 0.0 < p0 <= 1e200:
            raise EstimatorError(f"KalmanRLS.p0 must be in (0, 1e200] (SI units squared), got {p0!r}")
        self._settings = {"q": q, "r": r_vals[0] if len(r_vals) == 1 else r_vals, "p0": p0,
                          "w0": _check_w0("KalmanRLS", w0), "joints": joints}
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
        self._y_scale = np.sqrt(np.broadcast_to(np.asarray(s["r"], dtype=float), (m,))).copy()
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

    def reopen(self) -> None:
        """Re-open P to the prior P0 I (SI units squared), keeping the estimate (after a detected change)."""
        self._need_state()
        self._kf.P = np.eye(2)

    def _need_state(self) -> None:
        if self._kf is None:
            raise EstimatorError("KalmanRLS: call reset(context) before using the estimator")

    def update(self, y, phi) -> None:
        self._need_state()
        y, phi = regression_arrays("KalmanRLS", y, phi, self._m)
        y, phi = y[0], phi[0]
        kf = self._kf
        kf.predict()
        w_prior = kf.x[:, 0] * self._w_scale
        self._residual = y - phi @ w_prior
        z = y / self._y_scale
        H = phi * (self._w_scale / self._y_scale[:, None])
        for j in range(self._m):
            kf.update(z[j:j + 1].reshape(1, 1), H=H[j:j + 1])

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return self._kf.x[:, 0] * self._w_scale

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        P = self._kf.P
        return 0.5 * (P + P.T) * self._settings["p0"]

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
