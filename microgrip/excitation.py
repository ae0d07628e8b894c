"""Excitation design: the dither that makes a record most informative about the tissue.

``design_excitation(tissue, ...)`` chooses a multisine torque on jaw 2 (frequencies, amplitudes,
phases) and its static offset that maximise the determinant of the Fisher information of the
tissue parameters at a prior guess (local D-optimal design), within the comb drive's torque limit
(``|tau2| <= tau_max`` at every sample, offset included), the compression bound (``u >= u_min``
over the whole simulated response) and, by default, two more that keep the experiment physical
(:class:`Limits`): the jaws keep squeezing the sample (``u <= 0``) and swing no further than the
torque limit could hold a free jaw (``|theta| <= tau_max / k2``). Open loop the result is a torque
record to replay; under the safe grip it is a dither added to the controller's tau2.

Method
------
1. *Linearisation.* Around the operating point that the offset (open loop) or the grip's
   set-point (safe grip) holds, the response is linear in the dither to ~1 % at the amplitudes
   the limits allow. The state matrix is the analytic Jacobian of
   :func:`microgrip.dynamics.jacobian_core` (python-control's ``linearize`` takes one absolute
   step for states of very different scales; the tests check the two agree), the frequency
   responses ``tau2 -> (theta2, theta4, u)`` follow from it, and their derivatives w.r.t. log p by
   central differences of the whole chain (operating point, Jacobian, response) in log p, so the
   shift of the operating point with p is included.
2. *Per-frequency information.* A tone ``a cos(2 pi f t + phi)`` gives, per sample, the Fisher
   information ``(a^2/2) M(f)`` with ``M(f) = sum_j Re(dG_j^H dG_j) / sigma_j^2`` (dG_j the
   derivative of the response of angle j); the static state gives ``M0 = s^T s / sigma^2`` (s the
   derivative of the static angles at the offset); a sampled torque replayed with linear
   interpolation reaches the plant with the gain ``sinc^2(f / rate)``. Distinct tones are orthogonal over whole
   periods, so a multisine of powers P_i = a_i^2 / 2 over N samples has
   ``F ~ N (M0 + sum_i P_i M(f_i))``.
3. *D-optimal powers.* The peak limits are replaced by power costs, channel c (torque, u, theta2,
   theta4) costing ``P |H_c(f)|^2 / b_c^2`` (b_c the room the operating point leaves), mixed as
   ``cost(f) = sum_c alpha_c |H_c(f)|^2 / b_c^2`` (the Lagrangian of the constraints; the mix
   alpha is searched). For each mix the weights on a frequency grid come from the multiplicative
   algorithm (Titterington 1976; monotone for D-optimality, Yu 2010, Ann. Statist. 38:1593), the
   offset's information a fixed prior term, with a step-halving safeguard that keeps log det
   increasing. Runs of adjacent supported frequencies are merged into single tones (on a peak
   budget one tone beats two close ones that beat against each other).
4. *Phases and scale.* Phases minimise the largest one-sided peak ratio over all channels and
   the record's samples (a smooth log-sum-exp surrogate, L-BFGS from Schroeder's and random
   starts); the amplitudes are then scaled to the largest the linear response allows. The offset
   (open loop: grid plus golden section) and the mix are chosen on the resulting log det.
5. *Verification on the exact model.* The designed torque, faded in by a raised cosine (no step
   to ring the jaw resonance), is simulated by :func:`microgrip.integrate.simulate_record` (under
   the safe grip by :func:`microgrip.simulate.simulate`); the dither is scaled to the limits of
   the *simulated* response (secant steps: it is nearly linear in the scale), and the reported
   bound is the record's Cramer-Rao bound from the exact sensitivities d x_n / d(x0, log p), the
   initial state a nuisance (as in ``estimators.bounds``).

The yardstick is the simulator's default open-loop multisine (:data:`DEFAULT_INPUT`): as it is,
scaled up (offset and tones together) to the same torque, compression and angle limits but not to
contact (:func:`default_bounds`: it then pulls the sample in tension), scaled to the designed
record's RMS torque (:func:`default_bounds_rms`; its response then exceeds the limits), and at
the same limits (:func:`default_bounds_same_limits`): its tones faded in like the design's dither
and scaled, its static offset re-chosen on the same criterion, so that its simulated response
keeps every limit the design keeps, contact included. The last is the fair comparison. Its small
tones leave its offset room to compress the sample deeper than the design's (whose tone swings u
over the whole range), and k's static information grows with the static compression: on heavily
damped samples, whose damping washes out the jaw resonance that carries k's dynamic information,
its k bound is close to or below the design's (``benchmarks/bench_excitation.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.optimize

from .dynamics import jacobian_core
from .errors import SettingError, SolverError
from .integrate import default_substeps, simulate_record
from .kinematics import deformation_core, deformation_gp_core
from .layout import GP_I2, GP_K2
from .params import GripperParams
from .records import MAX_RATE, MAX_SAMPLES, angle_limit, min_rate, n_samples, torque_limit
from .signals import Multisine, Replay, Signal
from .tissue import TissueModel
from .validation import choice, flag, integer, number, pair, show

__all__ = [
    "DEFAULT_INPUT",
    "SAFE_GRIP_DEFAULT",
    "CHANNELS",
    "Limits",
    "LinearModel",
    "FrequencyInformation",
    "ExcitationDesign",
    "operating_point",
    "grip_point",
    "linearise",
    "frequency_information",
    "d_optimal",
    "crest_phases",
    "record_information",
    "default_sigma",
    "scale_to_limits",
    "default_bounds",
    "default_bounds_rms",
    "default_bounds_same_limits",
    "design_excitation",
    "load_dither",
]

#: The simulator's default open-loop input (``microgrip simulate --controller open-loop --input
#: multisine`` with Schroeder phases; the command draws seeded random phases): the yardstick.
DEFAULT_INPUT = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)
#: The default multisine dither under the safe grip (``--controller safe-grip --input multisine``).
SAFE_GRIP_DEFAULT = Multisine(1e-11, 2.0, 200.0, 8)
#: The limited channels, in the order of every per-channel array here.
CHANNELS = ("tau2", "u", "theta2", "theta4")
#: Relative step in log p of the central differences of the frequency responses.
LOG_STEP = 1e-4
#: Crest factor assumed while the D-optimal powers are chosen (phases come after).
CREST_GUESS = 1.5
#: Equivalence-gap tolerance and iteration cap of the multiplicative algorithm on the full grid
#: (the merged support is then refined to 1e-6): the tones matter, not the last digit of the weights.
SEARCH_TOL = 1e-3
SEARCH_ITERATIONS = 200
#: Under the safe grip the design keeps tau2 this far (relative) inside the controller's clipping.
GRIP_TAU_MARGIN = 1e-3


def _mixes() -> list[np.ndarray]:
    """Cost mixes alpha over the channels: vertices, edge midpoints and centre of the simplex."""
    n = len(CHANNELS)
    out = [np.eye(n)[i] for i in range(n)]
    out += [0.5 * (np.eye(n)[i] + np.eye(n)[j]) for i in range(n) for j in range(i + 1, n)]
    out.append(np.full(n, 1.0 / n))
    return out


# ---------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Limits:
    """What the excitation must respect (SI units).

    Parameters
    ----------
    tau_max : float
        Comb-drive torque limit, N m: ``|tau2| <= tau_max`` at every sample, offset included.
    u_min : float
        Compression limit, m (< 0): ``u >= u_min`` over the whole simulated response.
    keep_contact : bool
        Also ``u <= 0`` throughout: the jaws keep squeezing the sample (default). Without it the
        design may pull a Kelvin-Voigt or Zener sample in tension, which a pinched (not glued)
        sample does not follow; Hunt-Crossley contact always needs it.
    theta_max : float, optional
        Largest |theta2|, |theta4|, rad. By default ``tau_max / k2``: no further than the torque
        limit could hold a free jaw (0.033 rad for the defaults). Without it the design drives the
        jaws' in-phase resonance (zeta ~ 0.01) to swings of ~0.1 rad, where the jaws nearly meet
        and nothing is linear any more. ``inf`` switches it off.
    margin : float
        Fraction of each range kept in reserve against the difference between this simulation and
        another engine's (default 0.5 %).
    """

    tau_max: float = 1e-8
    u_min: float = -30e-6
    keep_contact: bool = True
    theta_max: float | None = None
    margin: float = 0.005

    def __post_init__(self) -> None:
        g = GripperParams()
        number("Limits.tau_max", self.tau_max, positive=True, hi=torque_limit(g), unit="N m")
        u = number("Limits.u_min", self.u_min, unit="m")
        if not u < 0:
            raise SettingError(f"Limits.u_min is a compression limit and must be < 0 m, got {show(self.u_min)}")
        if u <= -g.u_hat:
            raise SettingError(f"Limits.u_min = {show(u)} m would squeeze the {g.u_hat:g} m sample to nothing: give a "
                               f"compression limit above -u_hat = {-g.u_hat:g} m")
        flag("Limits.keep_contact", self.keep_contact)
        if self.theta_max is not None and not (isinstance(self.theta_max, float) and self.theta_max == math.inf):
            number("Limits.theta_max", self.theta_max, positive=True, hi=angle_limit(g), unit="rad")
        number("Limits.margin", self.margin, nonneg=True, hi=0.5)

    @property
    def u_max(self) -> float:
        """Largest allowed deformation, m (0 with contact kept, else unbounded)."""
        return 0.0 if self.keep_contact else math.inf

    def angle_bound(self, gripper: GripperParams | None = None) -> float:
        """The |theta| limit in rad (``theta_max``, or ``tau_max / min(k2, k4)``)."""
        if self.theta_max is not None:
            return float(self.theta_max)
        g = gripper or GripperParams()
        return self.tau_max / min(g.k2, g.k4)

    def bounds(self, gripper: GripperParams | None = None, *, margin: bool = True,
               grip: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) limit of each of :data:`CHANNELS`, with the margin taken off (or not)."""
        m = self.margin if margin else 0.0
        th = self.angle_bound(gripper) * (1.0 - m)
        t = self.tau_max * (1.0 - GRIP_TAU_MARGIN if grip else 1.0)
        du = m * -self.u_min
        lo = np.array([-t, self.u_min + du, -th, -th])
        hi = np.array([t, self.u_max - du if self.keep_contact else math.inf, th, th])
        return lo, hi

    def to_dict(self, gripper: GripperParams | None = None) -> dict:
        return {"tau_max_Nm": self.tau_max, "u_min_m": self.u_min, "keep_contact": self.keep_contact,
                "theta_max_rad": self.angle_bound(gripper), "margin": self.margin}


