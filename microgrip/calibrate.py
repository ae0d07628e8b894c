"""Self-calibration: what a record says about its own sensor, torque hold and sample rate.

:class:`Calibration` is the one object every estimator's defaults come from (a setting left at
``None`` is taken from it, see :class:`estimators.base.Context`). It is built in two stages:

1. :func:`noise_floor` here, model-free: the angle noise of each channel from high-order
   differences of the record. White noise of std sigma gives an m-th difference of std
   ``sigma sqrt(C(2m, m))``; a band-limited signal at ``omega dt`` contributes
   ``(2 sin(omega dt / 2))^m`` of its amplitude, which vanishes with m when the signal sits well
   below Nyquist. The scale is robust (median absolute deviation, so a few jumps do not count) and
   the smallest over m = 1..8 is kept (the signal can only add). Good to ~10 % at 10 kHz; at
   2 kHz the jaw resonance (780 Hz) is near Nyquist and leaks in, so this is only the start.
2. the output-error fit (``estimators.oe``) replaces it by the maximum-likelihood value, the RMS
   of its angle residuals, and chooses the torque hold whose simulated angles fit best
   (:func:`estimators.calibration.calibrate`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

from .errors import SettingError
from .records import Record
from .validation import choice, number

__all__ = ["Calibration", "HOLDS", "noise_floor", "whiteness", "WHITENESS_LAGS"]

#: How the torque moves between its samples: held (a DAC, a digital controller), linear, or the
#: causal cubic through the last four samples (a smooth analog torque).
HOLDS = ("zoh", "linear", "cubic")


@dataclass(frozen=True)
class Calibration:
    """What was inferred from a record (SI units).

    Parameters
    ----------
    sigma_theta : (float, float)
        Std of the white noise on theta2 and theta4, rad.
    hold : {'zoh', 'linear', 'cubic'}
        How the torques move between samples.
    rate : float
        Sample rate, Hz.
    initial : tuple of float, optional
        A first estimate of the tissue parameters (SI), e.g. the output-error fit's.
    initial_cov : numpy.ndarray, optional
        Its covariance (SI units squared).
    initial_crlb : numpy.ndarray, optional
        Its Cramér-Rao bound (covariance, SI units squared) for white noise of ``sigma_theta``:
        ``initial_cov`` over it is the fit's sandwich inflation (residuals that are not white).
    initial_state : tuple of float, optional
        The jaw state at the record's start that goes with ``initial`` (rad, rad/s, ...).
    model : str
        The tissue model of ``initial``.
    how : Mapping[str, str]
        How each value was obtained, for the report.
    whiteness : (float, float), optional
        Whiteness of the fit's residuals on theta2, theta4 (:func:`whiteness`: 1 for white
        noise); None without a fit, or when the fit is at the integrator's own accuracy.
    hold_std : tuple of float, optional
        Per tissue parameter (SI), how far the other torque holds' fits lie from ``initial``,
        weighted by their likelihoods (:func:`estimators.calibration.calibrate`): what the choice
        of hold leaves uncertain. None when the hold was given or not compared.
    sensor_offset : (float, float), optional
        A constant offset of the theta2 and theta4 readings (rad, the reading minus the angle),
        fitted with the output-error fit when the record shows one
        (:func:`estimators.calibration.calibrate`); the estimators then see the record with it
        taken off, and the bounds count it as a nuisance. None: the sensors read zero at the
        jaws' neutral position.
    """

    sigma_theta: tuple[float, float]
    hold: str
    rate: float
    initial: tuple[float, ...] | None = None
    initial_cov: np.ndarray | None = None
    initial_crlb: np.ndarray | None = None
    initial_state: tuple[float, ...] | None = None
    model: str = "kelvin-voigt"
    how: Mapping[str, str] = field(default_factory=dict)
    whiteness: tuple[float, float] | None = None
    sensor_offset: tuple[float, float] | None = None
    hold_std: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        s = tuple(number("Calibration.sigma_theta", v, nonneg=True, unit="rad") for v in self.sigma_theta)
        if len(s) != 2:
            raise SettingError("Calibration.sigma_theta must be (theta2, theta4) noise stds in rad")
        object.__setattr__(self, "sigma_theta", s)
        choice("Calibration.hold", self.hold, HOLDS)
        number("Calibration.rate", self.rate, positive=True, unit="Hz")
        if self.initial is not None:
            object.__setattr__(self, "initial", tuple(number("Calibration.initial", v) for v in self.initial))
        if self.initial_state is not None:
            object.__setattr__(self, "initial_state",
                               tuple(number("Calibration.initial_state", v) for v in self.initial_state))
        for name in ("initial_cov", "initial_crlb"):
            if getattr(self, name) is not None:
                cov = np.array(getattr(self, name), dtype=float)
                cov.setflags(write=False)
                object.__setattr__(self, name, cov)
        object.__setattr__(self, "how", MappingProxyType(dict(self.how)))
        if self.whiteness is not None:
            w = tuple(number("Calibration.whiteness", v, nonneg=True) for v in self.whiteness)
            if len(w) != 2:
                raise SettingError("Calibration.whiteness must be (theta2, theta4)")
            object.__setattr__(self, "whiteness", w)
        if self.hold_std is not None:
            object.__setattr__(self, "hold_std", tuple(number("Calibration.hold_std", v, nonneg=True)
                                                       for v in self.hold_std))
        if self.sensor_offset is not None:
            b = tuple(number("Calibration.sensor_offset", v, unit="rad") for v in self.sensor_offset)
            if len(b) != 2:
                raise SettingError("Calibration.sensor_offset must be (theta2, theta4) offsets in rad")
            object.__setattr__(self, "sensor_offset", b)

    def to_dict(self) -> dict:
        """Plain values for the JSON sidecar."""
        out = {"sigma_theta_rad": list(self.sigma_theta), "torque_hold": self.hold, "rate_hz": self.rate,
               "how": dict(self.how)}
        if self.initial is not None:
            out["initial"] = {"model": self.model, "params": list(self.initial)}
        if self.whiteness is not None:
            out["residual_whiteness"] = list(self.whiteness)
        if self.sensor_offset is not None:
            out["sensor_offset_rad"] = list(self.sensor_offset)
        if self.hold_std is not None:
            out["hold_std"] = list(self.hold_std)
        return out


#: Lags of :func:`whiteness` (at 10 kHz 2 ms, at 2 kHz 10 ms: a jaw period and more).
WHITENESS_LAGS = 20


def whiteness(residual: np.ndarray, lags: int = WHITENESS_LAGS) -> float:
    """Box-Pierce statistic of ``residual`` (n,) over lags 1..``lags``, divided by ``lags``.

    ``n sum_l rho_l^2 / lags``, rho_l the residual's autocorrelation at lag l: for white noise a
    chi-square with ``lags`` degrees of freedom over ``lags`` (mean 1, std sqrt(2 / lags) = 0.32;
    above 5 with probability ~1e-12). The residual of a model that misses part of the record
    (a torque between samples that no hold reconstructs, a tissue of another model) carries that
    part, which is correlated from sample to sample: the statistic grows with n. The textbook
    model check of system identification (MATLAB's ``resid``); written here in numpy because
    none of the allowed dependencies has it (statsmodels' ``acorr_ljungbox`` would be one).
    """
    r = np.asarray(residual, float)
    r = r - r.mean()
    n = r.size
    v = float(np.dot(r, r))
    if n <= lags + 1 or not v > 0:
        return math.nan
    rho = np.array([np.dot(r[:-k], r[k:]) for k in range(1, lags + 1)]) / v
    return float(n * np.sum(rho ** 2) / lags)


def _diff_scale(x: np.ndarray, m: int) -> float:
    d = np.diff(x, n=m)
    if d.size < 8:
        return math.inf
    mad = float(np.median(np.abs(d - np.median(d))))
    return 1.4826 * mad / math.sqrt(math.comb(2 * m, m))


def noise_floor(record: Record, orders: range = range(1, 9)) -> tuple[float, float]:
    """Model-free std of the white noise on theta2 and theta4, rad (see the module docstring).

    Returns 0 for a channel whose differences vanish (noise-free, e.g. simulated, angles), down to
    round-off.
    """
    out = []
    for j in range(2):
        x = record.theta[:, j]
        est = min(_diff_scale(x, m) for m in orders)
        scale = float(np.max(np.abs(x))) if x.size else 0.0
        # below ~1e-13 of the signal it is round-off of the printed values, not a sensor
        out.append(0.0 if not math.isfinite(est) or est <= 1e-13 * scale else est)
    return out[0], out[1]
