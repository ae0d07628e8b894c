"""numba-compiled versions of the pure model functions, and the closed-loop right-hand side.

Nothing here is new physics: each kernel is ``numba.njit`` applied to the very function that the
numpy/python-control code uses, so the engines cannot drift apart.
"""

from __future__ import annotations

import math

import numpy as np
from numba.extending import register_jitable

from . import controller as _controller
from . import dynamics as _dynamics
from . import integrate as _integrate
from . import kinematics as _kinematics
from . import signals as _signals
from ._numba_cache import cached_jit
from .layout import (
    CP_WF,
    GP_I2,
    MODEL_KV,
    MODEL_N_EXTRA,
    N_CP,
    N_GP,
    N_JAW,
    PK_C,
    PK_HEAD,
    PK_K,
    PK_KIND_A,
    PK_KIND_B,
    PK_LEN_A,
    PK_LEN_B,
    PK_MODE,
)

_jit = cached_jit()

chain = _jit(_kinematics.chain_core)
u_dot = _jit(_kinematics.u_dot_core)
# The cores are ``register_jitable``: plain Python when called from numpy code, inlined when called
# from compiled code.
accelerations = _jit(_dynamics.accelerations_core)
evaluate = _jit(_signals.evaluate_core)
safe_grip = _jit(_controller.safe_grip_core)
discrete_safe_grip = _jit(_controller.discrete_safe_grip_core)
tissue_accelerations = _jit(_dynamics.tissue_accelerations_core)

MODE_OPEN, MODE_SAFE_GRIP = 0, 1


@_jit
def evaluate_many(kind, p, t):
    """Vectorised signal evaluation."""
    out = np.empty(t.shape[0])
    for i in range(t.shape[0]):
        out[i] = evaluate(kind, p, t[i])
    return out


@_jit
def closed_loop_rhs(t, x, gp, c, k, mode, cp, k_a, p_a, k_b, p_b):
    """d/dt of (theta2, theta4, theta2_dot, theta4_dot, z, theta4_f, theta4_f_dot).

    Open loop (mode 0): signals a, b are tau2, tau4 and the controller states stay put. Safe
    grip (mode 1): a is th4_ref(t), b the excitation added to tau2.
    """
    dx = np.zeros(7)
    if mode == MODE_SAFE_GRIP:
        ref = evaluate(k_a, p_a, t)
        exc = evaluate(k_b, p_b, t)
        tau2, dz, ddf, _, _ = safe_grip(x[4], x[5], x[6], x[0], x[1], ref, exc, cp, gp)
        tau4 = 0.0
        dx[4] = dz
        dx[5] = x[6]
        dx[6] = ddf
    else:
        tau2 = evaluate(k_a, p_a, t)
        tau4 = evaluate(k_b, p_b, t)
    a2, a4, _, _, _ = accelerations(x[0], x[1], x[2], x[3], tau2, tau4, c, k, gp)
    dx[0] = x[2]
    dx[1] = x[3]
    dx[2] = a2
    dx[3] = a4
    return dx


def pack(gp, c, k, mode, cp, sig_a, sig_b):
    """All constants of one closed-loop segment in one float array.

    LSODA calls the right-hand side through Python; numba's dispatcher type-checks every argument,
    so one array instead of nine halves the cost of a call.
    """
    k_a, p_a = sig_a
    k_b, p_b = sig_b
    head = np.array([c, k, mode, k_a, len(p_a), k_b, len(p_b)], dtype=float)
    return np.concatenate([head, gp, cp, p_a, p_b])


@_jit
def packed_rhs(t, x, q):
    """:func:`closed_loop_rhs` on a :func:`pack`-ed constant array."""
    na, nb = int(q[PK_LEN_A]), int(q[PK_LEN_B])
    o_cp = PK_HEAD + N_GP
    o_a = o_cp + N_CP
    gp = q[PK_HEAD:o_cp]
    cp = q[o_cp:o_a]
    p_a = q[o_a:o_a + na]
    p_b = q[o_a + na:o_a + na + nb]
    return closed_loop_rhs(t, x, gp, q[PK_C], q[PK_K], int(q[PK_MODE]), cp, int(q[PK_KIND_A]), p_a,
                           int(q[PK_KIND_B]), p_b)


_CS_H = 1e-30  # complex-step size, relative to each state's scale


