"""Today's step, frozen: the Radau IIA kernel of ``estimators/augmented.py`` at commit 6a89414.

Kept verbatim (with the kinematics and Kelvin-Voigt dynamics kernels of that commit, which used
atan2 and needed a complex-step re-binding) only as the speed and accuracy baseline of
``benchmarks/bench_integrate.py``. Not used by the package.
"""
# ruff: noqa

from __future__ import annotations

import math
import types

import numba
import numpy as np
from numba.extending import register_jitable

_jit = numba.njit(cache=False, fastmath=False)


@register_jitable
def chain_core(th2, th4, d, l, th2_hat, th4_hat, u_hat):
    a2 = th2_hat + th2
    a4 = th4_hat + th4
    x = d - l * np.cos(a2) + l * np.cos(a4)
    y = l * np.sin(a4) - l * np.sin(a2)
    th3 = np.arctan2(y, x)
    u_tilde = np.sqrt(x * x + y * y)
    s2 = l * np.sin(a2 - th3)
    s4 = l * np.sin(a4 - th3)
    return th3, u_tilde, u_tilde - u_hat, s2, s4


@register_jitable
def u_dot_core(s2, s4, th2_dot, th4_dot):
    return s2 * th2_dot - s4 * th4_dot


GP_D, GP_L, GP_TH2H, GP_TH4H, GP_UHAT, GP_I2, GP_I4, GP_K2, GP_K4, GP_C2, GP_C4 = range(11)


@register_jitable
def accelerations_core(th2, th4, w2, w4, tau2, tau4, c, k, gp):
    _, _, u, s2, s4 = chain_core(th2, th4, gp[GP_D], gp[GP_L], gp[GP_TH2H], gp[GP_TH4H], gp[GP_UHAT])
    ud = u_dot_core(s2, s4, w2, w4)
    f = c * ud + k * u
    a2 = (-gp[GP_C2] * w2 - gp[GP_K2] * th2 - s2 * f + tau2) / gp[GP_I2]
    a4 = (-gp[GP_C4] * w4 - gp[GP_K4] * th4 + s4 * f + tau4) / gp[GP_I4]
    return a2, a4, u, ud, f


# ---------------------------------------------------------------------------------------------
# Complex-step version of the model kernel.
#
# np.arctan2 does not accept complex numbers, so the kinematics kernel is re-bound (same code
# object, i.e. the same source) to a namespace whose ``arctan2`` propagates a complex step. All
# the other ufuncs it uses (sin, cos, sqrt) are analytic and accept complex as they are.
# ---------------------------------------------------------------------------------------------
@numba.njit(fastmath=False)
def _arctan2_cs(y, x):
    """arctan2 extended to complex steps: exact value of the real parts, exact first derivative."""
    xr, xi, yr, yi = x.real, x.imag, y.real, y.imag
    return complex(math.atan2(yr, xr), (xr * yi - yr * xi) / (xr * xr + yr * yr))


_np_cs = types.ModuleType("numpy_complex_step")
for _name in ("sin", "cos", "sqrt"):
    setattr(_np_cs, _name, getattr(np, _name))
_np_cs.arctan2 = _arctan2_cs


def _rebind(fn, **replace):
    g = dict(fn.__globals__)
    g.update(replace)
    out = types.FunctionType(fn.__code__, g, fn.__name__ + "_complex_step", fn.__defaults__, fn.__closure__)
    out.__qualname__ = out.__name__
    return out


# Not cached: the re-bound functions share their code object (file, line) with the originals, and
# numba's cache index is keyed on those.
_chain_cs = numba.njit(fastmath=False)(_rebind(chain_core, np=_np_cs))
_accelerations_cs = numba.njit(fastmath=False)(_rebind(accelerations_core, chain_core=_chain_cs))
_accelerations = numba.njit(fastmath=False)(accelerations_core)

_CS_H = 1e-30  # complex-step size: no subtraction, so no cancellation; any tiny value works

# Radau IIA, 3 stages (Hairer & Wanner, Solving ODEs II, IV.5).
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


_RT, _RTI, _RGAMMA, _RALPHA, _RBETA = _radau_transform()
_NEWTON_MAX = 12
_NEWTON_ATOL = 1e-9  # scaled units: 1e-9 of the angle noise std
_NEWTON_RTOL = 1e-13