# ---------------------------------------------------------------------------------------------
# Operating points and linearisation
# ---------------------------------------------------------------------------------------------
def _nx(tissue: TissueModel) -> int:
    return 4 + type(tissue).n_extra


def _jac(tissue: TissueModel, gp: np.ndarray, x: np.ndarray, tau2: float):
    """(x_dot, d x_dot / d(x, log p)) of the gripper at state ``x`` with torques (tau2, 0)."""
    p = tissue.as_array()
    nx, n_p = len(x), len(p)
    n_extra = nx - 4
    jac = np.zeros((nx, nx + n_p))
    pcx = np.zeros(n_p, dtype=complex)
    dfp, dgp = np.zeros(n_p), np.zeros(n_p)
    xm = float(x[4]) if n_extra else 0.0
    a2, a4, g = jacobian_core(tissue.model_id, p, pcx, gp, float(x[0]), float(x[1]), float(x[2]), float(x[3]), xm,
                              float(tau2), 0.0, n_extra, n_p, dfp, dgp, jac)
    f = np.array([x[2], x[3], a2, a4, g][:nx], dtype=float)
    return f, jac


def operating_point(tissue: TissueModel, tau2: float, gripper: GripperParams | None = None) -> np.ndarray:
    """The jaws' rest state under a constant torque ``tau2`` on jaw 2 (tau4 = 0), SI (nx,).

    Rates and Zener's Maxwell force are zero at rest; the angles solve the static balance
    (``scipy.optimize.root`` on the angles scaled by tau2 / k2, analytic Jacobian).
    """
    g = gripper or GripperParams()
    gp = g.as_array()
    nx = _nx(tissue)
    tau2 = float(tau2)
    x = np.zeros(nx)
    if tau2 == 0.0:
        return x
    sc = abs(tau2) / gp[GP_K2]

    def fun(z):
        x[:] = 0.0
        x[:2] = z * sc
        f, J = _jac(tissue, gp, x, tau2)
        return f[2:4] * gp[GP_I2] / (gp[GP_K2] * sc), J[2:4, :2] * gp[GP_I2] / gp[GP_K2]

    sol = scipy.optimize.root(fun, np.array([math.copysign(1.0, tau2), 0.0]), jac=True, method="hybr",
                              options={"xtol": 1e-13})
    # the residual is the torque imbalance relative to tau2: 1e-10 of it is far below any signal
    if not np.all(np.isfinite(sol.fun)) or np.max(np.abs(sol.fun)) > 1e-10:
        raise SolverError(f"excitation: no static operating point under tau2 = {tau2:g} N m ({sol.message})")
    x[:] = 0.0
    x[:2] = sol.x * sc
    return x.copy()


def grip_point(tissue: TissueModel, th4_ref: float, gripper: GripperParams | None = None) -> tuple[np.ndarray, float]:
    """The rest state at which jaw 4 sits at ``th4_ref`` (the safe grip's steady state) and the torque
    on jaw 2 that holds it: (x (nx,), tau2 N m).

    Jaw 4's balance ``k4 th4 = s4 F`` fixes th2 (bracketed between the neutral position and a
    closing of 0.05 rad, where the jaws meet), jaw 2's gives the torque.
    """
    g = gripper or GripperParams()
    gp = g.as_array()
    nx = _nx(tissue)
    th4_ref = float(th4_ref)
    x = np.zeros(nx)

    def resid(th2):
        x[:] = 0.0
        x[0], x[1] = th2, th4_ref
        f, _ = _jac(tissue, gp, x, 0.0)
        return f[3] * gp[GP_I2] / gp[GP_K2]

    lo, hi = -0.05, 0.0
    if np.sign(resid(lo)) == np.sign(resid(hi)):
        raise SettingError(f"design-excitation: under the safe grip no position of jaw 2 holds jaw 4 at th4_ref = "
                           f"{th4_ref:g} rad for this sample (too soft for the set-point)")
    th2 = scipy.optimize.brentq(resid, lo, hi, xtol=1e-16, rtol=1e-13)
    x[:] = 0.0
    x[0], x[1] = th2, th4_ref
    f, _ = _jac(tissue, gp, x, 0.0)
    return x.copy(), float(-f[2] * gp[GP_I2])


@dataclass(frozen=True)
class LinearModel:
    """The gripper linearised at a rest state: ``x' = A x + B tau2``, ``(theta2, theta4, u) = C x``."""

    x: np.ndarray
    tau2: float
    u: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def response(self, freqs) -> np.ndarray:
        """Frequency responses tau2 -> (theta2, theta4, u) at ``freqs`` Hz, (nf, 3) complex."""
        return _freqresp(self.A, self.B, self.C, np.asarray(freqs, float))

    def ss(self):
        """The model as a python-control state space ``control.ss`` (input tau2 in N m; outputs
        theta2, theta4 in rad and u in m; states the deviations from ``x``)."""
        import control as ct

        return ct.ss(self.A, self.B[:, None], self.C, np.zeros((3, 1)), inputs=["tau2"],
                     outputs=["theta2", "theta4", "u"])


def _freqresp(A, B, C, freqs):
    nx = A.shape[0]
    s = 2j * np.pi * np.asarray(freqs, float)
    M = s[:, None, None] * np.eye(nx)[None] - A[None]
    rhs = np.broadcast_to(B.astype(complex)[None, :, None], (len(s), nx, 1))
    return np.linalg.solve(M, rhs)[..., 0] @ C.T


def linearise(tissue: TissueModel, x, tau2: float, gripper: GripperParams | None = None) -> LinearModel:
    """:class:`LinearModel` at the rest state ``x`` with torque ``tau2`` (analytic Jacobian)."""
    g = gripper or GripperParams()
    gp = g.as_array()
    x = np.asarray(x, float)
    nx = len(x)
    _, J = _jac(tissue, gp, x, tau2)
    B = np.zeros(nx)
    B[2] = 1.0 / gp[GP_I2]
    u, s2, s4 = deformation_gp_core(float(x[0]), float(x[1]), gp)
    C = np.zeros((3, nx))
    C[0, 0] = C[1, 1] = 1.0
    C[2, 0], C[2, 1] = s2, -s4
    return LinearModel(x.copy(), float(tau2), float(u), J[:, :nx].copy(), B, C)


def _closed_loop(lin: LinearModel, ctrl):
    """(A, B, C, D) of plant + SafeGrip (unsaturated, off the guard: PI on the filtered th4) for the
    dither r; outputs (theta2, theta4, u, tau2)."""
    nx = lin.A.shape[0]
    kp, ki, wf = ctrl.kp, ctrl.ki, ctrl.filter_frequency
    iz, i_f, i_fd = nx, nx + 1, nx + 2
    A = np.zeros((nx + 3, nx + 3))
    A[:nx, :nx] = lin.A
    A[:nx, iz] += lin.B          # tau2 = kp (ref - th4f) + z + r
    A[:nx, i_f] += -kp * lin.B
    A[iz, i_f] = -ki             # z' = ki (ref - th4f)
    A[i_f, i_fd] = 1.0           # th4f'' = wf^2 (th4 - th4f) - 2 wf th4f'
    A[i_fd, 1] = wf * wf
    A[i_fd, i_f] = -wf * wf
    A[i_fd, i_fd] = -2.0 * wf
    B = np.zeros(nx + 3)
    B[:nx] = lin.B
    C = np.zeros((4, nx + 3))
    C[:3, :nx] = lin.C
    C[3, iz], C[3, i_f] = 1.0, -kp
    return A, B, C, np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FrequencyInformation:
    """Per-sample Fisher information of dither tones at ``freqs`` and of the static state (SI).

    ``M[i]`` (p, p): information on log p per sample per unit power (a^2 / 2, (N m)^2) of a tone at
    ``freqs[i]``; ``M0`` (p, p): that of the static state per sample; ``H`` (nf, 4): the dither's
    transfer to each of :data:`CHANNELS` (tau2: 1 in open loop, the loop's sensitivity under the
    safe grip; u in m, angles in rad, per N m); ``y_op`` (4,): the channels' values at the
    operating point; ``x_op``: its state; ``settle``: the slowest time constant of the (closed-loop)
    linearisation, s.
    """

    freqs: np.ndarray
    M: np.ndarray
    M0: np.ndarray
    H: np.ndarray
    y_op: np.ndarray
    x_op: np.ndarray
    settle: float

    @property
    def tau_op(self) -> float:
        return float(self.y_op[0])

    @property
    def u_op(self) -> float:
        return float(self.y_op[1])


