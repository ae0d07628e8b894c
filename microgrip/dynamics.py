"""Jaw dynamics, paper eqs (1)-(2), and the gripper as a python-control ``NonlinearIOSystem``.

The sample is a massless element along BC whose force F (tension positive) is given by a tissue
model (:mod:`microgrip.tissue`; the paper's Kelvin-Voigt F = c u_dot + k u by default)::

    I2 th2_ddot = -c2 th2_dot - k2 th2 - s2 F + tau2
    I4 th4_ddot = -c4 th4_dot - k4 th4 + s4 F + tau4

plus, for models with an internal state (Zener's Maxwell force F_m), that state's rate.

The ``*_core`` functions use numpy ufuncs only, so the same source is compiled by numba for the
fast engine, the integrator and the estimators (:mod:`microgrip._compiled`,
:mod:`microgrip.integrate`). :func:`accelerations_core` is the Kelvin-Voigt case with scalar
(c, k), vectorised over numpy arrays; :func:`tissue_accelerations_core` takes any model by id
and packed parameters (scalars, compiled code).
"""

from __future__ import annotations

import control as ct
import numpy as np
from numba.extending import register_jitable

from .errors import SettingError
from .kinematics import deformation_core, deformation_gp_core, deformation_grad_core, u_dot_core
from .layout import (  # noqa: F401  (GP_* re-exported: their historical home)
    GP_C2,
    GP_C4,
    GP_D,
    GP_I2,
    GP_I4,
    GP_K2,
    GP_K4,
    GP_L,
    GP_TH2H,
    GP_TH4H,
    GP_UHAT,
    N_JAW,
)
from .params import GripperParams, Tissue
from .tissue import KelvinVoigt, TissueModel, force_core, force_partials_core, model_class

__all__ = [
    "STATES",
    "INPUTS",
    "OUTPUTS",
    "accelerations",
    "accelerations_core",
    "tissue_accelerations_core",
    "accelerations_kin_core",
    "jacobian_core",
    "stored_energy",
    "gripper_system",
    "DISCRETE_STEP_LIMIT",
]

#: omega_jaw h per Radau IIA step of the discrete gripper (:func:`gripper_system` with ``dt``) and
#: of the digital loop of :func:`microgrip.simulate.simulate`: 4 steps per sample at 10 kHz.
#: Measured on the digital safe grip (0.2 s at 10 kHz against 16 steps a sample; max error over
#: max signal, theta4 / theta2), paper cases 1-3: 1 step (integrate.default_substeps' 0.5)
#: 1e-5 / 3e-6; 2 steps 3e-7 / 9e-8; 3 steps 4e-8 / 1e-8; 4 steps 1e-8 / 3e-9.
DISCRETE_STEP_LIMIT = 0.15

STATES = ("theta2", "theta4", "theta2_dot", "theta4_dot")
INPUTS = ("tau2", "tau4")
OUTPUTS = ("theta2", "theta4", "u", "u_dot", "force")


@register_jitable(inline="always")
def accelerations_core(th2, th4, w2, w4, tau2, tau4, c, k, gp):
    """(th2_ddot, th4_ddot, u, u_dot, F) of a Kelvin-Voigt sample (c N s/m, k N/m), packed ``gp``.

    Vectorised over numpy arrays (c and k may be arrays too); complex states give complex-step
    derivatives.
    """
    u, s2, s4 = deformation_core(th2, th4, gp[GP_D], gp[GP_L], gp[GP_TH2H], gp[GP_TH4H], gp[GP_UHAT])
    ud = u_dot_core(s2, s4, w2, w4)
    f = c * ud + k * u
    a2 = (-gp[GP_C2] * w2 - gp[GP_K2] * th2 - s2 * f + tau2) / gp[GP_I2]
    a4 = (-gp[GP_C4] * w4 - gp[GP_K4] * th4 + s4 * f + tau4) / gp[GP_I4]
    return a2, a4, u, ud, f


@register_jitable(inline="always")
def accelerations_kin_core(th2, th4, w2, w4, xm, tau2, tau4, model_id, p, gp):
    """:func:`tissue_accelerations_core` plus the lever arms: (a2, a4, dxm, u, u_dot, F, s2, s4)."""
    u, s2, s4 = deformation_gp_core(th2, th4, gp)
    ud = u_dot_core(s2, s4, w2, w4)
    f, dxm = force_core(model_id, p, u, ud, xm)
    a2 = (-gp[GP_C2] * w2 - gp[GP_K2] * th2 - s2 * f + tau2) / gp[GP_I2]
    a4 = (-gp[GP_C4] * w4 - gp[GP_K4] * th4 + s4 * f + tau4) / gp[GP_I4]
    return a2, a4, dxm, u, ud, f, s2, s4


