"""Fidelity of every estimator on its defaults, judged against each record's Cramér-Rao bound.

What a user of ``microgrip estimate FILE --method M`` gets on records nobody tuned for: angles
and torques only (no rate sensor), white angle noise, and the estimator's defaults, with the
calibration :func:`estimators.calibration.calibrate` makes of the record (as the CLI does). The
grid: the three paper samples and ``--random`` log-uniform ones (c 1e-11..1e-2 N s/m, k
1e-6..1e-2 N/m), open loop (a continuous multisine on jaw 2) and the digital safe grip (torque held
between samples, the noisy angles fed back into tau2), each SNR and sample rate, ``--seeds`` seeds.

For each final estimate it records the error, the stated sigma, the bound (``<p>_crlb`` of
:func:`estimators.runner.run`), the efficiency ``|error| / CRLB`` (1 at the bound), the z-score
``error / sigma`` (N(0, 1) for an honest sigma), and whether the run failed: a one-line
MicrogripError (counted as a failure) or anything else (``TRACEBACK``, counted apart). A record
the simulator or the boundary refuses (a sample this gripper cannot hold) is ``skipped``.
``summary.csv`` per loop, rate, SNR and method, over the records where the parameter's CRLB is
below 10 %: median and 90th-percentile efficiency, the fraction with |z| <= 2 (about 95 % for an
honest sigma); and the smallest sigma/CRLB (>= 1: never below the bound), failures, tracebacks.
Usage::

    python benchmarks/bench_fidelity.py [--quick] [--random 20] [--snr 30,40,60] [--rates 2000,10000]
                                        [--seeds 10] [--duration 4] [--jobs 2] [--out results/fidelity]

The default grid is the issue's (23 samples x 2 loops x 3 SNR x 2 rates x 10 seeds: hours on 2
cores); ``--quick`` is 5 samples x 2 loops at 40 dB, 10 kHz, 1 s, 2 seeds (minutes).
"""

from __future__ import annotations

import argparse
import hashlib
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

#: every registered estimator of (c, k) from a moving grip (``static`` needs samples at rest)
METHODS = ("oe", "rls", "iv", "kf", "ekf", "ukf", "window", "ng", "gradient")
TISSUE_SEED = 20261215


def tissues(n_random: int, seed: int = TISSUE_SEED) -> dict[str, Tissue]:
    """The three paper samples and ``n_random`` log-uniform ones (c 1e-11..1e-2 N s/m, k 1e-6..1e-2 N/m),
    drawn with ``seed``."""
    from microgrip.params import PAPER_CASES

    out = {f"paper-{i}": t for i, t in PAPER_CASES.items()}
    rng = np.random.default_rng(seed)
    for i in range(n_random):
        out[f"random-{i:02d}"] = Tissue(c=float(10 ** rng.uniform(-11, -2)), k=float(10 ** rng.uniform(-6, -2)))
    return out


def controller(loop: str, seed: int):
    if loop == "open-loop":  # a continuous multisine: the record's hold is cubic
        return OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed))
    # the digital safe grip: torque held between samples, the noisy angles fed back into tau2
    return SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=seed), discrete=True)


def one_job(sample: str, tissue: Tissue, loop: str, snr: float, rate: float, seed: int, duration: float,
            methods=METHODS) -> list:
    """Every method on one record, each row one (record, method); a record the simulator or the
    boundary refuses (an implausible sample for this gripper) is one row with ``skipped``."""
    from microgrip.simulate import simulate

    base = {"sample": sample, "loop": loop, "snr_db": snr, "rate_hz": rate, "seed": seed, "c_true": tissue.c,
            "k_true": tissue.k, "failure": "", "skipped": ""}
    # one independent noise draw per (sample, loop, SNR, rate, seed): with one seed for every cell the
    # records would share their noise, and coverage over them would count a handful of draws
    noise_seed = int.from_bytes(hashlib.sha256(f"{sample}|{loop}|{snr}|{rate}|{seed}".encode()).digest()[:4], "big")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            df = simulate(tissue, controller(loop, seed), duration=duration, rate=rate,
                          noise=Noise.angles(snr, seed=noise_seed))
            rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"{sample} {loop}")
    except MicrogripError as exc:
        return [{**base, "estimator": "-", "skipped": f"{type(exc).__name__}: {exc}"}]
    t0 = time.perf_counter()
    try:
        cal = calibrate(rec)  # what run() does when given no calibration: the CLI's path
    except MicrogripError as exc:
        return [{**base, "estimator": "-", "failure": f"calibrate: {type(exc).__name__}: {exc}"}]
    t_cal = time.perf_counter() - t0
    rows = []
    for method in methods:
        row = {**base, "estimator": method, "hold": cal.hold, "calibrate_s": t_cal,
               "sensor_offset_fitted": cal.sensor_offset is not None}
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                h = run(estimators.create(method), rec, calibration=cal)
        except MicrogripError as exc:  # a clean, one-line failure (a divergence): counted
            row["failure"] = f"{type(exc).__name__}: {exc}"
            rows.append(row)
            continue
        except Exception as exc:  # a traceback a user would see: counted apart  # noqa: BLE001
            row["failure"] = f"TRACEBACK {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
            rows.append(row)
            continue
        row["wall_s"] = time.perf_counter() - t0
        last = h.iloc[-1]
        for p in ("c", "k"):
            truth = getattr(tissue, p)
            err = float(last[p] - truth)
            sd, bound = float(last[f"{p}_std"]), float(last[f"{p}_crlb"])
            row.update({f"{p}_hat": float(last[p]), f"{p}_rel_err": err / truth, f"{p}_std": sd,
                        f"{p}_crlb": bound, f"{p}_crlb_rel": bound / truth, f"{p}_efficiency": abs(err) / bound,
                        f"{p}_z": err / sd, f"{p}_std_over_crlb": sd / bound})
        rows.append(row)
    return rows


