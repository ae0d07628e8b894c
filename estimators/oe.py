"""Output-error (prediction-error, maximum-likelihood) fit of the tissue parameters: ``oe``.

MATLAB's ``nlgreyest`` for this model. The gripper is simulated on the record's own torques (with
the record's torque hold) by the compiled Radau IIA integrator of :mod:`microgrip.integrate`, and
the tissue parameters (log-parametrised, so positive) and the initial jaw state are chosen to
minimise the angle residuals weighted by the angle noise::

    min  sum_n sum_j ((theta_j[n] - theta_j(t_n; p, x0)) / sigma_j)^2

by scipy's ``least_squares`` (trust-region reflective, bounded) with the exact sensitivities
``d x_n / d(x0, log p)`` propagated by the integrator alongside the state. With white Gaussian
angle noise this is the maximum-likelihood estimate, and its covariance, the inverse Fisher
information ``(J^T J)^-1`` at the optimum, is the Cramér-Rao bound of the record (for unbiased
estimators that know the torques and the noise level). In closed loop the torques depend on past
noise, but the likelihood still factorises into this one (the controller is known through the
recorded torques), so the bound and the estimator hold there too.

Honest covariance. The reported covariance is the larger (in each variance) of the Fisher bound
and a heteroscedasticity-and-autocorrelation-consistent sandwich ``A^-1 B A^-1`` (Bartlett
weights on the per-sample score): equal to the bound within sampling error when the model and
the noise model are right, and larger, as it should be, when the residuals are coloured by a
model error (a wrong torque hold, a model mismatch).

Noise level. The weights start from :func:`microgrip.calibrate.noise_floor` and are replaced by
the maximum-likelihood values, the residual RMS of each channel, then refitted once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from microgrip.calibrate import HOLDS, noise_floor
from microgrip.errors import NotIdentifiableError, SettingError, SolverError
from microgrip.integrate import default_substeps
from microgrip.params import GripperParams
from microgrip.reconstruct import simulate_sampled, smooth_torque
from microgrip.records import Record
from microgrip.tissue import TissueModel, model_class
from microgrip.validation import choice, integer, pair

from .base import BatchEstimator, BatchResult, Context, register

__all__ = ["OEFit", "fit_output_error", "OutputError", "LOG_BOUNDS", "regression_start", "hc_starts", "oe_substeps",
           "typical_compression", "matched_start", "HC_EXPONENTS", "OE_STEP_LIMIT"]

#: omega_jaw h per integrator step of the fit (:func:`microgrip.integrate.default_substeps`: 2 steps
#: per sample at 10 kHz, 10 at 2 kHz). Radau IIA's numerical damping of the lightly damped jaw modes
#: (zeta ~ 0.01) at the integrator's own default (0.5: one step at 10 kHz) reads as missing tissue
#: damping: on samples with c below ~1e-7 N s/m it biased c by 5-17 of its bound at 60 dB; at 0.25
#: the bias is within 2 bounds, for twice the cost.
OE_STEP_LIMIT = 0.25
#: A fit whose residual RMS is below this fraction of the angles' RMS is at the integrator's own
#: accuracy (noise-free records): no fallback starts.
NOISE_FREE_FIT = 1e-5


def oe_substeps(dt: float, gripper: GripperParams) -> int:
    """Integrator steps per sample interval ``dt`` (s) of the fit, the bound and the audit's replicas."""
    return default_substeps(dt, gripper, OE_STEP_LIMIT)

#: Bounds of each model's parameters (SI) for the fit: far outside any tissue, inside what the
#: integrator handles (a bound that is hit means "not determined by the record").
LOG_BOUNDS = {
    "kelvin-voigt": {"c": (1e-15, 1.0), "k": (1e-10, 1e3)},
    "hunt-crossley": {"k": (1e-12, 1e15), "b": (1e-15, 1e20), "n": (1.0, 2.5)},
    "zener": {"k_e": (1e-10, 1e3), "k_m": (1e-10, 1e3), "c_m": (1e-15, 1.0)},
}
#: Parameters whose LOG_BOUNDS are the model's own range, where a fit may rightly end (Hunt-Crossley's
#: exponent n, 1-2.5: n = 1 is a linear spring-damper), not a bound far outside any tissue.
MODEL_RANGE = frozenset({"n"})
_RATE_SMOOTH = 0.002  # s: window of the polynomial fit that gives the initial rates


@dataclass(frozen=True)
class OffsetTest:
    """Score test of a constant offset on each angle sensor, at an output-error optimum (SI units).

    The fit assumes the sensors read zero at the jaws' neutral position. A constant offset b on a
    sensor's reading is not in the model: the fit takes it up in the tissue parameters (k above all:
    a static deflection tells k only with the zero known), with no trace in the residuals' noise
    level or whiteness (1 % of theta2's RMS moved k by 40 sigma on a 40 dB record, silently). The
    test adds the two offsets as nuisance parameters at the optimum, the tissue parameters and the
    initial state profiled out (Lagrange-multiplier score test, with the Newey-West long-run
    covariance of the fit's own sandwich).

    Attributes
    ----------
    statistic : float
        The score statistic with the residuals' long-run covariance (robust to residuals that are
        not white); chi-square with 2 degrees of freedom on a record without offsets.
    statistic_white : float
        The same for white residuals: the large-sample twin of the likelihood ratio of the fits
        with and without the offsets (the robust one is smaller where the residuals are
        correlated, e.g. by the offset itself).
    offset, offset_std : (float, float)
        The offsets of theta2 and theta4 (rad, the reading minus the model) that one Gauss-Newton
        step of the fit with them gives, and their std.
    shift : tuple of float
        How far that step moves each tissue parameter, in its reported sigma (log-parameter step
        over the log-parameter sigma).
    """

    statistic: float
    statistic_white: float
    offset: tuple[float, float]
    offset_std: tuple[float, float]
    shift: tuple[float, ...]

    @property
    def p_value(self) -> float:
        """Chance of a statistic at least this large on a record without offsets."""
        return float(math.exp(-0.5 * self.statistic))  # chi-square survival function, 2 dof


