"""Compiled kernels of the augmented-state filters (:mod:`estimators.augmented`).

The filters own their state as plain arrays: ``x`` (N,) = (jaw state / sc (nx), log p (np)) and
its covariance ``P`` (N, N), N = nx + np (Kelvin-Voigt 6, Hunt-Crossley 7, Zener 8). One sample
is one call of :func:`_sample` (predict over the interval from the previous sample, then update
with the scaled angles); :func:`filter_loop` runs it over a block of samples and writes the
read-outs into preallocated arrays. ``run_batch`` is one call of :func:`filter_loop` over the
record, ``update`` one call over one sample: the same arithmetic, in the same order.

Formulas (filterpy's, which ``tests/test_augmented_filterpy.py`` checks to ~1e-9):

* EKF predict: x <- f(x), P <- F P F^T + Q with F the exact Jacobian of the discrete Radau step
  (``microgrip.integrate.SENS_EXACT``), ``ExtendedKalmanFilter.predict``;
* UKF predict: sigma points x + L z_i of (x, P) (L the lower Cholesky factor of P, z_i the
  scheme's unit points: Merwe's 0, +-sqrt(lambda + N) e_k, or the spherical simplex's N + 1),
  each through the Radau step, unscented transform plus Q, ``UnscentedKalmanFilter.predict``;
* update (both): H = [I 0] (the two scaled angles), R = I, the Joseph form
  (I - K H) P (I - K H)^T + K R K^T. filterpy's EKF uses it; its UKF writes P - K S K^T, equal for
  the optimal gain, and with a linear h its update on the re-drawn prior sigma points *is* this
  linear update (zp = x[:2], S = P[:2, :2] + R, Pxz = P[:, :2]).

The EKF's optional trust region scales the parameter rows of the gain (see ``AugmentedEKF``).

Kernels compiled without reference counting (``_nrt=False``) allocate nothing: every array
lives in :class:`FilterWork` (built by :func:`make_work`).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from microgrip import integrate as _I
from microgrip._numba_cache import cached_jit

__all__ = ["FilterWork", "SigmaPoints", "make_work", "filter_loop", "EKF", "UKF", "ST_OK", "ST_STEP",
           "ST_NONFINITE", "ST_RANGE", "ST_NOT_PD", "ST_JAW", "STATUS_TEXT", "RETRY_FACTOR", "RETRIES"]

_kernel = cached_jit(fastmath=False, _nrt=False)
_jit = cached_jit(fastmath=False)

EKF, UKF = 0, 1
ST_OK, ST_STEP, ST_NONFINITE, ST_RANGE, ST_NOT_PD, ST_JAW = 0, 1, 2, 3, 4, 5
STATUS_TEXT = {
    ST_STEP: "the implicit integration step failed (Newton did not converge, even with more substeps)",
    ST_NONFINITE: "the state or its covariance became non-finite",
    ST_RANGE: "a tissue parameter left the plausible range",
    ST_NOT_PD: "the covariance is no longer positive definite",
    ST_JAW: "the jaw angles left the gripper's range",
}
#: A step that fails is retried with RETRY_FACTOR times the substeps, RETRIES times
#: (on top of microgrip.integrate's own halving of a failing substep).
RETRY_FACTOR = 4
RETRIES = 2
#: The UKF's sigma points are integrated to a Newton tolerance of 1e-9 * UKF_NEWTON_SCALE of the
#: angle noise (the mean's and the EKF's: 1e-9): 1e-6 of the noise is far below anything the
#: unscented transform resolves, and it saves one Newton iteration of ~2 per point.
UKF_NEWTON_SCALE = 1e3
#: Relative jitter added to the correlation matrix before a Cholesky factorisation
#: (round-off of a nearly singular covariance is not a loss of definiteness).
PD_JITTER = 1e-9

FilterWork = namedtuple("FilterWork", [
    "ws", "ws_row", "ws_retry",  # integrate workspaces: the mean's (kept), the sigma points', retries'
    "S",                          # (nx, N) step sensitivities
    "A",                          # (N, N) scratch
    "L",                          # (N, N) Cholesky factor
    "K",                          # (N, 2) gain
    "ys",                         # (nx,) jaw state scratch
    "p",                          # (np,) tissue parameters
    "tp",                         # (4, 2) torque polynomial
    "sig",                        # (m, N) sigma points (m: the scheme's, 2N + 1 for Merwe's)
    "Y",                          # (m, nx) their jaw states, propagated
    "Pp",                         # (m, np) their tissue parameters
    "zsave",                      # (3, nx) scratch of integrate.step_points_core
    "pst",                        # (m,) int64 sigma-point statuses
    "scu",                        # (nx,) the sigma points' state scales
    "out",                        # (8,) last sample: innovation (2), S (3), gain scale, -, -
])


#: The UKF's sigma points: the first scheme (Wm (m,), Wc (m,), unit points (m, N)), the second
#: (the same for m2 points) and ``switch``: the second is used for a predict when every log
#: parameter's variance is at most ``switch`` (0: never). The EKF passes a dummy.
SigmaPoints = namedtuple("SigmaPoints", ["wm", "wc", "pts", "wm2", "wc2", "pts2", "switch"])


def make_work(nx: int, n_p: int, m: int | None = None) -> FilterWork:
    """Fresh work arrays for ``nx`` jaw(+tissue) states, ``n_p`` tissue parameters and ``m`` sigma
    points (default 2 (nx + n_p) + 1, Merwe's)."""
    n = nx + n_p
    m = 2 * n + 1 if m is None else int(m)
    return FilterWork(
        _I.make_workspace(nx, n_p), _I.make_workspace(nx, n_p), _I.make_workspace(nx, n_p),
        np.zeros((nx, n)), np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, 2)), np.zeros(nx), np.zeros(n_p),
        np.zeros((4, 2)), np.zeros((m, n)), np.zeros((m, nx)), np.zeros((m, n_p)), np.zeros((3, nx)),
        np.zeros(m, dtype=np.int64), np.zeros(nx), np.zeros(8),
    )


