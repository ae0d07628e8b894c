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
that moves). In the ``control`` engine a segment that ends at a jump evaluates its signals at
most at the instant before it: Radau's last stage sits on the segment's end and would see the
next value (on a zero-order-hold replay, which jumps at every sample, that was an error of ~1e-6
of the signal; 2e-9 with the clamp). Tolerances: ``rtol`` relative, and absolute ``rtol * STATE_SCALE`` per state,
because these states (~1e-3 rad, ~1e-9 N m) are far below scipy's default ``atol`` of 1e-6.

Every tissue model of :mod:`microgrip.tissue` runs in both engines; the state is the jaws', then
the tissue's extra states (Zener: F_m), then the safe grip's (python-control's order).
Hunt-Crossley's force is continuous but has kinks (contact, the no-tension clip): both solvers
take them within their error control, without restarts (``tests/test_simulate.py`` checks the
engines against each other and against a tight reference across contact loss).

Digital safe grip
-----------------
``SafeGrip(discrete=True)`` is a digital controller at the output rate: at each sample it reads
the *measured* angles (sensor noise included: it is fed back), updates its state
(:func:`~microgrip.controller.discrete_safe_grip_core`) and holds tau2 until the next sample.
The gripper then advances one zero-order-hold interval of the compiled Radau IIA step
(:func:`microgrip._compiled.zoh_step`, ``substeps`` steps). ``fast`` runs the loop in compiled
code; ``control`` runs python-control's ``input_output_response`` on the discrete interconnected
loop (:func:`~microgrip.controller.closed_loop` with ``dt``): the same blocks, so the two agree
sample for sample. The recorded ``tau2`` is the held torque actually applied over
[t_k, t_k+1).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import scipy.integrate
from tqdm.auto import tqdm

from .adaptive import AdaptiveGrip, dither_tones, dithered_grip_status
from .controller import (
    CONTROLLER_STATES,
    OpenLoop,
    SafeGrip,
    check_sample_time,
    closed_loop,
    filter_zoh,
    safe_grip_core,
)
from .dynamics import accelerations_core, discrete_substeps
from .errors import SettingError, SolverError
from .layout import N_JAW
from .measure import Noise, apply_noise, unit_draws
from .params import GripperParams, ParameterError, TissueSchedule
from .tissue import KelvinVoigt, TissueModel, model_class
from .validation import integer

__all__ = ["simulate", "columns", "state_scale", "ENGINES", "COLUMNS", "SENSOR_DERIVATIVE_COLUMNS", "STATE_SCALE",
           "DEFAULT_RTOL"]

ENGINES = ("fast", "control")
#: What a sensor reports (noisy when ``noise`` says so) followed by the truth, suffixed ``_true``:
#: the noise-free angles, rates (rad/s), accelerations (rad/s^2), deformation u (m), its rate
#: (m/s), the force on the sample (N, tension positive) and the tissue (c N s/m, k N/m).
COLUMNS = ("t", "theta2", "theta4", "tau2", "tau4", "theta2_true", "theta4_true", "theta2_dot_true",
           "theta4_dot_true", "theta2_ddot_true", "theta4_ddot_true", "u_true", "u_dot_true", "force_true",
           "c_true", "k_true")
#: (Kelvin-Voigt; the other models: :func:`columns`.)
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


def columns(model: str | type[TissueModel] | TissueModel = "kelvin-voigt") -> tuple[str, ...]:
    """The columns of a simulated table for a tissue model (without noise or a rate sensor).

    :data:`COLUMNS` up to ``force_true``, then the model's extra states (Zener: ``F_m_true``, N),
    then each of its parameters as ``<name>_true`` (Kelvin-Voigt: ``c_true, k_true``;
    Hunt-Crossley: ``k_true, b_true, n_true``; Zener: ``k_e_true, k_m_true, c_m_true``).
    """
    if isinstance(model, TissueModel):
        cls = type(model)
    elif isinstance(model, type) and issubclass(model, TissueModel):
        cls = model
    else:
        cls = model_class(model)
    base = COLUMNS[:COLUMNS.index("force_true") + 1]
    return (*base, *(f"{n}_true" for n in cls.extra_names), *(f"{n}_true" for n in cls.param_names))


def state_scale(tissue: TissueModel | TissueSchedule, gripper: GripperParams | None = None) -> np.ndarray:
    """Typical magnitude of each closed-loop state (atol = rtol * scale): :data:`STATE_SCALE`'s jaw
    entries, then the tissue's extra states (Zener: the Maxwell force of a 1e-6 rad deformation,
    k_m l sin(th2_hat) 1e-6 N, the smallest over a schedule), then the controller's."""
    from .integrate import default_scale

    tissues = tissue.tissues if isinstance(tissue, TissueSchedule) else (tissue,)
    cls = type(tissues[0])
    extra = np.empty(0)
    if cls.n_extra:
        gp = (gripper or GripperParams()).as_array()
        extra = np.min([default_scale(cls.model_id, tis.as_array(), gp, angle=STATE_SCALE[0])[N_JAW:]
                        for tis in tissues], axis=0)
    return np.concatenate([STATE_SCALE[:N_JAW], extra, STATE_SCALE[N_JAW:]])


def _segments(duration: float, schedule: TissueSchedule, jumps: np.ndarray) -> np.ndarray:
    cuts = [0.0, duration, *schedule.times, *jumps, *np.arange(_RESTART_EVERY, duration, _RESTART_EVERY)]
    cuts = np.unique(np.clip(np.asarray(cuts, float), 0.0, duration))
    return cuts


def _signals(ctrl: SafeGrip | OpenLoop):
    if isinstance(ctrl, SafeGrip):
        return 1, ctrl.reference, ctrl.excitation
    return 0, ctrl.tau2, ctrl.tau4


def _check_size(duration, rate) -> None:
    """At most :data:`~microgrip.records.MAX_SAMPLES` samples (1e300 s would be a numpy
    "Maximum allowed size exceeded"); duration and rate are checked by :func:`_validate`."""
    from .records import MAX_SAMPLES, n_samples

    if all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0
           for v in (duration, rate)) and n_samples(duration, rate) > MAX_SAMPLES:
        raise ParameterError(f"simulate: duration {duration:g} s at rate {rate:g} Hz gives "
                             f"{n_samples(duration, rate):.3g} samples, more than the {MAX_SAMPLES - 1:.0e} one "
                             "simulation holds: shorten the duration or lower the rate")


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
        raise ParameterError(f"simulate: tissue must be a tissue model (Tissue, HuntCrossley, Zener) or a "
                             f"TissueSchedule, got {tissue!r}")
    return tissue


