"""Normalised-gradient estimator of (c, k): ``ng`` (MATLAB's recursiveLS ``'NormalizedGradient'``).

The follow-up paper on this gripper (Actuators 2018, 7(4):74) updates the estimate along the
instantaneous gradient of the squared residual, normalised by the regressor's energy::

    w <- w + mu phi e / (eps + phi^T phi),    e = y - phi^T w

In SI units the two columns of phi differ by two decades or more (see :mod:`estimators.gradient`),
so that step would move c almost alone and ``eps`` would have no meaning across records. Here
the step is taken in the coordinates in which each column has unit mean square,
``Gamma = diag(n / sum phi_c^2, n / sum phi_k^2)`` (running means over the rows seen so far)::

    w <- w + mu Gamma phi e / (eps + phi^T Gamma phi)     (dimensionless mu, eps)

Normalised, the error contracts along ``Gamma phi`` by ``1 - mu phi^T Gamma phi / (eps + phi^T
Gamma phi)``, in ``(-1, 1]`` for ``0 < mu < 2`` whatever the data and whatever the (positive)
Gamma. The memory is ~``(1 + eps / 2) / mu`` rows along each excited direction.

Measured (6 seeded 4 s, 10 kHz, 40 dB records of Tissue(3e-5, 8e-4) under the multisine, joint 2):
with the defaults the RMS error at the end is ~6 times the Cramér-Rao bound for c and for k
(``rls`` ~4 and ~1, ``window`` ~3 and ~1, ``gradient`` ~9 and ~8), and its honest sigma is of
the size of its error. The honest covariance and
the rest of the machinery are shared with ``gradient`` (:mod:`estimators.gradient`).
"""

from __future__ import annotations

from .base import EstimatorError, register
from .gradient import GradientFamily
from .rls import _number

__all__ = ["NormalisedGradient"]


@register("ng")
class NormalisedGradient(GradientFamily):
    """Normalised gradient of (c, k), in column-normalised coordinates (module docstring).

    Parameters
    ----------
    mu : float
        Dimensionless step in (0, 2). Default 0.003: a memory of ~1000 samples per excited
        direction (0.1 s at 10 kHz), so a start decades off is forgotten within ~1 s of
        excitation at 10 kHz; larger steps follow a change faster and average less noise.
    eps : float
        Regulariser of the normalisation, >= 0, in the normalised units (``phi^T Gamma phi`` ~ 2
        on average). Default 1: the classic ``1 + phi^T Gamma phi`` normaliser of adaptive
        control. A small eps gives the rows near a zero crossing of the excitation, which are
        mostly noise, a full step: on 40 dB records eps = 1e-6 was 2-3 times further from the
        bound than eps = 1 (6 seeds, same mu).
    p0 : float, optional
        Prior variance of the start's error for the honest covariance, SI units squared, both
        parameters (the recursion does not use it). Default: per parameter from the record, the
        squared distance of ``w0`` from the calibration's first estimate plus 3 of its sigmas
        (the start is that far off; a fixed p0 = 1, a hundred times the stiffest sample, kept
        sigma 1e3-1e6 times the bound after a 1 s record, because the start is forgotten slowly
        in the less excited direction); 1 when the calibration has no Kelvin-Voigt estimate.
    w0 : (float, float)
        Initial (c N s/m, k N/m).
    joints : {'2', '1', 'both'}
        Regression rows consumed (default '2', as for ``rls``).
    bandwidth : int, optional
        Newey-West bandwidth of the honest covariance, samples; default
        :func:`estimators.rls.default_bandwidth` of the record's sample period.
    """

    _normalised = True
    _owner = "NormalisedGradient"

    def __init__(self, *, mu: float = 0.003, eps: float = 1.0, p0: float | None = None,
                 w0: tuple[float, float] = (1e-9, 1e-7), joints: str = "2", bandwidth: int | None = None) -> None:
        mu = _number("NormalisedGradient.mu", mu)
        if not 0.0 < mu < 2.0:
            raise EstimatorError(f"NormalisedGradient.mu must be in (0, 2), got {mu!r}")
        eps = _number("NormalisedGradient.eps", eps)
        if eps < 0.0:
            raise EstimatorError(f"NormalisedGradient.eps must be >= 0, got {eps!r}")
        self._settings = {"mu": mu, "eps": eps, **self._common(p0, w0, joints, bandwidth)}
        self._w = None

    def _step(self) -> tuple[float, float]:
        return self._settings["mu"], self._settings["eps"]
