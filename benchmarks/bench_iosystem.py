"""Per-sample cost of the python-control block route against the direct ``run()`` path.

Usage::

    python benchmarks/bench_iosystem.py --out FILE.csv [--n 2000] [--repeat 3] [--estimators rls,kf,...,ekf,ukf]

The record is a digital-safe-grip run (``SafeGrip(discrete=True)``, paper case 1, 10 kHz, angle
noise 1e-7 rad) simulated by the fast engine. For each estimator (``window`` with ``length=500``:
the block carries its stored window, 3 values a sample; ``ekf``, ``ukf`` with their default 0.1 s
initial window: 1000 samples buffered, then the output-error fit of the window, in every route),
in the same process, after a warm-up call (compile time excluded), best of ``--repeat``:

``direct``
    ``estimators.runner.run(estimator, record, calibration=..., bound=False, audit=False)``: the
    estimator alone on the vectorised regression and the compiled batch path.
``full``
    ``run(estimator, record)`` with ``calibration=None`` (the record's self-calibration, its
    output-error fit included), ``audit`` and ``bound`` on: what ``microgrip estimate`` does (best
    of one after the warm-up: it takes seconds).
``block``
    the :func:`estimators.iosystem` block alone, driven by ``control.input_output_response``
    with the record's angles and torques as inputs.
``floor``
    a trivial block of the same state size (update returns its state, output its first entries)
    driven the same way: python-control's own cost per sample for that state, which no block of
    this estimator can go below (it grows with the state: python-control stores the state of
    every sample).
``loop``
    the whole interconnection (:func:`estimators.iosystem.estimating_loop`: discrete gripper,
    digital safe grip, estimator) over the same number of samples; ``loop_without`` the same
    loop without the estimator (:func:`microgrip.controller.closed_loop` with ``dt``), so that
    ``loop - loop_without`` is the estimator's marginal cost inside an interconnection.

Columns ``ratio_vs_direct``, ``ratio_vs_floor``, ``ratio_vs_full``: the route's seconds over those
of ``direct``, ``floor`` and ``full`` of the same estimator (the issue's target: block <= 3 x).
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


#: Settings of the benchmarked estimators: a window that slides within the record and keeps the
#: block's state (3 values per stored sample, kept by python-control at every sample) small.
SETTINGS = {"window": {"length": 500}}


def _est(name):
    return create(name, **SETTINGS.get(name, {}))


def _direct(name, rec, cal):
    return run(_est(name), rec, calibration=cal, bound=False, audit=False)


def _full(name, rec):
    return run(_est(name), rec)


def _trivial(block):
    """A block of ``block``'s state size and signals whose update is the identity: python-control's floor."""
    p2 = block.noutputs
    return ct.nlsys(lambda t, x, u, params: x, lambda t, x, u, params: x[:p2], states=block.nstates,
                    inputs=block.ninputs, outputs=p2, dt=block.dt, name="trivial")


def main(argv=None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="CSV file to write")
    ap.add_argument("--n", type=int, default=2000, help="samples")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--estimators", default="rls,kf,window,ng,gradient,ekf,ukf")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", "Unused output")
    cal = Calibration(sigma_theta=(SIGMA, SIGMA), hold="zoh", rate=RATE)
    n = args.n
    df = simulate(Tissue(8.4e-6, 2.5e-3), SafeGrip(discrete=True), duration=(n - 1) / RATE,
                  noise=Noise(theta2=ChannelNoise(sigma=SIGMA), theta4=ChannelNoise(sigma=SIGMA), seed=0))
    rec = record_from_frame(df.iloc[:n][["t", "theta2", "theta4", "tau2", "tau4"]])
    U = np.column_stack([rec.theta, rec.tau]).T
    T = np.arange(n) * rec.dt
    bare = closed_loop(SafeGrip(discrete=True), dt=rec.dt)
    t_bare = _best(partial(ct.input_output_response, bare, T, 0.0, np.zeros(bare.nstates)), 1)
    rows = []
    for name in args.estimators.split(","):
        t_direct = _best(partial(_direct, name, rec, cal), args.repeat)
        t_full = _best(partial(_full, name, rec), 1)
        block = iosystem(_est(name), rec.dt, calibration=cal, theta0=tuple(rec.theta[0]))
        t_block = _best(partial(ct.input_output_response, block, rec.t, U, block.x0), args.repeat)
        triv = _trivial(block)
        t_floor = _best(partial(ct.input_output_response, triv, rec.t, U, block.x0), args.repeat)
        loop = estimating_loop(block, SafeGrip(discrete=True), dt=rec.dt)
        x0 = np.concatenate([np.zeros(loop.nstates - block.nstates), block.x0])
        t_loop = _best(partial(ct.input_output_response, loop, T, 0.0, x0), 1)
        for route, sec in (("direct", t_direct), ("full", t_full), ("block", t_block), ("floor", t_floor),
                           ("loop", t_loop), ("loop_without", t_bare)):
            rows.append({"estimator": name, "route": route, "n": n, "states": block.nstates, "seconds": sec,
                         "us_per_sample": 1e6 * sec / n, "ratio_vs_direct": sec / t_direct,
                         "ratio_vs_floor": sec / t_floor, "ratio_vs_full": sec / t_full})
    out = pd.DataFrame(rows)
    out.to_csv(args.out, index=False)
    with pd.option_context("display.width", 160, "display.float_format", "{:.4g}".format):
        print(out.to_string(index=False))
    for name, g in out.groupby("estimator", sort=False):
        r = g.set_index("route")["us_per_sample"]
        print(f"{name}: block / direct = {r['block'] / r['direct']:.3g}, "
              f"block / floor = {r['block'] / r['floor']:.3g}, "
              f"block / full = {r['block'] / r['full']:.3g} per sample; estimator's marginal cost in the loop "
              f"{r['loop'] - r['loop_without']:.3g} us/sample (loop {r['loop']:.3g}, without {r['loop_without']:.3g})")
    return out


if __name__ == "__main__":
    main()