@register_jitable(inline="always")
def tissue_accelerations_core(th2, th4, w2, w4, xm, tau2, tau4, model_id, p, gp):
    """Jaw accelerations for any tissue model: (th2_ddot, th4_ddot, d(xm)/dt, u, u_dot, F).

    Parameters
    ----------
    th2, th4 : float
        Jaw displacements, rad.
    w2, w4 : float
        Jaw rates, rad/s.
    xm : float
        The tissue's extra state (Zener: F_m, N; 0.0 for the others).
    tau2, tau4 : float
        Torques, N m.
    model_id : int
        Tissue model id (:mod:`microgrip.layout`).
    p : array
        Packed tissue parameters (SI).
    gp : array
        Packed gripper constants (:meth:`GripperParams.as_array`).

    Returns
    -------
    th2_ddot, th4_ddot (rad/s^2), d(xm)/dt (N/s), u (m), u_dot (m/s), F (N, tension positive).

    Scalars only (the Hunt-Crossley branch needs them); complex arguments (all states, and ``p``
    as a complex array) give complex-step derivatives.
    """
    a2, a4, dxm, u, ud, f, _, _ = accelerations_kin_core(th2, th4, w2, w4, xm, tau2, tau4, model_id, p, gp)
    return a2, a4, dxm, u, ud, f


@register_jitable
def jacobian_core(model_id, p, pcx, gp, th2, th4, w2, w4, xm, tau2, tau4, n_extra, n_logp, dfp, dgp, jac):
    """Analytic Jacobian of the state derivative, unscaled, in compiled code.

    The state is (th2, th4, w2, w4[, xm]) with nx = 4 + ``n_extra``; writes d(x_dot)/dx into
    ``jac[:, :nx]`` and, if ``n_logp`` > 0, d(x_dot)/d(log p_j) into ``jac[:, nx + j]``. The
    kinematics' derivatives are analytic (:func:`~microgrip.kinematics.deformation_grad_core`),
    the tissue force's come from complex steps of :func:`~microgrip.tissue.force_core`
    (:func:`~microgrip.tissue.force_partials_core`; ``pcx``, ``dfp``, ``dgp`` are work arrays of
    len(p)). Returns (th2_ddot, th4_ddot, d(xm)/dt).
    """
    u, s2, s4, s2_2, s2_4, s4_2, s4_4 = deformation_grad_core(th2, th4, gp)
    ud = s2 * w2 - s4 * w4
    f, g, f_u, f_v, f_x, g_u, g_v, g_x = force_partials_core(model_id, p, pcx, u, ud, xm, n_extra, n_logp,
                                                             dfp, dgp)
    i2 = 1.0 / gp[GP_I2]
    i4 = 1.0 / gp[GP_I4]
    # d(u_dot)/d(th2, th4); du/dth2 = s2, du/dth4 = -s4, d(u_dot)/dw2 = s2, d(u_dot)/dw4 = -s4
    v_2 = s2_2 * w2 - s4_2 * w4
    v_4 = s2_4 * w2 - s4_4 * w4
    f_2 = f_u * s2 + f_v * v_2
    f_4 = -f_u * s4 + f_v * v_4
    f_w2 = f_v * s2
    f_w4 = -f_v * s4
    nx = N_JAW + n_extra
    for r in range(nx):
        for q in range(nx + n_logp):
            jac[r, q] = 0.0
    jac[0, 2] = 1.0
    jac[1, 3] = 1.0
    jac[2, 0] = (-gp[GP_K2] - s2_2 * f - s2 * f_2) * i2
    jac[2, 1] = (-s2_4 * f - s2 * f_4) * i2
    jac[2, 2] = (-gp[GP_C2] - s2 * f_w2) * i2
    jac[2, 3] = -s2 * f_w4 * i2
    jac[3, 0] = (s4_2 * f + s4 * f_2) * i4
    jac[3, 1] = (-gp[GP_K4] + s4_4 * f + s4 * f_4) * i4
    jac[3, 2] = s4 * f_w2 * i4
    jac[3, 3] = (-gp[GP_C4] + s4 * f_w4) * i4
    if n_extra > 0:
        jac[2, 4] = -s2 * f_x * i2
        jac[3, 4] = s4 * f_x * i4
        jac[4, 0] = g_u * s2 + g_v * v_2
        jac[4, 1] = -g_u * s4 + g_v * v_4
        jac[4, 2] = g_v * s2
        jac[4, 3] = -g_v * s4
        jac[4, 4] = g_x
    for j in range(n_logp):
        jac[2, nx + j] = -s2 * dfp[j] * i2
        jac[3, nx + j] = s4 * dfp[j] * i4
        if n_extra > 0:
            jac[4, nx + j] = dgp[j]
    a2 = (-gp[GP_C2] * w2 - gp[GP_K2] * th2 - s2 * f + tau2) * i2
    a4 = (-gp[GP_C4] * w4 - gp[GP_K4] * th4 + s4 * f + tau4) * i4
    return a2, a4, g


