"""Feed a record through an estimator and record its history.

:func:`run` is what the CLI, the harness and the notebooks use: it builds the
:class:`~estimators.base.Context` (with the record's :class:`~microgrip.calibrate.Calibration`,
computed here unless given), resets the estimator, and dispatches on its declared kind: the
regression of paper eqs (7)-(8) for a :class:`~estimators.base.RegressionEstimator`, the angles and
torques for a :class:`~estimators.base.StateEstimator`, the whole record for a
:class:`~estimators.base.BatchEstimator`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd

from microgrip.calibrate import Calibration
from microgrip.errors import SettingError
from microgrip.params import GripperParams
from microgrip.reconstruct import SmoothTorque
from microgrip.records import Record, angle_limit
from microgrip.regressors import Differentiator, Regression, build_regression, effective_noise_variance
from microgrip.validation import show

from .base import BatchEstimator, BatchResult, Context, Estimator, RegressionEstimator, StateEstimator
from .detect import Detector
from .rls import default_bandwidth

__all__ = ["run", "check_settings", "history_frame", "regression_noise"]


def _residual_names(m: int) -> list[str]:
    return ["residual"] if m == 1 else [f"residual_{i + 1}" for i in range(m)]


#: Segments of the record the regression noise level is the median over (each row fitted on its own
#: in each): a level at one fit of the whole record would carry the misfit of a tissue that changes.
NOISE_SEGMENTS = 8


def regression_noise(reg: Regression, dt: float) -> tuple[float, ...] | None:
    """The white-noise variance equivalent to each row's residuals (``Context.regression_noise``).

    Per row, the median over :data:`NOISE_SEGMENTS` consecutive segments of the record of
    :func:`~microgrip.regressors.effective_noise_variance` (each segment's own least-squares fit,
    the honest covariance's Newey-West bandwidth): the level a filter's rows should be weighted by.
    Learnt from the filter's own residuals as they arrive instead, the first residuals after an
    overfitted start are tiny, the rows they weight dominate for good, and a wrong start stays
    (``kf`` at 2 kHz, 40 dB: c = -5.2e-8 +- 1.6e-9 N s/m for a true 8.4e-11,
    ``tests/test_kalman.py``). Segments, not one fit of the whole record: a record whose tissue
    changes (``--detect-changes``) would put the misfit into the level, more into the row the
    change moves more, and weight the rows wrongly after the change. None where the record
    cannot give a level (segments shorter than 10 bandwidths, noise-free rows): the estimator
    then learns it.
    """
    lag = default_bandwidth(dt)
    n = len(reg.y)
    k = min(NOISE_SEGMENTS, n // (10 * (lag + 1)))
    if k < 1 or not (np.isfinite(reg.y).all() and np.isfinite(reg.phi).all()):
        return None
    edges = np.linspace(0, n, k + 1).astype(int)
    r = np.median([effective_noise_variance(reg.y[a:b], reg.phi[a:b], max_lag=lag)
                   for a, b in zip(edges[:-1], edges[1:], strict=True)], axis=0)
    # a noise-free record's rows fit to round-off: no level to weight by
    scale = np.mean(reg.y * reg.y, axis=0)
    if not (np.isfinite(r).all() and (r > 1e-20 * scale).all()):
        return None
    return tuple(float(v) for v in r)


def history_frame(t: np.ndarray, names: tuple[str, ...], res: BatchResult, attrs: dict | None = None) -> pd.DataFrame:
    """The history table: ``t``, each parameter, ``<p>_std``, ``cov_<p>_<q>`` and the residuals."""
    W, P, E = res
    with np.errstate(invalid="ignore"):
        var = np.diagonal(P, axis1=1, axis2=2)
        std = np.sqrt(np.where(var >= 0, var, np.nan))
    cols: dict[str, np.ndarray] = {"t": np.asarray(t, dtype=float)}
    for i, p in enumerate(names):
        cols[p] = W[:, i]
    for i, p in enumerate(names):
        cols[f"{p}_std"] = std[:, i]
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            cols[f"cov_{names[i]}{names[j]}"] = P[:, i, j]
    for name, col in zip(_residual_names(E.shape[1]), E.T, strict=True):
        cols[name] = col
    out = pd.DataFrame(cols)
    out.attrs.update(attrs or {})
    return out


def check_settings(estimator: Estimator, gripper: GripperParams) -> None:
    """The settings an estimator's constructor cannot check without the gripper: an angle noise
    ``sigma_theta`` (rad) beyond :func:`~microgrip.records.angle_limit` (the largest angle the
    jaws reach; usually a value given in other units) is one :class:`SettingError` line."""
    sigma = estimator.settings.get("sigma_theta")
    if sigma is None:
        return
    limit = angle_limit(gripper)
    for name, s in zip(("theta2", "theta4"), np.broadcast_to(np.asarray(sigma, dtype=float), (2,)), strict=True):
        if s > limit:
            raise SettingError(f"{estimator.name or type(estimator).__name__} setting sigma_theta = {s:g} rad "
                               f"({name}) is beyond the largest angle the jaws reach ({limit:.3g} rad): the "
                               "angle noise's std is in rad (e.g. 1e-7); leave it out to take the record's own")


def run(estimator: Estimator, record: Record, gripper: GripperParams | None = None, *,
        calibration: Calibration | None = None, derivatives: str = "derive",
        differentiator: Differentiator | None = None, bound: bool = True,
        detect: Detector | None = None, audit: bool = True) -> pd.DataFrame:
    """Run ``estimator`` over ``record`` and return its history.

    Parameters
    ----------
    estimator : Estimator
        Any registered or user estimator; it is reset here and ends in the state after the last
        sample.
    record : Record
        The validated record (:func:`microgrip.records.read_record` or ``record_from_frame``).
    gripper : GripperParams, optional
        The constants the estimator believes; the paper's by default.
    calibration : Calibration, optional
        The record's noise level and torque hold; :func:`estimators.calibration.calibrate` of the
        record by default (settings left at ``None`` come from it). Its ``sensor_offset``, if
        any, is taken off the record's angles before the estimator sees them.
    derivatives : {'derive', 'measured'}
        Regression estimators: rates and accelerations derived from the angles (default), or the
        record's sensor columns.
    differentiator : Differentiator, optional
        Regression estimators with derived derivatives: the smoothing filter (``Differentiator()``
        by default).
    bound : bool
        Add the record's Cramér-Rao bound ``<p>_crlb`` (1 sigma, SI) of the data up to each row
        (:func:`estimators.bounds.crlb_history`) and floor ``<p>_std`` at it: no estimator may
        claim more than the record holds. Needs the calibration's output-error fit (NaN otherwise).
    detect : Detector, optional
        Change detection on the estimator's residuals (:mod:`estimators.detect`): at each alarm
        the estimator re-opens its covariance (:meth:`Estimator.reopen`), and the history gets a
        ``change`` column (1 at the alarms). Recursive estimators only.
    audit : bool
        Regression estimators of (c, k) and batch ones that declare ``audited``: run the
        parametric-bootstrap audit (:mod:`estimators.audit`) on replicas of the record made from
        the calibration's output-error fit, add ``<p>_bias`` (the estimator's systematic error on
        such data, SI) and make ``<p>_std`` its root mean square error
        ``sqrt(max(std, spread)^2 + bias^2)`` (the spread alone where std is not finite), so that its
        error bar includes the errors-in-variables bias no covariance formula sees. Skipped
        (``attrs['audit']`` says why) with change detection, measured derivatives, or no fit.

    Returns
    -------
    pandas.DataFrame
        One row per estimator update: ``t`` (s), each parameter (SI), ``<p>_std``,
        ``cov_<p><q>``, the a priori residual as ``residual`` or ``residual_1``, ``residual_2``
        (N m for regression estimators, rad for angles), and ``<p>_crlb`` with ``bound``.
        ``attrs`` holds ``estimator``, ``settings``, ``kind``, ``calibration``,
        ``residual_over_noise_floor`` (:func:`estimators.calibration.misfit`: above
        :data:`~estimators.calibration.MISFIT` the model does not explain the record), ``floored``
        (rows whose std was raised to the bound) and, for regressions, ``joints``, ``derivatives``
        and ``audit``.
    """
    if not isinstance(estimator, Estimator):
        raise SettingError(f"run needs an estimators.Estimator, got {show(estimator)}")
    if not isinstance(record, Record):
        raise SettingError(f"run needs a microgrip.records.Record (read_record / record_from_frame), got "
                           f"{type(record).__name__}")
    g = gripper if gripper is not None else GripperParams()
    if not isinstance(g, GripperParams):
        raise SettingError(f"run: gripper must be a GripperParams or None, got {show(gripper)}")
    check_settings(estimator, g)
    if calibration is None:
        from .calibration import calibrate

        calibration = calibrate(record, g)
    if calibration.sensor_offset is not None:  # the estimators see the angles the model means
        record = record.minus_offset(calibration.sensor_offset)
    # offline, a state estimator may use the record's band-limited torque between samples (the
    # causal cubic an online filter has is 2e-3 of the torque off at 2 kHz: microgrip.reconstruct)
    smooth = SmoothTorque.from_record(record.t, record.tau) if isinstance(estimator, StateEstimator) else None
    context = Context(gripper=g, dt=record.dt, theta0=(float(record.theta[0, 0]), float(record.theta[0, 1])),
                      calibration=calibration, smooth_torque=smooth)
    from .calibration import misfit

    attrs = {"estimator": estimator.name or type(estimator).__name__, "settings": repr(estimator.settings),
             "kind": estimator.kind, "calibration": calibration.to_dict(),
             "residual_over_noise_floor": misfit(record, calibration)}
    reg = None
    if isinstance(estimator, RegressionEstimator):
        # the caller's filter, else the one the estimator declares (None: the default), and the
        # rows it declares (torque: paper eqs 7-8; force: divided by the lever arms)
        diff = differentiator if differentiator is not None else estimator.differentiator
        reg = build_regression(record, g, joints=estimator.joints, derivatives=derivatives,
                               differentiator=diff, hold=calibration.hold, rows=estimator.rows)
        if estimator.row_weights:
            context = replace(context, regression_noise=regression_noise(reg, record.dt))
    estimator.reset(context)
    alarms = None
    guard = 0
    if reg is not None:
        attrs.update(joints=estimator.joints, derivatives=derivatives)
        args = (reg.y, reg.phi)
        t, index = reg.t, reg.index
        if derivatives == "derive":  # a row sees the samples within the smoothing filter's margin either side
            guard = 2 * (diff or Differentiator()).margin(record.dt)
    elif isinstance(estimator, StateEstimator):
        args = (record.t, record.theta, record.tau)
        t, index = record.t, np.arange(record.n)
    elif isinstance(estimator, BatchEstimator):
        if detect is not None:
            raise SettingError(f"{estimator.name or type(estimator).__name__} uses the whole record at once: change "
                               "detection needs a recursive estimator (rls, kf, ekf, ukf)")
        res = estimator.fit(record)
        t, index = record.t, np.arange(record.n)
        args = None
    else:
        raise SettingError(f"{type(estimator).__name__} must subclass RegressionEstimator, StateEstimator or "
                           "BatchEstimator")
    if args is not None:
        if detect is None:
            res = estimator.run_batch(*args)
        else:
            res, alarms = _run_detecting(estimator, args, detect, record.dt, guard)
        if detect is None and isinstance(estimator, StateEstimator) and not estimator.started:
            # its read-out is still the prior (for the augmented filters the calibration's fit,
            # inflated): reported under the estimator's name it would pass for the filter's answer
            raise SettingError(f"{attrs['estimator']} did not start within the record "
                               f"({record.t[-1] - record.t[0]:.6g} s): its start-up window is longer; "
                               "shorten it (init_window, s) or give a longer record")
    names = estimator.param_names
    hist = history_frame(t, names, res, attrs)
    if alarms is not None:
        change = np.zeros(len(hist), dtype=int)
        change[alarms] = 1
        hist["change"] = change
        hist.attrs["alarms_s"] = [float(t[a]) for a in alarms]
    if audit and (isinstance(estimator, RegressionEstimator)
                  or (isinstance(estimator, BatchEstimator) and estimator.audited)):
        _add_audit(hist, estimator, record, g, calibration, names, derivatives, differentiator, detect)
    if bound:
        _add_bound(hist, record, g, calibration, names, index)
    return hist


def _run_detecting(estimator: Estimator, args: tuple, detect: Detector, dt: float,
                   guard: int = 0) -> tuple[BatchResult, np.ndarray]:
    """run_batch with change detection: at each alarm the estimator is rewound to the alarm's sample,
    re-opened, and run on; exactly what a per-sample loop with the detector would do.

    ``guard`` (rows): a smoothed regression's rows mix the samples up to its filter's margin either
    side, so the switch lies within ``guard / 2`` rows before the alarm (the residuals see it early)
    or after it, and the rows up to ``guard`` after the alarm may mix both samples. The estimator
    follows them (re-opened at the alarm) and is re-opened once more after them, so that what it
    learns from the mixed rows does not stay in the new sample's estimate (with lam = 1, for good).
    Detection resumes after the guard."""
    import copy

    n = len(args[0])
    parts, alarms = [], []
    start = 0
    while start < n:
        # the estimator's state at the chunk's start (estimators are plain, deep-copyable objects:
        # the conformance checks pickle them mid-run), restored in place so the caller's object
        # ends in the final state, as without detection
        snapshot = copy.deepcopy(estimator.__dict__)
        chunk = tuple(a[start:] for a in args)
        res = estimator.run_batch(*chunk)
        found = detect.alarms(res.residual, dt)
        if found.size == 0:
            parts.append(res)
            break
        a = int(found[0])
        estimator.__dict__.clear()  # rewind to the chunk's start, run to the alarm, re-open there
        estimator.__dict__.update(snapshot)
        res = estimator.run_batch(*(c[: a + 1] for c in chunk))
        parts.append(res)
        alarms.append(start + a)
        estimator.reopen()
        start = start + a + 1
        g = min(guard, n - start)
        if g > 0:
            parts.append(estimator.run_batch(*(c[start: start + g] for c in args)))
            estimator.reopen()
            start += g
    out = BatchResult(*(np.concatenate([getattr(p, f) for p in parts]) for f in BatchResult._fields))
    return out, np.array(alarms, dtype=int)


def _add_audit(hist: pd.DataFrame, estimator: Estimator, record: Record, gripper: GripperParams,
               calibration: Calibration, names: tuple[str, ...], derivatives: str,
               differentiator: Differentiator | None, detect: Detector | None) -> None:
    """``<p>_bias`` columns and ``<p>_std`` made the root mean square error (in place)."""
    from .audit import audit_regression

    if detect is not None:
        hist.attrs["audit"] = "skipped: change detection (the replicas hold one tissue)"
        return
    found = audit_regression(estimator, record, gripper, calibration, derivatives=derivatives,
                             differentiator=differentiator)
    if found is None:
        hist.attrs["audit"] = "skipped: needs the calibration's fit of the estimator's model and derived derivatives"
        return
    for j, p in enumerate(names):
        std = hist[f"{p}_std"].to_numpy()
        hist[f"{p}_bias"] = found.bias[:, j]
        with np.errstate(invalid="ignore"):
            # an estimator without a covariance of its own (inf: e.g. too few blocks) takes the
            # replicas' spread, an empirical one of the same estimator on the same data
            spread = found.spread[:, j]
            own = np.where(np.isfinite(std), np.fmax(std, spread), spread)
            hist[f"{p}_std"] = np.hypot(own, found.bias[:, j])
    hist.attrs["audit"] = {"replicas": found.replicas, "truth": [float(v) for v in found.truth]}


def _add_bound(hist: pd.DataFrame, record: Record, gripper: GripperParams, calibration: Calibration,
               names: tuple[str, ...], index: np.ndarray) -> None:
    """``<p>_crlb`` columns, and ``<p>_std`` floored at them (in place)."""
    from microgrip.tissue import model_class

    from .bounds import crlb_history
    from .calibration import residual_inflation

    if model_class(calibration.model).param_names == names:
        crlb = crlb_history(record, gripper, calibration, index)
        inflation = residual_inflation(calibration)
    else:
        crlb = np.full((len(index), len(names)), np.nan)
        inflation = None
    # residuals that are not white (coloured noise, a model error): the floor is the bound times the
    # calibration fit's sandwich inflation, what a method that assumes white noise can reach
    floor = crlb if inflation is None else crlb * inflation[None, :]
    spread = calibration.hold_std
    if spread is not None and len(spread) == len(names) and max(spread) > 0:
        # and what the choice of torque hold leaves open (likelihood-weighted, see calibrate)
        floor = np.hypot(floor, np.asarray(spread)[None, :])
    floored = 0
    for j, p in enumerate(names):
        hist[f"{p}_crlb"] = crlb[:, j]
        std = hist[f"{p}_std"].to_numpy()
        with np.errstate(invalid="ignore"):
            # an infinite bound (the data so far cannot determine p) makes the std infinite too
            low = ~np.isnan(floor[:, j]) & (std < floor[:, j])
        low &= np.isfinite(hist[p].to_numpy())
        floored += int(low.sum())
        hist[f"{p}_std"] = np.where(low, floor[:, j], std)
    hist.attrs["floored"] = floored
    if inflation is not None:
        hist.attrs["floor_inflation"] = [float(v) for v in inflation]
