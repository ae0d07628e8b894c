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

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import resample_poly

from .integrate import simulate_record

__all__ = ["smooth_torque", "simulate_sampled", "causal_cubic_error"]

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


def simulate_sampled(x0, tau, hold: str, h: float, nsub: int, model_id: int, p, gp, sc=None, want_sens=False):
    """:func:`microgrip.integrate.simulate_record` for offline use (same arguments and returns).

    With ``hold='cubic'`` and ``nsub > 1`` the torque is reconstructed by :func:`smooth_torque` on a
    grid ``nsub`` times finer and simulated there with one step per fine interval; the states (and
    sensitivities) at the record's samples are returned. Otherwise it is ``simulate_record``.
    """
    if hold != "cubic" or nsub <= 1:
        return simulate_record(x0, tau, hold, h, nsub, model_id, p, gp, sc, want_sens)
    fine = smooth_torque(tau, nsub)
    states, sens = simulate_record(x0, fine, hold, h / nsub, 1, model_id, p, gp, sc, want_sens)
    return states[::nsub].copy(), (None if sens is None else sens[::nsub].copy())
