"""Offline simulation of a sampled record with the smooth torque reconstructed between samples.

Why
---
The compiled integrator (:mod:`microgrip.integrate`) knows the torque between two samples only
through its ``hold``; ``cubic`` is the *causal* cubic through tau[n-2..n+1], what an online filter
knows when sample n+1 arrives. Offline (the output-error fit, the record's Cramér-Rao bound) the
whole record is known, and at a low rate the causal cubic is the largest model error left: on the
benchmark's 200 Hz multisine at 2 kHz it is 2e-3 of the torque (RMS), which biases c by 20-50
of its own bound at 60 dB. A smooth (analog) torque sampled without aliasing is band-limited, so
it is reconstructed here by polyphase FIR interpolation (:func:`scipy.signal.resample_poly`,
Kaiser window beta 12: 4e-6 of the torque in the interior), and the integrator then runs on the
upsampled grid, where its causal cubic is exact to ~(omega h / m)^4. Near either end, where the
FIR has no data on one side, the not-a-knot cubic spline through the samples is used
(:class:`scipy.interpolate.CubicSpline`, 2e-4). Held torques (``zoh``) and ramps (``linear``) are
exact as they are and are simulated unchanged.

Cost: the same number of integrator steps as ``nsub`` substeps per sample (the upsampling factor
is ``nsub``); the returned arrays are those at the record's samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import resample_poly

from .integrate import simulate_record

__all__ = ["smooth_torque", "simulate_sampled", "causal_cubic_error", "SmoothTorque"]

#: Input samples at either end where the spline replaces the FIR reconstruction (the FIR's half
#: length is 10 input samples).
EDGE = 24


def smooth_torque(tau: np.ndarray, m: int) -> np.ndarray:
    """Band-limited reconstruction of sampled torques on a grid ``m`` times finer.

    Parameters
    ----------
    tau : numpy.ndarray (N, 2)
        Torques at t_n = n h, N m.
    m : int
        Upsampling factor (>= 1).

    Returns
    -------
    numpy.ndarray ((N - 1) m + 1, 2)
        Torques at n h / m, N m; every m-th row is ``tau`` itself.
    """
    tau = np.asarray(tau, float)
    n = tau.shape[0]
    if m == 1:
        return tau.copy()
    nf = (n - 1) * m + 1
    grid = np.arange(nf) / m
    out = CubicSpline(np.arange(n), tau, axis=0)(grid)
    if n > 2 * EDGE + 2:
        # polyphase FIR; its output at index i is at input time i / m, like the grid
        fir = resample_poly(tau, m, 1, axis=0, window=("kaiser", 12.0), padtype="line")[:nf]
        inner = slice(EDGE * m, nf - EDGE * m)
        out[inner] = fir[inner]
    out[::m] = tau  # exact at the samples (the FIR interpolates them to ~1e-6)
    return out


#: Interval means of the causal cubic through tau[n-2..n+1] over [t_n, t_n+1] (the integrals of
#: its Lagrange basis over s in [0, 1]): weights of tau[n-2], tau[n-1], tau[n], tau[n+1].
_CAUSAL_MEAN = np.array([1.0, -5.0, 19.0, 9.0]) / 24.0


def causal_cubic_error(tau: np.ndarray, m: int = 8) -> np.ndarray:
    """What the causal cubic hold gets wrong about a smooth torque: the std over the intervals of
    (its interval mean - the band-limited reconstruction's), per channel, N m.

    This is the unmodelled torque an online filter with ``hold='cubic'`` sees (it cannot look ahead):
    ~2e-3 of the torque at 2 kHz on a 200 Hz multisine, ~3e-6 at 10 kHz. Zeros for fewer than 8
    samples.
    """
    tau = np.asarray(tau, float)
    n = tau.shape[0]
    if n < 8:
        return np.zeros(tau.shape[1])
    fine = smooth_torque(tau, m)
    w = np.full(m + 1, 1.0 / m)
    w[[0, -1]] = 0.5 / m
    idx = np.arange(2, n - 1)  # intervals [n, n + 1] with three samples before
    means = np.stack([fine[i * m:(i + 1) * m + 1].T @ w for i in idx])
    causal = sum(_CAUSAL_MEAN[k] * tau[idx - 2 + k] for k in range(4))
    return np.std(causal - means, axis=0)


def simulate_sampled(x0, tau, hold: str, h: float, nsub: int, model_id: int, p, gp, sc=None, want_sens=False,
                     fine=None):
    """:func:`microgrip.integrate.simulate_record` for offline use (same arguments and returns).

    With ``hold='cubic'`` and ``nsub > 1`` the torque is reconstructed by :func:`smooth_torque` on a
    grid ``nsub`` times finer and simulated there with one step per fine interval; the states (and
    sensitivities) at the record's samples are returned. Otherwise it is ``simulate_record``.
    ``fine``: ``smooth_torque(tau, nsub)`` computed once by a caller that simulates the same
    torques many times (an output-error fit: ~10 ms a call on 40000 samples).
    """
    if hold != "cubic" or nsub <= 1:
        return simulate_record(x0, tau, hold, h, nsub, model_id, p, gp, sc, want_sens)
    if fine is None:
        fine = smooth_torque(tau, nsub)
    elif fine.shape != ((tau.shape[0] - 1) * nsub + 1, tau.shape[1]):
        raise ValueError(f"simulate_sampled: fine has shape {fine.shape}, not smooth_torque(tau, {nsub})'s")
    states, sens = simulate_record(x0, fine, hold, h / nsub, 1, model_id, p, gp, sc, want_sens)
    return states[::nsub].copy(), (None if sens is None else sens[::nsub].copy())


#: Fine points per interval of the cubic fits of :class:`SmoothTorque`.
CUBIC_FIT_POINTS = 16


def _cubic_projector(m: int) -> np.ndarray:
    """(4, m + 1) weighted least squares onto 1, s, s^2, s^3 of values at s = j / m (trapezoid
    weights: the L2 projection on [0, 1], which keeps the interval mean)."""
    s = np.arange(m + 1) / m
    w = np.full(m + 1, 1.0 / m)
    w[[0, -1]] = 0.5 / m
    V = np.vander(s, 4, increasing=True)
    return np.linalg.solve(V.T @ (w[:, None] * V), V.T * w)


@dataclass(frozen=True, eq=False)
class SmoothTorque:
    """A record's torques between its samples, band-limited, as one cubic per interval.

    What an *offline* run of an online filter may know: the whole record is there, so the torque
    over [t_n, t_n+1] need not be the causal cubic the integrator's ``cubic`` hold builds from
    tau[n-2..n+1] (2e-3 of the torque off at 2 kHz on a 200 Hz multisine, which biased the
    augmented filters' c by ~10 of their sigma) but the L2 projection on cubics of the
    band-limited reconstruction (:func:`smooth_torque` on :data:`CUBIC_FIT_POINTS` points per
    interval): 5e-5 of the torque there.

    Build it with :meth:`from_record`. Rows are intervals: ``cubics[n, i, j]`` is the coefficient
    of s^i of joint j's torque (N m) on [t_n, t_n+1], s the interval fraction, as
    :func:`microgrip.integrate.torque_poly_fill` writes it.
    """

    t0: float                     #: time of the first sample, s
    dt: float                     #: sample period, s
    cubics: np.ndarray = field(repr=False)   #: (N - 1, 4, 2) coefficients, N m
    error: np.ndarray = field(repr=False)    #: (2,) RMS of the cubics' misfit to the reconstruction, N m

    @classmethod
    def from_record(cls, t: np.ndarray, tau: np.ndarray) -> SmoothTorque:
        """From a uniformly sampled record's times (N,) s and torques (N, 2) N m."""
        t = np.asarray(t, float)
        tau = np.asarray(tau, float)
        n = tau.shape[0]
        m = CUBIC_FIT_POINTS
        if n < 2:
            return cls(float(t[0]) if n else 0.0, 1.0, np.zeros((0, 4, 2)), np.zeros(2))
        fine = smooth_torque(tau, m)
        # windows of m + 1 fine values per interval, sharing their ends
        idx = np.arange(n - 1)[:, None] * m + np.arange(m + 1)[None, :]
        win = fine[idx]                                    # (N - 1, m + 1, 2)
        cubics = np.einsum("im,nmj->nij", _cubic_projector(m), win)
        V = np.vander(np.arange(m + 1) / m, 4, increasing=True)
        err = np.sqrt(np.mean(np.square(np.einsum("mi,nij->nmj", V, cubics) - win), axis=(0, 1)))
        dt = float(t[1] - t[0]) if n > 1 else 1.0
        return cls(float(t[0]), dt, cubics, err)

    @property
    def n(self) -> int:
        """Number of samples covered (intervals + 1)."""
        return self.cubics.shape[0] + 1
