"""Per-sample cost of the python-control block route against the direct ``run()`` path.

Usage::

    python benchmarks/bench_iosystem.py --out FILE.csv [--n 2000] [--n-state 1000] [--repeat 3]

The record is a digital-safe-grip run (``SafeGrip(discrete=True)``, paper case 1, 10 kHz, angle
noise 1e-7 rad) simulated by the fast engine. For each estimator, in the same process, after a
warm-up call (compile time excluded), best of ``--repeat``:

``direct``
    ``estimators.runner.run(estimator, record, calibration=..., bound=False, audit=False)``: what
    ``microgrip estimate`` does (the regression built vectorised, the compiled batch path).
``block``
    the :func:`estimators.iosystem` block alone, driven by ``control.input_output_response``
    with the record's angles and torques as inputs: the estimator's cost as a python-control
    block. ``ratio`` = block / direct per sample (the issue's acceptance: <= 3).
``loop``
    the whole interconnection (:func:`estimators.iosystem.estimating_loop`: discrete gripper,
    digital safe grip, estimator) over the same number of samples; ``loop_without`` the same
    loop without the estimator (:func:`microgrip.controller.closed_loop` with ``dt``), so that
    ``loop - loop_without`` is the estimator's marginal cost inside an interconnection.
"""

from __future__ import annotations

import argparse
import time
import warnings
from functools import partial

import control as ct
import numpy as np
import pandas as pd

from estimators import create, iosystem
from estimators.iosystem import estimating_loop
from estimators.runner import run
from microgrip.calibrate import Calibration
from microgrip.controller import SafeGrip, closed_loop
from microgrip.measure import ChannelNoise, Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.simulate import simulate

RATE = 10_000.0
SIGMA = 1e-7


def _best(fn, repeat: int) -> float:
    fn()  # warm-up: compile, caches
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _direct(name, rec, cal):
    return run(create(name), rec, calibration=cal, bound=False, audit=False)


def main(argv=None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="CSV file to write")
    ap.add_argument("--n", type=int, default=2000, help="samples for the regression estimators")
    ap.add_argument("--n-state", type=int, default=1000, help="samples for the state estimators")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--estimators", default="rls,kf,ekf")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", "Unused output")
    dt = 1.0 / RATE
    cal = Calibration(sigma_theta=(SIGMA, SIGMA), hold="zoh", rate=RATE)
    n_max = max(args.n, args.n_state)
    df = simulate(Tissue(8.4e-6, 2.5e-3), SafeGrip(discrete=True), duration=(n_max - 1) / RATE,
                  noise=Noise(theta2=ChannelNoise(sigma=SIGMA), theta4=ChannelNoise(sigma=SIGMA), seed=0))
    rows = []
    for name in args.estimators.split(","):
        n = args.n_state if create(name).kind == "state" else args.n
        rec = record_from_frame(df.iloc[:n][["t", "theta2", "theta4", "tau2", "tau4"]])
        t_direct = _best(partial(_direct, name, rec, cal), args.repeat)
        block = iosystem(name, dt, calibration=cal, theta0=tuple(rec.theta[0]))
        U = np.column_stack([rec.theta, rec.tau]).T
        t_block = _best(partial(ct.input_output_response, block, rec.t, U, block.x0), args.repeat)
        loop = estimating_loop(block, SafeGrip(discrete=True), dt=dt)
        x0 = np.concatenate([np.zeros(loop.nstates - block.nstates), block.x0])
        T = np.arange(n) * dt
        t_loop = _best(partial(ct.input_output_response, loop, T, 0.0, x0), 1)
        bare = closed_loop(SafeGrip(discrete=True), dt=dt)
        t_bare = _best(partial(ct.input_output_response, bare, T, 0.0, np.zeros(bare.nstates)), 1)
        for route, sec in (("direct", t_direct), ("block", t_block), ("loop", t_loop), ("loop_without", t_bare)):
            rows.append({"estimator": name, "route": route, "n": n, "seconds": sec, "us_per_sample": 1e6 * sec / n,
                         "ratio_vs_direct": sec / t_direct})
    out = pd.DataFrame(rows)
    out.to_csv(args.out, index=False)
    with pd.option_context("display.width", 120, "display.float_format", "{:.4g}".format):
        print(out.to_string(index=False))
    for name, g in out.groupby("estimator", sort=False):
        r = g.set_index("route")["us_per_sample"]
        print(f"{name}: block / direct = {r['block'] / r['direct']:.3g} per sample; estimator's marginal cost in "
              f"the loop {r['loop'] - r['loop_without']:.3g} us/sample (loop {r['loop']:.3g}, without "
              f"{r['loop_without']:.3g})")
    return out


if __name__ == "__main__":
    main()
