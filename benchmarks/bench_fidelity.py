"""Fidelity of every estimator on its defaults, judged against each record's Cramér-Rao bound.

What a user of ``microgrip estimate FILE --method M`` gets on records nobody tuned for: angles
and torques only (no rate sensor), white angle noise, and the estimator's defaults, with the
calibration :func:`estimators.calibration.calibrate` makes of the record (as the CLI does). The
records come from scenarios the estimators were not designed around:

* ``open-loop``: a multisine torque on jaw 2 (continuous, so the record's hold is cubic);
* ``viscous``: the same on a damping-dominated sample (k small: the bound on k is wide);
* ``digital-grip``: the safe grip run as a digital controller at the sample rate (torque held
  between samples, the noisy angles fed back into tau2);
* ``grip``: the continuous safe grip with a multisine added to tau2.

For each final estimate it records the error, the stated sigma, the bound (``<p>_crlb`` of
:func:`estimators.runner.run`), the efficiency ``|error| / CRLB`` (1 at the bound), the z-score
``error / sigma`` (N(0, 1) for an honest sigma), and whether the run raised (one line: the
exception's class and message). ``summary.csv`` per estimator and scenario: median and worst
efficiency, the fraction of |z| <= 2 (about 95 % for an honest sigma), the smallest sigma/CRLB
(>= 1: never below the bound), failures, and the median wall time. Usage::

    python benchmarks/bench_fidelity.py [--quick] [--seeds 3] [--out results/fidelity]

``--quick``: 2 s records and 2 seeds (about 3 minutes on 2 cores); the default is 4 s at 10 kHz,
3 seeds.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

import estimators
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame, write_all
from microgrip.signals import Multisine

SNR_DB = 40.0
RATE = 10_000.0
METHODS = ("oe", "rls", "kf", "ekf", "ukf")


def scenarios(seed: int) -> dict[str, tuple[Tissue, object]]:
    ms = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed)
    return {
        "open-loop": (Tissue(c=3e-5, k=8e-4), OpenLoop(tau2=ms)),
        "viscous": (Tissue(c=2e-4, k=4e-5), OpenLoop(tau2=ms)),
        "digital-grip": (Tissue(c=8.4e-6, k=2.5e-3),
                         SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=seed), discrete=True)),
        "grip": (Tissue(c=3e-5, k=8e-4), SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=seed))),
    }


def one_record(name: str, seed: int, duration: float):
    from microgrip.simulate import simulate

    tissue, ctrl = scenarios(seed)[name]
    df = simulate(tissue, ctrl, duration=duration, rate=RATE, noise=Noise.angles(SNR_DB, seed=seed))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"{name}, seed {seed}")
    return tissue, rec


def measure(duration: float, seeds: int) -> pd.DataFrame:
    rows = []
    for name in scenarios(0):
        for seed in range(seeds):
            tissue, rec = one_record(name, seed, duration)
            t0 = time.perf_counter()
            cal = calibrate(rec)  # what run() does when given no calibration: the CLI's path
            t_cal = time.perf_counter() - t0
            for method in METHODS:
                row = {"scenario": name, "seed": seed, "estimator": method, "c_true": tissue.c,
                       "k_true": tissue.k, "hold": cal.hold, "calibrate_s": t_cal, "failure": ""}
                t0 = time.perf_counter()
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        h = run(estimators.create(method), rec, calibration=cal)
                except (MicrogripError, ArithmeticError, ValueError, RuntimeError, np.linalg.LinAlgError) as exc:
                    row["failure"] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                    rows.append(row)
                    continue
                row["wall_s"] = time.perf_counter() - t0
                last = h.iloc[-1]
                for p in ("c", "k"):
                    truth = getattr(tissue, p)
                    err = float(last[p] - truth)
                    sd, bound = float(last[f"{p}_std"]), float(last[f"{p}_crlb"])
                    row.update({f"{p}_hat": float(last[p]), f"{p}_rel_err": err / truth, f"{p}_std": sd,
                                f"{p}_crlb": bound, f"{p}_efficiency": abs(err) / bound, f"{p}_z": err / sd,
                                f"{p}_std_over_crlb": sd / bound})
                rows.append(row)
                print(f"{name:13s} seed {seed} {method:4s}: "
                      + "  ".join(f"{p} eff {row[f'{p}_efficiency']:7.2f} z {row[f'{p}_z']:+6.2f}" for p in "ck"),
                      flush=True)
    return pd.DataFrame(rows)


def summarise(runs: pd.DataFrame) -> pd.DataFrame:
    out = []
    for (scen, est), g in runs.groupby(["scenario", "estimator"], sort=False):
        ok = g[g["failure"] == ""]
        row = {"scenario": scen, "estimator": est, "runs": len(g), "failures": int((g["failure"] != "").sum())}
        for p in ("c", "k"):
            if len(ok):
                row[f"{p}_efficiency_median"] = float(ok[f"{p}_efficiency"].median())
                row[f"{p}_efficiency_max"] = float(ok[f"{p}_efficiency"].max())
                row[f"{p}_coverage_2sigma"] = float((ok[f"{p}_z"].abs() <= 2).mean())
                row[f"{p}_std_over_crlb_min"] = float(ok[f"{p}_std_over_crlb"].min())
        row["wall_s_median"] = float(ok["wall_s"].median()) if len(ok) else np.nan
        out.append(row)
    return pd.DataFrame(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 s records, 2 seeds")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default 3; 2 with --quick)")
    ap.add_argument("--duration", type=float, default=None, help="record length, s (default 4; 2 with --quick)")
    ap.add_argument("--out", default="results/fidelity", help="output folder (default results/fidelity)")
    a = ap.parse_args(argv)
    duration = a.duration or (2.0 if a.quick else 4.0)
    seeds = a.seeds or (2 if a.quick else 3)
    runs = measure(duration, seeds)
    summary = summarise(runs)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out / "runs.csv"), (summary, out / "summary.csv")])
    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.precision", 3):
        print(summary.to_string(index=False))
    print(f"wrote {out / 'runs.csv'} and {out / 'summary.csv'} ({duration:g} s records at {RATE:g} Hz, "
          f"{SNR_DB:g} dB, {seeds} seeds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