@_kernel
def _forget(ws):
    """Drop the Newton matrices and the predictor kept in an integrate workspace."""
    ws.info[_I._I_FACTORED] = 0.0
    ws.info[_I._I_PRED] = 0.0
    ws.info[_I._I_FACCON] = 1.0


@_kernel
def _cholesky(a, L, jitter):
    """Lower L with L L^T = a + jitter * diag(a) (a symmetric, diag > 0); False if not PD."""
    n = a.shape[0]
    for j in range(n):
        for i in range(n):
            L[i, j] = 0.0
    for j in range(n):
        d = a[j, j] * (1.0 + jitter)
        for q in range(j):
            d -= L[j, q] * L[j, q]
        if not d > 0.0:
            return False
        ljj = math.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, n):
            v = a[i, j]
            for q in range(j):
                v -= L[i, q] * L[j, q]
            L[i, j] = v / ljj
    return True


@_kernel
def _positive_definite(P, A, L):
    """P (symmetric) is positive definite up to round-off: its correlation matrix, with a jitter of
    PD_JITTER on the diagonal, has a Cholesky factor. ``A``, ``L`` are scratch."""
    n = P.shape[0]
    for i in range(n):
        if not (P[i, i] > 0.0 and math.isfinite(P[i, i])):
            return False
    for i in range(n):
        di = math.sqrt(P[i, i])
        for j in range(n):
            A[i, j] = P[i, j] / (di * math.sqrt(P[j, j]))
    return _cholesky(A, L, PD_JITTER)


@_kernel
def _set_identity_sens(S, nx):
    for r in range(nx):
        for q in range(S.shape[1]):
            S[r, q] = 1.0 if r == q else 0.0


