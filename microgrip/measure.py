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
from .validation import integer, number, show

__all__ = ["ChannelNoise", "Noise", "apply_noise", "unit_draws", "MEASURED_CHANNELS", "MIN_SNR_DB"]

MEASURED_CHANNELS = ("theta2", "theta4", "tau2", "tau4")
#: Lowest SNR accepted, dB (noise 100 times the signal's RMS).
MIN_SNR_DB = -40.0


@dataclass(frozen=True)
class ChannelNoise:
    """Noise on one channel: exactly one of ``snr_db`` (dB re the channel RMS) or ``sigma`` (SI)."""

    snr_db: float | None = None
    sigma: float | None = None

    def __post_init__(self) -> None:
        if (self.snr_db is None) == (self.sigma is None):
            raise ParameterError("ChannelNoise needs exactly one of snr_db (dB) or sigma (SI units)")
        if self.snr_db is not None and not (isinstance(self.snr_db, (int, float)) and self.snr_db == math.inf):
            try:
                v = number("ChannelNoise.snr_db", self.snr_db, lo=MIN_SNR_DB, unit="dB")
            except ParameterError as exc:
                raise ParameterError(f"{exc} (inf for no noise; {MIN_SNR_DB:g} dB is noise 100 times the "
                                     "signal)") from None
            object.__setattr__(self, "snr_db", v)
        if self.sigma is not None:
            object.__setattr__(self, "sigma", number("ChannelNoise.sigma", self.sigma, nonneg=True, unit="(SI units)"))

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
                raise ParameterError(f"Noise.{f.name} must be a ChannelNoise or None, got {show(v)}")
        if isinstance(self.seed, float):
            raise ParameterError(f"Noise.seed must be a non-negative integer, got {show(self.seed)}")
        object.__setattr__(self, "seed", integer("Noise.seed", self.seed, lo=0))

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