def _offset_test(J: np.ndarray, Ainv: np.ndarray, res: np.ndarray, sigma: np.ndarray, lag: int, npar: int,
                 rep: np.ndarray) -> OffsetTest | None:
    """:class:`OffsetTest` from the weighted residual Jacobian ``J`` (2n, q) (rows sample-major,
    both angles), ``Ainv`` = (J^T J)^-1, the weighted residuals ``res`` (2n,) and the reported
    covariance ``rep`` of the first ``npar`` columns; None where the offsets are not separable
    from the fitted parameters."""
    n = len(res) // 2
    E = np.zeros((2 * n, 2))
    E[0::2, 0] = -1.0 / sigma[0]  # d residual / d offset: the model reads theta + b
    E[1::2, 1] = -1.0 / sigma[1]
    JE = J.T @ E
    Et = E - J @ (Ainv @ JE)  # the offsets' columns with the fit's own directions projected out
    G = Et.T @ Et
    if not (np.all(np.isfinite(G)) and np.linalg.cond(G) < 1e12):
        return None
    u = Et.T @ res
    Gi = np.linalg.inv(G)
    V = _newey_west((Et * res[:, None]).reshape(n, 2, 2).sum(axis=1), lag)
    Ch = Gi @ V @ Gi
    scale = np.sqrt(np.maximum(np.diag(Ch), np.diag(Gi)) / np.diag(Gi))
    C = Gi * np.outer(scale, scale)
    b = -Gi @ u
    stat = float(b @ np.linalg.solve(C, b))
    dth = -(Ainv @ (JE @ b))[:npar]  # J^T E b: the step's pull on the fit's own columns
    sd = np.sqrt(np.diag(rep))
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(sd > 0, dth / sd, 0.0)
    std = np.sqrt(np.diag(C))
    return OffsetTest(statistic=stat, statistic_white=float(b @ G @ b), offset=(float(b[0]), float(b[1])),
                      offset_std=(float(std[0]), float(std[1])), shift=tuple(float(v) for v in shift))


@dataclass(frozen=True)
class OEFit:
    """Result of an output-error fit (SI units).

    Attributes
    ----------
    tissue : TissueModel
        The fitted sample.
    params : numpy.ndarray
        (p,) its parameters, in ``tissue.param_names`` order.
    cov : numpy.ndarray
        (p, p) reported covariance: the Fisher bound or the sandwich, whichever is larger.
    crlb : numpy.ndarray
        (p, p) the Cramér-Rao bound at the estimate (inverse Fisher information, x0 a nuisance).
    x0 : numpy.ndarray
        (nx,) fitted initial state (rad, rad/s, extra states).
    sigma_theta : (float, float)
        Maximum-likelihood angle noise std of theta2, theta4 (residual RMS), rad.
    hold : str
        The torque hold used.
    loglik : float
        Gaussian log-likelihood at the optimum (per-channel sigma at its ML value).
    n : int
        Samples fitted.
    residual : numpy.ndarray
        (n, 2) angle residuals theta - model, rad.
    nfev : int
        Simulations run.
    at_bound : tuple of str
        Parameters that ended on a bound of :data:`LOG_BOUNDS` (the record does not determine them).
    converged : bool
        The optimiser met its tolerance (not its budget).
    offset_test : OffsetTest, optional
        The score test of constant angle-sensor offsets at the optimum (None where they are not
        separable from the fitted parameters, and when the offsets are fitted).
    offset : (float, float), optional
        The fitted offsets of theta2 and theta4 (rad, the reading minus the angle) with
        ``fit_offset``; None without.
    """

    tissue: TissueModel
    params: np.ndarray
    cov: np.ndarray
    crlb: np.ndarray
    x0: np.ndarray
    sigma_theta: tuple[float, float]
    hold: str
    loglik: float
    n: int
    residual: np.ndarray
    nfev: int
    at_bound: tuple[str, ...]
    converged: bool = True
    offset_test: OffsetTest | None = None
    offset: tuple[float, float] | None = None

    @property
    def n_params(self) -> int:
        """Fitted parameters: the tissue's plus the initial state's (plus the sensors' offsets)."""
        return len(self.params) + len(self.x0) + (0 if self.offset is None else 2)


def _scale_floor(theta: np.ndarray) -> float:
    return max(float(np.sqrt(np.mean(theta ** 2))), 1e-300)