@_jit
def packed_jac(t, x, q):
    """Jacobian d(rhs)/dx of :func:`packed_rhs`, in compiled code (one Python call, not 14).

    Jaw block: complex steps of the same compiled kernel as the right-hand side (exact to
    round-off, 4 kernel calls). Safe-grip controller: central differences of
    :func:`~microgrip.controller.safe_grip_core` (it uses max/min/abs/log1p, not analytic in
    complex arithmetic) over the states it reads (theta2, theta4, z, theta4_f), chained into the
    jaw rows through tau2; the filter rows are linear and written directly.
    """
    na, nb = int(q[PK_LEN_A]), int(q[PK_LEN_B])
    o_cp = PK_HEAD + N_GP
    o_a = o_cp + N_CP
    gp = q[PK_HEAD:o_cp]
    cp = q[o_cp:o_a]
    p_a = q[o_a:o_a + na]
    p_b = q[o_a + na:o_a + na + nb]
    c, k, mode = q[PK_C], q[PK_K], int(q[PK_MODE])
    n = x.shape[0]
    jac = np.zeros((n, n))
    ref = 0.0
    exc = 0.0
    if mode == MODE_SAFE_GRIP:
        ref = evaluate(int(q[PK_KIND_A]), p_a, t)
        exc = evaluate(int(q[PK_KIND_B]), p_b, t)
        tau2, _, _, _, _ = safe_grip(x[4], x[5], x[6], x[0], x[1], ref, exc, cp, gp)
        tau4 = 0.0
    else:
        tau2 = evaluate(int(q[PK_KIND_A]), p_a, t)
        tau4 = evaluate(int(q[PK_KIND_B]), p_b, t)
    for j in range(4):
        hj = _CS_H * max(abs(x[j]), _JAC_SCALE[j])
        y0 = complex(x[0], hj if j == 0 else 0.0)
        y1 = complex(x[1], hj if j == 1 else 0.0)
        y2 = complex(x[2], hj if j == 2 else 0.0)
        y3 = complex(x[3], hj if j == 3 else 0.0)
        a2, a4, _, _, _ = accelerations(y0, y1, y2, y3, complex(tau2, 0.0), complex(tau4, 0.0), c, k, gp)
        jac[2, j] = a2.imag / hj
        jac[3, j] = a4.imag / hj
    jac[0, 2] = 1.0
    jac[1, 3] = 1.0
    if mode == MODE_SAFE_GRIP:
        xp = x.copy()
        for j in (0, 1, 4, 5):
            h = 1e-7 * max(abs(x[j]), _JAC_SCALE[j])
            xp[j] = x[j] + h
            tp, dzp, _, _, _ = safe_grip(xp[4], xp[5], xp[6], xp[0], xp[1], ref, exc, cp, gp)
            xp[j] = x[j] - h
            tm, dzm, _, _, _ = safe_grip(xp[4], xp[5], xp[6], xp[0], xp[1], ref, exc, cp, gp)
            xp[j] = x[j]
            jac[2, j] += (tp - tm) / (2.0 * h) / gp[GP_I2]  # a2 = (... + tau2) / I2
            jac[4, j] = (dzp - dzm) / (2.0 * h)
        wf = cp[CP_WF]
        jac[5, 6] = 1.0
        jac[6, 1] = wf * wf  # th4f_ddot = wf^2 (th4 - th4f) - 2 wf th4f_dot
        jac[6, 5] = -wf * wf
        jac[6, 6] = -2.0 * wf
    return jac


# Typical state magnitudes for the difference steps (same order as simulate.STATE_SCALE).
_JAC_SCALE = np.array([1e-6, 1e-6, 1e-4, 1e-4, 1e-11, 1e-6, 1e-4])


# ---------------------------------------------------------------------------------------------
# Any tissue model: the closed loop of the continuous engines
# ---------------------------------------------------------------------------------------------
#: Head of :func:`pack_model`'s array: tissue model id, number of its parameters, mode, signal a
#: (kind, length), signal b (kind, length); then gp, cp, p, p_a, p_b. (Read by the kernels below
#: only: the Kelvin-Voigt layout of :func:`pack` is ``layout.PK_*``.)
MQ_MODEL, MQ_NP, MQ_MODE, MQ_KIND_A, MQ_LEN_A, MQ_KIND_B, MQ_LEN_B = range(7)
MQ_HEAD = 7


