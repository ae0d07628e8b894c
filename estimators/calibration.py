"""Calibrate a record: its angle noise, its torque hold, a first estimate.

:func:`calibrate` is what :func:`estimators.runner.run` and the CLI call when the user gives no
calibration: every estimator setting left at ``None`` then comes from the record itself.
"""

from __future__ import annotations

from microgrip.calibrate import HOLDS, Calibration, noise_floor
from microgrip.params import GripperParams
from microgrip.records import Record
from microgrip.validation import choice

__all__ = ["calibrate"]


def calibrate(record: Record, gripper: GripperParams | None = None, *, hold: str | None = None) -> Calibration:
    """The record's :class:`~microgrip.calibrate.Calibration`.

    Parameters
    ----------
    record : Record
        The validated record.
    gripper : GripperParams, optional
        The constants the estimators believe.
    hold : {'zoh', 'linear', 'cubic'}, optional
        The torque hold if known; inferred from the record otherwise.
    """
    if hold is not None:
        choice("hold", hold, HOLDS)
    sig = noise_floor(record)
    how = {"sigma_theta": "model-free: robust high-order differences of the angles"}
    if hold is None:
        hold = "cubic"
        how["torque_hold"] = "assumed cubic (smooth torques)"
    else:
        how["torque_hold"] = "given"
    return Calibration(sigma_theta=sig, hold=hold, rate=record.rate, how=how)