@_kernel
def _predict_ekf(x, P, tp, h, nsub, model_id, gp, sc, wk):
    """x <- f(x), P <- F P F^T (Q is added by the caller). Returns a filter status."""
    nx = sc.shape[0]
    n = x.shape[0]
    npar = n - nx
    for j in range(npar):
        wk.p[j] = math.exp(x[nx + j])
    S = wk.S
    st = _I.STATUS_OK
    ns = nsub
    for attempt in range(RETRIES + 1):
        for r in range(nx):
            wk.ys[r] = x[r]
        _set_identity_sens(S, nx)
        if attempt == 0:
            st = _I.step_core(wk.ys, tp, h, ns, model_id, wk.p, gp, sc, _I.SENS_EXACT, S, wk.ws)
        else:
            _forget(wk.ws_retry)
            st = _I.step_core(wk.ys, tp, h, ns, model_id, wk.p, gp, sc, _I.SENS_EXACT, S, wk.ws_retry)
        if st == _I.STATUS_OK:
            break
        ns *= RETRY_FACTOR
    if st != _I.STATUS_OK:
        _forget(wk.ws)
        return ST_STEP
    if ns != nsub:
        _forget(wk.ws)  # its matrices and predictor are from before the failed step
    A = wk.A
    # A = F P, F = [[S_x, S_p], [0, I]]
    for r in range(nx):
        for c in range(n):
            acc = 0.0
            for q in range(n):
                acc += S[r, q] * P[q, c]
            A[r, c] = acc
    for r in range(nx, n):
        for c in range(n):
            A[r, c] = P[r, c]
    # P = A F^T
    for a in range(n):
        for b in range(n):
            if b < nx:
                acc = 0.0
                for q in range(n):
                    acc += A[a, q] * S[b, q]
                P[a, b] = acc
            else:
                P[a, b] = A[a, b]
    for a in range(n):
        for b in range(a + 1, n):
            v = 0.5 * (P[a, b] + P[b, a])
            P[a, b] = v
            P[b, a] = v
    for r in range(nx):
        x[r] = wk.ys[r]
    return ST_OK


@_kernel
def _sigma_points(x, P, pts, wk):
    """Sigma points into wk.sig: row i is x + L pts[i] with L L^T = P (pts (m, N): the scheme's
    unit points; filterpy's order). Returns False if P is not positive definite (even with a
    round-off jitter)."""
    n = x.shape[0]
    m = pts.shape[0]
    A, L, sig = wk.A, wk.L, wk.sig
    for i in range(n):
        for j in range(n):
            A[i, j] = P[i, j]
    if not _cholesky(A, L, 0.0):
        if not _cholesky(A, L, PD_JITTER):
            return False
    for i in range(m):
        for j in range(n):
            acc = x[j]
            for k in range(j + 1):
                acc += L[j, k] * pts[i, k]
            sig[i, j] = acc
    return True


@_kernel
def _propagate_sigmas(tp, h, nsub, model_id, gp, sc, m, wk):
    """The first ``m`` sigma points of wk.sig (., N) through the Radau step, in place. Returns a status.

    The sigma points are stepped in units UKF_NEWTON_SCALE times coarser than the filter's (Newton
    tolerance 1e-9 * UKF_NEWTON_SCALE of the angle noise; the Newton matrices, scale-free, are the
    same), all in one call of integrate.step_points_core (row 0, the mean, keeps its Newton
    matrices and predictor in wk.ws). A point that fails is retried alone with more substeps.
    """
    nx = sc.shape[0]
    n = wk.sig.shape[1]
    npar = n - nx
    sig, Y, Pp, scu = wk.sig, wk.Y, wk.Pp, wk.scu
    for r in range(nx):
        scu[r] = sc[r] * UKF_NEWTON_SCALE
    for i in range(m):
        for r in range(nx):
            Y[i, r] = sig[i, r] / UKF_NEWTON_SCALE
        for j in range(npar):
            Pp[i, j] = math.exp(sig[i, nx + j])
    failed = _I.step_points_core(Y[:m], Pp[:m], tp, h, nsub, model_id, gp, scu, wk.ws, wk.ws_row, wk.zsave,
                                 wk.pst[:m])
    if failed > 0:
        if wk.pst[0] != _I.STATUS_OK:
            _forget(wk.ws)
        for i in range(m):
            if wk.pst[i] == _I.STATUS_OK:
                continue
            st = wk.pst[i]
            ns = nsub
            for _attempt in range(RETRIES):
                ns *= RETRY_FACTOR
                for r in range(nx):
                    Y[i, r] = sig[i, r] / UKF_NEWTON_SCALE
                _forget(wk.ws_retry)
                st = _I.step_core(Y[i], tp, h, ns, model_id, Pp[i], gp, scu, _I.SENS_NONE, wk.ws_retry.g,
                                  wk.ws_retry)
                if st == _I.STATUS_OK:
                    break
            if st != _I.STATUS_OK:
                return ST_STEP
    for i in range(m):
        for r in range(nx):
            sig[i, r] = Y[i, r] * UKF_NEWTON_SCALE
    return ST_OK


