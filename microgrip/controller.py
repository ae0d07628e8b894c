"""The safe-grip position controller (Bagolini et al. 2018) and the closed loop.

Jaw 4 is passive (tau4 = 0) and serves as the sensor; the comb drive of jaw 2 is driven by a PI
law on ``th4_ref - th4``. Around it:

* a torque limit (comb-drive saturation) ``|tau2| <= tau_max``;
* a compression guard: the deformation u is a known function of the two measured angles, and
  when the sample is squeezed beyond ``u_min`` (< 0) a proportional opening torque
  ``kg (u_min - u)`` is added, so the controller never crushes a soft sample;
* anti-windup by back-calculation: the integrator tracks the torque actually applied, so neither
  the saturation nor the guard winds it up;
* an optional excitation (any :class:`~microgrip.signals.Signal`) added to tau2;
* a second-order low-pass on the measured th4: the in-phase jaw mode (~4.9e3 rad/s) does not
  deform the sample, keeps only the hinge damping (zeta ~ 0.01) and puts a resonance peak ~1300
  times the static gain into tau2 -> th4; unfiltered, any useful PI gain destabilises it.

A soft sample (paper case 2) makes ``th4_ref`` unreachable within these limits; the simulation
detects it and reports it in ``DataFrame.attrs['grip']`` (see :func:`grip_status`).

The digital safe grip (``SafeGrip(discrete=True)``; :func:`discrete_safe_grip_core`, and
:func:`controller_system` with ``dt``) runs the same law once a sample on the *measured* angles
and holds its torque until the next sample: the integrator advances by its rate held over the
sample, the low-pass is its exact zero-order-hold discretisation. It converges to the continuous
law as the rate rises (first order in dt). The hold's half-sample lag meets the in-phase jaw
mode: at 2 kHz (omega_jaw dt ~ 2.5) it destabilises the viscous paper case 2 (th4 runs to
0.02 rad, tau2 to the limit) where the continuous law grips; from 5 kHz on, its grip status
matches the continuous law's on the three paper cases (2 s runs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control as ct
import numpy as np
from numba.extending import register_jitable

from .dynamics import gripper_system
from .kinematics import deformation_core
from .layout import (  # noqa: F401  (CP_* re-exported: their historical home)
    CP_KG,
    CP_KI,
    CP_KP,
    CP_TAUMAX,
    CP_TT,
    CP_UMIN,
    CP_WF,
    GP_D,
    GP_L,
    GP_TH2H,
    GP_TH4H,
    GP_UHAT,
)
from .params import GripperParams, ParameterError
from .signals import Ramp, Signal, Zero
from .tissue import TissueModel
from .validation import flag, number

__all__ = ["SafeGrip", "OpenLoop", "safe_grip_core", "discrete_safe_grip_core", "filter_zoh", "check_sample_time",
           "controller_system", "closed_loop", "grip_status"]

#: Width of the compression guard's smooth onset, as a fraction of |u_min|.
GUARD_WIDTH = 0.002
#: Controller states: integrator (N m), filtered th4 (rad) and its rate (rad/s).
CONTROLLER_STATES = ("z", "theta4_f", "theta4_f_dot")


@dataclass(frozen=True)
class SafeGrip:
    """Safe-grip PI controller settings (SI units).

    Parameters
    ----------
    th4_ref : float
        Safe displacement of the passive jaw 4, rad. Negative: the squeezed sample pushes jaw 4
        open. Reached along a ramp of ``ref_rise`` s.
    kp : float
        Proportional gain, N m/rad.
    ki : float
        Integral gain, N m/(rad s). The defaults give a loop crossover near 24 rad/s on paper
        case 1 (static gain tau2 -> th4 ~ 5.9e4 rad/(N m)), far below the jaw resonance.
    tracking_time : float
        Back-calculation anti-windup time constant, s.
    tau_max : float
        Comb-drive torque limit, N m. The default, 1e-8 N m, is ~30 times the torque that holds
        paper case 1 at the default set-point and bends a free jaw by 0.033 rad.
    u_min : float
        Compression limit, m (< 0): the guard opens the jaws when u < u_min. Default -30e-6 m,
        20 % of the paper's sample length.
    guard_gain : float
        Opening torque per metre of excess compression, N m/m.
    ref_rise : float
        Duration of the set-point ramp, s.
    filter_frequency : float
        Corner of the critically damped low-pass on the measured th4, rad/s.
    excitation : Signal
        Added to tau2 (a dither for estimation); zero by default.
    discrete : bool
        Run the law as a digital controller at the simulation's output rate: at each sample it
        reads the *measured* angles (with the sensor noise, which is thereby fed back), updates
        its state by :func:`discrete_safe_grip_core` and holds tau2 until the next sample (zoh).
        False (default): the continuous law of the paper's Simulink setting.
    """

    th4_ref: float = -5e-6
    kp: float = 2e-7
    ki: float = 4e-4
    tracking_time: float = 0.01
    tau_max: float = 1e-8
    u_min: float = -30e-6
    guard_gain: float = 5e-3
    ref_rise: float = 0.05
    filter_frequency: float = 300.0
    excitation: Signal = field(default_factory=Zero)
    discrete: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "discrete", flag("SafeGrip.discrete", self.discrete))
        for name in ("th4_ref", "kp", "ki", "tracking_time", "tau_max", "u_min", "guard_gain", "ref_rise",
                     "filter_frequency"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"SafeGrip.{name} must be a finite number, got {v!r}")
        for name in ("ki", "tracking_time", "tau_max", "guard_gain", "ref_rise", "filter_frequency"):
            if getattr(self, name) <= 0:
                raise ParameterError(f"SafeGrip.{name} must be > 0, got {getattr(self, name)!r}")
        if self.kp < 0:
            raise ParameterError(f"SafeGrip.kp must be >= 0, got {self.kp!r}")
        if self.u_min >= 0:
            raise ParameterError(f"SafeGrip.u_min is a compression limit and must be < 0 m, got {self.u_min!r}")
        if not isinstance(self.excitation, Signal):
            raise ParameterError(f"SafeGrip.excitation must be a Signal, got {self.excitation!r}")

    @property
    def reference(self) -> Signal:
        """The set-point th4_ref(t) as a signal (a ramp)."""
        return Ramp(self.th4_ref, rise=self.ref_rise)

    def as_array(self) -> np.ndarray:
        """Packed gains for the compiled kernels (order fixed by ``layout.CP_*``)."""
        return np.array([self.kp, self.ki, self.tracking_time, self.tau_max, self.u_min, self.guard_gain,
                         self.filter_frequency])


@dataclass(frozen=True)
class OpenLoop:
    """Torques given directly (N m)."""

    tau2: Signal = field(default_factory=Zero)
    tau4: Signal = field(default_factory=Zero)

    def __post_init__(self) -> None:
        for name in ("tau2", "tau4"):
            if not isinstance(getattr(self, name), Signal):
                raise ParameterError(f"OpenLoop.{name} must be a Signal, got {getattr(self, name)!r}")


@register_jitable
def safe_grip_core(z, th4f, th4f_dot, th2, th4, ref, excitation, cp, gp):
    """Safe-grip law. Returns (tau2 applied, dz/dt, d2(th4f)/dt2, guard torque, unsaturated torque).

    ``z`` is the integrator state in N m, ``th4f`` the low-passed th4 (rad); ``cp``/``gp`` are the
    packed controller/gripper constants. Pure, vectorised and numba-compilable: the fast engine, python-control and the
    post-processing of a trajectory all run this same code.
    """
    u, _, _ = deformation_core(th2, th4, gp[GP_D], gp[GP_L], gp[GP_TH2H], gp[GP_TH4H], gp[GP_UHAT])
    e = ref - th4f
    wf = cp[CP_WF]
    th4f_ddot = wf * wf * (th4 - th4f) - 2.0 * wf * th4f_dot
    demand = cp[CP_KP] * e + z + excitation
    # Softplus instead of max(x, 0): a kink at u = u_min, crossed twice per dither period, costs a
    # stiff solver ~20x in steps; the smooth ramp (width GUARD_WIDTH |u_min|) costs nothing.
    excess = cp[CP_UMIN] - u
    width = GUARD_WIDTH * -cp[CP_UMIN]
    guard = cp[CP_KG] * (np.maximum(excess, 0.0) + width * np.log1p(np.exp(-np.abs(excess) / width)))
    raw = demand + guard
    tau = np.minimum(np.maximum(raw, -cp[CP_TAUMAX]), cp[CP_TAUMAX])
    dz = cp[CP_KI] * e + (tau - demand) / cp[CP_TT]
    return tau, dz, th4f_ddot, guard, raw


def filter_zoh(wf: float, dt: float) -> np.ndarray:
    """Exact zero-order-hold discretisation of the critically damped low-pass on th4.

    The filter x' = A x + B th4, x = (th4f, th4f_dot), A = [[0, 1], [-wf^2, -2 wf]], B = (0, wf^2),
    with th4 held over a sample: x[k+1] = Phi x[k] + Gamma th4[k]. Returns (Phi00, Phi01, Phi10,
    Phi11, Gamma0, Gamma1); Phi = e^(A dt) = e^(-wf dt) [[1 + wf dt, dt], [-wf^2 dt, 1 - wf dt]],
    Gamma = (I - Phi) (1, 0) (unit static gain).
    """
    a = wf * dt
    e = math.exp(-a)
    phi = np.array([e * (1.0 + a), e * dt, -e * wf * a, e * (1.0 - a)])
    return np.array([*phi, 1.0 - phi[0], -phi[2]])


@register_jitable
def discrete_safe_grip_core(z, th4f, th4f_dot, th2, th4, ref, excitation, cp, gp, fz, dt):
    """One sample of the digital safe grip. Returns (tau2, z, th4f, th4f_dot at the next sample,
    guard torque, unsaturated torque).

    The continuous law (:func:`safe_grip_core`) evaluated on the sampled, *measured* angles: the
    torque it gives is held until the next sample; the integrator advances by its rate held over
    the sample (z + dt dz/dt: back-calculation included, stable for dt < 2 tracking_time); the
    low-pass on th4 is its exact zero-order-hold discretisation ``fz`` (:func:`filter_zoh`).
    """
    tau, dz, _, guard, raw = safe_grip_core(z, th4f, th4f_dot, th2, th4, ref, excitation, cp, gp)
    z_next = z + dt * dz
    f_next = fz[0] * th4f + fz[1] * th4f_dot + fz[4] * th4
    fd_next = fz[2] * th4f + fz[3] * th4f_dot + fz[5] * th4
    return tau, z_next, f_next, fd_next, guard, raw


def check_sample_time(ctrl: SafeGrip, dt: float) -> float:
    """``dt`` (s) if the digital safe grip can run at it, else a one-line SettingError.

    The integrator's back-calculation term decays by (1 - dt / tracking_time) a sample: the
    digital law needs dt < tracking_time (and a rate that resolves the jaws anyway).
    """
    dt = number("the safe grip's sample time", dt, positive=True, unit="s")
    if dt >= ctrl.tracking_time:
        raise ParameterError(f"a digital safe grip needs a sample time below its tracking_time "
                             f"({ctrl.tracking_time:g} s), got {dt:g} s: raise the rate above "
                             f"{1.0 / ctrl.tracking_time:g} Hz")
    return dt


def controller_system(ctrl: SafeGrip, gripper: GripperParams | None = None,
                      name: str = "safe_grip", dt: float | None = None) -> ct.NonlinearIOSystem:
    """The safe-grip law as a python-control system; with ``dt`` (s), the digital one.

    States ``z`` (integrator, N m), ``theta4_f`` (rad), ``theta4_f_dot`` (rad/s); inputs
    ``theta2, theta4`` (measured, rad), ``th4_ref`` (rad), ``excitation`` (N m); outputs ``tau2``
    (applied, N m) and ``tau4`` (= 0).

    With ``dt`` the block is discrete (timebase ``dt``): its output is the torque computed from
    the inputs sampled at t_k, to be held until t_k+1, and its update is
    :func:`discrete_safe_grip_core` (the compiled kernel the simulator's digital loop runs).
    """
    cp = ctrl.as_array()
    gp = (gripper or GripperParams()).as_array()
    if dt is not None:
        return _discrete_controller_system(ctrl, cp, gp, check_sample_time(ctrl, dt), name)

    def updfcn(t, x, u, params):
        _, dz, ddf, _, _ = safe_grip_core(x[0], x[1], x[2], u[0], u[1], u[2], u[3], cp, gp)
        return np.array([dz, x[2], ddf])

    def outfcn(t, x, u, params):
        tau, _, _, _, _ = safe_grip_core(x[0], x[1], x[2], u[0], u[1], u[2], u[3], cp, gp)
        return np.array([tau, 0.0])

    return ct.nlsys(updfcn, outfcn, states=list(CONTROLLER_STATES),
                    inputs=["theta2", "theta4", "th4_ref", "excitation"], outputs=["tau2", "tau4"], name=name)


def _discrete_controller_system(ctrl, cp, gp, dt, name):
    from ._compiled import discrete_safe_grip

    fz = filter_zoh(ctrl.filter_frequency, dt)

    def law(x, u):
        return discrete_safe_grip(float(x[0]), float(x[1]), float(x[2]), float(u[0]), float(u[1]), float(u[2]),
                                  float(u[3]), cp, gp, fz, dt)

    def updfcn(t, x, u, params):
        _, z, f, fd, _, _ = law(x, u)
        return np.array([z, f, fd])

    def outfcn(t, x, u, params):
        return np.array([law(x, u)[0], 0.0])

    return ct.nlsys(updfcn, outfcn, states=list(CONTROLLER_STATES),
                    inputs=["theta2", "theta4", "th4_ref", "excitation"], outputs=["tau2", "tau4"], dt=dt, name=name)


def _source(sig: Signal, name: str, dt: float | None = None) -> ct.NonlinearIOSystem:
    """A static system whose output is ``sig(t)``: signals enter as exact functions of time.

    The parameter ``t_signal_end`` (inf by default) clamps the time at which the signal is
    evaluated: an integration segment that ends at a jump of the signal sets it to the instant
    just before, so that no stage at the segment's end sees the value after the jump.
    """
    from ._compiled import evaluate

    kind, p = sig.spec()

    def outfcn(t, x, u, params):
        return np.array([evaluate(kind, p, min(float(t), params.get("t_signal_end", math.inf)))])

    kwargs = {} if dt is None else {"dt": dt}
    return ct.nlsys(None, outfcn, inputs=0, outputs=[name], name=f"{name}_source",
                    params={"t_signal_end": math.inf}, **kwargs)


def _noise_source(noise: np.ndarray, dt: float) -> ct.NonlinearIOSystem:
    """Discrete source of the angle-sensor noise: row k of ``noise`` (n, 2) at t = k dt, then 0."""
    table = np.ascontiguousarray(noise, dtype=float)

    def outfcn(t, x, u, params):
        k = int(round(float(t) / dt))
        return table[k].copy() if 0 <= k < table.shape[0] else np.zeros(2)

    return ct.nlsys(None, outfcn, inputs=0, outputs=["theta2_noise", "theta4_noise"], name="angle_noise", dt=dt)


def closed_loop(ctrl: SafeGrip | OpenLoop, gripper: GripperParams | None = None, tissue: TissueModel | None = None,
                *, dt: float | None = None, nsub: int | None = None,
                noise: np.ndarray | None = None) -> ct.InterconnectedSystem:
    """Plant + controller + signal sources closed with ``control.interconnect``.

    The result has no external inputs (signals are internal sources) and outputs
    ``theta2, theta4, u, u_dot, force, tau2, tau4``. The tissue's parameters pass through to the
    plant as python-control params (``c``, ``k`` for Kelvin-Voigt; ``tissue`` sets the model and
    the defaults, paper case 1 by default).

    With ``dt`` (s) every block is discrete at that timebase: the gripper is one zero-order-hold
    step of the compiled integrator a sample (:func:`~microgrip.dynamics.gripper_system`), the
    safe grip the digital law (:func:`controller_system`), the signals are sampled; ``nsub``: the
    gripper's Radau steps per sample (its default by default). ``noise``
    (n, 2), discrete loops only: the angle-sensor noise added to theta2, theta4 at sample k
    before the controller reads them (the plant's outputs stay noise-free).
    """
    if dt is None and isinstance(ctrl, SafeGrip) and ctrl.discrete:
        raise ParameterError("closed_loop: a discrete SafeGrip runs at a sample time: give dt (s)")
    if noise is not None and (dt is None or not isinstance(ctrl, SafeGrip)):
        raise ParameterError("closed_loop: noise is fed back by a digital safe grip only (give dt and a SafeGrip)")
    plant = gripper_system(gripper, tissue, dt=dt, nsub=nsub)
    outputs = ["gripper.theta2", "gripper.theta4", "gripper.u", "gripper.u_dot", "gripper.force"]
    if isinstance(ctrl, SafeGrip):
        parts = [plant, controller_system(ctrl, gripper, dt=dt), _source(ctrl.reference, "th4_ref", dt),
                 _source(ctrl.excitation, "excitation", dt)]
        theta2, theta4 = ["safe_grip.theta2", "gripper.theta2"], ["safe_grip.theta4", "gripper.theta4"]
        if noise is not None:
            table = np.asarray(noise, dtype=float)
            if table.ndim != 2 or table.shape[1] != 2 or not np.isfinite(table).all():
                raise ParameterError(f"closed_loop: noise must be finite, of shape (n, 2), got shape {table.shape}")
            parts.append(_noise_source(table, dt))
            theta2.append("angle_noise.theta2_noise")
            theta4.append("angle_noise.theta4_noise")
        connections = [
            ["gripper.tau2", "safe_grip.tau2"], ["gripper.tau4", "safe_grip.tau4"], theta2, theta4,
            ["safe_grip.th4_ref", "th4_ref_source.th4_ref"],
            ["safe_grip.excitation", "excitation_source.excitation"],
        ]
        outputs += ["safe_grip.tau2", "safe_grip.tau4"]
    elif isinstance(ctrl, OpenLoop):
        parts = [plant, _source(ctrl.tau2, "tau2", dt), _source(ctrl.tau4, "tau4", dt)]
        connections = [["gripper.tau2", "tau2_source.tau2"], ["gripper.tau4", "tau4_source.tau4"]]
        outputs += ["tau2_source.tau2", "tau4_source.tau4"]
    else:
        raise ParameterError(f"controller must be SafeGrip or OpenLoop, got {ctrl!r}")
    names = ["theta2", "theta4", "u", "u_dot", "force", "tau2", "tau4"]
    return ct.interconnect(parts, connections=connections, inplist=[], outlist=outputs,
                           outputs=names, name="closed_loop")


def grip_status(ctrl: SafeGrip, t: np.ndarray, theta4: np.ndarray, tau_raw: np.ndarray,
                u: np.ndarray, tolerance: float = 0.05, window: float = 0.1, tones=None) -> dict:
    """Did the safe grip reach and *hold* ``th4_ref``? Judged over the final ``window`` (a fraction
    of the run) on the mean th4 (an excitation makes th4 oscillate on purpose) and on the drift of
    the torque: a viscous sample can hold th4 for a while only because jaw 2 keeps closing (creep),
    which is not a steady grip.

    With ``tones`` (Hz, the excitation's frequencies) the window's th4 and torque are each fitted
    by least squares with a line and a sine and cosine per tone: the mean is the line's value at
    the window's middle and the drift its change over half the window, so a slow tone is not read
    as drift (the window should then span a period of the lowest tone).

    Returns a dict with ``reached`` (bool), ``status`` ('reached' | 'unreachable' | 'creeping' |
    'not settled'), ``reason`` (a sentence), the final ``theta4`` and the fractions of that window
    spent at the torque limit or on the compression guard.
    """
    t = np.asarray(t)
    last = t >= t[-1] - window * (t[-1] - t[0])
    tau_last = tau_raw[last]
    if tones is not None and len(tones):
        tl = t[last] - 0.5 * (t[last][0] + t[last][-1])
        w = 2.0 * np.pi * np.asarray(tones, float)[None, :]
        basis = np.column_stack([np.ones_like(tl), tl, np.cos(w * tl[:, None]), np.sin(w * tl[:, None])])
        (th4_mean, _), (tau_mean, slope) = (np.linalg.lstsq(basis, y, rcond=None)[0][:2]
                                            for y in (theta4[last], tau_last))
        drift = abs(float(slope)) * 0.5 * float(tl[-1] - tl[0])
    else:
        half = len(np.nonzero(last)[0]) // 2
        th4_mean, tau_mean = float(np.mean(theta4[last])), float(np.mean(tau_last))
        drift = abs(float(np.mean(tau_last[half:]) - np.mean(tau_last[:half])))
    err = abs(float(th4_mean) - ctrl.th4_ref)
    on_target = err <= tolerance * abs(ctrl.th4_ref)
    steady = drift <= tolerance * max(abs(float(tau_mean)), 1e-30)
    saturated = float(np.mean(np.abs(tau_last) >= ctrl.tau_max))
    # the guard holds u a few onset widths short of u_min (the integrator tracks the guard torque)
    guarded = float(np.mean(u[last] <= ctrl.u_min * (1.0 - 10 * GUARD_WIDTH)))
    span = (t[-1] - t[0]) * window
    if on_target and steady:
        status, reason = "reached", f"th4 holds {ctrl.th4_ref:g} rad within {tolerance:.0%}"
    elif saturated > 0.5 or guarded > 0.5:
        limit = "torque limit tau_max" if saturated >= guarded else "compression limit u_min"
        status = "unreachable"
        reason = (f"th4_ref = {ctrl.th4_ref:g} rad is unreachable: the {limit} holds jaw 4 at "
                  f"{theta4[-1]:.3g} rad (sample too soft for this set-point; lower |th4_ref|)")
    elif on_target:
        status = "creeping"
        rate = drift / (span / 2)
        reason = (f"th4 is at {ctrl.th4_ref:g} rad only while jaw 2 keeps closing (torque drifting "
                  f"{rate:.2g} N m/s): a viscous sample creeps; no steady grip within the limits")
    else:
        status = "not settled"
        reason = (f"th4 = {float(th4_mean):.3g} rad (mean over the final {window:.0%} of the run) has not settled at "
                  f"{ctrl.th4_ref:g} rad (run longer or retune)")
    return {"reached": bool(on_target and steady), "status": status, "reason": reason,
            "theta4_final": float(theta4[-1]), "th4_ref": ctrl.th4_ref,
            "saturated_fraction": saturated, "guard_fraction": guarded}
