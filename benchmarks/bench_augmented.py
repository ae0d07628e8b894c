"""Speed and accuracy of the augmented-state EKF and UKF.

Speed: samples/s of ``update()`` (plus the read-outs the runner takes each sample) on
``--samples`` samples, after a warm-up that compiles the kernels. Accuracy: open-loop multisine
on jaw 2 (5e-11 N m x 8 tones 2-200 Hz, offset -1e-10 N m), ``--duration`` s at 10 kHz, only
theta2 and theta4 measured; the realistic tissue (c 3e-5 N s/m, k 8e-4 N/m) at 40 dB SNR and
the three paper cases with exact angles. Prints one line per run and optionally writes a CSV:

    python benchmarks/bench_augmented.py [--samples 20000] [--duration 4] [--out augmented.csv]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import pandas as pd

from estimators.augmented import AugmentedEKF, AugmentedUKF
from estimators.base import Context, Sample
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import PAPER_CASES, GripperParams, Tissue
from microgrip.signals import Multisine
from microgrip.simulate import simulate

CTRL = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10))
FILTERS = {"ekf": AugmentedEKF, "ukf": AugmentedUKF}


def feed(est, df: pd.DataFrame) -> float:
    """Run ``est`` over ``df`` as the runner does; returns samples/s."""
    th = df[["theta2", "theta4"]].to_numpy()
    tau = df[["tau2", "tau4"]].to_numpy()
    t = df["t"].to_numpy()
    est.reset(Context(GripperParams(), float(t[1] - t[0]), (float(th[0, 0]), float(th[0, 1]))))
    t0 = time.perf_counter()
    for i in range(len(t)):
        est.update(Sample(float(t[i]), th[i].copy(), tau[i].copy()))
        _ = est.estimate, est.covariance, est.residual
    return len(t) / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=20_000, help="samples for the speed figure")
    ap.add_argument("--duration", type=float, default=4.0, help="simulated seconds per accuracy run")
    ap.add_argument("--seed", type=int, default=1, help="noise seed of the realistic case")
    ap.add_argument("--out", help="CSV file to write")
    args = ap.parse_args(argv)

    rows = []
    speed_data = simulate(Tissue(3e-5, 8e-4), CTRL, duration=(args.samples - 1) / 10_000)
    for name, cls in FILTERS.items():
        feed(cls(), speed_data.iloc[:100])  # compile outside the timing
        rate = feed(cls(), speed_data)
        print(f"{name}: {rate:,.0f} samples/s on {len(speed_data)} samples", flush=True)
        rows.append({"run": "speed", "filter": name, "samples_per_s": rate})

    runs = [("realistic 40 dB", Tissue(3e-5, 8e-4), Noise.angles(40, seed=args.seed))]
    runs += [(f"paper case {n}", tis, None) for n, tis in PAPER_CASES.items()]
    for label, tis, noise in runs:
        df = simulate(tis, CTRL, duration=args.duration, noise=noise)
        sig = 1e-7
        if noise is not None:
            sig = (float(np.std(df.theta2 - df.theta2_true)), float(np.std(df.theta4 - df.theta4_true)))
        truth = np.array([tis.c, tis.k])
        for name, cls in FILTERS.items():
            est = cls(sigma_theta=sig)
            try:
                rate = feed(est, df)
            except RuntimeError as exc:  # a diverged filter is a result, not a crash
                print(f"{label:16s} {name}: FAILED ({exc})", flush=True)
                rows.append({"run": label, "filter": name, "failed": str(exc)})
                continue
            w = est.estimate
            std = np.sqrt(np.diag(est.covariance))
            err = w / truth - 1.0
            z = (w - truth) / std
            covered = bool(np.all(np.abs(z) <= 2.0))
            print(f"{label:16s} {name}: c {w[0]:.5g} (rel err {err[0]:+.2e}, {z[0]:+.1f} sd)  "
                  f"k {w[1]:.5g} (rel err {err[1]:+.2e}, {z[1]:+.1f} sd)  2-sigma covers: {covered}  "
                  f"[{rate:,.0f} samples/s]", flush=True)
            rows.append({"run": label, "filter": name, "c": w[0], "k": w[1], "c_rel_err": err[0],
                         "k_rel_err": err[1], "c_std": std[0], "k_std": std[1], "covered": covered,
                         "samples_per_s": rate})
    if args.out:
        pd.DataFrame(rows).to_csv(args.out, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