@_kernel
def propagate_sigmas(sig, tp, h, nsub, model_id, gp, sc, wk, out):
    """The UKF's propagation of the sigma points ``sig`` (m, N) into ``out`` (the filterpy cross-check's fx)."""
    for i in range(sig.shape[0]):
        for j in range(sig.shape[1]):
            wk.sig[i, j] = sig[i, j]
    st = _propagate_sigmas(tp, h, nsub, model_id, gp, sc, sig.shape[0], wk)
    for i in range(sig.shape[0]):
        for j in range(sig.shape[1]):
            out[i, j] = wk.sig[i, j]
    return st


@_kernel
def _predict_ukf(x, P, tp, h, nsub, model_id, gp, sc, sp, wk):
    """Unscented predict of (x, P) through the Radau step (Q is added by the caller), with the
    scheme of ``sp`` (SigmaPoints) that P's log-parameter variances call for. Returns a status."""
    n = x.shape[0]
    second = sp.switch > 0.0
    for j in range(sc.shape[0], n):
        if not P[j, j] <= sp.switch:
            second = False
    if second:
        wm, wc, pts = sp.wm2, sp.wc2, sp.pts2
    else:
        wm, wc, pts = sp.wm, sp.wc, sp.pts
    m = wm.shape[0]
    if not _sigma_points(x, P, pts, wk):
        return ST_NOT_PD
    st = _propagate_sigmas(tp, h, nsub, model_id, gp, sc, m, wk)
    if st != ST_OK:
        return st
    sig = wk.sig
    # unscented transform (filterpy's): the log parameters are unchanged by the step (a random walk)
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += wm[i] * sig[i, j]
        x[j] = acc
    for i in range(m):
        for j in range(n):
            sig[i, j] -= x[j]
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for i in range(m):
                acc += wc[i] * sig[i, a] * sig[i, b]
            P[a, b] = acc
            P[b, a] = acc
    return ST_OK


@_kernel
def _add_q(P, h, sc, qa, qw):
    """Process noise of one interval of ``h`` s, scaled units.

    Jaw j: a white unmodelled torque of std sigma_tau_j when averaged over the interval, i.e. an
    acceleration of power spectral density qa_j h (qa_j = (sigma_tau_j / I_j)^2):
    Q = qa_j h [[h^3/3, h^2/2], [h^2/2, h]] on (theta_j, theta_j_dot). Log parameters: a random
    walk of variance qw_j per second.
    """
    nx = sc.shape[0]
    for j in range(2):
        a = j
        w = j + 2
        v = qa[j] * h
        P[a, a] += v * h ** 3 / 3.0 / (sc[a] * sc[a])
        qaw = v * h ** 2 / 2.0 / (sc[a] * sc[w])
        P[a, w] += qaw
        P[w, a] += qaw
        P[w, w] += v * h / (sc[w] * sc[w])
    for j in range(qw.shape[0]):
        P[nx + j, nx + j] += qw[j] * h


@_kernel
def _nis(P, y0, y1, v, g0, g1):
    """y^T (S + v G)^-1 y with S = P[:2, :2] + I, G = diag(g0, g1)."""
    s00 = P[0, 0] + 1.0 + v * g0
    s01 = 0.5 * (P[0, 1] + P[1, 0])
    s11 = P[1, 1] + 1.0 + v * g1
    det = s00 * s11 - s01 * s01
    return (s11 * y0 * y0 - 2.0 * s01 * y0 * y1 + s00 * y1 * y1) / det


@_kernel
def _gate(x, P, z0, z1, h, sc, gi, gate, wk):
    """An innovation beyond ``gate`` (normalised: sqrt(y^T S^-1 y)) is taken for an unmodelled torque
    on the jaws during the interval: the jaw covariance is given the process noise of the smallest
    extra white torque (both jaws, one variance v) that brings the innovation back to the gate, so
    the update moves the jaw state rather than the tissue parameters. wk.out[7] counts such samples.
    """
    y0 = z0 - x[0]
    y1 = z1 - x[1]
    g2 = gate * gate
    if not _nis(P, y0, y1, 0.0, 0.0, 0.0) > g2:
        return
    # per unit torque variance: acceleration PSD gi_j h -> angle variance gi_j h^4 / 3 (scaled)
    g0 = gi[0] * h ** 4 / 3.0 / (sc[0] * sc[0])
    g1 = gi[1] * h ** 4 / 3.0 / (sc[1] * sc[1])
    lo = 0.0
    hi = (P[0, 0] + P[1, 1] + 2.0) / min(g0, g1)
    while _nis(P, y0, y1, hi, g0, g1) > g2:
        hi *= 4.0
        if hi > 1e300:
            return
    for _it in range(60):
        mid = 0.5 * (lo + hi)
        if _nis(P, y0, y1, mid, g0, g1) > g2:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-6 * hi:
            break
    v = hi
    for j in range(2):
        a = j
        w = j + 2
        q = v * gi[j] * h
        P[a, a] += q * h ** 3 / 3.0 / (sc[a] * sc[a])
        qaw = q * h ** 2 / 2.0 / (sc[a] * sc[w])
        P[a, w] += qaw
        P[w, a] += qaw
        P[w, w] += q * h / (sc[w] * sc[w])
    wk.out[7] += 1.0