def accelerations(theta2, theta4, theta2_dot, theta4_dot, tau2, tau4, tissue: Tissue,
                  gripper: GripperParams | None = None):
    """Jaw angular accelerations, rad/s^2, and (u m, u_dot m/s, force N), vectorised.

    Parameters
    ----------
    theta2, theta4 : array_like
        Jaw displacements, rad.
    theta2_dot, theta4_dot : array_like
        Jaw rates, rad/s.
    tau2, tau4 : array_like
        Comb-drive torques, N m.
    tissue : Tissue
        Sample damping c (N s/m) and stiffness k (N/m).
    gripper : GripperParams, optional
        The paper's by default.
    """
    if not isinstance(tissue, KelvinVoigt):
        raise SettingError(f"accelerations takes Kelvin-Voigt tissue (c, k), got {tissue.model}: use "
                           f"tissue_accelerations_core for the other models")
    gp = (gripper or GripperParams()).as_array()
    args = [np.asarray(a, float) for a in (theta2, theta4, theta2_dot, theta4_dot, tau2, tau4)]
    return accelerations_core(*args, tissue.c, tissue.k, gp)


def stored_energy(theta2, theta4, theta2_dot, theta4_dot, tissue: TissueModel,
                  gripper: GripperParams | None = None, extra=None):
    """Jaw kinetic + hinge springs + sample elastic energy, J. Never increases with zero torque.

    ``extra`` is the tissue's extra state where it has one (Zener: F_m, N; its Maxwell spring
    stores F_m^2 / (2 k_m)).
    """
    g = gripper or GripperParams()
    u, _, _ = deformation_core(np.asarray(theta2, float), np.asarray(theta4, float),
                               g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)
    return (0.5 * g.I2 * np.square(theta2_dot) + 0.5 * g.I4 * np.square(theta4_dot)
            + 0.5 * g.k2 * np.square(theta2) + 0.5 * g.k4 * np.square(theta4)
            + tissue.energy(u, extra))


