"""Closed-chain kinematics of the four-bar A-B-C-D (paper eqs 3-5), pure and vectorised.

The ``*_core`` functions take plain floats/arrays and only use numpy ufuncs, so the same source
serves numpy callers (arrays) and the compiled right-hand sides (``numba.njit`` of these very
functions, see :mod:`microgrip.dynamics`). All angles in rad, lengths in m.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.extending import register_jitable

from .layout import GP_CTH2, GP_CTH4, GP_L, GP_STH2, GP_STH4, GP_UHAT
from .params import GripperParams

__all__ = ["Chain", "chain", "deformation_rate", "contact_points", "chain_core", "u_dot_core",
           "deformation_core", "deformation_gp_core", "deformation_grad_core", "SMALL_ANGLE"]


class Chain(NamedTuple):
    """Kinematic quantities at given jaw displacements (all SI)."""

    th3: np.ndarray  #: orientation of BC, rad
    u_tilde: np.ndarray  #: actual sample length |BC|, m
    u: np.ndarray  #: deformation u~ - u_hat, m (< 0 is compression)
    s2: np.ndarray  #: l sin(th2~ - th3) = du~/dth2, m/rad
    s4: np.ndarray  #: l sin(th4~ - th3) = -du~/dth4, m/rad


@register_jitable
def chain_core(th2, th4, d, l, th2_hat, th4_hat, u_hat):
    """(th3, u~, u, s2, s4) from the jaw displacements; see :func:`chain`."""
    a2 = th2_hat + th2
    a4 = th4_hat + th4
    x = d - l * np.cos(a2) + l * np.cos(a4)
    y = l * np.sin(a4) - l * np.sin(a2)
    th3 = np.arctan2(y, x)
    u_tilde = np.sqrt(x * x + y * y)
    s2 = l * np.sin(a2 - th3)
    s4 = l * np.sin(a4 - th3)
    return th3, u_tilde, u_tilde - u_hat, s2, s4


@register_jitable(inline="always")
def _chain_from(st2, vt2, st4, vt4, l, u_hat, ch2, sh2, ch4, sh4):
    """cos/sin of th2~, th4~, X, Y, u~ and u from sin th and 1 - cos th of the displacements.

    th~ = th_hat + th is expanded around the neutral angles, so no cos/sin of ~1.4 rad appears
    and u = u~ - u_hat carries no cancellation. The neutral configuration is the symmetric one of
    :class:`GripperParams` (th4_hat = pi - th2_hat, d - 2 l cos th2_hat = u_hat: X = u_hat and
    Y = 0 there, exactly), so with X = u_hat + dX::

        u = (2 u_hat dX + dX^2 + Y^2) / (u~ + u_hat)        (u = 0 exactly at th2 = th4 = 0)

    Vectorised and complex-safe (no branches).
    """
    ca2 = ch2 - (ch2 * vt2 + sh2 * st2)
    sa2 = sh2 - (sh2 * vt2 - ch2 * st2)
    ca4 = ch4 - (ch4 * vt4 + sh4 * st4)
    sa4 = sh4 - (sh4 * vt4 - ch4 * st4)
    dx = l * ((ch2 * vt2 + sh2 * st2) - (ch4 * vt4 + sh4 * st4))
    y = l * ((sh2 * vt2 - ch2 * st2) - (sh4 * vt4 - ch4 * st4))
    x = u_hat + dx
    u_tilde = np.sqrt(x * x + y * y)
    u = (2.0 * u_hat * dx + dx * dx + y * y) / (u_tilde + u_hat)
    return ca2, sa2, ca4, sa4, x, y, u_tilde, u


@register_jitable(inline="always")
def deformation_core(th2, th4, d, l, th2_hat, th4_hat, u_hat):
    """(u, s2, s4) without th3: what the dynamics need, eqs (3)-(5) with no atan2 (vectorised).

    s2 = l sin(th2~ - th3) = l (sin th2~ X - cos th2~ Y) / u~ (and s4 likewise), the same
    numbers as :func:`chain_core` to its round-off, u without its cancellation
    (:func:`_chain_from`). No atan2 makes it cheaper and analytic for complex arguments
    (complex-step derivatives pass straight through). ``d`` is implied by the symmetric neutral
    configuration (u_hat = d - 2 l cos th2_hat) and kept in the signature for chain_core's.
    """
    h2 = np.sin(0.5 * th2)
    h4 = np.sin(0.5 * th4)
    ca2, sa2, ca4, sa4, x, y, u_tilde, u = _chain_from(np.sin(th2), 2.0 * h2 * h2, np.sin(th4), 2.0 * h4 * h4, l,
                                                        u_hat, np.cos(th2_hat), np.sin(th2_hat), np.cos(th4_hat),
                                                        np.sin(th4_hat))
    inv = 1.0 / u_tilde
    return u, l * (sa2 * x - ca2 * y) * inv, l * (sa4 * x - ca4 * y) * inv


#: Below this |angle| (rad) the compiled kinematics use their short series for sin and 1 - cos
#: (exact to round-off there: the first omitted terms are < 1e-21 relative); above, libm's.
SMALL_ANGLE = 0.05


@register_jitable(inline="always")
def _sin_vers(x):
    """(sin x, 1 - cos x) without cancellation; series for |x| <= SMALL_ANGLE. Scalars, complex-safe."""
    if abs(x.real) <= SMALL_ANGLE:
        x2 = x * x
        s = x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0))))
        v = 0.5 * x2 * (1.0 - x2 / 12.0 * (1.0 - x2 / 30.0 * (1.0 - x2 / 56.0 * (1.0 - x2 / 90.0))))
        return s, v
    h = np.sin(0.5 * x)
    return np.sin(x), 2.0 * h * h


@register_jitable(inline="always")
def _chain_gp(th2, th4, gp):
    """:func:`_chain_from` for scalars, with packed constants: cos/sin of the neutral angles
    from ``gp[GP_CTH2..GP_STH4]``, sin th and 1 - cos th by their series below SMALL_ANGLE."""
    st2, vt2 = _sin_vers(th2)
    st4, vt4 = _sin_vers(th4)
    return _chain_from(st2, vt2, st4, vt4, gp[GP_L], gp[GP_UHAT], gp[GP_CTH2], gp[GP_STH2], gp[GP_CTH4],
                       gp[GP_STH4])


@register_jitable(inline="always")
def deformation_gp_core(th2, th4, gp):
    """(u, s2, s4) from packed gripper constants ``gp``: :func:`deformation_core` for scalars.

    The compiled kernels' kinematics (see :func:`_chain_gp`): the same numbers as
    :func:`chain` to its round-off, u without its cancellation. Complex-step safe.
    """
    ca2, sa2, ca4, sa4, x, y, u_tilde, u = _chain_gp(th2, th4, gp)
    l = gp[GP_L]
    inv = 1.0 / u_tilde
    return u, l * (sa2 * x - ca2 * y) * inv, l * (sa4 * x - ca4 * y) * inv


@register_jitable(inline="always")
def deformation_grad_core(th2, th4, gp):
    """(u, s2, s4, ds2/dth2, ds2/dth4, ds4/dth2, ds4/dth4), analytic (m, m/rad, m/rad^2); scalars.

    With N2 = l (sin a2 X - cos a2 Y), s2 = N2 / u~, du~/da2 = s2, du~/da4 = -s4::

        dN2/da2 = l (cos a2 X + sin a2 Y) + l^2      dN2/da4 = -l^2 cos(a2 - a4)
        dN4/da4 = l (cos a4 X + sin a4 Y) - l^2      dN4/da2 = +l^2 cos(a2 - a4)
        ds2/da2 = (dN2/da2 - s2^2) / u~              ds2/da4 = (dN2/da4 + s2 s4) / u~
        ds4/da2 = (dN4/da2 - s2 s4) / u~             ds4/da4 = (dN4/da4 + s4^2) / u~
    """
    ca2, sa2, ca4, sa4, x, y, u_tilde, u = _chain_gp(th2, th4, gp)
    l = gp[GP_L]
    inv = 1.0 / u_tilde
    s2 = l * (sa2 * x - ca2 * y) * inv
    s4 = l * (sa4 * x - ca4 * y) * inv
    l2c = l * l * (ca2 * ca4 + sa2 * sa4)
    s2_2 = (l * (ca2 * x + sa2 * y) + l * l - s2 * s2) * inv
    s2_4 = (s2 * s4 - l2c) * inv
    s4_2 = (l2c - s2 * s4) * inv
    s4_4 = (l * (ca4 * x + sa4 * y) - l * l + s4 * s4) * inv
    return u, s2, s4, s2_2, s2_4, s4_2, s4_4


@register_jitable(inline="always")
def u_dot_core(s2, s4, th2_dot, th4_dot):
    """Deformation rate, eq (5): u_dot = s2 th2_dot - s4 th4_dot (m/s)."""
    return s2 * th2_dot - s4 * th4_dot


def _geometry(g: GripperParams) -> tuple[float, float, float, float, float]:
    return g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat


def chain(theta2, theta4, gripper: GripperParams | None = None) -> Chain:
    """Kinematics of the closed chain, eqs (3)-(4).

    Parameters
    ----------
    theta2, theta4 : array_like
        Jaw displacements from the neutral configuration, rad.
    gripper : GripperParams, optional
        Geometry; the paper's by default.

    Returns
    -------
    Chain
        th3 (rad), u_tilde, u (m), s2, s4 (m/rad), broadcast to the inputs' shape.
    """
    g = gripper or GripperParams()
    out = chain_core(np.asarray(theta2, float), np.asarray(theta4, float), *_geometry(g))
    return Chain(*out)


def deformation_rate(theta2, theta4, theta2_dot, theta4_dot, gripper: GripperParams | None = None):
    """Sample deformation rate u_dot, m/s (eq 5; th3_dot is not needed)."""
    ch = chain(theta2, theta4, gripper)
    return u_dot_core(ch.s2, ch.s4, np.asarray(theta2_dot, float), np.asarray(theta4_dot, float))


def contact_points(theta2, theta4, gripper: GripperParams | None = None):
    """Contact points B and C, m, each of shape ``(..., 2)``; hinges are A = (0, 0), D = (d, 0)."""
    g = gripper or GripperParams()
    a2 = g.th2_hat + np.asarray(theta2, float)
    a4 = g.th4_hat + np.asarray(theta4, float)
    b = np.stack([g.l * np.cos(a2), g.l * np.sin(a2)], axis=-1)
    c = np.stack([g.d + g.l * np.cos(a4), g.l * np.sin(a4)], axis=-1)
    return b, c
