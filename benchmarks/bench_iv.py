"""Bias and coverage of ``iv`` against plain ``rls``: Monte Carlo over noise seeds.

4 s records at 10 kHz, 40 dB angle noise, angles only; three scenarios:

* ``elastic``: open loop (multisine on jaw 2), c = 3e-5 N s/m, k = 8e-4 N/m;
* ``viscous``: open loop, c = 3e-3 N s/m, k = 8e-5 N/m;
* ``digital``: the digital safe grip (``SafeGrip(discrete=True)``, torques held, the angle noise
  fed back into tau2) with a multisine dither, paper case 1 (c = 8.4e-6, k = 2.5e-3).

Per scenario, method and parameter: the mean error (bias) over the seeds in units of the record's
Cramer-Rao bound (``run(..., calibration=calibrate(rec))``'s ``<p>_crlb``, output-error), its
t-statistic (bias / standard error of the mean), RMS error / CRLB, RMS reported sigma / CRLB and
the 2-sigma coverage (fraction of seeds with |error| <= 2 sigma).

    python benchmarks/bench_iv.py [SEEDS] [SCENARIO ...] [--csv PATH]

Writes ``bench_iv.csv`` (or PATH) with one row per (scenario, method, parameter).
"""
from __future__ import annotations

import argparse
import csv
import time

import numpy as np

from estimators.calibration import calibrate
from estimators.iv import InstrumentalVariableRLS
from estimators.rls import ForgettingFactorRLS
from estimators.runner import run
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

SCENARIOS = {
    "elastic": (Tissue(3e-5, 8e-4), lambda s: OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=s))),
    "viscous": (Tissue(3e-3, 8e-5), lambda s: OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=s))),
    "digital": (Tissue(8.4e-6, 2.5e-3),
                lambda s: SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=s), discrete=True)),
}
METHODS = {
    "rls": lambda: ForgettingFactorRLS(),
    "iv": lambda: InstrumentalVariableRLS(),
    "iv-delayed": lambda: InstrumentalVariableRLS(method="delayed"),
}


def one(scenario: str, seed: int) -> dict[str, np.ndarray]:
    """Final (c, k), their std and CRLB, per method, for one seed's record."""
    tissue, ctrl = SCENARIOS[scenario]
    rec = record_from_frame(simulate(tissue, ctrl(seed), duration=4.0, rate=10_000.0,
                                     noise=Noise.angles(40, seed=seed)))
    cal = calibrate(rec)
    out = {}
    for name, make in METHODS.items():
        last = run(make(), rec, calibration=cal).iloc[-1]
        out[name] = np.array([last["c"], last["k"], last["c_std"], last["k_std"], last["c_crlb"], last["k_crlb"]])
    return out


def summarise(scenario: str, rows: list[dict[str, np.ndarray]]) -> list[dict]:
    tissue = SCENARIOS[scenario][0]
    truth = np.array([tissue.c, tissue.k])
    table = []
    for name in METHODS:
        a = np.array([r[name] for r in rows])
        for j, p in enumerate("ck"):
            err = a[:, j] - truth[j]
            sd, crlb = a[:, 2 + j], a[:, 4 + j]
            cr = float(np.median(crlb))
            n = len(err)
            sem = err.std(ddof=1) / np.sqrt(n) if n > 1 else np.nan
            table.append({"scenario": scenario, "method": name, "param": p, "seeds": n, "truth": truth[j],
                          "crlb_median": cr, "bias_over_crlb": err.mean() / cr, "bias_t": err.mean() / sem,
                          "rmse_over_crlb": float(np.sqrt(np.mean(err ** 2))) / cr,
                          "rms_sigma_over_crlb": float(np.sqrt(np.mean(sd ** 2))) / cr,
                          "coverage_2sigma": float(np.mean(np.abs(err) <= 2 * sd))})
    return table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seeds", nargs="?", type=int, default=12)
    ap.add_argument("scenarios", nargs="*", help=f"any of {', '.join(SCENARIOS)} (default: all)")
    ap.add_argument("--csv", default="bench_iv.csv")
    args = ap.parse_args()
    bad = set(args.scenarios) - set(SCENARIOS)
    if bad:
        ap.error(f"unknown scenario(s) {sorted(bad)}; choose from {', '.join(SCENARIOS)}")
    table = []
    for sc in args.scenarios or list(SCENARIOS):
        t0 = time.time()
        rows = [one(sc, s) for s in range(args.seeds)]
        table += summarise(sc, rows)
        print(f"# {sc}: {args.seeds} seeds in {time.time() - t0:.0f} s", flush=True)
    print(f"{'scenario':8s} {'method':10s} p {'bias/crlb':>10s} {'bias t':>8s} {'rmse/crlb':>10s} "
          f"{'sigma/crlb':>10s} {'cov2s':>6s}")
    for r in table:
        print(f"{r['scenario']:8s} {r['method']:10s} {r['param']} {r['bias_over_crlb']:10.2f} {r['bias_t']:8.1f} "
              f"{r['rmse_over_crlb']:10.2f} {r['rms_sigma_over_crlb']:10.2f} {r['coverage_2sigma']:6.2f}")
    with open(args.csv, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    print(f"wrote {args.csv}")


if __name__ == "__main__":
    main()