def pack_model(gp, model_id, p, mode, cp, sig_a, sig_b):
    """The constants of one closed-loop segment of any tissue model in one float array.

    The state is (theta2, theta4, theta2_dot, theta4_dot, the tissue's extra states, z,
    theta4_f, theta4_f_dot): python-control's order for the interconnected closed loop.
    """
    k_a, p_a = sig_a
    k_b, p_b = sig_b
    p = np.asarray(p, dtype=float)
    head = np.array([model_id, len(p), mode, k_a, len(p_a), k_b, len(p_b)], dtype=float)
    return np.concatenate([head, gp, cp, p, p_a, p_b])


@_jit
def _loop_inputs(t, q, gp, cp, x, oc, mode):
    """(tau2, tau4, dz/dt, d2(theta4_f)/dt2, ref, exc) of a :func:`pack_model` segment at time t."""
    na, nb, n_p = int(q[MQ_LEN_A]), int(q[MQ_LEN_B]), int(q[MQ_NP])
    o_a = MQ_HEAD + N_GP + N_CP + n_p
    p_a = q[o_a:o_a + na]
    p_b = q[o_a + na:o_a + na + nb]
    a = evaluate(int(q[MQ_KIND_A]), p_a, t)
    b = evaluate(int(q[MQ_KIND_B]), p_b, t)
    if mode == MODE_SAFE_GRIP:
        tau2, dz, ddf, _, _ = safe_grip(x[oc], x[oc + 1], x[oc + 2], x[0], x[1], a, b, cp, gp)
        return tau2, 0.0, dz, ddf, a, b
    return a, b, 0.0, 0.0, 0.0, 0.0


@_jit
def model_rhs(t, x, q):
    """d/dt of the closed-loop state of a :func:`pack_model` segment (any tissue model).

    Kelvin-Voigt runs :func:`~microgrip.dynamics.accelerations_core`, operation for operation
    what :func:`closed_loop_rhs` runs; the other models
    :func:`~microgrip.dynamics.tissue_accelerations_core`.
    """
    model_id, n_p, mode = int(q[MQ_MODEL]), int(q[MQ_NP]), int(q[MQ_MODE])
    n_extra = MODEL_N_EXTRA[model_id]
    oc = N_JAW + n_extra
    o_cp = MQ_HEAD + N_GP
    gp = q[MQ_HEAD:o_cp]
    cp = q[o_cp:o_cp + N_CP]
    p = q[o_cp + N_CP:o_cp + N_CP + n_p]
    dx = np.zeros(x.shape[0])
    tau2, tau4, dz, ddf, _, _ = _loop_inputs(t, q, gp, cp, x, oc, mode)
    if mode == MODE_SAFE_GRIP:
        dx[oc] = dz
        dx[oc + 1] = x[oc + 2]
        dx[oc + 2] = ddf
    if model_id == MODEL_KV:
        a2, a4, _, _, _ = accelerations(x[0], x[1], x[2], x[3], tau2, tau4, p[0], p[1], gp)
    else:
        xm = x[N_JAW] if n_extra > 0 else 0.0
        a2, a4, dxm, _, _, _ = tissue_accelerations(x[0], x[1], x[2], x[3], xm, tau2, tau4, model_id, p, gp)
        if n_extra > 0:
            dx[N_JAW] = dxm
    dx[0] = x[2]
    dx[1] = x[3]
    dx[2] = a2
    dx[3] = a4
    return dx