# ---------------------------------------------------------------------------------------------
# Compiled kernels. ``ys`` is the scaled jaw state (4,), ``sc`` its scales (rad, rad, rad/s,
# rad/s), ``gp`` = GripperParams.as_array().
# ---------------------------------------------------------------------------------------------
@_jit
def _rhs(ys, tau2, tau4, c, k, gp, sc, out):
    """Scaled time derivative of the jaw state, written into ``out`` (4,)."""
    a2, a4, _, _, _ = _accelerations(ys[0] * sc[0], ys[1] * sc[1], ys[2] * sc[2], ys[3] * sc[3],
                                     tau2, tau4, c, k, gp)
    out[0] = ys[2] * sc[2] / sc[0]
    out[1] = ys[3] * sc[3] / sc[1]
    out[2] = a2 / sc[2]
    out[3] = a4 / sc[3]


@_jit
def _jacobian(ys, tau2, tau4, c, k, gp, sc, ncol, out):
    """Complex-step Jacobian of :func:`_rhs` w.r.t. (ys, log c, log k): first ``ncol`` columns."""
    for j in range(ncol):
        y = np.empty(4, dtype=np.complex128)
        for i in range(4):
            y[i] = ys[i] * sc[i]
        cc = complex(c, 0.0)
        kk = complex(k, 0.0)
        if j < 4:
            y[j] += complex(0.0, _CS_H * sc[j])
        elif j == 4:
            cc = complex(c, _CS_H * c)  # d/d(log c) = c d/dc
        else:
            kk = complex(k, _CS_H * k)
        a2, a4, _, _, _ = _accelerations_cs(y[0], y[1], y[2], y[3], tau2, tau4, cc, kk, gp)
        out[0, j] = y[2].imag / _CS_H / sc[0]
        out[1, j] = y[3].imag / _CS_H / sc[1]
        out[2, j] = a2.imag / _CS_H / sc[2]
        out[3, j] = a4.imag / _CS_H / sc[3]


@_jit
def _lu_factor(a, piv):
    """In-place LU with partial pivoting of the square matrix ``a``; False if singular."""
    n = a.shape[0]
    for col in range(n):
        p = col
        big = abs(a[col, col])
        for r in range(col + 1, n):
            if abs(a[r, col]) > big:
                big = abs(a[r, col])
                p = r
        piv[col] = p
        if big == 0.0:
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
    return True


@_jit
def _lu_solve(lu, piv, b):
    """Solve in place ``lu x = b`` for b of shape (n,) or (n, m)."""
    n = lu.shape[0]
    b2 = b.reshape((n, -1))
    m = b2.shape[1]
    for i in range(n):
        p = piv[i]
        if p != i:
            for j in range(m):
                tmp = b2[i, j]
                b2[i, j] = b2[p, j]
                b2[p, j] = tmp
    for i in range(n):
        for r in range(i):
            f = lu[i, r]
            if f != 0.0:
                for j in range(m):
                    b2[i, j] -= f * b2[r, j]
    for i in range(n - 1, -1, -1):
        for r in range(i + 1, n):
            f = lu[i, r]
            if f != 0.0:
                for j in range(m):
                    b2[i, j] -= f * b2[r, j]
        inv = 1.0 / lu[i, i]
        for j in range(m):
            b2[i, j] *= inv


@_jit
def _torque(tp, s, j):
    """Torque of channel ``j`` at fraction ``s`` of the sample interval, sum_i tp[i, j] s^i."""
    return tp[0, j] + s * (tp[1, j] + s * (tp[2, j] + s * tp[3, j]))


@_jit
def _newton_matrices(ys, tp, s0, h, c, k, gp, sc, mr, pr, mc, pc):
    """LU factors of RADAU5's decoupled simplified-Newton matrices, J0 at the step's start.

    With Z = (T (x) I) W the 12x12 iteration matrix I - h A (x) J0 splits into (gamma/h - J0),
    real 4x4, and ((alpha + i beta)/h - J0), complex 4x4 (Hairer & Wanner IV.8).
    """
    j0 = np.empty((4, 6))
    _jacobian(ys, _torque(tp, s0, 0), _torque(tp, s0, 1), c, k, gp, sc, 4, j0)
    sr = _RGAMMA / h
    scx = complex(_RALPHA / h, _RBETA / h)
    for r in range(4):
        for q in range(4):
            mr[r, q] = -j0[r, q]
            mc[r, q] = -j0[r, q]
        mr[r, r] += sr
        mc[r, r] += scx
    return _lu_factor(mr, pr) and _lu_factor(mc, pc)


