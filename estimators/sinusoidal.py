"""The sinusoidal-excitation viscosity baseline: ``sinusoidal`` (:class:`SinusoidalViscosity`).

The scheme of the group's earlier papers (Di Giamberardino et al., 2018): drive the gripper with a
sine and read the sample's damping from the phase lag of its force behind its deformation. For a
Kelvin-Voigt sample at angular frequency omega the complex force over deformation is
``F / u = k + i omega c``, so ``k = Re(F / u)`` and ``c = Im(F / u) / omega``: the lag
``atan(omega c / k)`` is the viscosity's signature.

Here the force is the one the passive jaw 4 feels, from its own dynamics (paper eq. (8), the
regression row of joint 2: ``y2 = I4 th4'' + c4 th4' + k4 th4 - tau4 = s4 (c u' + k u)``), so
with the regression's columns ``phi2 = s4 (u', u)``: demodulate ``y2``, ``s4 u'`` and ``s4 u``
at omega (a lock-in: their complex amplitudes over a whole number of periods, each fitted jointly
with a straight-line trend) and solve the two real equations
``c A(s4 u') + k A(s4 u) = A(y2)``. For an exact sine ``A(u') = i omega A(u)``, which is the
phase-lag formula; the general form also absorbs the differentiator's small phase error.

The frequency is the ``frequency`` setting (Hz) or, by default, the strongest spectral line of the
deformation (Hann-windowed, zero-padded FFT with parabolic refinement). On a multisine record it
uses that one tone and ignores the rest: it is a baseline for sine records, not a rival of the
regression estimators.

Covariance: the record is cut into ``blocks`` runs of whole periods, each demodulated alone; the
covariance of the block estimates over their number (a batch-means estimate: it holds the noise
and any period-to-period variation). It does not see a bias common to all blocks (the regression's
errors in variables): :func:`estimators.runner.run` audits it like the regression estimators
(:attr:`audited`), which puts that bias into its sigma. Needs at least 2 periods (3 blocks of one
period for the covariance); fewer is a :class:`~microgrip.errors.NotIdentifiableError`.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from microgrip.errors import NotIdentifiableError, SettingError
from microgrip.records import Record
from microgrip.regressors import build_regression
from microgrip.validation import integer, number

from .base import BatchEstimator, BatchResult, Context, register

__all__ = ["SinusoidalViscosity", "dominant_frequency", "lock_in"]


def dominant_frequency(x: np.ndarray, dt: float, f_min: float) -> float:
    """Frequency (Hz) of the strongest spectral line of ``x`` above ``f_min`` Hz (Hann window,
    8x zero padding, parabolic interpolation of the log magnitude); NaN if there is none."""
    x = np.asarray(x, float)
    n = x.size
    if n < 16:
        return math.nan
    t = np.arange(n)
    x = x - np.polyval(np.polyfit(t, x, 1), t)
    nfft = 8 * n
    mag = np.abs(np.fft.rfft(x * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, dt)
    ok = np.nonzero(f >= f_min)[0]
    if ok.size < 3 or not np.isfinite(mag).all() or mag[ok].max() <= 0:
        return math.nan
    i = int(ok[np.argmax(mag[ok])])
    if 0 < i < mag.size - 1:
        a, b, c = np.log(mag[i - 1:i + 2] + 1e-300)
        den = a - 2 * b + c
        shift = 0.5 * (a - c) / den if den != 0 else 0.0
        return float((i + float(np.clip(shift, -0.5, 0.5))) * f[1])
    return float(f[i])


def lock_in(t: np.ndarray, columns: np.ndarray, omega: float) -> np.ndarray:
    """Complex amplitudes (m,) at ``omega`` rad/s of the columns (n, m) sampled at ``t`` (s):
    least squares of each on ``cos, sin, 1, t`` (a sine on a straight-line trend, fitted jointly,
    so the trend does not leak into the amplitude); ``x ~ Re(A exp(i omega t))``, ``A = a - i b``
    for ``a cos + b sin``."""
    t = np.asarray(t, float)
    tc = (t - t.mean()) / max(float(np.ptp(t)), 1e-300)
    design = np.column_stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t), tc])
    coef, *_ = np.linalg.lstsq(design, np.asarray(columns, float), rcond=None)
    return coef[0] - 1j * coef[1]


def _solve(a_y: complex, a_1: complex, a_2: complex) -> np.ndarray:
    m = np.array([[a_1.real, a_2.real], [a_1.imag, a_2.imag]])
    if not np.isfinite(m).all() or abs(np.linalg.det(m)) <= 1e-300 * (np.abs(m).max() ** 2 + 1e-300):
        return np.full(2, np.nan)
    return np.linalg.solve(m, np.array([a_y.real, a_y.imag]))


@register("sinusoidal")
class SinusoidalViscosity(BatchEstimator):
    """Damping and stiffness from the phase lag under a sine (module docstring).

    Parameters
    ----------
    frequency : float, optional
        The excitation frequency, Hz; by default the strongest line of the deformation.
    blocks : int
        Runs of whole periods for the batch-means covariance (default 8; fewer when the record
        holds fewer periods).
    """

    #: Its covariance omits a bias common to the blocks: :func:`estimators.runner.run` audits it.
    audited: ClassVar[bool] = True

    def __init__(self, *, frequency: float | None = None, blocks: int = 8) -> None:
        if frequency is not None:
            frequency = number("sinusoidal: frequency", frequency, positive=True, unit="Hz")
        blocks = integer("sinusoidal: blocks", blocks, lo=3, hi=1000)
        self._settings = {"frequency": frequency, "blocks": blocks}
        self._context: Context | None = None
        self._state: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None

    @property
    def param_names(self) -> tuple[str, ...]:
        return ("c", "k")

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise SettingError(f"sinusoidal: reset needs an estimators.Context, got {context!r}")
        self._context = context
        self._state = None

    def fit(self, record: Record) -> BatchResult:
        if self._context is None:
            raise SettingError("sinusoidal: call reset(context) before fit(record)")
        if not isinstance(record, Record):
            raise SettingError(f"sinusoidal: fit needs a microgrip.records.Record, got {type(record).__name__}")
        ctx = self._context
        cal = ctx.calibration
        reg = build_regression(record, ctx.gripper, joints="2", hold=cal.hold if cal is not None else "cubic")
        t, y, phi = reg.t, reg.y[:, 0], reg.phi[:, 0, :]
        duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
        f0 = self._settings["frequency"]
        if f0 is not None and f0 >= 0.5 / record.dt:  # (1e300 Hz: an integer count of periods numpy cannot hold)
            raise SettingError(f"sinusoidal: frequency {f0:g} Hz is at or above the record's Nyquist frequency "
                               f"({0.5 / record.dt:g} Hz at {record.rate:g} Hz): give the excitation's frequency in Hz")
        if f0 is None:
            f0 = dominant_frequency(phi[:, 1], record.dt, 2.0 / duration if duration > 0 else math.inf)
            if not math.isfinite(f0):
                raise NotIdentifiableError("sinusoidal: the deformation shows no spectral line of at least 2 periods "
                                           "in the record: drive the gripper with a sine, or give frequency=HZ")
        periods = int(math.floor(duration * f0 + 1e-9))
        if periods < 2:
            raise NotIdentifiableError(f"sinusoidal: the record holds {duration * f0:.2g} periods of {f0:.4g} Hz; "
                                       "it needs at least 2 (a longer record or a higher frequency)")
        omega = 2.0 * math.pi * f0
        n_per = (t - t[0]) * f0
        cols = np.column_stack([y, phi])
        use = n_per <= periods
        w = _solve(*lock_in(t[use], cols[use], omega))
        nb = min(self._settings["blocks"], periods)
        cov = np.full((2, 2), np.inf)
        if nb >= 3:
            edges = np.floor(np.linspace(0, periods, nb + 1)).astype(int)
            est = []
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                sel = (n_per >= a) & (n_per <= b)
                est.append(_solve(*lock_in(t[sel], cols[sel], omega)) if sel.sum() > 8 else np.full(2, np.nan))
            est = np.array(est)
            if np.isfinite(est).all():
                cov = np.cov(est.T, ddof=1) / nb
        if not np.isfinite(w).all():
            raise NotIdentifiableError(f"sinusoidal: the deformation has no component at {f0:.4g} Hz to demodulate: "
                                       "drive the gripper with a sine at that frequency")
        residual = np.full((record.n, 1), np.nan)
        residual[reg.index, 0] = y - phi @ w
        self._state = (w, cov, residual[-1].copy(), f0)
        n = record.n
        return BatchResult(np.tile(w, (n, 1)), np.tile(cov, (n, 1, 1)), residual)

    def _need(self):
        if self._state is None:
            raise SettingError("sinusoidal: call reset(context) and fit(record) before reading the estimate")
        return self._state

    @property
    def frequency(self) -> float:
        """The demodulated frequency of the last fit, Hz."""
        return self._need()[3]

    @property
    def estimate(self) -> np.ndarray:
        return self._need()[0].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._need()[1].copy()

    @property
    def residual(self) -> np.ndarray:
        return self._need()[2].copy()
