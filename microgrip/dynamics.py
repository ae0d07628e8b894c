"""Jaw dynamics, paper eqs (1)-(2), and the gripper as a python-control ``NonlinearIOSystem``.

Sample: massless Kelvin-Voigt element along BC, force F = c u_dot + k u (tension positive)::

    I2 th2_ddot = -c2 th2_dot - k2 th2 - s2 F + tau2
    I4 th4_ddot = -c4 th4_dot - k4 th4 + s4 F + tau4

``accelerations_core`` is written with numpy ufuncs only, so the same source is compiled by numba
for the fast engine and the estimators (:mod:`microgrip._compiled`).
"""

from __future__ import annotations

import control as ct
import numpy as np
from numba.extending import register_jitable

from .kinematics import chain_core, u_dot_core
from .params import GripperParams, Tissue

__all__ = [
    "STATES",
    "INPUTS",
    "OUTPUTS",
    "accelerations",
    "accelerations_core",
    "stored_energy",
    "gripper_system",
]

STATES = ("theta2", "theta4", "theta2_dot", "theta4_dot")
INPUTS = ("tau2", "tau4")
OUTPUTS = ("theta2", "theta4", "u", "u_dot", "force")

# Index of each constant in GripperParams.as_array().
GP_D, GP_L, GP_TH2H, GP_TH4H, GP_UHAT, GP_I2, GP_I4, GP_K2, GP_K4, GP_C2, GP_C4 = range(11)


@register_jitable
def accelerations_core(th2, th4, w2, w4, tau2, tau4, c, k, gp):
    """(th2_ddot, th4_ddot, u, u_dot, F) for packed gripper constants ``gp``."""
    _, _, u, s2, s4 = chain_core(th2, th4, gp[GP_D], gp[GP_L], gp[GP_TH2H], gp[GP_TH4H], gp[GP_UHAT])
    ud = u_dot_core(s2, s4, w2, w4)
    f = c * ud + k * u
    a2 = (-gp[GP_C2] * w2 - gp[GP_K2] * th2 - s2 * f + tau2) / gp[GP_I2]
    a4 = (-gp[GP_C4] * w4 - gp[GP_K4] * th4 + s4 * f + tau4) / gp[GP_I4]
    return a2, a4, u, ud, f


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
    gp = (gripper or GripperParams()).as_array()
    args = [np.asarray(a, float) for a in (theta2, theta4, theta2_dot, theta4_dot, tau2, tau4)]
    return accelerations_core(*args, tissue.c, tissue.k, gp)


def stored_energy(theta2, theta4, theta2_dot, theta4_dot, tissue: Tissue,
                  gripper: GripperParams | None = None):
    """Jaw kinetic + hinge springs + sample spring energy, J. Never increases with zero torque."""
    g = gripper or GripperParams()
    _, _, u, _, _ = chain_core(np.asarray(theta2, float), np.asarray(theta4, float),
                               g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)
    return (0.5 * g.I2 * np.square(theta2_dot) + 0.5 * g.I4 * np.square(theta4_dot)
            + 0.5 * g.k2 * np.square(theta2) + 0.5 * g.k4 * np.square(theta4)
            + 0.5 * tissue.k * np.square(u))


def gripper_system(gripper: GripperParams | None = None, tissue: Tissue | None = None,
                   name: str = "gripper") -> ct.NonlinearIOSystem:
    """The gripper as a python-control nonlinear I/O system.

    States ``theta2, theta4`` (rad), ``theta2_dot, theta4_dot`` (rad/s); inputs ``tau2, tau4``
    (N m); outputs ``theta2, theta4`` (rad), ``u`` (m), ``u_dot`` (m/s), ``force`` (N).
    The tissue is a python-control parameter (``params={'c': ..., 'k': ...}``), so one system
    serves every sample; ``tissue`` only sets the default.
    """
    gp = (gripper or GripperParams()).as_array()
    default = (tissue or Tissue(c=8.4e-6, k=2.5e-3)).as_params()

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
