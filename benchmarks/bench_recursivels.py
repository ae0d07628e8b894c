"""Accuracy of the recursiveLS family (``rls``, ``window``, ``ng``, ``gradient``) against the CRLB.

Usage::

    python benchmarks/bench_recursivels.py --out FILE.csv [--seeds 6]

Each seed is a 4 s, 10 kHz open-loop multisine record of Tissue(3e-5, 8e-4) with 40 dB noise on
both angles (derivatives derived from the angles, as for a user's record), calibrated once and
fed to each method at its defaults through :func:`estimators.runner.run`. Written per seed,
method and parameter: the final error, the stated sigma and the record's Cramér-Rao bound (SI);
printed: RMS error / CRLB, mean sigma / CRLB, 1-sigma coverage and mean error / CRLB.
"""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd

from estimators import create
from estimators.calibration import calibrate
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import DERIVATIVE_COLUMNS, record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

METHODS = ("rls", "window", "ng", "gradient")
TISSUE = Tissue(3e-5, 8e-4)


def main(argv=None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="CSV file to write")
    ap.add_argument("--seeds", type=int, default=6, help="noise seeds 0..N-1 (default 6)")
    args = ap.parse_args(argv)
    rows = []
    for seed in range(args.seeds):
        df = simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=4.0,
                      noise=Noise.angles(40, seed=seed))
        rec = record_from_frame(df.drop(columns=[c for c in DERIVATIVE_COLUMNS if c in df]), source=f"seed {seed}")
        cal = calibrate(rec)
        for m in METHODS:
            last = run(create(m), rec, calibration=cal).iloc[-1]
            for p, truth in (("c", TISSUE.c), ("k", TISSUE.k)):
                rows.append({"seed": seed, "method": m, "param": p, "err": last[p] - truth,
                             "std": last[f"{p}_std"], "crlb": last[f"{p}_crlb"]})
    table = pd.DataFrame(rows)
    table.to_csv(args.out, index=False)
    g = table.groupby(["method", "param"])
    summary = pd.DataFrame({
        "rms_err/crlb": g.apply(lambda x: np.sqrt(np.mean(x.err ** 2)) / x.crlb.mean()),
        "mean_std/crlb": g.apply(lambda x: x["std"].mean() / x.crlb.mean()),
        "coverage_1sigma": g.apply(lambda x: np.mean(np.abs(x.err) <= x["std"])),
        "mean_err/crlb": g.apply(lambda x: x.err.mean() / x.crlb.mean()),
    })
    print(summary.to_string(float_format="{:.3g}".format))
    return table


if __name__ == "__main__":
    main()