def gripper_system(gripper: GripperParams | None = None, tissue: TissueModel | None = None,
                   name: str = "gripper", tissue_model: str | None = None, *, dt: float | None = None,
                   nsub: int | None = None) -> ct.NonlinearIOSystem:
    """The gripper as a python-control nonlinear I/O system, continuous or (``dt``) discrete.

    States ``theta2, theta4`` (rad), ``theta2_dot, theta4_dot`` (rad/s), then the tissue's extra
    states (Zener: ``F_m``, N); inputs ``tau2, tau4`` (N m); outputs ``theta2, theta4`` (rad),
    ``u`` (m), ``u_dot`` (m/s), ``force`` (N). The tissue parameters are python-control
    parameters (``params={'c': ..., 'k': ...}`` for Kelvin-Voigt, the model's
    ``param_names`` otherwise), so one system serves every sample of that model; ``tissue`` sets
    the defaults.

    Parameters
    ----------
    gripper : GripperParams, optional
        The paper's by default.
    tissue : TissueModel, optional
        Default parameters, and the model if ``tissue_model`` is not given. Kelvin-Voigt paper
        case 1 by default; required for the other models.
    name : str
        System name.
    tissue_model : {'kelvin-voigt', 'hunt-crossley', 'zener'}, optional
        The tissue model (that of ``tissue`` by default).
    dt : float, optional
        Sample time, s: a discrete system (timebase ``dt``, the same signal names) whose update
        is one zero-order-hold interval of the compiled Radau IIA integrator
        (:func:`microgrip.integrate.step_core`, torques held at their sampled values, ``nsub``
        steps, state scales :func:`~microgrip.integrate.default_scale` of the tissue). Each update
        starts afresh (no Newton matrices or predictor carried over), so it is a pure function
        of (state, torques, params): the digital loop of :func:`microgrip.simulate.simulate`
        runs the very same step.
    nsub : int, optional
        Radau steps per sample (discrete only); by default
        ``integrate.default_substeps(dt, gripper, limit=DISCRETE_STEP_LIMIT)`` (4 at 10 kHz: ~1e-8
        of the signal; the integrator's own default, 1 step at 10 kHz, is ~1e-5 off on theta4
        under a zero-order hold, see :data:`DISCRETE_STEP_LIMIT`).
    """
    gp = (gripper or GripperParams()).as_array()
    cls = model_class(tissue_model) if tissue_model is not None else type(tissue or Tissue(8.4e-6, 2.5e-3))
    if tissue is None:
        if cls is not KelvinVoigt:
            raise SettingError(f"gripper_system: give tissue= default parameters for the {cls.model} model "
                               f"({', '.join(cls.param_names)})")
        tissue = Tissue(c=8.4e-6, k=2.5e-3)
    if not isinstance(tissue, cls):
        raise SettingError(f"gripper_system: tissue is {tissue.model}, tissue_model is {cls.model}; give one model")
    default = tissue.as_params()
    if dt is not None:
        return _discrete_gripper_system(gripper or GripperParams(), cls, default, name, dt, nsub)
    if nsub is not None:
        raise SettingError("gripper_system: nsub sets the substeps of the discrete system: give dt too")

    if cls is KelvinVoigt:
        def updfcn(t, x, u, params):
            a2, a4, _, _, _ = accelerations_core(x[0], x[1], x[2], x[3], u[0], u[1],
                                                 params["c"], params["k"], gp)
            return np.array([x[2], x[3], a2, a4])

        def outfcn(t, x, u, params):
            _, _, uu, ud, f = accelerations_core(x[0], x[1], x[2], x[3], 0.0, 0.0,
                                                 params["c"], params["k"], gp)
            return np.array([x[0], x[1], uu, ud, f])

        return ct.nlsys(updfcn, outfcn, states=list(STATES), inputs=list(INPUTS),
                        outputs=list(OUTPUTS), params=default, name=name)

    model_id, names, n_extra = cls.model_id, cls.param_names, cls.n_extra

    def _packed(params):
        return np.array([params[n] for n in names], dtype=float)

    def updfcn(t, x, u, params):
        xm = float(x[N_JAW]) if n_extra else 0.0
        a2, a4, dxm, _, _, _ = tissue_accelerations_core(float(x[0]), float(x[1]), float(x[2]), float(x[3]),
                                                         xm, float(u[0]), float(u[1]), model_id,
                                                         _packed(params), gp)
        return np.array([x[2], x[3], a2, a4, dxm][:N_JAW + n_extra])

    def outfcn(t, x, u, params):
        xm = float(x[N_JAW]) if n_extra else 0.0
        _, _, _, uu, ud, f = tissue_accelerations_core(float(x[0]), float(x[1]), float(x[2]), float(x[3]),
                                                       xm, 0.0, 0.0, model_id, _packed(params), gp)
        return np.array([x[0], x[1], uu, ud, f])

    return ct.nlsys(updfcn, outfcn, states=[*STATES, *cls.extra_names], inputs=list(INPUTS),
                    outputs=list(OUTPUTS), params=default, name=name)


def discrete_substeps(dt: float, gripper: GripperParams | None = None) -> int:
    """Default Radau steps per sample of the discrete gripper: omega_jaw h <= :data:`DISCRETE_STEP_LIMIT`."""
    from .integrate import default_substeps

    return default_substeps(dt, gripper, limit=DISCRETE_STEP_LIMIT)


def _discrete_gripper_system(g: GripperParams, cls, default: dict, name: str, dt, nsub) -> ct.NonlinearIOSystem:
    from . import _compiled, integrate
    from .errors import SolverError
    from .validation import integer, number

    dt = number("gripper_system: dt", dt, positive=True, unit="s")
    nsub = discrete_substeps(dt, g) if nsub is None else integer("gripper_system: nsub", nsub, lo=1, hi=100_000)
    gp = g.as_array()
    model_id, names, nx = cls.model_id, cls.param_names, N_JAW + cls.n_extra
    work = _compiled.ZohStepper(nx, len(names))

    def _packed(params):
        return np.array([params[n] for n in names], dtype=float)

    def updfcn(t, x, u, params):
        p = _packed(params)
        x_new = np.array(x, dtype=float)
        st = work.step(x_new, float(u[0]), float(u[1]), dt, nsub, model_id, p, gp,
                       integrate.default_scale(model_id, p, gp))
        if st != integrate.STATUS_OK:
            raise SolverError(f"gripper_system (dt = {dt:g} s): the zero-order-hold step from t = {float(t):.6g} s "
                              f"failed (status {st}); try nsub={2 * nsub}")
        return x_new

    def outfcn(t, x, u, params):
        xm = float(x[N_JAW]) if nx > N_JAW else 0.0
        _, _, _, uu, ud, f = tissue_accelerations_core(float(x[0]), float(x[1]), float(x[2]), float(x[3]), xm, 0.0,
                                                       0.0, model_id, _packed(params), gp)
        return np.array([x[0], x[1], uu, ud, f])

    return ct.nlsys(updfcn, outfcn, states=[*STATES, *cls.extra_names], inputs=list(INPUTS), outputs=list(OUTPUTS),
                    params=default, dt=dt, name=name)
