"""Designed excitation against the default multisine: predicted and realised Cramér-Rao bounds.

Random Kelvin-Voigt tissues (seeded; c log-uniform in 1e-9..1e-3 N s/m, k in 1e-5..1e-2 N/m), each
designed for with :func:`microgrip.excitation.design_excitation` at the true tissue (the prior
guess is right), open loop, 4 s at 10 kHz, limits tau_max = 1e-8 N m, u_min = -30e-6 m (contact
and the angle bound of :class:`microgrip.excitation.Limits` on by default), angle noise 40 dB re
the default input's angles (absolute, the same for every signal of a tissue). The signals:

* ``designed``: the design's torque record;
* ``default``: :data:`microgrip.excitation.DEFAULT_INPUT` (Multisine(5e-11, 2, 200, 8, offset -1e-10));
* ``scaled``: the default, offset and tones scaled together to the largest factor that keeps the
  simulated response within the torque, compression and angle limits (not contact: the default
  pulls the sample in tension at any scale).
* ``rms``: the default, offset and tones scaled together to the designed record's RMS torque
  (predicted bound only; the limits are not enforced: the comparison at equal torque power).
* ``same``: the default at the same limits
  (:func:`microgrip.excitation.default_bounds_same_limits`): its tones faded in like the design's
  dither and scaled, its static offset re-chosen by the design's criterion, so that its simulated
  response keeps every limit the design keeps, contact included (columns ``pred_same_*``); its
  torque record is replayed like the design's (``hold='linear'``).

For each: the *predicted* bound (exact sensitivities of :func:`microgrip.integrate.simulate_record`
on the noise-free record) and the *realised* one: the record simulated by
:func:`microgrip.simulate.simulate` (fast engine, ``OpenLoop(Replay(...))`` for the design and the
default at the same limits, the signal itself for the other defaults), white noise added, and
``estimators.oe.fit_output_error(record).crlb`` (at the fitted estimate and the maximum-likelihood
noise level; ``nsub=3`` integrator steps per sample: at the designed records' ~90 dB SNR one
step's error, ~1e-5 of the signal, is comparable to the noise). Also whether the limits held on
the ``simulate`` output (``tau2``, ``u_true``, the angles) for the designed, scaled and
same-limits records.

``--grip N`` adds a smaller table under the safe grip (the dither added to tau2), for the first N
tissues (those whose set-point the grip cannot hold within the limits are listed as such).

Usage::

    python benchmarks/bench_excitation.py [--n 30] [--seed 0] [--duration 4] [--grip 6]
        [--allow-tension] [--no-realised] [--out bench_excitation.csv]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import replace

import numpy as np
import pandas as pd

from estimators.oe import fit_output_error
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.errors import MicrogripError
from microgrip.excitation import DEFAULT_INPUT, SAFE_GRIP_DEFAULT, Limits, design_excitation
from microgrip.measure import ChannelNoise, Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.simulate import simulate

NAMES = ("c", "k")


def tissues(n: int, seed: int) -> list[Tissue]:
    rng = np.random.default_rng(seed)
    c = 10.0 ** rng.uniform(-9.0, -3.0, n)
    k = 10.0 ** rng.uniform(-5.0, -2.0, n)
    return [Tissue(float(a), float(b)) for a, b in zip(c, k, strict=True)]


def _limits_of(df: pd.DataFrame) -> dict:
    th = df[["theta2_true", "theta4_true"]].abs().to_numpy().max()
    return {"max_tau2": float(df["tau2"].abs().max()), "min_u": float(df["u_true"].min()),
            "max_u": float(df["u_true"].max()), "max_theta": float(th)}


def realise(tissue, controller, sigma, duration, rate, hold, seed):
    """Simulate with noise and fit: (crlb (2,), estimate (2,), limits dict)."""
    noise = Noise(theta2=ChannelNoise(sigma=sigma[0]), theta4=ChannelNoise(sigma=sigma[1]), seed=seed)
    df = simulate(tissue, controller, duration=duration, rate=rate, noise=noise)
    fit = fit_output_error(record_from_frame(df), hold=hold, nsub=3)
    return np.sqrt(np.diag(fit.crlb)), fit.params, _limits_of(df)


def open_loop_row(i, tissue, args, limits):
    t0 = time.perf_counter()
    d = design_excitation(tissue, duration=args.duration, rate=args.rate, limits=limits, criterion=args.criterion)
    row = {"i": i, "c": tissue.c, "k": tissue.k, "design_s": time.perf_counter() - t0,
           "tones": " ".join(f"{f:.4g}" for f in d.frequencies), "offset": d.offset,
           "sigma2": d.sigma_theta[0], "sigma4": d.sigma_theta[1], "default_scale": d.default_scale}
    for j, n in enumerate(NAMES):
        row[f"pred_{n}"] = d.crlb[j]
        row[f"lin_{n}"] = d.crlb_linear[j]
        row[f"pred_default_{n}"] = d.crlb_default[j]
        row[f"pred_scaled_{n}"] = d.crlb_default_scaled[j]
        row[f"pred_rms_{n}"] = d.crlb_default_rms[j]
        row[f"pred_same_{n}"] = d.crlb_default_same_limits[j]
    row["rms_torque"], row["rms_scale"] = d.rms_torque, d.default_rms_scale
    row["rms_default_within_limits"] = d.achieved_default_rms["within_limits"]
    row["same_scale"], row["same_offset"] = d.default_same_limits_scale, d.default_same_limits_offset
    row["same_within_limits"] = d.achieved_default_same_limits["within_limits"]
    a = d.achieved
    row.update({"design_max_tau2": a["max_abs_tau2_Nm"], "design_min_u": a["min_u_m"], "design_max_u": a["max_u_m"],
                "design_max_theta": a["max_abs_theta_rad"]})
    if args.realised:
        scaled = replace(DEFAULT_INPUT, amplitude=DEFAULT_INPUT.amplitude * d.default_scale,
                         offset=DEFAULT_INPUT.offset * d.default_scale)
        for tag, ctrl, hold, s in (("designed", OpenLoop(d.signal()), "linear", 1),
                                   ("default", OpenLoop(DEFAULT_INPUT), "cubic", 2),
                                   ("scaled", OpenLoop(scaled), "cubic", 3),
                                   ("same", OpenLoop(d.default_same_limits_signal()), "linear", 4)):
            crlb, est, lim = realise(tissue, ctrl, d.sigma_theta, args.duration, args.rate, hold, 1000 * i + s)
            for j, n in enumerate(NAMES):
                row[f"real_{tag}_{n}"] = crlb[j]
                row[f"est_{tag}_{n}"] = est[j]
            for key, v in lim.items():
                row[f"sim_{tag}_{key}"] = v
    return row


def grip_row(i, tissue, args, limits):
    t0 = time.perf_counter()
    row = {"i": i, "c": tissue.c, "k": tissue.k}
    try:
        d = design_excitation(tissue, duration=args.duration, rate=args.rate, limits=limits, controller="safe-grip",
                                  criterion=args.criterion)
    except MicrogripError as exc:
        row["status"] = str(exc)[:160]
        return row
    row.update({"status": "ok", "design_s": time.perf_counter() - t0,
                "tones": " ".join(f"{f:.4g}" for f in d.frequencies), "default_scale": d.default_scale})
    for j, n in enumerate(NAMES):
        row[f"pred_{n}"] = d.crlb[j]
        row[f"pred_default_{n}"] = d.crlb_default[j]
        row[f"pred_scaled_{n}"] = d.crlb_default_scaled[j]
        row[f"pred_rms_{n}"] = d.crlb_default_rms[j]
        row[f"pred_same_{n}"] = d.crlb_default_same_limits[j]
    row["rms_torque"], row["rms_scale"] = d.rms_torque, d.default_rms_scale
    row["same_scale"] = d.default_same_limits_scale
    a = d.achieved
    row.update({"design_max_tau2": a["max_abs_tau2_Nm"], "design_min_u": a["min_u_m"], "design_max_u": a["max_u_m"]})
    if args.realised:
        g = replace(SafeGrip(), tau_max=limits.tau_max, u_min=limits.u_min)
        for tag, exc, s in (("designed", d.signal(), 1), ("default", SAFE_GRIP_DEFAULT, 2),
                            ("same", d.default_same_limits_signal(), 3)):
            crlb, est, lim = realise(tissue, replace(g, excitation=exc), d.sigma_theta, args.duration, args.rate,
                                     "cubic", 1000 * i + 10 + s)
            for j, n in enumerate(NAMES):
                row[f"real_{tag}_{n}"] = crlb[j]
            for key, v in lim.items():
                row[f"sim_{tag}_{key}"] = v
    return row


def _frac(mask) -> str:
    mask = np.asarray(mask, bool)
    return f"{int(mask.sum())}/{len(mask)} ({100.0 * mask.mean():.0f} %)"


def summarise(df: pd.DataFrame, limits: Limits, realised: bool, title: str) -> list[str]:
    out = [f"== {title}: {len(df)} tissues"]
    if len(df) == 0 or "pred_c" not in df:
        return out
    for kind in (("pred", "predicted (exact sensitivities)"),) + ((("real", "realised (OE fit on noisy record)"),)
                                                                  if realised else ()):
        key, label = kind
        for ref, rname in (("default", "default multisine"), ("scaled", "default scaled to the limits"),
                           ("rms", "default at the same RMS torque"),
                           ("same", "default at the same limits (contact "
                                    + ("kept)" if limits.keep_contact else "not required)"))):
            if key == "pred":
                if f"pred_{ref}_c" not in df:
                    continue
                r = {n: df[f"pred_{n}"] / df[f"pred_{ref}_{n}"] for n in NAMES}
            else:
                if f"real_{ref}_c" not in df:
                    continue
                r = {n: df[f"real_designed_{n}"] / df[f"real_{ref}_{n}"] for n in NAMES}
            both = (r["c"] <= 1 / 3) & (r["k"] <= 1 / 3)
            lower = (r["c"] < 1) & (r["k"] < 1)
            geo = np.sqrt(r["c"] * r["k"])  # the D-criterion's ratio (2 parameters, ~uncorrelated)
            out.append(f"{label} vs {rname}: ratio c median {np.nanmedian(r['c']):.3g} (max {np.nanmax(r['c']):.3g}), "
                       f"k median {np.nanmedian(r['k']):.3g} (max {np.nanmax(r['k']):.3g}), geometric mean "
                       f"median {np.nanmedian(geo):.3g} (max {np.nanmax(geo):.3g}); both lower on {_frac(lower)}, "
                       f"both <= 1/3 on {_frac(both)}")
    if "rms_default_within_limits" in df:
        out.append(f"the default at the same RMS torque stays within the limits on "
                   f"{_frac(df['rms_default_within_limits'].astype(bool))}")
    if "lin_c" in df:
        dev = np.maximum(np.abs(df["lin_c"] / df["pred_c"] - 1), np.abs(df["lin_k"] / df["pred_k"] - 1))
        out.append(f"linear approximation vs exact sensitivities (designed record): median |ratio - 1| "
                   f"{np.median(dev):.3g}, max {np.max(dev):.3g}")
    th = limits.angle_bound()
    for tag in ("designed", "scaled", "same") if realised else ():
        if f"sim_{tag}_max_tau2" not in df:
            continue
        t_ok = df[f"sim_{tag}_max_tau2"] <= limits.tau_max * (1 + 1e-12)
        u_ok = df[f"sim_{tag}_min_u"] >= limits.u_min
        th_ok = df[f"sim_{tag}_max_theta"] <= th
        c_ok = df[f"sim_{tag}_max_u"] <= 0.0
        out.append(f"limits on the simulate() record, {tag}: |tau2| <= tau_max {_frac(t_ok)}, u >= u_min "
                   f"{_frac(u_ok)}, |theta| <= {th:.3g} rad {_frac(th_ok)}, contact (u <= 0) {_frac(c_ok)}; "
                   f"max |tau2| {df[f'sim_{tag}_max_tau2'].max():.4g} N m, min u {df[f'sim_{tag}_min_u'].min():.4g} m")
    if realised and "est_designed_c" in df:
        z = np.column_stack([(df[f"est_designed_{n}"] - df[n]) / df[f"real_designed_{n}"] for n in NAMES])
        out.append(f"designed records' estimate errors / realised bound: RMS z c {np.sqrt(np.mean(z[:, 0] ** 2)):.3g}, "
                   f"k {np.sqrt(np.mean(z[:, 1] ** 2)):.3g} (1 for an efficient estimator)")
    if "design_s" in df:
        out.append(f"design time: median {df['design_s'].median():.3g} s, max {df['design_s'].max():.3g} s")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=4.0)
    p.add_argument("--rate", type=float, default=10_000.0)
    p.add_argument("--grip", type=int, default=0, help="also this many tissues under the safe grip")
    p.add_argument("--allow-tension", action="store_true", help="design without the contact bound")
    p.add_argument("--criterion", choices=("d", "a"), default="d",
                   help="design criterion: d (det, default) or a (sum of squared relative bounds)")
    p.add_argument("--no-realised", dest="realised", action="store_false", help="predicted bounds only")
    p.add_argument("--out", default="bench_excitation.csv")
    args = p.parse_args(argv)
    limits = Limits(tau_max=1e-8, u_min=-30e-6, keep_contact=not args.allow_tension)
    ts = tissues(args.n, args.seed)
    rows = []
    for i, tis in enumerate(ts):
        t0 = time.perf_counter()
        try:
            rows.append(open_loop_row(i, tis, args, limits))
        except MicrogripError as exc:
            rows.append({"i": i, "c": tis.c, "k": tis.k, "status": str(exc)[:160]})
        r = rows[-1]
        msg = " ".join(f"{n} {r.get(f'pred_{n}', math.nan) / r.get(f'pred_default_{n}', math.nan):.3g}" for n in NAMES)
        same = " ".join(f"{n} {r.get(f'pred_{n}', math.nan) / r.get(f'pred_same_{n}', math.nan):.3g}" for n in NAMES)
        print(f"[{i + 1}/{len(ts)}] c={tis.c:.3g} k={tis.k:.3g}: predicted ratio {msg} (at the same limits {same}) "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        pd.DataFrame(rows).to_csv(args.out, index=False)
    df = pd.DataFrame(rows)
    lines = summarise(df.dropna(subset=["pred_c"]), limits, args.realised, "open loop")
    if args.grip:
        grows = []
        for i, tis in enumerate(ts[: args.grip]):
            t0 = time.perf_counter()
            grows.append(grip_row(i, tis, args, limits))
            print(f"[grip {i + 1}/{args.grip}] {grows[-1].get('status', '')[:80]} ({time.perf_counter() - t0:.0f} s)",
                  file=sys.stderr, flush=True)
            pd.DataFrame(grows).to_csv(args.out.replace(".csv", "_grip.csv"), index=False)
        gdf = pd.DataFrame(grows)
        ok = gdf[gdf["status"] == "ok"]
        lines += summarise(ok, limits, args.realised, f"safe grip ({len(ok)} of {len(gdf)} grips reachable)")
        cols = [c for c in ("c", "k", "tones", "pred_c", "pred_default_c", "pred_same_c", "pred_k", "pred_default_k",
                            "pred_same_k", "real_designed_c", "real_default_c", "real_same_c", "real_designed_k",
                            "real_default_k", "real_same_k", "status")
                if c in gdf]
        with pd.option_context("display.width", 250, "display.max_colwidth", 60,
                               "display.float_format", "{:.3g}".format):
            lines.append(gdf[cols].to_string(index=False))
    cols = [c for c in ("c", "k", "tones", "offset", "pred_c", "pred_default_c", "pred_scaled_c", "pred_rms_c",
                        "pred_same_c", "real_designed_c", "real_default_c", "real_same_c", "pred_k", "pred_default_k",
                        "pred_scaled_k", "pred_rms_k", "pred_same_k", "real_designed_k", "real_default_k",
                        "real_same_k", "sim_designed_min_u", "sim_designed_max_tau2") if c in df]
    with pd.option_context("display.width", 300, "display.max_columns", 30, "display.float_format", "{:.3g}".format):
        print(df[cols].to_string(index=False))
    print("\n".join(lines))
    print(f"(per-tissue rows in {args.out})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
