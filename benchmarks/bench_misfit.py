"""The model-adequacy checks of ``microgrip estimate`` on records of the right model, and on
records whose torque between samples no hold rebuilds (CSV).

Two checks, each on the calibration's output-error fit: :func:`estimators.calibration.misfit`,
its residual RMS over the record's model-free noise floor, per angle (``microgrip estimate``
warns above :data:`estimators.calibration.MISFIT`), and the residuals' whiteness
(:func:`microgrip.calibrate.whiteness`, warned above :data:`estimators.calibration.WHITENESS`).
Records the model does explain (so a warning there would be false): the paper's three samples
and ``--random`` random ones (``bench_fidelity``'s samples at ``--tissue-seed``), open loop and
the digital grip, ``--snr`` dB, ``--rates`` Hz, 1 s each, the fast engine and, at 2 kHz, also
the control engine. Records it does not (``decimated``): an open-loop multisine of 8 tones from
2 Hz to 0.42 of the record's rate, simulated at 10 times the rate and every 10th sample kept, so
that the recorded torque samples do not determine the torque between them; per record also the
fit's error in its own sigma (``z_c``, ``z_k``), to see whether a warning comes where the bias is.
Records with a sensor offset (``offset``): the open-loop records of the right model with a
constant OFFSET_SHARE of each angle's noise std added to theta2 and taken off theta4, calibrated
as ``microgrip estimate`` does (the sensors' offsets fitted when its score test asks) and with
``sensor_offset='none'`` (``z_c_none``, ``z_k_none``: what the fit gives without them). Every row
says whether the calibration fitted offsets (``sensor_offset_fitted``): on the right-model
records that is a false alarm (harmless, the bound a little wider).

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
from estimators.calibration import MISFIT, SHARE, WHITENESS, calibrate, correlated_share, misfit
from microgrip.controller import OpenLoop
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.records import record_from_frame, write_all
from microgrip.signals import Multisine

LOOPS = ("open-loop", "digital-grip", "decimated", "offset")
#: The ``offset`` records' sensor offset, as a share of each angle's noise std.
OFFSET_SHARE = 0.2
#: Oversampling of the ``decimated`` records' simulation.
DECIMATE = 10


def one_job(name: str, tissue, loop: str, snr: float, rate: float, engine: str) -> dict:
    from microgrip.simulate import simulate

    row = {"sample": name, "c_true": tissue.c, "k_true": tissue.k, "loop": loop, "snr_db": snr, "rate_hz": rate,
           "engine": engine, "failure": ""}
    seed = int.from_bytes(hashlib.sha256(f"{name}|{loop}|{snr}|{rate}|{engine}".encode()).digest()[:4], "big")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            none = None
            if loop == "decimated":
                ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 0.42 * rate, 8, offset=-1e-10, seed=3))
                df = simulate(tissue, ctrl, duration=1.0, rate=DECIMATE * rate, noise=Noise.angles(snr, seed=seed),
                              engine=engine).iloc[::DECIMATE].reset_index(drop=True)
            else:
                df = simulate(tissue, controller("open-loop" if loop == "offset" else loop, 3), duration=1.0,
                              rate=rate, noise=Noise.angles(snr, seed=seed), engine=engine)
            if loop == "offset":
                for j, name in ((1.0, "theta2"), (-1.0, "theta4")):
                    df[name] += j * OFFSET_SHARE * float(np.std(df[name] - df[f"{name}_true"]))
            rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
            cal = calibrate(rec)
            if loop == "offset":
                none = calibrate(rec, sensor_offset="none")
            ratio = misfit(rec, cal)
    except MicrogripError as exc:
        row["failure"] = f"{type(exc).__name__}: {exc}"
        return row
    row["ratio_theta2"], row["ratio_theta4"] = ratio if ratio is not None else (np.nan, np.nan)
    row["white_theta2"], row["white_theta4"] = cal.whiteness if cal.whiteness is not None else (np.nan, np.nan)
    share = correlated_share(rec, cal)
    row["share_theta2"], row["share_theta4"] = share if share is not None else (np.nan, np.nan)
    if cal.initial is not None and cal.initial_cov is not None:
        sd = np.sqrt(np.diag(cal.initial_cov))
        row["z_c"], row["z_k"] = (np.asarray(cal.initial) - [tissue.c, tissue.k]) / sd
        row["crlb_rel_c"], row["crlb_rel_k"] = sd / [tissue.c, tissue.k]
    row["sensor_offset_fitted"] = cal.sensor_offset is not None
    if none is not None and none.initial is not None and none.initial_cov is not None:
        sd = np.sqrt(np.diag(none.initial_cov))
        row["z_c_none"], row["z_k_none"] = (np.asarray(none.initial) - [tissue.c, tissue.k]) / sd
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
            for snr in a.snr for rate in a.rates
            for eng in (("fast", "control") if rate <= 2000 and loop != "offset" else ("fast",))]
    runs = pd.DataFrame(Parallel(n_jobs=a.jobs)(delayed(one_job)(*j) for j in todo))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out)])
    ok = runs[runs.failure == ""]
    right = ok[~ok.loop.isin(["decimated", "offset"])]
    for label, part in (("right model", right), ("decimated", ok[ok.loop == "decimated"])):
        if not len(part):
            continue
        worst = part[["ratio_theta2", "ratio_theta4"]].max(axis=1)
        white = part[["white_theta2", "white_theta4"]].to_numpy()
        share = part[["share_theta2", "share_theta4"]].to_numpy()
        flagged = ((white > WHITENESS) & (share > SHARE)).any(axis=1)
        zmax = part[["z_c", "z_k"]].abs().max(axis=1).to_numpy()
        warned = flagged | (worst.to_numpy() > MISFIT)
        print(f"{label}: {len(part)} records; ratio theta2 median {part.ratio_theta2.median():.3f}, theta4 median "
              f"{part.ratio_theta4.median():.3f}, largest {worst.max():.3f}, above MISFIT = {MISFIT:g}: "
              f"{int((worst > MISFIT).sum())}; residual autocorrelation median {np.nanmedian(share.max(axis=1)):.3g}, "
              f"largest {np.nanmax(share):.3g}, flagged (whiteness > {WHITENESS:g} and autocorrelation > {SHARE:g}): "
              f"{int(flagged.sum())}; fit |z| > 3: {int((zmax > 3).sum())}, of which warned: "
              f"{int(((zmax > 3) & warned).sum())}; sensor offsets fitted: {int(part.sensor_offset_fitted.sum())}")
    off = ok[ok.loop == "offset"]
    if len(off):
        z = off[["z_c", "z_k"]].abs().max(axis=1)
        zn = off[["z_c_none", "z_k_none"]].abs().max(axis=1)
        print(f"offset ({OFFSET_SHARE:g} of the noise std): {len(off)} records; offsets fitted on "
              f"{int(off.sensor_offset_fitted.sum())}; largest |z| of c, k with the calibration: median "
              f"{z.median():.3g}, max {z.max():.3g}, above 3: {int((z > 3).sum())}; with sensor_offset='none': median "
              f"{zn.median():.3g}, max {zn.max():.3g}, above 3: {int((zn > 3).sum())}")
    print(f"({len(runs) - len(ok)} records failed)")
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
