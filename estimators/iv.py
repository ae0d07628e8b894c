"""Recursive least squares without the errors-in-variables bias: ``iv`` (:class:`InstrumentalVariableRLS`).

The regressors of paper eqs (7)-(8) are *derived* from the noisy angles: the deformation rate u'
and the deformation u in phi carry the differentiated angle noise, and y carries the same noise
through the jaw's inertia, damping and stiffness. Least squares on such data is biased (errors
in variables): ``E[phi phi^T]`` is inflated by the noise covariance ``N`` of phi, and
``E[phi y]`` by its cross-covariance ``n`` with y, so::

    w_LS -> (A + N)^-1 (A w + n)            (A = sum of the noise-free phi phi^T)

which attenuates c towards 0 by about ``N_cc / A_cc``. Measured (``python benchmarks/bench_iv.py
20``: 4 s, 10 kHz, 40 dB, angles only, 20 seeds; bias = mean error over the seeds in units of the
record's output-error CRLB, t its t-statistic): plain ``rls`` is -372 CRLB on c of a viscous
sample (c = 3e-3 N s/m, 5 % low, t = -149; its honest sigma covers 0 of 20 seeds), -2.6 (t = -6)
on an elastic one (c = 3e-5), -3.1 (t = -5) under the digital safe grip (paper case 1).

Two remedies, both recursive, both in information form (the 2x2 normal equations accumulated
and solved at every sample: exact, O(1) per sample, the batch path runs the same kernel):

``method='bc'`` (default): bias-compensated least squares (Stoica & Söderström's BCLS). The noise
    moments are known: the angle noise is white with the calibrated ``sigma_theta``
    (:class:`~microgrip.calibrate.Calibration`, model-free), and every term of the regression
    is a known linear filter of it (the Savitzky-Golay smoothing ``g0`` and its stencil
    derivatives ``g1``, ``g2``, :class:`~microgrip.regressors.Differentiator`), through the
    kinematics at the operating point (``s2``, ``s4``; first order in the noise). Per sample and
    row, with ``G_ab = <g_a, g_b>`` (``G_01 = G_12 = 0`` by symmetry), ``S_u = s2^2 sigma2^2 +
    s4^2 sigma4^2``::

        N = s^2 diag(S_u G11, S_u G00)                       s = s2 (joint 1), s4 (joint 2)
        n_joint1 = -s2 (s2 c2 sigma2^2 G11, s2 sigma2^2 (I2 G02 + k2 G00))
        n_joint2 =  s4 (-s4 c4 sigma4^2 G11, -s4 sigma4^2 (I4 G02 + k4 G00))

    and ``w = (sum phi phi^T - N_t)^-1 (sum phi y - n_t)`` (with the prior ``P0^-1 = I / p0``).
    This is the instrument-free limit of IV: it subtracts the noise's contribution instead of
    decorrelating it, so it keeps the variance of least squares (the same sigma as ``rls`` in
    the benchmark) and removes the open-loop bias: c -3.3 CRLB on the viscous sample (t = -1.2,
    not significant), +0.5 (t = 1.2) on the elastic one. Under the digital safe grip it
    over-corrects, +1.6 CRLB (t = 2.7, against rls's -3.1): the loop feeds past noise into the
    true regressor, a correlation the moments do not model. It is the default because it halves
    the closed-loop bias and removes the open-loop one at no cost in variance.
``method='delayed'``: instrumental variables with the regressor ``delay`` samples earlier as
    instrument, ``w = (sum zeta phi^T)^-1 sum zeta y``, ``zeta_t = phi_t-delay``. The noise of
    the regression at t reaches back and forth by half the filter's support; an instrument
    older than the whole support is uncorrelated with it, and correlated with phi through the
    (slow) excitation. It needs no noise level, and it stays consistent in a closed loop (a
    causal controller makes the true regressor depend on *past* noise, which 'bc''s moments do
    not model, but an instrument older than the support still sees none of the noise at t). It
    pays in variance: sigma of c 1.7-5.6 times ``rls``'s in the benchmark (the instrument
    decorrelates from phi at the high frequencies where c shows), so its bias is only bounded
    loosely: +3.0 CRLB (t = 1.2) under the digital grip, +4.1 (t = 1.5) elastic, -0.3 viscous.

Why not the other instruments: regressors from differently filtered angles share the noise
samples of the window (correlated with it, hence still biased) unless their supports are
disjoint, which is the delayed instrument; a model-simulated noise-free regressor from the
current estimate is the output-error fit's job (:mod:`estimators.oe`), at a simulation per
update.

Covariance (the IV sandwich): ``Q (I / p0 + S) Q^T`` with ``Q`` the inverse of the
(compensated) normal matrix, ``sum zeta phi^T`` for 'delayed', and ``S`` the Newey-West
(Bartlett) long-run sum of the centred scores ('bc': ``phi e - (n - N w)``; 'delayed': ``zeta
e``) at the current estimate (:func:`estimators.rls.qnw_push`), bandwidth
:func:`estimators.rls.default_bandwidth`. Its 2-sigma coverage in the benchmark (20 seeds) is 0.90-1.00
for both methods in all three scenarios, except k on the elastic sample (0.85 for 'bc', as for
``rls``: 'bc' leaves k's part of the regression practically as it is).

Notes
-----
What neither method removes is a bias that is not noise: the regression's own equation error
on noise-free data (the kinematic products are first order in the angles: 5e-3 on k of a
viscous sample over 0.5 s, ``tests/test_iv.py``), and the aliasing of a zero-order-held torque's
response at low sample rates, which the output-error fit, simulating the hold, handles.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.signal

from microgrip._numba_cache import cached_jit
from microgrip.kinematics import chain
from microgrip.regressors import Differentiator, joint_rows
from microgrip.validation import choice, pair

from .base import BatchResult, Context, EstimatorError, RegressionEstimator, register
from .rls import (
    _STENCIL,
    _check_bandwidth,
    _check_joints,
    _check_w0,
    _number,
    bandwidth_for,
    batch_arrays,
    qnw_cov,
    qnw_push,
    qnw_state,
    regression_arrays,
)

__all__ = ["InstrumentalVariableRLS", "METHODS", "noise_moments", "filter_grams"]

#: The two remedies (module docstring).
METHODS = ("bc", "delayed")
_DMIN = 1e-300


def filter_grams(diff: Differentiator, dt: float) -> tuple[float, float, float, float]:
    """Inner products of the composite taps of :class:`~microgrip.regressors.Differentiator`.

    Parameters
    ----------
    diff : Differentiator
        The regression's smoothing filter.
    dt : float
        Sample period, s.

    Returns
    -------
    (G00, G11, G22, G02) : tuple of float
        ``<g_a, g_b>`` of the taps that turn unit white angle noise into the smoothed angle
        (g0, dimensionless), rate (g1, 1/s) and acceleration (g2, 1/s^2): G11 in 1/s^2, G22 in
        1/s^4, G02 in 1/s^2.
    """
    n = diff.window_samples(dt)
    st = _STENCIL
    g0 = scipy.signal.savgol_coeffs(n, int(diff.polyorder))
    d1 = scipy.signal.savgol_coeffs(st, st - 1, deriv=1, delta=dt)
    d2 = scipy.signal.savgol_coeffs(st, st - 1, deriv=2, delta=dt)
    g1 = np.convolve(g0, d1)
    g2 = np.convolve(g0, d2)
    g0p = np.pad(g0, (len(g1) - len(g0)) // 2)
    return float(g0p @ g0p), float(g1 @ g1), float(g2 @ g2), float(g0p @ g2)


def noise_moments(gripper, theta0, sigma_theta, grams) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample noise moments of the derived regression (SI, module docstring): ``N`` (2, 2, 2)
    = E[d phi d phi^T] and ``n`` (2, 2) = E[d phi d y] for joint 1 and joint 2, at the angles
    ``theta0`` (rad), for white angle noise of std ``sigma_theta`` (rad) and the filter Gram
    values ``grams`` (:func:`filter_grams`)."""
    G00, G11, _, G02 = grams
    g = gripper
    ch = chain(float(theta0[0]), float(theta0[1]), g)
    s2, s4 = float(ch.s2), float(ch.s4)
    v2, v4 = float(sigma_theta[0]) ** 2, float(sigma_theta[1]) ** 2
    su = s2 * s2 * v2 + s4 * s4 * v4
    Nu = np.diag([su * G11, su * G00])
    N = np.stack([s2 * s2 * Nu, s4 * s4 * Nu])
    n1 = -s2 * np.array([s2 * g.c2 * v2 * G11, s2 * v2 * (g.I2 * G02 + g.k2 * G00)])
    n2 = s4 * np.array([-s4 * g.c4 * v4 * G11, -s4 * v4 * (g.I4 * G02 + g.k4 * G00)])
    return N, np.stack([n1, n2])