def frequency_information(tissue: TissueModel, freqs, sigma, *, tau0: float = 0.0, grip=None,
                          gripper: GripperParams | None = None, step: float = LOG_STEP,
                          rate: float | None = None) -> FrequencyInformation:
    """:class:`FrequencyInformation` of ``tissue`` at the offset ``tau0`` (open loop) or under the
    safe grip ``grip`` (a :class:`~microgrip.controller.SafeGrip`, whose set-point fixes the
    operating point), angle noise ``sigma`` (theta2, theta4) rad.

    ``rate`` (Hz): the torque (open loop) or dither (safe grip) is a record sampled at ``rate`` and
    interpolated linearly between samples (``simulate_record``'s 'linear' hold, ``Replay``). The
    triangle kernel passes a tone at f with the real gain ``sinc^2(f / rate)`` (0.984 at 700 Hz and
    10 kHz: 3 % of the information), which multiplies the dither's path into the plant; its images
    at ``rate +- f`` lie far above the jaw resonance and are ignored. ``None``: a continuous dither.

    The estimator knows the recorded torque, so the sensitivities are those of the open-loop plant
    at the operating torque in both cases (its operating point moving with p at that torque);
    under the safe grip a dither tone reaches the plant through the loop's transfer ``H_tau``, so
    its information is ``|H_tau|^2`` times the plant's.
    """
    g = gripper or GripperParams()
    freqs = np.asarray(freqs, float)
    sig = np.asarray(pair("frequency_information: sigma", sigma, "theta2, theta4 rad", positive=True), float)
    p = tissue.as_array()
    cls = type(tissue)
    if grip is None:
        tau_op = float(tau0)
        x_op = operating_point(tissue, tau_op, g)
    else:
        x_op, tau_op = grip_point(tissue, grip.th4_ref, g)
    lin = linearise(tissue, x_op, tau_op, g)
    Hp = lin.response(freqs)  # theta2, theta4, u per N m of tau2
    if rate is None:
        hold = np.ones(len(freqs))
    else:
        rate = number("frequency_information: rate", rate, positive=True, unit="Hz")
        hold = np.sinc(freqs / rate) ** 2
    if grip is None:
        # the recorded torque samples are the tones themselves; the plant sees the interpolation
        H_tau = np.ones(len(freqs), complex)
        Hp = Hp * hold[:, None]
        A = lin.A
    else:
        A, B, C, D = _closed_loop(lin, grip)
        H_tau = (_freqresp(A, B, C, freqs) + D[None, :])[:, 3] * hold
    rate = -np.linalg.eigvals(A).real
    settle = float(1.0 / np.min(rate)) if np.all(rate > 0) else math.inf
    n_p = len(p)
    dG = np.empty((len(freqs), 2, n_p), complex)
    ds = np.empty((2, n_p))
    for j in range(n_p):
        out = []
        for sgn in (1.0, -1.0):
            q = p.copy()
            q[j] *= math.exp(sgn * step)
            tq = cls.from_array(q)
            xq = operating_point(tq, tau_op, g)
            out.append((xq[:2], linearise(tq, xq, tau_op, g).response(freqs)[:, :2]))
        ds[:, j] = (out[0][0] - out[1][0]) / (2 * step)
        dG[:, :, j] = (out[0][1] - out[1][1]) / (2 * step)
    if grip is None:
        dG *= hold[:, None, None]
    Gs = dG / sig[None, :, None]
    M = np.einsum("fja,fjb->fab", Gs.conj(), Gs).real * (np.abs(H_tau) ** 2)[:, None, None]
    ss = ds / sig[:, None]
    H = np.column_stack([H_tau, Hp[:, 2] * H_tau, Hp[:, 0] * H_tau, Hp[:, 1] * H_tau])
    y_op = np.array([tau_op, lin.u, x_op[0], x_op[1]])
    return FrequencyInformation(freqs, M, ss.T @ ss, H, y_op, x_op, settle)


# ---------------------------------------------------------------------------------------------
# D-optimal weights
# ---------------------------------------------------------------------------------------------
def _logdet(F: np.ndarray) -> float:
    sign, val = np.linalg.slogdet(F)
    return float(val) if sign > 0 else -math.inf


def d_optimal(M, F0=None, *, iterations: int = 3000, tol: float = 1e-6, weights=None):
    """D-optimal weights of the candidates ``M`` (K, p, p) on the simplex: max log det(F0 + sum w_i M_i).

    The multiplicative algorithm ``w_i <- w_i d_i / sum_j w_j d_j`` with ``d_i = tr(F^-1 M_i)``
    (Titterington 1976), which increases log det monotonically when F0 = 0 (Yu 2010). With a
    prior term F0 a step that would decrease it is halved until it does not (the multiplicative
    direction is an ascent direction: its directional derivative is the w-variance of d over its
    mean). Stops when the largest d_i exceeds the weighted mean by less than ``tol`` (relative:
    the Kiefer-Wolfowitz equivalence gap), or after ``iterations``.

    Returns
    -------
    (weights (K,), history): ``history`` holds log det (in internally scaled units: differences
    are meaningful) at the start and after every step; it never decreases.
    """
    M = np.asarray(M, float)
    K, q, _ = M.shape
    F0 = np.zeros((q, q)) if F0 is None else np.asarray(F0, float)
    # scale the parameters so that the average candidate is O(1) (det changes by a constant)
    d = np.sqrt(np.maximum(np.einsum("kaa->a", M) / K + np.diag(F0), 1e-300))
    Ms = (M / np.outer(d, d)[None]).reshape(K, q * q)  # flattened: F = F0 + w @ Ms
    F0s = (F0 / np.outer(d, d)).ravel()
    w = np.full(K, 1.0 / K) if weights is None else np.asarray(weights, float) / np.sum(weights)
    F = F0s + w @ Ms
    cur = _logdet_flat(F, q)
    hist = [cur]
    for _ in range(iterations):
        Finv = _inv_flat(F, q)
        if Finv is None:
            break
        dk = Ms @ Finv  # tr(F^-1 M_k), F^-1 symmetric
        mean = float(w @ dk)
        if not mean > 0 or dk.max() <= mean * (1.0 + tol):
            break
        target = w * dk / mean
        t = 1.0
        while True:
            wn = w + t * (target - w)
            Fn = F0s + wn @ Ms
            new = _logdet_flat(Fn, q)
            if new >= cur or t < 1e-8:
                break
            t *= 0.5
        if new < cur:
            break
        w, F, cur = wn, Fn, new
        hist.append(cur)
    return w, np.array(hist)


def _neg_log_trace(F: np.ndarray, W: np.ndarray | None = None):
    """(-log tr(W F^-1), F^-1) of a positive definite F (W = I by default); (-inf, None) otherwise."""
    try:
        if np.linalg.eigvalsh(F)[0] <= 0:
            return -math.inf, None
        inv = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        return -math.inf, None
    tr = float(np.trace(inv if W is None else W @ inv))
    return (-math.log(tr), inv) if tr > 0 and math.isfinite(tr) else (-math.inf, None)


def a_optimal(M, F0=None, *, iterations: int = 3000, tol: float = 1e-6, weights=None):
    """A-optimal weights of the candidates ``M`` (K, p, p) on the simplex: min tr((F0 + sum w_i M_i)^-1).

    With ``M`` the information on log parameters, the trace is the sum of the parameters'
    squared relative errors: the design that serves every parameter, where D-optimality (the
    volume of the confidence ellipsoid) is content to make one parameter very precise and leave
    the other as it was. The multiplicative algorithm ``w_i <- w_i (g_i / sum_j w_j g_j)^(1/2)``,
    ``g_i = tr(F^-1 M_i F^-1)`` (Silvey, Titterington and Torsney 1978; monotone for A-optimality
    with the exponent 1/2, Yu 2010), with the step-halving safeguard of :func:`d_optimal` for
    the prior term F0. Stops at the equivalence gap ``tol`` (relative) or after ``iterations``.

    Returns
    -------
    (weights (K,), history): ``history`` holds -log tr(F^-1) at the start and after every step
    (internally scaled units: differences are meaningful); it never decreases.
    """
    M = np.asarray(M, float)
    K, q, _ = M.shape
    F0 = np.zeros((q, q)) if F0 is None else np.asarray(F0, float)
    # scale as d_optimal does; the trace then weighs parameter a by 1 / d_a^2 (F = D F_s D)
    d = np.sqrt(np.maximum(np.einsum("kaa->a", M) / K + np.diag(F0), 1e-300))
    Ms = M / np.outer(d, d)[None]
    F0s = F0 / np.outer(d, d)
    Wt = np.diag(1.0 / d ** 2)
    w = np.full(K, 1.0 / K) if weights is None else np.asarray(weights, float) / np.sum(weights)

    def crit(F):
        return _neg_log_trace(F, Wt)

    F = F0s + np.einsum("k,kab->ab", w, Ms)
    cur, inv = crit(F)
    hist = [cur]
    for _ in range(iterations):
        if inv is None:
            break
        G = inv @ Wt @ inv
        gk = np.einsum("ab,kba->k", G, Ms)
        mean = float(w @ gk)
        if not mean > 0 or gk.max() <= mean * (1.0 + tol):
            break
        target = w * np.sqrt(np.maximum(gk, 0.0) / mean)
        target /= target.sum()
        t = 1.0
        while True:
            wn = w + t * (target - w)
            Fn = F0s + np.einsum("k,kab->ab", wn, Ms)
            new, inv_n = crit(Fn)
            if new >= cur or t < 1e-8:
                break
            t *= 0.5
        if new < cur:
            break
        w, F, cur, inv = wn, Fn, new, inv_n
        hist.append(cur)
    return w, np.array(hist)


def _logdet_flat(F: np.ndarray, q: int) -> float:
    """log det of the flattened symmetric (q, q) matrix F (-inf unless positive definite)."""
    if q == 2:
        det = F[0] * F[3] - F[1] * F[2]
        return math.log(det) if det > 0 and F[0] > 0 else -math.inf
    return _logdet(F.reshape(q, q))


def _inv_flat(F: np.ndarray, q: int):
    """Inverse of the flattened (q, q) matrix F, flattened (None if singular)."""
    if q == 2:
        det = F[0] * F[3] - F[1] * F[2]
        if not det != 0:
            return None
        return np.array([F[3], -F[1], -F[2], F[0]]) / det
    try:
        return np.linalg.inv(F.reshape(q, q)).ravel()
    except np.linalg.LinAlgError:
        return None


#: Design criteria (:func:`design_excitation`'s ``criterion``).
CRITERIA = ("d", "a")
_SOLVERS = {"d": d_optimal, "a": a_optimal}


def _score(F: np.ndarray, criterion: str) -> float:
    """The criterion's value of the information ``F`` on log parameters (larger is better): log det
    ('d') or -log of the sum of the squared relative bounds ('a')."""
    return _logdet(F) if criterion == "d" else _neg_log_trace(F)[0]


