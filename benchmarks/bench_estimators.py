"""Updates per second of every registered estimator, against filterpy's KalmanFilter.

Usage::

    python benchmarks/bench_estimators.py --out FILE.csv [--n 100000]

The data are the regression (both joints) of a simulated multisine run of Tissue(3e-5, 8e-4) at
10 kHz with 40 dB noise on the angles. Regression estimators with a batch path (``run_batch``)
are timed through it; others loop ``update()``. State estimators and slow loops use fewer
samples (``--n-slow``) and report per-sample rates. The baseline is a 2-state random-walk
``filterpy.kalman.KalmanFilter`` doing ``predict(); update(z, H=phi^T)`` per sample on joint 1's
rows, in the same process. Compile time is excluded (one warm-up call first).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pandas as pd
from filterpy.kalman import KalmanFilter

import estimators
from estimators import BatchEstimator, Context, RegressionEstimator, create
from estimators.calibration import calibrate
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.records import DERIVATIVE_COLUMNS, record_from_frame
from microgrip.regressors import build_regression
from microgrip.signals import Multisine
from microgrip.simulate import simulate


def _data(n: int):
    duration = (n + 200) / 10_000.0
    df = simulate(Tissue(3e-5, 8e-4), OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)),
                  duration=duration, noise=Noise.angles(40, seed=0))
    return record_from_frame(df.drop(columns=[c for c in DERIVATIVE_COLUMNS if c in df]), source="bench_estimators")


def _filterpy_baseline(y: np.ndarray, phi: np.ndarray) -> float:
    kf = KalmanFilter(dim_x=2, dim_z=1)
    s = 1e10  # the same scaling the estimators use, so the arithmetic stays sound
    kf.x = np.array([[1e-9 / s], [1e-7 / s]])
    kf.P = np.eye(2)
    kf.Q = np.zeros((2, 2))
    kf.R = np.eye(1)
    H = phi * s
    t0 = time.perf_counter()
    for i in range(len(y)):
        kf.predict()
        kf.update(y[i:i + 1].reshape(1, 1), H=H[i:i + 1])
    return time.perf_counter() - t0


class _Skipped(Exception):
    """An estimator without an update rate to measure."""


def _time_estimator(name: str, rec, reg_cache: dict, n: int, n_slow: int) -> tuple[int, float, str]:
    est = create(name)
    if isinstance(est, BatchEstimator):
        raise _Skipped("a batch estimator (fit on the whole record): no update rate")
    # the model-free noise floor only (no output-error fit): what the settings left at None need
    ctx = Context(GripperParams(), rec.dt, (float(rec.theta[0, 0]), float(rec.theta[0, 1])),
                  calibrate(rec, hold="cubic", fit=False))
    if isinstance(est, RegressionEstimator):
        if est.joints not in reg_cache:
            reg_cache[est.joints] = build_regression(rec, joints=est.joints)
        reg = reg_cache[est.joints]
        Y, Phi = reg.y[:n], reg.phi[:n]
        est.reset(ctx)
        est.run_batch(Y[:10], Phi[:10])  # compile / warm up
        est.reset(ctx)
        t0 = time.perf_counter()
        est.run_batch(Y, Phi)
        return len(Y), time.perf_counter() - t0, "batch"
    m = min(n_slow, rec.n)
    samples = [(float(rec.t[i]), rec.theta[i], rec.tau[i]) for i in range(m)]
    est.reset(ctx)
    for s in samples[:5]:
        est.update(*s)  # warm up
    est.reset(ctx)
    t0 = time.perf_counter()
    for s in samples:
        est.update(*s)
    return len(samples), time.perf_counter() - t0, "update loop"


def main(argv=None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="CSV file to write")
    ap.add_argument("--n", type=int, default=100_000, help="samples for batch estimators (default 1e5)")
    ap.add_argument("--n-slow", type=int, default=5_000,
                    help="samples for update()-loop and state estimators (default 5000)")
    args = ap.parse_args(argv)
    rec = _data(args.n)
    reg_cache: dict = {}
    reg1 = build_regression(rec, joints="1")
    n_base = min(args.n, 20_000, len(reg1.y))
    base_s = _filterpy_baseline(reg1.y[:n_base], reg1.phi[:n_base, 0])
    base_rate = n_base / base_s
    rows = [{"estimator": "filterpy.KalmanFilter", "path": "predict+update", "rows_per_update": 1,
             "n_updates": n_base, "wall_s": base_s, "updates_per_s": base_rate, "ratio_vs_filterpy": 1.0,
             "note": ""}]
    for name in estimators.available():
        try:
            n_upd, wall, path = _time_estimator(name, rec, reg_cache, args.n, args.n_slow)
        except _Skipped as why:
            rows.append({"estimator": name, "path": "skipped", "note": str(why)})
            continue
        except Exception as exc:  # one failing estimator must not hide the others' figures
            rows.append({"estimator": name, "path": "failed", "note": f"{type(exc).__name__}: {exc}"[:120]})
            continue
        est = create(name)
        m = reg_cache[est.joints].y.shape[1] if isinstance(est, RegressionEstimator) else math.nan
        rate = n_upd / wall
        rows.append({"estimator": name, "path": path, "rows_per_update": m, "n_updates": n_upd, "wall_s": wall,
                     "updates_per_s": rate, "ratio_vs_filterpy": rate / base_rate, "note": ""})
    table = pd.DataFrame(rows)
    table.to_csv(args.out, index=False)
    with pd.option_context("display.float_format", "{:.4g}".format, "display.width", 120):
        print(table.to_string(index=False))
    return table


if __name__ == "__main__":
    main()
