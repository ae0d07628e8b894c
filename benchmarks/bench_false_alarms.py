"""False alarms of change detection on constant tissue (issue 9's target: <= 1 per 100 s at 40 dB).

Each record holds one sample for ``--duration`` s at ``--rate`` Hz (default 10 kHz), ``--snr`` dB
angle noise (default 40), open loop (a multisine on jaw 2) and under the digital safe grip; each
regression estimator runs with :class:`estimators.detect.Detector` on its defaults (as
``microgrip estimate --detect-changes``), and every alarm is a false one. The sample
(``--tissue``): ``kv`` the Kelvin-Voigt c = 3e-5 N s/m, k = 8e-4 N/m (default); ``zener`` and
``hunt-crossley`` the recognition benchmark's kidney and fat classes matched to it (the
estimators' Kelvin-Voigt regression is then the wrong model: its residuals carry the mismatch).
Writes ``runs.csv`` (alarm times per record and method) and ``summary.csv`` (alarms per 100 s).
Usage::

    python benchmarks/bench_false_alarms.py [--records 5] [--duration 10] [--snr 40] [--rate 10000]
                                            [--tissue kv] [--methods rls,kf,iv,hc-rls]
                                            [--out results/false_alarms]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import pandas as pd

from benchmarks.bench_detection import create_method
from estimators.calibration import calibrate
from estimators.detect import Detector
from estimators.runner import run
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame, write_all
from microgrip.signals import Multisine
from microgrip.simulate import simulate
from microgrip.tissue import HuntCrossley, Zener

#: the recognition benchmark's classes, matched to the Kelvin-Voigt sample at 1 um compression
TISSUES = {"kv": Tissue(3e-5, 8e-4), "zener": Zener(k_e=8e-4, k_m=3e-5 / 5e-3, c_m=3e-5),
           "hunt-crossley": HuntCrossley(k=8e-4 * 1e-6 ** -0.5, b=3e-5 * 1e-6 ** -1.5, n=1.5)}

METHODS = ("rls", "kf", "iv", "hc-rls")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=5, help="records per loop (default 5)")
    ap.add_argument("--duration", type=float, default=10.0, help="record length, s (default 10)")
    ap.add_argument("--snr", type=float, default=40.0, help="angle noise, dB (default 40)")
    ap.add_argument("--rate", type=float, default=10_000.0, help="sample rate, Hz (default 10000)")
    ap.add_argument("--tissue", choices=tuple(TISSUES), default="kv", help="the constant sample (default kv)")
    ap.add_argument("--methods", default=",".join(METHODS),
                    help="comma-separated recursive estimators; NAME:MODEL for a model's filter (ekf:hunt-crossley)")
    ap.add_argument("--out", default="results/false_alarms", help="output folder")
    a = ap.parse_args(argv)
    det = Detector()
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    rows = []
    for seed in range(a.records):
        for loop in ("open-loop", "digital-grip"):
            ctrl = (OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed)) if loop == "open-loop"
                    else SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=seed), discrete=True))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                df = simulate(TISSUES[a.tissue], ctrl, duration=a.duration, rate=a.rate,
                              noise=Noise.angles(a.snr, seed=1000 + seed))
            rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"{loop} {seed}")
            cal = calibrate(rec, hold="cubic" if loop == "open-loop" else "zoh", fit=False)
            for m in methods:
                t0 = time.perf_counter()
                h = run(create_method(m), rec, calibration=cal, detect=det, bound=False)
                alarms = h.attrs.get("alarms_s", [])
                rows.append({"seed": seed, "loop": loop, "method": m, "duration_s": rec.duration,
                             "alarms": len(alarms), "alarm_times_s": ";".join(f"{x:.4f}" for x in alarms),
                             "wall_s": time.perf_counter() - t0})
                print(f"{loop:12s} seed {seed} {m}: {len(alarms)} alarms in {rec.duration:g} s", flush=True)
    runs = pd.DataFrame(rows)
    summary = (runs.groupby(["loop", "method"], sort=False)
               .agg(records=("alarms", "size"), alarms=("alarms", "sum"), seconds=("duration_s", "sum"))
               .reset_index())
    summary["false_alarms_per_100s"] = 100.0 * summary.alarms / summary.seconds
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out / "runs.csv"), (summary, out / "summary.csv")])
    print(summary.to_string(index=False))
    tot, secs = int(runs.alarms.sum()), float(runs.duration_s.sum())
    print(f"all: {tot} false alarms in {secs:.0f} s ({100 * tot / secs:.2f} per 100 s)")
    print(f"wrote {out / 'runs.csv'} and {out / 'summary.csv'} ({det}, {a.tissue}, {a.snr:g} dB, {a.rate:g} Hz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
