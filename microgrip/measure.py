"""Measurement noise: what a sensor would report, kept apart from the truth.

Noise is seeded white Gaussian, specified per channel either as an SNR in dB relative to that
channel's RMS or as an absolute standard deviation in the channel's SI unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import pandas as pd

from .params import ParameterError

__all__ = ["ChannelNoise", "Noise", "apply_noise", "unit_draws", "MEASURED_CHANNELS"]

MEASURED_CHANNELS = ("theta2", "theta4", "tau2", "tau4")


@dataclass(frozen=True)
class ChannelNoise:
    """Noise on one channel: exactly one of ``snr_db`` (dB re the channel RMS) or ``sigma`` (SI)."""

    snr_db: float | None = None
    sigma: float | None = None

    def __post_init__(self) -> None:
        if (self.snr_db is None) == (self.sigma is None):
            raise ParameterError("ChannelNoise needs exactly one of snr_db (dB) or sigma (SI units)")
        if self.snr_db is not None:
            if isinstance(self.snr_db, bool) or not isinstance(self.snr_db, (int, float)) or math.isnan(self.snr_db):
                raise ParameterError(f"ChannelNoise.snr_db must be a number of dB (inf for none), got {self.snr_db!r}")
            if self.snr_db == -math.inf or self.snr_db < -40.0:
                raise ParameterError(f"ChannelNoise.snr_db must be >= -40 dB (noise 100 times the signal) or inf "
                                     f"for none, got {self.snr_db!r}")
        if self.sigma is not None and (not math.isfinite(self.sigma) or self.sigma < 0):
            raise ParameterError(f"ChannelNoise.sigma must be finite and >= 0, got {self.sigma!r}")

    def std(self, x: np.ndarray) -> float:
        """Standard deviation for the clean signal ``x``."""
        if self.sigma is not None:
            return float(self.sigma)
        rms = float(np.sqrt(np.mean(np.square(x))))
        return rms * 10.0 ** (-self.snr_db / 20.0)


@dataclass(frozen=True)
class Noise:
    """Per-channel measurement noise; ``None`` leaves a channel exact.

    Each channel draws from its own child of ``numpy.random.SeedSequence(seed)``, so adding noise
    to one channel does not change the noise drawn on another.
    """

    theta2: ChannelNoise | None = None
    theta4: ChannelNoise | None = None
    tau2: ChannelNoise | None = None
    tau4: ChannelNoise | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name != "seed" and v is not None and not isinstance(v, ChannelNoise):
                raise ParameterError(f"Noise.{f.name} must be a ChannelNoise or None, got {v!r}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ParameterError(f"Noise.seed must be a non-negative integer, got {self.seed!r}")

    @classmethod
    def angles(cls, snr_db: float, seed: int = 0) -> Noise:
        """The same SNR (dB) on theta2 and theta4, exact torques."""
        return cls(theta2=ChannelNoise(snr_db=snr_db), theta4=ChannelNoise(snr_db=snr_db), seed=seed)

    def with_seed(self, seed: int) -> Noise:
        return Noise(self.theta2, self.theta4, self.tau2, self.tau4, seed)


def unit_draws(noise: Noise, n: int) -> dict[str, np.ndarray]:
    """The unit-variance white draws (n,) of each noisy channel of ``noise``, by channel name.

    Channel i draws from the i-th child of ``numpy.random.SeedSequence(noise.seed)`` (in the
    order of :data:`MEASURED_CHANNELS`): what :func:`apply_noise` adds, times the channel's
    standard deviation. A closed loop that feeds the sensor noise back draws it here, before it
    runs.
    """
    children = np.random.SeedSequence(noise.seed).spawn(len(MEASURED_CHANNELS))
    return {name: np.random.default_rng(child).standard_normal(n)
            for name, child in zip(MEASURED_CHANNELS, children, strict=False) if getattr(noise, name) is not None}


def apply_noise(data: pd.DataFrame, noise: Noise | None) -> pd.DataFrame:
    """A copy of ``data`` whose measured channels carry ``noise``.

    The clean values of every noisy channel are kept in ``<channel>_true`` (written if absent);
    ``data`` is not modified.
    """
    out = data.copy()
    if noise is None:
        return out
    for name, draw in unit_draws(noise, len(data)).items():
        clean = data[name].to_numpy(float)
        sd = getattr(noise, name).std(clean)
        if f"{name}_true" not in out.columns:
            out[f"{name}_true"] = clean
        out[name] = clean + sd * draw
    return out