@_jit
def model_jac(t, x, q):
    """Jacobian d(rhs)/dx of :func:`model_rhs`, in compiled code.

    Jaw (and tissue) block: Kelvin-Voigt as :func:`packed_jac` (complex steps of the same
    kernel); the other models :func:`~microgrip.dynamics.jacobian_core` (analytic kinematics,
    complex steps of the force). Controller: central differences, as :func:`packed_jac`.
    """
    model_id, n_p, mode = int(q[MQ_MODEL]), int(q[MQ_NP]), int(q[MQ_MODE])
    n_extra = MODEL_N_EXTRA[model_id]
    oc = N_JAW + n_extra
    o_cp = MQ_HEAD + N_GP
    gp = q[MQ_HEAD:o_cp]
    cp = q[o_cp:o_cp + N_CP]
    p = q[o_cp + N_CP:o_cp + N_CP + n_p]
    n = x.shape[0]
    jac = np.zeros((n, n))
    tau2, tau4, _, _, ref, exc = _loop_inputs(t, q, gp, cp, x, oc, mode)
    if model_id == MODEL_KV:
        for j in range(4):
            hj = _CS_H * max(abs(x[j]), _JAC_SCALE[j])
            y0 = complex(x[0], hj if j == 0 else 0.0)
            y1 = complex(x[1], hj if j == 1 else 0.0)
            y2 = complex(x[2], hj if j == 2 else 0.0)
            y3 = complex(x[3], hj if j == 3 else 0.0)
            a2, a4, _, _, _ = accelerations(y0, y1, y2, y3, complex(tau2, 0.0), complex(tau4, 0.0), p[0], p[1], gp)
            jac[2, j] = a2.imag / hj
            jac[3, j] = a4.imag / hj
        jac[0, 2] = 1.0
        jac[1, 3] = 1.0
    else:
        nx = N_JAW + n_extra
        jw = np.zeros((nx, nx))
        xm = x[N_JAW] if n_extra > 0 else 0.0
        _dynamics.jacobian_core(model_id, p, np.zeros(n_p, dtype=np.complex128), gp, x[0], x[1], x[2], x[3], xm,
                                tau2, tau4, n_extra, 0, np.zeros(n_p), np.zeros(n_p), jw)
        for r in range(nx):
            for c in range(nx):
                jac[r, c] = jw[r, c]
    if mode == MODE_SAFE_GRIP:
        xp = x.copy()
        for j in (0, 1, oc, oc + 1):
            h = 1e-7 * max(abs(x[j]), _JAC_SCALE[j if j < 2 else j - oc + 4])
            xp[j] = x[j] + h
            tp, dzp, _, _, _ = safe_grip(xp[oc], xp[oc + 1], xp[oc + 2], xp[0], xp[1], ref, exc, cp, gp)
            xp[j] = x[j] - h
            tm, dzm, _, _, _ = safe_grip(xp[oc], xp[oc + 1], xp[oc + 2], xp[0], xp[1], ref, exc, cp, gp)
            xp[j] = x[j]
            jac[2, j] += (tp - tm) / (2.0 * h) / gp[GP_I2]  # a2 = (... + tau2) / I2
            jac[oc, j] = (dzp - dzm) / (2.0 * h)
        wf = cp[CP_WF]
        jac[oc + 1, oc + 2] = 1.0
        jac[oc + 2, 1] = wf * wf  # th4f_ddot = wf^2 (th4 - th4f) - 2 wf th4f_dot
        jac[oc + 2, oc + 1] = -wf * wf
        jac[oc + 2, oc + 2] = -2.0 * wf
    return jac


@_jit
def model_outputs_many(th2, th4, w2, w4, xm, tau2, tau4, model_id, P, gp, a2, a4, u, ud, f):
    """Accelerations, u, u_dot and force of any tissue model at every sample (``P`` (n, n_p):
    the packed parameters in effect at each), into the output arrays."""
    for i in range(th2.shape[0]):
        r = tissue_accelerations(th2[i], th4[i], w2[i], w4[i], xm[i], tau2[i], tau4[i], model_id, P[i], gp)
        a2[i] = r[0]
        a4[i] = r[1]
        u[i] = r[3]
        ud[i] = r[4]
        f[i] = r[5]


# ---------------------------------------------------------------------------------------------
# Digital loop: zero-order-hold intervals of the compiled integrator
# ---------------------------------------------------------------------------------------------
@register_jitable
def part_substeps(nsub, fraction):
    """Radau steps for a part ``fraction`` (0, 1] of a sample interval that takes ``nsub``."""
    return max(1, int(math.ceil(nsub * fraction - 1e-9)))