@_kernel
def _update(x, P, z0, z1, nx, trust, wk):
    """Kalman update by the scaled angles (z0, z1): H = [I 0], R = I, Joseph form.

    The parameter rows of the gain are scaled down when they would move a log parameter by more
    than ``trust`` (inf: the plain update); the Joseph form is the exact covariance for whichever
    gain is used. wk.out receives the innovation, S (00, 01, 11) and the factor applied.
    """
    n = x.shape[0]
    K, A = wk.K, wk.A
    s00 = P[0, 0] + 1.0
    s01 = 0.5 * (P[0, 1] + P[1, 0])
    s11 = P[1, 1] + 1.0
    det = s00 * s11 - s01 * s01
    i00 = s11 / det
    i01 = -s01 / det
    i11 = s00 / det
    y0 = z0 - x[0]
    y1 = z1 - x[1]
    for i in range(n):
        K[i, 0] = P[i, 0] * i00 + P[i, 1] * i01
        K[i, 1] = P[i, 0] * i01 + P[i, 1] * i11
    scale = 1.0
    if trust < math.inf:
        step = 0.0
        for i in range(nx, n):
            s = abs(K[i, 0] * y0 + K[i, 1] * y1)
            if s > step:
                step = s
        if step > trust:
            scale = trust / step
            for i in range(nx, n):
                K[i, 0] *= scale
                K[i, 1] *= scale
    for i in range(n):
        x[i] += K[i, 0] * y0 + K[i, 1] * y1
    for i in range(n):
        for j in range(n):
            A[i, j] = P[i, j] - K[i, 0] * P[0, j] - K[i, 1] * P[1, j]
    for i in range(n):
        for j in range(i, n):
            v = A[i, j] - A[i, 0] * K[j, 0] - A[i, 1] * K[j, 1] + K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1]
            P[i, j] = v
            P[j, i] = v
    wk.out[0] = y0
    wk.out[1] = y1
    wk.out[2] = s00
    wk.out[3] = s01
    wk.out[4] = s11
    wk.out[5] = scale


@_kernel
def _check(x, P, nx, lo, hi, ang_max, check_pd, wk):
    """The state is finite and plausible, P positive definite. Returns a filter status."""
    n = x.shape[0]
    for i in range(n):
        if not math.isfinite(x[i]):
            return ST_NONFINITE
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return ST_NONFINITE
    for j in range(n - nx):
        if x[nx + j] < lo[j] or x[nx + j] > hi[j]:
            return ST_RANGE
    if abs(x[0]) > ang_max[0] or abs(x[1]) > ang_max[1]:
        return ST_JAW
    if check_pd and not _positive_definite(P, wk.A, wk.L):
        return ST_NOT_PD
    return ST_OK


