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

_jit = numba.njit(cache=True, fastmath=False)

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
