"""``hc-rls`` against the Cramér-Rao bound and the output-error fit on Hunt-Crossley records.

(``--model zener``: the same for the Zener class ``kidney`` with ``oe``, ``ekf`` and ``ukf``.)

The recognition benchmark's Hunt-Crossley classes (:func:`benchmarks.bench_recognition.library`:
``fat`` n = 1.5, ``cartilage`` n = 2, their typical samples), open loop (a multisine on jaw 2) and
the digital safe grip, ``--rate`` Hz, ``--duration`` s, ``--snr`` dB angle noise, seeds
0..``--records``-1. Each record is calibrated for the Hunt-Crossley model (its output-error fit:
the point at which the bound is evaluated), then run through ``hc-rls`` (default settings),
``hc-rls`` with the paper's linearisation and no weights (``linearisation=haddadi,
weighting=none, growth=0``), ``oe --model hunt-crossley`` and the augmented filters with that
model (``ekf``, ``ukf``: the online alternatives). Per record and method: the final
estimate, |error| / CRLB and whether the truth lies within 2 reported sigma.

Writes ``runs.csv`` and ``summary.csv`` (median |err| / CRLB and 2-sigma coverage per class, loop,
method and parameter). Usage::

    nice python benchmarks/bench_hc_rls.py [--records 3] [--duration 2] [--snr 40] [--rate 10000]
                                           [--out results/hc_rls]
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
from benchmarks.bench_recognition import HOLD, controller, library
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.records import record_from_frame, write_all
from microgrip.simulate import simulate

CLASSES = ("fat", "cartilage")
METHODS = {"hc-rls": ("hc-rls", {}),
           "hc-rls-haddadi": ("hc-rls", {"linearisation": "haddadi", "weighting": "none", "growth": 0.0}),
           "oe": ("oe", {"model": "hunt-crossley"}),
           "ekf": ("ekf", {"model": "hunt-crossley"}),
           "ukf": ("ukf", {"model": "hunt-crossley"})}
#: ``--model zener``: the recognition benchmark's Zener class and the estimators of that model
ZENER_CLASSES = ("kidney",)
ZENER_METHODS = {m: (m, {"model": "zener"}) for m in ("oe", "ekf", "ukf")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=3, help="seeds per class and loop (default 3)")
    ap.add_argument("--duration", type=float, default=2.0, help="record length, s (default 2)")
    ap.add_argument("--snr", type=float, default=40.0, help="angle noise, dB (default 40)")
    ap.add_argument("--rate", type=float, default=10_000.0, help="sample rate, Hz (default 10000)")
    ap.add_argument("--model", choices=("hunt-crossley", "zener"), default="hunt-crossley",
                    help="the classes' model: hunt-crossley (fat, cartilage; default) or zener (kidney: oe, ekf, ukf)")
    ap.add_argument("--methods", help="comma-separated, of " + ", ".join(METHODS) + " (zener: oe, ekf, ukf); "
                    "default all")
    ap.add_argument("--out", default="results/hc_rls", help="output folder")
    a = ap.parse_args(argv)
    tissues = {c.label: c.tissue for c in library().classes}
    classes, table = (ZENER_CLASSES, ZENER_METHODS) if a.model == "zener" else (CLASSES, METHODS)
    methods = [m.strip() for m in (a.methods or ",".join(table)).split(",") if m.strip()]
    unknown = sorted(set(methods) - set(table))
    if unknown:
        ap.error(f"unknown method(s) {', '.join(unknown)} for --model {a.model}; choose from {', '.join(table)}")
    rows = []
    for name in classes:
        tissue = tissues[name]
        truth = tissue.as_array()
        names = tissue.param_names
        for loop in ("open", "closed"):
            for seed in range(a.records):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    df = simulate(tissue, controller(loop, seed), duration=a.duration, rate=a.rate,
                                  noise=Noise.angles(a.snr, seed=1000 + seed))
                rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"{name} {loop} {seed}")
                cal = calibrate(rec, hold=HOLD[loop], model=a.model)
                for label in methods:
                    method, settings = table[label]
                    t0 = time.perf_counter()
                    row = {"tissue": name, "loop": loop, "seed": seed, "method": label}
                    try:
                        h = run(estimators.create(method, **settings), rec, calibration=cal)  # as `estimate` runs it
                    except MicrogripError as exc:  # recorded, not fatal: one failed fit is a result too
                        print(f"{name:9s} {loop:6s} seed {seed} {label:14s} failed: {exc}", flush=True)
                        rows.append({**row, "error": str(exc)})
                        continue
                    last = h.iloc[-1]
                    row["wall_s"] = time.perf_counter() - t0
                    for j, p in enumerate(names):
                        v, sd, bound = float(last[p]), float(last[f"{p}_std"]), float(last[f"{p}_crlb"])
                        row.update({p: v, f"{p}_true": truth[j], f"{p}_std": sd, f"{p}_crlb": bound,
                                    f"{p}_crlb_rel": bound / truth[j], f"{p}_err_crlb": abs(v - truth[j]) / bound,
                                    f"{p}_covered": bool(abs(v - truth[j]) <= 2 * sd)})
                    rows.append(row)
                    print(f"{name:9s} {loop:6s} seed {seed} {label:14s} " + "  ".join(
                        f"{p} err/crlb {row[f'{p}_err_crlb']:7.2f} (crlb {100 * row[f'{p}_crlb_rel']:.2g} %, "
                        f"{'in' if row[f'{p}_covered'] else 'OUT'})" for p in names), flush=True)
    runs = pd.DataFrame(rows)
    summ = []
    names = tissues[classes[0]].param_names
    first = f"{names[0]}_crlb"
    for (name, loop, label), g in runs.groupby(["tissue", "loop", "method"], sort=False):
        g = g[np.isfinite(g[first])] if first in g else g.iloc[:0]  # a failed fit leaves no bound
        out = {"tissue": name, "loop": loop, "method": label, "records": len(g)}
        for p in names:
            out[f"{p}_crlb_rel_median"] = float(np.median(g[f"{p}_crlb_rel"]))
            out[f"{p}_err_crlb_median"] = float(np.median(g[f"{p}_err_crlb"]))
            out[f"{p}_coverage_2sigma"] = float(np.mean(g[f"{p}_covered"]))
        summ.append(out)
    summary = pd.DataFrame(summ)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out / "runs.csv"), (summary, out / "summary.csv")], what="--out")
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(summary.round(3).to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
