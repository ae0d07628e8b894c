"""Hunt-Crossley contact (k, b, n) by a log-linearised recursive least squares (``hc-rls``).

Haddadi & Hashtrudi-Zaad (IEEE T-RO 2012) identify Hunt-Crossley contact in one stage: with the
compression delta = -u > 0 and its rate delta_dot = -u_dot, the magnitude of the contact force
``|F| = delta^n (k + b delta_dot)`` gives::

    ln|F| = ln k + n ln delta + ln(1 + beta delta_dot),   beta = b / k,

and, with ``ln(1 + x) ~ x``, a regression linear in ``(ln k, n, beta)``, solved by RLS. The rows
come from the record as for the Kelvin-Voigt estimators (:mod:`microgrip.regressors`, one
Savitzky-Golay filter on every term), divided by the lever arms (``rows = 'force'``): each row of
joint 2 gives the sample's force ``F = y2 / s4`` (N) with ``u`` and ``u_dot`` on the same smoothed
angles.

What this estimator adds to the paper's recursion (measured in ``benchmarks/bench_hc_rls.py``):

* **Exact ln(1 + x).** On the recognition benchmark's classes ``|beta delta_dot|`` reaches 10-20:
  the viscous term dominates at the excitation frequencies and the first-order expansion is no
  approximation at all. ``linearisation='current'`` (default) linearises ``ln(1 + beta
  delta_dot)`` about the current estimate ``beta_hat`` instead of 0 (a recursive Gauss-Newton
  step: regressor ``delta_dot / (1 + beta_hat delta_dot)``, target corrected by
  ``ln(1 + x_hat) - x_hat / (1 + x_hat)``): exact at convergence, the paper's at ``beta_hat = 0``
  (``linearisation='haddadi'``, the paper's method, kept for comparison).
* **Weights.** The log changes the noise: ``ln(F + eps) - ln F ~ eps / F``, so rows with a small
  force are far noisier. ``weighting='force'`` (default) weights each row by ``F_hat^2 /
  sigma_F^2`` (the force predicted by the current estimate: the weights do not correlate with
  the row's noise), which makes the weighted log residual ``~ eps / sigma_F``: to first order
  the least squares of the force itself. ``'none'`` is the paper's unweighted fit.
* **Log bias.** ``E[ln|F + eps|] = ln|F| - sigma_F^2 / (2 F^2) + O(sigma^4 / F^4)``: the target is
  ``ln|F| + sigma_F^2 / (2 F^2)``.
* **Which rows.** A row is used when the force is well above its noise and the contact holds over
  the whole smoothing window: ``delta > 0`` and ``-F > snr_min * sigma_F`` at every row within
  the filter's margin either side (the estimator decides with that delay, ``margin`` rows,
  2.7 ms at 10 kHz by default). The window test matters more than the noise: Hunt-Crossley's
  force is clipped at zero (contact lost, or the damping term would pull), the smoothed force
  around such a kink is not the model evaluated at the smoothed states (off by ~50 sigma_F at a
  5 ms window on the ``fat`` class in open loop, exact data), and no threshold on the row alone
  removes it. ``sigma_F`` is derived from the calibrated angle noise, not tuned: the white noise
  of the angle of the row's jaw (``Calibration.sigma_theta``) through the filter's kernels of
  ``I th_ddot + c_j th_dot + k_j th`` (the row's left side), divided by the lever arm at the
  neutral configuration (``sigma_force=`` overrides it). ``snr_min = 5`` (default) keeps the log's
  noise sd <= 0.2, where its second-order expansion (the bias correction above) is good to 0.3 %,
  and a zero crossing of the noisy force has probability ~3e-7. Rows with
  ``1 + beta_hat delta_dot <= 0`` (the current estimate predicts no force) are skipped too.
* **Shorter window.** The estimator declares a 2 ms Savitzky-Golay window (``window_s``; the
  runner uses it unless given another): the smoothed-force mismatch grows with the window
  (nonlinear in the states), while its noise grows as it shrinks.

The recursion is in information form, exact for ``lam = 1`` (constant tissue; a change is caught
by ``estimate --detect-changes``, which re-opens it): ``R = R0 + sum w h h^T``, ``r = R0 theta0 +
sum w h z``, ``theta = R^-1 r`` (3 x 3, scaled parameters ``(ln(k delta_ref^n), n, beta v_ref)``
with ``delta_ref = 1 um``, ``v_ref = 1 mm/s``, an exact reparametrisation that keeps the columns of
order one). :mod:`estimators.rls` has the U-D form for two parameters; it is not reused here
because its kernels are written for 2 x 2. The honest covariance is the same as ``rls``'s for
``lam = 1``: the sandwich ``P (R0 + S(theta)) P``, ``S`` the Newey-West (Bartlett, bandwidth
:func:`~estimators.rls.default_bandwidth` of the declared window) sum of the weighted scores at the
current estimate (its residual variance estimated, the filter's correlation included), mapped
to ``(k, b, n)`` by the delta method. It does not cover a bias: errors in variables (delta and
delta_dot are derived from noisy angles) and the model mismatch of the smoothed force that the
row test leaves; ``benchmarks/bench_hc_rls.py`` measures both.

The residual (what change detection watches) is the a priori force residual of the newest row,
``F - F_hat`` (N; ``F_hat`` the Hunt-Crossley force at the current estimate, 0 out of contact),
for every row whether used or not.
"""

