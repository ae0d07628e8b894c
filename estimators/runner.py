"""Feed a measurement table through an estimator and record its history.

:func:`run` is the contract the benchmark harness and the CLI use: it validates the table,
builds the :class:`~estimators.base.Context`, resets the estimator, builds the regression of
paper eqs (7)-(8) for regression estimators (exact derivative columns when present, else
Savitzky-Golay-derived ones; :mod:`microgrip.regressors`), uses the estimator's compiled batch
path when it has one (``run_batch``), else loops ``update()``, and returns the history.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from microgrip.params import GripperParams
from microgrip.regressors import MEASURED_COLUMNS, Differentiator, build_regression, validate_measurements

from .base import Context, Estimator, EstimatorError, Sample

__all__ = ["run", "HISTORY_COLUMNS"]

#: Columns of every history table (SI units), followed by the residual column(s).
HISTORY_COLUMNS = ("t", "c", "k", "c_std", "k_std", "cov_ck")


def _residual_names(m: int) -> list[str]:
    return ["residual"] if m == 1 else [f"residual_{i + 1}" for i in range(m)]


def _history(t, W, P, E, attrs: dict) -> pd.DataFrame:
    with np.errstate(invalid="ignore"):
        var = np.diagonal(P, axis1=1, axis2=2)
        std = np.sqrt(np.where(var >= 0, var, np.nan))
    out = pd.DataFrame({"t": t, "c": W[:, 0], "k": W[:, 1], "c_std": std[:, 0], "k_std": std[:, 1],
                        "cov_ck": P[:, 0, 1]})
    for name, col in zip(_residual_names(E.shape[1]), E.T, strict=True):
        out[name] = col
    out.attrs.update(attrs)
    return out


def _resolve_joints(estimator: Estimator, joints: str | None) -> str:
    own = getattr(estimator, "joints", None)
    if joints is None:
        return own if own is not None else "both"
    if own is not None and own != joints:
        raise EstimatorError(
            f"run(joints={joints!r}) conflicts with the estimator's joints={own!r}: configure the estimator "
            f"instead (e.g. {type(estimator).__name__}(..., joints={joints!r})) or leave run's joints=None"
        )
    return joints


def run(estimator: Estimator, data: pd.DataFrame, gripper: GripperParams | None = None, *,
        differentiator: Differentiator | None = None, joints: str | None = None) -> pd.DataFrame:
    """Run ``estimator`` over a measurement table and return its history.

    Parameters
    ----------
    estimator : Estimator
        Any registered or user estimator; it is reset here, and ends in the state after the
        last sample.
    data : pandas.DataFrame
        Columns ``t`` (s, strictly increasing, evenly sampled), ``theta2``, ``theta4`` (rad),
        ``tau2``, ``tau4`` (N m); optionally the exact ``theta2_dot, theta4_dot`` (rad/s) and
        ``theta2_ddot, theta4_ddot`` (rad/s^2). Not modified.
    gripper : GripperParams, optional
        The constants the estimator believes; the paper's by default.
    differentiator : Differentiator, optional
        Regression estimators only: derive rates and accelerations with it even if exact
        columns are present. By default exact columns are used when all four are present,
        else ``Differentiator()`` derives them.
    joints : {'1', '2', 'both'}, optional
        Regression rows to build. By default the estimator's own ``joints`` (or 'both'); an
        explicit value must agree with it.

    Returns
    -------
    pandas.DataFrame
        One row per estimator update: ``t`` (s), ``c`` (N s/m), ``k`` (N/m), ``c_std``,
        ``k_std`` (square roots of the covariance diagonal), ``cov_ck`` (N^2 s/m^2), and the a
        priori residual as ``residual`` (one row per sample) or ``residual_1``, ``residual_2``
        (N m for regression estimators, the estimator's measurement units otherwise). With
        derived derivatives the first and last half-window of samples are not fed (one-sided
        fits). ``attrs`` holds ``estimator``, ``settings``, ``joints`` and ``derived``.

    Raises
    ------
    microgrip.regressors.RegressorError
        Missing columns, NaN or infinite values, a non-increasing or uneven time axis.
    estimators.EstimatorError
        A non-estimator, or conflicting ``joints``.
    """
    if not isinstance(estimator, Estimator):
        raise EstimatorError(f"run needs an estimators.Estimator, got {type(estimator).__name__}")
    g = gripper if gripper is not None else GripperParams()
    if not isinstance(g, GripperParams):
        raise EstimatorError(f"run: gripper must be a GripperParams or None, got {gripper!r}")
    if differentiator is not None and not isinstance(differentiator, Differentiator):
        raise EstimatorError(f"run: differentiator must be a Differentiator or None, got {differentiator!r}")
    dt = validate_measurements(data, MEASURED_COLUMNS)
    th = np.column_stack([data["theta2"].to_numpy(dtype=float), data["theta4"].to_numpy(dtype=float)])
    tau = np.column_stack([data["tau2"].to_numpy(dtype=float), data["tau4"].to_numpy(dtype=float)])
    t = data["t"].to_numpy(dtype=float).copy()
    context = Context(gripper=g, dt=dt, theta0=(float(th[0, 0]), float(th[0, 1])))
    attrs = {"estimator": estimator.name or type(estimator).__name__, "settings": repr(estimator.settings)}
    estimator.reset(context)

    if estimator.uses_regressors:
        jts = _resolve_joints(estimator, joints)
        reg = build_regression(data, g, joints=jts, differentiator=differentiator)
        attrs.update(joints=jts, derived=reg.derived)
        batch = getattr(estimator, "run_batch", None)
        if callable(batch):
            res = batch(reg.y, reg.phi)
            return _history(reg.t, res.estimate, res.covariance, res.residual, attrs)
        rows = ((reg.t[i], th[j], tau[j], reg.y[i], reg.phi[i]) for i, j in enumerate(reg.index))
        times = reg.t
    else:
        attrs.update(joints=None, derived=False)
        rows = ((t[i], th[i], tau[i], None, None) for i in range(len(t)))
        times = t

    n = len(times)
    W = np.empty((n, 2))
    P = np.empty((n, 2, 2))
    E = None
    for i, (ti, thi, taui, yi, phii) in enumerate(rows):
        # copies: an estimator that keeps a reference cannot alias (or mutate) the table
        estimator.update(Sample(float(ti), thi.copy(), taui.copy(),
                                None if yi is None else yi.copy(), None if phii is None else phii.copy()))
        W[i] = estimator.estimate
        P[i] = estimator.covariance
        r = np.atleast_1d(np.asarray(estimator.residual, dtype=float))
        if E is None:
            E = np.full((n, r.size), math.nan)
        E[i] = r
    if E is None:
        E = np.empty((0, 1))
    return _history(times, W, P, E, attrs)