def measure(duration: float, seeds: int, n_random: int, snrs, rates, loops, jobs: int,
            methods=METHODS, first_seed: int = 0, tissue_seed: int = TISSUE_SEED) -> pd.DataFrame:
    from joblib import Parallel, delayed

    todo = [(name, tis, loop, snr, rate, seed, duration, methods)
            for name, tis in tissues(n_random, tissue_seed).items()
            for loop in loops for snr in snrs for rate in rates for seed in range(first_seed, first_seed + seeds)]
    print(f"{len(todo)} records x {len(methods)} methods, {jobs} jobs", flush=True)
    out = Parallel(n_jobs=jobs, verbose=5)(delayed(one_job)(*job) for job in todo)
    return pd.DataFrame([r for rows in out for r in rows])


def summarise(runs: pd.DataFrame, identifiable: float = 0.10) -> pd.DataFrame:
    """Per (loop, rate, SNR, method): efficiency (median and 90th percentile) and 2-sigma coverage of
    each parameter over the records where its CRLB is below ``identifiable`` (relative), the
    smallest sigma/CRLB, clean failures, tracebacks, skipped records."""
    out = []
    est = runs[runs["estimator"] != "-"]
    for keys, g in est.groupby(["loop", "rate_hz", "snr_db", "estimator"], sort=False):
        ok = g[g["failure"].fillna("") == ""]
        fail = g["failure"].fillna("")
        row = dict(zip(("loop", "rate_hz", "snr_db", "estimator"), keys, strict=True))
        row.update(records=len(g), failures=int((fail != "").sum()),
                   tracebacks=int(fail.str.startswith("TRACEBACK").sum()))
        for p in ("c", "k"):
            sel = ok[ok[f"{p}_crlb_rel"] < identifiable] if len(ok) else ok
            row[f"{p}_n_identifiable"] = len(sel)
            if len(sel):
                row[f"{p}_efficiency_median"] = float(sel[f"{p}_efficiency"].median())
                row[f"{p}_efficiency_p90"] = float(sel[f"{p}_efficiency"].quantile(0.9))
                row[f"{p}_coverage_2sigma"] = float((sel[f"{p}_z"].abs() <= 2).mean())
            if len(ok):
                row[f"{p}_std_over_crlb_min"] = float(ok[f"{p}_std_over_crlb"].min())
        row["wall_s_median"] = float(ok["wall_s"].median()) if len(ok) else np.nan
        out.append(row)
    return pd.DataFrame(out)


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(","))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 s records, 2 random samples, 40 dB, 10 kHz, 2 seeds")
    ap.add_argument("--random", type=int, default=20, help="random samples beside the paper's three (default 20)")
    ap.add_argument("--snr", default="30,40,60", help="SNRs, dB (default 30,40,60)")
    ap.add_argument("--rates", default="2000,10000", help="sample rates, Hz (default 2000,10000)")
    ap.add_argument("--loops", default="open-loop,digital-grip", help="default open-loop,digital-grip")
    ap.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")
    ap.add_argument("--first-seed", type=int, default=0, help="first noise seed (default 0: seeds 0..SEEDS-1)")
    ap.add_argument("--tissue-seed", type=int, default=TISSUE_SEED,
                    help=f"seed of the random samples (default {TISSUE_SEED}; another draws samples never tried)")
    ap.add_argument("--duration", type=float, default=4.0, help="record length, s (default 4)")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"estimators (default {','.join(METHODS)})")
    ap.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--out", default="results/fidelity", help="output folder (default results/fidelity)")
    a = ap.parse_args(argv)
    if a.quick:
        a.random, a.snr, a.rates, a.seeds, a.duration = 2, "40", "10000", 2, 1.0
    t0 = time.perf_counter()
    methods = tuple(a.methods.split(","))
    unknown = sorted(set(methods) - set(estimators.BUILTIN))
    if unknown:
        ap.error(f"unknown estimator(s) {', '.join(unknown)}; choose from {', '.join(estimators.BUILTIN)}")
    runs = measure(a.duration, a.seeds, a.random, _floats(a.snr), _floats(a.rates), a.loops.split(","), a.jobs,
                   methods, a.first_seed, a.tissue_seed)
    summary = summarise(runs)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out / "runs.csv"), (summary, out / "summary.csv")])
    with pd.option_context("display.width", 250, "display.max_columns", 40, "display.precision", 3):
        print(summary.to_string(index=False))
    skipped = int((runs["skipped"].fillna("") != "").sum())
    print(f"wrote {out / 'runs.csv'} and {out / 'summary.csv'} ({a.duration:g} s records; {skipped} records "
          f"refused by the simulator or the boundary) in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