@_jit
def zoh_step(x, tau2, tau4, h, nsub, model_id, p, gp, sc, ys, tp, S, ws):
    """Advance the SI state ``x`` (nx,) in place over ``h`` s with the torques held at
    (tau2, tau4): ``nsub`` Radau IIA steps of :func:`microgrip.integrate.step_core`, state scales
    ``sc``. The workspace ``ws`` is reset first, so the result depends on the arguments only;
    ``ys`` (nx,), ``tp`` (4, 2) and ``S`` (nx, nx + np) are scratch. Returns the status.
    """
    _integrate.reset_workspace(ws)
    nx = x.shape[0]
    for r in range(nx):
        ys[r] = x[r] / sc[r]
    for i in range(4):
        tp[i, 0] = 0.0
        tp[i, 1] = 0.0
    tp[0, 0] = tau2
    tp[0, 1] = tau4
    st = _integrate.step_core(ys, tp, h, nsub, model_id, p, gp, sc, _integrate.SENS_NONE, S, ws)
    if st == _integrate.STATUS_OK:
        for r in range(nx):
            x[r] = ys[r] * sc[r]
    return st


class ZohStepper:
    """Scratch arrays for :func:`zoh_step` from Python (the discrete gripper block)."""

    def __init__(self, nx: int, n_p: int) -> None:
        self.ws = _integrate.make_workspace(nx, n_p)
        self.ys = np.empty(nx)
        self.tp = np.zeros((4, 2))
        self.S = np.zeros((nx, nx + n_p))

    def step(self, x, tau2, tau4, h, nsub, model_id, p, gp, sc) -> int:
        return int(zoh_step(x, tau2, tau4, h, nsub, model_id, p, gp, sc, self.ys, self.tp, self.S, self.ws))


@_jit
def interval(x, tau2, tau4, k, t, h, nsub, model_id, P, SC, t_switch, it, gp, ys, tp, S, ws):
    """Advance ``x`` over the sample interval [t[k], t[k+1]] (length ``h``) with held torques,
    tissue ``it`` in effect at t[k]; a tissue switch inside the interval splits it there (each
    part in proportionally fewer Radau steps). Returns the status."""
    off = 0.0
    j = it
    n_t = t_switch.shape[0]
    while j + 1 < n_t and t_switch[j + 1] < t[k + 1]:
        hs = (t_switch[j + 1] - t[k]) - off
        if hs > 0.0:
            st = zoh_step(x, tau2, tau4, hs, part_substeps(nsub, hs / h), model_id, P[j], gp, SC[j], ys, tp, S, ws)
            if st != 0:
                return st
            off += hs
        j += 1
    rest = h - off
    return zoh_step(x, tau2, tau4, rest, nsub if off == 0.0 else part_substeps(nsub, rest / h), model_id, P[j], gp,
                    SC[j], ys, tp, S, ws)


@_jit
def digital_safe_grip_loop(x0, c0, t, h, nsub, model_id, P, SC, t_switch, gp, cp, fz, ref, exc, noise, x_out, c_out,
                           tau_out, ws):
    """The digital safe grip closing the loop around the gripper, sample by sample.

    At each t[k]: the plant state into ``x_out[k]``; the controller reads the measured angles
    (state + ``noise[k]``), gives tau2 (into ``tau_out[k]``) and its next state
    (:func:`~microgrip.controller.discrete_safe_grip_core`; its state and unsaturated torque into
    ``c_out[k]``: z, theta4_f, theta4_f_dot, raw); the plant advances over the interval with tau2
    held (:func:`interval`). ``P``, ``SC`` (n_tissues, .): packed parameters and state scales of
    the tissues that start at ``t_switch``. Returns (status, failed interval or -1).
    """
    n = t.shape[0]
    nx = x0.shape[0]
    x = x0.copy()
    ys = np.empty(nx)
    tp = np.zeros((4, 2))
    S = np.zeros((nx, nx + P.shape[1]))
    z, f, fd = c0[0], c0[1], c0[2]
    it = 0
    n_t = t_switch.shape[0]
    for k in range(n):
        while it + 1 < n_t and t_switch[it + 1] <= t[k]:
            it += 1
        for r in range(nx):
            x_out[k, r] = x[r]
        tau, z1, f1, fd1, _, raw = discrete_safe_grip(z, f, fd, x[0] + noise[k, 0], x[1] + noise[k, 1], ref[k],
                                                      exc[k], cp, gp, fz, h)
        c_out[k, 0] = z
        c_out[k, 1] = f
        c_out[k, 2] = fd
        c_out[k, 3] = raw
        tau_out[k] = tau
        if k == n - 1:
            break
        st = interval(x, tau, 0.0, k, t, h, nsub, model_id, P, SC, t_switch, it, gp, ys, tp, S, ws)
        if st != 0:
            return st, k
        z, f, fd = z1, f1, fd1
    return 0, -1
