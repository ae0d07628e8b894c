"""The estimate-aware safe grip: the force on the sample kept below a limit F whatever the tissue.

The fixed safe grip (:class:`~microgrip.controller.SafeGrip`) regulates jaw 4 to one
``th4_ref``. Jaw 4 is passive, so at rest ``k4 th4 = s4 F``: the set-point fixes the *static*
force (~1e-9 N at the default -5e-6 rad) on every sample, but not what rides on it. A dither
torque on jaw 2 (needed to estimate c) reaches the sample through an impedance that depends on
the tissue: a stiff or viscous sample is nearly rigid for the jaws and takes up to ``1 / (2 s)``
newtons per N m of dither (~340 N/(N m)), a soft one almost nothing. And the loop gain tau2 ->
th4 scales with the sample's stiffness (~2.1e5 rad/(N m) at k = 1e-2 N/m, ~2.4e3 at 1e-4), so a
PI tuned for one end is 100 times too slow at the other: the fixed grip over-squeezes a stiff
sample (the dither on top of the set-point) and does not settle on a soft one within seconds.

:class:`AdaptiveGrip` runs the same digital law (:func:`~microgrip.controller.discrete_safe_grip_core`
on the measured, noisy angles, torque held between samples; guard, torque limit, anti-windup and
the low-pass unchanged) and, at every sample, sets its reference, its dither and its gains from an
online estimate of (c, k) and that estimate's confidence box. The law (justification in the class
docstring) keeps ``static force + predicted dither force <= (1 - margin) F``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from .controller import SafeGrip, check_sample_time, filter_zoh, grip_status
from .errors import SettingError, SolverError
from .params import GripperParams, ParameterError, TissueSchedule
from .signals import KIND_SINES, Multisine, Signal
from .tissue import TissueModel
from .validation import choice, number

__all__ = ["AdaptiveGrip", "ESTIMATORS", "ADAPTIVE_COLUMNS", "simulate_adaptive", "dither_tones",
           "dithered_grip_status"]

#: Online estimators the adaptive grip can run inside its loop.
ESTIMATORS = ("rls",)
#: Columns the adaptive grip adds to the digital safe grip's table (SI): the jaw-4 reference (rad),
#: the static force reference (N, compression negative), the compression it implies at the estimate
#: (m), the force bound the law budgets (N, magnitude), the dither's gain (0..1), the online
#: estimate the law used and its sigma (N s/m, N/m; NaN before the first; the sigma is a batch-means one over
#: ``block_time`` blocks plus the bias compensation's own uncertainty, inf until 3 blocks are complete
#: and where the compensation is at its floor, i.e. where the angle noise is ~all of the damping
#: regressor's energy), the estimate's force at the row's time (N; the regression lags the smoothing
#: window's half, ``Differentiator(window).margin`` samples) and the scheduled integral gain
#: (N m/(rad s)), the th4 loop's creep lag (s; 0: none) and the smoothing window of the online
#: estimator whose estimate the law used at that row (s; NaN before the first; between the two
#: windows while the law's estimate blends from one to the other, see ``long_window``).
ADAPTIVE_COLUMNS = ("th4_ref", "force_ref", "u_ref", "force_bound", "dither_gain", "c_hat", "k_hat", "c_std",
                    "k_std", "force_hat", "ki", "creep_lag", "est_window")


def _default_dither() -> Signal:
    return Multisine(2e-11, 2.0, 200.0, 8)


@dataclass(frozen=True)
class AdaptiveGrip:
    """Estimate-aware digital safe grip (SI units): the force on the sample stays below ``force_max``.

    Parameters
    ----------
    force_max : float
        F, N (> 0): the largest |force| the sample may feel, static grip and dither together.
    margin : float
        Fraction of F kept in reserve for what the linear prediction leaves out (sensor noise fed
        back, the reference's transients, the jaws' nonlinearity), 0 <= margin < 1; the law budgets
        B = (1 - margin) F. Default 0.1.
    dither : Signal
        The excitation added to tau2 at full gain, a sum of sines (:class:`~microgrip.signals.Sine`
        or :class:`~microgrip.signals.Multisine`, no offset), N m. Default ``Multisine(2e-11, 2,
        200, 8)``: the digital loop of ``bench_fidelity``. The law scales it by a gain in [0, 1].
    dither_share : float
        Largest fraction of B the dither may take, (0, 1). Default 0.3.
    u_grip : float
        Largest compression the grip aims at, m (> 0, below |u_min|): on a soft sample the static
        force is also capped by ``k_hat u_grip``. Default 20e-6 m.
    crossover : float
        Crossover of the th4 loop the gains are scheduled for, rad/s. Default 20.
    kp_ratio : float
        kp / ki, s (SafeGrip's 2e-7 / 4e-4 by default).
    ki_max : float
        Cap of the scheduled integral gain, N m/(rad s). Default 5e-2.
    ref_rise : float
        The static force reference rises by at most B per ``ref_rise`` s. Default 0.3 s.
    dither_rise : float
        The dither gain rises by at most 1 per ``dither_rise`` s (it falls at once). Default 0.3 s.
    start_fraction : float
        Until the estimate is trusted the static reference stays below this fraction of B (a gentle
        start), (0, 1]. Default 0.3.
    confidence : float
        The estimate is trusted once sigma_k <= confidence * k_hat. Default 0.2.
    n_sigma : float
        Half-width of the confidence box, in sigmas. Default 2.
    lam : float
        Forgetting factor of the online least squares, (0, 1]; 1 for a constant sample. Default 1.
    residual_time : float
        Time constant of the residual variance that scales the estimate's covariance, s. Default 0.1.
    warmup : float
        Rows (s of record) before the first estimate is used. Default 0.02 s.
    inflation : float
        Factor on the least-squares covariance (residual variance times the inverse information)
        that the law's box uses (not the reported ``c_std``, ``k_std``, see ``block_time``): the
        derived regressors' residuals are correlated over the smoothing window. Default 2.
    box_floor : float
        The box's half-width is at least this fraction of the estimate (what the linearised
        bias compensation leaves). Default 0.1.
    settle_time : float
        Once the estimate is trusted the static force is pushed to its cap for this long, s (>= 0),
        then the compression reached is held (a compression loop): a creeping sample (Kelvin-Voigt
        relaxation time T = c / k of a second or more) under the cap reaches no more than
        cap / k (1 - exp(-settle_time / T)) within that time, and holds it steady at once. 0: no
        compression loop (the static force stays at the cap; a creeping sample then creeps for
        several T). Default 1 s.
    compression_time : float
        Time constant of the compression loop, s (> 0): its gain is c_hat / compression_time.
        Default 0.15 s.
    lag_max : float
        Longest creep lag of the th4 loop, s (>= 0; see the notes); 0: none (the default). With a
        lag (e.g. 10 s) th4 tracks its reference on a viscous sample within ~1 / crossover instead of
        creeping to it with time constant ~c / k: the push compresses a creeping sample ~1.5 times
        further (a firmer hold), but the static force then really sits at its cap while the dither's
        budget rests on the online damping estimate, which on such samples is 5-10 times low in the
        first second: on a c/k = 3.3 s sample over 8 noise seeds the peak was 0.88-1.12 F with a
        10 s lag, 0.52-0.83 F without, with the 5 ms estimator alone (README); with the 20 ms one
        beside it (the default) 0.88-1.00 F with the lag (7 of 8 grips reached), 0.52-0.70 F
        without (8 of 8). Default 0.
    window : float
        Smoothing window of the (first) online estimator's Savitzky-Golay differentiator
        (:class:`~microgrip.regressors.Differentiator`, cubic), s (> 0). Default 0.005 s, the
        regressions' (f_c ~ 500 Hz). Both sides of the regression see the same filter, so any window
        keeps it unbiased (to first order in the angles); the derivative's noise falls with the
        window's cube, but a longer window also cuts the dither's upper tones, where a viscous
        sample's damping shows. Measured with one estimator (``long_window=None``, README): at 0.005 s
        the angle noise is 85-97 % of the damping regressor's energy on the c/k = 1-5 s benchmark
        samples (online c 0.1-0.3 of the truth in the first second; 49 of 50 grips reached); at
        0.02 s every grip on the 50 is reached, but on the creeping test sample (c/k = 3.3 s) over 8
        noise seeds only 2 (6 at 0.005 s): in the gentle start the upper tones carry c, the online c
        comes out high and k negative, and the estimate is never trusted. Hence both by default
        (``long_window``).
    long_window : float or None
        Smoothing window of a second online estimator run in parallel on the same samples (same
        regression and bias compensation, its own normal equations and batch-means sigma), s
        (> ``window``); None: ``window``'s alone. The law (box, gains, dither, trust, push and hold)
        uses the estimator whose reported sigma is the smallest relative to its estimate,
        r = max(sigma_c / abs(c_hat), sigma_k / abs(k_hat)): it starts on the short one and changes
        only to one whose r is 2 times smaller (``_adaptive_kernels.SELECT_HYST``), to the long one
        only where its r <= ``select_rel`` and 10 of its ``block_time`` blocks are complete (with
        fewer its reported sigma jumps tenfold from sample to sample); after a change its estimate
        and sigmas move linearly from the one estimator's to the other's over 0.1 s (a change at
        once stepped the box, the gains and the dither gain: 1.0-1.1 F transients on fast
        samples). The reported sigma is the honest one (``block_time``): a 20 ms estimate with k
        negative or -41 +- 138 times the truth (the creeping sample's gentle start) is not taken,
        while the 5 ms one, at its compensation's floor there (sigma inf), drives the start as with
        one estimator; the 20 ms one takes over once it is determined (on the creeping sample from
        ~1-1.5 s, ending within ~10 % of c and k against c at 0.5-0.8 of the truth at 5 ms alone).
        Column ``est_window`` (between the two windows while the estimate blends). Default 0.02 s.
        Measured (README): on the 50 benchmark tissues every grip reached (49 with the 5 ms
        estimator alone), peak max 0.86 F; on the creeping test sample over 8 noise seeds 8 grips
        reached (6), peaks 0.52-0.70 F (0.52-0.83 F).
    select_rel : float
        The largest relative reported sigma (see ``long_window``) at which the law switches to the
        long-window estimator, > 0. Default 1.0 (measured on the creeping sample's 8 noise seeds:
        8 grips reached at 1.0 and 2.0, 7 at 0.5, 5 without the limit, where the 20 ms estimate is
        taken while k is still negative).
    block_time : float
        Block length of the batch-means sigma reported in ``c_std``, ``k_std``, s (> 0; several
        smoothing windows: the residuals are correlated over about one). Default 0.05 s. The
        reported sigma is the sandwich Q^-1 M Q^-1 with M the covariance of the blocks' compensated
        scores at the current estimate, plus the compensation's own uncertainty; the least-squares
        sigma (``inflation``, which the law's box keeps) put c up to 4 (5 ms) to 10 (20 ms) of its
        sigmas off on a creeping sample. With few blocks (the first ~0.6 s) it can still be too
        small: on a c/k = 2 s sample, 1 of 3 noise seeds had c > 4 sigma off at 0.3-0.6 s; from 1 s
        on over 95 % of its rows were within 2 sigma (``tests/test_adaptive_grip.py``).
    estimator : str
        The online estimator: ``'rls'`` (least squares of paper eqs 7-8 on both joints, rates and
        accelerations from a Savitzky-Golay differentiator (``window``, ``long_window``) applied causally, M
        samples late, bias-compensated for the angle noise that the derived regressors carry: the
        noise variance from the angles' fourth differences, its moments in the normal equations
        subtracted; see :mod:`microgrip._adaptive_kernels`).
    dt : float, optional
        The controller's sample time, s; it runs at the simulation's output rate, so when given it
        must be 1 / rate (a SettingError otherwise). None: 1 / rate.
    tracking_time, tau_max, u_min, guard_gain, filter_frequency
        As :class:`~microgrip.controller.SafeGrip` (anti-windup s, torque limit N m, compression
        guard m (< 0), N m/m, low-pass corner rad/s).

    Notes
    -----
    The law, at each sample, from the estimate (c_hat, k_hat) and its sigmas (those of the online
    estimator selected at that sample, see ``long_window``):

    1. **Confidence box.** k in [k_lo, k_hi] = k_hat -+ n_sigma sigma_k (clipped at 0 and at a
       rigid 1e3 N/m), c likewise. Before the first estimate the box is [0, rigid]: the worst case.
    2. **Gains.** ki = crossover |1 + j crossover tl| / |G(j crossover)| at the box's corner of the
       largest |G|, G = th4 / tau2 of the linearised gripper; kp = kp_ratio ki; the PI acts on the
       error through the creep lag 1 / (1 + s tl). The true crossover is then at most
       ``crossover`` (phase margin >= 45 deg over the box with the 300 rad/s low-pass) and rises
       to it on a soft sample as the box shrinks. Without an estimate this is the rigid sample's
       gain. **Creep lag.** A Kelvin-Voigt sample makes G ~ G0 (1 + s T) / (1 + s tau_p), T = c / k,
       tau_p << T: scheduled at the crossover alone, a PI has |L| ~ 1 from 1 / T to the crossover
       and th4 creeps to its reference with time constant ~T. The lag's pole cancels the plant's
       zero from below: tl = the box's shortest c / k (a mismatch leaves phase lead and a doublet
       of residue ~(T - tl) / (wc T^2), pole ~-1 / T), at most ``lag_max``, and short enough that the box's
       longest plant pole tau_p leaves at most 30 deg of net phase lag at the crossover; off by
       default (``lag_max`` = 0: it raises the peak on viscous samples, see ``lag_max``). Only with
       a trusted estimate (sigma_k <= confidence k_hat); it rises at most at 1 + tl / 0.2 s per
       second, falls at once; column ``creep_lag``.
    3. **Dither.** The force per unit dither torque of tone w is |H(jw)|, H = F / tau2 of the
       linearised gripper with the sample Z = k + jwc and the PI loop closed (hold delay included);
       a sum of tones peaks at most at D = sum_i a_i |H(jw_i)|, taken at the worst corner of the box.
       The gain is g = min(1, dither_share B / D), rising rate-limited, falling at once. A rigid
       sample bounds |H| by ~1 / (2 s): the unknown sample's dither is safe from the first sample.
    4. **Static reference.** F_ref <= B - g D (what the dither leaves), <= start_fraction B until
       sigma_k <= confidence k_hat, then <= k_hat u_grip; rising at most B / ref_rise per second,
       falling at once. th4_ref = -s4 F_ref / k4: jaw 4 is the force sensor (k4 th4 = s4 F at rest),
       so the static force does not depend on the estimate being right: the estimate decides how
       much of the budget the dither may take and how fast the loop may be.
    5. **Push and hold.** Once the estimate is trusted the static force stays at that cap for
       ``settle_time`` s; then the compression u* reached is held by a compression loop frozen at
       that moment, F_ref = min(k_hat u*, cap) + (c_hat / compression_time) (u* - u) (u from the
       measured angles, low-passed), never above the cap. A sample with relaxation time T under a
       force <= cap reaches at most cap / k (1 - exp(-settle_time / T)) in that time: a creeping
       sample is held at that (smaller) force and no longer creeps (its equilibrium F = k u is
       steady whatever the estimate's error); a fast one has reached cap / k and stays at the cap.

    So the predicted peak |F| is F_ref + g D <= B = (1 - margin) F, at the upper corner of the box;
    ``force_bound`` records it. The guard ``u_min`` stays the hard limit on compression.
    """

    force_max: float
    margin: float = 0.1
    dither: Signal = field(default_factory=_default_dither)
    dither_share: float = 0.3
    u_grip: float = 20e-6
    crossover: float = 20.0
    kp_ratio: float = 5e-4
    ki_max: float = 5e-2
    ref_rise: float = 0.3
    dither_rise: float = 0.3
    start_fraction: float = 0.3
    confidence: float = 0.2
    n_sigma: float = 2.0
    lam: float = 1.0
    residual_time: float = 0.1
    warmup: float = 0.02
    inflation: float = 2.0
    box_floor: float = 0.1
    settle_time: float = 1.0
    compression_time: float = 0.15
    lag_max: float = 0.0
    window: float = 0.005
    long_window: float | None = 0.02
    select_rel: float = 1.0
    block_time: float = 0.05
    estimator: str = "rls"
    dt: float | None = None
    tracking_time: float = 0.01
    tau_max: float = 1e-8
    u_min: float = -30e-6
    guard_gain: float = 5e-3
    filter_frequency: float = 300.0

    def __post_init__(self) -> None:
        o = "AdaptiveGrip"
        number(f"{o}.force_max", self.force_max, positive=True, unit="N")
        number(f"{o}.margin", self.margin, lo=0.0, hi=1.0, hi_open=True)
        number(f"{o}.dither_share", self.dither_share, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        for name, unit in (("u_grip", "m"), ("crossover", "rad/s"), ("ki_max", "N m/(rad s)"),
                           ("ref_rise", "s"), ("dither_rise", "s"), ("n_sigma", ""), ("confidence", ""),
                           ("residual_time", "s"), ("warmup", "s"), ("window", "s"), ("block_time", "s"),
                           ("select_rel", ""),
                           ("compression_time", "s"), ("inflation", ""), ("tracking_time", "s"),
                           ("tau_max", "N m"), ("guard_gain", "N m/m"), ("filter_frequency", "rad/s")):
            number(f"{o}.{name}", getattr(self, name), positive=True, unit=unit)
        number(f"{o}.kp_ratio", self.kp_ratio, nonneg=True, unit="s")
        number(f"{o}.start_fraction", self.start_fraction, lo=0.0, hi=1.0, lo_open=True)
        number(f"{o}.box_floor", self.box_floor, nonneg=True)
        number(f"{o}.settle_time", self.settle_time, nonneg=True, unit="s")
        number(f"{o}.lag_max", self.lag_max, nonneg=True, unit="s")
        number(f"{o}.lam", self.lam, lo=0.0, hi=1.0, lo_open=True)
        number(f"{o}.u_min", self.u_min, hi=0.0, hi_open=True, unit="m")
        if self.u_grip >= -self.u_min:
            raise SettingError(f"{o}.u_grip ({self.u_grip:g} m) must be below the compression guard's |u_min| "
                               f"({-self.u_min:g} m)")
        choice(f"{o}.estimator", self.estimator, ESTIMATORS)
        if self.dt is not None:
            number(f"{o}.dt", self.dt, positive=True, unit="s")
        if self.long_window is not None:
            number(f"{o}.long_window", self.long_window, positive=True, unit="s")
            if not self.long_window > self.window:
                raise SettingError(f"{o}.long_window ({self.long_window:g} s) must be longer than window "
                                   f"({self.window:g} s), or None for one estimator")
        if not isinstance(self.dither, Signal):
            raise SettingError(f"{o}.dither must be a Signal (Sine or Multisine), got {self.dither!r}")
        dither_tones(self.dither)

    @property
    def windows(self) -> tuple[float, ...]:
        """The smoothing windows of the online estimators the loop runs, s (``window`` first)."""
        return (self.window,) if self.long_window is None else (self.window, self.long_window)

    @property
    def budget(self) -> float:
        """B = (1 - margin) force_max, N: what the law gives out."""
        return (1.0 - self.margin) * self.force_max

    def safe_grip(self, th4_ref: float = -5e-6) -> SafeGrip:
        """The digital SafeGrip with this controller's limits at ``th4_ref`` (for :func:`grip_status`)."""
        return SafeGrip(th4_ref=th4_ref, tracking_time=self.tracking_time, tau_max=self.tau_max, u_min=self.u_min,
                        guard_gain=self.guard_gain, filter_frequency=self.filter_frequency, discrete=True)

    def as_array(self) -> np.ndarray:
        """Packed settings for the compiled loop (order: ``_adaptive_kernels.AP_*``)."""
        return np.array([self.force_max, 1.0 - self.margin, self.dither_share, self.u_grip, self.crossover,
                         self.kp_ratio, self.ref_rise, self.dither_rise, self.start_fraction, self.confidence,
                         self.lam, 0.0, self.ki_max, self.n_sigma, self.residual_time, self.warmup,
                         self.inflation, self.box_floor, self.settle_time, self.compression_time, self.lag_max,
                         self.block_time, self.select_rel])

    def check_dt(self, dt: float) -> float:
        """The sample time the loop runs at, ``dt`` = 1 / rate (s), if it fits these settings."""
        if self.dt is not None and not math.isclose(self.dt, dt, rel_tol=1e-9, abs_tol=0.0):
            raise SettingError(f"AdaptiveGrip.dt = {self.dt:g} s does not match the record's sample time {dt:g} s "
                               f"(rate {1.0 / dt:g} Hz): the controller runs at the output rate; drop dt or set the "
                               f"rate to {1.0 / self.dt:g} Hz")
        return check_sample_time(self.safe_grip(), dt)


def dither_tones(sig: Signal) -> tuple[np.ndarray, np.ndarray]:
    """(amplitudes N m, frequencies Hz) of a sum-of-sines dither; a SettingError for any other signal."""
    kind, p = sig.spec()
    if kind != KIND_SINES or len(p) < 3 or p[0] != 0.0 or p[1] != 0.0 or int(p[2]) != (len(p) - 3) // 3:
        raise SettingError(f"AdaptiveGrip.dither must be a sum of sines without offset or start time (Sine, "
                           f"Multisine), so that its force can be predicted; got {sig!r}")
    nt = int(p[2])
    return np.array(p[3:3 + nt], float), np.array(p[3 + nt:3 + 2 * nt], float)


def _kernels(dt: float, window: float = 0.005) -> np.ndarray:
    """(3, 2 M + 1): the causal smoothing, rate and acceleration weights of the Savitzky-Golay
    differentiator of ``window`` s (:meth:`~microgrip.regressors.Differentiator.centre`, by linearity)."""
    from .regressors import Differentiator

    diff = Differentiator(window_s=window)
    m = diff.margin(dt)
    kern = diff.centre_kernels(dt)
    out = np.empty((3, 2 * m + 1))
    for i in range(2 * m + 1):
        e = np.zeros((2 * m + 1, 1))
        e[i, 0] = 1.0
        s, r, a = diff.centre(e, kern)
        out[:, i] = (s[0], r[0], a[0])
    return out


def _kernel_module():
    from . import _adaptive_kernels

    return _adaptive_kernels


def simulate_adaptive(tissue: TissueModel | TissueSchedule, ctrl: AdaptiveGrip, *, gripper: GripperParams | None,
                      duration: float, rate: float, engine: str, noise, rate_sensor: bool, initial_state,
                      rtol, substeps, progress: bool) -> pd.DataFrame:
    """:func:`microgrip.simulate.simulate` under an :class:`AdaptiveGrip` (call that, not this)."""
    from . import simulate as sim
    from .dynamics import discrete_substeps
    from .integrate import STATUS_OK, default_scale, make_workspace
    from .layout import N_JAW
    from .measure import Noise, unit_draws
    from .validation import integer

    if engine != "fast":
        raise SettingError(f"simulate: the adaptive grip runs in the fast engine only (its online estimator is "
                           f"compiled into the loop), got engine={engine!r}")
    if rtol is not None:
        raise SettingError("simulate: rtol sets the continuous engines; the adaptive grip is digital (substeps)")
    proxy = ctrl.safe_grip()
    schedule = sim._validate(duration, rate, engine, 1e-9, proxy, tissue)
    cls = type(schedule.tissues[0])
    g = gripper or GripperParams()
    if noise is not None and not isinstance(noise, Noise):
        raise ParameterError(f"simulate: noise must be a Noise or None, got {noise!r}")
    dt = ctrl.check_dt(1.0 / rate)
    nsub = discrete_substeps(dt, g) if substeps is None else integer("simulate: substeps", substeps, lo=1, hi=100_000)
    nx = N_JAW + cls.n_extra
    scale = sim.state_scale(schedule, g)
    x = np.zeros(len(scale))
    if initial_state is not None:
        x0 = np.asarray(initial_state, float).ravel()
        if x0.ndim != 1 or x0.shape[0] not in {N_JAW, nx} or not np.isfinite(x0).all():
            raise ParameterError("simulate: initial_state must be 4 finite numbers (theta2, theta4, rates)")
        x[:len(x0)] = x0
    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    wins = np.array(ctrl.windows, float)
    kerns = [_kernels(dt, w) for w in wins]
    nks = np.array([kr.shape[1] for kr in kerns], np.int64)
    kern = np.zeros((len(kerns), 3, int(nks.max())))
    kd = np.empty((len(kerns), 6))
    for e, kr in enumerate(kerns):
        kern[e, :, :kr.shape[1]] = kr
        kd[e] = (kr[0] @ kr[0], kr[1] @ kr[1], kr[2] @ kr[2], kr[0] @ kr[1], kr[0] @ kr[2], kr[1] @ kr[2])
    if n <= kern.shape[2] + 2:
        raise SettingError(f"simulate: the adaptive grip's estimator needs more than {kern.shape[2] + 2} samples "
                           f"(its smoothing window); got {n}: lengthen the duration")
    gp = g.as_array()
    P = np.array([tis.as_array() for tis in schedule.tissues])
    SC = np.array([default_scale(cls.model_id, p, gp) for p in P])
    amp, freq = dither_tones(ctrl.dither)
    cp = proxy.as_array()
    fz = filter_zoh(ctrl.filter_frequency, dt)
    exc = ctrl.dither(t)
    K = _kernel_module()

    def run(angle_noise):
        x_out = np.empty((n, nx))
        c_out = np.empty((n, 4))
        tau = np.empty(n)
        a_out = np.empty((n, K.N_A))
        ws = make_workspace(nx, P.shape[1])
        st, k = K.adaptive_grip_loop(np.ascontiguousarray(x[:nx]), np.ascontiguousarray(x[nx:]), t, dt, nsub,
                                     cls.model_id, P, SC, np.asarray(schedule.times, float), gp, cp, fz,
                                     ctrl.as_array(), exc, amp, freq, kern, kd, nks, wins,
                                     np.ascontiguousarray(angle_noise),
                                     x_out, c_out, tau, a_out, ws)
        if st != STATUS_OK:
            raise SolverError(f"simulate: the adaptive loop's zero-order-hold step failed on the interval from "
                              f"t = {t[k]:.6g} s (status {st}); try substeps={2 * nsub}")
        return np.column_stack([x_out, c_out[:, :3]]), tau, c_out[:, 3], a_out

    angle_noise = np.zeros((n, 2))
    channels = [] if noise is None else [c for c in ("theta2", "theta4") if getattr(noise, c) is not None]
    if channels:
        draws = unit_draws(noise, n)
        pilot = None
        if any(getattr(noise, c).snr_db is not None for c in channels):
            pilot = run(angle_noise)[0]  # the SNR's reference: the same loop without noise
        for j, c in enumerate(("theta2", "theta4")):
            spec = getattr(noise, c)
            if spec is not None:
                sd = spec.sigma if spec.sigma is not None else spec.std(pilot[:, j])
                angle_noise[:, j] = sd * draws[c]
    states, tau2, raw, a_out = run(angle_noise)
    if not np.isfinite(states).all():
        raise SolverError("simulate: the adaptive loop produced non-finite states" + sim._SOLVER_HINT)
    measured = states[:, :2] + angle_noise
    torque_noise = None
    if noise is not None and (noise.tau2 is not None or noise.tau4 is not None):
        torque_noise = Noise(tau2=noise.tau2, tau4=noise.tau4, seed=noise.seed)
    final_ref = float(a_out[-1, K.A_TH4REF])
    status_ctrl = ctrl.safe_grip(final_ref if final_ref < 0.0 else -1e-30)
    df = sim._table(t, states, status_ctrl, g, schedule, cls, 1, status_ctrl.reference, ctrl.dither, engine,
                    torque_noise, bool(rate_sensor), digital={"tau2": tau2, "raw": raw, "theta": measured})
    for j, name in enumerate(ADAPTIVE_COLUMNS):
        df[name] = a_out[:, j]
    df.attrs["controller"] = "AdaptiveGrip"
    df.attrs["force_max"] = ctrl.force_max
    # the grip judged without the dither (on purpose) in the torque, on the final reference
    status = dithered_grip_status(status_ctrl, t, states[:, 1], raw - a_out[:, K.A_GAIN] * exc,
                                  df["u_true"].to_numpy(), float(np.min(freq)))
    status["force_ratio"] = float(np.max(np.abs(df["force_true"].to_numpy())) / ctrl.force_max)
    status["force_ref"] = float(a_out[-1, K.A_FREF])
    df.attrs["grip"] = status
    return df


def dithered_grip_status(ctrl: SafeGrip, t: np.ndarray, theta4: np.ndarray, tau_raw: np.ndarray, u: np.ndarray,
                         f_min: float | None = None, tones=None) -> dict:
    """:func:`~microgrip.controller.grip_status` over a final window whose halves each span a whole
    period of the dither's lowest tone ``f_min`` (Hz; at least the default tenth of the run): the
    torque drift it judges is then the controller's, not a slow tone's half-period. Pass the torque
    without the dither where it is known (the adaptive grip's table). With the dither's ``tones``
    (Hz) the window spans one period of the lowest (at most half the run) and the tones are fitted
    out (see ``grip_status``): a record too short for two periods in its final half is judged too."""
    span = float(t[-1] - t[0])
    window = 0.1
    if tones is not None and len(tones):
        f_min = float(np.min(tones))
        if f_min > 0 and span > 0:
            window = min(0.5, max(window, 1.0 / (f_min * span)))
        return grip_status(ctrl, t, theta4, tau_raw, u, window=window, tones=tones)
    if f_min is not None and f_min > 0 and span > 0:
        window = min(0.5, max(window, 2.0 / (f_min * span)))
    return grip_status(ctrl, t, theta4, tau_raw, u, window=window)
