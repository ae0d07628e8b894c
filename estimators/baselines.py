"""Baseline estimators from the measurement schemes the paper builds on.

``StaticStiffness`` is the safe-grip scheme of Bagolini et al. (2018): with the passive jaw 4 at
rest, eq (2) reduces to ``k4 th4 - tau4 = s4 k u``, so ``k = (k4 th4 - tau4) / (s4 u)`` (with
tau4 = 0: ``k = k4 th4 / (s4 u)``, model.md). It cannot see the damping c. The sinusoidal
viscosity scheme of Di Giamberardino et al. (2018) is not implemented.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from .base import Context, EstimatorError, RegressionEstimator, register
from .rls import _number, regression_arrays

__all__ = ["StaticStiffness"]


@register("static")
class StaticStiffness(RegressionEstimator):
    """Safe-grip static stiffness ``k = (k4 th4 - tau4) / (s4 u)`` from samples at rest.

    Consumes joint 2's regression row (``y2 = I4 th4_ddot + c4 th4_dot + k4 th4 - tau4``,
    ``phi2 = s4 (u_dot, u)``): at rest ``y2 = s4 u k``. A sample counts as at rest when the
    deformation changes by less than ``rest_tol`` of itself over ``window_s``
    (``|u_dot| window_s <= rest_tol |u|``); k is the least-squares ratio over the rest samples,
    exponentially weighted with a time constant of ``window_s`` (counted in rest samples only, so
    the estimate holds while the jaws move).

    Parameters
    ----------
    window_s : float
        Averaging time constant, s (> 0).
    rest_tol : float
        Relative change of u over ``window_s`` still counted as rest, in (0, 1).

    Notes
    -----
    c is not estimated: ``estimate[0]`` is NaN and its variance infinite (``estimates_c = False``).
    Until a rest sample arrives k is NaN with infinite variance too. The k variance is the
    least-squares one from the spread of the rest samples, which assumes independent noise.
    The damping term ``c s4 u_dot`` that the rest criterion neglects biases k by at most about
    ``rest_tol c / (k window_s)`` relative.
    """

    #: this estimator gives no damping estimate
    estimates_c: ClassVar[bool] = False

    def __init__(self, *, window_s: float = 0.05, rest_tol: float = 0.01) -> None:
        window_s = _number("StaticStiffness.window_s", window_s)
        if window_s <= 0:
            raise EstimatorError(f"StaticStiffness.window_s must be > 0 s, got {window_s!r}")
        rest_tol = _number("StaticStiffness.rest_tol", rest_tol)
        if not 0 < rest_tol < 1:
            raise EstimatorError(f"StaticStiffness.rest_tol must be in (0, 1), got {rest_tol!r}")
        self._settings = {"window_s": window_s, "rest_tol": rest_tol}
        self._sums: np.ndarray | None = None

    @property
    def joints(self) -> str:
        """Always '2': the passive jaw is the sensor."""
        return "2"

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        self._decay = math.exp(-context.dt / self._settings["window_s"])
        # weight, sum y phi, sum phi^2, sum y^2, sum weight^2 (effective sample count)
        self._sums = np.zeros(5)
        self._residual = np.full(1, np.nan)

    def _need_state(self) -> None:
        if self._sums is None:
            raise EstimatorError("StaticStiffness: call reset(context) before using the estimator")

    def _k(self) -> float:
        sw, syp, spp = self._sums[:3]
        return syp / spp if sw > 0 and spp > 0 else math.nan

    def update(self, y, phi) -> None:
        self._need_state()
        y, phi = regression_arrays("StaticStiffness", y, phi, 1)
        yv, pc, pk = y[0, 0], phi[0, 0, 0], phi[0, 0, 1]
        self._residual = np.array([yv - pk * self._k()])
        if pk != 0.0 and abs(pc) * self._settings["window_s"] <= self._settings["rest_tol"] * abs(pk):
            s, a = self._sums, self._decay
            s[0] = a * s[0] + 1.0
            s[1] = a * s[1] + yv * pk
            s[2] = a * s[2] + pk * pk
            s[3] = a * s[3] + yv * yv
            s[4] = a * a * s[4] + 1.0

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return np.array([math.nan, self._k()])

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        sw, syp, spp, syy, sw2 = self._sums
        k = self._k()
        if math.isnan(k):
            var_k = math.inf
        else:
            n_eff = sw * sw / sw2  # Kish effective number of samples
            sse = max(syy - k * syp, 0.0)  # weighted residual sum of squares
            # sigma^2 (unbiased, weighted) times sum w^2 phi^2 / (sum w phi^2)^2 ~ (sw2 / sw) / spp
            sigma2 = sse / sw * n_eff / (n_eff - 1.0) if n_eff > 1.0 else math.inf
            var_k = sigma2 * (sw2 / sw) / spp
        return np.array([[math.inf, 0.0], [0.0, var_k]])

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
