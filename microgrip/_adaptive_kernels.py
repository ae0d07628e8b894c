"""Compiled kernels of the estimate-aware safe grip (:mod:`microgrip.adaptive`).

A module of its own on purpose: the digital safe grip's kernels (:mod:`microgrip._compiled`) are
called, not edited. The online estimator is least squares on the stacked regression of paper eqs
(7)-(8), kept as its normal equations (2 x 2 per joint) and written here rather than calling the
U-D RLS of :mod:`estimators.rls`: that kernel runs over a whole record's arrays and returns its
history, its per-row update is a private helper whose honest covariance (Newey-West sums in ring
buffers) is tied to the batch layout, and a closed loop needs the estimate after every sample inside
the same compiled loop that steps the plant. With lam = 1 the normal equations give the estimate of
RLS with lam = 1 and a diffuse prior (the paper's p0 = 1e20); lam < 1 is exponential forgetting.
"""

from __future__ import annotations

import math

import numpy as np

from ._compiled import discrete_safe_grip, interval
from ._numba_cache import cached_jit
from .kinematics import deformation_gp_core
from .layout import CP_KI, CP_KP, CP_WF, GP_C2, GP_C4, GP_I2, GP_I4, GP_K2, GP_K4

_jit = cached_jit()

# --- AdaptiveGrip.as_array() -------------------------------------------------------------------
#: force limit F (N), budget fraction, dither share, deformation cap (m), loop crossover (rad/s),
#: kp / ki (s), reference rise (s), dither rise (s), start fraction, confidence threshold,
#: forgetting factor, ki floor, ki cap (N m/(rad s)), sigmas of the bound, residual-variance time (s),
#: warm-up (s) before the first estimate is used, covariance inflation (residual correlation), relative
#: floor of the box's half-width; a creeping sample's settle time (s) and compression-loop time (s),
#: the longest creep lag of the th4 loop (s); the batch-means block of the reported sigmas (s); the
#: largest relative reported sigma of a long-window estimator the law may switch to
(AP_F, AP_BUDGET, AP_DSHARE, AP_UGRIP, AP_WC, AP_KPR, AP_RISE, AP_DRISE, AP_START, AP_CONF, AP_LAM, AP_KIMIN,
 AP_KIMAX, AP_NSIG, AP_TAUE, AP_WARM, AP_KAPPA, AP_FLOOR, AP_SETTLE, AP_UTIME, AP_LAGMAX, AP_BLOCK,
 AP_SELREL) = range(23)
N_AP = 23
#: the per-sample outputs of the loop (columns of ``a_out``)
(A_TH4REF, A_FREF, A_UREF, A_BOUND, A_GAIN, A_CHAT, A_KHAT, A_CSTD, A_KSTD, A_FHAT, A_KI, A_LAG, A_WIN) = range(13)
N_A = 13
#: the scalar state of one online estimator (a row of ``es``): rows taken, rows in the block in progress,
#: the weights of all rows and of the block in progress, complete blocks (forgetting included), the
#: estimate (c, k), its least-squares variances (inflated), its reported sigmas, the noise's share of
#: the c regressor's energy, whether it has an estimate, its force at its row's time (N)
(ES_ROWS, ES_NIN, ES_WALL, ES_WPART, ES_NB, ES_W0, ES_W1, ES_P00, ES_P11, ES_SD0, ES_SD1, ES_SH0, ES_HAVE,
 ES_FHAT) = range(14)
N_ES = 14
#: a stiffness (N/m) or damping (N s/m) this large is rigid for the jaws: an unknown sample's bound
RIGID = 1e3
#: prior sigmas of c (N s/m) and k (N/m) around 0: far above any sample this gripper can hold
PRIOR_C, PRIOR_K = 1e-1, 1e1
#: the least fraction of a regressor's energy the bias compensation leaves
KEEP = 0.05
#: relative uncertainty of the noise moments the compensation subtracts (the angles' fourth
#: differences estimate the noise variance to ~2.3 / sqrt(n); the linearised kinematics and a
#: signal's own fourth differences add to it). Where the noise is a share r of a regressor's energy
#: this puts ~COMP_REL r / (1 - r) of the parameter into the *reported* sigma (``c_std``, ``k_std``;
#: exactly: COMP_REL times the estimate's change per unit relative error of the noise moments):
#: at r = 0.945 a 1.5 % error in the noise level moved c by 26 % (a creeping sample, theta2 noise
#: 3e-6 rad), 7 least-squares sigmas; at the compensation's floor (r >= 1 - KEEP) the parameter is
#: not determined and its sigma is infinite. The law's box keeps the least-squares sigma (with
#: ``box_floor``): budgeting this one made the grip too gentle to settle (see the README).
COMP_REL = 0.05
#: the most net phase (rad) the creep lag and the plant's lead/lag may take at the crossover
CREEP_PHASE = math.radians(30.0)
#: the creep lag tl rises at most at 1 + tl / LAG_RISE (s/s)
LAG_RISE = 0.2
#: the law changes online estimator only for one whose relative reported sigma is this many times
#: smaller: switching sample by sample between two estimates' gain schedules (ki 1.5e-4 <-> 7.5e-4
#: N m/(rad s) within 10 ms on a fast sample) put a 0.95 F transient on it
SELECT_HYST = 2.0
#: a long-window estimator is taken only once this many batch-means blocks are complete: with fewer
#: its reported sigma jumps by 10 times from sample to sample (and can be too small, see
#: ``AdaptiveGrip.block_time``)
SELECT_BLOCKS = 10.0
#: time (s) over which the law's estimate moves from one estimator's to the other's after a switch
SELECT_BLEND = 0.1