@_jit
def _radau(ys, tp, s0, ds, h, c, k, gp, sc, want_jac, ys_out, jac_out, mr, pr, mc, pc):
    """One Radau IIA step of length ``h`` s from ``ys``, over the interval fractions s0..s0 + ds.

    ``tp`` (4, 2) holds the torque polynomial in the interval fraction (see :func:`_torque`);
    (mr, pr, mc, pc) are the Newton matrices of :func:`_newton_matrices` (for this or a nearby
    state: they only set the convergence rate, not the result).
    Writes the new scaled state into ``ys_out`` and, if ``want_jac``, the exact derivative of the
    discrete step w.r.t. (ys, log c, log k) into ``jac_out`` (4, 6). Returns False if the Newton
    iteration did not converge.
    """
    ra, rc, tm, tmi = _RA, _RC, _RT, _RTI
    sr = _RGAMMA / h
    tau2 = np.empty(3)
    tau4 = np.empty(3)
    for i in range(3):
        tau2[i] = _torque(tp, s0 + rc[i] * ds, 0)
        tau4[i] = _torque(tp, s0 + rc[i] * ds, 1)
    z = np.zeros((3, 4))
    w = np.zeros((3, 4))
    fz = np.empty((3, 4))
    y = np.empty(4)
    r1 = np.empty(4)
    r23 = np.empty(4, dtype=np.complex128)
    converged = False
    prev = 0.0
    for it in range(_NEWTON_MAX):
        for i in range(3):
            for r in range(4):
                y[r] = ys[r] + z[i, r]
            _rhs(y, tau2[i], tau4[i], c, k, gp, sc, fz[i])
        # residual in W coordinates: -(Lambda (x) I) W / h + (T^-1 (x) I) F
        for r in range(4):
            g0 = tmi[0, 0] * fz[0, r] + tmi[0, 1] * fz[1, r] + tmi[0, 2] * fz[2, r]
            g1 = tmi[1, 0] * fz[0, r] + tmi[1, 1] * fz[1, r] + tmi[1, 2] * fz[2, r]
            g2 = tmi[2, 0] * fz[0, r] + tmi[2, 1] * fz[1, r] + tmi[2, 2] * fz[2, r]
            r1[r] = g0 - sr * w[0, r]
            r23[r] = complex(g1 - (_RALPHA * w[1, r] - _RBETA * w[2, r]) / h,
                             g2 - (_RBETA * w[1, r] + _RALPHA * w[2, r]) / h)
        _lu_solve(mr, pr, r1)
        _lu_solve(mc, pc, r23)
        err = 0.0
        for r in range(4):
            d0, d1, d2 = r1[r], r23[r].real, r23[r].imag
            w[0, r] += d0
            w[1, r] += d1
            w[2, r] += d2
            tol = _NEWTON_ATOL + _NEWTON_RTOL * abs(ys[r])
            for i in range(3):
                dz = tm[i, 0] * d0 + tm[i, 1] * d1 + tm[i, 2] * d2
                z[i, r] = tm[i, 0] * w[0, r] + tm[i, 1] * w[1, r] + tm[i, 2] * w[2, r]
                e = abs(dz) / tol
                if not (e <= err):  # also catches NaN
                    err = e
        if it > 0:
            theta = err / prev if prev > 0.0 else 0.0
            if err <= 1e-3 or (theta < 1.0 and theta / (1.0 - theta) * err <= 1.0):
                converged = True
                break
            if theta >= 1.0 and it > 2:
                break  # diverging
        prev = err
    if not converged:
        return False
    for r in range(4):
        ys_out[r] = ys[r] + z[2, r]
    if want_jac:
        # Implicit function theorem on G(Z; ys, p) = Z - h (A (x) I) F(ys + Z; p) = 0, with the
        # exact Jacobian at every converged stage: (I - h A (x) J_j) dZ = h (A (x) I) dF/d(ys, p).
        js = np.empty((3, 4, 6))
        for i in range(3):
            for r in range(4):
                y[r] = ys[r] + z[i, r]
            _jacobian(y, tau2[i], tau4[i], c, k, gp, sc, 6, js[i])
        m = np.empty((12, 12))
        for i in range(3):
            for jj in range(3):
                for r in range(4):
                    for q in range(4):
                        m[4 * i + r, 4 * jj + q] = ((1.0 if (i == jj and r == q) else 0.0)
                                                    - h * ra[i, jj] * js[jj, r, q])
        piv = np.empty(12, dtype=np.int64)
        if not _lu_factor(m, piv):
            return False
        rhs = np.zeros((12, 6))
        for i in range(3):
            for jj in range(3):
                wt = h * ra[i, jj]
                for r in range(4):
                    for q in range(6):
                        rhs[4 * i + r, q] += wt * js[jj, r, q]
        _lu_solve(m, piv, rhs)
        for r in range(4):
            for q in range(6):
                jac_out[r, q] = rhs[8 + r, q] + (1.0 if r == q else 0.0)
    return True