def _integrate_fast(seg_times, x0, q, scale, rtol):
    from . import _compiled

    y, info = scipy.integrate.odeint(_compiled.model_rhs, x0, seg_times, args=(q,), tfirst=True,
                                     Dfun=_compiled.model_jac,
                                     rtol=rtol, atol=rtol * scale, mxstep=1_000_000,
                                     full_output=True)
    if info["message"] != "Integration successful." or not np.isfinite(y).all():
        raise SolverError(f"simulate: the fast engine's LSODA failed between t = {seg_times[0]:g} and "
                          f"{seg_times[-1]:g} s ({info['message'].rstrip('.')}){_SOLVER_HINT}")
    return y


def _integrate_control(seg_times, x0, sys, mode, params, scale, rtol):
    import control as ct

    n_states = sys.nstates
    kwargs = {"rtol": rtol, "atol": rtol * scale[:n_states]}
    try:
        resp = ct.input_output_response(sys, seg_times, 0.0, x0[:n_states], params=params,
                                        solve_ivp_method="Radau", solve_ivp_kwargs=kwargs)
    except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if isinstance(exc, ValueError) and "inf" not in first.lower() and "nan" not in first.lower():
            raise  # not Radau meeting inf/NaN states: a programming error
        raise SolverError(f"simulate: the control engine's Radau failed between t = {seg_times[0]:g} and "
                          f"{seg_times[-1]:g} s ({first}){_SOLVER_HINT}") from None
    states = np.asarray(resp.states).T
    if n_states < len(x0):
        states = np.column_stack([states, np.zeros((len(seg_times), len(x0) - n_states))])
    return states