@_jit
def _keep(a, n):
    return max(a - n, KEEP * a)


@_jit
def _open_loop(w, k, c, gp, s):
    """(F / tau2, th4 / tau2) of the linearised gripper at w (rad/s), complex; s2 = s4 = s."""
    jw = 1j * w
    j2 = gp[GP_K2] - gp[GP_I2] * w * w + jw * gp[GP_C2]
    j4 = gp[GP_K4] - gp[GP_I4] * w * w + jw * gp[GP_C4]
    z = k + jw * c
    hf = (z * s / j2) / (1.0 + z * s * s * (1.0 / j2 + 1.0 / j4))
    return hf, hf * s / j4


@_jit
def force_gain(w, k, c, kp, ki, tl, wf, h, gp, s):
    """|F / tau2| at w (rad/s) with the PI (after its creep lag 1 / (1 + s tl), tl in s; 0: none) on
    the low-passed th4 closing the loop (its hold a half-sample delay): the force per unit dither
    torque (see :class:`microgrip.adaptive.AdaptiveGrip`)."""
    hf, g4 = _open_loop(w, k, c, gp, s)
    jw = 1j * w
    lf = wf * wf / ((jw + wf) * (jw + wf))
    ctrl = (kp + ki / jw) / (1.0 + jw * tl) * lf * np.exp(-0.5 * jw * h)
    return abs(hf / (1.0 + ctrl * g4))


@_jit
def dither_bound(amp, freq, k_lo, k_hi, c_lo, c_hi, kp, ki, tl, wf, h, gp, s):
    """Largest sum over the tones of amp_i |F / tau2|(w_i) at the corners of the (k, c) box, N."""
    worst = 0.0
    for a in range(2):
        kk = k_lo if a == 0 else k_hi
        for b in range(2):
            cc = c_lo if b == 0 else c_hi
            tot = 0.0
            for i in range(amp.shape[0]):
                tot += abs(amp[i]) * force_gain(2.0 * math.pi * freq[i], kk, cc, kp, ki, tl, wf, h, gp, s)
            worst = max(worst, tot)
    return worst


@_jit
def _relative_sigma(es, e):
    """max(sigma_c / |c_hat|, sigma_k / |k_hat|) of estimator e's reported sigmas (inf without an
    estimate, where a sigma is inf or an estimate 0)."""
    if es[e, ES_HAVE] == 0.0:
        return math.inf
    w0, w1 = es[e, ES_W0], es[e, ES_W1]
    if w0 == 0.0 or w1 == 0.0:
        return math.inf
    return max(es[e, ES_SD0] / abs(w0), es[e, ES_SD1] / abs(w1))


@_jit
def select_estimator(es, n_est, cur, rel_max):
    """The estimator the law uses, given the one it used at the previous sample ``cur`` (-1: none):
    of those with an estimate, the one whose reported (batch-means) sigmas are the smallest relative
    to its estimate (:func:`_relative_sigma`), a long-window one (e >= 1) only where that is <=
    ``rel_max`` and SELECT_BLOCKS of its blocks are complete. With hysteresis, so that the law's
    gains do not chatter between two schedules: it changes estimator only for one whose relative
    sigma is SELECT_HYST times smaller (a long-window one, once taken, is kept until then). The
    first (the short window) on a tie, -1 before the first estimate."""
    if es[0, ES_HAVE] == 0.0:
        return -1
    if cur < 0:
        cur = 0
    r_cur = _relative_sigma(es, cur)
    best, r_best = cur, r_cur
    for e in range(n_est):
        if e == cur:
            continue
        r = _relative_sigma(es, e)
        if (e == 0 or (r <= rel_max and es[e, ES_NB] >= SELECT_BLOCKS)) and r * SELECT_HYST < r_best:
            best, r_best = e, r
    return best


