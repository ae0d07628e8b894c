"""Augmented-state Kalman filters: the jaws' state and the sample's log parameters estimated together.

Both filters run on the state ``x = (theta2, theta4, theta2_dot, theta4_dot[, F_m], log p)``: the
jaw state (plus the tissue model's extra state, Zener's Maxwell force) and the logarithms of the
tissue parameters (``param_names`` of the model: Kelvin-Voigt c, k; Hunt-Crossley k, b, n;
Zener k_e, k_m, c_m). Only the two angles are measured, the torques are known inputs (paper eqs
1-2, ``/work/shared/reference/model.md``). :class:`AugmentedEKF` (``"ekf"``) linearises the discrete
step with its exact Jacobian, :class:`AugmentedUKF` (``"ukf"``) propagates Merwe scaled sigma points.

Prediction: the shared compiled Radau IIA step of :mod:`microgrip.integrate` (order 5, L-stable:
paper case 2 has ``h lambda ~ -300`` at 10 kHz), torque between samples by the record's hold
(``zoh | linear | cubic``, :func:`microgrip.integrate.torque_poly`, the output-error fit's), the
EKF's transition matrix the exact derivative of the converged step. A step whose Newton iteration
fails is retried with 4 and 16 times the substeps before the filter gives up.

Scaling (why): angles are ~1e-6..1e-3 rad, rates ~1 rad/s, c spans 1e-11..1e-2 N s/m. The filters
work on ``theta_i / sigma_i`` and ``theta_i_dot / (sigma_i omega_i)`` (sigma_i the angle noise,
omega_i the jaw's natural frequency: the measurement noise is the identity, the jaw covariances
O(1)) and on log p (positive by construction; one prior std covers decades).

Defaults come from the record (no tuning): ``sigma_theta``, ``hold`` from the run's
:class:`~microgrip.calibrate.Calibration`, ``substeps`` from :func:`estimators.oe.oe_substeps`
(the output-error fit's step), the torque between samples from the record's band-limited
reconstruction in an offline run (``Context.smooth_torque``, :mod:`microgrip.reconstruct`),
and the initial estimate from the calibration's first estimate (``initial``, ``initial_cov``,
``initial_state``: the output-error fit of the record that :func:`estimators.calibration.calibrate`
makes), its covariance inflated ``prior_inflation`` times; a calibration without one (the noise
floor only) falls back to an output-error fit on the first ``init_window`` seconds
(:func:`estimators.oe.fit_output_error`): see ``_start_from_calibration`` and ``_initial_prior``.

State and speed: the filters own their state as plain arrays and run compiled
(numba, :mod:`estimators._augmented_kernels`): ``run_batch`` is one compiled call over the
record, ``update`` one compiled call per sample (the same kernel: the two agree to round-off).
filterpy is the reference implementation of the formulas: ``tests/test_augmented_filterpy.py``
drives ``filterpy.kalman.ExtendedKalmanFilter`` / ``UnscentedKalmanFilter`` with the same fx, hx,
F, Q, R and checks that both agree.

State as a vector: :meth:`_Augmented.state_layout` writes the run's mutable state into a flat
float vector of fixed length and back (:func:`estimators.iosystem`'s blocks keep it as
python-control's state): the update after a ``load`` is that of the run the vector came from.

Innovations: ``residual`` is the last innovation (rad); :attr:`_Augmented.innovation_cov` its
covariance S (rad^2); :attr:`_Augmented.innovations` the last ``run_batch``'s (n, 2) innovations,
(n, 2, 2) S and (n, 2) normalised innovations (S^-1/2 times the innovation, ~N(0, I) when the
filter is consistent), the input of a change detector.
"""

from __future__ import annotations

import math
from typing import ClassVar, NamedTuple

import numpy as np

from microgrip.calibrate import HOLDS
from microgrip.errors import DivergedError, EstimationError, InputError, SettingError
from microgrip.integrate import HOLD_IDS, default_scale, simulate_record, torque_poly
from microgrip.layout import N_JAW
from microgrip.params import GripperParams
from microgrip.reconstruct import causal_cubic_error
from microgrip.records import MAX_SAMPLES, angle_limit
from microgrip.tissue import MODELS, model_class
from microgrip.validation import choice, integer, number, pair, show

from . import _augmented_kernels as _K
from .base import Context, StateEstimator, register
from .oe import oe_substeps

__all__ = ["AugmentedEKF", "AugmentedUKF", "Innovations", "radau_step", "DIVERGENCE_BOX", "LOG_STD_MAX"]

#: Cap of the prior std of a log parameter (dimensionless): e**(2 * 4) ~ 3e3 either way.
LOG_STD_MAX = 4.0
#: Prior median of each model's parameters when nothing else is known (SI): the geometric middle
#: of the plausible range (Kelvin-Voigt: of the paper's cases, c 8.4e-11..8.4e-3, k 2.5e-6..2.5e-3).
BROAD_W0 = {"kelvin-voigt": (1e-6, 1e-4), "hunt-crossley": (10.0, 1e5, 1.5), "zener": (1e-4, 1e-4, 1e-6)}
#: A log parameter outside [lo, hi] (SI) is a divergence: the output-error fit's bounds
#: (estimators.oe.LOG_BOUNDS) widened by two decades either way.
DIVERGENCE_BOX = {
    "kelvin-voigt": {"c": (1e-17, 1e2), "k": (1e-12, 1e5)},
    "hunt-crossley": {"k": (1e-14, 1e17), "b": (1e-17, 1e22), "n": (1e-2, 2.5e2)},
    "zener": {"k_e": (1e-12, 1e5), "k_m": (1e-12, 1e5), "c_m": (1e-17, 1e2)},
}
#: Angles beyond this many times :func:`microgrip.records.angle_limit` (0.1 rad) are a divergence.
ANGLE_FACTOR = 10.0
#: The noise floor, relative to the angles' RMS (see :meth:`_Augmented._sigma`).
SIGMA_FLOOR = 1e-9
#: Default unmodelled torque, relative to the torques' RMS: the integrator's own error.
TORQUE_REL = 1e-6
#: A log parameter that the window determines worse than this (std, dimensionless: the estimate
#: is less than 3 of its stds from zero) is started at the low end of its typical range, with the
#: broad prior's std (see ``_initial_prior``).
UNDETERMINED = 1.0 / 3.0
#: The low end of each parameter's typical range between micro-jaws (SI): Kelvin-Voigt c and k as
#: the issue's grid (c 1e-11..1e-2 N s/m, k 1e-6..1e-2 N/m; the paper's cases lie inside).
TYPICAL_LOW = {"kelvin-voigt": {"c": 1e-11, "k": 1e-6}, "hunt-crossley": {"k": 1e-2, "b": 1.0, "n": 1.0},
               "zener": {"k_e": 1e-6, "k_m": 1e-6, "c_m": 1e-11}}


class _FirstEstimate(NamedTuple):
    """The calibration's first estimate, as the filter keeps it (SI)."""

    initial: tuple[float, ...]
    initial_cov: np.ndarray | None
    initial_state: tuple[float, ...] | None
    how: str


class Innovations(NamedTuple):
    """Innovations of a run, one row per sample (NaN before the filter started).

    ``innovation`` (n, 2) rad: measured minus predicted angles; ``S`` (n, 2, 2) rad^2 their
    predicted covariance; ``normalised`` (n, 2): ``L^-1 innovation`` with ``S = L L^T`` (lower
    Cholesky factor), white and ~N(0, I) when the filter's model and noise levels are right.
    """

    innovation: np.ndarray
    S: np.ndarray
    normalised: np.ndarray


