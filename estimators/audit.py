"""Parametric-bootstrap audit of a regression estimator on one record: its bias and its spread.

Why
---
A regression estimator's covariance (even the honest, Newey-West one of ``rls`` and ``kf``) is
its *variance*. Its regressors are derived from the noisy angles, so it is also biased (errors in
variables: the noise in phi attenuates c, by up to hundreds of its bound on a viscous sample), and
smoothing and differentiating at a low sample rate add an equation error of their own. Neither
shows in the residuals, so no covariance formula sees them; measured over the fidelity grid, the
2-sigma intervals of ``rls`` and ``kf`` covered the truth in only 40-70 % of the records.

What
----
The record itself says what the estimator does on data like it. The calibration's output-error
fit (:func:`estimators.calibration.calibrate`) gives the tissue, the initial jaw state, the torque
hold and the angle noise that explain the record to its noise level. The audit simulates the
noise-free angles of that fit on the record's own torques (:func:`microgrip.reconstruct.simulate_sampled`),
adds ``replicas`` fresh draws of the calibrated white noise, runs a fresh clone of the estimator on
each, and compares its history with the fit's parameters, the replicas' truth:

* ``bias`` (per row): the mean error over the replicas, the estimator's systematic error on this
  record (its own standard error is ``spread / sqrt(replicas)``);
* ``spread`` (per row): the standard deviation of the error over the replicas.

:func:`estimators.runner.run` reports them as ``<p>_bias`` and makes ``<p>_std`` the root mean
square error ``sqrt(max(std, spread)^2 + bias^2)``: the estimate is left as the estimator made it
(users compare estimators, bias included), and its error bar now includes the bias. A 2-sigma
interval then covers the truth in 95 % of runs when the estimator is unbiased, and more (up to
all of them) when its bias dominates: conservative, never the other way.

Limits: replicas reuse the recorded torques, so a closed loop's feedback of the noise into the
torques is not reproduced (the part of the bias that comes from it is not seen); the audit needs
the calibration's fit (it is skipped, and says so, without one) and one estimator run per replica.
The noise is drawn from a generator seeded by the record's own content: the same record gives the
same audit.
"""

from __future__ import annotations

import hashlib
from typing import NamedTuple

import numpy as np

from microgrip.calibrate import Calibration
from microgrip.errors import MicrogripError
from microgrip.params import GripperParams
from microgrip.reconstruct import simulate_sampled
from microgrip.records import Record
from microgrip.regressors import Differentiator, build_regression
from microgrip.tissue import model_class
from microgrip.validation import integer

from .base import BatchEstimator, Context, RegressionEstimator
from .oe import oe_substeps

__all__ = ["Audit", "audit_regression", "REPLICAS"]

#: Default number of replicas: the bias is known to spread / sqrt(8) = 0.35 spread, the spread to ~25 %.
REPLICAS = 8


class Audit(NamedTuple):
    """The audit of one run (SI units), per history row."""

    bias: np.ndarray     #: (n, p) mean error over the replicas
    spread: np.ndarray   #: (n, p) std of the error over the replicas
    replicas: int        #: how many replicas were run
    truth: np.ndarray    #: (p,) the parameters the replicas were simulated with (the calibration's fit)


def _seed(record: Record) -> int:
    h = hashlib.sha256(np.ascontiguousarray(record.theta).tobytes())
    h.update(np.ascontiguousarray(record.tau).tobytes())
    return int.from_bytes(h.digest()[:8], "little")


def audit_regression(estimator: RegressionEstimator | BatchEstimator, record: Record, gripper: GripperParams,
                     calibration: Calibration, *, derivatives: str = "derive",
                     differentiator: Differentiator | None = None, replicas: int = REPLICAS) -> Audit | None:
    """Bias and spread of ``estimator`` on replicas of ``record`` (see the module docstring).

    Parameters
    ----------
    estimator : RegressionEstimator or BatchEstimator
        Its settings are used (a clone runs on each replica; ``estimator`` itself is untouched). A
        batch estimator (one that declares :attr:`~estimators.base.BatchEstimator.audited`) fits
        each replica record.
    record : Record
        The record the estimator ran on.
    gripper : GripperParams
        The constants the estimator believes.
    calibration : Calibration
        The record's calibration; its output-error fit is the replicas' truth.
    derivatives, differentiator
        As for :func:`estimators.runner.run`; replicas have no sensor columns, so with
        ``derivatives='measured'`` there is no audit.
    replicas : int
        Noise draws (>= 2).

    Returns
    -------
    Audit or None
        None when the calibration has no fit of the estimator's own model (its parameters are
        not the fit's), the derivatives are measured, or the fit cannot be simulated.
    """
    replicas = integer("audit: replicas", replicas, lo=2, hi=1000)
    cls = model_class(calibration.model)
    if (calibration.initial is None or calibration.initial_state is None or derivatives != "derive"
            or tuple(estimator.param_names) != tuple(cls.param_names)):
        return None
    p = np.asarray(calibration.initial, float)
    x0 = np.asarray(calibration.initial_state, float)
    try:
        clean, _ = simulate_sampled(x0, record.tau, calibration.hold, record.dt,
                                    oe_substeps(record.dt, gripper), cls.model_id, p,
                                    gripper.as_array())
    except MicrogripError:
        return None
    sigma = np.asarray(calibration.sigma_theta, float)
    rng = np.random.default_rng(_seed(record))
    errors = []
    for _ in range(replicas):
        theta = clean[:, :2] + sigma[None, :] * rng.standard_normal((record.n, 2))
        rep = record.with_theta(theta)
        est = estimator.clone()
        est.reset(Context(gripper=gripper, dt=record.dt, theta0=(float(theta[0, 0]), float(theta[0, 1])),
                          calibration=calibration))
        if isinstance(est, BatchEstimator):
            res = est.fit(rep)
        else:
            # the rows and filter the runner builds for it (estimators.runner.run)
            diff = differentiator if differentiator is not None else est.differentiator
            reg = build_regression(rep, gripper, joints=est.joints, derivatives="derive",
                                   differentiator=diff, hold=calibration.hold, rows=est.rows)
            res = est.run_batch(reg.y, reg.phi)
        errors.append(np.asarray(res.estimate, float) - p[None, :])
    e = np.stack(errors)  # (replicas, n, p)
    return Audit(bias=e.mean(axis=0), spread=e.std(axis=0, ddof=1), replicas=replicas, truth=p)