@_jit
def estimator_row(ring, nk, kern, kd, gp, v2, v4, lam, alpha, kappa, warm, blk, lam_b, A, N, v, zb, sb, es):
    """One row of one online estimator (bias-compensated least squares of eqs 7-8, its batch means
    and its sigmas; see :func:`adaptive_grip_loop`), from the last ``nk`` samples of ``ring``
    (measured th2, th4 and the torque a low-pass sees) and its Savitzky-Golay ``kern`` (3, nk),
    ``kd`` its inner products; v2, v4 the angles' noise variances (rad^2). Updates the estimator's
    arrays (A, N: normal equations and noise moments per joint, v: residual variance per joint,
    zb, sb: the batch means, es: its scalars, ``ES_*``) in place."""
    off = ring.shape[0] - nk
    sm0 = sm1 = sm2 = r0 = r1 = a0 = a1 = 0.0
    for i in range(nk):
        q = ring[off + i]
        sm0 += kern[0, i] * q[0]
        sm1 += kern[0, i] * q[1]
        sm2 += kern[0, i] * q[2]
        r0 += kern[1, i] * q[0]
        r1 += kern[1, i] * q[1]
        a0 += kern[2, i] * q[0]
        a1 += kern[2, i] * q[1]
    u, s2, s4 = deformation_gp_core(sm0, sm1, gp)
    ud = s2 * r0 - s4 * r1
    y = (gp[GP_I2] * a0 + gp[GP_C2] * r0 + gp[GP_K2] * sm0 - sm2, gp[GP_I4] * a1 + gp[GP_C4] * r1
         + gp[GP_K4] * sm1)
    ph = ((-s2 * ud, -s2 * u), (s4 * ud, s4 * u))
    w0, w1 = es[ES_W0], es[ES_W1]
    if es[ES_HAVE] != 0.0:
        es[ES_FHAT] = w0 * ud + w1 * u  # at the row's time, M samples back
    # the noise moments of this row (linearised kinematics): E[phi_n phi_n^T], E[phi_n y_n]
    sv = s2 * s2 * v2 + s4 * s4 * v4
    e_dd, e_du, e_uu = sv * kd[1], sv * kd[3], sv * kd[0]
    e_d1 = s2 * v2 * (gp[GP_I2] * kd[5] + gp[GP_C2] * kd[1] + gp[GP_K2] * kd[3])
    e_u1 = s2 * v2 * (gp[GP_I2] * kd[4] + gp[GP_C2] * kd[3] + gp[GP_K2] * kd[0])
    e_d2 = -s4 * v4 * (gp[GP_I4] * kd[5] + gp[GP_C4] * kd[1] + gp[GP_K4] * kd[3])
    e_u2 = -s4 * v4 * (gp[GP_I4] * kd[4] + gp[GP_C4] * kd[3] + gp[GP_K4] * kd[0])
    nm = ((s2 * s2, -s2 * e_d1, -s2 * e_u1), (s4 * s4, s4 * e_d2, s4 * e_u2))
    for j in range(2):
        N[j, 0] = lam * N[j, 0] + nm[j][0] * e_dd
        N[j, 1] = lam * N[j, 1] + nm[j][0] * e_du
        N[j, 2] = lam * N[j, 2] + nm[j][0] * e_uu
        N[j, 3] = lam * N[j, 3] + nm[j][1]
        N[j, 4] = lam * N[j, 4] + nm[j][2]
    es[ES_WALL] = lam * es[ES_WALL] + 1.0
    es[ES_WPART] = lam * es[ES_WPART] + 1.0
    rows = es[ES_ROWS]
    for j in range(2):
        e = y[j] - ph[j][0] * w0 - ph[j][1] * w1
        v[j] = e * e if rows == 0.0 else v[j] + alpha * (e * e - v[j])
        o = 5 * j
        zb[o] = lam * zb[o] + ph[j][0] * y[j] - nm[j][1]
        zb[o + 1] = lam * zb[o + 1] + ph[j][1] * y[j] - nm[j][2]
        zb[o + 2] = lam * zb[o + 2] + ph[j][0] * ph[j][0] - nm[j][0] * e_dd
        zb[o + 3] = lam * zb[o + 3] + ph[j][0] * ph[j][1] - nm[j][0] * e_du
        zb[o + 4] = lam * zb[o + 4] + ph[j][1] * ph[j][1] - nm[j][0] * e_uu
        A[j, 0] = lam * A[j, 0] + ph[j][0] * ph[j][0]
        A[j, 1] = lam * A[j, 1] + ph[j][0] * ph[j][1]
        A[j, 2] = lam * A[j, 2] + ph[j][1] * ph[j][1]
        A[j, 3] = lam * A[j, 3] + ph[j][0] * y[j]
        A[j, 4] = lam * A[j, 4] + ph[j][1] * y[j]
    rows += 1.0
    es[ES_ROWS] = rows
    es[ES_NIN] += 1.0
    if es[ES_NIN] >= blk:
        for a in range(10):
            for b in range(10):
                sb[a, b] = lam_b * sb[a, b] + zb[a] * zb[b]
            zb[a] = 0.0
        es[ES_NB] = lam_b * es[ES_NB] + 1.0
        es[ES_NIN] = 0.0
        es[ES_WPART] = 0.0
    if rows >= warm and v[0] > 0.0 and v[1] > 0.0:
        # the compensation never removes more than (1 - KEEP) of a regressor's energy (where the
        # noise is most of it the parameter is then poorly determined, not negative-definite);
        # a weak prior (PRIOR_C, PRIOR_K around 0) keeps the 2 x 2 system solvable
        q00 = _keep(A[0, 0], N[0, 0]) / v[0] + _keep(A[1, 0], N[1, 0]) / v[1] + 1.0 / (PRIOR_C * PRIOR_C)
        q01 = (A[0, 1] - N[0, 1]) / v[0] + (A[1, 1] - N[1, 1]) / v[1]
        q11 = _keep(A[0, 2], N[0, 2]) / v[0] + _keep(A[1, 2], N[1, 2]) / v[1] + 1.0 / (PRIOR_K * PRIOR_K)
        b0 = (A[0, 3] - N[0, 3]) / v[0] + (A[1, 3] - N[1, 3]) / v[1]
        b1 = (A[0, 4] - N[0, 4]) / v[0] + (A[1, 4] - N[1, 4]) / v[1]
        if q00 > 0.0 and q11 > 0.0:
            d0 = math.sqrt(q00)
            d1 = math.sqrt(q11)
            rho = q01 / (d0 * d1)
            den = 1.0 - rho * rho
            if den > 1e-12:
                w0 = (b0 / d0 - rho * b1 / d1) / den / d0
                w1 = (b1 / d1 - rho * b0 / d0) / den / d1
                es[ES_W0] = w0
                es[ES_W1] = w1
                es[ES_P00] = kappa / (q00 * den)
                es[ES_P11] = kappa / (q11 * den)
                # d w / d(relative error of the noise moments) = Q^-1 (N w - N_b), all in the
                # normal equations' units (the compensation's own uncertainty, see COMP_REL)
                n00 = N[0, 0] / v[0] + N[1, 0] / v[1]
                n01 = N[0, 1] / v[0] + N[1, 1] / v[1]
                n11 = N[0, 2] / v[0] + N[1, 2] / v[1]
                r0 = n00 * w0 + n01 * w1 - (N[0, 3] / v[0] + N[1, 3] / v[1])
                r1 = n01 * w0 + n11 * w1 - (N[0, 4] / v[0] + N[1, 4] / v[1])
                e0 = abs((r0 / d0 - rho * r1 / d1) / den / d0)
                e1 = abs((r1 / d1 - rho * r0 / d0) / den / d1)
                sh0 = n00 / (A[0, 0] / v[0] + A[1, 0] / v[1])
                es[ES_SH0] = sh0
                es[ES_HAVE] = 1.0
                sd0, sd1 = _reported_sigma(sb, es[ES_NB], es[ES_WALL], es[ES_WPART], w0, w1, v, q00, q01, q11, 1.0,
                                           e0, e1, sh0)
                es[ES_SD0] = sd0
                es[ES_SD1] = sd1