@_kernel
def _sample(kind, x, P, t, z, tau, i, hold_id, tpoly, tbase, nsub, model_id, gp, sc, qa, qw, gi, gate, lo, hi,
            ang_max, trust, sp, wk):
    """Absorb sample ``i`` of (t, z, tau): predict from sample i - 1 (unless i == 0), then update.

    ``z`` (., 2) are the scaled angles theta / sc[:2]; ``tau`` (., 2) the torques (N m), held
    between samples by ``hold_id`` (microgrip.integrate.torque_poly_fill), except on the intervals
    that ``tpoly`` (M, 4, 2) covers: interval [i - 1, i] is its row ``tbase + i - 1`` when that is
    in 0..M-1 (a record's band-limited torque, microgrip.reconstruct.SmoothTorque). Returns a status.
    """
    nx = sc.shape[0]
    if i > 0:
        h = t[i] - t[i - 1]
        row = tbase + i - 1
        if 0 <= row < tpoly.shape[0]:
            for a in range(4):
                wk.tp[a, 0] = tpoly[row, a, 0]
                wk.tp[a, 1] = tpoly[row, a, 1]
        else:
            r1 = (t[i - 1] - t[i - 2]) / h if i >= 2 else 1.0
            r2 = (t[i - 2] - t[i - 3]) / h if i >= 3 else 1.0
            _I.torque_poly_fill(hold_id, tau, i - 1, r1, r2, wk.tp)
        if kind == EKF:
            st = _predict_ekf(x, P, wk.tp, h, nsub, model_id, gp, sc, wk)
        else:
            st = _predict_ukf(x, P, wk.tp, h, nsub, model_id, gp, sc, sp, wk)
        if st != ST_OK:
            return st
        _add_q(P, h, sc, qa, qw)
        if gate < math.inf:
            _gate(x, P, z[i, 0], z[i, 1], h, sc, gi, gate, wk)
    _update(x, P, z[i, 0], z[i, 1], nx, trust, wk)
    # (the UKF's next predict factors P anyway: its positive definiteness is checked there)
    return _check(x, P, nx, lo, hi, ang_max, kind == EKF, wk)


@_kernel
def _readout(x, P, nx, sc, wk, W, C, E, SS, row):
    """Row ``row`` of the read-outs: parameters exp(log p) (the posterior median), their covariance
    (log-normal: exp(mu_a + mu_b + (P_aa + P_bb) / 2) (exp(P_ab) - 1)), innovation (rad), S (rad^2)."""
    n = x.shape[0]
    npar = n - nx
    for a in range(npar):
        W[row, a] = math.exp(x[nx + a])
    for a in range(npar):
        for b in range(npar):
            pa = P[nx + a, nx + a]
            pb = P[nx + b, nx + b]
            pab = P[nx + a, nx + b]
            C[row, a, b] = math.exp(x[nx + a] + x[nx + b] + 0.5 * (pa + pb)) * math.expm1(pab)
    E[row, 0] = wk.out[0] * sc[0]
    E[row, 1] = wk.out[1] * sc[1]
    SS[row, 0, 0] = wk.out[2] * sc[0] * sc[0]
    SS[row, 0, 1] = wk.out[3] * sc[0] * sc[1]
    SS[row, 1, 0] = wk.out[3] * sc[0] * sc[1]
    SS[row, 1, 1] = wk.out[4] * sc[1] * sc[1]


@_kernel
def filter_loop(kind, x, P, t, z, tau, i0, i1, row0, hold_id, tpoly, tbase, nsub, model_id, gp, sc, qa, qw, gi,
                gate, lo, hi, ang_max, trust, sp, wk, W, C, E, SS, fail):
    """Absorb samples i0..i1-1 of (t, z, tau) into (x, P) in place; read-outs of sample i into row
    i - row0 of W (., np), C (., np, np), E (., 2), SS (., 2, 2). ``tpoly``, ``tbase``: the torque
    cubics of the intervals they cover (see ``_sample``; an empty (0, 4, 2) array for none).

    Returns a status; on failure ``fail[0]`` is the failing sample's index, and (x, P) are as the
    failing sample left them (the caller keeps a copy if it needs the state before).
    """
    nx = sc.shape[0]
    for i in range(i0, i1):
        st = _sample(kind, x, P, t, z, tau, i, hold_id, tpoly, tbase, nsub, model_id, gp, sc, qa, qw, gi, gate, lo,
                     hi, ang_max, trust, sp, wk)
        if st != ST_OK:
            fail[0] = i
            return st
        if row0 <= i:
            _readout(x, P, nx, sc, wk, W, C, E, SS, i - row0)
    return ST_OK


@_kernel
def ekf_transition(x, tp, h, nsub, model_id, gp, sc, wk, F):
    """One EKF prediction of the mean and its Jacobian F (N, N), for tests: x in place. Returns a status."""
    n = x.shape[0]
    nx = sc.shape[0]
    for a in range(n):
        for b in range(n):
            wk.L[a, b] = 1.0 if a == b else 0.0
    st = _predict_ekf(x, wk.L, tp, h, nsub, model_id, gp, sc, wk)  # P = I: F P F^T = F F^T (not needed)
    for r in range(n):
        for q in range(n):
            if r < nx:
                F[r, q] = wk.S[r, q]
            else:
                F[r, q] = 1.0 if r == q else 0.0
    return st