@cached_jit()
def iv_kernel(Y, Phi, scale, delayed, Nm, nm, delay, A, b, Nacc, nacc, zring, zmeta, zs, theta, W, C, E, qacc, qring,
              qmeta, kw, dmin):
    """The recursion over ``Y`` (n, m), ``Phi`` (n, m, 2) in scaled units (``h = scale phi``): the
    normal equations ``A``, ``b`` (and the accumulated noise moments ``Nacc``, ``nacc`` for 'bc',
    per-row moments ``Nm`` (m, 2, 2), ``nm`` (m, 2), scaled) or the instrument ring ``zring``
    (delay, m, 2) for 'delayed' (``zs`` (m, 2) scratch: this sample's instruments), solved at every
    sample; the honest covariance as in :mod:`estimators.rls`. Writes the SI history into ``W``,
    ``C``, ``E``."""
    n, m = Y.shape
    s2 = scale * scale
    for i in range(n):
        for j in range(m):
            E[i, j] = Y[i, j] - (Phi[i, j, 0] * theta[0] + Phi[i, j, 1] * theta[1]) * scale
        have = True
        old = 0
        if delayed:
            have = zmeta[1] >= delay
            old = zmeta[0]  # the oldest entry is overwritten next: it is delay samples back
        for j in range(m):
            h0 = Phi[i, j, 0] * scale
            h1 = Phi[i, j, 1] * scale
            if delayed:
                if have:
                    z0 = zring[old, j, 0]
                    z1 = zring[old, j, 1]
                    zs[j, 0] = z0
                    zs[j, 1] = z1
                    A[0, 0] += z0 * h0
                    A[0, 1] += z0 * h1
                    A[1, 0] += z1 * h0
                    A[1, 1] += z1 * h1
                    b[0] += z0 * Y[i, j]
                    b[1] += z1 * Y[i, j]
                zring[old, j, 0] = h0
                zring[old, j, 1] = h1
            else:
                A[0, 0] += h0 * h0
                A[0, 1] += h0 * h1
                A[1, 0] += h1 * h0
                A[1, 1] += h1 * h1
                b[0] += h0 * Y[i, j]
                b[1] += h1 * Y[i, j]
                for r in range(2):
                    nacc[r] += nm[j, r]
                    for c in range(2):
                        Nacc[r, c] += Nm[j, r, c]
        if delayed:
            zmeta[0] = old + 1 if old + 1 < delay else 0
            if zmeta[1] < delay:
                zmeta[1] += 1
        # the (compensated) normal equations; plain LS while A - N is not yet positive definite
        a00, a01, a10, a11 = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
        r0, r1 = b[0], b[1]
        comp = False
        if not delayed:
            c00, c01, c11 = a00 - Nacc[0, 0], a01 - Nacc[0, 1], a11 - Nacc[1, 1]
            if c00 > 0.0 and c11 > 0.0 and c00 * c11 - c01 * c01 > 1e-12 * c00 * c11:
                a00, a01, a10, a11 = c00, c01, c01, c11
                r0, r1 = b[0] - nacc[0], b[1] - nacc[1]
                comp = True
        det = a00 * a11 - a01 * a10
        if det != 0.0 and math.isfinite(det) and have:
            q00, q01, q10, q11 = a11 / det, -a01 / det, -a10 / det, a00 / det
            theta[0] = q00 * r0 + q01 * r1
            theta[1] = q10 * r0 + q11 * r1
        else:
            q00, q01, q10, q11 = 1.0, 0.0, 0.0, 1.0
        W[i, 0] = theta[0] * scale
        W[i, 1] = theta[1] * scale
        # the honest covariance: Q (I / p0 + S(w)) Q^T in SI, S the Newey-West sum of the centred
        # scores b_i - M_i w at the current estimate (b = sum phi y - n, M = sum phi phi^T - N for
        # 'bc'; b = sum zeta y, M = sum zeta phi^T for 'delayed'), SI
        b0 = 0.0
        b1 = 0.0
        e00 = 0.0
        e01 = 0.0
        e10 = 0.0
        e11 = 0.0
        if have:
            for j in range(m):
                f0 = Phi[i, j, 0]
                f1 = Phi[i, j, 1]
                yv = Y[i, j]
                if delayed:
                    z0 = zs[j, 0] / scale
                    z1 = zs[j, 1] / scale
                else:
                    z0 = f0
                    z1 = f1
                b0 += z0 * yv
                b1 += z1 * yv
                e00 += z0 * f0
                e01 += z0 * f1
                e10 += z1 * f0
                e11 += z1 * f1
                if comp:
                    b0 -= nm[j, 0] / scale
                    b1 -= nm[j, 1] / scale
                    e00 -= Nm[j, 0, 0] / s2
                    e01 -= Nm[j, 0, 1] / s2
                    e10 -= Nm[j, 1, 0] / s2
                    e11 -= Nm[j, 1, 1] / s2
        qnw_push(qacc, qring, qmeta, kw, b0, b1, e00, e01, e10, e11)
        v11, v12, v22 = qnw_cov(qacc, W[i, 0], W[i, 1], q00 * s2, q01 * s2, q10 * s2, q11 * s2, 1.0 / s2, math.inf,
                                dmin * s2)
        C[i, 0, 0] = v11
        C[i, 0, 1] = v12
        C[i, 1, 0] = v12
        C[i, 1, 1] = v22