@_jit
def _step(x, tp, h, nsub, gp, sc, want_jac, x_out, f_out, mr, pr, mc, pc, shared):
    """Propagate the scaled augmented state ``x`` (6,) over ``h`` s in ``nsub`` Radau steps.

    ``tp`` (4, 2): torque polynomial over the interval (see :func:`_torque`). ``f_out`` (6, 6)
    receives the transition Jacobian if ``want_jac``. If ``shared``, (mr, pr, mc, pc) hold Newton
    matrices from a nearby state for the first substep (recomputed if they fail to converge).
    Returns False on failure.
    """
    c = math.exp(x[4])
    k = math.exp(x[5])
    hs = h / nsub
    ys = x[:4].copy()
    yn = np.empty(4)
    jac = np.empty((4, 6))
    if want_jac:
        for r in range(6):
            for q in range(6):
                f_out[r, q] = 1.0 if r == q else 0.0
    tmp = np.empty((4, 6))
    for s in range(nsub):
        s0, ds = s / nsub, 1.0 / nsub
        ok = False
        if shared and s == 0:
            ok = _radau(ys, tp, s0, ds, hs, c, k, gp, sc, want_jac, yn, jac, mr, pr, mc, pc)
        if not ok:
            if not _newton_matrices(ys, tp, s0, hs, c, k, gp, sc, mr, pr, mc, pc):
                return False
            if not _radau(ys, tp, s0, ds, hs, c, k, gp, sc, want_jac, yn, jac, mr, pr, mc, pc):
                return False
            shared = False  # the matrices are now this state's
        if want_jac:
            # chain rule: F_total <- F_sub F_total (the parameter rows stay the identity)
            for r in range(4):
                for q in range(6):
                    acc = jac[r, q] if q >= 4 else 0.0
                    for p in range(4):
                        acc += jac[r, p] * f_out[p, q]
                    tmp[r, q] = acc
            for r in range(4):
                for q in range(6):
                    f_out[r, q] = tmp[r, q]
        ys[:] = yn
    for r in range(4):
        x_out[r] = ys[r]
        if not math.isfinite(ys[r]):
            return False
    x_out[4] = x[4]
    x_out[5] = x[5]
    return True


@_jit
def _matrices():
    return (np.empty((4, 4)), np.empty(4, dtype=np.int64), np.empty((4, 4), dtype=np.complex128),
            np.empty(4, dtype=np.int64))


@_jit
def _step_one(x, tp, h, nsub, gp, sc, want_jac, x_out, f_out):
    """:func:`_step` with its own Newton matrices."""
    mr, pr, mc, pc = _matrices()
    return _step(x, tp, h, nsub, gp, sc, want_jac, x_out, f_out, mr, pr, mc, pc, False)



@_jit
def _torque_poly_linear(tau_a, tau_b):
    out = np.zeros((4, 2))
    for j in range(2):
        out[0, j] = tau_a[j]
        out[1, j] = tau_b[j] - tau_a[j]
    return out
