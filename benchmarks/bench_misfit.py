"""The model-adequacy check of ``microgrip estimate`` on records of the right model (CSV).

:func:`estimators.calibration.misfit` is the calibration fit's residual RMS over the record's
model-free noise floor, per angle; ``microgrip estimate`` warns above
:data:`estimators.calibration.MISFIT`. This measures the ratio on seeded records that the model
does explain (so a warning there would be false): the paper's three samples and ``--random``
random ones (``bench_fidelity``'s samples at ``--tissue-seed``), open loop and the digital grip,
``--snr`` dB, ``--rates`` Hz, 1 s each, the fast engine and, at 2 kHz, also the control engine.

Usage::

    python benchmarks/bench_misfit.py [--random 6] [--tissue-seed 5150] [--snr 30,60] [--rates 2000,10000]
                                      [--jobs 2] [--out results/misfit.csv]
"""

from __future__ import annotations

import argparse
import hashlib
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from benchmarks.bench_fidelity import controller, tissues
from estimators.calibration import MISFIT, calibrate, misfit
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.records import record_from_frame, write_all

LOOPS = ("open-loop", "digital-grip")


def one_job(name: str, tissue, loop: str, snr: float, rate: float, engine: str) -> dict:
    from microgrip.simulate import simulate

    row = {"sample": name, "c_true": tissue.c, "k_true": tissue.k, "loop": loop, "snr_db": snr, "rate_hz": rate,
           "engine": engine, "failure": ""}
    seed = int.from_bytes(hashlib.sha256(f"{name}|{loop}|{snr}|{rate}|{engine}".encode()).digest()[:4], "big")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            df = simulate(tissue, controller(loop, 3), duration=1.0, rate=rate, noise=Noise.angles(snr, seed=seed),
                          engine=engine)
            rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
            ratio = misfit(rec, calibrate(rec))
    except MicrogripError as exc:
        row["failure"] = f"{type(exc).__name__}: {exc}"
        return row
    row["ratio_theta2"], row["ratio_theta4"] = ratio if ratio is not None else (np.nan, np.nan)
    return row


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=6, help="random samples beside the paper's three (default 6)")
    ap.add_argument("--tissue-seed", type=int, default=5150, help="seed of the random samples (default 5150)")
    ap.add_argument("--snr", type=_floats, default=(30.0, 60.0), help="SNRs, dB (default 30,60)")
    ap.add_argument("--rates", type=_floats, default=(2000.0, 10000.0), help="Hz (default 2000,10000)")
    ap.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    ap.add_argument("--out", default="results/misfit.csv", help="output CSV (default results/misfit.csv)")
    a = ap.parse_args(argv)
    from joblib import Parallel, delayed

    t0 = time.perf_counter()
    todo = [(n, t, loop, snr, rate, eng) for n, t in tissues(a.random, seed=a.tissue_seed).items() for loop in LOOPS
            for snr in a.snr for rate in a.rates for eng in (("fast", "control") if rate <= 2000 else ("fast",))]
    runs = pd.DataFrame(Parallel(n_jobs=a.jobs)(delayed(one_job)(*j) for j in todo))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out)])
    ok = runs[runs.failure == ""]
    worst = ok[["ratio_theta2", "ratio_theta4"]].max(axis=1)
    print(f"{len(runs)} records ({len(runs) - len(ok)} failed): ratio theta2 median {ok.ratio_theta2.median():.3f}, "
          f"theta4 median {ok.ratio_theta4.median():.3f}; largest {worst.max():.3f}; "
          f"above MISFIT = {MISFIT:g} (false warnings): {int((worst > MISFIT).sum())}")
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
