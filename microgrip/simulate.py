"""``simulate(...)``: one call, two engines, one DataFrame schema (SI units).

Engines
-------
``control``
    python-control's ``input_output_response`` on the interconnected system of
    :func:`microgrip.controller.closed_loop` (scipy's Radau, tolerances set per state).
``fast``
    The same closed loop, compiled by numba (the same kernels), integrated by LSODA through
    ``scipy.integrate.odeint``. Chosen by measurement (``benchmarks/bench_simulation.py``): LSODA's
    Fortran loop calls the compiled right-hand side at ~3 us a call and switches to BDF where
    paper case 2 is stiff, while solve_ivp's Radau/BDF spend ~100 us of Python per step.

Both engines integrate segment by segment, restarting at every tissue change and at every jump
of an input signal, and at each whole second (deterministic restart points, and a progress bar
that moves). Tolerances: ``rtol`` relative, and absolute ``rtol * STATE_SCALE`` per state, because
these states (~1e-3 rad, ~1e-9 N m) are far below scipy's default ``atol`` of 1e-6.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import scipy.integrate
from tqdm.auto import tqdm

from .controller import OpenLoop, SafeGrip, closed_loop, grip_status, safe_grip_core
from .dynamics import accelerations_core
from .errors import SolverError
from .measure import Noise, apply_noise
from .params import GripperParams, ParameterError, Tissue, TissueSchedule
from .tissue import TissueModel

__all__ = ["simulate", "ENGINES", "COLUMNS", "SENSOR_DERIVATIVE_COLUMNS", "STATE_SCALE", "DEFAULT_RTOL"]

ENGINES = ("fast", "control")
#: What a sensor reports (noisy when ``noise`` says so) followed by the truth, suffixed ``_true``:
#: the noise-free angles, rates (rad/s), accelerations (rad/s^2), deformation u (m), its rate
#: (m/s), the force on the sample (N, tension positive) and the tissue (c N s/m, k N/m).
COLUMNS = ("t", "theta2", "theta4", "tau2", "tau4", "theta2_true", "theta4_true", "theta2_dot_true",
           "theta4_dot_true", "theta2_ddot_true", "theta4_ddot_true", "u_true", "u_dot_true", "force_true",
           "c_true", "k_true")
#: Columns added with ``rate_sensor=True``: rates and accelerations as an ideal sensor reports them.
SENSOR_DERIVATIVE_COLUMNS = ("theta2_dot", "theta4_dot", "theta2_ddot", "theta4_ddot")
#: Typical magnitude of each state, atol = rtol * scale: theta2, theta4 (rad), their rates (rad/s),
#: the controller's integrator (N m), filtered theta4 (rad) and its rate (rad/s).
STATE_SCALE = np.array([1e-6, 1e-6, 1e-4, 1e-4, 1e-11, 1e-6, 1e-4])
N_STATES = len(STATE_SCALE)
_RESTART_EVERY = 1.0  # s
_SOLVER_HINT = ("; the inputs are finite but the dynamics are too stiff or blow up: check the tissue (c, k), the "
                "gripper constants and the torques (N m, ~1e-9)")
#: Default relative tolerance per engine, each within ~5e-8 of a rtol-1e-12 reference on the paper
#: cases (benchmarks/bench_simulation.py). Radau through python-control costs ~30 s per simulated
#: second at 1e-7 already. LSODA at 1e-8 would be ~25 % cheaper on the stiff case 2, but misses the
#: 1e-6 agreement on case 3's first 40 ms, where theta4 is still tiny.
DEFAULT_RTOL = {"fast": 1e-9, "control": 1e-7}


def _segments(duration: float, schedule: TissueSchedule, jumps: np.ndarray) -> np.ndarray:
    cuts = [0.0, duration, *schedule.times, *jumps, *np.arange(_RESTART_EVERY, duration, _RESTART_EVERY)]
    cuts = np.unique(np.clip(np.asarray(cuts, float), 0.0, duration))
    return cuts


def _signals(ctrl: SafeGrip | OpenLoop):
    if isinstance(ctrl, SafeGrip):
        return 1, ctrl.reference, ctrl.excitation
    return 0, ctrl.tau2, ctrl.tau4


def _validate(duration, rate, engine, rtol, ctrl, tissue):
    for name, v in (("duration", duration), ("rate", rate), ("rtol", rtol)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise ParameterError(f"simulate: {name} must be a positive finite number, got {v!r}")
    if engine not in ENGINES:
        raise ParameterError(f"simulate: unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    if not isinstance(ctrl, (SafeGrip, OpenLoop)):
        raise ParameterError(f"simulate: controller must be SafeGrip or OpenLoop, got {ctrl!r}")
    if isinstance(tissue, TissueModel):
        tissue = TissueSchedule.constant(tissue)
    if not isinstance(tissue, TissueSchedule):
        raise ParameterError(f"simulate: tissue must be a Tissue or TissueSchedule, got {tissue!r}")
    if tissue.model != Tissue.model:
        raise ParameterError(f"simulate: the {engine!r} engine simulates Kelvin-Voigt tissue (Tissue(c, k)), got "
                             f"{tissue.model}; use microgrip.integrate.simulate_record for the other models")
    return tissue


def _integrate_fast(seg_times, x0, gp, tis, mode, cp, spec_a, spec_b, rtol):
    from . import _compiled

    q = _compiled.pack(gp, tis.c, tis.k, mode, cp, spec_a, spec_b)
    y, info = scipy.integrate.odeint(_compiled.packed_rhs, x0, seg_times, args=(q,), tfirst=True,
                                     Dfun=_compiled.packed_jac,
                                     rtol=rtol, atol=rtol * STATE_SCALE, mxstep=1_000_000,
                                     full_output=True)
    if info["message"] != "Integration successful." or not np.isfinite(y).all():
        raise SolverError(f"simulate: the fast engine's LSODA failed between t = {seg_times[0]:g} and "
                          f"{seg_times[-1]:g} s ({info['message'].rstrip('.')}){_SOLVER_HINT}")
    return y


def _integrate_control(seg_times, x0, sys, mode, tis, rtol):
    import control as ct

    n_states = N_STATES if mode == 1 else 4
    kwargs = {"rtol": rtol, "atol": rtol * STATE_SCALE[:n_states]}
    try:
        resp = ct.input_output_response(sys, seg_times, 0.0, x0[:n_states], params=tis.as_params(),
                                        solve_ivp_method="Radau", solve_ivp_kwargs=kwargs)
    except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, ValueError) and "inf" not in first.lower() and "nan" not in first.lower():
            raise  # not Radau meeting inf/NaN states: a programming error
        raise SolverError(f"simulate: the control engine's Radau failed between t = {seg_times[0]:g} and "
                          f"{seg_times[-1]:g} s ({first}){_SOLVER_HINT}") from None
    states = np.asarray(resp.states).T
    if n_states == 4:
        states = np.column_stack([states, np.zeros((len(seg_times), N_STATES - 4))])
    return states


def simulate(tissue: Tissue | TissueSchedule, controller: SafeGrip | OpenLoop | None = None, *,
             gripper: GripperParams | None = None, duration: float = 10.0, rate: float = 10_000.0,
             engine: str = "fast", noise: Noise | None = None, rate_sensor: bool = False, initial_state=None,
             rtol: float | None = None, progress: bool = False) -> pd.DataFrame:
    """Simulate the gripper pinching a sample and return the measurement table.

    Parameters
    ----------
    tissue : Tissue or TissueSchedule
        The sample (c N s/m, k N/m), or a schedule of samples over time.
    controller : SafeGrip or OpenLoop, optional
        The safe-grip controller (default) or directly given torques.
    gripper : GripperParams, optional
        The paper's gripper by default.
    duration : float
        Simulated time, s.
    rate : float
        Output sample rate, Hz (default 10 kHz).
    engine : {'fast', 'control'}
        Integration engine (see module docstring); both give the same trajectory to ~1e-7.
    noise : Noise, optional
        Measurement noise on theta2, theta4 (and optionally tau2, tau4); the clean values are
        always in the ``<channel>_true`` columns.
    rate_sensor : bool
        Also report the jaw rates and accelerations as measured columns ``theta*_dot``,
        ``theta*_ddot`` (an ideal, noise-free sensor: the paper's assumption). Off by default: a
        real gripper measures angles only, and estimators must not use the truth unasked.
    initial_state : array_like, optional
        (theta2, theta4 rad, theta2_dot, theta4_dot rad/s); the neutral configuration at rest by
        default.
    rtol : float, optional
        Relative tolerance; absolute tolerances are ``rtol * STATE_SCALE``. Default
        :data:`DEFAULT_RTOL` of the engine (both agree to ~1e-7 of the signal at their defaults).
    progress : bool
        Show a progress bar.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`COLUMNS` (SI units), plus :data:`SENSOR_DERIVATIVE_COLUMNS` with
        ``rate_sensor``, plus ``tau*_true`` when torques are noisy.
        ``df.attrs`` holds ``engine``, ``controller`` and, under the safe grip, ``grip``: whether
        th4_ref was reached, or why not (:func:`microgrip.controller.grip_status`).
    """
    ctrl = SafeGrip() if controller is None else controller
    rtol = DEFAULT_RTOL.get(engine, 1e-9) if rtol is None else rtol
    schedule = _validate(duration, rate, engine, rtol, ctrl, tissue)
    g = gripper or GripperParams()
    if noise is not None and not isinstance(noise, Noise):
        raise ParameterError(f"simulate: noise must be a Noise or None, got {noise!r}")
    x = np.zeros(N_STATES)
    if initial_state is not None:
        x0 = np.asarray(initial_state, float).ravel()
        if x0.shape != (4,) or not np.isfinite(x0).all():
            raise ParameterError("simulate: initial_state must be 4 finite numbers (theta2, theta4, rates)")
        x[:4] = x0

    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    mode, sig_a, sig_b = _signals(ctrl)
    jumps = np.concatenate([sig_a.breakpoints(), sig_b.breakpoints()])
    cuts = _segments(float(t[-1]), schedule, jumps[(jumps > 0) & (jumps < t[-1])])
    gp = g.as_array()
    cp = ctrl.as_array() if mode == 1 else SafeGrip().as_array()
    sys = closed_loop(ctrl, g) if engine == "control" else None
    specs = (sig_a.spec(), sig_b.spec())  # once: a PRBS rebuilds its bit sequence on every call

    states = np.empty((n, N_STATES))
    states[0] = x
    bar = tqdm(total=float(t[-1]), unit="sim s", disable=not progress, leave=False,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
    for a, b in zip(cuts[:-1], cuts[1:], strict=False):
        inside = np.nonzero((t > a) & (t <= b))[0]
        seg_times = np.concatenate([[a], t[inside]])
        if seg_times[-1] < b:
            seg_times = np.append(seg_times, b)
        tis = schedule.tissues[int(np.searchsorted(schedule.times, a, side="right")) - 1]
        if engine == "fast":
            y = _integrate_fast(seg_times, x, gp, tis, mode, cp, *specs, rtol)
        else:
            y = _integrate_control(seg_times, x, sys, mode, tis, rtol)
        states[inside] = y[1:1 + len(inside)]
        x = y[-1]
        bar.update(b - a)
    bar.close()
    if not np.isfinite(states).all():
        raise SolverError(f"simulate: the simulation produced non-finite states{_SOLVER_HINT}")
    return _table(t, states, ctrl, g, schedule, mode, sig_a, sig_b, engine, noise, bool(rate_sensor))


def _table(t, states, ctrl, g, schedule, mode, sig_a, sig_b, engine, noise, rate_sensor) -> pd.DataFrame:
    th2, th4, w2, w4, z, th4f, th4f_dot = states.T
    gp = g.as_array()
    a_val, b_val = sig_a(t), sig_b(t)
    attrs: dict = {"engine": engine, "controller": type(ctrl).__name__}
    if mode == 1:
        tau2, _, _, _, raw = safe_grip_core(z, th4f, th4f_dot, th2, th4, a_val, b_val, ctrl.as_array(), gp)
        tau4 = np.zeros_like(t)
    else:
        tau2, tau4 = a_val, b_val
    c_true, k_true = schedule.values(t)
    a2, a4, u, ud, f = accelerations_core(th2, th4, w2, w4, tau2, tau4, c_true, k_true, gp)
    if mode == 1:
        attrs["grip"] = grip_status(ctrl, t, th4, raw, u)
    df = pd.DataFrame({
        "t": t, "theta2": th2, "theta4": th4, "tau2": tau2, "tau4": tau4,
        "theta2_true": th2, "theta4_true": th4, "theta2_dot_true": w2, "theta4_dot_true": w4,
        "theta2_ddot_true": a2, "theta4_ddot_true": a4, "u_true": u, "u_dot_true": ud, "force_true": f,
        "c_true": c_true, "k_true": k_true,
    })
    if rate_sensor:
        df = df.assign(theta2_dot=w2, theta4_dot=w4, theta2_ddot=a2, theta4_ddot=a4)
    df = apply_noise(df, noise)
    df.attrs.update(attrs)
    return df