from __future__ import annotations

import math
from typing import ClassVar, Literal

import numpy as np

from microgrip._numba_cache import cached_jit
from microgrip.errors import SettingError
from microgrip.kinematics import chain
from microgrip.regressors import JOINTS, Differentiator, joint_rows
from microgrip.tissue import HuntCrossley
from microgrip.validation import choice, integer, number, show

from .base import BatchResult, Context, RegressionEstimator, register
from .rls import batch_arrays, regression_arrays

__all__ = ["HuntCrossleyRLS", "force_noise", "log_rows", "DELTA_REF", "V_REF"]

#: Reference compression of the scaled intercept ln(k delta_ref^n), m (conditioning only).
DELTA_REF = 1e-6
#: Reference compression rate of the scaled beta v_ref, m/s (conditioning only).
V_REF = 1e-3
_P = 3
#: Accumulators of the Newey-West sums at the estimate: T_bb (p^2), T_bM (p^3), T_MM (p^4).
_QNW = _P * _P + _P ** 3 + _P ** 4
#: Smallest eigenvalue ratio of the equilibrated information for which its inverse is reported
#: (below it the data so far leave a direction undetermined to rounding: infinite variances).
_COND = 1e-13


def force_noise(sigma_theta: tuple[float, float], dt: float, gripper, differentiator: Differentiator,
                joints: str) -> np.ndarray:
    """Std (N) of the white-angle-noise part of each row's force ``F = y_j / arm_j``.

    Joint j's left side ``I th_ddot + c th_dot + k th`` of its own jaw's angle, through the
    differentiator's interior kernels (smoothing, then the 5-point stencils), times the angle
    noise std, divided by the lever arm at the neutral configuration (``s2``, ``s4`` at
    ``theta = 0``; the angles are ~1e-3 rad, so good to ~1e-3).

    Parameters
    ----------
    sigma_theta : (float, float)
        White noise std of theta2 and theta4, rad.
    dt : float
        Sample period, s.
    gripper : GripperParams
        The constants believed.
    differentiator : Differentiator
        The filter the rows are built with.
    joints : {'1', '2', 'both'}

    Returns
    -------
    numpy.ndarray
        Shape (m,), N.
    """
    ks, k1, k2 = differentiator.centre_kernels(dt)
    pad = np.concatenate([[0.0, 0.0], ks, [0.0, 0.0]])
    ch = chain(np.array([0.0]), np.array([0.0]), gripper)
    arms = (abs(float(ch.s2[0])), abs(float(ch.s4[0])))
    consts = ((gripper.I2, gripper.c2, gripper.k2), (gripper.I4, gripper.c4, gripper.k4))
    out = []
    for j in joint_rows(joints):
        inertia, damping, stiffness = consts[j]
        h = inertia * np.convolve(ks, k2) + damping * np.convolve(ks, k1) + stiffness * pad
        out.append(float(sigma_theta[j]) * float(np.sqrt(np.sum(h * h))) / arms[j])
    return np.array(out)


@cached_jit()
def _hc_force(theta, delta, ddot):
    """|F| predicted by the scaled parameters ``theta`` (0 out of contact or when it would pull)."""
    if not delta > 0.0:
        return 0.0
    one = 1.0 + theta[2] * ddot / V_REF
    if not one > 0.0:
        return 0.0
    return math.exp(theta[0] + theta[1] * math.log(delta / DELTA_REF)) * one


