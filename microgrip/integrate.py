"""The compiled implicit step (Radau IIA) shared by the simulators and the estimators.

Method
------
3-stage Radau IIA collocation (order 5, L-stable, stiffly accurate; Hairer & Wanner, Solving ODEs
II, IV.5 and IV.8). L-stability matters: on paper case 2 (c = 8.4e-3 N s/m) the sample damper
gives eigenvalues down to ~ -3e6 1/s, ``h lambda ~ -300`` at 10 kHz, where explicit methods blow
up and the A-stable trapezoid/midpoint rules ring at ~ -1 per step. The stage equations are
solved by simplified Newton with RADAU5's decoupled matrices, (gamma/h - J0) real and
((alpha + i beta)/h - J0) complex, nx x nx each, started from the extrapolated collocation
polynomial of the previous step. The matrices are kept across steps while the iteration
converges fast (contraction <= :data:`THETA_REFRESH`) and refactored when it slows or fails.

State and scaling
-----------------
The state is the jaws' (theta2, theta4 rad, theta2_dot, theta4_dot rad/s) followed by the tissue
model's extra states (Zener: F_m, N), nx = 4 + n_extra. The compiled kernels work on *scaled*
states ``ys = x / sc`` with ``sc`` (nx,) given by the caller (:func:`default_scale`: an angle
scale a for the angles, a omega_i for the rates, k_m l a for F_m): the Newton tolerance is
:data:`NEWTON_ATOL` in these units, so ``sc`` should be about the smallest change of interest
(e.g. the angle noise). Tissue parameters are packed as ``p`` (:meth:`TissueModel.as_array`);
derivatives are taken w.r.t. ``log p`` (all parameters are positive).

Torque between samples (holds)
------------------------------
Only the sampled torques are known; ``hold`` says what happens between them:
``zoh`` tau[n] over [t_n, t_n+1) (a DAC, a digital controller), ``linear`` tau[n] -> tau[n+1],
``cubic`` the causal cubic through tau[n-2..n+1] (what an online filter knows at t_n+1; quadratic
then linear at the record's start). :func:`torque_poly` gives the polynomial in the interval
fraction s in [0, 1]; every caller uses it.

Sensitivities
-------------
With the step, the derivative of the new state w.r.t. (state, log p) can be propagated:

``exact``
    Implicit-function theorem on the converged collocation equations, with the stage
    Jacobians: one (3 nx) x (3 nx) LU per step. The exact derivative of the discrete map.
``cheap``
    The variational equations solved by the same Radau step with the state Jacobian frozen at
    the step start, through the already-factored Newton matrices (no 12 x 12 LU); the
    parameter forcing df/dlog p is taken at the converged stages (frozen at the step start it
    would be first-order wrong: it changes within a step as fast as u does). Its error against
    ``exact`` (``tests/test_integrate.py``; 300 samples at 10 kHz, max |error| / max |exact| per
    column, states / log p): Kelvin-Voigt case 1 4e-5 / 1.3e-4, case 3 5e-8 / 2e-7, Zener
    3e-4 / 6e-4; but case 2 1e-3 / 0.5 and Hunt-Crossley (in contact) 8e-3 / 0.45, where J changes by
    ~1 % and ~10 % within a step. Use ``exact`` there (it costs ~2x ``cheap``).

Accuracy: the local error is O(h^6), ~1e-6 of the signal at
omega h = 0.49 (one step per sample at 10 kHz), 32 x less with 2 substeps.

A substep whose Newton iteration fails even with fresh matrices is split in two (at most
:data:`MAX_HALVINGS` times): Hunt-Crossley's kinks (contact, the clipped force) are where this
happens. Failures that remain (Newton non-convergence, a singular matrix, a non-finite state)
are status codes from compiled code; the Python wrappers raise
:class:`~microgrip.errors.SolverError`.

Compilation: the kernels inline functions of other modules, so they are compiled with
``cache=False`` (numba keys its cache on the caller's file only): ~20 s on first use in a
process. The stepping kernels allocate nothing and are compiled without numba's reference
counting (``_nrt=False``): its atomic increments on every array use were ~70 % of the step.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from ._numba_cache import cached_jit
from .dynamics import accelerations_kin_core, jacobian_core
from .errors import SettingError, SolverError
from .layout import (
    GP_CTH2,
    GP_I2,
    GP_I4,
    GP_K2,
    GP_K4,
    GP_L,
    GP_NAMES,
    GP_TH2H,
    GP_TH4H,
    MODEL_N_EXTRA,
    N_GP,
    N_JAW,
)
from .params import GripperParams
from .tissue import TissueModel, force_logp_partials_core, model_class
from .validation import choice, finite_array, integer, number, show

__all__ = [
    "HOLDS",
    "HOLD_IDS",
    "SENSITIVITIES",
    "SENS_NONE",
    "SENS_CHEAP",
    "SENS_EXACT",
    "STATUS_OK",
    "STATUS_SHAPE",
    "Workspace",
    "make_workspace",
    "torque_poly",
    "torque_poly_fill",
    "torque_at",
    "factor_core",
    "step_core",
    "step_points_core",
    "record_core",
    "step",
    "simulate_record",
    "default_substeps",
    "default_scale",
    "copy_factors",
    "reset_workspace",
    "workspace_stats",
]

_jit = cached_jit(fastmath=False)
# The stepping kernels allocate nothing (the workspace holds every array), so they are compiled
# without numba's reference counting: with it, each use of an array argument or workspace field
# costs an atomic increment/decrement pair, and they made ~70 % of the step's time (perf).
_kernel = cached_jit(fastmath=False, _nrt=False)
# Small helpers are inlined into their callers at numba's IR level (a call with array arguments
# costs more than most of these helpers' work).
_inline = cached_jit(fastmath=False, inline="always")

HOLDS = ("zoh", "linear", "cubic")
#: Hold id = degree of the torque polynomial (2, the quadratic, is what ``cubic`` degrades to).
HOLD_IDS = {"zoh": 0, "linear": 1, "cubic": 3}
SENSITIVITIES = ("none", "cheap", "exact")
SENS_NONE, SENS_CHEAP, SENS_EXACT = 0, 1, 2

STATUS_OK, STATUS_NEWTON, STATUS_SINGULAR, STATUS_NONFINITE, STATUS_SHAPE = 0, 1, 2, 3, 4
_STATUS_TEXT = {
    STATUS_NEWTON: "the Newton iteration of the implicit stages did not converge",
    STATUS_SINGULAR: "a Newton matrix was singular",
    STATUS_NONFINITE: "the state became non-finite",
    STATUS_SHAPE: "the work arrays do not fit the state (make_workspace(nx, n_p) of this model)",
}

#: Newton tolerance, scaled units (with the angle noise as scale: 1e-9 of it), and relative.
NEWTON_ATOL = 1e-9
NEWTON_RTOL = 1e-13
NEWTON_MAX = 12
#: Refactor the Newton matrices for the next step when the contraction rate exceeds this.
THETA_REFRESH = 0.02
#: A substep that fails is split in two, at most this many times (2^-10 of it).
MAX_HALVINGS = 10

# Radau IIA, 3 stages.
_S6 = math.sqrt(6.0)
_RC = np.array([(4.0 - _S6) / 10.0, (4.0 + _S6) / 10.0, 1.0])
_RA = np.array([
    [(88.0 - 7.0 * _S6) / 360.0, (296.0 - 169.0 * _S6) / 1800.0, (-2.0 + 3.0 * _S6) / 225.0],
    [(296.0 + 169.0 * _S6) / 1800.0, (88.0 + 7.0 * _S6) / 360.0, (-2.0 - 3.0 * _S6) / 225.0],
    [(16.0 - _S6) / 36.0, (16.0 + _S6) / 36.0, 1.0 / 9.0],
])


def _radau_transform():
    """Real T with T^-1 A^-1 T = [[gamma, 0, 0], [0, alpha, -beta], [0, beta, alpha]]."""
    ai = np.linalg.inv(_RA)
    lam, vec = np.linalg.eig(ai)
    ir = int(np.argmin(np.abs(lam.imag)))
    ic = int(np.argmax(lam.imag))
    t = np.column_stack([vec[:, ir].real, vec[:, ic].real, -vec[:, ic].imag])
    return t, np.linalg.inv(t), float(lam[ir].real), float(lam[ic].real), float(lam[ic].imag)


def _extrapolation():
    """E (3, 3): next step's stages Z_i ~ sum_j E[i, j] Z_j of this step (same h).

    The collocation polynomial through (0, 0), (c_j, Z_j) evaluated at 1 + c_i, minus its value
    at 1 (the new start).
    """
    nodes = np.concatenate([[0.0], _RC])
    e = np.zeros((3, 3))
    for i in range(3):
        s = 1.0 + _RC[i]
        for j in range(1, 4):
            lj = 1.0
            for m in range(4):
                if m != j:
                    lj *= (s - nodes[m]) / (nodes[j] - nodes[m])
            e[i, j - 1] = lj
        e[i, 2] -= 1.0
    return e


_RT, _RTI, _RGAMMA, _RALPHA, _RBETA = _radau_transform()
_RTSUM = _RTI.sum(axis=1)  # T^-1 1
_REX = _extrapolation()

# info slots of the workspace
_I_FACTORED, _I_HFAC, _I_FACCON, _I_PRED, _I_HPRED, _I_THETA, _I_NIT, _I_NLU, _I_NSTEP, _I_NHALF = range(10)
_N_INFO = 10

#: Work arrays of the compiled step (numba passes a namedtuple of arrays as one argument).
Workspace = namedtuple("Workspace", [
    "mr", "pr", "mc", "pc",      # Newton matrices: real (nx, nx) + pivots, complex (nx, nx) + pivots
    "j0",                         # scaled state Jacobian at the factorisation point (1, nx, nx)
    "jac",                        # unscaled Jacobian scratch (nx, nx + np)
    "z", "w", "fz", "zprev",     # stages (3, nx): Z, W = T^-1 Z, F(Z), previous step's Z
    "y", "r1", "r23",            # (nx,) stage state, real residual, complex residual
    "isc", "itol",               # (nx,) 1 / scales, 1 / Newton tolerances
    "tau",                        # (3, 2) stage torques
    "pcx", "dfp", "dgp",         # (np,) complex parameters, dF/dlog p, d(dxm/dt)/dlog p
    "kin",                        # (3, 5) stage u, u_dot, xm, s2, s4 of the last Newton sweep
    "js",                         # (3, nx, nx + np) scaled stage Jacobians (exact sensitivities)
    "m", "mpiv", "rhs",          # (3nx, 3nx), (3nx,), (3nx, nx + np): exact sensitivities
    "g", "gc",                    # (nx, nx + np) real, complex: cheap sensitivities' right-hand sides
    "bs",                         # (3, nx, np) scaled parameter forcing at the stages
    "info",                       # (10,) flags and counters
])


def make_workspace(nx: int, n_p: int) -> Workspace:
    """Fresh work arrays for ``nx`` states and ``n_p`` tissue parameters (no Newton matrices yet)."""
    return _new_workspace(nx, n_p)


@_jit
def _new_workspace(nx, n_p):
    nc = nx + n_p
    info = np.zeros(_N_INFO)
    info[_I_FACCON] = 1.0
    return Workspace(
        np.zeros((nx, nx)), np.zeros(nx, dtype=np.int64), np.zeros((nx, nx), dtype=np.complex128),
        np.zeros(nx, dtype=np.int64),
        np.zeros((1, nx, nx)), np.zeros((nx, nc)),
        np.zeros((3, nx)), np.zeros((3, nx)), np.zeros((3, nx)), np.zeros((3, nx)),
        np.zeros(nx), np.zeros(nx), np.zeros(nx, dtype=np.complex128),
        np.zeros(nx), np.zeros(nx),
        np.zeros((3, 2)),
        np.zeros(n_p, dtype=np.complex128), np.zeros(n_p), np.zeros(n_p),
        np.zeros((3, 5)),
        np.zeros((3, nx, nc)),
        np.zeros((3 * nx, 3 * nx)), np.zeros(3 * nx, dtype=np.int64), np.zeros((3 * nx, nc)),
        np.zeros((nx, nc)), np.zeros((nx, nc), dtype=np.complex128),
        np.zeros((3, nx, n_p)),
        info,
    )


@_jit
def reset_workspace(ws):
    """Forget the Newton matrices and the predictor kept in ``ws`` (the next step starts afresh)."""
    ws.info[_I_FACTORED] = 0.0
    ws.info[_I_PRED] = 0.0
    ws.info[_I_FACCON] = 1.0


@_jit
def copy_factors(src, dst):
    """Copy the Newton matrices (and their validity) of workspace ``src`` into ``dst``."""
    dst.mr[:] = src.mr
    dst.pr[:] = src.pr
    dst.mc[:] = src.mc
    dst.pc[:] = src.pc
    dst.j0[:] = src.j0
    dst.info[_I_FACTORED] = src.info[_I_FACTORED]
    dst.info[_I_HFAC] = src.info[_I_HFAC]
    dst.info[_I_PRED] = 0.0
    dst.info[_I_FACCON] = 1.0


# ---------------------------------------------------------------------------------------------
# Torque holds
# ---------------------------------------------------------------------------------------------
@_inline
def torque_poly_fill(hold_id, tau, n, r1, r2, out):
    """Torque over [t_n, t_n+1) as ``out[i, j]`` s^i (``out`` (4, 2), s the interval fraction).

    Parameters
    ----------
    hold_id : int
        Degree: 0 zoh (tau[n]), 1 linear (tau[n] -> tau[n+1]), 2 quadratic through tau[n-1..n+1],
        3 cubic through tau[n-2..n+1] (uniform spacing only: otherwise the quadratic). Lowered
        where the record has too few samples before ``n``.
    tau : array (N, 2)
        Sampled (tau2, tau4), N m.
    n : int
        Interval index (needs tau[n + 1] unless zoh).
    r1, r2 : float
        Lengths of the intervals [t_n-1, t_n] and [t_n-2, t_n-1] over that of [t_n, t_n+1]
        (1.0 for uniform sampling).
    """
    order = hold_id
    if order > n + 1:
        order = n + 1
    if order == 3 and not (abs(r1 - 1.0) < 1e-6 and abs(r2 - 1.0) < 1e-6):
        order = 2
    for i in range(4):
        out[i, 0] = 0.0
        out[i, 1] = 0.0
    for j in range(2):
        f0 = tau[n, j]
        out[0, j] = f0
        if order == 0:
            continue
        f1 = tau[n + 1, j]
        if order == 1:
            out[1, j] = f1 - f0
        elif order == 2:
            dp = f1 - f0
            p2 = (tau[n - 1, j] - f0 + r1 * dp) / (r1 * (1.0 + r1))
            out[1, j] = dp - p2
            out[2, j] = p2
        else:
            fm, fmm = tau[n - 1, j], tau[n - 2, j]
            b = 0.5 * (f1 + fm - 2.0 * f0)
            c = (f0 - fmm + 4.0 * b - (f1 - fm)) / 6.0
            out[1, j] = 0.5 * (f1 - fm) - c
            out[2, j] = b
            out[3, j] = c


@_jit
def torque_poly(hold_id, tau, n, r1=1.0, r2=1.0):
    """:func:`torque_poly_fill` into a new (4, 2) array."""
    out = np.empty((4, 2))
    torque_poly_fill(hold_id, tau, n, r1, r2, out)
    return out


@_inline
def torque_at(tp, s, j):
    """Torque of channel ``j`` (0: tau2, 1: tau4) at interval fraction ``s``, N m."""
    return tp[0, j] + s * (tp[1, j] + s * (tp[2, j] + s * tp[3, j]))


# ---------------------------------------------------------------------------------------------
# Linear algebra (small, allocation-free)
# ---------------------------------------------------------------------------------------------
@_jit
def _lu_factor(a, piv):
    """In-place LU with partial pivoting of the square (real or complex) ``a``; False if singular.

    The diagonal holds the reciprocals of U's pivots (for :func:`_lu_solve1`, :func:`_lu_solve2`).
    """
    n = a.shape[0]
    for col in range(n):
        p = col
        big = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > big:
                big = abs(a[r, col])
                p = r
        piv[col] = p
        if not big > 0.0:
            return False
        if p != col:
            for j in range(n):
                tmp = a[col, j]
                a[col, j] = a[p, j]
                a[p, j] = tmp
        inv = 1.0 / a[col, col]
        for r in range(col + 1, n):
            a[r, col] *= inv
            f = a[r, col]
            if f != 0.0:
                for j in range(col + 1, n):
                    a[r, j] -= f * a[col, j]
        a[col, col] = inv  # the solves multiply by the reciprocal pivot (a complex division is slow)
    return True


@_inline
def _lu_solve1(lu, piv, b):
    """Solve ``lu x = b`` in place for a vector ``b``."""
    n = lu.shape[0]
    for i in range(n):
        p = piv[i]
        if p != i:
            tmp = b[i]
            b[i] = b[p]
            b[p] = tmp
    for i in range(n):
        acc = b[i]
        for r in range(i):
            acc -= lu[i, r] * b[r]
        b[i] = acc
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for r in range(i + 1, n):
            acc -= lu[i, r] * b[r]
        b[i] = acc * lu[i, i]


@_jit
def _lu_solve2(lu, piv, b):
    """Solve ``lu X = B`` in place for the columns of ``B`` (n, m)."""
    n = lu.shape[0]
    m = b.shape[1]
    for i in range(n):
        p = piv[i]
        if p != i:
            for j in range(m):
                tmp = b[i, j]
                b[i, j] = b[p, j]
                b[p, j] = tmp
    for i in range(n):
        for r in range(i):
            f = lu[i, r]
            if f != 0.0:
                for j in range(m):
                    b[i, j] -= f * b[r, j]
    for i in range(n - 1, -1, -1):
        for r in range(i + 1, n):
            f = lu[i, r]
            if f != 0.0:
                for j in range(m):
                    b[i, j] -= f * b[r, j]
        inv = lu[i, i]
        for j in range(m):
            b[i, j] *= inv


# ---------------------------------------------------------------------------------------------
# Model in scaled units
# ---------------------------------------------------------------------------------------------
@_inline
def _rhs(model_id, p, gp, sc, isc, ys, tau2, tau4, out, kin, i):
    """Scaled state derivative into ``out[i]``, stage ``i``'s (u, u_dot, xm, s2, s4) into ``kin[i]``.

    ``isc`` = 1 / sc. (Rows by index, not views: a view costs ~25 ns of reference counting.)
    """
    nx = ys.shape[0]
    w2 = ys[2] * sc[2]
    w4 = ys[3] * sc[3]
    xm = ys[4] * sc[4] if nx > N_JAW else 0.0
    a2, a4, dxm, u, ud, _, s2, s4 = accelerations_kin_core(ys[0] * sc[0], ys[1] * sc[1], w2, w4, xm, tau2, tau4,
                                                           model_id, p, gp)
    out[i, 0] = w2 * isc[0]
    out[i, 1] = w4 * isc[1]
    out[i, 2] = a2 * isc[2]
    out[i, 3] = a4 * isc[3]
    if nx > N_JAW:
        out[i, 4] = dxm * isc[4]
    kin[i, 0] = u
    kin[i, 1] = ud
    kin[i, 2] = xm
    kin[i, 3] = s2
    kin[i, 4] = s4


@_kernel
def _scaled_jacobian(model_id, p, gp, sc, ys, tau2, tau4, n_logp, pcx, dfp, dgp, jac, out, i):
    """Scaled Jacobian d(ys_dot)/d(ys[, log p]) into ``out[i]`` (nx, nx + n_logp); ``jac`` is scratch."""
    nx = ys.shape[0]
    xm = ys[4] * sc[4] if nx > N_JAW else 0.0
    jacobian_core(model_id, p, pcx, gp, ys[0] * sc[0], ys[1] * sc[1], ys[2] * sc[2], ys[3] * sc[3], xm,
                  tau2, tau4, nx - N_JAW, n_logp, dfp, dgp, jac)
    for r in range(nx):
        for q in range(nx):
            out[i, r, q] = jac[r, q] * sc[q] / sc[r]
        for q in range(nx, nx + n_logp):
            out[i, r, q] = jac[r, q] / sc[r]


@_inline
def factor_core(ys, tau2, tau4, h, model_id, p, gp, sc, ws):
    """Jacobian at scaled state ``ys`` and LU factors of the decoupled Newton matrices for step ``h``.

    With Z = (T (x) I) W the (3 nx) x (3 nx) iteration matrix I - h A (x) J0 splits into
    (gamma/h - J0), real, and ((alpha + i beta)/h - J0), complex. Returns a status code.
    """
    nx = ys.shape[0]
    _scaled_jacobian(model_id, p, gp, sc, ys, tau2, tau4, 0, ws.pcx, ws.dfp, ws.dgp, ws.jac, ws.j0, 0)
    sr = _RGAMMA / h
    scx = complex(_RALPHA / h, _RBETA / h)
    for r in range(nx):
        for q in range(nx):
            ws.mr[r, q] = -ws.j0[0, r, q]
            ws.mc[r, q] = -ws.j0[0, r, q]
        ws.mr[r, r] += sr
        ws.mc[r, r] += scx
    ws.info[_I_NLU] += 1.0
    ok = _lu_factor(ws.mr, ws.pr) and _lu_factor(ws.mc, ws.pc)
    ws.info[_I_FACTORED] = 1.0 if ok else 0.0
    ws.info[_I_HFAC] = h
    return STATUS_OK if ok else STATUS_SINGULAR


# ---------------------------------------------------------------------------------------------
# The step
# ---------------------------------------------------------------------------------------------
@_inline
def _newton(ys, h, model_id, p, gp, sc, ws, predict):
    """Simplified Newton on the stage equations; stages into ws.z. Returns a status code."""
    nx = ys.shape[0]
    z, w, fz, y, r1, r23, tau, kin = ws.z, ws.w, ws.fz, ws.y, ws.r1, ws.r23, ws.tau, ws.kin
    tm, tmi = _RT, _RTI
    sr = _RGAMMA / h
    if predict:
        for i in range(3):
            for r in range(nx):
                z[i, r] = _REX[i, 0] * ws.zprev[0, r] + _REX[i, 1] * ws.zprev[1, r] + _REX[i, 2] * ws.zprev[2, r]
    else:
        for i in range(3):
            for r in range(nx):
                z[i, r] = 0.0
    for k in range(3):
        for r in range(nx):
            w[k, r] = tmi[k, 0] * z[0, r] + tmi[k, 1] * z[1, r] + tmi[k, 2] * z[2, r]
    isc, itol = ws.isc, ws.itol
    for r in range(nx):
        itol[r] = 1.0 / (NEWTON_ATOL + NEWTON_RTOL * abs(ys[r]))
    faccon = max(ws.info[_I_FACCON], 1e-12) ** 0.8
    prev = 0.0
    for it in range(NEWTON_MAX):
        for i in range(3):
            for r in range(nx):
                y[r] = ys[r] + z[i, r]
            _rhs(model_id, p, gp, sc, isc, y, tau[i, 0], tau[i, 1], fz, kin, i)
        # residual in W coordinates: -(Lambda (x) I) W / h + (T^-1 (x) I) F
        for r in range(nx):
            g0 = tmi[0, 0] * fz[0, r] + tmi[0, 1] * fz[1, r] + tmi[0, 2] * fz[2, r]
            g1 = tmi[1, 0] * fz[0, r] + tmi[1, 1] * fz[1, r] + tmi[1, 2] * fz[2, r]
            g2 = tmi[2, 0] * fz[0, r] + tmi[2, 1] * fz[1, r] + tmi[2, 2] * fz[2, r]
            r1[r] = g0 - sr * w[0, r]
            r23[r] = complex(g1 - (_RALPHA * w[1, r] - _RBETA * w[2, r]) / h,
                             g2 - (_RBETA * w[1, r] + _RALPHA * w[2, r]) / h)
        _lu_solve1(ws.mr, ws.pr, r1)
        _lu_solve1(ws.mc, ws.pc, r23)
        err = 0.0
        for r in range(nx):
            d0, d1, d2 = r1[r], r23[r].real, r23[r].imag
            w[0, r] += d0
            w[1, r] += d1
            w[2, r] += d2
            it_r = itol[r]
            for i in range(3):
                dz = tm[i, 0] * d0 + tm[i, 1] * d1 + tm[i, 2] * d2
                z[i, r] = tm[i, 0] * w[0, r] + tm[i, 1] * w[1, r] + tm[i, 2] * w[2, r]
                e = abs(dz) * it_r
                if not (e <= err):  # also catches NaN
                    err = e
        ws.info[_I_NIT] += 1.0
        if not math.isfinite(err):
            return STATUS_NONFINITE
        if it > 0:
            theta = err / prev if prev > 0.0 else 0.0
            if theta >= 0.99:
                return STATUS_NEWTON  # diverging or stalled
            faccon = theta / (1.0 - theta)
            ws.info[_I_THETA] = theta
        if faccon * err <= 1.0 or err <= 1e-3:
            ws.info[_I_FACCON] = faccon
            if it == 0:
                ws.info[_I_THETA] = 0.0
            return STATUS_OK
        prev = err
    return STATUS_NEWTON


@_inline
def _sens_cheap(ys, h, model_id, p, gp, sc, S, ws):
    """S <- d(ys_new)/d(.) by Radau on the variational equations, J frozen at the step start.

    ((Lambda / h) (x) I - I (x) J0) dW = (T^-1 (x) I)(1 (x) J0 S + [0 | B_i]), dS = (T_3 (x) I) dW,
    solved with the factored Newton matrices; B_i = df/dlog p at the (last-swept) stages.
    """
    nx = ys.shape[0]
    nc = S.shape[1]
    n_p = nc - nx
    g, gc, bs, kin, j0 = ws.g, ws.gc, ws.bs, ws.kin, ws.j0
    i2 = 1.0 / gp[GP_I2]
    i4 = 1.0 / gp[GP_I4]
    for i in range(3):
        force_logp_partials_core(model_id, p, ws.pcx, kin[i, 0], kin[i, 1], kin[i, 2], n_p, ws.dfp, ws.dgp)
        for j in range(n_p):
            bs[i, 0, j] = 0.0
            bs[i, 1, j] = 0.0
            bs[i, 2, j] = -kin[i, 3] * ws.dfp[j] * i2 / sc[2]
            bs[i, 3, j] = kin[i, 4] * ws.dfp[j] * i4 / sc[3]
            if nx > N_JAW:
                bs[i, 4, j] = ws.dgp[j] / sc[4]
    # right-hand sides: real part (T^-1 row 0), complex (rows 1 + i 2)
    for r in range(nx):
        for q in range(nc):
            js = 0.0
            for m in range(nx):
                js += j0[0, r, m] * S[m, q]
            a0 = _RTSUM[0] * js
            a1 = _RTSUM[1] * js
            a2 = _RTSUM[2] * js
            if q >= nx:
                jq = q - nx
                for i in range(3):
                    b = bs[i, r, jq]
                    a0 += _RTI[0, i] * b
                    a1 += _RTI[1, i] * b
                    a2 += _RTI[2, i] * b
            g[r, q] = a0
            gc[r, q] = complex(a1, a2)
    _lu_solve2(ws.mr, ws.pr, g)
    _lu_solve2(ws.mc, ws.pc, gc)
    for r in range(nx):
        for q in range(nc):
            S[r, q] += _RT[2, 0] * g[r, q] + _RT[2, 1] * gc[r, q].real + _RT[2, 2] * gc[r, q].imag


@_kernel
def _sens_exact(ys, h, model_id, p, gp, sc, S, ws):
    """S <- d(ys_new)/d(.) by the implicit-function theorem on the converged stages.

    G(Z; ys, p) = Z - h (A (x) I) F(ys + Z; p) = 0 gives (I - h A (x) J_j) dZ =
    h (A (x) I)(J_j dys + dF/dp), with the exact Jacobian J_j at every stage. Returns a status.
    """
    nx = ys.shape[0]
    nc = S.shape[1]
    n_p = nc - nx
    js, m, rhs, z, y, tau = ws.js, ws.m, ws.rhs, ws.z, ws.y, ws.tau
    for i in range(3):
        for r in range(nx):
            y[r] = ys[r] + z[i, r]
        _scaled_jacobian(model_id, p, gp, sc, y, tau[i, 0], tau[i, 1], n_p, ws.pcx, ws.dfp, ws.dgp, ws.jac, js, i)
    for i in range(3):
        for jj in range(3):
            wt = h * _RA[i, jj]
            for r in range(nx):
                for q in range(nx):
                    m[nx * i + r, nx * jj + q] = (1.0 if (i == jj and r == q) else 0.0) - wt * js[jj, r, q]
    for a in range(3 * nx):
        for q in range(nc):
            rhs[a, q] = 0.0
    for jj in range(3):
        # J_j S + [0 | B_j] for stage j, spread over the block rows with h a_ij
        for r in range(nx):
            for q in range(nc):
                acc = js[jj, r, q] if q >= nx else 0.0
                for mm in range(nx):
                    acc += js[jj, r, mm] * S[mm, q]
                for i in range(3):
                    rhs[nx * i + r, q] += h * _RA[i, jj] * acc
    if not _lu_factor(m, ws.mpiv):
        return STATUS_SINGULAR
    _lu_solve2(m, ws.mpiv, rhs)
    for r in range(nx):
        for q in range(nc):
            S[r, q] += rhs[2 * nx + r, q]
    return STATUS_OK


@_inline
def _substep(ys, tp, s0, ds, hs, model_id, p, gp, sc, mode, S, ws):
    """One Radau IIA step of ``hs`` s over the interval fractions [s0, s0 + ds]; ys, S unchanged on failure."""
    nx = ys.shape[0]
    for i in range(3):
        s = s0 + _RC[i] * ds
        ws.tau[i, 0] = torque_at(tp, s, 0)
        ws.tau[i, 1] = torque_at(tp, s, 1)
    predict = ws.info[_I_PRED] == 1.0 and ws.info[_I_HPRED] == hs
    fresh = mode != SENS_NONE or ws.info[_I_FACTORED] == 0.0 or ws.info[_I_HFAC] != hs
    st = STATUS_OK
    for _attempt in range(2):
        if fresh:
            st = factor_core(ys, torque_at(tp, s0, 0), torque_at(tp, s0, 1), hs, model_id, p, gp, sc, ws)
            if st != STATUS_OK:
                break
        st = _newton(ys, hs, model_id, p, gp, sc, ws, predict)
        if st == STATUS_OK or fresh:
            break
        # the kept matrices (or the predictor) no longer do: refactor here and start over
        fresh = True
        predict = False
        ws.info[_I_FACCON] = 1.0
    if st != STATUS_OK:
        ws.info[_I_PRED] = 0.0
        ws.info[_I_FACTORED] = 0.0
        ws.info[_I_FACCON] = 1.0
        return st
    if mode == SENS_CHEAP:
        _sens_cheap(ys, hs, model_id, p, gp, sc, S, ws)
    elif mode == SENS_EXACT:
        st = _sens_exact(ys, hs, model_id, p, gp, sc, S, ws)
        if st != STATUS_OK:
            return st
    for r in range(nx):
        ys[r] += ws.z[2, r]
        if not math.isfinite(ys[r]):
            return STATUS_NONFINITE
    for i in range(3):
        for r in range(nx):
            ws.zprev[i, r] = ws.z[i, r]
    ws.info[_I_PRED] = 1.0
    ws.info[_I_HPRED] = hs
    ws.info[_I_NSTEP] += 1.0
    if ws.info[_I_THETA] > THETA_REFRESH:
        ws.info[_I_FACTORED] = 0.0
    return STATUS_OK


@_kernel
def step_core(ys, tp, h, nsub, model_id, p, gp, sc, mode, S, ws):
    """Advance the scaled state ``ys`` (nx,) in place over ``h`` s in ``nsub`` Radau IIA steps.

    Parameters
    ----------
    ys : array (nx,)
        Scaled state x / sc, overwritten with the new one.
    tp : array (4, 2)
        Torque polynomial over the interval (:func:`torque_poly`).
    h : float
        Interval, s.
    nsub : int
        Radau steps in the interval.
    model_id, p, gp : int, array, array
        Tissue model, its packed parameters (SI), packed gripper constants.
    sc : array (nx,)
        State scales.
    mode : int
        SENS_NONE, SENS_CHEAP or SENS_EXACT.
    S : array (nx, nx + np)
        Sensitivity of ``ys`` w.r.t. (whatever it depends on: the initial scaled state, log p);
        propagated in place unless ``mode`` is SENS_NONE. Start from [I 0] for one step's Jacobian.
    ws : Workspace
        Work arrays; keeps the Newton matrices and the predictor between calls.

    Returns
    -------
    int
        STATUS_OK or a failure code.

    A substep whose Newton iteration fails even with fresh matrices is split in two, down to
    2^-:data:`MAX_HALVINGS` of it (a kink of the force, Hunt-Crossley's contact, is where that
    happens); the result then still is a Radau solution, on a finer grid.
    """
    nx = ys.shape[0]
    # (compiled without bounds checks: arrays that do not fit would be written out of bounds)
    if (ws.mr.shape[0] != nx or ws.dfp.shape[0] != p.shape[0] or sc.shape[0] != nx or S.shape[0] != nx
            or S.shape[1] != nx + p.shape[0] or tp.shape[0] != 4 or tp.shape[1] != 2 or nsub < 1):
        return STATUS_SHAPE
    for r in range(nx):
        ws.isc[r] = 1.0 / sc[r]
    base = 1.0 / nsub
    for sub in range(nsub):
        s_cur = sub * base
        s_end = (sub + 1) * base
        ds = base
        halvings = 0
        while s_end - s_cur > 1e-9 * base:
            d = min(ds, s_end - s_cur)
            st = _substep(ys, tp, s_cur, d, h * d, model_id, p, gp, sc, mode, S, ws)
            if st == STATUS_OK:
                s_cur += d
            elif st == STATUS_NONFINITE or halvings >= MAX_HALVINGS:
                return st
            else:
                ds = 0.5 * d
                halvings += 1
                ws.info[_I_NHALF] += 1.0
    return STATUS_OK


@_kernel
def step_points_core(Y, Pp, tp, h, nsub, model_id, gp, sc, ws, ws_row, zsave, status):
    """Advance every row of ``Y`` (m, nx) in place over ``h`` s, row i with the tissue parameters
    ``Pp[i]`` (m, np), without sensitivities: the sigma points of an unscented filter in one call.

    Row 0 (the filter's mean) is stepped with ``ws``, which keeps its Newton matrices and its
    predictor across calls as for one trajectory. The other rows share them: each starts from
    the Newton matrices row 0 ended with (for the same substep length) and from the predictor
    row 0 started from (the previous interval's stages, extrapolated). Both only set the
    convergence rate: a row whose Newton iteration does not converge with them is refactored at
    its own state, as any step is (see :func:`step_core`), so every row is the Radau solution of
    its own state and parameters to the Newton tolerance.

    Parameters
    ----------
    Y : array (m, nx)
        Scaled states, overwritten with the new ones (a row that failed holds garbage).
    Pp : array (m, np)
        Packed tissue parameters of each row (SI).
    tp, h, nsub, model_id, gp, sc
        As for :func:`step_core`.
    ws : Workspace
        Row 0's work arrays, kept between calls.
    ws_row : Workspace
        Scratch work arrays of the same model for the other rows.
    zsave : array (3, nx)
        Scratch.
    status : int array (m,)
        Receives each row's status code.

    Returns
    -------
    int
        The number of rows that failed (0: all STATUS_OK); STATUS_SHAPE's rows count as failed.
    """
    m = Y.shape[0]
    nx = Y.shape[1]
    if (Pp.shape[0] != m or ws_row.mr.shape[0] != nx or ws_row.dfp.shape[0] != Pp.shape[1]
            or zsave.shape[0] != 3 or zsave.shape[1] != nx or status.shape[0] != m):
        for i in range(status.shape[0]):
            status[i] = STATUS_SHAPE
        return status.shape[0]
    np_ = Pp.shape[1]
    # no sensitivities (SENS_NONE): S is only shape-checked; ws.g (used by cheap sensitivities only) fits
    S = ws.g
    if S.shape[1] != nx + np_:
        for i in range(m):
            status[i] = STATUS_SHAPE
        return m
    pred = ws.info[_I_PRED]
    hpred = ws.info[_I_HPRED]
    for i in range(3):
        for r in range(nx):
            zsave[i, r] = ws.zprev[i, r]
    failed = 0
    if m == 0:
        return 0
    st = step_core(Y[0], tp, h, nsub, model_id, Pp[0], gp, sc, SENS_NONE, S, ws)
    status[0] = st
    if st != STATUS_OK:
        failed += 1
    hs = h / nsub
    shared = ws.info[_I_HFAC] == hs and st == STATUS_OK
    copied = False
    nlu = ws_row.info[_I_NLU]
    for k in range(1, m):
        if shared and not copied:
            # row 0's Newton matrices, copied once (again only after a row refactored its own)
            for r in range(nx):
                ws_row.pr[r] = ws.pr[r]
                ws_row.pc[r] = ws.pc[r]
                for q in range(nx):
                    ws_row.mr[r, q] = ws.mr[r, q]
                    ws_row.mc[r, q] = ws.mc[r, q]
            copied = True
            nlu = ws_row.info[_I_NLU]
        ws_row.info[_I_FACTORED] = 1.0 if shared else 0.0
        ws_row.info[_I_HFAC] = hs
        for i in range(3):
            for r in range(nx):
                ws_row.zprev[i, r] = zsave[i, r]
        ws_row.info[_I_PRED] = pred
        ws_row.info[_I_HPRED] = hpred
        ws_row.info[_I_FACCON] = ws.info[_I_FACCON]
        st = step_core(Y[k], tp, h, nsub, model_id, Pp[k], gp, sc, SENS_NONE, S, ws_row)
        status[k] = st
        if st != STATUS_OK:
            failed += 1
        if ws_row.info[_I_NLU] != nlu:
            copied = False
    return failed


@_jit
def record_core(ys0, tau, hold_id, h, nsub, model_id, p, gp, sc, mode, ys_out, s_out, ws):
    """Discrete simulation of a record: scaled states at every sample and, unless SENS_NONE, their
    sensitivities d ys_n / d(ys_0, log p) (scaled) into ``s_out`` (N, nx, nx + np).

    ``tau`` (N, 2) are the sampled torques (N m) at t_n = n h, held by ``hold_id`` between samples.
    Returns (status, index of the failed interval or -1).
    """
    nx = ys0.shape[0]
    nc = nx + p.shape[0]
    if (ys_out.shape[0] < tau.shape[0] or ys_out.shape[1] != nx or tau.shape[1] != 2
            or (mode != SENS_NONE and (s_out.shape[0] < tau.shape[0] or s_out.shape[1] != nx or s_out.shape[2] != nc))):
        return STATUS_SHAPE, -1
    ys = ys0.copy()
    S = np.zeros((nx, nc))
    for r in range(nx):
        S[r, r] = 1.0
    return _record_loop(ys, S, np.zeros((4, 2)), tau, hold_id, h, nsub, model_id, p, gp, sc, mode, ys_out, s_out,
                        ws)


@_kernel
def _record_loop(ys, S, tp, tau, hold_id, h, nsub, model_id, p, gp, sc, mode, ys_out, s_out, ws):
    """:func:`record_core`'s loop, on work arrays allocated by it (compiled without reference counting)."""
    n = tau.shape[0]
    nx = ys.shape[0]
    nc = S.shape[1]
    for k in range(n):
        if k > 0:
            torque_poly_fill(hold_id, tau, k - 1, 1.0, 1.0, tp)
            st = step_core(ys, tp, h, nsub, model_id, p, gp, sc, mode, S, ws)
            if st != STATUS_OK:
                return st, k - 1
        for r in range(nx):  # element by element: a row view costs reference counting
            ys_out[k, r] = ys[r]
            if mode != SENS_NONE:
                for q in range(nc):
                    s_out[k, r, q] = S[r, q]
    return STATUS_OK, -1


# ---------------------------------------------------------------------------------------------
# Python wrappers (SI units, validated)
# ---------------------------------------------------------------------------------------------
def default_substeps(h: float, gripper: GripperParams | None = None, limit: float = 0.5) -> int:
    """Radau steps per sample interval ``h`` (s) so that omega_jaw h / nsub <= ``limit``.

    omega_jaw = sqrt(k2 / I2) (the larger jaw's), ~4.9e3 rad/s: 1 at 10 kHz, 5 at 2 kHz.
    """
    g = gripper or GripperParams()
    h = number("default_substeps: h", h, positive=True, unit="s")
    limit = number("default_substeps: limit", limit, positive=True)
    omega = max(math.sqrt(g.k2 / g.I2), math.sqrt(g.k4 / g.I4))
    return max(1, math.ceil(omega * h / limit - 1e-9))


def default_scale(model_id: int, p, gp, angle: float = 1e-6) -> np.ndarray:
    """State scales (nx,): ``angle`` rad for the angles, angle omega_i rad/s for the rates, and for
    Zener's F_m (N) k_m l sin(th2_hat) angle (the Maxwell force of that deformation)."""
    angle = number("default_scale: angle", angle, positive=True, unit="rad")
    gp = np.asarray(gp, float)
    w2, w4 = math.sqrt(gp[GP_K2] / gp[GP_I2]), math.sqrt(gp[GP_K4] / gp[GP_I4])
    sc = [angle, angle, angle * w2, angle * w4]
    if MODEL_N_EXTRA[model_id]:
        sc.append(float(np.asarray(p, float)[1]) * gp[GP_L] * math.sin(gp[GP_TH2H]) * angle)
    return np.array(sc)


def _tissue_of(model_id, p) -> TissueModel:
    return model_class(model_id).from_array(p)


def _check_common(where, model_id, p, gp, sc, nsub):
    cls = model_class(model_id)
    p = finite_array(f"{where}: p", p, (len(cls.param_names),))
    cls.from_array(p)  # validates the values
    gp = finite_array(f"{where}: gp", gp, (N_GP,))
    derived = np.array([math.cos(gp[GP_TH2H]), math.sin(gp[GP_TH2H]), math.cos(gp[GP_TH4H]), math.sin(gp[GP_TH4H])])
    if not np.all(gp[:GP_CTH2] > 0) or not np.allclose(gp[GP_CTH2:], derived, rtol=0, atol=1e-15):
        raise SettingError(f"{where}: gp must be GripperParams.as_array() ({', '.join(GP_NAMES)}), got {show(gp)}")
    nx = N_JAW + cls.n_extra
    sc = default_scale(cls.model_id, p, gp) if sc is None else finite_array(f"{where}: sc", sc, (nx,))
    if not np.all(sc > 0):
        raise SettingError(f"{where}: sc must be positive state scales, got {show(sc)}")
    nsub = integer(f"{where}: nsub", nsub, lo=1, hi=100_000)
    return cls, p, gp, sc, nsub, nx


def _sens_mode(where, value) -> int:
    if value is True:
        return SENS_CHEAP
    if value is False or value is None:
        return SENS_NONE
    return SENSITIVITIES.index(choice(f"{where}: sensitivities", value, SENSITIVITIES))


def _fail(where, status, detail, nsub):
    raise SolverError(f"{where}: {_STATUS_TEXT.get(status, f'status {status}')} {detail}; try nsub={2 * nsub}, "
                      f"or check the torque units (N m) and the tissue parameters")


def _to_si(S, sc, nx):
    """Scaled sensitivities (..., nx, nx + np) -> SI d x / d(x0, log p)."""
    out = S * sc[:, None]
    out[..., :nx] /= sc[None, :]
    return out


def step(x, tp, h, tissue: TissueModel, gripper: GripperParams | None = None, *, nsub: int = 1,
         scale=None, sensitivities="none"):
    """One interval of the Radau IIA integrator, in SI units (for tests and studies).

    Parameters
    ----------
    x : array_like (nx,)
        State: theta2, theta4 (rad), theta2_dot, theta4_dot (rad/s), then the tissue's extra
        states (Zener: F_m, N).
    tp : array_like (4, 2)
        Torque polynomial over the interval (:func:`torque_poly`), N m.
    h : float
        Interval, s.
    tissue : TissueModel
        The sample.
    gripper : GripperParams, optional
        The paper's by default.
    nsub : int
        Radau steps in the interval.
    scale : array_like (nx,), optional
        State scales (:func:`default_scale` by default).
    sensitivities : {'none', 'cheap', 'exact'}
        Also return d x_new / d(x, log p), (nx, nx + np).

    Returns
    -------
    numpy.ndarray or (numpy.ndarray, numpy.ndarray)
        The new state (SI), and its derivative if asked.
    """
    if not isinstance(tissue, TissueModel):
        raise SettingError(f"integrate.step: tissue must be a tissue model, got {show(tissue)}")
    g = gripper or GripperParams()
    cls, p, gp, sc, nsub, nx = _check_common("integrate.step", tissue.model_id, tissue.as_array(), g.as_array(),
                                             scale, nsub)
    x = finite_array("integrate.step: x", x, (nx,))
    tp = finite_array("integrate.step: tp", tp, (4, 2))
    h = number("integrate.step: h", h, positive=True, unit="s")
    mode = _sens_mode("integrate.step", sensitivities)
    ys = x / sc
    S = np.eye(nx, nx + len(p))
    ws = make_workspace(nx, len(p))
    st = step_core(ys, tp, h, nsub, cls.model_id, p, gp, sc, mode, S, ws)
    if st != STATUS_OK:
        _fail("integrate.step", st, f"at x = {show(x)}", nsub)
    x_new = ys * sc
    return (x_new, _to_si(S, sc, nx)) if mode != SENS_NONE else x_new


def simulate_record(x0, tau, hold: str, h: float, nsub: int | None, model_id: int, p, gp, sc=None,
                    want_sens=False):
    """Discrete simulation of a sampled record in one compiled call.

    Parameters
    ----------
    x0 : array_like (nx,)
        State at t = 0 (SI: rad, rad/s, then the tissue's extra states, N).
    tau : array_like (N, 2)
        Sampled torques (tau2, tau4) at t_n = n h, N m.
    hold : {'zoh', 'linear', 'cubic'}
        Torque between samples (see the module docstring).
    h : float
        Sample interval, s.
    nsub : int or None
        Radau steps per interval (None: :func:`default_substeps`).
    model_id : int
        Tissue model id (``TissueModel.model_id``).
    p : array_like
        Packed tissue parameters (``TissueModel.as_array()``), SI.
    gp : array_like (11,)
        ``GripperParams.as_array()``.
    sc : array_like (nx,), optional
        State scales (:func:`default_scale` by default).
    want_sens : bool or {'none', 'cheap', 'exact'}
        Also return the sensitivities (True: 'cheap').

    Returns
    -------
    states : numpy.ndarray (N, nx)
        SI states at every sample (row 0 is ``x0``).
    sens : numpy.ndarray (N, nx, nx + np) or None
        d x_n / d(x0, log p) in SI (columns: the nx initial states, then log of each parameter).
    """
    where = "integrate.simulate_record"
    hold_id = HOLD_IDS[choice(f"{where}: hold", hold, HOLDS)]
    h = number(f"{where}: h", h, positive=True, unit="s")
    gp_arr = finite_array(f"{where}: gp", gp, (N_GP,))
    nsub = default_substeps(h, _gripper_of(gp_arr)) if nsub is None else nsub
    cls, p, gp_arr, sc, nsub, nx = _check_common(where, model_id, p, gp_arr, sc, nsub)
    x0 = finite_array(f"{where}: x0", x0, (nx,))
    tau = finite_array(f"{where}: tau", tau)
    if tau.ndim != 2 or tau.shape[1] != 2 or tau.shape[0] < 2:
        raise SettingError(f"{where}: tau must have shape (N, 2) with N >= 2 (tau2, tau4 in N m), got {tau.shape}")
    mode = _sens_mode(where, want_sens)
    n = tau.shape[0]
    ys_out = np.empty((n, nx))
    s_out = np.empty((n, nx, nx + len(p)) if mode != SENS_NONE else (1, nx, nx + len(p)))
    ws = make_workspace(nx, len(p))
    st, k = record_core(x0 / sc, np.ascontiguousarray(tau), hold_id, h, nsub, cls.model_id, p, gp_arr, sc, mode,
                        ys_out, s_out, ws)
    if st != STATUS_OK:
        _fail(where, st, f"on the interval from sample {k} (t = {k * h:.6g} s)", nsub)
    states = ys_out * sc
    return states, (_to_si(s_out, sc, nx) if mode != SENS_NONE else None)


def _gripper_of(gp: np.ndarray) -> GripperParams:
    """GripperParams from its packed array (th2_hat, th4_hat are derived, so not passed)."""
    values = dict(zip(GP_NAMES[:GP_CTH2], gp[:GP_CTH2].tolist(), strict=True))
    return GripperParams(**{k: v for k, v in values.items() if k not in ("th2_hat", "th4_hat")})


def workspace_stats(ws: Workspace) -> dict[str, int]:
    """Counters of a workspace: Newton iterations, LU factorisations (pairs), steps taken, halvings."""
    return {"newton_iterations": int(ws.info[_I_NIT]), "factorisations": int(ws.info[_I_NLU]),
            "steps": int(ws.info[_I_NSTEP]), "halvings": int(ws.info[_I_NHALF])}