@_jit
def adaptive_grip_loop(x0, c0, t, h, nsub, model_id, P, SC, t_switch, gp, cp0, fz, ap, exc, amp, freq, kern, kd, nks,
                       wins, noise, x_out, c_out, tau_out, a_out, ws):
    """The estimate-aware digital safe grip around the gripper, sample by sample.

    As :func:`microgrip._compiled.digital_safe_grip_loop` (same plant step, same safe-grip law on
    the measured angles), with at each sample, before the law: the reference force and dither gain
    from the current estimate and its bound, the PI gains scheduled on the bound; after it: the
    sample (measured angles, held torque) enters a ring of the longest ``2 M + 1`` samples and, for
    each online estimator e (one per smoothing window ``wins[e]`` s), the row centred M_e samples
    back (its regressors' smoothing ``kern[e, :, :nks[e]]`` (3, 2 M_e + 1): value, rate,
    acceleration) updates its least squares, bias-compensated: the moments the angle noise puts into
    the regressors (``kd[e]``: the kernels' inner products K00, K11, K22, K01, K02, K12; the noise
    variance of each angle from its fourth differences, 70 sigma^2 for white noise) are subtracted
    from the normal equations, so the errors-in-variables attenuation of c (which the derived rates
    carry) is removed to first order. The law uses, at each sample, the estimate of the estimator
    :func:`select_estimator` picks, blended over SELECT_BLEND after a change (column ``A_WIN``: the
    window, s, blended alike). ``exc`` is the dither at full amplitude (tones ``amp`` N m at
    ``freq`` Hz).
    Returns (status, failed interval or -1).
    """
    n = t.shape[0]
    nx = x0.shape[0]
    x = x0.copy()
    cp = cp0.copy()
    ys = np.empty(nx)
    tp = np.zeros((4, 2))
    S = np.zeros((nx, nx + P.shape[1]))
    z, f, fd = c0[0], c0[1], c0[2]
    it = 0
    n_t = t_switch.shape[0]
    n_est = kern.shape[0]
    nkmax = 0
    for e in range(n_est):
        nkmax = max(nkmax, nks[e])
    ring = np.zeros((nkmax, 3))
    _, s2_n, s4_n = deformation_gp_core(0.0, 0.0, gp)
    s = 0.5 * (s2_n + s4_n)
    wf = cp[CP_WF]
    budget = ap[AP_F] * ap[AP_BUDGET]
    lam = ap[AP_LAM]
    alpha = min(1.0, h / ap[AP_TAUE])
    nsig = ap[AP_NSIG]
    # per estimator: normal equations per joint (a00, a01, a11, b0, b1), their noise moments, the
    # residual variance per joint, the batch means (per block the compensated sums (phi_c y, phi_k y,
    # phi_c^2, phi_c phi_k, phi_k^2) of each joint, zb; the sum of their outer products over the
    # complete blocks, sb) and its scalars (ES_*)
    A = np.zeros((n_est, 2, 5))
    N = np.zeros((n_est, 2, 5))
    v = np.zeros((n_est, 2))
    zb = np.zeros((n_est, 10))
    sb = np.zeros((n_est, 10, 10))
    es = np.zeros((n_est, N_ES))
    for e in range(n_est):
        es[e, ES_P00] = math.inf
        es[e, ES_P11] = math.inf
        es[e, ES_SD0] = math.inf
        es[e, ES_SD1] = math.inf
        es[e, ES_FHAT] = math.nan
    nv = np.zeros(2)  # sums of squared fourth differences of the measured angles
    n_d4 = 0
    hist = np.zeros((5, 2))
    warm = float(math.ceil(ap[AP_WARM] / h))
    blk = float(max(1, int(round(ap[AP_BLOCK] / h))))
    lam_b = lam ** blk
    fref, gain = 0.0, 0.0
    tau_prev = 0.0
    e_l = 0.0  # the creep lag's state (rad)
    tl = 0.0  # the creep lag (s)
    u_f = 0.0  # low-passed measured compression, m (> 0 compressed)
    a_u = -math.expm1(-h / (0.25 * ap[AP_UTIME]))
    settle_n = max(1, int(round(ap[AP_SETTLE] / h)))
    n_push = 0  # samples pushed at the cap with a trusted estimate
    u_star = 0.0  # the compression held after the push, m
    f_ff, g_u = 0.0, 0.0  # the compression loop's force (N) and gain (N/m), frozen at the push's end
    sel = -1  # the estimator selected
    est_l = 1  # the long-window estimator last selected
    mix = 0.0  # the law's estimate: (1 - mix) the short-window one's + mix est_l's
    for k in range(n):
        while it + 1 < n_t and t_switch[it + 1] <= t[k]:
            it += 1
        for r in range(nx):
            x_out[k, r] = x[r]
        th2m = x[0] + noise[k, 0]
        th4m = x[1] + noise[k, 1]
        for i in range(4):
            hist[i, 0] = hist[i + 1, 0]
            hist[i, 1] = hist[i + 1, 1]
        hist[4, 0] = th2m
        hist[4, 1] = th4m
        u_m, _, _ = deformation_gp_core(th2m, th4m, gp)
        u_f += a_u * (-u_m - u_f)  # the measured compression (> 0), low-passed
        if k >= 4:
            for j in range(2):
                d4 = hist[4, j] - 4.0 * hist[3, j] + 6.0 * hist[2, j] - 4.0 * hist[1, j] + hist[0, j]
                nv[j] += d4 * d4
            n_d4 += 1
        # --- the law's settings from the selected estimate and its bound --------------------
        sel = select_estimator(es, n_est, sel, ap[AP_SELREL])
        have = sel >= 0
        w0, w1, p00, p11 = 0.0, 0.0, math.inf, math.inf
        sd0, sd1 = math.nan, math.nan
        if have:
            # the law's estimate moves from the short-window one (mix 0) to the selected one (mix 1) at
            # most at 1 / SELECT_BLEND per second (and back): a switch at once steps its box, gains
            # and dither gain (measured: 1.0-1.1 F transients on fast samples)
            mix = min(mix + h / SELECT_BLEND, 1.0) if sel > 0 else max(mix - h / SELECT_BLEND, 0.0)
            if sel > 0:
                est_l = sel
            w0, w1, p00, p11 = es[0, ES_W0], es[0, ES_W1], es[0, ES_P00], es[0, ES_P11]
            sd0, sd1 = es[0, ES_SD0], es[0, ES_SD1]
            if mix >= 1.0:
                w0, w1, p00, p11 = es[est_l, ES_W0], es[est_l, ES_W1], es[est_l, ES_P00], es[est_l, ES_P11]
                sd0, sd1 = es[est_l, ES_SD0], es[est_l, ES_SD1]
            elif mix > 0.0:
                # a blend of the two: its sigma is at most the blend of theirs (whatever their correlation)
                m0 = 1.0 - mix
                w0 = m0 * w0 + mix * es[est_l, ES_W0]
                w1 = m0 * w1 + mix * es[est_l, ES_W1]
                p00 = (m0 * math.sqrt(p00) + mix * math.sqrt(es[est_l, ES_P00])) ** 2
                p11 = (m0 * math.sqrt(p11) + mix * math.sqrt(es[est_l, ES_P11])) ** 2
                sd0 = m0 * sd0 + mix * es[est_l, ES_SD0]
                sd1 = m0 * sd1 + mix * es[est_l, ES_SD1]
            # the box on the (inflated) least-squares sigma: on the reported one (batch means) a
            # creeping sample's k stays too uncertain to be trusted within seconds, the grip stuck at
            # its gentle start (measured: 0.27 F on c/k = 2-5 s samples, not settled at 3 s)
            sk = max(math.sqrt(max(p11, 0.0)), ap[AP_FLOOR] * abs(w1) / nsig)
            sc = max(math.sqrt(max(p00, 0.0)), ap[AP_FLOOR] * abs(w0) / nsig)
            k_hi = min(max(w1, 0.0) + nsig * sk, RIGID)
            c_hi = min(max(w0, 0.0) + nsig * sc, RIGID)
            k_lo = min(max(w1 - nsig * sk, 0.0), k_hi)
            c_lo = min(max(w0 - nsig * sc, 0.0), c_hi)
            converged = w1 > 0.0 and sk <= ap[AP_CONF] * w1
        else:
            k_hi, c_hi, k_lo, c_lo = RIGID, RIGID, 0.0, 0.0
            converged = False
        # the creep lag: only with a trusted estimate; it rises at most at 1 s/s + tl / LAG_RISE (the
        # gains follow it: a schedule slower than the loop), it falls at once
        tl_box = creep_lag(k_lo, k_hi, c_lo, c_hi, ap[AP_WC], ap[AP_LAGMAX], gp, s) if converged else 0.0
        tl = min(tl_box, tl + h * (1.0 + tl / LAG_RISE))
        ki, kp = schedule_gains(k_lo, k_hi, c_lo, c_hi, tl, ap, gp, s)
        d_unit = dither_bound(amp, freq, k_lo, k_hi, c_lo, c_hi, kp, ki, tl, wf, h, gp, s)
        g_target = 1.0 if d_unit <= 0.0 else min(1.0, ap[AP_DSHARE] * budget / d_unit)
        gain = min(g_target, gain + h / ap[AP_DRISE])
        target = budget - gain * d_unit
        if not converged:
            target = min(target, ap[AP_START] * budget)
        elif ap[AP_UGRIP] > 0.0:
            target = min(target, w1 * ap[AP_UGRIP])
        target = max(target, 0.0)
        if ap[AP_SETTLE] > 0.0:
            # push at the cap for the settle time once the estimate is trusted, then hold the
            # compression u* reached (a Kelvin-Voigt sample under a force <= cap reaches no more within
            # that time) by a compression loop, frozen at that moment: force f_ff = k_hat u* (at most
            # the cap) plus g_u (u* - u), g_u = c_hat / AP_UTIME. Its equilibrium
            # u* + (f_ff - k u*) / (k + g_u) is steady (F = k u) whatever the estimate's error or its
            # later drift, the force never exceeds the cap, and on a fast sample it stays at the cap
            if converged and n_push < settle_n:
                n_push += 1
                if n_push == settle_n:
                    u_star = max(u_f, 0.0)
                    f_ff = min(w1 * u_star, target) if w1 > 0.0 else target
                    g_u = max(w0, 0.0) / ap[AP_UTIME]
            if n_push >= settle_n:
                target = min(max(f_ff + g_u * (u_star - u_f), 0.0), target)
        fref = min(target, fref + budget * h / ap[AP_RISE])
        th4_ref = -s4_n * fref / gp[GP_K4]
        cp[CP_KP] = kp
        cp[CP_KI] = ki
        # the creep lag on the loop's error (th4_ref - th4f): passed to the law as its reference
        e_l = e_l + (1.0 if tl < h else -math.expm1(-h / tl)) * (th4_ref - f - e_l)
        tau, z1, f1, fd1, _, raw = discrete_safe_grip(z, f, fd, th2m, th4m, f + e_l, gain * exc[k], cp, gp, fz, h)
        c_out[k, 0] = z
        c_out[k, 1] = f
        c_out[k, 2] = fd
        c_out[k, 3] = raw
        tau_out[k] = tau
        a_out[k, A_TH4REF] = th4_ref
        a_out[k, A_FREF] = -fref
        a_out[k, A_UREF] = -fref / w1 if (have and w1 > 0.0) else math.nan
        a_out[k, A_BOUND] = fref + gain * d_unit
        a_out[k, A_GAIN] = gain
        a_out[k, A_CHAT] = w0 if have else math.nan
        a_out[k, A_KHAT] = w1 if have else math.nan
        a_out[k, A_CSTD] = sd0
        a_out[k, A_KSTD] = sd1
        a_out[k, A_KI] = ki
        a_out[k, A_LAG] = tl
        a_out[k, A_WIN] = ((1.0 - mix) * wins[0] + mix * wins[est_l] if mix > 0.0 else wins[0]) if have else math.nan
        # --- the estimators: this sample into the ring, each one's row M_e samples back -----------
        taubar = tau if k == 0 else 0.5 * (tau_prev + tau)  # what a low-pass sees of the held torque
        tau_prev = tau
        for i in range(nkmax - 1):
            ring[i, 0] = ring[i + 1, 0]
            ring[i, 1] = ring[i + 1, 1]
            ring[i, 2] = ring[i + 1, 2]
        ring[nkmax - 1, 0] = th2m
        ring[nkmax - 1, 1] = th4m
        ring[nkmax - 1, 2] = taubar
        # force_hat at the row's time of the estimator the law used at this sample (NaN before)
        a_out[k, A_FHAT] = math.nan
        v2 = nv[0] / (70.0 * n_d4) if n_d4 > 0 else 0.0
        v4 = nv[1] / (70.0 * n_d4) if n_d4 > 0 else 0.0
        for e in range(n_est):
            if k >= nks[e] - 1:
                es[e, ES_FHAT] = math.nan
                estimator_row(ring, nks[e], kern[e], kd[e], gp, v2, v4, lam, alpha, ap[AP_KAPPA], warm, blk, lam_b,
                              A[e], N[e], v[e], zb[e], sb[e], es[e])
                if e == (0 if mix < 0.5 else est_l):
                    a_out[k, A_FHAT] = es[e, ES_FHAT]
        if k == n - 1:
            break
        st = interval(x, tau, 0.0, k, t, h, nsub, model_id, P, SC, t_switch, it, gp, ys, tp, S, ws)
        if st != 0:
            return st, k
        z, f, fd = z1, f1, fd1
    return 0, -1


