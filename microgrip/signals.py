"""Excitation signals: seeded, plain functions of time.

Each signal is a frozen dataclass. ``sig(t)`` evaluates it (vectorised, SI units); ``sig.spec()``
packs it as ``(kind, p)`` for the compiled right-hand side, which evaluates the *same* kernel
(:func:`evaluate_core`), so both simulation engines see exactly the same input. ``breakpoints()``
lists the instants where the signal jumps, so that integrators can stop there instead of
stumbling over them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numba.extending import register_jitable

from .errors import SettingError

__all__ = [
    "Signal",
    "Zero",
    "Constant",
    "Step",
    "Ramp",
    "Sine",
    "Multisine",
    "Chirp",
    "PRBS",
    "Replay",
    "evaluate_core",
    "SignalError",
    "HOLDS",
]

KIND_ZERO, KIND_SINES, KIND_CHIRP, KIND_TABLE, KIND_HELD = 0, 1, 2, 3, 4
#: How a :class:`Replay` holds its samples, and the ids the compiled kernel reads (= the degree of
#: the polynomial, as :data:`microgrip.integrate.HOLD_IDS`).
HOLDS = ("zoh", "linear", "cubic")
HOLD_IDS = {"zoh": 0, "linear": 1, "cubic": 3}


#: Deprecated alias: a malformed signal is a :class:`microgrip.errors.SettingError`.
SignalError = SettingError


@register_jitable
def evaluate_core(kind, p, t):
    """Scalar value of a packed signal at time ``t`` (s). Compiled by numba for the fast engine."""
    if kind == KIND_SINES:
        # p = [offset, t0, n, A_1..A_n, f_1..f_n, phi_1..phi_n]
        if t < p[1]:
            return 0.0
        n = int(p[2])
        tau = t - p[1]
        v = p[0]
        for i in range(n):
            v += p[3 + i] * math.sin(2.0 * math.pi * p[3 + n + i] * tau + p[3 + 2 * n + i])
        return v
    if kind == KIND_CHIRP:
        # p = [amplitude, f0, f1, duration, t0, offset]; linear sweep, then holds f1
        tau = t - p[4]
        if tau < 0.0:
            return 0.0
        f0, f1, dur = p[1], p[2], p[3]
        if tau <= dur:
            phase = 2.0 * math.pi * (f0 * tau + 0.5 * (f1 - f0) / dur * tau * tau)
        else:
            phase = 2.0 * math.pi * (f0 * dur + 0.5 * (f1 - f0) * dur + f1 * (tau - dur))
        return p[5] + p[0] * math.sin(phase)
    if kind == KIND_TABLE:
        # p = [n, t_1..t_n, v_1..v_n]; linear between knots, held outside; a repeated knot is a jump
        n = int(p[0])
        if t <= p[1]:
            return p[1 + n]
        if t >= p[n]:
            return p[2 * n]
        lo, hi = 1, n
        while hi - lo > 1:  # bisection: last knot with t_k <= t
            mid = (lo + hi) // 2
            if p[mid] <= t:
                lo = mid
            else:
                hi = mid
        t0, t1 = p[lo], p[lo + 1]
        v0, v1 = p[lo + n], p[lo + 1 + n]
        return v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    if kind == KIND_HELD:
        # p = [n, hold_id, t_1..t_n, v_1..v_n]: the samples held as microgrip.integrate.torque_poly
        # holds them (0 zoh, 1 linear, 3 the causal cubic), held outside [t_1, t_n]
        n = int(p[0])
        o_v = 2 + n
        if t <= p[2]:
            return p[o_v]
        if t >= p[1 + n]:
            return p[o_v + n - 1]
        lo, hi = 0, n - 1
        while hi - lo > 1:  # bisection: last sample with t_k <= t
            mid = (lo + hi) // 2
            if p[2 + mid] <= t:
                lo = mid
            else:
                hi = mid
        f0 = p[o_v + lo]
        order = int(p[1])
        if order == 0:
            return f0
        h = p[3 + lo] - p[2 + lo]
        s = (t - p[2 + lo]) / h
        f1 = p[o_v + lo + 1]
        if order > lo + 1:
            order = lo + 1
        if order == 1:
            return f0 + s * (f1 - f0)
        r1 = (p[2 + lo] - p[1 + lo]) / h
        if order == 3:
            r2 = (p[1 + lo] - p[lo]) / h
            if not (abs(r1 - 1.0) < 1e-6 and abs(r2 - 1.0) < 1e-6):
                order = 2
        fm = p[o_v + lo - 1]
        if order == 2:
            dp = f1 - f0
            p2 = (fm - f0 + r1 * dp) / (r1 * (1.0 + r1))
            return f0 + s * ((dp - p2) + s * p2)
        fmm = p[o_v + lo - 2]
        b = 0.5 * (f1 + fm - 2.0 * f0)
        c = (f0 - fmm + 4.0 * b - (f1 - fm)) / 6.0
        return f0 + s * ((0.5 * (f1 - fm) - c) + s * (b + s * c))
    return 0.0


def _check_finite(owner: str, **values: float) -> None:
    for name, v in values.items():
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v):
            raise SignalError(f"{owner}.{name} must be a finite number, got {v!r}")


class Signal:
    """Base of all signals: ``sig(t)``, ``spec()``, ``breakpoints()``."""

    def spec(self) -> tuple[int, np.ndarray]:
        raise NotImplementedError

    def breakpoints(self) -> np.ndarray:
        """Instants (s) where the signal jumps."""
        return np.empty(0)

    def __call__(self, t) -> np.ndarray:
        from ._compiled import evaluate_many  # compiled: a Python loop costs ~4 us a sample

        kind, p = self.spec()
        t_arr = np.asarray(t, dtype=float)
        return evaluate_many(kind, p, np.ascontiguousarray(t_arr.ravel())).reshape(t_arr.shape)


@dataclass(frozen=True)
class Zero(Signal):
    """Identically zero."""

    def spec(self):
        return KIND_ZERO, np.zeros(1)


def _table(times, values) -> tuple[int, np.ndarray]:
    times = np.asarray(times, float)
    values = np.asarray(values, float)
    return KIND_TABLE, np.concatenate([[len(times)], times, values])


def _jumps(times) -> np.ndarray:
    times = np.asarray(times, float)
    return np.unique(times[1:][np.diff(times) == 0])


@dataclass(frozen=True)
class Constant(Signal):
    """A constant value (SI units of the channel)."""

    value: float

    def __post_init__(self):
        _check_finite("Constant", value=self.value)

    def spec(self):
        return KIND_SINES, np.array([self.value, -np.inf, 0.0])


@dataclass(frozen=True)
class Step(Signal):
    """``amplitude`` from ``t0`` s on, 0 before."""

    amplitude: float
    t0: float = 0.0

    def __post_init__(self):
        _check_finite("Step", amplitude=self.amplitude, t0=self.t0)

    def spec(self):
        return _table([self.t0, self.t0], [0.0, self.amplitude])

    def breakpoints(self):
        return np.array([self.t0])


@dataclass(frozen=True)
class Ramp(Signal):
    """0 until ``t0``, linear to ``amplitude`` over ``rise`` s, then held (a smooth set-point)."""

    amplitude: float
    rise: float = 0.05
    t0: float = 0.0

    def __post_init__(self):
        _check_finite("Ramp", amplitude=self.amplitude, rise=self.rise, t0=self.t0)
        if self.rise <= 0:
            raise SignalError(f"Ramp.rise must be > 0 s, got {self.rise!r}")

    def spec(self):
        return _table([self.t0, self.t0 + self.rise], [0.0, self.amplitude])


@dataclass(frozen=True)
class Sine(Signal):
    """``offset + amplitude sin(2 pi frequency (t - t0) + phase)`` for t >= t0, 0 before."""

    amplitude: float
    frequency: float  # Hz
    phase: float = 0.0  # rad
    offset: float = 0.0
    t0: float = 0.0

    def __post_init__(self):
        _check_finite("Sine", amplitude=self.amplitude, frequency=self.frequency, phase=self.phase,
                      offset=self.offset, t0=self.t0)
        if self.frequency <= 0:
            raise SignalError(f"Sine.frequency must be > 0 Hz, got {self.frequency!r}")

    def spec(self):
        return KIND_SINES, np.array([self.offset, self.t0, 1.0, self.amplitude, self.frequency, self.phase])

    def breakpoints(self):
        return np.array([self.t0]) if self.offset != 0.0 or self.phase != 0.0 else np.empty(0)


@dataclass(frozen=True)
class Multisine(Signal):
    """Sum of ``n`` sines log-spaced over [f_min, f_max] Hz, each of ``amplitude``, plus ``offset``.

    Phases are Schroeder's (low crest factor) when ``seed`` is None, else uniform random from
    ``numpy.random.default_rng(seed)``.
    """

    amplitude: float
    f_min: float = 1.0
    f_max: float = 200.0
    n: int = 8
    offset: float = 0.0
    seed: int | None = None

    def __post_init__(self):
        _check_finite("Multisine", amplitude=self.amplitude, f_min=self.f_min, f_max=self.f_max,
                      offset=self.offset)
        if not (0 < self.f_min <= self.f_max):
            raise SignalError(f"Multisine needs 0 < f_min <= f_max, got {self.f_min!r}, {self.f_max!r}")
        if int(self.n) != self.n or self.n < 1:
            raise SignalError(f"Multisine.n must be a positive integer, got {self.n!r}")

    def components(self) -> tuple[np.ndarray, np.ndarray]:
        """(frequencies Hz, phases rad)."""
        n = int(self.n)
        f = np.geomspace(self.f_min, self.f_max, n) if n > 1 else np.array([self.f_min])
        if self.seed is None:
            k = np.arange(1, n + 1)
            phi = -np.pi * k * (k - 1) / n
        else:
            phi = np.random.default_rng(self.seed).uniform(0, 2 * np.pi, n)
        return f, phi

    def spec(self):
        f, phi = self.components()
        n = len(f)
        return KIND_SINES, np.concatenate([[self.offset, 0.0, n], np.full(n, self.amplitude), f, phi])

    def breakpoints(self):
        return np.empty(0)


@dataclass(frozen=True)
class Chirp(Signal):
    """Linear sweep from ``f0`` to ``f1`` Hz over ``duration`` s (then holds ``f1``)."""

    amplitude: float
    f0: float = 1.0
    f1: float = 200.0
    duration: float = 10.0
    offset: float = 0.0
    t0: float = 0.0

    def __post_init__(self):
        _check_finite("Chirp", amplitude=self.amplitude, f0=self.f0, f1=self.f1,
                      duration=self.duration, offset=self.offset, t0=self.t0)
        if self.f0 <= 0 or self.f1 <= 0 or self.duration <= 0:
            raise SignalError("Chirp needs f0 > 0, f1 > 0 (Hz) and duration > 0 (s)")

    def spec(self):
        return KIND_CHIRP, np.array([self.amplitude, self.f0, self.f1, self.duration, self.t0, self.offset])

    def breakpoints(self):
        return np.array([self.t0]) if self.offset != 0.0 else np.empty(0)


@dataclass(frozen=True)
class PRBS(Signal):
    """Maximum-length pseudo-random binary sequence (``scipy.signal.max_len_seq``).

    Levels ``offset +- amplitude``, one bit every ``bit_period`` s, register of ``order`` bits
    whose initial state is drawn from ``seed`` (period 2**order - 1 bits, then repeats).
    """

    amplitude: float
    bit_period: float = 0.005
    order: int = 10
    offset: float = 0.0
    seed: int = 0
    duration: float = 10.0

    def __post_init__(self):
        _check_finite("PRBS", amplitude=self.amplitude, bit_period=self.bit_period,
                      offset=self.offset, duration=self.duration)
        if self.bit_period <= 0 or self.duration <= 0:
            raise SignalError("PRBS needs bit_period > 0 and duration > 0 (s)")
        if not (2 <= int(self.order) <= 32):
            raise SignalError(f"PRBS.order must be in 2..32, got {self.order!r}")

    def _bits(self) -> np.ndarray:
        order = int(self.order)
        rng = np.random.default_rng(self.seed)
        state = rng.integers(0, 2, order)
        if not state.any():
            state[0] = 1
        n_bits = int(math.ceil(self.duration / self.bit_period)) + 1
        seq, _ = scipy.signal.max_len_seq(order, state=state, length=n_bits)
        return seq

    def spec(self):
        bits = self._bits()
        levels = self.offset + self.amplitude * (2.0 * bits - 1.0)
        edges = np.arange(1, len(bits)) * self.bit_period
        times = np.concatenate([[0.0], np.repeat(edges, 2), [len(bits) * self.bit_period]])
        values = np.repeat(levels, 2)
        return _table(times, values)

    def breakpoints(self):
        _, p = self.spec()
        n = int(p[0])
        return _jumps(p[1:1 + n])


@dataclass(frozen=True)
class Replay(Signal):
    """A recorded signal: its samples held by ``hold`` between them, and held outside them.

    ``hold`` (what happens between the samples ``(t_n, v_n)``):

    ``linear`` (default)
        v_n -> v_n+1 linearly.
    ``zoh``
        v_n from t_n until t_n+1 (piecewise constant, right-continuous: what a DAC does, and what
        a digital controller's output is). Every sample is then a jump (:meth:`breakpoints`).
    ``cubic``
        The causal cubic through v_n-2..v_n+1 on [t_n, t_n+1] (quadratic, then linear, near the
        start; quadratic where the spacing is not uniform), the same polynomial as
        :func:`microgrip.integrate.torque_poly`.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    hold: str = "linear"

    def __post_init__(self):
        t = np.asarray(self.times, float)
        v = np.asarray(self.values, float)
        if t.ndim != 1 or t.shape != v.shape or len(t) < 2:
            raise SignalError("Replay needs equally long 1-D times and values, at least 2 samples")
        if not (np.isfinite(t).all() and np.isfinite(v).all()):
            raise SignalError("Replay times and values must be finite (no NaN or inf)")
        if np.any(np.diff(t) <= 0):
            i = int(np.argmax(np.diff(t) <= 0))
            raise SignalError(f"Replay times must increase strictly: t[{i + 1}] = {t[i + 1]!r} "
                              f"after t[{i}] = {t[i]!r}")
        if not isinstance(self.hold, str) or self.hold not in HOLDS:
            raise SignalError(f"Replay.hold must be one of {', '.join(map(repr, HOLDS))}, got {self.hold!r}")

    def spec(self):
        if self.hold == "linear":
            return _table(self.times, self.values)
        t = np.asarray(self.times, float)
        return KIND_HELD, np.concatenate([[len(t), HOLD_IDS[self.hold]], t, np.asarray(self.values, float)])

    def breakpoints(self):
        if self.hold == "zoh":
            return np.asarray(self.times, float)[1:]
        return np.empty(0)