class _Problem:
    """The least-squares problem of one record, one model, one hold, one noise weighting."""

    def __init__(self, record: Record, gripper: GripperParams, cls: type[TissueModel], hold: str,
                 sigma: tuple[float, float], nsub: int, fit_x0: bool, x0_fixed: np.ndarray,
                 fine: np.ndarray | None = None, fit_offset: bool = False):
        self.rec = record
        self.fit_offset = fit_offset  # two more columns: a constant offset on each angle's reading
        # the record's band-limited torque on the fine grid (hold 'cubic'), shared by the problems
        # of one fit: built by the first simulation when not given
        self.fine = fine
        self.x0_fixed = x0_fixed  # the initial state when it is not fitted
        self.cls = cls
        self.hold = hold
        self.gp = gripper.as_array()
        self.nsub = nsub
        self.sigma = np.asarray(sigma, float)
        self.np = len(cls.param_names)
        self.nx = 4 + cls.n_extra
        self.fit_x0 = fit_x0
        w = np.array([math.sqrt(gripper.k2 / gripper.I2), math.sqrt(gripper.k4 / gripper.I4)])
        rms = _scale_floor(record.theta)
        ang = float(np.clip(np.min(self.sigma), 1e-6 * rms, rms))
        sc = [ang, ang, ang * w[0], ang * w[1]]
        if cls.n_extra:
            sc.append(1e-12)  # Maxwell force, N (only sets the integrator's tolerance scale)
        self.sc = np.array(sc)
        self.sb = self.sigma.copy()  # offsets scaled by the noise: O(1) in the optimiser
        self.z = record.theta / self.sigma
        self.tau = np.ascontiguousarray(record.tau)
        self._key = None
        self._sim = None

    def unpack(self, th: np.ndarray, x0_fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        p = np.exp(th[: self.np])
        x0 = th[self.np: self.np + self.nx] * self.sc if self.fit_x0 else x0_fixed
        return p, x0

    def offset(self, th: np.ndarray) -> np.ndarray:
        """The angle offsets (theta2, theta4) rad of ``th`` (zeros when they are not fitted)."""
        return th[-2:] * self.sb if self.fit_offset else np.zeros(2)

    #: Sensitivities of the iterations. 'exact' (implicit-function theorem at every stage): the
    #: 'cheap' ones (Jacobian frozen over a step, ~2x faster) are off by up to 50 % in the parameter
    #: columns on stiff, viscous samples and Hunt-Crossley contact, where the Jacobian changes
    #: within a step.
    sens_mode = "exact"

    def simulate(self, th: np.ndarray, mode: str):
        # one simulation per iterate: least_squares asks for the residuals, then the Jacobian at
        # the same point (a trust-region step is almost always accepted on this problem)
        key = (th.tobytes(), mode)
        if self._key == key:
            return self._sim
        p, x0 = self.unpack(th, self.x0_fixed)
        if self.fine is None and self.hold == "cubic" and self.nsub > 1:
            self.fine = smooth_torque(self.tau, self.nsub)
        x, s = simulate_sampled(x0, self.tau, self.hold, self.rec.dt, self.nsub, self.cls.model_id, p, self.gp,
                               self.sc, want_sens=mode, fine=self.fine)
        self._key, self._sim = key, (x, s)
        return x, s

    def residuals(self, th: np.ndarray) -> np.ndarray:
        x, _ = self.simulate(th, self.sens_mode)
        return (self.z - (x[:, :2] + self.offset(th)[None, :]) / self.sigma).ravel()

    def jacobian(self, th: np.ndarray) -> np.ndarray:
        _, s = self.simulate(th, self.sens_mode)
        # d theta_j[n] / d(x0 scaled, log p), weighted: columns (log p..., x0/sc...)
        sp = s[:, :2, self.nx:]
        cols = [sp]
        if self.fit_x0:
            cols.append(s[:, :2, : self.nx] * self.sc[None, None, :])
        if self.fit_offset:
            cols.append(np.broadcast_to(np.diag(self.sb)[None], (len(s), 2, 2)))
        jac = np.concatenate(cols, axis=2) / self.sigma[None, :, None]
        if not np.isfinite(jac).all():
            # the sensitivities overflowed at this point (a start far off in a stiff corner): this
            # start fails, cleanly (least_squares would end in its SVD with a ValueError)
            raise SolverError(f"{self.rec.source}: the output-error sensitivities are not finite at "
                              f"{self.cls.model} parameters {np.exp(th[: self.np])}")
        return -jac.reshape(-1, jac.shape[2])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        b = LOG_BOUNDS[self.cls.model]
        lo = [math.log(b[p][0]) for p in self.cls.param_names]
        hi = [math.log(b[p][1]) for p in self.cls.param_names]
        if self.fit_x0:
            lo += [-np.inf] * self.nx
            hi += [np.inf] * self.nx
        if self.fit_offset:
            lo += [-np.inf] * 2
            hi += [np.inf] * 2
        return np.array(lo), np.array(hi)


def _initial_state(record: Record, nx: int) -> np.ndarray:
    """Angles and rates at t0 from a local quadratic fit over the first few ms."""
    n = int(min(record.n, max(7, round(_RATE_SMOOTH / record.dt))))
    tt = record.t[:n] - record.t[0]
    x0 = np.zeros(nx)
    for j in range(2):
        c = np.polyfit(tt, record.theta[:n, j], 2 if n >= 5 else 1)
        x0[j] = np.polyval(c, 0.0)
        x0[2 + j] = np.polyval(np.polyder(c), 0.0)
    return x0


def regression_start(record: Record, gripper: GripperParams, hold: str) -> np.ndarray | None:
    """(c, k) from least squares on the derived regression of both joints, or None if unusable."""
    from microgrip.regressors import build_regression

    try:
        reg = build_regression(record, gripper, joints="both", hold=hold)
    except NotIdentifiableError:
        return None
    A = reg.phi.reshape(-1, 2)
    y = reg.y.reshape(-1)
    sc = np.sqrt(np.mean(A * A, axis=0))
    if not np.all(sc > 0):
        return None
    w = np.linalg.lstsq(A / sc, y, rcond=None)[0] / sc
    return w if np.all(np.isfinite(w)) else None


def _positive_start(w, cls: type[TissueModel]) -> np.ndarray:
    """A start strictly inside :data:`LOG_BOUNDS`: a decade in from each bound where the range allows,
    else 5 % of the log range (Hunt-Crossley n, bounded to [1, 2.5]: clipping it to [10, 0.25] put
    every start on n = 1)."""
    b = LOG_BOUNDS[cls.model]
    out = []
    for v, p in zip(w, cls.param_names, strict=True):
        lo, hi = _start_range(*b[p])
        out.append(float(np.clip(v, lo, hi)) if np.isfinite(v) and v > 0 else math.sqrt(b[p][0] * b[p][1]))
    return np.array(out)


def _start_range(lo: float, hi: float) -> tuple[float, float]:
    """Where a start may lie inside the bounds [lo, hi]: a decade in from each where the range allows,
    else 5 % of the log range."""
    m = min(math.log(10.0), 0.05 * math.log(hi / lo))
    return lo * math.exp(m), hi * math.exp(-m)


#: Points per parameter of :func:`_scan_start` (about one per decade of the Kelvin-Voigt c range).
SCAN_POINTS = 14


def _scan_start(record: Record, g: GripperParams, cls: type[TissueModel], hold: str, sigma, nsub: int,
                x0: np.ndarray, start: np.ndarray, unusable: np.ndarray, project: bool = True,
                fine: np.ndarray | None = None) -> np.ndarray:
    """``start`` with each parameter the regression could not give (``unusable``: a non-positive or
    non-finite estimate, e.g. the c of a nearly undamped sample) replaced by the minimum of a
    :data:`SCAN_POINTS`-point log scan of its range, the others held.

    Each point's cost is the weighted residual after the best initial jaw state (a linear least
    squares on the state's sensitivity columns: variable projection). Without that projection
    the guessed initial state's transient dominates and the cost falls monotonically towards the
    smallest damping; with it the scan's minimum was within a factor of 1.3 of the truth on three
    samples (c = 8.4e-11, 3.7e-9, 8.4e-6). One simulation with cheap sensitivities per point
    (~16 ms on 5000 samples). From the middle of the range instead, the trust-region search
    walked six decades: 41 simulations on the opening of a c = 8.4e-11 record. With
    ``project=False`` (``x0`` already fitted, e.g. on the record's opening) the cost is the plain
    residual, one simulation without sensitivities per point. ``fine``: the record's band-limited
    torque at ``nsub`` (see ``_Problem``).
    """
    if not unusable.any():
        return start
    prob = _Problem(record, g, cls, hold, sigma, nsub, True, x0, fine)
    prob.sens_mode = "cheap" if project else "none"
    b = LOG_BOUNDS[cls.model]
    best = start.copy()
    for i in np.flatnonzero(unusable):
        lo, hi = _start_range(*b[cls.param_names[i]])
        logs = np.linspace(math.log(lo), math.log(hi), SCAN_POINTS)
        costs = np.full(SCAN_POINTS, math.inf)
        for j, lv in enumerate(logs):
            trial = best.copy()
            trial[i] = math.exp(lv)
            th = np.concatenate([np.log(trial), x0 / prob.sc])
            try:
                r = prob.residuals(th)
                if project and np.isfinite(r).all():
                    J = prob.jacobian(th)[:, prob.np:]
                    with np.errstate(all="ignore"):
                        r = r - J @ np.linalg.lstsq(J, r, rcond=None)[0]
            except (SolverError, np.linalg.LinAlgError):
                continue
            cost = float(np.dot(r, r))
            if math.isfinite(cost):
                costs[j] = cost
        if not np.isfinite(costs).any():
            continue
        best[i] = math.exp(logs[int(np.argmin(costs))])
    return best


#: Exponents of the Hunt-Crossley starts (:func:`hc_starts`): the model's range [1, 2.5].
HC_EXPONENTS = (1.1, 1.5, 2.0, 2.4)


def typical_compression(record: Record, gripper: GripperParams) -> float:
    """RMS compression of the sample over the record (m; the deformation u < 0 only), at least 1 nm."""
    from microgrip.kinematics import chain

    u = chain(record.theta[:, 0], record.theta[:, 1], gripper).u
    delta = float(np.sqrt(np.mean(np.square(np.minimum(u, 0.0)))))
    return max(delta, 1e-9)


def hc_starts(p: np.ndarray, delta: float, exponents=HC_EXPONENTS) -> list[np.ndarray]:
    """Hunt-Crossley starts (k, b, n) with the force of ``p`` at the compression ``delta`` and other n.

    k and b trade against n at the record's compression (delta^n k is what the data fix first), so a
    start with a wrong n and the same k is far off in force; matching ``k delta^n`` and
    ``b delta^n`` keeps every start's force, and so its residuals, close to ``p``'s.
    """
    k, b, n = (float(v) for v in p)
    return [np.array([k * delta ** (n - m), b * delta ** (n - m), m]) for m in exponents if abs(m - n) > 0.05]


def matched_start(model: str, c: float, k: float, delta: float) -> np.ndarray:
    """A start of ``model`` with the force of the Kelvin-Voigt (c N s/m, k N/m) at the compression
    ``delta`` (m): Hunt-Crossley n = 1.5, k delta^(n-1) = k_KV, b delta^n = c_KV; Zener with the
    Maxwell arm as the dashpot below ~1 kHz (time constant c_m / k_m = 0.16 ms)."""
    if model == "hunt-crossley":
        n = 1.5
        return np.array([k * delta ** (1.0 - n), c * delta ** (-n), n])
    if model == "zener":
        return np.array([k, c * 2 * math.pi * 1000.0, c])
    return np.array([c, k])


def _grid_starts(cls: type[TissueModel], base: np.ndarray, delta: float = 1e-6) -> list[np.ndarray]:
    """A coarse grid of starts over the plausible tissue range (used when the first fit is poor)."""
    if cls.model == "hunt-crossley":
        return hc_starts(base, delta)
    if cls.model != "kelvin-voigt":
        return [base * f for f in (0.1, 10.0)]
    return [np.array([c, k]) for c in np.geomspace(1e-11, 1e-2, 6) for k in np.geomspace(1e-6, 1e-1, 6)]


#: The fit stops when an accepted step changes the log-likelihood by less than this (with the
#: residuals weighted by the noise, the cost is -log-likelihood + const): the parameters are then
#: within ~sqrt(2e-5) = 0.005 sigma of the optimum.
LOGLIK_TOL = 1e-5


def _lsq(prob: _Problem, th0: np.ndarray, max_nfev: int):
    lo, hi = prob.bounds()
    th0 = np.clip(th0, lo + 1e-9, hi - 1e-9)
    # xtol, gtol 1e-10: a step of 1e-10 in log p is 1e-6 of the best bound seen (~1e-4 relative);
    # ftol from LOGLIK_TOL over the cost at the noise level (one per sample: two residuals of unit
    # variance), not a fixed 1e-10 of the cost, which asked 4e-6 of a 4 s, 10 kHz record and took
    # 2-3 more whole-record simulations for a log-likelihood change of 1e-5 (at 1e-12 a fit
    # restarted from a converged one took 3-7 more for 1e-6)
    ftol = max(1e-10, LOGLIK_TOL / max(prob.rec.n, 1))
    with np.errstate(all="ignore"):
        try:
            return scipy.optimize.least_squares(prob.residuals, th0, jac=prob.jacobian, bounds=(lo, hi),
                                                method="trf", x_scale="jac", xtol=1e-10, ftol=ftol, gtol=1e-10,
                                                max_nfev=max_nfev)
        except ValueError as exc:
            # "Residuals are not finite in the initial point", or its SVD's "array must not contain
            # infs or NaNs" (a Jacobian column that vanished or overflowed: x_scale='jac' divides by
            # its norm): this start fails, cleanly, and the fit's other starts go on
            msg = str(exc)
            if "finite" not in msg and "NaN" not in msg:
                raise
            raise SolverError(f"{prob.rec.source}: the output-error iteration met a non-finite residual or "
                              f"Jacobian ({msg})") from exc


def _newey_west(g: np.ndarray, lag: int) -> np.ndarray:
    """Bartlett-weighted long-run covariance of the rows of ``g`` (n, q)."""
    S = g.T @ g
    for lg in range(1, lag + 1):
        c = g[lg:].T @ g[:-lg]
        S += (1.0 - lg / (lag + 1.0)) * (c + c.T)
    return S


def _covariances(prob: _Problem, th: np.ndarray, res: np.ndarray, sigma=None, test: bool = True):
    """(reported, Fisher bound) covariance of log p, the initial state a nuisance, and the
    :class:`OffsetTest` of the fit; ``res`` the residuals over ``sigma`` (rad, per angle;
    ``prob``'s own by default), the weighting of all three."""
    prob.sens_mode = "exact"
    J = prob.jacobian(th)  # (2n, q), residuals already divided by prob.sigma
    if sigma is not None:  # the same sensitivities at another weighting: rows rescaled per angle
        J = J * np.tile(prob.sigma / np.asarray(sigma, float), len(J) // 2)[:, None]
    q = J.shape[1]
    A = J.T @ J
    d = np.sqrt(np.diag(A))
    d[d == 0] = 1.0
    An = A / np.outer(d, d)
    try:
        Ainv = np.linalg.inv(An) / np.outer(d, d)
    except np.linalg.LinAlgError:
        Ainv = np.linalg.pinv(An) / np.outer(d, d)
    # sandwich: per-sample scores (both channels of a sample together), Bartlett over ~the
    # correlation length of a model error: a few jaw periods
    g = (J * res[:, None]).reshape(-1, 2, q).sum(axis=1)
    lag = int(min(len(g) - 1, max(10, 4 * (len(g) / 100.0) ** (2.0 / 9.0), 3.0 / (780.0 * prob.rec.dt))))
    B = _newey_west(g, lag)
    sand = Ainv @ B @ Ainv
    npar = prob.np
    fisher = Ainv[:npar, :npar]
    rep = fisher.copy()
    sd = np.sqrt(np.maximum(np.diag(sand[:npar, :npar]), np.diag(fisher)))
    fd = np.sqrt(np.diag(fisher))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(fd > 0, sd / fd, 1.0)
    rep = rep * np.outer(scale, scale)
    sig = prob.sigma if sigma is None else np.asarray(sigma, float)
    return rep, fisher, (_offset_test(J, Ainv, res, sig, lag, npar, rep) if test else None)


#: Records of at least this many samples are first fitted on their opening (``fit_output_error``'s ``prefit``).
PREFIT_MIN = 16_000
#: ... the opening being this fraction of them (1 / PREFIT_FRACTION).
PREFIT_FRACTION = 8


def fit_output_error(record: Record, gripper: GripperParams | None = None, *, model: str = "kelvin-voigt",
                     hold: str = "cubic", sigma_theta=None, start=None, start_state=None, nsub: int | None = None,
                     fit_initial_state: bool = True, max_nfev: int = 60, fallback: bool = True,
                     prefit: bool = True, fit_offset: bool = False) -> OEFit:
    """Output-error fit of ``model`` to ``record`` (see the module docstring).

    Parameters
    ----------
    record : Record
        The validated record.
    gripper : GripperParams, optional
        The constants the fit believes; the paper's by default.
    model : {'kelvin-voigt', 'hunt-crossley', 'zener'}
        The tissue model.
    hold : {'zoh', 'linear', 'cubic'}
        How the torques move between samples.
    sigma_theta : float or (float, float), optional
        Angle noise std (rad) for the weights; by default the record's noise floor, refined to the
        residual RMS (maximum likelihood).
    start : array_like, optional
        First guess of the parameters (SI); by default a regression estimate (Kelvin-Voigt), with a
        coarse grid of starts when the first fit is poor.
    start_state : array_like, optional
        First guess of the initial jaw state (rad, rad/s[, the model's extra state]), e.g. the
        calibration's fit's: from a fit's own state and parameters the fit converges in 1-2
        simulations. By default from the first samples (a local polynomial fit).
    nsub : int, optional
        Integrator steps per sample (:func:`microgrip.integrate.default_substeps` at
        :data:`OE_STEP_LIMIT` by default).
    fit_initial_state : bool
        Fit the initial jaw state too (default), or take it from the first samples.
    max_nfev : int
        Most simulations per fit.
    fallback : bool
        When the first fit leaves residuals far above the noise floor, retry from a coarse grid of
        starts over the tissue range (default). Off when comparing candidate holds or models from a
        good start: a poor fit is then the answer, not a failure.
    prefit : bool
        Without a start (parameters and state) on a record of at least :data:`PREFIT_MIN`
        samples, first fit its opening :data:`PREFIT_FRACTION` and start the whole record's fit
        from that (default): the search from the regression start then runs on the short record
        (4 s open-loop records at 10 kHz, 40 dB, on a quiet machine: paper samples 1 and 3 and two
        random ones took 1.5, 8.4, 2.7 and 8.4 s cold, 4-32 whole-record simulations, and take 1.1-3.1
        s to the same optimum); ``nfev`` counts both stages.
    fit_offset : bool
        Also fit a constant offset on each angle sensor's reading (rad, the reading minus the
        angle; :attr:`OEFit.offset`), a nuisance like the initial state: the bounds then hold
        for a record whose sensors' zero is not known (k's above all). Off by default: the
        fit's :class:`OffsetTest` says when a record needs it.

    Raises
    ------
    NotIdentifiableError
        When the record holds too few samples.
    SolverError
        When the integrator fails for every start.
    """
    g = gripper if gripper is not None else GripperParams()
    cls = model_class(choice("oe: model", model, tuple(LOG_BOUNDS)))
    choice("oe: hold", hold, HOLDS)
    nsub = oe_substeps(record.dt, g) if nsub is None else integer("oe: nsub", nsub, lo=1, hi=10_000)
    nx = 4 + cls.n_extra
    if record.n < 4 * (len(cls.param_names) + nx):
        raise NotIdentifiableError(f"{record.source}: {record.n} samples cannot determine {len(cls.param_names)} "
                                   f"tissue parameters and the initial state; record longer")
    if sigma_theta is None:
        floor = noise_floor(record)
        rms = _scale_floor(record.theta)
        sigma = tuple(max(s, 1e-9 * rms) for s in floor)
        refine = True
    else:
        sigma = pair("oe: sigma_theta", sigma_theta, "rad, theta2 and theta4", positive=True)
        refine = False
    # the band-limited torque of a 'cubic' hold on the fit's grid, once for every problem of this fit
    fine = smooth_torque(np.ascontiguousarray(record.tau), nsub) if hold == "cubic" and nsub > 1 else None
    nfev_pre = 0
    if prefit and start is None and start_state is None and fit_initial_state and record.n >= PREFIT_MIN:
        try:
            pre = fit_output_error(record.window(0, record.n // PREFIT_FRACTION), g, model=cls.model, hold=hold,
                                   sigma_theta=sigma_theta, nsub=nsub, max_nfev=max_nfev, fallback=fallback,
                                   prefit=False, fit_offset=fit_offset)
        except (NotIdentifiableError, SolverError):
            pre = None  # the opening says too little on its own: the whole record's search as without
        if pre is not None and pre.converged:
            start, start_state, nfev_pre = pre.params.copy(), pre.x0, pre.nfev
            # a parameter the opening cannot see (on its bound, or bounded to worse than 100 %) is
            # scanned on the whole record: from the bound the search climbed 4 decades of k in 20
            # whole-record simulations (paper sample 2, 7.7 s)
            vague = np.array([name in pre.at_bound for name in cls.param_names])
            with np.errstate(invalid="ignore"):
                vague |= ~(np.sqrt(np.diag(pre.crlb)) < pre.params)
            if vague.any() and cls.model == "kelvin-voigt":
                # at the integrator's own step (half the fit's at 10 kHz): the scan only picks a
                # start among points a factor 3 apart, and these are whole-record simulations
                start = _scan_start(record, g, cls, hold, pre.sigma_theta if sigma_theta is None else sigma_theta,
                                    default_substeps(record.dt, g), pre.x0, start, vague, project=False)
    x0_guess = _initial_state(record, nx)
    if start_state is not None:
        guess = np.asarray(start_state, float).ravel()
        if guess.shape != (nx,) or not np.isfinite(guess).all():
            raise SettingError(f"oe: start_state must hold {nx} finite numbers (the {cls.model} jaw state), got "
                               f"{np.shape(start_state)}")
        x0_guess = guess
    if start is None:
        # the Kelvin-Voigt regression, for another model matched in force at the record's compression
        # (without it every Hunt-Crossley start but the grid's was arbitrary, and on 7 of 12 records
        # of the recognition benchmark's classes the integrator failed at all of them)
        w = regression_start(record, g, hold)
        if w is not None and cls.model != "kelvin-voigt":
            w = matched_start(cls.model, *w, typical_compression(record, g)) if np.all(w > 0) else None
        start = _positive_start(w if w is not None else [math.nan] * len(cls.param_names), cls)
        if w is not None and cls.model == "kelvin-voigt":
            start = _scan_start(record, g, cls, hold, sigma, nsub, x0_guess, start, ~(np.isfinite(w) & (w > 0)),
                                fine=fine)
    else:
        start = _positive_start(np.asarray(start, float).ravel(), cls)

    def solve(sig, th0, budget):
        prob = _Problem(record, g, cls, hold, sig, nsub, fit_initial_state, x0_guess, fine, fit_offset)
        try:
            return prob, _lsq(prob, th0, budget)
        except SolverError:
            return prob, None

    def pack(p, x0, prob):
        return np.concatenate([np.log(p), x0 / prob.sc if fit_initial_state else [], np.zeros(2 if fit_offset else 0)])

    probe = _Problem(record, g, cls, hold, sigma, nsub, fit_initial_state, x0_guess, fit_offset=fit_offset)
    prob, sol = solve(sigma, pack(start, x0_guess, probe), max_nfev)
    nfev = nfev_pre + (sol.nfev if sol is not None else 0)

    signal = _scale_floor(record.theta)

    def poor(s):
        if s is None:
            return True
        chi2 = 2.0 * s.cost / s.fun.size  # ~1 when the fit reaches the noise
        if not np.isfinite(chi2):
            return True
        if s.status == 0 and chi2 > 4.0:
            # the budget ran out far from the noise: stuck, whatever the noise level's source (an
            # augmented filter's first-window fit of a Zener sample, its noise given, ended at
            # c_m = 1.3e-4 for a true 3e-5 after 60 simulations; from the grid it is at the truth)
            return True
        # on noise-free angles the floor is ~0, and a fit at the integrator's own accuracy (~1e-6 of
        # the signal) is as good as it gets: not a reason for the grid of starts
        rms = float(np.sqrt(np.mean((s.fun.reshape(-1, 2) * np.asarray(sigma)) ** 2)))
        return refine and chi2 > 4.0 and rms > NOISE_FREE_FIT * signal

    def with_offsets(s):
        # the fit with a constant offset on each angle's reading, from ``s`` (they enter linearly:
        # started at the residuals' means, their least-squares values with the rest held); None
        # when it fails or does not reach the noise either
        nonlocal nfev
        if fit_offset or s is None:
            return None
        prob_b = _Problem(record, g, cls, hold, sigma, nsub, fit_initial_state, x0_guess, fine, True)
        try:
            so = _lsq(prob_b, np.concatenate([s.x, s.fun.reshape(-1, 2).mean(axis=0)]), max_nfev)
        except SolverError:
            return None
        nfev += so.nfev
        return None if poor(so) else so

    # a poor fit that the offsets bring to the noise is restarted from there, not from the grid of
    # starts: the grid cannot mend an offset (on a 2 s, 10 kHz record with one of 7 noise std on
    # theta2 it took 450 simulations, 80 s, and ended where it began), and from the offsets' fit the
    # plain one converges in a few (to the same point when the offsets are real; where they are not,
    # it was the better search: a Zener window's fit stuck at k_e 2.9e-4 reached the truth so)
    rescued = with_offsets(sol) if fallback and poor(sol) else None
    if rescued is not None:
        p2, s2 = solve(sigma, rescued.x[:-2], max_nfev)
        nfev += s2.nfev if s2 is not None else 0
        if s2 is not None and s2.cost < sol.cost:
            prob, sol = p2, s2
    elif fallback and poor(sol):
        best = sol
        delta = typical_compression(record, g) if cls.model == "hunt-crossley" else 1e-6
        for cand in _grid_starts(cls, start, delta):
            p2, s2 = solve(sigma, pack(cand, x0_guess, probe), max(8, max_nfev // 4))
            nfev += s2.nfev if s2 is not None else 0
            if s2 is not None and (best is None or s2.cost < best.cost):
                best, prob = s2, p2
        if best is not sol and best is not None:
            prob, sol = solve(sigma, best.x, max_nfev)
            nfev += sol.nfev if sol is not None else 0
    if sol is None:
        raise SolverError(f"{record.source}: the output-error fit failed: the integrator did not converge for any "
                          "start (check the torque units, N m, and the gripper constants)")
    if refine:
        res = sol.fun.reshape(-1, 2) * prob.sigma
        new = tuple(float(max(np.sqrt(np.mean(res[:, j] ** 2)), 1e-12 * _scale_floor(record.theta)))
                    for j in range(2))
        if np.max(np.abs(np.log(np.array(new) / prob.sigma))) > math.log(1.05):
            p2, s2 = solve(new, sol.x, max_nfev)
            nfev += s2.nfev if s2 is not None else 0
            if s2 is not None:
                prob, sol = p2, s2
    th = sol.x
    res = sol.fun.reshape(-1, 2) * prob.sigma  # rad
    n = record.n
    rss = np.sum(res ** 2, axis=0)
    sig_ml = np.sqrt(rss / n)
    loglik = float(-0.5 * n * np.sum(np.log(2 * math.pi * np.maximum(sig_ml, 1e-300) ** 2) + 1.0))
    # covariances at the ML noise level, from the solver's last simulation when it was at the
    # optimum (the log-p block does not depend on how the state's columns are scaled)
    sig_w = np.maximum(sig_ml, 1e-300)
    rep_log, fisher_log, offset = _covariances(prob, th, (res / sig_w).ravel(), sig_w, test=not fit_offset)
    p, x0 = prob.unpack(th, x0_guess)
    lo, hi = prob.bounds()
    at_bound = tuple(name for i, name in enumerate(cls.param_names)
                     if th[i] <= lo[i] + 1e-6 or th[i] >= hi[i] - 1e-6)
    D = np.outer(p, p)
    rep_log, fisher_log = 0.5 * (rep_log + rep_log.T), 0.5 * (fisher_log + fisher_log.T)
    return OEFit(tissue=cls.from_array(p), params=p, cov=rep_log * D, crlb=fisher_log * D, x0=np.asarray(x0, float),
                 sigma_theta=(float(sig_ml[0]), float(sig_ml[1])), hold=hold, loglik=loglik, n=n,
                 residual=res, nfev=int(nfev), at_bound=at_bound, converged=bool(sol.status > 0),
                 offset_test=None if fit_offset else offset,
                 offset=tuple(float(v) for v in prob.offset(th)) if fit_offset else None)


@register("oe")
class OutputError(BatchEstimator):
    """Output-error (maximum-likelihood) fit of the tissue parameters and the initial jaw state.

    Parameters
    ----------
    model : {'kelvin-voigt', 'hunt-crossley', 'zener'}
        The tissue model (default Kelvin-Voigt: c N s/m, k N/m).
    sigma_theta : float or (float, float), optional
        Angle noise std, rad; by default the calibrated (maximum-likelihood) value.
    hold : {'zoh', 'linear', 'cubic'}, optional
        Torque hold; by default the calibrated one.
    substeps : int, optional
        Integrator steps per sample; by default enough for the jaw resonance.
    fit_initial_state : bool
        Fit the initial jaw state too (default True).

    Notes
    -----
    The history it writes is constant in t: the fit uses the whole record. Its covariance is the
    record's Cramér-Rao bound or, when the residuals show a model error, the larger sandwich
    covariance (module docstring).
    """

    def __init__(self, *, model: str = "kelvin-voigt", sigma_theta: float | tuple[float, float] | None = None,
                 hold: str | None = None, substeps: int | None = None, fit_initial_state: bool = True) -> None:
        choice("OutputError.model", model, tuple(LOG_BOUNDS))
        if sigma_theta is not None:
            sigma_theta = pair("OutputError.sigma_theta", sigma_theta, "rad, theta2 and theta4", positive=True)
        if hold is not None:
            choice("OutputError.hold", hold, HOLDS)
        if substeps is not None:
            substeps = integer("OutputError.substeps", substeps, lo=1, hi=10_000)
        if not isinstance(fit_initial_state, bool):
            raise SettingError(f"OutputError.fit_initial_state must be True or False, got {fit_initial_state!r}")
        self._settings = {"model": model, "sigma_theta": sigma_theta, "hold": hold, "substeps": substeps,
                          "fit_initial_state": fit_initial_state}
        self._context: Context | None = None
        self._fit: OEFit | None = None

    @property
    def param_names(self) -> tuple[str, ...]:
        return model_class(self._settings["model"]).param_names

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise SettingError(f"OutputError.reset needs an estimators.Context, got {context!r}")
        self._context = context
        self._fit = None

    def _need(self) -> OEFit:
        if self._fit is None:
            raise SettingError("OutputError: call reset(context) and fit(record) before reading the estimate")
        return self._fit

    def fit(self, record: Record) -> BatchResult:
        if self._context is None:
            raise SettingError("OutputError: call reset(context) before fit(record)")
        s, ctx = self._settings, self._context
        cal = ctx.calibration
        hold = s["hold"] or (cal.hold if cal is not None else None)
        if hold is None:
            ctx.need_calibration("OutputError", "hold")
        sigma = s["sigma_theta"]
        if sigma is None and cal is not None and cal.initial is not None:
            sigma = cal.sigma_theta  # the calibration's own output-error fit: already the ML noise level
        start = state = None
        if cal is not None and cal.initial is not None and cal.model == s["model"]:
            start = cal.initial  # the calibration's fit of this model (with its state: 1-2 simulations)
            if cal.initial_state is not None and len(cal.initial_state) == 4 + model_class(s["model"]).n_extra:
                state = cal.initial_state
        # a record whose sensors' offsets the calibration fitted (and the runner took off): fitted
        # again here, from zero, so that the covariance counts them as the bound does
        offset = cal is not None and cal.sensor_offset is not None
        fit = fit_output_error(record, ctx.gripper, model=s["model"], hold=hold, sigma_theta=sigma, start=start,
                               start_state=state, nsub=s["substeps"], fit_initial_state=s["fit_initial_state"],
                               fit_offset=offset)
        self._fit = fit
        n = record.n
        return BatchResult(np.tile(fit.params, (n, 1)), np.tile(fit.cov, (n, 1, 1)), fit.residual)

    @property
    def result(self) -> OEFit:
        """The last fit (parameters, covariances, noise level, likelihood, residuals)."""
        return self._need()

    @property
    def estimate(self) -> np.ndarray:
        return self._need().params.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self._need().cov.copy()

    @property
    def residual(self) -> np.ndarray:
        return self._need().residual[-1].copy()