@cached_jit()
def _solve3(R, r, out):
    """``out = R^-1 r`` for SPD 3x3 ``R`` by Cholesky; False (out untouched) if not SPD."""
    l00 = R[0, 0]
    if not l00 > 0.0:
        return False
    l00 = math.sqrt(l00)
    l10 = R[1, 0] / l00
    l20 = R[2, 0] / l00
    a = R[1, 1] - l10 * l10
    if not a > 0.0:
        return False
    l11 = math.sqrt(a)
    l21 = (R[2, 1] - l20 * l10) / l11
    a = R[2, 2] - l20 * l20 - l21 * l21
    if not a > 0.0:
        return False
    l22 = math.sqrt(a)
    y0 = r[0] / l00
    y1 = (r[1] - l10 * y0) / l11
    y2 = (r[2] - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    out[0] = x0
    out[1] = x1
    out[2] = x2
    return True


@cached_jit()
def _qnw_push(acc, ring, meta, kw, b, M):
    """Add one sample's score ``g(theta) = b - M theta`` to the Newey-West sums (the p-dimensional
    form of :func:`estimators.rls.qnw_push`): ``T_bb``, ``T_bM``, ``T_MM`` with Bartlett weights."""
    p = b.shape[0]
    L = ring.shape[0]
    B = np.zeros(p)
    V = np.zeros((p, p))
    head = meta[0]
    for lag in range(1, meta[1] + 1):
        idx = head - lag
        if idx < 0:
            idx += L
        w = kw[lag - 1]
        for a in range(p):
            B[a] += w * ring[idx, a]
            for c in range(p):
                V[a, c] += w * ring[idx, p + p * a + c]
    o1 = p * p
    o2 = o1 + p * p * p
    for a in range(p):
        for c in range(p):
            acc[p * a + c] += b[a] * b[c] + b[a] * B[c] + B[a] * b[c]
            for d in range(p):
                acc[o1 + p * p * a + p * c + d] += b[a] * M[c, d] + b[a] * V[c, d] + B[a] * M[c, d]
                for e in range(p):
                    acc[o2 + p * p * p * a + p * p * d + p * c + e] += (M[a, d] * M[c, e] + M[a, d] * V[c, e]
                                                                         + V[a, d] * M[c, e])
    if L > 0:
        for a in range(p):
            ring[head, a] = b[a]
            for c in range(p):
                ring[head, p + p * a + c] = M[a, c]
        meta[0] = head + 1 if head + 1 < L else 0
        if meta[1] < L:
            meta[1] += 1


@cached_jit()
def _qnw_meat(acc, theta, S):
    """``S(theta) = sum_ij k_ij (b_i - M_i theta)(b_j - M_j theta)^T`` from :func:`_qnw_push`'s sums."""
    p = theta.shape[0]
    o1 = p * p
    o2 = o1 + p * p * p
    for a in range(p):
        for c in range(p):
            v = acc[p * a + c]
            for d in range(p):
                v -= (acc[o1 + p * p * a + p * c + d] + acc[o1 + p * p * c + p * a + d]) * theta[d]
                for e in range(p):
                    v += acc[o2 + p * p * p * a + p * p * d + p * c + e] * theta[d] * theta[e]
            S[a, c] = v
    for a in range(p):  # symmetric and PSD in exact arithmetic; rounding may not be
        if S[a, a] < 0.0:
            S[a, a] = 0.0
        for c in range(a):
            v = 0.5 * (S[a, c] + S[c, a])
            S[a, c] = v
            S[c, a] = v


@cached_jit()
def _si_covariance(theta, R, R0, acc, honest, out):
    """Covariance of (k, b, n) (SI): the delta method applied to the scaled ``P (R0 + S) P``
    (honest) or to ``P = R^-1``."""
    # equilibrated inverse: R's diagonal spans the prior's 1/p0 to the data's (F / sigma_F)^2 n
    d = np.empty(_P)
    for a in range(_P):
        d[a] = 1.0 / math.sqrt(R[a, a]) if R[a, a] > 0.0 else 0.0
    Rn = R * np.outer(d, d)
    lam, vec = np.linalg.eigh(Rn)
    if not (lam[0] > _COND * lam[_P - 1] and np.all(np.isfinite(lam))):
        # the rows so far leave a direction unresolved below rounding: unknown (not the
        # clamped, over-confident inverse)
        for a in range(_P):
            for c in range(_P):
                out[a, c] = math.inf if a == c else 0.0
        return
    P = (vec / lam) @ vec.T * np.outer(d, d)
    if honest:
        S = np.empty((_P, _P))
        _qnw_meat(acc, theta, S)
        # PSD in exact arithmetic; on (near) exact data the sums cancel to rounding: clip the
        # negative eigenvalues (in R's equilibrated coordinates, where the scales are alike)
        ls, vs = np.linalg.eigh(S * np.outer(d, d))
        ls = np.maximum(ls, 0.0)
        S = (vs * ls) @ vs.T / np.outer(d, d)
        C = P @ (R0 + S) @ P
    else:
        C = P
    C = 0.5 * (C + C.T)
    ln_ref = math.log(DELTA_REF)
    k = math.exp(theta[0] - theta[1] * ln_ref)
    b = theta[2] / V_REF * k
    J = np.zeros((_P, _P))
    J[0, 0] = k
    J[0, 1] = -k * ln_ref
    J[1, 0] = b
    J[1, 1] = -b * ln_ref
    J[1, 2] = k / V_REF
    J[2, 1] = 1.0
    V = J @ C @ J.T
    for a in range(_P):
        for c in range(_P):
            out[a, c] = 0.5 * (V[a, c] + V[c, a])


@cached_jit()
def hc_kernel(F, U, UD, sigma, snr_min, current, weighted, growth, start, theta, R, r, R0, count, buf, bmeta, acc, ring,
              rmeta, kw, honest, W, P, E, used_out):
    """Run the recursion over the force rows ``F`` (n, m) N, ``U`` (n, m) m, ``UD`` (n, m) m/s.

    ``buf`` (2 M + 1, m, 3) holds the last rows (F, delta, delta_dot), ``bmeta`` (head, count):
    the row M back is absorbed when every row in the buffer passes the contact and noise test
    (module docstring). ``theta`` (3,), ``R`` (3, 3), ``r`` (3,) the scaled state, ``R0`` the prior
    information. Writes the SI history (k, b, n) into ``W`` (n, 3), ``P`` (n, 3, 3), the a priori
    force residual into ``E`` (n, m) and the number of rows absorbed at each sample into
    ``used_out`` (n,).
    """
    n, m = F.shape
    nb = buf.shape[0]
    mid = nb // 2
    b = np.zeros(_P)
    Mi = np.zeros((_P, _P))
    h = np.zeros(_P)
    lin = np.zeros(_P)
    ln_ref = math.log(DELTA_REF)
    for i in range(n):
        for j in range(m):
            delta = -U[i, j]
            ddot = -UD[i, j]
            E[i, j] = F[i, j] + _hc_force(theta, delta, ddot)  # F is negative in compression
            head = bmeta[0]
            buf[head, j, 0] = F[i, j]
            buf[head, j, 1] = delta
            buf[head, j, 2] = ddot
        bmeta[0] = bmeta[0] + 1 if bmeta[0] + 1 < nb else 0
        if bmeta[1] < nb:
            bmeta[1] += 1
        for a in range(_P):
            b[a] = 0.0
            for c in range(_P):
                Mi[a, c] = 0.0
        used = 0
        if bmeta[1] == nb:
            c_idx = bmeta[0] + mid  # oldest is at bmeta[0]; the centre is mid rows later
            if c_idx >= nb:
                c_idx -= nb
            for j in range(m):
                ok = True
                for q in range(nb):
                    if not (buf[q, j, 1] > 0.0 and -buf[q, j, 0] > snr_min * sigma[j]):
                        ok = False
                        break
                if not ok:
                    continue
                fm = -buf[c_idx, j, 0]
                delta = buf[c_idx, j, 1]
                ddot = buf[c_idx, j, 2] / V_REF
                # the linearisation point: the estimate within the model's limits (b >= 0, n in
                # [1, 2.5]), once the rows so far resolve it (before: Haddadi's, x_hat = 0)
                lin[0] = theta[0]
                lin[1] = min(max(theta[1], 1.0), 2.5)
                lin[2] = max(theta[2], 0.0)
                ready = current and count[0] >= start
                x_hat = lin[2] * ddot if ready else 0.0
                one = 1.0 + x_hat
                if not one > 0.0:
                    continue
                z = math.log(fm) + 0.5 * (sigma[j] / fm) ** 2
                z -= math.log(one) - x_hat / one
                h[0] = 1.0
                h[1] = math.log(delta / DELTA_REF)
                h[2] = ddot / one
                fh = _hc_force(lin, delta, buf[c_idx, j, 2]) if ready else fm
                if not (fh > 0.0 and math.isfinite(fh)) or not weighted:
                    fh = fm if weighted else sigma[j]
                count[0] += 1.0
                w = (fh / sigma[j]) ** 2 * count[0] ** growth
                for a in range(_P):
                    b[a] += w * h[a] * z
                    for c in range(_P):
                        Mi[a, c] += w * h[a] * h[c]
                used += 1
        if used:
            for a in range(_P):
                r[a] += b[a]
                for c in range(_P):
                    R[a, c] += Mi[a, c]
            _solve3(R, r, theta)
        used_out[i] = used
        if honest:
            _qnw_push(acc, ring, rmeta, kw, b, Mi)
        k = math.exp(theta[0] - theta[1] * ln_ref)
        W[i, 0] = k
        W[i, 1] = theta[2] / V_REF * k
        W[i, 2] = theta[1]
        _si_covariance(theta, R, R0, acc, honest, P[i])


def _scaled(k: float, b: float, n: float) -> np.ndarray:
    """(k, b, n) in SI -> the scaled parameters (ln(k delta_ref^n), n, (b / k) v_ref)."""
    return np.array([math.log(k) + n * math.log(DELTA_REF), n, b / k * V_REF])


def log_rows(F, U, UD, sigma, snr_min: float, margin: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows :class:`HuntCrossleyRLS` absorbs with ``linearisation='haddadi'`` and
    ``weighting='none'`` (fixed, independent of the estimate), for a batch cross-check.

    Parameters
    ----------
    F, U, UD : numpy.ndarray
        Shape (n, m): force (N), deformation (m), its rate (m/s), as ``update`` receives them.
    sigma : array_like
        (m,) force noise std, N.
    snr_min : float
        The row test's threshold (times sigma).
    margin : int
        Rows either side that must pass the test too.

    Returns
    -------
    (z, H, row) : tuple of numpy.ndarray
        Targets (q,), scaled regressors (q, 3) and the sample index each row is absorbed at (q,).
    """
    F, U, UD = (np.asarray(a, float) for a in (F, U, UD))
    sigma = np.asarray(sigma, float)
    n, m = F.shape
    good = (-U > 0) & (-F > snr_min * sigma[None, :])
    zs, hs, at = [], [], []
    for i in range(margin, n - margin):
        for j in range(m):
            if good[i - margin:i + margin + 1, j].all():
                fm = -F[i, j]
                zs.append(math.log(fm) + 0.5 * (sigma[j] / fm) ** 2)
                hs.append((1.0, math.log(-U[i, j] / DELTA_REF), -UD[i, j] / V_REF))
                at.append(i + margin)
    return np.array(zs), np.array(hs).reshape(-1, 3), np.array(at, dtype=int)


@register("hc-rls")
class HuntCrossleyRLS(RegressionEstimator):
    """Hunt-Crossley (k, b, n) by log-linearised RLS on the force rows (see the module docstring).

    Parameters
    ----------
    joints : {'2', '1', 'both'}
        The rows used: joint 2's (default; jaw 4, the sensor, is ~20 times less noisy per unit
        force), joint 1's or both, each with its own force noise.
    linearisation : {'current', 'haddadi'}
        Expand ``ln(1 + beta delta_dot)`` about the current estimate (default: exact at
        convergence) or about 0 (the paper's ``ln(1 + x) ~ x``).
    weighting : {'force', 'none'}
        Weight rows by ``F_hat^2 / sigma_F^2`` (default: the log's noise made uniform) or not (the paper's).
    snr_min : float
        A row is used when ``-F > snr_min sigma_F`` (and ``delta > 0``) at every row within the
        filter's margin either side. Default 5 (module docstring), >= 1.
    window_s : float
        The Savitzky-Golay window this estimator's rows are built with (s; default 2 ms; the
        runner's ``differentiator=`` overrides it, then give ``sigma_force`` and ``bandwidth``
        to match).
    sigma_force : float or (float, ...), optional
        Force noise std of each joint's rows, N; by default from the calibrated angle noise
        (:func:`force_noise`).
    p0 : float
        Prior variance of the scaled parameters (ln(k delta_ref^n), n, beta v_ref) about ``w0``;
        vague by default (1e6).
    w0 : (float, float, float)
        Initial (k N/m^n, b N s/m^(n+1), n); b = 0 starts the linearisation at Haddadi's point.
    covariance : {'hac', 'p'}
        'hac' (default): the sandwich with Newey-West noise (module docstring); 'p': the
        recursion's ``R^-1`` mapped by the delta method (unit weighted-residual variance).
    bandwidth : int, optional
        Newey-West bandwidth, samples; :func:`~estimators.rls.default_bandwidth`-style for
        ``window_s`` by default (twice its window plus the stencil).
    """

    rows: ClassVar[str] = "force"

    def __init__(self, *, joints: Literal["1", "2", "both"] = "2",
                 linearisation: Literal["current", "haddadi"] = "current",
                 weighting: Literal["force", "none"] = "force", snr_min: float = 5.0, window_s: float = 0.002,
                 sigma_force: float | tuple[float, ...] | None = None, p0: float = 1e6,
                 w0: tuple[float, float, float] = (1.0, 0.0, 1.5), growth: float = 2.0, start: int = 200,
                 covariance: Literal["hac", "p"] = "hac", bandwidth: int | None = None) -> None:
        o = "HuntCrossleyRLS"
        choice(f"{o}.joints", joints, JOINTS)
        choice(f"{o}.linearisation", linearisation, ("current", "haddadi"))
        choice(f"{o}.weighting", weighting, ("force", "none"))
        choice(f"{o}.covariance", covariance, ("hac", "p"))
        snr_min = number(f"{o}.snr_min", snr_min, lo=1.0, hi=1e6)
        Differentiator(window_s=number(f"{o}.window_s", window_s, positive=True, hi=1.0, unit="s"))
        if sigma_force is not None:
            vals = tuple(sigma_force) if isinstance(sigma_force, (tuple, list)) else (sigma_force,)
            if len(vals) not in (1, len(joint_rows(joints))):
                raise SettingError(f"{o}.sigma_force needs one value or one per joint row "
                                  f"({len(joint_rows(joints))} for joints={joints!r}), got {show(sigma_force)}")
            sigma_force = tuple(number(f"{o}.sigma_force", v, positive=True, unit="N") for v in vals)
        p0 = number(f"{o}.p0", p0, positive=True, hi=1e200)
        try:
            vals = tuple(w0)
        except TypeError:
            raise SettingError(f"{o}.w0 must be (k N/m^n, b N s/m^(n+1), n), got {show(w0)}") from None
        if len(vals) != 3:
            raise SettingError(f"{o}.w0 must be (k N/m^n, b N s/m^(n+1), n), got {show(w0)}")
        k0 = number(f"{o}.w0 k", vals[0], positive=True, unit="N/m^n")
        b0 = number(f"{o}.w0 b", vals[1], nonneg=True, unit="N s/m^(n+1)")
        n0 = number(f"{o}.w0 n", vals[2], lo=1.0, hi=2.5)
        growth = number(f"{o}.growth", growth, nonneg=True, hi=8.0)
        start = integer(f"{o}.start", start, lo=0, hi=10_000_000)
        if bandwidth is not None:
            bandwidth = integer(f"{o}.bandwidth", bandwidth, lo=0, hi=100_000)
        self._settings = {"joints": joints, "linearisation": linearisation, "weighting": weighting,
                          "snr_min": snr_min, "window_s": float(window_s), "sigma_force": sigma_force, "p0": p0,
                          "w0": (k0, b0, n0), "growth": growth, "start": start, "covariance": covariance,
                          "bandwidth": bandwidth}
        self._theta: np.ndarray | None = None

    @property
    def param_names(self) -> tuple[str, ...]:
        return HuntCrossley.param_names

    @property
    def joints(self) -> str:
        return self._settings["joints"]

    @property
    def differentiator(self) -> Differentiator:
        """The declared 2 ms (``window_s``) cubic Savitzky-Golay filter."""
        return Differentiator(window_s=self._settings["window_s"])

    @property
    def _m(self) -> int:
        return len(joint_rows(self.joints))

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise SettingError(f"HuntCrossleyRLS.reset needs an estimators.Context, got {show(context)}")
        s = self._settings
        diff = self.differentiator
        if s["sigma_force"] is not None:
            sig = np.broadcast_to(np.asarray(s["sigma_force"], float), (self._m,)).copy()
        else:
            cal = context.need_calibration("HuntCrossleyRLS", "sigma_force")
            sig = force_noise(cal.sigma_theta, context.dt, context.gripper, diff, self.joints)
        # exact data (noise 0): a floor far below any force (~1e-12 N and up) keeps the weights,
        # and the products of two of them in the Newey-West sums, finite
        self._sigma = np.maximum(sig, 1e-30)
        self._margin = diff.margin(context.dt)
        self._theta = _scaled(*s["w0"])
        self._R0 = np.eye(_P) / s["p0"]
        L = 2 * diff.window_samples(context.dt) + 5 if s["bandwidth"] is None else s["bandwidth"]
        self._L = int(L)
        self._buf = np.zeros((2 * self._margin + 1, self._m, 3))
        self._bmeta = np.zeros(2, dtype=np.int64)
        self._restart()
        self._residual = np.full(self._m, np.nan)
        self._rows_used = 0

    def _restart(self) -> None:
        """Prior information about the current estimate; empty Newey-West sums."""
        self._R = self._R0.copy()
        self._r = self._R0 @ self._theta
        self._count = np.zeros(1)
        self._acc = np.zeros(_QNW)
        self._ring = np.zeros((self._L, _P + _P * _P))
        self._rmeta = np.zeros(2, dtype=np.int64)
        self._kw = 1.0 - np.arange(1, self._L + 1) / (self._L + 1.0)

    def _need_state(self) -> None:
        if self._theta is None:
            raise SettingError("HuntCrossleyRLS: call reset(context) before using the estimator")

    def reopen(self) -> None:
        """Re-open to the prior (``p0``) about the current estimate, keeping the row buffer: from
        here on a fresh recursion started at the current estimate (after a detected change)."""
        self._need_state()
        self._restart()

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, _P))
        P = np.empty((n, _P, _P))
        E = np.empty((n, m))
        used = np.zeros(n, dtype=np.int64)
        s = self._settings
        hc_kernel(Y, np.ascontiguousarray(Phi[:, :, 1]), np.ascontiguousarray(Phi[:, :, 0]), self._sigma,
                  s["snr_min"], s["linearisation"] == "current", s["weighting"] == "force", s["growth"], s["start"],
                  self._theta, self._R, self._r, self._R0, self._count, self._buf, self._bmeta, self._acc, self._ring,
                  self._rmeta, self._kw, s["covariance"] == "hac", W, P, E, used)
        if n:
            self._residual = E[-1].copy()
        self._rows_used += int(used.sum())
        return BatchResult(W, P, E)

    def update(self, y, phi) -> None:
        """Absorb one force row: ``y`` (m,) the force F (N), ``phi`` (m, 2) = (u_dot m/s, u m)."""
        self._need_state()
        Y, Phi = regression_arrays(type(self).__name__, y, phi, self._m)
        self._run(Y, Phi)

    def run_batch(self, Y, Phi) -> BatchResult:
        """Absorb force rows ``Y`` (n, m) N and ``Phi`` (n, m, 2) = (u_dot, u) at compiled speed;
        identical to looping :meth:`update`. Returns (k, b, n), their covariance and the a priori
        force residuals (N) after each sample."""
        self._need_state()
        Y, Phi = batch_arrays(type(self).__name__, Y, Phi, self._m, self.joints)
        return self._run(Y, Phi)

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        t = self._theta
        k = math.exp(t[0] - t[1] * math.log(DELTA_REF))
        return np.array([k, t[2] / V_REF * k, t[1]])

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        out = np.empty((_P, _P))
        _si_covariance(self._theta, self._R, self._R0, self._acc, self._settings["covariance"] == "hac", out)
        return out

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()

    @property
    def rows_used(self) -> int:
        """Rows absorbed since :meth:`reset` (those that passed the contact and noise test)."""
        self._need_state()
        return self._rows_used
