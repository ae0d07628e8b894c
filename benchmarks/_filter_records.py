"""Angles-only records for the augmented filters' tests and benchmarks (SI units).

Three kinds, each with the truth kept apart (``Record.truth``):

``open``
    open loop, a multisine on jaw 2 (8 tones 2-200 Hz around a squeezing offset), jaw 4 passive;
    simulated by the fast engine (LSODA, continuous torque), noise added afterwards.
``grip``
    the simulator's safe grip (:class:`microgrip.controller.SafeGrip`, an analog PI on the true
    th4) with a multisine excitation added to tau2; continuous torque, noise added afterwards.
``digital``
    a digital safe grip: the same PI law run once per sample on the *measured* (noisy) angles,
    its torque held (zoh) until the next sample, the plant integrated by the Radau IIA step of
    :mod:`microgrip.integrate` with four times the filters' substeps. The noise enters the loop.

:func:`make_record` builds one; the simulations of ``open`` and ``grip`` are cached per
(kind, tissue, rate, duration), so seeds only redraw the noise.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pandas as pd

from microgrip import integrate as I
from microgrip._numba_cache import cached_jit
from microgrip.controller import OpenLoop, SafeGrip, safe_grip_core
from microgrip.layout import MODEL_KV
from microgrip.params import GripperParams, Tissue
from microgrip.records import Record, record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

__all__ = ["KINDS", "HOLD_OF", "make_record", "digital_grip", "EXCITATION", "OPEN_TORQUE"]

KINDS = ("open", "grip", "digital")
#: The torque hold that matches each kind's torque (what the calibration should find).
HOLD_OF = {"open": "cubic", "grip": "cubic", "digital": "zoh"}
#: Open loop: 8 tones 2-200 Hz of 5e-11 N m around -1e-10 N m (squeezing).
OPEN_TORQUE = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)
#: The safe grip's excitation (added to tau2).
EXCITATION = Multisine(2e-11, 2.0, 200.0, 8)


@functools.lru_cache(maxsize=64)
def _clean(kind: str, c: float, k: float, rate: float, duration: float) -> pd.DataFrame:
    tis = Tissue(c, k)
    ctrl = OpenLoop(tau2=OPEN_TORQUE) if kind == "open" else SafeGrip(excitation=EXCITATION)
    return simulate(tis, ctrl, duration=duration, rate=rate)


@cached_jit()
def _digital_loop(x0, noise, ref, exc, h, nsub, p, gp, cp, sc, out_th, out_tau, out_x):
    n = noise.shape[0]
    ys = x0 / sc
    S = np.zeros((4, 6))
    ws = I._new_workspace(4, 2)
    tp = np.zeros((4, 2))
    z = 0.0
    th4f = 0.0
    th4f_dot = 0.0
    for i in range(n):
        th2 = ys[0] * sc[0] + noise[i, 0]
        th4 = ys[1] * sc[1] + noise[i, 1]
        tau, dz, ddf, _, _ = safe_grip_core(z, th4f, th4f_dot, th2, th4, ref[i], exc[i], cp, gp)
        out_th[i, 0] = th2
        out_th[i, 1] = th4
        out_tau[i, 0] = tau
        out_tau[i, 1] = 0.0
        for r in range(4):
            out_x[i, r] = ys[r] * sc[r]
        # controller states: semi-implicit Euler over the sample
        z += dz * h
        th4f_dot += ddf * h
        th4f += th4f_dot * h
        if i + 1 < n:
            tp[0, 0] = tau
            tp[0, 1] = 0.0
            st = I.step_core(ys, tp, h, nsub, MODEL_KV, p, gp, sc, I.SENS_NONE, S, ws)
            if st != I.STATUS_OK:
                return i
    return -1


def digital_grip(tissue: Tissue, rate: float, duration: float, sigma=(0.0, 0.0), seed: int = 0,
                 ctrl: SafeGrip | None = None, gripper: GripperParams | None = None) -> pd.DataFrame:
    """The digital safe grip (module docstring) as a measurement table with truth columns."""
    g = gripper or GripperParams()
    ctrl = ctrl or SafeGrip(excitation=EXCITATION)
    h = 1.0 / rate
    n = int(round(duration * rate)) + 1
    t = np.arange(n) * h
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n, 2)) * np.asarray(sigma, float)[None, :]
    ref = ctrl.reference(t)
    exc = ctrl.excitation(t)
    gp = g.as_array()
    p = tissue.as_array()
    sc = I.default_scale(MODEL_KV, p, gp)
    nsub = 4 * I.default_substeps(h, g)
    th = np.empty((n, 2))
    tau = np.empty((n, 2))
    xs = np.empty((n, 4))
    fail = _digital_loop(np.zeros(4), noise, ref, exc, h, nsub, p, gp, ctrl.as_array(), sc, th, tau, xs)
    if fail >= 0:
        raise RuntimeError(f"digital_grip: the plant's step failed at sample {fail}")
    return pd.DataFrame({"t": t, "theta2": th[:, 0], "theta4": th[:, 1], "tau2": tau[:, 0], "tau4": tau[:, 1],
                         "theta2_true": xs[:, 0], "theta4_true": xs[:, 1], "theta2_dot_true": xs[:, 2],
                         "theta4_dot_true": xs[:, 3], "c_true": tissue.c, "k_true": tissue.k})


def noise_sigma(clean: np.ndarray, snr_db: float | None) -> np.ndarray:
    """Per-channel std for ``snr_db`` re each channel's RMS (zeros for None: noise-free)."""
    if snr_db is None or math.isinf(snr_db):
        return np.zeros(2)
    rms = np.sqrt(np.mean(np.square(clean), axis=0))
    return rms * 10.0 ** (-snr_db / 20.0)


def make_record(kind: str, tissue: Tissue, rate: float = 10_000.0, duration: float = 4.0,
                snr_db: float | None = 40.0, seed: int = 0) -> Record:
    """One record (module docstring); ``snr_db`` None for noise-free angles."""
    if kind == "digital":
        sig = np.zeros(2)
        if snr_db is not None:
            clean = digital_grip(tissue, rate, duration)
            sig = noise_sigma(clean[["theta2", "theta4"]].to_numpy(), snr_db)
        df = digital_grip(tissue, rate, duration, sig, seed)
    elif kind in ("open", "grip"):
        df = _clean(kind, float(tissue.c), float(tissue.k), float(rate), float(duration)).copy()
        sig = noise_sigma(df[["theta2", "theta4"]].to_numpy(), snr_db)
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal((len(df), 2)) * sig[None, :]
        df["theta2"] = df["theta2_true"] + noise[:, 0]
        df["theta4"] = df["theta4_true"] + noise[:, 1]
    else:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    rec = record_from_frame(df, source=f"{kind} c={tissue.c:.3g} k={tissue.k:.3g} {rate:g} Hz "
                                       f"{'clean' if snr_db is None else f'{snr_db:g} dB'} seed {seed}")
    return rec


def log_uniform_tissues(n: int, seed: int = 0, c_range=(1e-11, 1e-2), k_range=(1e-6, 1e-2)) -> list[Tissue]:
    """``n`` tissues with c and k log-uniform over the ranges (the issue's grid)."""
    rng = np.random.default_rng(seed)
    lc = rng.uniform(math.log(c_range[0]), math.log(c_range[1]), n)
    lk = rng.uniform(math.log(k_range[0]), math.log(k_range[1]), n)
    return [Tissue(float(math.exp(a)), float(math.exp(b))) for a, b in zip(lc, lk, strict=True)]