@_jit
def _reported_sigma(sb, nb, w_all, w_part, w0, w1, v, q00, q01, q11, kappa, e0, e1, sh0):
    """(sigma_c, sigma_k) of the online estimate: a batch-means sandwich Q^-1 M Q^-1 (M the
    covariance of the blocks' compensated scores, evaluated at the current estimate and weights),
    times ``kappa``, with the compensation's own uncertainty (COMP_REL) added; inf where fewer than
    3 blocks are complete or the compensation is at its floor (the angle noise ~all of the damping
    regressor's energy: c, and k which takes up the viscous force the attenuated c leaves, are then
    not determined)."""
    if nb < 3.0 or not sh0 < 1.0 - KEEP or w_all <= w_part:
        return math.inf, math.inf
    # the score of a block at w: sum_j (a_j - C_j w) / v_j = H z, z = (a0, a1, C00, C01, C11) per joint
    hm = np.zeros((2, 10))
    for j in range(2):
        o = 5 * j
        iv = 1.0 / v[j]
        hm[0, o] = iv
        hm[0, o + 2] = -w0 * iv
        hm[0, o + 3] = -w1 * iv
        hm[1, o + 1] = iv
        hm[1, o + 3] = -w0 * iv
        hm[1, o + 4] = -w1 * iv
    m00 = m01 = m11 = 0.0
    for a in range(10):
        for b in range(10):
            x = sb[a, b]
            m00 += hm[0, a] * x * hm[0, b]
            m01 += hm[0, a] * x * hm[1, b]
            m11 += hm[1, a] * x * hm[1, b]
    # the block in progress (not in sb) and the two degrees of freedom the estimate takes
    scale = kappa * w_all / (w_all - w_part) * nb / (nb - 2.0)
    d0, d1 = math.sqrt(q00), math.sqrt(q11)
    rho = q01 / (d0 * d1)
    den = 1.0 - rho * rho
    i00, i01, i11 = 1.0 / (q00 * den), -rho / (d0 * d1 * den), 1.0 / (q11 * den)
    p00 = scale * (i00 * i00 * m00 + 2.0 * i00 * i01 * m01 + i01 * i01 * m11)
    p11 = scale * (i01 * i01 * m00 + 2.0 * i01 * i11 * m01 + i11 * i11 * m11)
    return math.hypot(math.sqrt(max(p00, 0.0)), COMP_REL * e0), math.hypot(math.sqrt(max(p11, 0.0)), COMP_REL * e1)