def _merge(freqs, w, rel: float = 0.08, floor: float = 1e-3):
    """Merge runs of supported grid frequencies within ``rel`` (relative) of each other into one tone
    each (at the run's largest weight); returns indices and their summed weights (normalised)."""
    idx = np.nonzero(w > floor * w.max())[0]
    groups: list[list[int]] = []
    for i in idx:
        if groups and freqs[i] <= freqs[groups[-1][-1]] * (1.0 + rel):
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    keep = np.array([gr[int(np.argmax(w[gr]))] for gr in groups])
    ws = np.array([w[gr].sum() for gr in groups])
    return keep, ws / ws.sum()


# ---------------------------------------------------------------------------------------------
# Phases (crest factor)
# ---------------------------------------------------------------------------------------------
def _peak_ratio(amps, phases, gains, lo, hi, E) -> float:
    c = gains * (amps * np.exp(1j * phases))[None, :]
    y = (c @ E).real  # (m, T)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.maximum(y / hi[:, None], -y / lo[:, None])
    return float(np.nanmax(r))


def crest_phases(freqs, amps, gains, lo, hi, t, *, starts: int = 6, seed: int = 0, optimise: bool = True):
    """Phases minimising the largest one-sided peak ratio of the dither's responses.

    The channel responses are ``y_m(t) = Re(sum_i gains[m, i] amps[i] e^{i(2 pi f_i t + phi_i)})``.

    Parameters
    ----------
    freqs, amps : array_like (K,)
        Tones (Hz) and their amplitudes (any common scale).
    gains : array_like (m, K) complex
        Each channel's response per unit amplitude at each tone.
    lo, hi : array_like (m,)
        Room below and above each channel's operating value (> 0; inf for none).
    t : array_like
        Times at which the peaks count, s.
    starts : int
        Starting points (Schroeder's phases, zeros, then random).
    optimise : bool
        False: only evaluate the starting points (the quick estimate used during the search).

    Returns
    -------
    (phases (K,), ratio): the largest of ``-y/lo``, ``y/hi`` over t and the channels; dividing the
    amplitudes by ``ratio`` puts the binding channel on its limit.
    """
    freqs = np.asarray(freqs, float)
    amps = np.asarray(amps, float)
    K = len(freqs)
    gains = np.asarray(gains, complex).reshape(-1, K)
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    E = np.exp(2j * np.pi * freqs[:, None] * np.asarray(t, float)[None, :])
    if K == 1:
        return np.zeros(1), _peak_ratio(amps, np.zeros(1), gains, lo, hi, E)
    k = np.arange(1, K + 1)
    rng = np.random.default_rng(seed)
    cands = [-np.pi * k * (k - 1) / K, np.zeros(K)] + [rng.uniform(0, 2 * np.pi, K) for _ in range(max(0, starts - 2))]
    inv = np.concatenate([1.0 / hi, -1.0 / lo])  # rows y/hi, then -y/lo
    live = inv != 0
    inv = inv[live]
    m = gains.shape[0]

    def objective(ph, beta):
        c = gains * (amps * np.exp(1j * ph))[None, :]
        y = (c @ E).real
        z = np.concatenate([y, y])[live] * inv[:, None]
        zm = z.max()
        e = np.exp(beta * (z - zm))
        s = e.sum()
        wts = e / s
        # d y_m / d phi_i = Re(i c_mi E_i)
        a = (wts * inv[:, None])  # (r, T)
        rows = np.concatenate([np.arange(m), np.arange(m)])[live]
        grad = np.zeros(K)
        for r_i, ch in enumerate(rows):
            grad += (1j * c[ch][:, None] * E).real @ a[r_i]
        return zm + math.log(s) / beta, grad

    best = (math.inf, cands[0])
    for ph0 in cands:
        ph = ph0.copy()
        if optimise:
            for beta in (30.0, 300.0):
                ph = scipy.optimize.minimize(objective, ph, args=(beta,), jac=True, method="L-BFGS-B",
                                             options={"maxiter": 200}).x
        r = _peak_ratio(amps, ph, gains, lo, hi, E)
        if r < best[0]:
            best = (r, np.mod(ph, 2 * np.pi))
    return best[1], best[0]


# ---------------------------------------------------------------------------------------------
# Exact records: simulation, information, bounds
# ---------------------------------------------------------------------------------------------
def _marginal_cov(F: np.ndarray, n_p: int) -> np.ndarray:
    """The leading (n_p, n_p) block of F^-1 (the rest a nuisance); all inf if F is singular."""
    d = np.sqrt(np.abs(np.diag(F)))
    if not np.all(d > 0):
        return np.full((n_p, n_p), np.inf)
    Fn = F / np.outer(d, d)
    w, v = np.linalg.eigh(Fn)
    if w[0] <= 1e-13 * w[-1]:
        return np.full((n_p, n_p), np.inf)
    return ((v / w) @ v.T)[:n_p, :n_p] / np.outer(d[:n_p], d[:n_p])


def _marginal_var(F: np.ndarray, n_p: int) -> np.ndarray:
    """Diagonal of the leading (n_p, n_p) block of F^-1 (the rest a nuisance); inf if singular."""
    return np.diag(_marginal_cov(F, n_p)).copy()


def _marginal_score(F: np.ndarray, n_p: int, criterion: str) -> float:
    """:func:`_score` of the parameters' marginal information (the inverse of their covariance
    block, the rest of ``F`` a nuisance): -log det of that block ('d') or -log of its trace ('a');
    -inf if ``F`` is singular."""
    C = _marginal_cov(F, n_p)
    if not np.all(np.isfinite(C)):
        return -math.inf
    try:
        return _score(np.linalg.inv(C), criterion)
    except np.linalg.LinAlgError:
        return -math.inf


