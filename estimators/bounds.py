"""The record's Cramér-Rao bound, as it grows with the data: the yardstick of every estimate.

For white Gaussian angle noise of std sigma_j and known torques, the Fisher information of the
tissue parameters and the initial jaw state in the samples up to t_n is::

    F(t_n) = sum_{m <= n} sum_j (d theta_j[m] / d(x0, log p))^T (d theta_j[m] / d(x0, log p)) / sigma_j^2

with the sensitivities propagated by the integrator (:func:`microgrip.reconstruct.simulate_sampled`,
which reconstructs a smooth torque band-limited between samples)
at the best estimate of the truth (the calibration's output-error fit). The bound on ``log p`` is
the parameter block of ``F^-1`` (the initial state is a nuisance), and the 1-sigma bound on
``p`` is ``p sqrt(.)``. No unbiased estimator that has seen the record up to t can do better, so
every estimator's reported standard deviation is floored at it by the runner, and its value in
the output (``<p>_crlb``) says what the record allows. It is evaluated at ~200 log-spaced times
and interpolated log-log in between (it falls like a power of t).
"""

from __future__ import annotations

import numpy as np

from microgrip.calibrate import Calibration
from microgrip.params import GripperParams
from microgrip.reconstruct import simulate_sampled
from microgrip.records import Record
from microgrip.tissue import model_class

from .oe import oe_substeps

__all__ = ["crlb_history", "N_POINTS"]

#: Times at which the bound is evaluated exactly (log-spaced), interpolated in between.
N_POINTS = 200


def _marginal_var(F: np.ndarray, n_p: int) -> np.ndarray:
    """Diagonal of the (n_p, n_p) leading block of F^-1, F (q, q) symmetric; inf if singular."""
    d = np.sqrt(np.abs(np.diag(F)))
    if not np.all(d > 0):
        return np.full(n_p, np.inf)
    Fn = F / np.outer(d, d)
    w, v = np.linalg.eigh(Fn)
    if w[0] <= 1e-13 * w[-1]:
        return np.full(n_p, np.inf)
    inv = (v / w) @ v.T
    return np.diag(inv)[:n_p] / d[:n_p] ** 2


def crlb_history(record: Record, gripper: GripperParams | None, calibration: Calibration,
                 index: np.ndarray | None = None) -> np.ndarray:
    """1-sigma Cramér-Rao bound of each tissue parameter from the samples up to each ``index``.

    Parameters
    ----------
    record : Record
        The record.
    gripper : GripperParams, optional
        The constants the estimators believe.
    calibration : Calibration
        With ``initial`` and ``initial_state`` (the output-error fit): the point of evaluation.
        With a ``sensor_offset`` the two offsets are nuisance parameters, like the initial state.
    index : numpy.ndarray, optional
        Sample indices (default: every sample).

    Returns
    -------
    numpy.ndarray
        (len(index), p) bound on each parameter of ``calibration.model``, SI units; inf where the
        samples so far do not determine it; NaN everywhere when the calibration has no fit.
    """
    cls = model_class(calibration.model)
    n_p = len(cls.param_names)
    idx = np.arange(record.n) if index is None else np.asarray(index, dtype=int)
    if calibration.initial is None or calibration.initial_state is None:
        return np.full((len(idx), n_p), np.nan)
    g = gripper if gripper is not None else GripperParams()
    p = np.asarray(calibration.initial, float)
    x0 = np.asarray(calibration.initial_state, float)
    nx = len(x0)
    sigma = np.maximum(np.asarray(calibration.sigma_theta, float), 1e-300)
    _, S = simulate_sampled(x0, record.tau, calibration.hold, record.dt, oe_substeps(record.dt, g),
                           cls.model_id, p, g.as_array(), want_sens="exact")
    J = S[:, :2, :] / sigma[None, :, None]  # (n, 2, nx + n_p): columns x0, then log p
    J = np.concatenate([J[:, :, nx:], J[:, :, :nx]], axis=2)  # parameters first
    if calibration.sensor_offset is not None:  # the sensors' offsets, fitted: two more nuisances
        J = np.concatenate([J, np.broadcast_to(np.diag(1.0 / sigma)[None], (len(J), 2, 2))], axis=2)
    per = np.einsum("nja,njb->nab", J, J)
    F = np.cumsum(per, axis=0)
    q = J.shape[2]
    pts = np.unique(np.concatenate([np.geomspace(q, record.n, N_POINTS).astype(int) - 1, [record.n - 1]]))
    pts = pts[pts >= q - 1]
    var = np.array([_marginal_var(F[i], n_p) for i in pts])  # (len(pts), n_p) of log p
    std = p[None, :] * np.sqrt(var)
    out = np.full((len(idx), n_p), np.inf)
    for j in range(n_p):
        ok = np.isfinite(std[:, j])
        if not ok.any():
            continue
        xs, ys = np.log(pts[ok] + 1.0), np.log(std[ok, j])
        vals = np.exp(np.interp(np.log(idx + 1.0), xs, ys))
        vals[idx < pts[ok][0]] = np.inf
        out[:, j] = vals
    return out
