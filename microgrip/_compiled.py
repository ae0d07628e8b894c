"""numba-compiled versions of the pure model functions, and the closed-loop right-hand side.

Nothing here is new physics: each kernel is ``numba.njit`` applied to the very function that the
numpy/python-control code uses, so the engines cannot drift apart.
"""

from __future__ import annotations

import numba
import numpy as np

from . import controller as _controller
from . import dynamics as _dynamics
from . import kinematics as _kinematics
from . import signals as _signals

_jit = numba.njit(cache=False)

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
    na, nb = int(q[4]), int(q[6])
    gp = q[7:18]
    cp = q[18:25]
    p_a = q[25:25 + na]
    p_b = q[25 + na:25 + na + nb]
    return closed_loop_rhs(t, x, gp, q[0], q[1], int(q[2]), cp, int(q[3]), p_a, int(q[5]), p_b)


@_jit
def packed_jac(t, x, q):
    """Jacobian d(rhs)/dx by central differences, in compiled code (one Python call, not 14)."""
    n = x.shape[0]
    jac = np.empty((n, n))
    xp = x.copy()
    for j in range(n):
        h = 1e-7 * max(abs(x[j]), _JAC_SCALE[j])
        xp[j] = x[j] + h
        fp = packed_rhs(t, xp, q)
        xp[j] = x[j] - h
        fm = packed_rhs(t, xp, q)
        xp[j] = x[j]
        for i in range(n):
            jac[i, j] = (fp[i] - fm[i]) / (2.0 * h)
    return jac


# Typical state magnitudes for the difference steps (same order as simulate.STATE_SCALE).
_JAC_SCALE = np.array([1e-6, 1e-6, 1e-4, 1e-4, 1e-11, 1e-6, 1e-4])