def _crlb_of(F: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p * np.sqrt(_marginal_var(F, len(p)))


def record_information(tau, rate: float, tissue: TissueModel, sigma, gripper: GripperParams | None = None, *,
                       hold: str = "linear", x0=None, nuisance_x0: bool = True, start: int = 0) -> dict:
    """Exact Fisher information and Cramer-Rao bound of a torque record.

    Simulates ``tau`` (n, 2) (samples at ``rate`` Hz, held by ``hold``) from ``x0`` (rest at
    neutral by default) with exact sensitivities d x_n / d(x0, log p) and sums
    ``J^T J / sigma^2`` over the angle samples from ``start`` on.

    Returns
    -------
    dict with ``F`` (log p first, then x0 when ``nuisance_x0``), ``crlb`` (1-sigma bound of each
    parameter, SI, x0 a nuisance), ``crlb_log`` (of log p), ``states`` (n, nx) and ``u`` (n,) m.
    """
    g = gripper or GripperParams()
    tau = np.ascontiguousarray(tau, dtype=float)
    sig = np.asarray(pair("record_information: sigma", sigma, "theta2, theta4 rad", positive=True), float)
    p = tissue.as_array()
    nx = _nx(tissue)
    x0 = np.zeros(nx) if x0 is None else np.asarray(x0, float)
    h = 1.0 / rate
    states, S = simulate_record(x0, tau, hold, h, default_substeps(h, g), tissue.model_id, p, g.as_array(),
                                want_sens="exact")
    J = S[start:, :2, :] / sig[None, :, None]
    J = np.concatenate([J[:, :, nx:], J[:, :, :nx]], axis=2) if nuisance_x0 else J[:, :, nx:]
    F = np.einsum("nja,njb->ab", J, J)
    var = _marginal_var(F, len(p))
    u, _, _ = deformation_core(states[:, 0], states[:, 1], g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)
    return {"F": F, "crlb_log": np.sqrt(var), "crlb": p * np.sqrt(var), "states": states, "u": u}


def _times(duration: float, rate: float) -> np.ndarray:
    return np.arange(int(round(duration * rate)) + 1) / rate


def _run(tissue, g, t, rate, tau2, grip, signal: Signal | None = None):
    """Simulate a torque (open loop, linear hold) or a dither under the safe grip (``signal`` if
    given, a smooth signal with the samples ``tau2``: LSODA steps over every knot of a Replay).

    Returns (tau (n, 2) applied, Y (n, 4) of :data:`CHANNELS`).
    """
    if grip is None:
        tau = np.column_stack([tau2, np.zeros_like(tau2)])
        h = 1.0 / rate
        states, _ = simulate_record(np.zeros(_nx(tissue)), tau, "linear", h, default_substeps(h, g),
                                    tissue.model_id, tissue.as_array(), g.as_array())
        th2, th4 = states[:, 0], states[:, 1]
        u, _, _ = deformation_core(th2, th4, g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)
    else:
        from .simulate import simulate

        exc = signal if signal is not None else Replay(tuple(t.tolist()), tuple(tau2.tolist()))
        df = simulate(tissue, replace(grip, excitation=exc), gripper=g, duration=float(t[-1]), rate=rate)
        tau = df[["tau2", "tau4"]].to_numpy()
        th2, th4, u = (df[c].to_numpy() for c in ("theta2_true", "theta4_true", "u_true"))
    return tau, np.column_stack([tau[:, 0], u, th2, th4])


def default_sigma(tissue: TissueModel, duration: float, rate: float, gripper: GripperParams | None = None,
                  snr_db: float = 40.0) -> tuple[float, float]:
    """Angle noise std (theta2, theta4) rad: each channel's RMS under :data:`DEFAULT_INPUT` at ``snr_db``
    (40 dB: 1 %), what ``microgrip simulate --controller open-loop --input multisine --snr-db 40``
    adds to that tissue."""
    g = gripper or GripperParams()
    t = _times(duration, rate)
    _, Y = _run(tissue, g, t, rate, DEFAULT_INPUT(t), None)
    rms = np.sqrt(np.mean(Y[:, 2:] ** 2, axis=0))
    f = 10.0 ** (-snr_db / 20.0)
    return float(max(rms[0] * f, 1e-300)), float(max(rms[1] * f, 1e-300))


def _achieved(Y: np.ndarray, limits: Limits, gripper) -> dict:
    lo, hi = limits.bounds(gripper, margin=False)
    return {"max_abs_tau2_Nm": float(np.max(np.abs(Y[:, 0]))), "min_u_m": float(np.min(Y[:, 1])),
            "max_u_m": float(np.max(Y[:, 1])), "max_abs_theta_rad": float(np.max(np.abs(Y[:, 2:]))),
            "within_limits": bool(np.all(Y >= lo[None, :]) and np.all(Y <= hi[None, :]))}


def _fit_scale(tissue, g, limits, t, rate, base, dither, grip, *, s_start=1.0, iterations=8, steady=None,
               signal_of=None):
    """Largest s such that ``base + s dither`` keeps the simulated response within the limits.

    The limits hold at every sample; once the fade-in is over (``steady``, a mask) the design also
    keeps the margin (the fade-in starts at u = 0, on the contact bound). The response is nearly
    linear in s: from the response to ``base`` alone and at the current s, the largest s that the
    linear extrapolation allows is simulated next (secant steps), and the best feasible s is kept.

    ``signal_of(s)``, if given, is the scaled drive as a smooth signal (safe grip).

    Returns (s, tau (n, 2), Y (n, 4)).
    """
    steady = np.ones(len(t), bool) if steady is None else np.asarray(steady, bool)
    lo_m, hi_m = limits.bounds(g, margin=True, grip=grip is not None)
    lo_0, hi_0 = limits.bounds(g, margin=False, grip=grip is not None)
    lo = np.where(steady[:, None], lo_m[None, :], lo_0[None, :])
    hi = np.where(steady[:, None], hi_m[None, :], hi_0[None, :])
    runs: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def run(s):
        if s not in runs:
            sig = signal_of(s) if signal_of is not None else None
            runs[s] = _run(tissue, g, t, rate, base + s * dither, grip, sig)
        return runs[s]

    def ok(Y):
        return bool(np.all(Y >= lo) and np.all(Y <= hi))

    _, Y0 = run(0.0)
    if not ok(Y0):
        what = "the offset alone" if grip is None else "the safe grip alone (its set-point)"
        out = (Y0 < lo) | (Y0 > hi)
        j = int(np.argmax(np.any(out, axis=0)))
        i = int(np.argmax(out[:, j]))  # the first sample out: its bounds (the margin's, in the steady part)
        margin = " (the limits less their margin, which the steady part keeps)" if steady[i] and (
            lo[i, j] != lo_0[j] or hi[i, j] != hi_0[j]) else ""
        raise SettingError(f"design-excitation: no excitation can satisfy the limits: {what} takes {CHANNELS[j]} to "
                           f"[{np.min(Y0[:, j]):.3g}, {np.max(Y0[:, j]):.3g}], outside [{lo[i, j]:.3g}, "
                           f"{hi[i, j]:.3g}]{margin} at t = {t[i]:.4g} s")

    def bound(Ys, s):
        slope = (Ys - Y0) / s
        with np.errstate(divide="ignore", invalid="ignore"):
            s_lo = np.where(slope < 0, (lo - Y0) / slope, np.inf)
            s_hi = np.where(slope > 0, (hi - Y0) / slope, np.inf)
        return float(max(0.0, min(np.nanmin(s_lo), np.nanmin(s_hi))))

    s = s_start
    best = 0.0
    for _ in range(iterations):
        if not s > 0:
            break
        _, Y = run(s)
        feas = ok(Y)
        if feas:
            best = max(best, s)
        s_next = bound(Y, s)
        if feas and s_next <= s * 1.002:
            break
        if not feas and s_next >= s:  # the extrapolation cannot fix it: shrink
            s_next = 0.8 * s
        s = s_next * (1.0 if feas else 0.9995)
    if best == 0.0:
        s = min([x for x in runs if x > 0] or [s_start])
        for _ in range(30):
            s *= 0.7
            if ok(run(s)[1]):
                best = s
                break
    tau, Y = run(best)
    return best, tau, Y


def _crlb_record(tau, rate, tissue, sigma, g, grip):
    return record_information(tau, rate, tissue, sigma, g, hold="linear" if grip is None else "cubic")["crlb"]


def scale_to_limits(signal: Signal, tissue: TissueModel, duration: float, rate: float, limits: Limits,
                    gripper: GripperParams | None = None, *, grip=None):
    """The largest factor s for which ``s * signal`` (sampled, open loop; or as the safe grip's
    dither) keeps every sample of the simulated response within ``limits``.

    Returns (s, tau (n, 2), Y (n, 4) of :data:`CHANNELS`) of the scaled signal.
    """
    g = gripper or GripperParams()
    t = _times(duration, rate)
    d = signal(t)
    peak = float(np.max(np.abs(d)))
    if not peak > 0:
        raise SettingError("scale_to_limits: the signal is zero")
    signal_of = None
    if grip is not None and isinstance(signal, Multisine):  # smooth: LSODA is ~10x faster than on a Replay
        def signal_of(s):
            return replace(signal, amplitude=s * signal.amplitude, offset=s * signal.offset)
    return _fit_scale(tissue, g, limits, t, rate, np.zeros_like(t), d, grip, s_start=limits.tau_max / peak,
                      signal_of=signal_of)


def default_bounds(tissue: TissueModel, duration: float, rate: float, limits: Limits, sigma,
                   gripper: GripperParams | None = None, *, grip=None):
    """Predicted bounds (exact sensitivities) of the default input as it is, and scaled up to ``limits``.

    Open loop :data:`DEFAULT_INPUT` (offset and tones scaled together); under the safe grip
    ``grip`` the default dither :data:`SAFE_GRIP_DEFAULT`. The scaled default is held to the
    torque, compression and angle limits but not to contact (the default itself pulls most samples
    in tension for part of each period). Returns (crlb, crlb_scaled, scale, Y_scaled).
    """
    g = gripper or GripperParams()
    sig = DEFAULT_INPUT if grip is None else SAFE_GRIP_DEFAULT
    t = _times(duration, rate)
    tau, _ = _run(tissue, g, t, rate, sig(t), grip, sig)
    crlb = _crlb_record(tau, rate, tissue, sigma, g, grip)
    s, tau_s, Y = scale_to_limits(sig, tissue, duration, rate, replace(limits, keep_contact=False), g, grip=grip)
    return crlb, _crlb_record(tau_s, rate, tissue, sigma, g, grip), s, Y


def default_bounds_rms(tissue: TissueModel, duration: float, rate: float, rms: float, sigma,
                       gripper: GripperParams | None = None, *, grip=None):
    """Predicted bound (exact sensitivities) of the default input scaled to the RMS torque ``rms``.

    Open loop :data:`DEFAULT_INPUT` (offset and tones scaled together) so that the sampled torque's
    RMS over the record is ``rms`` N m; under the safe grip ``grip`` the dither
    :data:`SAFE_GRIP_DEFAULT` scaled to a dither RMS of ``rms``. The limits are not enforced: this
    is the comparison at equal torque power. Returns (crlb, scale, Y (n, 4) of :data:`CHANNELS`).
    """
    g = gripper or GripperParams()
    rms = number("default_bounds_rms: rms", rms, positive=True, unit="N m")
    sig = DEFAULT_INPUT if grip is None else SAFE_GRIP_DEFAULT
    t = _times(duration, rate)
    d = sig(t)
    s = rms / float(np.sqrt(np.mean(d ** 2)))
    scaled = replace(sig, amplitude=s * sig.amplitude, offset=s * sig.offset)
    tau, Y = _run(tissue, g, t, rate, s * d, grip, scaled)
    return _crlb_record(tau, rate, tissue, sigma, g, grip), s, Y


def _default_same_limits_parts(t: np.ndarray, start: float, ramp: float,
                               grip: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(fade-in of the offset from t = 0, the default's tones (N m) faded in from ``start``) at ``t``
    s, both over ``ramp`` s as in the design's record: the torque (open loop) or dither (safe grip)
    is ``w * offset + scale * tones``. The tones: :data:`DEFAULT_INPUT` without its offset, or
    :data:`SAFE_GRIP_DEFAULT` (``grip``); Schroeder phases."""
    tones = (SAFE_GRIP_DEFAULT if grip else replace(DEFAULT_INPUT, offset=0.0))(t)
    return _fade(t, ramp), _fade(t - start, ramp) * (t >= start) * tones


def _default_same_limits_torque(t: np.ndarray, offset: float, scale: float, start: float, ramp: float,
                                grip: bool = False) -> np.ndarray:
    """tau2 (N m) of the default at the same limits with the static torque ``offset`` (N m) and the
    tones scaled by ``scale`` (under the safe grip, ``grip``: the dither, offset 0)."""
    w, tones = _default_same_limits_parts(t, start, ramp, grip)
    return w * offset + scale * tones


def default_bounds_same_limits(tissue: TissueModel, duration: float, rate: float, limits: Limits, sigma,
                               gripper: GripperParams | None = None, *, grip=None, start: float, ramp: float,
                               offsets: int = 8, criterion: str = "d"):
    """Predicted bound (exact sensitivities) of the default multisine held to every one of ``limits``.

    The yardstick "the default at the same limits": unlike :func:`default_bounds`' scaled default it
    keeps contact (``u <= 0``) when ``limits`` does, as the design does, and its static offset is
    chosen for it rather than scaled with the tones.

    Open loop: the default's 8 tones (:data:`DEFAULT_INPUT` without its offset, Schroeder phases)
    faded in over ``ramp`` from ``start`` (the design's dither start), plus a static closing offset
    faded in over ``ramp`` from t = 0. For each offset on the design's grid (``offsets`` points over
    the feasible closing range, then 4 golden-section steps) the tones are scaled to the largest
    factor whose simulated response keeps every limit (the margin once the fade-in is over), and the
    offset kept is the one whose record scores best on ``criterion`` (the design's: 'd' minus the
    log det, 'a' minus the log trace of the covariance of log p from the exact Fisher information,
    the initial state a nuisance). Hunt-Crossley contact is always kept. Under the safe grip
    ``grip``: the dither :data:`SAFE_GRIP_DEFAULT`, faded in the same way (as it is, from t = 0,
    it would pull the sample in tension before the grip has closed), scaled to every limit; no
    offset (the set-point fixes the operating point).

    Parameters
    ----------
    tissue : TissueModel
        The sample (the design's prior guess).
    duration, rate : float
        Record length (s) and sample rate (Hz).
    limits : Limits
        The limits the design keeps.
    sigma : float or (float, float)
        Angle noise std (theta2, theta4), rad.
    gripper : GripperParams, optional
        The gripper (default constants).
    grip : SafeGrip, optional
        Under the safe grip: the controller (its ``tau_max``, ``u_min`` those of ``limits``).
    start, ramp : float
        When the tones start and how long the fade-ins take, s.
    offsets : int
        Offsets on the grid.
    criterion : {'d', 'a'}
        What the offset maximises (as :func:`design_excitation`'s ``criterion``).

    Returns
    -------
    (crlb, scale, offset, Y)
        The 1-sigma bound of each parameter (SI), the tones' factor on the default's amplitude, the
        static torque (N m; 0 under the safe grip) and the simulated response (n, 4) of
        :data:`CHANNELS`.

    Raises
    ------
    SettingError
        No offset on the grid satisfies the limits (the message says which), or the safe grip's
        set-point alone breaks them.
    """
    g = gripper or GripperParams()
    criterion = choice("default_bounds_same_limits: criterion", criterion, CRITERIA)
    offsets = integer("default_bounds_same_limits: offsets", offsets, lo=1, hi=100)
    if tissue.model == "hunt-crossley":  # no force out of contact: the sample would just let go
        limits = replace(limits, keep_contact=True)
    t = _times(duration, rate)
    w_offset, tones = _default_same_limits_parts(t, start, ramp, grip is not None)
    peak = float(np.max(np.abs(tones)))
    if grip is not None:
        s, tau, Y = _fit_scale(tissue, g, limits, t, rate, np.zeros_like(t), tones, grip, steady=t >= start + ramp,
                               s_start=limits.tau_max / peak)
        return _crlb_record(tau, rate, tissue, sigma, g, grip), float(s), 0.0, Y
    n_p = len(tissue.as_array())
    cache: dict[float, tuple | None] = {}

    def val(tau0):
        tau0 = float(tau0)
        if tau0 not in cache:
            try:
                s, tau, Y = _fit_scale(tissue, g, limits, t, rate, w_offset * tau0, tones, None,
                                       steady=t >= start + ramp, s_start=(limits.tau_max - abs(tau0)) / peak)
            except SettingError:  # the offset alone breaks a limit (the fade-in's overshoot, say)
                cache[tau0] = None
            else:
                info = record_information(tau, rate, tissue, sigma, g, hold="linear")
                cache[tau0] = (_marginal_score(info["F"], n_p, criterion), info["crlb"], s, Y)
        c = cache[tau0]
        return -math.inf if c is None else c[0]

    _refine_offset(val, _offset_grid(tissue, g, limits, offsets), 4)
    tau0 = max((x for x, c in cache.items() if c is not None), key=lambda x: cache[x][0])
    _, crlb, s, Y = cache[tau0]
    return crlb, float(s), tau0, Y


# ---------------------------------------------------------------------------------------------
# The design
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExcitationDesign:
    """A designed excitation and what it is predicted to achieve (SI units).

    Attributes
    ----------
    t, tau2, tau4 : numpy.ndarray
        The torque record. Open loop: the whole torque on jaw 2 (and tau4 = 0), to replay.
        Safe grip: ``tau2`` is the dither to add to the controller's output.
    frequencies, amplitudes, phases : numpy.ndarray
        The tones (Hz, N m, rad of ``sin``); ``offset`` the static torque (N m, open loop). Both
        fade in by a raised cosine over ``ramp`` s: the offset from t = 0, the tones from
        ``dither_start`` s (once the operating point has settled; under the safe grip after the
        set-point ramp too).
    crlb, crlb_linear : numpy.ndarray
        Predicted 1-sigma bound of each parameter on the designed record: from the exact
        sensitivities, and from the linear approximation.
    crlb_default, crlb_default_scaled, default_scale : numpy.ndarray, numpy.ndarray, float
        The same for the default input, as it is and scaled by ``default_scale`` to the limits.
    crlb_default_rms, default_rms_scale : numpy.ndarray, float
        The same for the default input scaled by ``default_rms_scale`` to the designed record's RMS
        torque (open loop: of tau2; safe grip: of the dither), limits not enforced;
        ``achieved_default_rms`` says how far its simulated response goes (usually past them).
    achieved, achieved_default_scaled : dict
        Max |tau2|, min and max u, max |theta| of the simulated responses, and whether they are
        within the limits.
    crlb_default_same_limits : numpy.ndarray or None
        The same for the default at the same limits (:func:`default_bounds_same_limits`): its
        tones scaled by ``default_same_limits_scale`` (a factor on the default's amplitude) and its
        static torque re-chosen (``default_same_limits_offset``, N m; 0 under the safe grip) so that
        its simulated response keeps every limit the design keeps, contact included;
        ``achieved_default_same_limits`` is that response's dict as ``achieved``. None (and nan)
        without ``compare``.
    """

    tissue: TissueModel
    controller: str
    duration: float
    rate: float
    limits: Limits
    sigma_theta: tuple[float, float]
    t: np.ndarray
    tau2: np.ndarray
    tau4: np.ndarray
    frequencies: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray
    offset: float
    ramp: float
    dither_start: float
    crlb: np.ndarray
    crlb_linear: np.ndarray
    crlb_default: np.ndarray
    crlb_default_scaled: np.ndarray
    default_scale: float
    achieved: dict
    achieved_default_scaled: dict
    notes: tuple[str, ...] = ()
    crlb_default_rms: np.ndarray | None = None
    default_rms_scale: float = math.nan
    achieved_default_rms: dict | None = None
    crlb_default_same_limits: np.ndarray | None = None
    default_same_limits_scale: float = math.nan
    default_same_limits_offset: float = math.nan
    achieved_default_same_limits: dict | None = None

    @property
    def rms_torque(self) -> float:
        """RMS of the designed record's tau2 (open loop) or dither (safe grip), N m."""
        return float(np.sqrt(np.mean(self.tau2 ** 2)))

    @property
    def param_names(self) -> tuple[str, ...]:
        return type(self.tissue).param_names

    def signal(self) -> Replay:
        """The designed torque on jaw 2 (or the dither) as a signal for ``OpenLoop``/``SafeGrip``."""
        return Replay(tuple(self.t.tolist()), tuple(self.tau2.tolist()))

    def default_same_limits_signal(self) -> Signal:
        """The default at the same limits as a signal: open loop its whole torque on jaw 2, under
        the safe grip its dither (the record it was bounded on, to replay with ``OpenLoop`` or
        ``SafeGrip(excitation=...)``)."""
        s = self.default_same_limits_scale
        if not math.isfinite(s):
            raise SettingError("the default at the same limits was not computed (design_excitation(compare=False))")
        tau = _default_same_limits_torque(self.t, self.default_same_limits_offset, s, self.dither_start, self.ramp,
                                          self.controller != "open-loop")
        return Replay(tuple(self.t.tolist()), tuple(tau.tolist()))

    def table(self):
        """The record to write: ``t, tau2, tau4`` (open loop) or ``t, tau2_dither`` (safe grip)."""
        import pandas as pd

        if self.controller == "open-loop":
            return pd.DataFrame({"t": self.t, "tau2": self.tau2, "tau4": self.tau4})
        return pd.DataFrame({"t": self.t, "tau2_dither": self.tau2})

    def to_dict(self, gripper: GripperParams | None = None) -> dict:
        def named(v):
            return {n: float(x) for n, x in zip(self.param_names, v, strict=True)}

        m = DEFAULT_INPUT if self.controller == "open-loop" else SAFE_GRIP_DEFAULT
        return {
            "tissue_prior": {"model": self.tissue.model, **self.tissue.as_params()},
            "controller": self.controller,
            "duration_s": self.duration,
            "rate_hz": self.rate,
            "limits": self.limits.to_dict(gripper),
            "sigma_theta_rad": list(self.sigma_theta),
            "design": {
                "frequencies_hz": self.frequencies, "amplitudes_Nm": self.amplitudes, "phases_rad": self.phases,
                "offset_Nm": self.offset, "fade_in_s": self.ramp, "dither_start_s": self.dither_start,
                "waveform": "tau2(t) = w(t) offset + w(t - dither_start) sum_i a_i sin(2 pi f_i t + phi_i), "
                            "w(x) = 0 for x < 0, (1 - cos(pi x / fade_in)) / 2 for x < fade_in, then 1",
            },
            "predicted_crlb": named(self.crlb),
            "predicted_crlb_linear": named(self.crlb_linear),
            "default_input": {"kind": "multisine", "amplitude_Nm": m.amplitude, "f_min_hz": m.f_min,
                              "f_max_hz": m.f_max, "n": m.n, "offset_Nm": m.offset, "phases": "Schroeder"},
            "default_crlb": named(self.crlb_default),
            "default_scaled_crlb": named(self.crlb_default_scaled),
            "default_scale": self.default_scale,
            "rms_torque_Nm": self.rms_torque,
            "default_same_rms_crlb": None if self.crlb_default_rms is None else named(self.crlb_default_rms),
            "default_rms_scale": self.default_rms_scale,
            "achieved_default_same_rms": self.achieved_default_rms,
            "default_same_limits_crlb": None if self.crlb_default_same_limits is None else
            named(self.crlb_default_same_limits),
            "default_same_limits_scale": self.default_same_limits_scale,
            "default_same_limits_offset_Nm": self.default_same_limits_offset,
            "achieved_default_same_limits": self.achieved_default_same_limits,
            "achieved": self.achieved,
            "achieved_default_scaled": self.achieved_default_scaled,
            "notes": list(self.notes),
        }


def _fade(t: np.ndarray, ramp: float) -> np.ndarray:
    w = np.ones_like(t)
    if ramp > 0:
        m = t < ramp
        w[m] = 0.5 * (1.0 - np.cos(np.pi * np.clip(t[m], 0.0, None) / ramp))
    return w


def _grid(duration: float, rate: float, gripper: GripperParams, n: int = 320) -> np.ndarray:
    """Candidate tones: whole periods in the record, log-spaced from 2 periods (at least 0.5 Hz) to
    rate/5 (at most 3 x the jaw resonance), and a dense band around the jaw resonance."""
    f_res = math.sqrt(max(gripper.k2 / gripper.I2, gripper.k4 / gripper.I4)) / (2 * math.pi)
    hi = min(rate / 5.0, 3.0 * f_res)
    lo = min(max(2.0 / duration, 0.5), hi / 10)
    f = np.concatenate([np.geomspace(lo, hi, n), np.linspace(0.6 * f_res, min(1.4 * f_res, hi), n // 2)])
    k = np.unique(np.maximum(np.round(f * duration), 1.0))
    return k / duration


@dataclass(frozen=True)
class _Candidate:
    score: float  # the criterion's value, larger is better (_score)
    info: FrequencyInformation
    keep: np.ndarray
    amps: np.ndarray
    phases: np.ndarray  # of cos: the real part of a e^{i(wt + phi)}
    alpha: np.ndarray

    @property
    def freqs(self) -> np.ndarray:
        return self.info.freqs[self.keep]

    def per_sample(self, scale: float = 1.0) -> np.ndarray:
        """Linear-approximation Fisher information per sample, the dither scaled by ``scale``."""
        return self.info.M0 + np.einsum("k,kab->ab", (scale * self.amps) ** 2 / 2.0, self.info.M[self.keep])


def _room(info: FrequencyInformation, limits: Limits, g, grip: bool):
    """(below, above) excursions of each channel that the operating point leaves to the dither."""
    lo, hi = limits.bounds(g, margin=True, grip=grip)
    return info.y_op - lo, hi - info.y_op


def _design_at(info: FrequencyInformation, limits: Limits, g, t_eval: np.ndarray, max_tones: int, seed: int,
               grip: bool, optimise: bool, criterion: str = "d") -> _Candidate | None:
    """Best dither at one operating point (its static information included), or None if the operating
    point leaves no room. ``optimise``: full phase optimisation (else Schroeder/zero phases)."""
    lo, hi = _room(info, limits, g, grip)
    if not (np.all(lo > 0) and np.all(hi > 0)):
        return None
    b = np.minimum(lo, hi)
    H2 = np.abs(info.H) ** 2 / b[None, :] ** 2  # (nf, 4)
    best = None
    F0 = info.M0 * CREST_GUESS ** 2
    for alpha in _mixes():
        cost = np.maximum(H2 @ alpha, 1e-300)
        Mt = info.M / cost[:, None, None]
        solve = _SOLVERS[criterion]
        w, _ = solve(Mt, F0, tol=SEARCH_TOL, iterations=SEARCH_ITERATIONS)
        keep, wk = _merge(info.freqs, w)
        if len(keep) > max_tones:
            order = np.argsort(wk)[::-1][:max_tones]
            keep, wk = keep[order], wk[order] / wk[order].sum()
        if len(keep) > 1:
            wk, _ = solve(Mt[keep], F0, weights=wk)
            big = wk >= 1e-4 * wk.max()  # tones below 1 % of the largest amplitude carry nothing
            keep, wk = keep[big], wk[big] / wk[big].sum()
        order = np.argsort(info.freqs[keep])
        keep, wk = keep[order], wk[order]
        amps = np.sqrt(2.0 * wk / cost[keep])
        ph, ratio = crest_phases(info.freqs[keep], amps, info.H[keep].T, lo, hi, t_eval, seed=seed, starts=4,
                                 optimise=optimise)
        cand = _Candidate(0.0, info, keep, amps / ratio, ph, alpha)
        cand = replace(cand, score=_score(cand.per_sample(), criterion))
        if best is None or cand.score > best.score:
            best = cand
    return best


def _check_settings(tissue, duration, rate, gripper, limits):
    if not isinstance(tissue, TissueModel):
        raise SettingError(f"design-excitation: tissue must be a tissue model, got {show(tissue)}")
    duration = number("design-excitation: duration", duration, positive=True, unit="s")
    rate = number("design-excitation: rate", rate, positive=True, unit="Hz")
    r_min = min_rate(gripper)
    if rate < r_min:
        raise SettingError(f"design-excitation: rate {rate:g} Hz cannot resolve the jaw resonance: it must be at least "
                           f"{r_min:.4g} Hz (twice the jaws' natural frequency)")
    if rate > MAX_RATE:
        raise SettingError(f"design-excitation: rate {rate:g} Hz is beyond any gripper sensor (at most {MAX_RATE:.0e} "
                           "Hz)")
    n = n_samples(duration, rate)
    if n < 10:
        raise SettingError(f"design-excitation: {duration:g} s at {rate:g} Hz gives {n} samples; at least 10 are "
                           "needed")
    if n > MAX_SAMPLES:  # the design simulates the record, several times: it must fit in memory
        raise SettingError(f"design-excitation: {duration:g} s at {rate:g} Hz gives {n:.4g} samples, more than the "
                           f"{MAX_SAMPLES - 1:.0e} one simulation holds: shorten the duration or lower the rate")
    if not isinstance(limits, Limits):
        raise SettingError(f"design-excitation: limits must be a Limits, got {show(limits)}")
    return duration, rate


def _y_static(tissue, g, tau0) -> np.ndarray:
    x = operating_point(tissue, tau0, g)
    u = float(deformation_gp_core(float(x[0]), float(x[1]), g.as_array())[0])
    return np.array([tau0, u, x[0], x[1]])


def _static_limit(tissue, g, limits) -> float:
    """|tau0| (closing) at which the static state reaches a limit (with margin), N m."""
    lo, hi = limits.bounds(g)

    def slack(v):  # closing further compresses and turns the jaws more; contact only gets easier
        y = _y_static(tissue, g, -v)
        return float(min(y[1] - lo[1], hi[2] - abs(y[2]), hi[3] - abs(y[3])))

    top = limits.tau_max * (1.0 - 1e-9)
    if slack(top) >= 0:
        return top
    if slack(1e-6 * top) < 0:  # even a millionth of the torque limit breaks a limit: nothing to search
        raise SettingError(f"design-excitation: no excitation can satisfy the limits: a closing torque of "
                           f"{1e-6 * top:.3g} N m alone breaks the compression limit u_min = {limits.u_min:g} m or "
                           f"the angle limit theta_max = {hi[2]:.3g} rad: loosen them")
    return scipy.optimize.brentq(slack, 1e-6 * top, top, xtol=1e-24, rtol=1e-10)


def _check_offset(tissue, g, limits, off):
    lo, hi = limits.bounds(g)
    if abs(off) >= limits.tau_max:
        raise SettingError(f"design-excitation: no excitation can satisfy the limits: the offset {off:g} N m alone "
                           f"reaches the torque limit {limits.tau_max:g} N m")
    y = _y_static(tissue, g, off)
    if y[1] <= lo[1]:
        raise SettingError(f"design-excitation: no excitation can satisfy the limits: the offset {off:g} N m alone "
                           f"compresses the sample to u = {y[1]:.3g} m, beyond u_min = {limits.u_min:g} m (with the "
                           f"{limits.margin:.1%} margin)")
    if y[1] >= hi[1]:
        raise SettingError(f"design-excitation: no excitation can satisfy the limits: the offset {off:g} N m does "
                           "not squeeze the sample (u >= 0); give a negative (closing) offset, or allow tension")
    if np.max(np.abs(y[2:])) >= hi[2]:
        raise SettingError(f"design-excitation: no excitation can satisfy the limits: the offset {off:g} N m alone "
                           f"turns a jaw by {np.max(np.abs(y[2:])):.3g} rad, beyond theta_max = {hi[2]:.3g} rad")


def _offset_grid(tissue, g, limits, n_grid) -> list[float]:
    """``n_grid`` static torques (N m, closing) from 2 % (0 if the sample may be pulled in tension;
    Hunt-Crossley contact never may) to 95 % of the feasible range :func:`_static_limit`."""
    top = _static_limit(tissue, g, limits)
    start = 0.0 if (tissue.model != "hunt-crossley" and not limits.keep_contact) else 0.02
    return [float(v) for v in -np.linspace(start, 0.95, n_grid) * top]


def _refine_offset(val, grid, steps: int) -> None:
    """Evaluate ``val`` (larger is better, -inf where infeasible) on ``grid``, then golden section
    between the best grid point's neighbours for ``steps`` steps (``val`` caches what it saw; the
    caller takes the best of it). Raises SettingError if no grid point is feasible."""
    vals = [val(x) for x in grid]
    if not np.isfinite(max(vals)):
        raise SettingError("design-excitation: no excitation satisfies the limits at any offset (the operating point "
                           "uses up the torque, compression or angle range)")
    if len(grid) > 2:
        i = int(np.argmax(vals))
        lo, hi = sorted((grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]))
        phi = (math.sqrt(5.0) - 1.0) / 2.0
        x1, x2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
        for _ in range(steps):
            if val(x1) > val(x2):
                hi, x2 = x2, x1
                x1 = hi - phi * (hi - lo)
            else:
                lo, x1 = x1, x2
                x2 = lo + phi * (hi - lo)


def _search_offset(tissue, g, freqs, sigma, limits, t_eval, max_tones, seed, n_grid, fixed, rate, criterion):
    """Best candidate over the offsets: a grid over the feasible closing range, then golden section
    between the best grid point's neighbours. The search estimates the crest factor with Schroeder
    phases; the phases of the winner are optimised afterwards."""
    grid = [float(fixed)] if fixed is not None else _offset_grid(tissue, g, limits, n_grid)
    cache: dict[float, _Candidate | None] = {}

    def val(tau0):
        tau0 = float(tau0)
        if tau0 not in cache:
            info = frequency_information(tissue, freqs, sigma, tau0=tau0, gripper=g, rate=rate)
            cache[tau0] = _design_at(info, limits, g, t_eval, max_tones, seed, False, False, criterion)
        c = cache[tau0]
        return -math.inf if c is None else c.score

    _refine_offset(val, grid, 6)
    return max((c for c in cache.values() if c is not None), key=lambda c: c.score)


def design_excitation(tissue: TissueModel, *, duration: float, rate: float = 10_000.0, limits: Limits | None = None,
                      controller=None, sigma_theta=None, gripper: GripperParams | None = None,
                      offset: float | None = None, max_tones: int = 6, ramp: float | None = None,
                      offsets: int = 8, seed: int = 0, compare: bool = True, criterion: str = "d") -> ExcitationDesign:
    """Design the D-optimal dither for ``tissue`` (the prior guess); see the module docstring.

    Parameters
    ----------
    tissue : TissueModel
        Prior guess of the sample.
    duration, rate : float
        Record length (s) and sample rate (Hz, at least :func:`microgrip.records.min_rate`).
    limits : Limits, optional
        The limits (default: 1e-8 N m, -30e-6 m, contact kept, |theta| <= tau_max / k2).
    controller : None, 'open-loop', 'safe-grip' or SafeGrip
        Open loop (default): the whole torque, offset included. Safe grip: a dither added to the
        controller's tau2 (its ``tau_max``/``u_min`` set from ``limits``).
    sigma_theta : float or (float, float), optional
        Angle noise std, rad (default :func:`default_sigma`: 40 dB re the default input's angles).
    offset : float, optional
        Open loop: impose this static torque (N m) instead of choosing it.
    max_tones : int
        Most tones of the multisine.
    ramp : float, optional
        Fade-in of the torque, s (default min(0.1 s, duration / 10)).
    offsets : int
        Offsets on the search grid (open loop; then refined by golden section).
    seed : int
        Seed of the random phase starts.
    compare : bool
        Also compute the default's bounds: as it is, scaled to the limits (not contact), at the
        same RMS torque, and at the same limits (:func:`default_bounds_same_limits`, ~1 s more on
        a 1 s record at 10 kHz).
    criterion : {'d', 'a'}
        What the design maximises: 'd' the determinant of the Fisher information (the volume of
        the confidence region), 'a' minus the sum of the parameters' squared relative bounds
        (:func:`a_optimal`: no parameter is left behind).

    Raises
    ------
    SettingError
        Impossible settings, or limits that no excitation can satisfy (the message says which).
    """
    from .controller import SafeGrip

    if gripper is not None and not isinstance(gripper, GripperParams):
        raise SettingError(f"design-excitation: gripper must be a GripperParams or None, got {show(gripper)}")
    g = gripper or GripperParams()
    limits = Limits() if limits is None else limits
    duration, rate = _check_settings(tissue, duration, rate, g, limits)
    max_tones = integer("design-excitation: max_tones", max_tones, lo=1, hi=40)
    criterion = choice("design-excitation: criterion", criterion, CRITERIA)
    offsets = integer("design-excitation: offsets", offsets, lo=1, hi=100)
    if controller is None or controller == "open-loop":
        grip, mode = None, "open-loop"
    elif controller == "safe-grip" or isinstance(controller, SafeGrip):
        grip = controller if isinstance(controller, SafeGrip) else SafeGrip()
        grip = replace(grip, tau_max=limits.tau_max, u_min=limits.u_min)
        mode = "safe-grip"
        if offset is not None:
            raise SettingError("design-excitation: an offset is for open loop; under the safe grip the set-point "
                               "th4_ref fixes the operating point")
    else:
        raise SettingError(f"design-excitation: controller must be 'open-loop' or 'safe-grip', got {show(controller)}")
    if tissue.model == "hunt-crossley" and not limits.keep_contact:
        raise SettingError("design-excitation: Hunt-Crossley contact has no force out of contact: keep contact "
                           "(drop --allow-tension)")
    sigma = default_sigma(tissue, duration, rate, g) if sigma_theta is None else \
        pair("design-excitation: sigma_theta", sigma_theta, "theta2, theta4 rad", positive=True)
    if max(sigma) > angle_limit(g):
        raise SettingError(f"design-excitation: sigma_theta = {max(sigma):g} rad is beyond the largest angle the jaws "
                           f"reach ({angle_limit(g):.3g} rad): the angle noise's std is in rad (e.g. 1e-7)")
    t = _times(duration, rate)
    ramp = min(0.1, duration / 10.0) if ramp is None else number("design-excitation: ramp", ramp, nonneg=True,
                                                                   hi=duration / 2, unit="s")
    freqs = _grid(duration, rate, g)
    t0 = 0.0 if grip is None else grip.ref_rise
    t_search = t[t >= t0 + ramp]
    if offset is not None:
        offset = number("design-excitation: offset", offset, unit="N m")
        _check_offset(tissue, g, limits, offset)

    if grip is None:
        best = _search_offset(tissue, g, freqs, sigma, limits, t_search, max_tones, seed, offsets, offset, rate,
                              criterion)
    else:
        x_op, tau_ss = grip_point(tissue, grip.th4_ref, g)
        y = np.array([tau_ss, float(deformation_gp_core(float(x_op[0]), float(x_op[1]), g.as_array())[0]),
                      x_op[0], x_op[1]])
        lo, hi = limits.bounds(g, grip=True)
        if np.any(y <= lo) or np.any(y >= hi):
            raise SettingError(f"design-excitation: no excitation can satisfy the limits under the safe grip: holding "
                               f"th4_ref = {grip.th4_ref:g} rad takes tau2 = {tau_ss:.3g} N m, u = {y[1]:.3g} m, "
                               f"theta2 = {y[2]:.3g} rad, outside |tau2| < {hi[0]:.3g} N m, {lo[1]:.3g} < u < "
                               f"{hi[1]:.3g} m, |theta| < {hi[2]:.3g} rad")
        info = frequency_information(tissue, freqs, sigma, grip=grip, gripper=g, rate=rate)
        best = _design_at(info, limits, g, t_search, max_tones, seed, True, False, criterion)
        if best is None:
            raise SettingError("design-excitation: no dither fits within the limits at the safe grip's set-point")
    # the dither starts once the operating point has settled (3 slowest time constants: a viscous
    # sample lags the offset by ~0.1 s, and a dither at full swing before it is compressed would pull
    # it in tension), and fades in over the same ramp
    start = t0 + min(3.0 * best.info.settle, duration / 5.0)
    steady = t >= start + ramp
    t_eval = t[steady]
    lo, hi = _room(best.info, limits, g, grip is not None)
    ph, ratio = crest_phases(best.freqs, best.amps, best.info.H[best.keep].T, lo, hi, t_eval, seed=seed)
    best = replace(best, amps=best.amps / ratio, phases=ph)
    best = replace(best, score=_score(best.per_sample(), criterion))

    # --- exact verification and scaling -------------------------------------------------------
    w_offset = _fade(t - t0, ramp) * (t >= t0)
    w_dither = _fade(t - start, ramp) * (t >= start)
    phases = np.mod(best.phases + np.pi / 2.0, 2.0 * np.pi)  # a cos(x + phi) = a sin(x + phi + pi/2)
    dither = np.zeros_like(t)
    for f_i, a_i, p_i in zip(best.freqs, best.amps, phases, strict=True):
        dither += a_i * np.sin(2.0 * np.pi * f_i * t + p_i)
    tau0 = best.info.tau_op + 0.0 if grip is None else 0.0
    s, tau, Y = _fit_scale(tissue, g, limits, t, rate, w_offset * tau0, w_dither * dither, grip, steady=steady)
    p = tissue.as_array()
    # linear prediction: the static state's information once the offset is faded in, the tones'
    # once the dither is (the fade-ins and the settling themselves are left out)
    n_static = int(np.count_nonzero(t >= t0 + ramp))
    crlb_lin = _crlb_of(n_static * best.info.M0 + len(t_eval) * (best.per_sample(s) - best.info.M0), p)
    crlb = _crlb_record(tau, rate, tissue, sigma, g, grip)
    n_p = len(p)
    crlb_def = crlb_def_s = np.full(n_p, np.nan)
    s_def, ach_def = math.nan, {}
    out_tau2 = tau[:, 0] if grip is None else w_dither * s * dither
    crlb_rms, s_rms, ach_rms = None, math.nan, {}
    crlb_same, s_same, off_same, ach_same = None, math.nan, math.nan, None
    if compare:
        crlb_def, crlb_def_s, s_def, Y_def = default_bounds(tissue, duration, rate, limits, sigma, g, grip=grip)
        ach_def = _achieved(Y_def, replace(limits, keep_contact=False), g)
        crlb_rms, s_rms, Y_rms = default_bounds_rms(tissue, duration, rate, float(np.sqrt(np.mean(out_tau2 ** 2))),
                                                    sigma, g, grip=grip)
        ach_rms = _achieved(Y_rms, limits, g)
        crlb_same, s_same, off_same, Y_same = default_bounds_same_limits(
            tissue, duration, rate, limits, sigma, g, grip=grip, start=start, ramp=ramp, offsets=offsets,
            criterion=criterion)
        ach_same = _achieved(Y_same, limits, g)
    notes = (f"criterion: {'det of the Fisher information' if criterion == 'd' else 'sum of squared relative bounds'}",
             f"cost mix over {', '.join(CHANNELS)}: {', '.join(f'{a:g}' for a in best.alpha)}",
             f"dither scaled by {s:.4g} to the simulated response's limits")
    return ExcitationDesign(tissue, mode, duration, rate, limits, tuple(float(v) for v in sigma), t, out_tau2,
                            np.zeros_like(t), best.freqs.copy(), best.amps * s, phases, float(tau0), float(ramp),
                            float(start), crlb, crlb_lin, crlb_def, crlb_def_s, float(s_def), _achieved(Y, limits, g),
                            ach_def, notes, crlb_rms, float(s_rms), ach_rms, crlb_same, float(s_same),
                            float(off_same), ach_same)


def load_dither(path) -> Replay:
    """The dither that ``microgrip design-excitation --controller safe-grip`` writes (columns ``t``,
    ``tau2_dither``) as a signal: ``SafeGrip(excitation=load_dither(path))``. The file is checked
    like every input (:func:`microgrip.records.read_dither`)."""
    from .records import read_dither

    t, dither = read_dither(path)
    return Replay(tuple(t.tolist()), tuple(dither.tolist()))