def simulate(tissue: TissueModel | TissueSchedule, controller: SafeGrip | OpenLoop | AdaptiveGrip | None = None, *,
             gripper: GripperParams | None = None, duration: float = 10.0, rate: float = 10_000.0,
             engine: str = "fast", noise: Noise | None = None, rate_sensor: bool = False, initial_state=None,
             rtol: float | None = None, substeps: int | None = None, progress: bool = False) -> pd.DataFrame:
    """Simulate the gripper pinching a sample and return the measurement table.

    Parameters
    ----------
    tissue : TissueModel or TissueSchedule
        The sample: :class:`~microgrip.params.Tissue` (Kelvin-Voigt c N s/m, k N/m),
        :class:`~microgrip.tissue.HuntCrossley` or :class:`~microgrip.tissue.Zener`, or a schedule
        of samples of one model over time.
    controller : SafeGrip, OpenLoop or AdaptiveGrip, optional
        The safe-grip controller (default; ``SafeGrip(discrete=True)``: the digital one at
        ``rate``), directly given torques, or the estimate-aware digital safe grip
        (:class:`~microgrip.adaptive.AdaptiveGrip`: fast engine only; its table adds
        :data:`~microgrip.adaptive.ADAPTIVE_COLUMNS`).
    gripper : GripperParams, optional
        The paper's gripper by default.
    duration : float
        Simulated time, s.
    rate : float
        Output sample rate, Hz (default 10 kHz); the digital safe grip's rate too.
    engine : {'fast', 'control'}
        Integration engine (see module docstring); both give the same trajectory to ~1e-7.
    noise : Noise, optional
        Measurement noise on theta2, theta4 (and optionally tau2, tau4); the clean values are
        always in the ``<channel>_true`` columns. Under the digital safe grip the angle noise
        is what the controller reads (fed back into tau2); an SNR is then relative to the RMS
        of the channel in the same loop without noise (a noise-free pilot run).
    rate_sensor : bool
        Also report the jaw rates and accelerations as measured columns ``theta*_dot``,
        ``theta*_ddot`` (an ideal, noise-free sensor: the paper's assumption). Off by default: a
        real gripper measures angles only, and estimators must not use the truth unasked.
    initial_state : array_like, optional
        (theta2, theta4 rad, theta2_dot, theta4_dot rad/s[, the tissue's extra states: Zener F_m
        N, 0 if not given]); the neutral configuration at rest by default.
    rtol : float, optional
        Relative tolerance of the continuous engines; absolute tolerances are
        ``rtol * state_scale(tissue)``. Default :data:`DEFAULT_RTOL` of the engine (both agree to
        ~1e-7 of the signal at their defaults).
    substeps : int, optional
        Digital safe grip only: Radau IIA steps per sample interval;
        :func:`~microgrip.dynamics.discrete_substeps` of 1 / rate by default (4 at 10 kHz, ~1e-8
        of the signal; the discrete :func:`~microgrip.dynamics.gripper_system`'s default too).
    progress : bool
        Show a progress bar.

    Returns
    -------
    pandas.DataFrame
        Columns :func:`columns` of the tissue model (SI units; :data:`COLUMNS` for Kelvin-Voigt),
        plus :data:`SENSOR_DERIVATIVE_COLUMNS` with ``rate_sensor``, plus ``tau*_true`` when
        torques are noisy. Under the digital safe grip, ``tau2`` is the torque held over
        [t_k, t_k+1) and ``theta*`` what the controller read at t_k.
        ``df.attrs`` holds ``engine``, ``controller`` and, under the safe grip, ``digital`` and
        ``grip``: whether th4_ref was reached, or why not (:func:`microgrip.controller.grip_status`).
    """
    if gripper is not None and not isinstance(gripper, GripperParams):
        raise ParameterError(f"simulate: gripper must be a GripperParams or None, got {type(gripper).__name__}")
    _check_size(duration, rate)
    if isinstance(controller, AdaptiveGrip):
        from .adaptive import simulate_adaptive

        return simulate_adaptive(tissue, controller, gripper=gripper, duration=duration, rate=rate, engine=engine,
                                 noise=noise, rate_sensor=rate_sensor, initial_state=initial_state, rtol=rtol,
                                 substeps=substeps, progress=progress)
    ctrl = SafeGrip() if controller is None else controller
    rtol = DEFAULT_RTOL.get(engine, 1e-9) if rtol is None else rtol
    schedule = _validate(duration, rate, engine, rtol, ctrl, tissue)
    cls = type(schedule.tissues[0])
    g = gripper or GripperParams()
    if noise is not None and not isinstance(noise, Noise):
        raise ParameterError(f"simulate: noise must be a Noise or None, got {noise!r}")
    digital = isinstance(ctrl, SafeGrip) and ctrl.discrete
    if substeps is not None and not digital:
        raise ParameterError("simulate: substeps sets the Radau steps per sample of the digital safe grip "
                             "(SafeGrip(discrete=True)); the continuous engines take rtol")
    nx = N_JAW + cls.n_extra
    scale = state_scale(schedule, g)
    x = np.zeros(len(scale))
    if initial_state is not None:
        x0 = np.asarray(initial_state, float).ravel()
        sizes = {N_JAW, nx}
        if x0.shape[0] not in sizes or x0.ndim != 1 or not np.isfinite(x0).all():
            extra = f" (and optionally {', '.join(cls.extra_names)})" if cls.n_extra else ""
            raise ParameterError(f"simulate: initial_state must be 4 finite numbers (theta2, theta4, rates){extra}")
        x[:len(x0)] = x0

    n = int(round(duration * rate)) + 1
    t = np.arange(n) / rate
    mode, sig_a, sig_b = _signals(ctrl)
    if digital:
        return _simulate_digital(t, rate, schedule, cls, ctrl, g, engine, noise, bool(rate_sensor), x, substeps)

    jumps = np.concatenate([sig_a.breakpoints(), sig_b.breakpoints()])
    jumps = jumps[(jumps > 0) & (jumps < t[-1])]
    cuts = _segments(float(t[-1]), schedule, jumps)
    jump_set = set(jumps.tolist())
    gp = g.as_array()
    cp = ctrl.as_array() if mode == 1 else SafeGrip().as_array()
    sys = closed_loop(ctrl, g, schedule.tissues[0]) if engine == "control" else None
    specs = (sig_a.spec(), sig_b.spec())  # once: a PRBS rebuilds its bit sequence on every call

    states = np.empty((n, len(x)))
    states[0] = x
    bar = tqdm(total=float(t[-1]), unit="sim s", disable=not progress, leave=False,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
    for a, b in zip(cuts[:-1], cuts[1:], strict=False):
        i0, i1 = np.searchsorted(t, a, side="right"), np.searchsorted(t, b, side="right")
        seg_times = np.concatenate([[a], t[i0:i1]])
        if seg_times[-1] < b:
            seg_times = np.append(seg_times, b)
        tis = schedule.tissues[int(np.searchsorted(schedule.times, a, side="right")) - 1]
        if engine == "fast":
            from ._compiled import pack_model

            q = pack_model(gp, tis.model_id, tis.as_array(), mode, cp, *specs)
            y = _integrate_fast(seg_times, x, q, scale, rtol)
        else:
            # Radau's last stage sits on the segment's end: a segment that ends at a jump
            # evaluates its signals at most at the instant before it (LSODA steps past the end
            # and interpolates back under its error control; it needs no such clamp)
            t_end = float(np.nextafter(b, -np.inf)) if b in jump_set else math.inf
            y = _integrate_control(seg_times, x, sys, mode, {**tis.as_params(), "t_signal_end": t_end}, scale, rtol)
        states[i0:i1] = y[1:1 + i1 - i0]
        x = y[-1]
        bar.update(b - a)
    bar.close()
    if not np.isfinite(states).all():
        raise SolverError(f"simulate: the simulation produced non-finite states{_SOLVER_HINT}")
    return _table(t, states, ctrl, g, schedule, cls, mode, sig_a, sig_b, engine, noise, bool(rate_sensor))


# ---------------------------------------------------------------------------------------------
# The digital safe grip
# ---------------------------------------------------------------------------------------------
def _simulate_digital(t, rate, schedule, cls, ctrl, g, engine, noise, rate_sensor, x, substeps) -> pd.DataFrame:
    from .integrate import default_scale

    dt = check_sample_time(ctrl, 1.0 / rate)
    nsub = discrete_substeps(dt, g) if substeps is None else integer("simulate: substeps", substeps, lo=1, hi=100_000)
    n = len(t)
    nx = N_JAW + cls.n_extra
    gp = g.as_array()
    P = np.array([tis.as_array() for tis in schedule.tissues])
    SC = np.array([default_scale(cls.model_id, p, gp) for p in P])
    loop = {"t": t, "dt": dt, "nsub": nsub, "nx": nx, "gp": gp, "cp": ctrl.as_array(),
            "fz": filter_zoh(ctrl.filter_frequency, dt), "ref": ctrl.reference(t), "exc": ctrl.excitation(t),
            "P": P, "SC": SC, "t_switch": np.asarray(schedule.times, float), "model_id": cls.model_id,
            "ctrl": ctrl, "g": g}
    run = _digital_fast if engine == "fast" else _digital_control
    angle_noise = np.zeros((n, 2))
    angle_channels = [] if noise is None else [c for c in ("theta2", "theta4") if getattr(noise, c) is not None]
    if angle_channels:
        draws = unit_draws(noise, n)
        pilot = None
        if any(getattr(noise, c).snr_db is not None for c in angle_channels):
            pilot, _, _ = run(loop, x, angle_noise, schedule)  # the SNR's reference: the noise-free loop
        for j, c in enumerate(("theta2", "theta4")):
            spec = getattr(noise, c)
            if spec is not None:
                sd = spec.sigma if spec.sigma is not None else spec.std(pilot[:, j])
                angle_noise[:, j] = sd * draws[c]
    states, tau2, raw = run(loop, x, angle_noise, schedule)
    if not np.isfinite(states).all():
        raise SolverError(f"simulate: the digital loop produced non-finite states{_SOLVER_HINT}")
    measured = states[:, :2] + angle_noise
    torque_noise = None
    if noise is not None and (noise.tau2 is not None or noise.tau4 is not None):
        torque_noise = Noise(tau2=noise.tau2, tau4=noise.tau4, seed=noise.seed)  # the same draws (per channel)
    df = _table(t, states, ctrl, g, schedule, cls, 1, ctrl.reference, ctrl.excitation, engine, torque_noise,
                rate_sensor, digital={"tau2": tau2, "raw": raw, "theta": measured})
    return df


def _digital_fast(loop, x, angle_noise, schedule):
    """The compiled digital loop. Returns (states (n, nx + 3), tau2 (n,), raw (n,))."""
    from . import _compiled
    from .integrate import STATUS_OK, make_workspace

    t, nx = loop["t"], loop["nx"]
    n = len(t)
    x_out = np.empty((n, nx))
    c_out = np.empty((n, 4))
    tau = np.empty(n)
    ws = make_workspace(nx, loop["P"].shape[1])
    st, k = _compiled.digital_safe_grip_loop(
        np.ascontiguousarray(x[:nx]), np.ascontiguousarray(x[nx:]), t, loop["dt"], loop["nsub"], loop["model_id"],
        loop["P"], loop["SC"], loop["t_switch"], loop["gp"], loop["cp"], loop["fz"], loop["ref"], loop["exc"],
        np.ascontiguousarray(angle_noise), x_out, c_out, tau, ws)
    if st != STATUS_OK:
        raise SolverError(f"simulate: the digital loop's zero-order-hold step failed on the interval from t = "
                          f"{t[k]:.6g} s (status {st}); try substeps={2 * loop['nsub']}")
    return np.column_stack([x_out, c_out[:, :3]]), tau, c_out[:, 3]


def _digital_control(loop, x, angle_noise, schedule):
    """python-control's input_output_response on the discrete loop, one run per tissue of the
    schedule; a switch inside a sample interval is stepped by the same split as the fast loop."""
    import control as ct

    from . import _compiled
    from .integrate import STATUS_OK

    t, dt, nx, gp, cp, fz = loop["t"], loop["dt"], loop["nx"], loop["gp"], loop["cp"], loop["fz"]
    n = len(t)
    noisy = bool(np.any(angle_noise))
    sys = closed_loop(loop["ctrl"], loop["g"], schedule.tissues[0], dt=dt, nsub=loop["nsub"],
                      noise=angle_noise if noisy else None)
    states = np.empty((n, nx + 3))
    tau = np.empty(n)
    stepper = _compiled.ZohStepper(nx, loop["P"].shape[1])
    times = loop["t_switch"]
    k, state = 0, np.array(x, float)
    while True:
        it = int(np.searchsorted(times, t[k], side="right")) - 1
        nxt = times[it + 1] if it + 1 < len(times) else math.inf
        kb = min(n - 1, int(np.searchsorted(t, nxt, side="right")) - 1)
        if kb > k:
            resp = ct.input_output_response(sys, t[k:kb + 1], 0.0, state, params=schedule.tissues[it].as_params())
            states[k:kb + 1] = np.asarray(resp.states).T
            tau[k:kb + 1] = np.asarray(resp.outputs)[5]
        state = states[kb] if kb > k else state
        states[kb] = state
        law = _compiled.discrete_safe_grip(state[nx], state[nx + 1], state[nx + 2], state[0] + angle_noise[kb, 0],
                                           state[1] + angle_noise[kb, 1], loop["ref"][kb], loop["exc"][kb], cp, gp,
                                           fz, dt)
        tau[kb] = law[0]
        if kb == n - 1:
            break
        if t[kb] == nxt:  # the switch is on a sample: the next tissue's run starts there
            k = kb
            continue
        plant = np.array(state[:nx])
        st = _compiled.interval(plant, law[0], 0.0, kb, t, dt, loop["nsub"], loop["model_id"], loop["P"], loop["SC"],
                                times, it, gp, stepper.ys, stepper.tp, stepper.S, stepper.ws)
        if st != STATUS_OK:
            raise SolverError(f"simulate: the zero-order-hold step failed on the interval from t = {t[kb]:.6g} s "
                              f"(status {st}); try substeps={2 * loop['nsub']}")
        k, state = kb + 1, np.concatenate([plant, law[1:4]])
    c = states[:, nx:]
    _, _, _, _, raw = safe_grip_core(c[:, 0], c[:, 1], c[:, 2], states[:, 0] + angle_noise[:, 0],
                                     states[:, 1] + angle_noise[:, 1], loop["ref"], loop["exc"], cp, gp)
    return states, tau, raw


def _tones(sig) -> np.ndarray | None:
    """Frequencies (Hz) of a sum-of-sines excitation, None for any other signal."""
    try:
        _, freq = dither_tones(sig)
    except SettingError:
        return None
    freq = freq[freq > 0]
    return freq if freq.size else None


def _table(t, states, ctrl, g, schedule, cls, mode, sig_a, sig_b, engine, noise, rate_sensor,
           digital=None) -> pd.DataFrame:
    nx = N_JAW + cls.n_extra
    th2, th4, w2, w4 = states[:, :N_JAW].T
    z, th4f, th4f_dot = states[:, nx:nx + len(CONTROLLER_STATES)].T
    gp = g.as_array()
    a_val, b_val = sig_a(t), sig_b(t)
    attrs: dict = {"engine": engine, "controller": type(ctrl).__name__}
    if digital is not None:
        tau2, raw = digital["tau2"], digital["raw"]
        tau4 = np.zeros_like(t)
    elif mode == 1:
        tau2, _, _, _, raw = safe_grip_core(z, th4f, th4f_dot, th2, th4, a_val, b_val, ctrl.as_array(), gp)
        tau4 = np.zeros_like(t)
    else:
        tau2, tau4 = a_val, b_val
    if cls is KelvinVoigt:
        c_true, k_true = schedule.values(t)
        a2, a4, u, ud, f = accelerations_core(th2, th4, w2, w4, tau2, tau4, c_true, k_true, gp)
        truth = {"c_true": c_true, "k_true": k_true}
    else:
        from ._compiled import model_outputs_many

        P = np.ascontiguousarray(schedule.parameters(t))
        xm = states[:, N_JAW] if cls.n_extra else np.zeros_like(t)
        a2, a4, u, ud, f = (np.empty_like(t) for _ in range(5))
        model_outputs_many(*(np.ascontiguousarray(v) for v in (th2, th4, w2, w4, xm, tau2, tau4)), cls.model_id, P,
                           gp, a2, a4, u, ud, f)
        truth = {f"{name}_true": states[:, N_JAW + i] for i, name in enumerate(cls.extra_names)}
        truth.update({f"{name}_true": P[:, j] for j, name in enumerate(cls.param_names)})
    if mode == 1:
        attrs["digital"] = digital is not None
        # judged on the controller's own torque, the excitation's tones fitted out over a period of
        # the lowest: on the raw torque a 2 Hz tone's half-period read as drift ('creeping', 'not
        # settled' on the paper's first sample under the multisine input, which settles in ms)
        attrs["grip"] = dithered_grip_status(ctrl, t, th4, raw - b_val, u, tones=_tones(ctrl.excitation))
    measured = (th2, th4) if digital is None else (digital["theta"][:, 0], digital["theta"][:, 1])
    df = pd.DataFrame({
        "t": t, "theta2": measured[0], "theta4": measured[1], "tau2": tau2, "tau4": tau4,
        "theta2_true": th2, "theta4_true": th4, "theta2_dot_true": w2, "theta4_dot_true": w4,
        "theta2_ddot_true": a2, "theta4_ddot_true": a4, "u_true": u, "u_dot_true": ud, "force_true": f,
        **truth,
    })
    if rate_sensor:
        df = df.assign(theta2_dot=w2, theta4_dot=w4, theta2_ddot=a2, theta4_ddot=a4)
    df = apply_noise(df, noise)
    df.attrs.update(attrs)
    return df