def _normalise(e: np.ndarray, S: np.ndarray) -> np.ndarray:
    """L^-1 e per row, S = L L^T (2 x 2, closed form)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        l00 = np.sqrt(S[..., 0, 0])
        l10 = S[..., 1, 0] / l00
        l11 = np.sqrt(S[..., 1, 1] - l10 ** 2)
        n0 = e[..., 0] / l00
        n1 = (e[..., 1] - l10 * n0) / l11
    return np.stack([n0, n1], axis=-1)


def _vector(name: str, value, n: int) -> np.ndarray:
    """A fresh float array of ``n`` finite numbers (the caller's array is never kept)."""
    try:
        arr = np.array(value, dtype=float).ravel()
    except (TypeError, ValueError):
        arr = None
    # math.isfinite per element: cheaper than numpy's reduction for n = 2, once per sample
    if arr is None or arr.shape != (n,) or not all(math.isfinite(v) for v in arr.tolist()):
        raise SettingError(f"{name} must hold {n} finite numbers, got {show(value)}")
    return arr


def _per_param(name: str, value, n: int, what: str, **bounds) -> tuple[tuple[float, ...] | float, np.ndarray]:
    """One number (for every parameter) or one per parameter: (as stored, as an (n,) array)."""
    if isinstance(value, (tuple, list, np.ndarray)):
        vals = tuple(number(name, v, **bounds) for v in np.asarray(value, dtype=object).ravel())
        if len(vals) != n:
            raise SettingError(f"{name} must be one number or {n} ({what}), got {show(value)}")
        return vals, np.array(vals)
    v = number(name, value, **bounds)
    return v, np.full(n, v)


# ---------------------------------------------------------------------------------------------
# One run: configuration and state (plain arrays: picklable, copied by clone's deepcopy)
# ---------------------------------------------------------------------------------------------
class _Run:
    """Everything one run of a filter needs: the resolved settings, the state, the history."""

    def __init__(self, kind: int, model: str, gripper: GripperParams, dt: float, sigma, hold: str,
                 nsub: int, qa: np.ndarray, qw: np.ndarray, gate: float, trust: float, weights, n_window: int):
        cls = model_class(model)
        self.kind = kind
        self.model = model
        self.model_id = cls.model_id
        self.nx = N_JAW + cls.n_extra
        self.np = len(cls.param_names)
        self.n = self.nx + self.np
        self.gripper = gripper
        self.gp = gripper.as_array()
        self.dt = dt
        self.sigma = None if sigma is None else np.asarray(sigma, float)
        self.hold = hold
        self.hold_id = HOLD_IDS[hold]
        self.nsub = int(nsub)
        self.qa = qa
        self.qw = qw
        self.gi = np.array([1.0 / gripper.I2 ** 2, 1.0 / gripper.I4 ** 2])
        self.gate = gate
        self.trust = trust
        self.points = weights             # _K.SigmaPoints (the EKF: a dummy)
        box = DIVERGENCE_BOX[model]
        self.lo = np.log([box[p][0] for p in cls.param_names])
        self.hi = np.log([box[p][1] for p in cls.param_names])
        self.n_window = n_window
        self.n_points = max(len(weights.wm), len(weights.wm2))  # rows of the sigma-point work arrays
        self.smooth = None               # the record's band-limited torque cubics (offline runs)
        # state
        self.started = False
        self.x = None
        self.P = None
        self.sc = None
        self.ang_max = None
        self.work = None
        self.k = 0                       # samples absorbed
        self.hist_t = np.empty(0)        # the last <= 4 samples (torque polynomial and hold error)
        self.hist_tau = np.empty((0, 2))
        self.nbuf = 0                    # samples waiting for the initial window fit: the first nbuf rows
        self.buf_t = np.zeros(n_window)
        self.buf_theta = np.zeros((n_window, 2))
        self.buf_tau = np.zeros((n_window, 2))
        self.prior_w = None              # the read-outs emitted before the filter starts
        self.prior_cov = None
        self.last = (np.full(self.np, np.nan), np.full((self.np, self.np), np.nan), np.full(2, np.nan),
                     np.full((2, 2), np.nan))
        self.initialisation: dict = {}
        self.restarts = 0                # re-starts after a detected change (reopen)

    def scale(self, sigma: np.ndarray, p: np.ndarray) -> None:
        """Fix the state scales (sigma and the jaw frequencies; Zener's F_m from k_m)."""
        sc = default_scale(self.model_id, p, self.gp, angle=1.0)
        sc[:2] = sigma
        sc[2] *= sigma[0]
        sc[3] *= sigma[1]
        if self.nx > N_JAW:
            sc[4:] *= float(np.min(sigma))
        self.sc = sc
        lim = ANGLE_FACTOR * angle_limit(self.gripper)
        self.ang_max = lim / sc[:2]

    def default_torque_noise(self, tau: np.ndarray) -> None:
        """Unless given: process noise of TORQUE_REL times the torques' RMS (both jaws), or with the
        causal cubic hold, what it gets wrong about a smooth torque if more
        (:func:`microgrip.reconstruct.causal_cubic_error`: ~2e-3 of the torque at 2 kHz, where
        without it the filters' c was 4-15 of its sigma off); with the record's band-limited
        torque (``smooth``, offline) the cubics' misfit to it instead (~1e-5 of the torque)."""
        if self.qa is None:
            rms = float(np.sqrt(np.mean(np.square(tau)))) if tau.size else 0.0
            tn = np.full(2, max(TORQUE_REL * rms, 1e-30))
            if self.smooth is not None:
                tn = np.maximum(tn, self.smooth.error)
            elif self.hold == "cubic":
                tn = np.maximum(tn, causal_cubic_error(tau))
            self.qa = (tn / np.array([self.gripper.I2, self.gripper.I4])) ** 2

    def start(self, x0: np.ndarray, P0: np.ndarray) -> None:
        self.x = np.array(x0, float)
        self.P = np.array(P0, float)
        self.work = _K.make_work(self.nx, self.np, self.n_points)
        self.started = True


#: No torque cubics (an online run): every interval's torque is the hold's.
_NO_CUBICS = np.zeros((0, 4, 2))


def _diverged(name: str, run: _Run, status: int, t: float, x: np.ndarray) -> DivergedError:
    names = model_class(run.model).param_names
    with np.errstate(over="ignore", invalid="ignore"):
        params = ", ".join(f"{p} = {v:.3g}" for p, v in zip(names, np.exp(x[run.nx:]), strict=True))
    hint = {
        _K.ST_STEP: f"raise substeps (now {run.nsub}), check the torque units (N m)",
        _K.ST_RANGE: "check sigma_theta and the torque hold, or give w0 near the sample's values",
        _K.ST_JAW: "check the angle and torque units (rad, N m) and the gripper constants",
    }.get(status, "check sigma_theta, the torque hold and the units (rad, N m)")
    return DivergedError(f"{name} diverged at t = {t:.6g} s: {_K.STATUS_TEXT.get(status, status)} ({params}); "
                         f"try: {hint}")


# ---------------------------------------------------------------------------------------------
# The estimators
# ---------------------------------------------------------------------------------------------
_COMMON_DOC = """
    Parameters
    ----------
    model : {'kelvin-voigt', 'hunt-crossley', 'zener'}
        Tissue model; ``param_names`` follow it. Default Kelvin-Voigt (c N s/m, k N/m).
    sigma_theta : float or (float, float), optional
        Std of the white noise on theta2, theta4, rad. Default: the calibration's (maximum
        likelihood), floored at 1e-9 of the angles' RMS (noise-free records, see ``_sigma``).
    hold : {'zoh', 'linear', 'cubic'}, optional
        Torque between samples (as the output-error fit's, :func:`microgrip.integrate.torque_poly`).
        Default: the calibration's.
    substeps : int, optional
        Radau steps per sample interval. Default the output-error fit's,
        :func:`estimators.oe.oe_substeps` (2 at 10 kHz, 10 at 2 kHz): at the integrator's
        coarser default (1, 5) Radau IIA's numerical damping of the lightly damped jaw modes
        reads as missing tissue damping, and on samples with c near 1e-9 N s/m the filters' c
        was 1-2 of its sigma low at 60 dB.
    w0 : tuple of float, optional
        Prior median of the tissue parameters (SI, in ``param_names`` order). Given, the filter
        starts from it at the first sample (jaws at rest at the first angles); by default it starts
        from the calibration's first estimate (``Calibration.initial``, ``initial_cov``,
        ``initial_state``), or, without one, from an output-error fit on the first ``init_window`` s.
    log_std0 : float or tuple of float, optional
        Prior std of each log parameter (dimensionless). Default: with ``w0``, 4.0 (every paper case
        within ~2.5 sigma of the default median); else the inflated window-fit covariance.
    init_window : float
        Length of the initial window, s (default 0.1): its angles set the noise floor and its torques
        the default torque noise (and, without a first estimate in the calibration, it is fitted).
        Until its last sample the filter emits its prior (the calibration's estimate, else broad).
    prior_inflation : float
        Factor on the window fit's covariance (state and log parameters) in the prior. Default 100:
        the filter processes the window again, so its data are used twice, once at 1/100 of their
        weight: at most 1 % more information than the data hold (0.5 % on a std), and 2.5 % of
        that on a 4 s record.
    torque_noise : float or (float, float), optional
        Std of an unmodelled torque on jaw 2 / jaw 4, N m, white, averaged over one sample: process
        noise on the jaw states for the integrator's own error. Default: 1e-6 of the torques' RMS
        over the initial window (the Radau step's local error is ~1e-6 of the signal at one step
        per sample at 10 kHz, ~2e-16 N m on the paper's records).
    param_walk : float or tuple of float
        Random-walk intensity of each log parameter, 1/sqrt(s). 0 (default) for a constant
        sample; e.g. 0.1 to track a change within seconds, at the price of a noisier estimate.
    rate_std0 : float
        Prior std of the jaw rates (rad/s) when starting from ``w0`` (jaws at rest). Default 1.0.
    outlier_gate : float or None
        A normalised innovation beyond it (``sqrt(y^T S^-1 y)``; 5.0 by default, exceeded by chance
        once in ~3e5 samples) is taken for an unmodelled torque (a torque jump that the hold smears,
        a kink of the force): that sample's jaw covariance gets the process noise of the smallest
        extra torque that brings the innovation to the gate, so the jaw state absorbs it rather
        than the tissue parameters. :attr:`outliers` counts such samples. None: off.
"""


class _Augmented(StateEstimator):
    """Shared settings, initialisation, state handling and read-outs of the two filters."""

    _kind: ClassVar[int] = _K.EKF

    def __init__(self, *, model: str = "kelvin-voigt", sigma_theta: float | tuple[float, float] | None = None,
                 hold: str | None = None, substeps: int | None = None, w0: tuple[float, ...] | None = None,
                 log_std0: float | tuple[float, ...] | None = None, init_window: float = 0.1,
                 prior_inflation: float = 100.0, torque_noise: float | tuple[float, float] | None = None,
                 param_walk: float | tuple[float, ...] = 0.0, rate_std0: float = 1.0,
                 outlier_gate: float | None = 5.0) -> None:
        owner = type(self).__name__
        choice(f"{owner}.model", model, tuple(MODELS))
        names = model_class(model).param_names
        n_p = len(names)
        if sigma_theta is not None:
            sigma_theta = pair(f"{owner}.sigma_theta", sigma_theta, "rad, jaw 2 and jaw 4", positive=True)
        if hold is not None:
            choice(f"{owner}.hold", hold, HOLDS)
        if substeps is not None:
            substeps = integer(f"{owner}.substeps", substeps, lo=1, hi=1000)
        if w0 is not None:
            if not isinstance(w0, (tuple, list, np.ndarray)) or len(w0) != n_p:
                raise SettingError(f"{owner}.w0 must hold {n_p} values ({', '.join(names)}, SI), got {show(w0)}")
            w0 = tuple(number(f"{owner}.w0", v, positive=True) for v in w0)
            model_class(model).from_array(w0)  # within the model's limits
        if log_std0 is not None:
            log_std0, _ = _per_param(f"{owner}.log_std0", log_std0, n_p, ", ".join(names), positive=True)
        init_window = number(f"{owner}.init_window", init_window, positive=True, unit="s")
        prior_inflation = number(f"{owner}.prior_inflation", prior_inflation, lo=1.0)
        if isinstance(torque_noise, (tuple, list, np.ndarray)):
            torque_noise = pair(f"{owner}.torque_noise", torque_noise, "N m, jaw 2 and jaw 4", nonneg=True)
        elif torque_noise is not None:
            torque_noise = number(f"{owner}.torque_noise", torque_noise, nonneg=True, unit="N m")
        param_walk, _ = _per_param(f"{owner}.param_walk", param_walk, n_p, f"1/sqrt(s), {', '.join(names)}",
                                   nonneg=True)
        rate_std0 = number(f"{owner}.rate_std0", rate_std0, positive=True, unit="rad/s")
        if outlier_gate is not None:
            outlier_gate = number(f"{owner}.outlier_gate", outlier_gate, lo=1.0)
        self._settings = {"model": model, "sigma_theta": sigma_theta, "hold": hold, "substeps": substeps, "w0": w0,
                          "log_std0": log_std0, "init_window": init_window, "prior_inflation": prior_inflation,
                          "torque_noise": torque_noise, "param_walk": param_walk, "rate_std0": rate_std0,
                          "outlier_gate": outlier_gate}
        self._run: _Run | None = None
        self._innovations: Innovations | None = None

    @property
    def param_names(self) -> tuple[str, ...]:
        return model_class(self._settings["model"]).param_names

    # -- settings that depend on the filter ---------------------------------------------------
    def _trust(self) -> float:
        return math.inf

    def _weights(self, n: int) -> _K.SigmaPoints:
        """The sigma points (``_K.SigmaPoints``); the EKF has none (a dummy)."""
        one = np.zeros(1)
        return _K.SigmaPoints(one, one, np.zeros((1, n)), one, one, np.zeros((1, n)), 0.0)

    # -- reset --------------------------------------------------------------------------------
    def reset(self, context: Context) -> None:
        owner = type(self).__name__
        if not isinstance(context, Context):
            raise SettingError(f"{owner}.reset needs an estimators.Context, got {show(context)}")
        s = self._settings
        sigma = s["sigma_theta"]
        if sigma is None:
            sigma = context.need_calibration(owner, "sigma_theta").sigma_theta
        hold = s["hold"]
        if hold is None:
            hold = context.need_calibration(owner, "hold").hold
        g = context.gripper
        nsub = s["substeps"] if s["substeps"] is not None else oe_substeps(context.dt, g)
        qa = None
        if s["torque_noise"] is not None:
            tn = np.broadcast_to(np.asarray(s["torque_noise"], float), (2,))
            qa = (tn / np.array([g.I2, g.I4])) ** 2
        n_p = len(self.param_names)
        qw = np.broadcast_to(np.asarray(s["param_walk"], float), (n_p,)) ** 2
        if s["init_window"] / context.dt > MAX_SAMPLES:  # its buffer is allocated here (1e300 s: numpy's error)
            raise SettingError(f"{owner}.init_window = {s['init_window']:g} s is {s['init_window'] / context.dt:.3g} "
                               f"samples at dt = {context.dt:g} s, more than any record holds ({MAX_SAMPLES - 1:.0e}): "
                               "give the seconds of data the filter starts from (default 0.1)")
        n_window = max(int(round(s["init_window"] / context.dt)), 4 * (N_JAW + n_p + 1), 10)
        nx = N_JAW + model_class(s["model"]).n_extra
        gate = math.inf if s["outlier_gate"] is None else float(s["outlier_gate"])
        run = _Run(self._kind, s["model"], g, float(context.dt), sigma, hold, nsub, qa, np.array(qw, float), gate,
                   self._trust(), self._weights(nx + n_p), n_window)
        if hold == "cubic" and context.smooth_torque is not None and context.smooth_torque.n > 1:
            run.smooth = context.smooth_torque
        broad_w = np.array(s["w0"] if s["w0"] is not None else BROAD_W0[s["model"]], float)
        broad_std = np.broadcast_to(np.asarray(s["log_std0"] if s["log_std0"] is not None else LOG_STD_MAX, float),
                                    (n_p,))
        run.prior_V = np.diag(broad_std ** 2)
        run.prior_w, run.prior_cov = self._lognormal(np.log(broad_w), run.prior_V)
        run.last = (run.prior_w.copy(), run.prior_cov.copy(), np.full(2, np.nan), np.full((2, 2), np.nan))
        self._run = run
        self._innovations = None
        self._calibration = None
        self._theta0 = np.array(context.theta0, float)
        if s["w0"] is not None:
            self._start_from_w0(np.array(context.theta0, float), broad_w, broad_std, None)
        elif self._usable_initial(context.calibration):
            # started from the calibration at the first window's end (its noise floor and torque
            # level set the scales and the process noise, as for the window fit); its prior meanwhile
            cal = context.calibration  # (a Calibration's ``how`` is a mapping proxy: not picklable)
            self._calibration = _FirstEstimate(cal.initial, None if cal.initial_cov is None else
                                               np.array(cal.initial_cov), cal.initial_state,
                                               cal.how.get("initial", "given"))
            logp, V, _, _ = self._calibration_prior(self._calibration)
            run.prior_V = V
            run.prior_w, run.prior_cov = self._lognormal(logp, V)
            run.last = (run.prior_w.copy(), run.prior_cov.copy(), np.full(2, np.nan), np.full((2, 2), np.nan))

    @staticmethod
    def _lognormal(mu: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(median, covariance) in SI of exp of a Gaussian (mu, V)."""
        d = np.diag(V)
        with np.errstate(over="ignore", invalid="ignore"):
            cov = np.exp(mu[:, None] + mu[None, :] + 0.5 * (d[:, None] + d[None, :])) * np.expm1(V)
        return np.exp(mu), cov

    def _sigma(self, theta: np.ndarray) -> np.ndarray:
        """The angle noise std the filter assumes, floored at SIGMA_FLOOR of the angles' RMS.

        Why the floor: the filter scales the angles by sigma and R is the identity, so a noise-free
        record's zero sigma would mean R = 0 (S singular once the angles are known). At 1e-9 of the
        signal it stays ~4 decades above the integrator's Newton tolerance (1e-13 relative) and 7
        above the angles' round-off, so the filter never mistakes those for information; any noise
        that a sensor or a continuous-time simulation leaves is far above it.
        """
        rms = float(np.sqrt(np.mean(np.square(theta)))) if theta.size else 0.0
        floor = max(SIGMA_FLOOR * rms, 1e-18)
        return np.maximum(self._run.sigma, floor)

    def _start_from_w0(self, theta0: np.ndarray, w: np.ndarray, log_std: np.ndarray, tau) -> None:
        run = self._run
        sigma = self._sigma(theta0.reshape(1, 2))
        run.scale(sigma, w)
        x0 = np.concatenate([theta0 / run.sc[:2], np.zeros(run.nx - 2), np.log(w)])
        p0 = np.concatenate([[1.0, 1.0], (self._settings["rate_std0"] / run.sc[2:4]) ** 2,
                             np.full(run.nx - N_JAW, 1e4), log_std ** 2])
        run.start(x0, np.diag(p0))
        run.initialisation = {"how": "w0", "w0": tuple(w), "log_std0": tuple(log_std)}

    def _usable_initial(self, cal) -> bool:
        """The calibration carries a first estimate of this filter's model (positive, finite)."""
        if cal is None or cal.initial is None or cal.model != self._settings["model"]:
            return False
        w = np.asarray(cal.initial, float)
        return w.shape == (len(self.param_names),) and bool(np.all(np.isfinite(w) & (w > 0)))

    def _calibration_prior(self, cal):
        """(log p median, its covariance V, the clipped fit p, undetermined mask) from the calibration
        (see ``_start_from_calibration``)."""
        run = self._run
        s = self._settings
        from .oe import LOG_BOUNDS

        names = self.param_names
        bounds = LOG_BOUNDS[run.model]
        p = np.array([np.clip(v, bounds[q][0], bounds[q][1]) for v, q in zip(cal.initial, names, strict=True)])
        V = np.full((run.np, run.np), np.nan)
        if cal.initial_cov is not None and np.shape(cal.initial_cov) == (run.np, run.np):
            V = np.asarray(cal.initial_cov, float) / np.outer(p, p)
        sd = np.sqrt(np.abs(np.diag(V)))
        low = ~np.isfinite(sd) | (sd > UNDETERMINED)
        ok = ~low
        V = np.where(np.outer(ok, ok), V, 0.0) * s["prior_inflation"]
        typical = np.log([TYPICAL_LOW[run.model][q] for q in names])
        logp = np.where(low, typical, np.log(p))
        V[np.diag_indices(run.np)] = np.where(low, LOG_STD_MAX ** 2, np.minimum(np.diag(V), LOG_STD_MAX ** 2))
        if s["log_std0"] is not None:
            want = np.broadcast_to(np.asarray(s["log_std0"], float), (run.np,))
            f = want / np.sqrt(np.diag(V))
            V = V * np.outer(f, f)
        return logp, 0.5 * (V + V.T), p, low

    def _start_from_calibration(self, theta: np.ndarray, tau: np.ndarray, cal) -> None:
        """Start at the first sample of the window (theta, tau) from the calibration's first estimate:
        the default when the calibration has one of this model.

        Median: ``cal.initial`` (the output-error fit of the record), jaw state ``cal.initial_state``
        (else at rest at the first angles). Covariance of log p: ``cal.initial_cov`` in log units
        times ``prior_inflation`` (the filter sees the fit's data again: at 1/100 of their weight,
        0.5 % on a std), each std capped at :data:`LOG_STD_MAX`; a parameter the fit does not
        determine (log std above :data:`UNDETERMINED`, or no finite covariance) starts at the low
        end of its typical range with the broad std (why: see ``_initial_prior``). The jaw state:
        the angles within the noise, the rates within ``rate_std0``, both times the inflation. The
        window sets the noise floor (``_sigma``) and the default torque noise, as for the window fit.
        """
        run = self._run
        s = self._settings
        names = self.param_names
        logp, V, p, low = self._calibration_prior(cal)
        sigma = self._sigma(theta)
        run.scale(sigma, np.exp(logp))
        run.default_torque_noise(tau)
        x0 = np.concatenate([theta[0], np.zeros(run.nx - 2)])
        if cal.initial_state is not None and len(cal.initial_state) == run.nx:
            x0 = np.asarray(cal.initial_state, float)
        P0 = np.zeros((run.n, run.n))
        P0[:run.nx, :run.nx] = np.diag(np.concatenate([[1.0, 1.0], (s["rate_std0"] / run.sc[2:4]) ** 2,
                                                       np.full(run.nx - N_JAW, 1e4)]) * s["prior_inflation"])
        P0[run.nx:, run.nx:] = V
        run.start(np.concatenate([x0 / run.sc, logp]), P0)
        run.initialisation = {
            "how": f"the calibration's first estimate ({cal.how})",
            "params": tuple(p), "prior_median": tuple(np.exp(logp)), "prior_log_std": tuple(np.sqrt(np.diag(V))),
            "undetermined": tuple(q for q, u in zip(names, low, strict=True) if u), "x0": tuple(x0),
            "sigma_theta": tuple(sigma)}

    def _initial_prior(self, t: np.ndarray, theta: np.ndarray, tau: np.ndarray) -> None:
        """Start the filter from an output-error fit of the first window (t, theta, tau).

        The prior: the fit's parameters and initial state, with the joint covariance of
        (state, log p) from the window's Fisher information (plus the broad prior's), the log
        parameters' block raised to the fit's reported (sandwich) covariance where that is larger,
        all times ``prior_inflation``; each log parameter's std capped at :data:`LOG_STD_MAX`.
        """
        import pandas as pd

        from microgrip.records import record_from_frame

        from .oe import LOG_BOUNDS, fit_output_error

        run = self._run
        s = self._settings
        if self._calibration is not None and run.restarts == 0:  # (the record's fit: not after a change)
            self._start_from_calibration(theta, tau, self._calibration)
            return
        sigma = self._sigma(theta)
        names = model_class(run.model).param_names
        broad_w = np.array(BROAD_W0[run.model], float)
        rec = None
        try:
            rec = record_from_frame(pd.DataFrame({"t": t, "theta2": theta[:, 0], "theta4": theta[:, 1],
                                                  "tau2": tau[:, 0], "tau4": tau[:, 1]}), gripper=run.gripper,
                                    source=f"the first {len(t)} samples")
            fit = fit_output_error(rec, run.gripper, model=run.model, hold=run.hold, sigma_theta=tuple(sigma),
                                   nsub=run.nsub)
        except (EstimationError, InputError) as exc:
            # the window says nothing usable (or is no usable record on its own): the broad prior, from the first sample
            log_std = np.full(run.np, LOG_STD_MAX)
            self._start_from_w0(theta[0], broad_w, log_std, tau)
            run.default_torque_noise(tau)
            run.initialisation = {"how": "broad prior (window fit failed)", "reason": str(exc)}
            return
        p = np.asarray(fit.params, float)
        bounds = LOG_BOUNDS[run.model]
        p = np.array([np.clip(v, bounds[q][0], bounds[q][1]) for v, q in zip(p, names, strict=True)])
        run.scale(sigma, p)
        run.default_torque_noise(tau)
        nx, n = run.nx, run.n
        x0 = np.concatenate([np.asarray(fit.x0, float) / run.sc, np.log(p)])
        # joint Fisher information of (scaled initial state, log p) in the window
        _, S = simulate_record(fit.x0, rec.tau, run.hold, rec.dt, run.nsub, run.model_id, p, run.gp, run.sc,
                               want_sens="exact")
        J = S[:, :2, :] / sigma[None, :, None]           # d(theta / sigma) / d(x0 SI, log p)
        J[:, :, :nx] *= run.sc[None, None, :]             # ... / d(x0 / sc)
        Fi = np.einsum("nja,njb->ab", J, J)
        broad = np.concatenate([[1e4, 1e4], (s["rate_std0"] / run.sc[2:4]) ** 2, np.full(nx - N_JAW, 1e8),
                                np.full(run.np, LOG_STD_MAX ** 2)])
        Fi[np.diag_indices(n)] += 1.0 / broad
        d = np.sqrt(np.diag(Fi))
        try:
            Pw = np.linalg.inv(Fi / np.outer(d, d)) / np.outer(d, d)
        except np.linalg.LinAlgError:
            Pw = np.diag(broad)
        Pw = 0.5 * (Pw + Pw.T)
        # the log parameters' block at least the fit's reported covariance (sandwich: model error)
        with np.errstate(invalid="ignore", divide="ignore"):
            rep = np.diag(fit.cov) / p ** 2
            ratio = np.sqrt(np.where(np.isfinite(rep) & (rep > np.diag(Pw)[nx:]), rep / np.diag(Pw)[nx:], 1.0))
        f = np.concatenate([np.ones(nx), ratio])
        Pw = Pw * np.outer(f, f)
        # A log parameter the window cannot tell from zero has a likelihood that is flat
        # below a "wall" (where its effect becomes visible) and the fit stopped anywhere on the flat
        # part, often far above the whole record's wall (a short window does not see a slow
        # spring). Started above the wall, the EKF linearises where the parameter's effect is
        # large: its variance collapses while the mean descends by ~1 in log per doubling of the
        # data (Gauss-Newton on exp), and it ends confidently wrong (k of paper case 2 at 150 times
        # the truth, 1 % std). Started below, it sees a small effect, keeps a wide variance and
        # climbs as far as the data ask. So: such a parameter starts at the low end of its typical
        # range (also when the fit is lower: it is as arbitrary there), with the broad prior's std.
        sw = np.sqrt(np.diag(Pw)[nx:])
        low = sw > UNDETERMINED
        typical = np.log([TYPICAL_LOW[run.model][q] for q in names])
        x0[nx:] = np.where(low, typical, x0[nx:])
        for j in np.nonzero(low)[0]:  # independent of the rest, at the broad prior's std
            Pw[nx + j, :] = 0.0
            Pw[:, nx + j] = 0.0
            Pw[nx + j, nx + j] = LOG_STD_MAX ** 2 / s["prior_inflation"]
        P0 = Pw * s["prior_inflation"]
        # caps: no log parameter less certain than the broad prior
        sd = np.sqrt(np.diag(P0))
        f = np.ones(n)
        f[nx:] = np.minimum(1.0, LOG_STD_MAX / sd[nx:])
        P0 = P0 * np.outer(f, f)
        if s["log_std0"] is not None:  # explicit prior std of the log parameters
            want = np.broadcast_to(np.asarray(s["log_std0"], float), (run.np,))
            f = np.ones(n)
            f[nx:] = want / np.sqrt(np.diag(P0)[nx:])
            P0 = P0 * np.outer(f, f)
        run.start(x0, P0)
        run.initialisation = {
            "how": f"output-error fit of the first {len(t)} samples ({len(t) * run.dt:.3g} s)",
            "window": len(t), "params": tuple(p), "window_std": tuple(np.sqrt(np.diag(Pw)[nx:]) * p),
            "prior_log_std": tuple(np.sqrt(np.diag(P0)[nx:])), "prior_median": tuple(np.exp(x0[nx:])),
            "undetermined": tuple(q for q, u in zip(names, low, strict=True) if u), "x0": tuple(fit.x0),
            "sigma_theta": tuple(sigma),
            "converged": fit.converged, "at_bound": fit.at_bound}

    # -- the state as a vector ---------------------------------------------------------------
    def state_layout(self):
        """The run's mutable state as one flat float vector of fixed length (python-control blocks).

        Returns
        -------
        estimators._augmented_state.AugmentedState
            ``size`` (the vector's length, fixed by the settings and the reset's context: model,
            ``init_window / dt``), ``names`` (one label per entry), ``store(out)`` / ``pack()`` (the
            state into a vector) and ``load(v)`` (the state from one), valid until the next
            :meth:`reset`. The vector holds everything the next update reads that a reset does not
            fix: the initial window's buffer (padded, with its count), the started flag, the filter's
            x and P, the state scales, the angle bound, the torque process noise (with a set flag),
            the samples absorbed, the last <= 4 samples (padded, with their count), the last
            read-out and every array of the compiled filter's workspace (its Newton matrices and
            predictor carry over between samples). :attr:`initialisation` and
            :attr:`innovations` are diagnostics: not in it.
        """
        from ._augmented_state import AugmentedState

        return AugmentedState(self, self._need_state())

    # -- absorbing samples --------------------------------------------------------------------
    def _need_state(self) -> _Run:
        if self._run is None:
            raise SettingError(f"{type(self).__name__}: call reset(context) before using the estimator")
        return self._run

    def _absorb(self, t: np.ndarray, theta: np.ndarray, tau: np.ndarray):
        """Absorb samples (validated arrays); returns their read-outs (W, C, E, S) or None if
        none are wanted (per-sample path: the last row only is kept, in run.last)."""
        run = self._run
        n = len(t)
        p = run.np
        W = np.empty((n, p))
        C = np.empty((n, p, p))
        E = np.full((n, 2), np.nan)
        SS = np.full((n, 2, 2), np.nan)
        i = 0
        if not run.started:
            # buffer until the window is complete; the prior is the read-out meanwhile
            nb = run.nbuf
            take = min(n, run.n_window - nb)
            run.buf_t[nb:nb + take] = t[:take]
            run.buf_theta[nb:nb + take] = theta[:take]
            run.buf_tau[nb:nb + take] = tau[:take]
            run.nbuf = nb + take
            W[:take] = run.prior_w
            C[:take] = run.prior_cov
            i = take
            if run.nbuf < run.n_window:
                return W, C, E, SS
            bt = run.buf_t.copy()
            bth = run.buf_theta.copy()
            bta = run.buf_tau.copy()
            run.nbuf = 0
            self._initial_prior(bt, bth, bta)
            # the window again, through the filter: its last sample's read-out replaces the prior's
            rows = self._filter(bt, bth, bta, emit_from=len(bt) - 1)
            W[take - 1], C[take - 1], E[take - 1], SS[take - 1] = (r[0] for r in rows)
        if i < n:
            rows = self._filter(t[i:], theta[i:], tau[i:], emit_from=0)
            W[i:], C[i:], E[i:], SS[i:] = rows
        return W, C, E, SS

    def _filter(self, t, theta, tau, emit_from: int):
        """Run the compiled filter over samples (continuing the state); read-outs from ``emit_from``."""
        run = self._run
        if run.qa is None:  # started from w0: the first sample's torque sets the default
            run.default_torque_noise(tau[:1])
        h = len(run.hist_t)
        tt = np.concatenate([run.hist_t, t])
        ta = np.ascontiguousarray(np.concatenate([run.hist_tau, tau]))
        z = np.empty((len(tt), 2))
        z[h:] = theta / run.sc[:2]
        z[:h] = 0.0
        n = len(t)
        m = n - emit_from
        W = np.empty((m, run.np))
        C = np.empty((m, run.np, run.np))
        E = np.empty((m, 2))
        SS = np.empty((m, 2, 2))
        fail = np.zeros(1, dtype=np.int64)
        x, P = run.x.copy(), run.P.copy()
        tpoly, tbase = self._torque_cubics(run, t, len(run.hist_t))
        # sample indices: the history's count as 0.. only while the record's start is in it
        st = _K.filter_loop(run.kind, x, P, tt, z, ta, h, h + n, h + emit_from, run.hold_id, tpoly, tbase, run.nsub,
                            run.model_id,
                            run.gp, run.sc, run.qa, run.qw, run.gi, run.gate, run.lo, run.hi, run.ang_max, run.trust,
                            run.points, run.work, W, C, E, SS, fail)
        if st != _K.ST_OK:
            i = int(fail[0])
            raise _diverged(type(self).__name__, run, st, float(tt[i]), x)
        run.x, run.P = x, P
        run.k += n
        keep = min(4, len(tt))
        run.hist_t = tt[len(tt) - keep:].copy()
        run.hist_tau = ta[len(ta) - keep:].copy()
        if m:
            run.last = (W[-1].copy(), C[-1].copy(), E[-1].copy(), SS[-1].copy())
        return W, C, E, SS

    def _torque_cubics(self, run: _Run, t: np.ndarray, h: int) -> tuple[np.ndarray, int]:
        """The record's torque cubics and the offset of the call's first (history) sample in them;
        none when the filter runs online or the samples are not the record's."""
        sm = run.smooth
        if sm is None or len(t) == 0:
            return _NO_CUBICS, 0
        k = run.k  # absolute index of t[0] in the record
        if abs(float(t[0]) - (sm.t0 + k * sm.dt)) > 1e-6 * sm.dt:
            raise SettingError(f"{type(self).__name__}: sample t = {float(t[0])!r} s is not the record's sample {k} "
                               f"(t = {sm.t0 + k * sm.dt!r} s) that Context.smooth_torque was built from: give the "
                               "filter that record, or a Context without smooth_torque")
        return sm.cubics, k - h

    def update(self, t, theta, tau) -> None:
        run = self._need_state()
        name = type(self).__name__
        theta = _vector(f"{name}.update: theta", theta, 2)
        tau = _vector(f"{name}.update: tau", tau, 2)
        t = number(f"{name}.update: t", t, unit="s")
        self._check_time(run, np.array([t]))
        self._step(t, theta, tau)

    def _step(self, t: float, theta: np.ndarray, tau: np.ndarray) -> None:
        """:meth:`update` without its checks (``t`` a float after the last sample's; ``theta``,
        ``tau`` (2,) finite floats): the python-control block's update, whose caller guarantees them."""
        W, C, E, SS = self._absorb(np.array([t]), theta.reshape(1, 2), tau.reshape(1, 2))
        self._run.last = (W[0], C[0], E[0], SS[0])

    def _check_time(self, run: _Run, t: np.ndarray) -> None:
        prev = float(run.buf_t[run.nbuf - 1]) if run.nbuf else (run.hist_t[-1] if len(run.hist_t) else -math.inf)
        d = np.diff(np.concatenate([[prev], t]))
        if not np.all(d > 0):
            j = int(np.argmax(~(d > 0)))
            before = prev if j == 0 else t[j - 1]
            raise SettingError(f"{type(self).__name__}: sample times must increase, got t = {t[j]!r} after "
                               f"{before!r} s")

    def run_batch(self, t, theta, tau):
        """Absorb a whole record in one compiled call (after the initial window); equals looping
        :meth:`update`. Also sets :attr:`innovations`."""
        from .base import BatchResult

        run = self._need_state()
        name = type(self).__name__
        t = np.asarray(t, dtype=float).ravel()
        theta = np.asarray(theta, dtype=float)
        tau = np.asarray(tau, dtype=float)
        n = len(t)
        if theta.shape != (n, 2) or tau.shape != (n, 2):
            raise SettingError(f"{name}.run_batch: theta and tau must have shape ({n}, 2), got {theta.shape} and "
                               f"{tau.shape}")
        for what, a in (("t", t), ("theta", theta), ("tau", tau)):
            if not np.isfinite(a).all():
                raise SettingError(f"{name}.run_batch: {what} must be finite (no NaN or inf)")
        if n == 0:
            return BatchResult(np.empty((0, run.np)), np.empty((0, run.np, run.np)), np.empty((0, 2)))
        self._check_time(run, t)
        W, C, E, SS = self._absorb(t, theta, tau)
        run.last = (W[-1].copy(), C[-1].copy(), E[-1].copy(), SS[-1].copy())
        self._innovations = Innovations(E.copy(), SS, _normalise(E, SS))
        return BatchResult(W, C, E)

    def reopen(self) -> None:
        """After a detected change (:mod:`estimators.detect`): start again, as at the record's
        start, from an output-error fit of the next ``init_window`` s (the new sample's data
        alone); meanwhile the read-out is the current estimate with the broad prior's covariance.

        Why not re-open the covariance in place: started from the old sample's estimate with a
        re-opened covariance, the filter linearises far from the new sample and keeps what it
        learns there; on a c x2, k x0.5 switch under the digital safe grip its k was still 18 of
        its sigma off 0.2 s after the switch, where a start from the window fit (what a fresh
        filter on the new data does) is within 2 CRLB."""
        run = self._need_state()
        if not run.started:
            return  # still on the prior
        nx = run.nx
        run.prior_V = np.diag(np.full(run.np, LOG_STD_MAX ** 2))
        run.prior_w, run.prior_cov = self._lognormal(run.x[nx:], run.prior_V)
        run.started = False
        run.nbuf = 0
        run.restarts += 1
        # the window is filtered from its own first sample (its fit's state): no history before it
        run.hist_t = np.empty(0)
        run.hist_tau = np.empty((0, 2))
        run.last = (run.prior_w.copy(), run.prior_cov.copy(), run.last[2].copy(), run.last[3].copy())

    # -- read-outs ----------------------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray:
        """The tissue parameters (SI, ``param_names`` order): exp of the filter's mean of log p,
        i.e. the posterior median (the broad prior's until the initial window is complete)."""
        return self._need_state().last[0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of :attr:`estimate`, SI units squared: that of the log-normal posterior,
        ``exp(mu_a + mu_b + (V_aa + V_bb) / 2) (exp(V_ab) - 1)`` (V the covariance of log p); the
        delta method ``diag(p) V diag(p)`` for a small V, and honest (large) for a wide one."""
        return self._need_state().last[1].copy()

    @property
    def residual(self) -> np.ndarray:
        """Innovation (theta2, theta4) of the last update, rad (NaN before the filter started)."""
        return self._need_state().last[2].copy()

    @property
    def innovation_cov(self) -> np.ndarray:
        """Predicted covariance S of :attr:`residual`, rad^2 (NaN before the filter started)."""
        return self._need_state().last[3].copy()

    @property
    def normalised_residual(self) -> np.ndarray:
        """``L^-1 residual`` with S = L L^T: ~N(0, I) when the filter is consistent."""
        r = self._need_state()
        return _normalise(r.last[2], r.last[3])

    @property
    def innovations(self) -> Innovations:
        """The last :meth:`run_batch`'s innovations, S and normalised innovations (rows before the
        filter started are NaN)."""
        self._need_state()
        if self._innovations is None:
            raise SettingError(f"{type(self).__name__}.innovations: no run_batch since reset")
        return self._innovations

    @property
    def log_covariance(self) -> np.ndarray:
        """Covariance of log p (dimensionless). A copy."""
        run = self._need_state()
        if not run.started:
            return run.prior_V.copy()
        P = run.P[run.nx:, run.nx:]
        return 0.5 * (P + P.T)

    @property
    def jaw_state(self) -> np.ndarray:
        """Filtered (theta2, theta4 rad, theta2_dot, theta4_dot rad/s[, F_m N]) (NaN before the start)."""
        run = self._need_state()
        if not run.started:
            return np.full(N_JAW + model_class(run.model).n_extra, np.nan)
        return run.x[:run.nx] * run.sc

    @property
    def outliers(self) -> int:
        """Samples so far whose innovation exceeded ``outlier_gate`` (see the parameters)."""
        run = self._need_state()
        return int(run.work.out[7]) if run.work is not None else 0

    @property
    def started(self) -> bool:
        """The filter has started (the initial window is complete, or ``w0`` was given)."""
        return self._need_state().started

    @property
    def initialisation(self) -> dict:
        """How the filter's prior was made (window fit, its parameters and stds, the inflated prior)."""
        return dict(self._need_state().initialisation)


@register("ekf")
class AugmentedEKF(_Augmented):
    __doc__ = """Extended Kalman filter on (jaw state, log tissue parameters).

    Prediction by the compiled Radau IIA step with its exact Jacobian as F (``filterpy``'s
    ``ExtendedKalmanFilter`` formulas, Joseph-form update); angles measured, torques known.
    """ + _COMMON_DOC + """    max_log_step : float or None
        Trust region of one update in each log parameter (dimensionless). Default 0.5: an update
        that would move a log parameter by more has the gain's parameter rows scaled down to stay
        within it (the Joseph form keeps the covariance exact for that gain). Far from the truth
        the linearisation in log c holds over a fraction of a decade only, and the plain update
        jumps by decades on the first samples. None disables it (the plain EKF, filterpy's).
    """

    _kind: ClassVar[int] = _K.EKF

    def __init__(self, *, max_log_step: float | None = 0.5, **settings) -> None:
        if max_log_step is not None:
            max_log_step = number("AugmentedEKF.max_log_step", max_log_step, positive=True)
        super().__init__(**settings)
        self._settings.update(max_log_step=max_log_step)

    def _trust(self) -> float:
        r = self._settings["max_log_step"]
        return math.inf if r is None else float(r)


#: The UKF's sigma-point schemes (filterpy's classes of the same formulas; 'auto' switches).
SIGMA_POINTS = ("auto", "merwe", "simplex")
#: ``points='auto'``: the simplex's N + 1 points are used for a predict when every log tissue
#: parameter's std is at most this (10 %), Merwe's 2 N + 1 otherwise. The step is nearly linear
#: over such a spread, where the two agree (``bench_augmented.py grid --filters ukf-merwe,ukf-auto``,
#: 192 records: estimates within 1.4 sigma of each other, median 0.0007; sigmas within 6 %);
#: where a parameter is not determined (a log std of 1 and more, e.g. k of a viscous sample) the
#: simplex alone reported sigmas up to 70 times below the CRLB, where Merwe's stay above it.
SIMPLEX_LOG_STD = 0.1
#: Models whose ``points='auto'`` is Merwe's scheme throughout. Hunt-Crossley: with the simplex
#: the UKF ran along the (k, b, n) ridge of k delta^n, 3.7-19 of its sigmas off (every one of 6
#: random samples, open loop and digital grip, 2 s at 10 kHz, 40 dB, started at the calibration's
#: fit), where Merwe's points stayed within 0.2 sigma of the output-error fit (stop-19 note). The
#: Kelvin-Voigt grid above, and Zener, agree with either scheme.
MERWE_MODELS = ("hunt-crossley",)


def simplex_unit_points(n: int) -> np.ndarray:
    """The spherical simplex's n + 1 unit points (n + 1, n), rows z_i with sum_i z_i = 0 and
    sum_i z_i z_i^T / (n + 1) = I: filterpy's ``SimplexSigmaPoints`` (Julier 2003), whose
    sigma points are x + L z_i with L L^T = P and weights 1 / (n + 1)."""
    lam = n / (n + 1)
    istar = np.array([[-1 / math.sqrt(2 * lam), 1 / math.sqrt(2 * lam)]])
    for d in range(2, n + 1):
        row = np.full((1, istar.shape[1] + 1), 1.0 / math.sqrt(lam * d * (d + 1)))
        row[0, -1] = -d / math.sqrt(lam * d * (d + 1))
        istar = np.r_[np.c_[istar, np.zeros(istar.shape[0])], row]
    return np.ascontiguousarray((math.sqrt(n) * istar).T)


def merwe_unit_points(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """filterpy's ``MerweScaledSigmaPoints``: (Wm, Wc, unit points (2 n + 1, n)), the points
    0, +-sqrt(n + lambda) e_k, lambda = alpha^2 (n + kappa) - n."""
    lam = alpha ** 2 * (n + kappa) - n
    c = 0.5 / (n + lam)
    wc = np.full(2 * n + 1, c)
    wm = np.full(2 * n + 1, c)
    wc[0] = lam / (n + lam) + (1 - alpha ** 2 + beta)
    wm[0] = lam / (n + lam)
    root = math.sqrt(n + lam)
    pts = np.zeros((2 * n + 1, n))
    pts[1:n + 1] = root * np.eye(n)
    pts[n + 1:] = -root * np.eye(n)
    return wm, wc, pts


@register("ukf")
class AugmentedUKF(_Augmented):
    __doc__ = """Unscented Kalman filter on (jaw state, log tissue parameters).

    Sigma points of ``filterpy``'s ``UnscentedKalmanFilter`` formulas (Merwe scaled, or the
    spherical simplex), each propagated by the compiled Radau IIA step (no sensitivities; the
    first point's Newton matrices shared).
    """ + _COMMON_DOC + """    points : {'auto', 'merwe', 'simplex'}
        Sigma-point scheme. ``'merwe'``: filterpy's ``MerweScaledSigmaPoints``, 2 N + 1 points
        symmetric about the mean. ``'simplex'``: filterpy's ``SimplexSigmaPoints``, N + 1 points
        with equal weights, which match the same mean and covariance but not the odd moments:
        7 points to propagate instead of 13 (Kelvin-Voigt). ``'auto'`` (default): the simplex
        for a predict where every log tissue parameter's std is at most
        :data:`SIMPLEX_LOG_STD`, Merwe's otherwise (where a parameter is poorly determined the
        simplex's skewed points misjudge its spread); Merwe's throughout for the models of
        :data:`MERWE_MODELS` (Hunt-Crossley: the simplex left it up to 19 sigma off).
    alpha, beta, kappa : float
        Merwe sigma-point parameters. Defaults 1.0, 2.0, 0.0: the points sit sqrt(N) sigma from
        the mean, so they see the curvature in log c, and every covariance weight is >= 0 (the
        predicted covariance stays positive semi-definite; alpha < 1 makes the central weight
        negative). Unused with ``points='simplex'``.
    """

    _kind: ClassVar[int] = _K.UKF

    def __init__(self, *, points: str = "auto", alpha: float = 1.0, beta: float = 2.0, kappa: float | None = None,
                 **settings) -> None:
        choice("AugmentedUKF.points", points, SIGMA_POINTS)
        alpha = number("AugmentedUKF.alpha", alpha, positive=True)
        if alpha > 1.0:
            raise SettingError(f"AugmentedUKF.alpha must be in (0, 1], got {alpha!r}")
        beta = number("AugmentedUKF.beta", beta, nonneg=True)
        if kappa is not None:
            kappa = number("AugmentedUKF.kappa", kappa)
        super().__init__(**settings)
        nx = N_JAW + model_class(self._settings["model"]).n_extra
        n = nx + len(self.param_names)
        k = 3.0 - n if kappa is None else kappa
        if alpha ** 2 * (n + k) <= 0:
            raise SettingError(f"AugmentedUKF: alpha**2 * ({n} + kappa) must be > 0, got alpha={alpha!r}, "
                               f"kappa={k!r}")
        self._settings.update(points=points, alpha=alpha, beta=beta, kappa=kappa)

    def _weights(self, n: int) -> _K.SigmaPoints:
        """The scheme's sigma points (``_K.SigmaPoints``): Merwe's, the simplex's, or both with
        the switch of ``points='auto'``."""
        s = self._settings
        kappa = 3.0 - n if s["kappa"] is None else s["kappa"]
        merwe = merwe_unit_points(n, s["alpha"], s["beta"], kappa)
        w = np.full(n + 1, 1.0 / (n + 1))
        simplex = (w, w.copy(), simplex_unit_points(n))
        if s["points"] == "merwe" or (s["points"] == "auto" and s["model"] in MERWE_MODELS):
            return _K.SigmaPoints(*merwe, *merwe, 0.0)
        if s["points"] == "simplex":
            return _K.SigmaPoints(*simplex, *simplex, 0.0)
        return _K.SigmaPoints(*merwe, *simplex, SIMPLEX_LOG_STD ** 2)


# ---------------------------------------------------------------------------------------------
# A single prediction step, for tests and studies
# ---------------------------------------------------------------------------------------------
def radau_step(state, tau_a, tau_b, h, tissue_log, gripper: GripperParams | None = None, *,
               scale=(1.0, 1.0, 1.0, 1.0), substeps: int = 1, jacobian: bool = False, model: str = "kelvin-voigt"):
    """One EKF prediction of the mean (and its Jacobian F), torque linear from tau_a to tau_b.

    ``state`` (nx,) scaled jaw state ``x / scale``; ``tissue_log`` (np,) log parameters. Returns
    the new scaled augmented state (N,), and F (N, N) with ``jacobian``. Raises SolverError if the
    step fails even with more substeps.
    """
    from microgrip.errors import SolverError

    cls = model_class(model)
    gp = (gripper or GripperParams()).as_array()
    x = np.concatenate([np.asarray(state, float).ravel(), np.asarray(tissue_log, float).ravel()])
    nx = N_JAW + cls.n_extra
    tp = torque_poly(HOLD_IDS["linear"], np.array([tau_a, tau_b], dtype=float), 0)
    F = np.empty((len(x), len(x)))
    wk = _K.make_work(nx, len(cls.param_names))
    st = _K.ekf_transition(x, tp, float(h), int(substeps), cls.model_id, gp, np.asarray(scale, float), wk, F)
    if st != _K.ST_OK:
        raise SolverError("radau_step: the Newton iteration of the implicit step did not converge")
    return (x, F) if jacobian else x