@register("iv")
class InstrumentalVariableRLS(RegressionEstimator):
    """Recursive least squares of (c, k) without the errors-in-variables bias (module docstring).

    Parameters
    ----------
    method : {'bc', 'delayed'}
        'bc' (default): bias compensation with the noise moments of the derived regression
        (needs the angle noise: ``sigma_theta`` or the record's calibration); 'delayed':
        instrumental variables, the regressor ``delay`` samples earlier as instrument.
    p0 : float
        Prior variance of ``w0`` (SI units squared): ``P0^-1 = I / p0`` enters the normal
        equations as in :class:`~estimators.rls.ForgettingFactorRLS` (default 1e60: vague).
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    joints : {'2', '1', 'both'}
        Regression rows consumed (default '2', as for ``rls``; rows are weighted equally).
    sigma_theta : (float, float), optional
        Angle noise std of theta2, theta4 (rad) for 'bc'; the calibration's by default.
    window_s : float, optional
        The :class:`~microgrip.regressors.Differentiator` window the regression was built with
        (s); the default differentiator's by default. 'bc' needs the filter ('delayed' its
        length).
    delay : int, optional
        Instrument delay for 'delayed', samples; by default the support of the differentiator's
        composite filter (window + stencil), the shortest delay that decorrelates the
        instrument from the noise.
    bandwidth : int, optional
        Newey-West bandwidth of the honest covariance, samples (default
        :func:`estimators.rls.default_bandwidth`).

    Notes
    -----
    The noise moments assume derived regressors (``derivatives='derive'``, the default) and the
    kinematics at the record's first angles (``Context.theta0``; they change by ~1e-3 relative
    over the jaws' travel). Until the compensated normal matrix is positive definite (the first
    few samples) the plain least-squares solution is used. The 'delayed' estimate stays at
    ``w0`` for the first ``delay`` samples.
    """

    def __init__(self, *, method: str = "bc", p0: float = 1e60, w0: tuple[float, float] = (1e-9, 1e-7),
                 joints: str = "2", sigma_theta: tuple[float, float] | None = None, window_s: float | None = None,
                 delay: int | None = None, bandwidth: int | None = None) -> None:
        method = choice("InstrumentalVariableRLS.method", method, METHODS)
        p0 = _number("InstrumentalVariableRLS.p0", p0)
        if not 0.0 < p0 <= 1e200:
            raise EstimatorError(f"InstrumentalVariableRLS.p0 must be in (0, 1e200] (SI units squared), got {p0!r}")
        if sigma_theta is not None:
            sigma_theta = pair("InstrumentalVariableRLS.sigma_theta", sigma_theta, "rad, theta2 and theta4",
                               nonneg=True)
        if window_s is not None:
            Differentiator(window_s)  # validates
            window_s = float(window_s)
        if delay is not None and (isinstance(delay, bool) or not isinstance(delay, (int, np.integer))
                                  or not 1 <= delay <= 100_000):
            raise EstimatorError(f"InstrumentalVariableRLS.delay must be None or an integer in [1, 100000] samples, "
                                 f"got {delay!r}")
        self._settings = {"method": method, "p0": p0, "w0": _check_w0("InstrumentalVariableRLS", w0),
                          "joints": _check_joints("InstrumentalVariableRLS", joints), "sigma_theta": sigma_theta,
                          "window_s": window_s, "delay": None if delay is None else int(delay),
                          "bandwidth": _check_bandwidth("InstrumentalVariableRLS", bandwidth)}
        self._theta: np.ndarray | None = None

    @property
    def joints(self) -> str:
        """The regression rows this estimator consumes ('1', '2' or 'both')."""
        return self._settings["joints"]

    def reset(self, context: Context) -> None:
        if not isinstance(context, Context):
            raise EstimatorError(f"reset needs an estimators.Context, got {context!r}")
        s = self._settings
        rows = joint_rows(s["joints"])
        self._m = m = len(rows)
        self._scale = scale = math.sqrt(s["p0"])
        diff = Differentiator() if s["window_s"] is None else Differentiator(s["window_s"])
        dt = context.dt
        self._delayed = s["method"] == "delayed"
        self._Nm = np.zeros((m, 2, 2))
        self._nm = np.zeros((m, 2))
        if not self._delayed:
            sigma = s["sigma_theta"]
            if sigma is None:
                sigma = context.need_calibration("InstrumentalVariableRLS", "sigma_theta").sigma_theta
            N, n = noise_moments(context.gripper, context.theta0, sigma, filter_grams(diff, dt))
            self._Nm = np.ascontiguousarray(N[list(rows)] * scale * scale)
            self._nm = np.ascontiguousarray(n[list(rows)] * scale)
        delay = s["delay"] if s["delay"] is not None else diff.window_samples(dt) + _STENCIL
        self._delay = int(delay)
        self._A = np.eye(2)
        self._theta = np.asarray(s["w0"], dtype=float) / scale
        self._b = self._theta.copy()  # A0 theta0 with A0 = I (scaled prior)
        self._Nacc = np.zeros((2, 2))
        self._nacc = np.zeros(2)
        self._zring = np.zeros((self._delay if self._delayed else 1, m, 2))
        self._zmeta = np.zeros(2, dtype=np.int64)
        self._zs = np.zeros((m, 2))
        self._qacc, self._qring, self._qmeta, self._kw = qnw_state(bandwidth_for(s["bandwidth"], context))
        self._cov = np.eye(2) * s["p0"]
        self._residual = np.full(m, np.nan)

    def reopen(self) -> None:
        """Re-open to the prior about the current estimate (after a detected change): the normal
        equations restart as ``A = P0^-1``, ``b = P0^-1 w`` (scaled), the accumulated noise
        moments, the instrument ring and the Newey-West sums are emptied. From here on the
        estimator is a fresh one started at the current estimate."""
        self._need_state()
        self._A = np.eye(2)
        self._b = self._theta.copy()
        self._Nacc = np.zeros((2, 2))
        self._nacc = np.zeros(2)
        self._zring[...] = 0.0
        self._zmeta = np.zeros(2, dtype=np.int64)
        self._qacc, self._qring, self._qmeta, self._kw = qnw_state(len(self._kw))
        self._cov = np.eye(2) * self._settings["p0"]

    def _need_state(self) -> None:
        if self._theta is None:
            raise EstimatorError("InstrumentalVariableRLS: call reset(context) before using the estimator")

    def _run(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        n, m = Y.shape
        W = np.empty((n, 2))
        C = np.empty((n, 2, 2))
        E = np.empty((n, m))
        iv_kernel(Y, Phi, self._scale, self._delayed, self._Nm, self._nm, self._delay, self._A, self._b, self._Nacc,
                  self._nacc, self._zring, self._zmeta, self._zs, self._theta, W, C, E, self._qacc, self._qring,
                  self._qmeta, self._kw, _DMIN)
        if n:
            self._residual = E[-1].copy()
            self._cov = C[-1].copy()
        return BatchResult(W, C, E)

    def update(self, y, phi) -> None:
        self._need_state()
        Y, Phi = regression_arrays("InstrumentalVariableRLS", y, phi, self._m)
        self._run(Y, Phi)

    def run_batch(self, Y, Phi) -> BatchResult:
        """Absorb a whole record at compiled speed; identical to looping :meth:`update`.

        Parameters
        ----------
        Y : array_like
            Shape (n, m), N m.
        Phi : array_like
            Shape (n, m, 2): columns multiply c (N s/m) and k (N/m).

        Returns
        -------
        BatchResult
            Estimates (N s/m, N/m), honest covariances (SI units squared) and a priori residuals
            (N m) after each sample. The estimator ends in the state after the last sample.
        """
        self._need_state()
        Y, Phi = batch_arrays("InstrumentalVariableRLS", Y, Phi, self._m, self.joints)
        return self._run(Y, Phi)

    @property
    def estimate(self) -> np.ndarray:
        self._need_state()
        return self._theta * self._scale

    @property
    def covariance(self) -> np.ndarray:
        self._need_state()
        return self._cov.copy()

    @property
    def residual(self) -> np.ndarray:
        self._need_state()
        return self._residual.copy()