@_jit
def schedule_gains(k_lo, k_hi, c_lo, c_hi, tl, ap, gp, s):
    """(ki, kp) of the th4 loop for the box and the creep lag tl (s): |L(j wc)| = 1 at the corner of
    the largest plant gain (the viscous corners: where wc c > k a stiffer sample has the lower
    gain), the lag's |1 + j wc tl| included."""
    wc = ap[AP_WC]
    mag = math.hypot(1.0, wc * tl)  # |1 + j wc tl|: what the lag takes off |L(j wc)|
    g_wc = max(plant_gain_at(wc, k_hi, c_hi, gp, s), plant_gain_at(wc, k_lo, c_hi, gp, s),
               plant_gain_at(wc, k_hi, c_lo, gp, s), plant_gain_at(wc, k_lo, c_lo, gp, s))
    ki_rigid = wc / plant_gain_rigid(wc, gp, s)
    ki = min(max(wc * mag / g_wc, max(ap[AP_KIMIN], ki_rigid * mag)), ap[AP_KIMAX])
    return ki, ap[AP_KPR] * ki


@_jit
def creep_lag(k_lo, k_hi, c_lo, c_hi, wc, lag_max, gp, s):
    """The th4 loop's creep lag tl (s): a controller pole 1 / (1 + s tl) that cancels, from below,
    the plant's zero at -k / c (tau2 -> th4 ~ G0 (1 + s T) / (1 + s tau_p), T = c / k, tau_p = c q /
    (1 + k q), q = s^2 (1 / k2 + 1 / k4)), so that the loop is an integrator's scheduled on the DC
    gain instead of |L| ~ 1 from 1 / T to the crossover (where th4 approaches its reference with
    time constant ~T). At most the box's shortest T (a lag shorter than the plant's lead time
    leaves phase lead and a slow doublet of residue ~(T - tl) / (wc T^2) only), at most ``lag_max``, and short enough
    that the plant's pole at the box's longest tau_p leaves a net phase of at least -CREEP_PHASE
    at the crossover wc at every corner (a stiff viscous sample puts tau_p near 1 / wc)."""
    if k_hi <= 0.0 or c_lo <= 0.0:
        return 0.0
    q = s * s * (1.0 / gp[GP_K2] + 1.0 / gp[GP_K4])
    t_lo = c_lo / k_hi
    tp_hi = c_hi * q / (1.0 + k_lo * q)
    room = math.atan(wc * t_lo) - math.atan(wc * tp_hi) + CREEP_PHASE
    if room <= 0.0:
        return 0.0
    tl = math.tan(min(room, 0.5 * math.pi - 1e-6)) / wc
    return min(tl, t_lo, lag_max)


@_jit
def plant_gain_at(w, k, c, gp, s):
    """|th4 / tau2| of the open loop at w (rad/s): what the PI's gains are scheduled on."""
    _, g4 = _open_loop(w, k, c, gp, s)
    return abs(g4)


@_jit
def plant_gain_rigid(w, gp, s):
    """|th4 / tau2| at w with a rigid sample: the largest the plant's gain can be."""
    return plant_gain_at(w, RIGID, RIGID, gp, s)
