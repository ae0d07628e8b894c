"""Coverage of the regression estimators' reported sigma: Monte Carlo over noise seeds.

4 s records, multisine on jaw 2 (open loop), 40 dB angle noise, 10 kHz; per estimator and
parameter: RMS error over the truth, RMS reported sigma, their ratio, the fraction of seeds whose
1- and 2-sigma intervals cover the truth, and sigma and RMS error over the Cramer-Rao bound (of
seed 0's record, from its output-error calibration).

    python benchmarks/bench_coverage.py [SEEDS] [elastic|viscous]
"""
import sys
import time

import numpy as np

from estimators.bounds import crlb_history
from estimators.calibration import calibrate
from estimators.kalman import KalmanRLS
from estimators.rls import ForgettingFactorRLS
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import GripperParams, Tissue
from microgrip.records import record_from_frame as record
from microgrip.signals import Multisine
from microgrip.simulate import simulate

CTRL = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10))
N = int(sys.argv[1]) if len(sys.argv) > 1 else 16
KIND = sys.argv[2] if len(sys.argv) > 2 else "elastic"
T = {"elastic": Tissue(3e-5, 8e-4), "viscous": Tissue(3e-3, 8e-5)}[KIND]
TRUTH = np.array([T.c, T.k])
ests = {
    "rls default (lam=.99, both)": lambda: ForgettingFactorRLS(),
    "rls lam=.99 joints=2": lambda: ForgettingFactorRLS(joints="2"),
    "rls lam=1 p0=1e60 joints=2": lambda: ForgettingFactorRLS(lam=1.0, p0=1e60, joints="2"),
    "rls lam=0.999 joints=2": lambda: ForgettingFactorRLS(lam=0.999, joints="2"),
    "kf default (both, r est.)": lambda: KalmanRLS(),
    "kf joints=2": lambda: KalmanRLS(joints="2"),
    "kf q=1e-40 joints=2": lambda: KalmanRLS(q=1e-40, joints="2"),
    "rls paper() covariance=p": lambda: ForgettingFactorRLS.paper(),
}
res = {k: [] for k in ests}
crlb = None
for s in range(N):
    t0 = time.time()
    rec = record(simulate(T, CTRL, duration=4.0, noise=Noise.angles(40, seed=s)))
    if s == 0:
        calf = calibrate(rec)
        crlb = crlb_history(rec, GripperParams(), calf, np.array([rec.n - 1]))[-1]
        print("crlb", crlb.tolist(), flush=True)
    cal = calibrate(rec, fit=False)
    for k, f in ests.items():
        last = run(f(), rec, calibration=cal, bound=False).iloc[-1]
        res[k].append((last[["c", "k"]].to_numpy(float).tolist(), last[["c_std", "k_std"]].to_numpy(float).tolist()))
    print("seed", s, f"{time.time()-t0:.1f}s", flush=True)
print(f"{'estimator':32s} p  rmse/truth    rms sd rms sd/rmse  cov1s  cov2s  sd/crlb rmse/crlb")
for k, v in res.items():
    e = np.array([a for a, _ in v])
    sd = np.array([b for _, b in v])
    err = e - TRUTH
    for j, p in enumerate("ck"):
        rmse = np.sqrt(np.mean(err[:, j] ** 2))
        rsd = np.sqrt(np.mean(sd[:, j] ** 2))
        z = np.abs(err[:, j] / sd[:, j])
        print(f"{k:32s} {p:2s} {rmse / TRUTH[j]:10.2e} {rsd:9.2e} {rsd / rmse:11.2f} {np.mean(z <= 1):6.2f} "
              f"{np.mean(z <= 2):6.2f} {rsd / crlb[j]:8.2f} {rmse / crlb[j]:9.2f}")
