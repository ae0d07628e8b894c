"""numba-compiled versions of the pure model functions, and the closed-loop right-hand side.

Nothing here is new physics: each kernel is ``numba.njit`` applied to the very function that the
numpy/python-control code uses, so the engines cannot drift apart.
"""

from __future__ import annotations

import numpy as np

from . import controller as _controller
from . import dynamics as _dynamics
from . import kinematics as _kinematics
from . import signals as _signals
from ._numba_cache import cached_jit
from .layout import (
    CP_WF,
    GP_I2,
    N_CP,
    N_GP,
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
