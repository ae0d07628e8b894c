"""Linear-in-parameters regression of the sample's (c, k), paper eqs (6)-(9).

From a measurement table (angles, torques and, when a simulation provides them, exact rates and
accelerations) and the gripper constants the estimator *believes*, this module builds::

    y1 = I2 th2_ddot + c2 th2_dot + k2 th2 - tau2 = -s2 (u_dot, u) . (c, k)
    y2 = I4 th4_ddot + c4 th4_dot + k4 th4 - tau4 = +s4 (u_dot, u) . (c, k)

for joint 1, joint 2 or both (stacked). The kinematics come from :mod:`microgrip.kinematics`.

When rates and accelerations are not measured (the realistic case), they are derived from the
noisy angles with a Savitzky-Golay differentiator, and the *same* filter is applied to every other
term of the regression, torques included (state-variable-filter principle): both sides of
``y = phi^T w`` then see one linear filter ``L``, so ``L[y] = L[phi]^T w`` still holds exactly for
the linear terms, and to first order in the angles (~1e-4 rad, relative error ~1e-4) for the
kinematic products, which are evaluated on the smoothed angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.signal

from .calibrate import HOLDS
from .errors import InputError, NotIdentifiableError, SettingError
from .kinematics import chain, u_dot_core
from .params import GripperParams
from .records import MAX_SAMPLES, Record
from .validation import choice, integer, number

__all__ = [
    "Differentiator",
    "Regression",
    "JOINTS",
    "ROWS",
    "DERIVATIVES",
    "joint_rows",
    "held_torque",
    "build_regression",
    "regression_rows",
    "effective_noise_variance",
]

#: Accepted values of ``joints``: joint 1 (actuated jaw, eq 1), joint 2 (passive jaw, eq 2), both.
JOINTS = ("1", "2", "both")
#: What a regression row holds: 'torque', paper eqs (7)-(8) as they stand (y N m), or 'force', each
#: joint's row divided by its lever arm (-s2 for joint 1, s4 for joint 2): y is then the sample's
#: force F (N, tension positive) and phi = (u_dot m/s, u m), still ``F = c u_dot + k u`` for
#: Kelvin-Voigt, and what a model nonlinear in (u, u_dot) needs (:mod:`estimators.hc_rls`).
ROWS = ("torque", "force")
#: Where rates and accelerations come from: derived from the angles (default), or measured by a
#: sensor (the record's ``theta*_dot``, ``theta*_ddot`` columns; never the simulator's ``_true`` ones).
DERIVATIVES = ("derive", "measured")


@dataclass(frozen=True)
class Differentiator:
    """Savitzky-Golay smoothing followed by exact-in-band differentiation.

    One smoothing filter ``L`` (a Savitzky-Golay fit of ``polyorder`` over ``window_s``) is
    applied to every signal of the regression, angles and torques alike; rates and accelerations
    are then the derivatives of the *smoothed* angles, taken with the 5-point Savitzky-Golay
    stencil (``savgol_filter(..., 5, 4, deriv=1|2)``, i.e. the 4th-order central difference,
    relative error ``(w dt)^4 / 30``: 8e-6 at 200 Hz and 10 kHz). So every term is
    ``L`` applied to the true term and ``L[y] = L[phi]^T w`` holds in the interior of the record.
    (Independent Savitzky-Golay fits for the value, rate and acceleration do not commute with
    differentiation: their frequency responses differ near the corner, and on the realistic case
    of the test suite this biased c by -25 % at an 8 ms window.)

    Parameters
    ----------
    window_s : float
        Window length of the smoothing fit, s. Converted to the nearest odd number of samples
        (at least ``polyorder + 2``, and at least 5) for the data's sample period.
    polyorder : int
        Degree of the local polynomial, 0..8.

    Notes
    -----
    The window trades noise against bias. A longer window averages more samples, so less noise
    reaches the rates and (much more so, noise gain ~ frequency^2) the accelerations, and the
    errors-in-variables bias that noisy regressors cause shrinks with it. But the filter's gain
    falls off above roughly ``f_c ~ (polyorder + 1) / (1.6 window_s)`` Hz: content above
    ``f_c``, and the information on c and k it carries, is lost, and the kinematic products
    (evaluated on smoothed angles) are consistent only to first order in the angles. The
    attenuation itself cancels, since both sides of the regression lose the same. Rule of thumb:
    keep ``f_c`` at 1.5-3 times the highest excitation frequency ``f_max``, i.e.
    ``window_s ~ (polyorder + 1) / (2.5 ... 5 f_max)``. The default (5 ms, cubic) gives
    ``f_c ~ 500 Hz``, suited to excitation up to ~200-300 Hz sampled at >= 5 kHz.

    The first and last ``margin(dt)`` samples, where the fit is one-sided and the filter is not
    one time-invariant operator, are dropped from the regression.
    """

    window_s: float = 0.005
    polyorder: int = 3

    def __post_init__(self) -> None:
        number("Differentiator.window_s", self.window_s, positive=True, unit="s")
        integer("Differentiator.polyorder", self.polyorder, lo=0, hi=8)

    def window_samples(self, dt: float) -> int:
        """Odd window length in samples for the sample period ``dt`` (s)."""
        if self.window_s / dt > MAX_SAMPLES:  # (what the taps are allocated for: 1e300 s was numpy's error)
            raise SettingError(f"Differentiator.window_s = {self.window_s:g} s is {self.window_s / dt:.3g} samples at "
                               f"dt = {dt:g} s, more than any record holds ({MAX_SAMPLES - 1:.0e}): give the smoothing "
                               "window in s (default 0.005)")
        n = max(int(round(self.window_s / dt)), int(self.polyorder) + 2, 5)
        return n if n % 2 == 1 else n + 1

    def margin(self, dt: float) -> int:
        """Samples dropped at each end of the record (half the window plus the stencil's 2)."""
        return self.window_samples(dt) // 2 + 2

    def apply(self, x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Smoothed ``x`` and its first and second time derivatives along axis 0 (full length).

        Parameters
        ----------
        x : numpy.ndarray
            Samples along axis 0, evenly spaced by ``dt`` s.
        dt : float
            Sample period, s.

        Returns
        -------
        (smooth, rate, acceleration) : tuple of numpy.ndarray
            In the units of ``x``, ``x``/s and ``x``/s^2. The first and last :meth:`margin`
            samples are one-sided fits: do not use them in a regression.
        """
        n = self.window_samples(dt)
        if x.shape[0] < n + 4:
            raise NotIdentifiableError(
                f"the Savitzky-Golay window ({n} samples = {self.window_s:g} s) needs at least "
                f"{n + 4} samples, "
                f"the data has {x.shape[0]}: a longer record, or --method oe (which differentiates nothing); "
                "in Python also a shorter Differentiator(window_s=...)"
            )
        smooth = scipy.signal.savgol_filter(x, n, int(self.polyorder), axis=0, mode="interp")
        rate = scipy.signal.savgol_filter(smooth, 5, 4, deriv=1, delta=dt, axis=0, mode="interp")
        acc = scipy.signal.savgol_filter(smooth, 5, 4, deriv=2, delta=dt, axis=0, mode="interp")
        return smooth, rate, acc

    def centre_kernels(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The convolution kernels :meth:`apply` uses in the interior (smoothing, then the 5-point
        rate and acceleration stencils; ``scipy.signal.savgol_coeffs``), for :meth:`centre`."""
        n = self.window_samples(dt)
        return (scipy.signal.savgol_coeffs(n, int(self.polyorder)),
                scipy.signal.savgol_coeffs(5, 4, deriv=1, delta=dt),
                scipy.signal.savgol_coeffs(5, 4, deriv=2, delta=dt))

    def centre(self, window: np.ndarray, kernels: tuple[np.ndarray, np.ndarray, np.ndarray]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Smoothed value, rate and acceleration at the centre of a window of ``2 margin + 1`` samples.

        The causal (delayed) form of :meth:`apply`: for a record ``x`` and ``k`` in its interior,
        ``centre(x[k - M:k + M + 1], kernels)`` (``M = margin(dt)``, ``kernels =
        centre_kernels(dt)``) equals row ``k`` of ``apply(x, dt)`` exactly (the same
        ``scipy.ndimage.convolve1d`` sums, in the same order), at the cost of a delay of M samples.

        Parameters
        ----------
        window : numpy.ndarray
            Shape (2 M + 1, q): the last samples, oldest first.
        kernels : tuple of numpy.ndarray
            :meth:`centre_kernels` of the sample period.

        Returns
        -------
        (smooth, rate, acceleration) : tuple of numpy.ndarray
            Each of shape (q,), in the units of ``x``, ``x``/s, ``x``/s^2.
        """
        from scipy.ndimage import convolve1d

        ks, k1, k2 = kernels
        h = len(ks) // 2
        mid = len(window) // 2
        smooth = convolve1d(window, ks, axis=0, mode="constant")[mid - 2:mid + 3]
        rate = convolve1d(smooth, k1, axis=0, mode="constant")[2]
        acc = convolve1d(smooth, k2, axis=0, mode="constant")[2]
        assert len(window) == 2 * (h + 2) + 1
        return smooth[2], rate, acc


class Regression(NamedTuple):
    """The regression of one run (SI units).

    ``y`` has shape (n, m) (N m), ``phi`` shape (n, m, 2): column 0 multiplies c (N s/m, so it is
    in m^2/s), column 1 multiplies k (N/m, column in m^2). ``derived`` tells whether rates and
    accelerations came from the differentiator (True) or from exact columns (False).
    """

    t: np.ndarray
    y: np.ndarray
    phi: np.ndarray
    joints: str
    derived: bool
    index: np.ndarray  #: row positions in the measurement table of each regression sample


def joint_rows(joints: str) -> tuple[int, ...]:
    """Row indices (0 = joint 1, 1 = joint 2) for ``joints`` in :data:`JOINTS`."""
    choice("joints", joints, JOINTS)
    return {"1": (0,), "2": (1,), "both": (0, 1)}[joints]


def held_torque(tau: np.ndarray, hold: str) -> np.ndarray:
    """The torque a low-pass (the regression's smoothing filter) sees at each sample time.

    With ``hold='zoh'`` the torque is ``tau[n]`` on [t_n, t_n+1): its local average around t_n,
    what the smoothed angles respond to, is ``(tau[n-1] + tau[n]) / 2`` (the staircase is the
    interpolated torque delayed by half a step). 'linear' and 'cubic' pass through the samples.
    """
    choice("hold", hold, HOLDS)
    tau = np.asarray(tau, dtype=float)
    if hold != "zoh":
        return tau
    out = tau.copy()
    out[1:] = 0.5 * (tau[1:] + tau[:-1])
    return out


def build_regression(record: Record, gripper: GripperParams | None = None, *, joints: str = "both",
                     derivatives: str = "derive", differentiator: Differentiator | None = None,
                     hold: str = "cubic", rows: str = "torque") -> Regression:
    """Regression ``y = phi^T (c, k)`` of paper eqs (7)-(8) from a record.

    Parameters
    ----------
    record : Record
        The validated measurement record (:mod:`microgrip.records`).
    gripper : GripperParams, optional
        The constants the estimator believes; the paper's by default.
    joints : {'1', '2', 'both'}
        Which equations: 1 (actuated jaw), 2 (passive jaw) or both stacked (rows 1 then 2).
    derivatives : {'derive', 'measured'}
        'derive' (default): rates and accelerations from the angles with ``differentiator``
        (``Differentiator()`` by default), every term smoothed by the same filter. 'measured': the
        record's sensor columns ``theta*_dot``, ``theta*_ddot`` (an InputError if it has none).
    hold : {'zoh', 'linear', 'cubic'}
        How the torques move between samples (:func:`held_torque`; derived regressions only).
    rows : {'torque', 'force'}
        'torque' (default): the equations as they stand, y in N m. 'force': each row divided by
        its lever arm (-s2 for joint 1, s4 for joint 2, on the same smoothed angles): y is the
        sample's force F (N), phi = (u_dot m/s, u m) (:data:`ROWS`).

    Returns
    -------
    Regression
        ``t`` (n,), ``y`` (n, m), ``phi`` (n, m, 2), with m = 1 or 2. With derived rates the
        first and last :meth:`Differentiator.margin` samples are dropped (one-sided fits).
    """
    per = choice("rows", rows, ROWS)
    rows = joint_rows(joints)
    choice("derivatives", derivatives, DERIVATIVES)
    g = gripper if gripper is not None else GripperParams()
    if not isinstance(g, GripperParams):
        raise SettingError(f"gripper must be a GripperParams, got {g!r}")
    if not isinstance(record, Record):
        raise SettingError(f"build_regression needs a microgrip.records.Record, got {type(record).__name__}")
    if differentiator is not None and not isinstance(differentiator, Differentiator):
        raise SettingError(f"differentiator must be a Differentiator or None, got {differentiator!r}")
    t = record.t
    keep = slice(None)
    if derivatives == "measured":
        if not record.has_derivatives:
            raise InputError(f"{record.source}: derivatives='measured' needs the sensor columns theta2_dot, "
                             "theta4_dot, theta2_ddot, theta4_ddot (the simulator's *_true columns are truth, "
                             "never measurements); use derivatives='derive'")
        th2, th4 = record.theta.T
        tau2, tau4 = record.tau.T
        w2, w4 = record.rates.T
        a2, a4 = record.accelerations.T
    else:
        diff = differentiator if differentiator is not None else Differentiator()
        raw = np.column_stack([record.theta, held_torque(record.tau, hold)])
        smooth, rate, acc = diff.apply(raw, record.dt)  # the same filter on angles and torques
        th2, th4, tau2, tau4 = smooth.T
        w2, w4 = rate[:, :2].T
        a2, a4 = acc[:, :2].T
        m = diff.margin(record.dt)
        keep = slice(m, len(t) - m)
    y, phi = regression_rows(th2, th4, w2, w4, a2, a4, tau2, tau4, g, rows)
    if per == "force":
        ch = chain(th2, th4, g)
        arm = np.column_stack([(-ch.s2, ch.s4)[r] for r in rows])
        y = y / arm
        phi = phi / arm[:, :, None]
    return Regression(t[keep], y[keep], phi[keep], joints, derivatives == "derive", np.arange(len(t))[keep])


def regression_rows(th2, th4, w2, w4, a2, a4, tau2, tau4, g: GripperParams,
                    rows: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """``y`` (n, m) N m and ``phi`` (n, m, 2) of paper eqs (7)-(8) from (smoothed) signals.

    Parameters
    ----------
    th2, th4 : numpy.ndarray
        Angles, rad, shape (n,).
    w2, w4 : numpy.ndarray
        Rates, rad/s.
    a2, a4 : numpy.ndarray
        Accelerations, rad/s^2.
    tau2, tau4 : numpy.ndarray
        Torques, N m.
    g : GripperParams
        The gripper constants believed.
    rows : tuple of int
        :func:`joint_rows` of the joints setting.

    Returns
    -------
    (y, phi) : tuple of numpy.ndarray
        Shapes (n, m) and (n, m, 2); the columns of ``phi`` multiply c (N s/m) and k (N/m).
    """
    ch = chain(th2, th4, g)
    ud = u_dot_core(ch.s2, ch.s4, w2, w4)  # deformation_rate without a second chain()
    y_all = (g.I2 * a2 + g.c2 * w2 + g.k2 * th2 - tau2,
             g.I4 * a4 + g.c4 * w4 + g.k4 * th4 - tau4)
    phi_all = (np.column_stack([-ch.s2 * ud, -ch.s2 * ch.u]),
               np.column_stack([ch.s4 * ud, ch.s4 * ch.u]))
    y = np.column_stack([y_all[r] for r in rows])
    phi = np.stack([phi_all[r] for r in rows], axis=1)
    return y, phi


def effective_noise_variance(y: np.ndarray, phi: np.ndarray, w: np.ndarray | None = None, *,
                             max_lag: int | None = None) -> np.ndarray:
    """Per-row noise variance ``r`` that makes ``r (Phi^T Phi)^-1`` an honest covariance of (c, k).

    Smoothed, differentiated regressions have residuals that are correlated over about a filter
    window and whose spectrum is far from flat (the acceleration noise peaks near the filter
    corner), so the plain residual variance makes a least-squares or Kalman sigma too small.
    For each row this computes the heteroscedasticity-and-autocorrelation-consistent (Newey-West,
    Bartlett weights) sandwich covariance ``A^-1 S A^-1`` of the least-squares fit, ``A = Phi^T
    Phi``, and returns the smallest ``r`` with ``r diag(A^-1) >= diag(A^-1 S A^-1)``: conservative
    for one parameter, exact for the other. Give it to :class:`estimators.kalman.KalmanRLS` as
    ``r`` (a pilot calibration on a record of the same set-up).

    Parameters
    ----------
    y : numpy.ndarray
        Shape (n, m), N m.
    phi : numpy.ndarray
        Shape (n, m, 2).
    w : numpy.ndarray, optional
        (c, k) at which to take the residuals; each row's own least-squares fit by default.
    max_lag : int, optional
        Bartlett bandwidth, samples; default ``4 (n/100)^(2/9)`` (Newey-West). Use a few
        differentiator windows.

    Returns
    -------
    numpy.ndarray
        Shape (m,), (N m)^2.
    """
    y = np.asarray(y, dtype=float)
    phi = np.asarray(phi, dtype=float)
    if y.ndim != 2 or phi.shape != (*y.shape, 2) or len(y) < 3:
        raise SettingError(f"effective_noise_variance needs y (n, m) and phi (n, m, 2), n >= 3; got "
                             f"{y.shape} and {phi.shape}")
    if not (np.isfinite(y).all() and np.isfinite(phi).all()):
        raise SettingError("effective_noise_variance: y/phi hold NaN or infinite values")
    n, m = y.shape
    lag = int(math.ceil(4 * (n / 100.0) ** (2.0 / 9.0))) if max_lag is None else int(max_lag)
    lag = max(0, min(lag, n - 1))
    out = np.empty(m)
    for j in range(m):
        x = phi[:, j, :]
        # column scaling: the two columns differ by orders of magnitude
        sc = np.sqrt(np.mean(x * x, axis=0))
        sc[sc == 0] = 1.0
        xs = x / sc
        wj = np.linalg.lstsq(xs, y[:, j], rcond=None)[0] if w is None else np.asarray(w, float) * sc
        e = y[:, j] - xs @ wj
        g = xs * e[:, None]
        S = g.T @ g
        for lg in range(1, lag + 1):
            c = g[lg:].T @ g[:-lg]
            S += (1.0 - lg / (lag + 1.0)) * (c + c.T)
        Ainv = np.linalg.pinv(xs.T @ xs)
        cov = Ainv @ S @ Ainv
        ratio = np.diag(cov) / np.diag(Ainv)
        out[j] = max(float(np.max(ratio)), float(np.mean(e * e)) * 1e-3, np.finfo(float).tiny)
    return out
