"""Speed and accuracy of the two simulation engines.

For each paper case: 10 s at 10 kHz under the safe grip with a dither, both engines at their
default tolerances, against a tight-tolerance reference (the fast engine at rtol 1e-12). Writes
``case, engine, wall_s, sim_seconds, wall_per_sim_s, max_rel_err, failures`` and prints the
fast/control speed ratio per case. The ratio, measured in one process, is the figure that counts
on a noisy machine.

    python benchmarks/bench_simulation.py --out bench_simulation.csv [--duration 10]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import pandas as pd

from microgrip.controller import SafeGrip
from microgrip.params import paper_case
from microgrip.signals import Sine
from microgrip.simulate import simulate


def max_rel_err(df: pd.DataFrame, ref: pd.DataFrame) -> float:
    return max(float(np.max(np.abs(df[c] - ref[c])) / np.max(np.abs(ref[c]))) for c in ("theta2", "theta4"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="CSV file to write")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--rate", type=float, default=10_000.0, help="output sample rate, Hz")
    ap.add_argument("--cases", default="1,2,3")
    args = ap.parse_args(argv)
    sg = SafeGrip(excitation=Sine(1e-11, 20.0))
    simulate(paper_case(1), sg, duration=0.01)  # compile once, outside the timings
    rows = []
    for case in (int(c) for c in args.cases.split(",")):
        tissue = paper_case(case)
        ref = simulate(tissue, sg, duration=args.duration, rate=args.rate, rtol=1e-12)
        for engine in ("fast", "control"):
            t0 = time.perf_counter()
            failures, err = 0, float("nan")
            try:
                df = simulate(tissue, sg, duration=args.duration, rate=args.rate, engine=engine,
                              progress=engine == "control")
                err = max_rel_err(df, ref)
            except RuntimeError as exc:
                failures = 1
                print(f"case {case} {engine}: {exc}", file=sys.stderr)
            wall = time.perf_counter() - t0
            rows.append({"case": case, "engine": engine, "wall_s": wall, "sim_seconds": args.duration,
                         "wall_per_sim_s": wall / args.duration, "max_rel_err": err, "failures": failures})
            print(f"case {case} {engine:7s}: {wall:8.2f} s wall, {wall / args.duration:.4f} s per sim s, "
                  f"max_rel_err {err:.2e}, failures {failures}", flush=True)
    table = pd.DataFrame(rows)
    tmp = f"{args.out}.tmp{os.getpid()}"
    table.to_csv(tmp, index=False)
    os.replace(tmp, args.out)
    wide = table.pivot(index="case", columns="engine", values="wall_per_sim_s")
    print("\nfast/control speed ratio per case:")
    for case, row in wide.iterrows():
        print(f"  case {case}: {row['control'] / row['fast']:.0f}x  (fast {row['fast']:.3f} s per sim s)")
    print(table.to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
