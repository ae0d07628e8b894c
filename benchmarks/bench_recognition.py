"""Tissue recognition: classification (full models vs Kelvin-Voigt alone), model selection, change detection.

The library (:data:`LIBRARY`) holds four classes whose Kelvin-Voigt-equivalent parameters overlap
by design: every class is matched to the same linear sample (c = 3e-5 N s/m, k = 8e-4 N/m) at a
typical compression of :data:`DELTA` = 1 um, and they differ only by their nonlinearity
(Hunt-Crossley n = 1.5 and 2) or their relaxation (Zener, Maxwell time 5 ms, inside the
excitation band):

* ``liver``: Kelvin-Voigt c, k;
* ``fat``: Hunt-Crossley n = 1.5, k = k_KV delta^(1-n), b = c_KV delta^-n;
* ``cartilage``: Hunt-Crossley n = 2, matched the same way;
* ``kidney``: Zener k_e = k_KV, c_m = c_KV, k_m = c_m / 5 ms.

Each record draws a class (in turn), a sample from the class's log-normal spread (every
parameter, 1 sigma ``log(1 + spread)``), a loop (open loop: a multisine torque on jaw 2; closed
loop: the digital safe grip with a multisine added) and white angle noise at 40 dB. Per record:

* **classification with the full models**: :func:`estimators.classify.classify` with the
  library, at the end of the record (one checkpoint: the whole record). Misclassified: the label
  is not the true class (``unknown`` and ``undecided`` count as misclassified, and are counted
  separately too);
* **classification with Kelvin-Voigt alone** (the anchor's "linear parameters only"): the
  Kelvin-Voigt output-error fit of the record, scored against each class's Kelvin-Voigt-equivalent
  distribution (a Gaussian in log c, log k, its mean and covariance estimated from the *other*
  records of that class and loop: leave-one-out, so no record trains its own classifier), with
  the fit's covariance added (the same Laplace score as the classifier). Misclassified: the
  argmax is not the true class;
* **model selection**: the BIC ranking of :func:`estimators.select.select_model` (the same
  criterion, :func:`estimators.select._criteria`) applied to the classifier's own fits of the three
  models on the whole record (its fit budget, ``max_nfev=30``, instead of ``select_model``'s
  default: one set of fits per record, half the cost); correct when the true model is ranked first.

Change detection: tissue-switch records (the digital safe grip, Kelvin-Voigt samples, the
sample switched from a ``liver`` draw to a stiffer, less viscous draw, c = 8.4e-6 N s/m,
k = 2.5e-3 N/m, at the middle of the record), each run through ``rls``, ``kf`` and ``ekf`` with
:class:`estimators.detect.Detector` on its defaults (thresholds from 1 false alarm per 1000 s).
Delay: first alarm at or after ``switch - LEAD`` minus the switch time (the regression's centred
smoothing window sees the switch ~2-3 ms early; missed when there is none). False alarms: alarms
before ``switch - LEAD``, per 100 s of the constant tissue the detector decides on (after its
warm-up and reference).

Measured (seed 0, ``--records 80 --switches 0``, stopped after the first 24 records: 12 open,
12 closed loop): misclassified with the full models 0/24, model selection 24/24, ~30 s of
classification per record. Before the Hunt-Crossley start fix (``estimators.oe._positive_start``
put every start on n = 1) the same seed gave 2/19 misclassified (both ``fat``, ``unknown``) and
18/19 selection. The Kelvin-Voigt-only column needs >= 3 other records per class and loop
(leave-one-out), i.e. >= 32 records, to mean anything.

Outputs (``--out``, via :func:`microgrip.records.write_all`): ``runs.csv`` (one row per
classification record), ``changes.csv`` (one row per switch record and method) and
``summary.csv``. Usage::

    python benchmarks/bench_recognition.py [--records 200] [--switches 20] [--duration 1.0]
                                           [--rate 4000] [--out results/recognition]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

import estimators
from benchmarks.bench_detection import LEAD
from estimators.calibration import calibrate
from estimators.classify import _log_gauss, _model_terms, classify
from estimators.detect import Detector
from estimators.library import Library, TissueClass
from estimators.runner import run
from estimators.select import _criteria
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.params import Tissue, TissueSchedule
from microgrip.records import record_from_frame, write_all
from microgrip.signals import Multisine
from microgrip.simulate import simulate
from microgrip.tissue import HuntCrossley, TissueModel, Zener

SNR_DB = 40.0
#: Typical compression at which the classes are matched to one linear sample, m.
DELTA = 1e-6
C_KV, K_KV = 3e-5, 8e-4  # N s/m, N/m
SPREAD = 0.10
#: Estimators of the tissue-switch records (each with change detection on its defaults).
CHANGE_METHODS = ("rls", "kf", "ekf")
#: Maxwell relaxation time of the Zener class, s.
TAU_ZENER = 5e-3
LOOPS = ("open", "closed")
#: The torque hold of each loop's records, known by construction (what ``calibrate`` would infer):
#: a continuous multisine in open loop, the digital controller's zero-order hold in closed loop.
HOLD = {"open": "cubic", "closed": "zoh"}


def library() -> Library:
    """The four classes (module docstring), spread 10 % each."""
    d = DELTA
    classes = (
        TissueClass("liver", Tissue(c=C_KV, k=K_KV), SPREAD),
        TissueClass("fat", HuntCrossley(k=K_KV * d ** (1 - 1.5), b=C_KV * d ** -1.5, n=1.5), SPREAD),
        TissueClass("cartilage", HuntCrossley(k=K_KV * d ** (1 - 2.0), b=C_KV * d ** -2.0, n=2.0), SPREAD),
        TissueClass("kidney", Zener(k_e=K_KV, k_m=C_KV / TAU_ZENER, c_m=C_KV), SPREAD),
    )
    return Library(classes, "bench_recognition")


def draw(cls: TissueClass, rng: np.random.Generator) -> TissueModel:
    """A sample of the class: every parameter log-normal, 1 sigma log(1 + spread), independently."""
    p = cls.tissue.as_array()
    q = p * np.exp(rng.normal(0.0, math.log1p(cls.spread), len(p)))
    if cls.model == "hunt-crossley":
        q[2] = min(max(q[2], 1.0), 2.5)  # n is bounded to [1, 2.5] by the model
    return type(cls.tissue).from_array(q)


def controller(loop: str, seed: int):
    if loop == "open":
        return OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed))
    return SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=seed), discrete=True)


def record_of(tissue, loop: str, seed: int, duration: float, rate: float, source: str):
    df = simulate(tissue, controller(loop, seed), duration=duration, rate=rate, noise=Noise.angles(SNR_DB, seed=seed))
    return record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=source)


def classification_runs(n_records: int, duration: float, rate: float, seed: int,
                        partial: Path | None = None) -> pd.DataFrame:
    lib = library()
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_records):
        cls = lib.classes[i % len(lib.classes)]
        loop = LOOPS[(i // len(lib.classes)) % len(LOOPS)]
        tissue = draw(cls, rng)
        s = seed * 100_003 + i
        row = {"record": i, "true": cls.label, "true_model": cls.model, "loop": loop, "seed": s,
               **{f"true.{k}": v for k, v in tissue.as_params().items()}}
        t0 = time.perf_counter()
        try:
            rec = record_of(tissue, loop, s, duration, rate, f"{cls.label}, {loop} loop, seed {s}")
            row["t_sim_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            r = classify(rec, lib, hold=HOLD[loop], at=np.array([rec.n - 1]))
            row["t_classify_s"] = time.perf_counter() - t0
            fits = r.fits[-1]
            bic = {m: _criteria(f)[2] for m, f in fits.items()}
            row.update({f"bic.{m}": b for m, b in bic.items()})
            row["selected"] = min(bic, key=bic.get) if bic else ""
            row["selection_ok"] = row["selected"] == cls.model
            kv = fits.get("kelvin-voigt")
            if kv is not None:
                row["kv.c"], row["kv.k"] = (float(v) for v in kv.params)
                _, th, C, _ = _model_terms(kv)
                row["kv.logc"], row["kv.logk"] = th
                row["kv.C00"], row["kv.C01"], row["kv.C11"] = C[0, 0], C[0, 1], C[1, 1]
            label, p = r.final
            row["label"], row["p_label"] = label, p
            for c, pc in zip(r.labels, r.prob[-1], strict=True):
                row[f"p_{c}"] = float(pc)
            row["reason"] = r.reason[-1]
            row["error"] = ""
        except MicrogripError as exc:
            row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        rows.append(row)
        if partial is not None:  # progress on disk: a long run interrupted still leaves its records
            pd.DataFrame(rows).to_csv(partial, index=False)
        print(f"  record {i + 1}/{n_records}: {cls.label:9s} {loop:6s} -> {row.get('label', '-'):9s} "
              f"selected {row.get('selected', '-')}", file=sys.stderr, flush=True)
    runs = pd.DataFrame(rows)
    return kv_only(runs, lib)


def kv_only(runs: pd.DataFrame, lib: Library) -> pd.DataFrame:
    """Add ``kv_label``: the Kelvin-Voigt-only Bayesian classifier, leave-one-out per class and loop."""
    runs = runs.copy()
    runs["kv_label"] = ""
    if "kv.logc" not in runs:
        return runs
    ok = runs["kv.logc"].notna()
    for i in runs.index[ok]:
        th = runs.loc[i, ["kv.logc", "kv.logk"]].to_numpy(float)
        C = np.array([[runs.at[i, "kv.C00"], runs.at[i, "kv.C01"]], [runs.at[i, "kv.C01"], runs.at[i, "kv.C11"]]])
        scores = {}
        for c in lib.labels:
            peers = runs[ok & (runs.true == c) & (runs.loop == runs.at[i, "loop"]) & (runs.index != i)]
            if len(peers) < 3:
                continue
            x = peers[["kv.logc", "kv.logk"]].to_numpy(float)
            S = np.cov(x.T) + np.eye(2) * 1e-12
            scores[c] = _log_gauss(th, x.mean(axis=0), S + C)[0]
        if scores:
            runs.at[i, "kv_label"] = max(scores, key=scores.get)
    return runs


def change_runs(n_switch: int, duration: float, rate: float, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed + 7)
    first_cls = TissueClass("liver", Tissue(c=C_KV, k=K_KV), SPREAD)
    second_cls = TissueClass("stiff", Tissue(c=8.4e-6, k=2.5e-3), SPREAD)
    rows = []
    total = 2.0 * duration
    at = duration
    for i in range(n_switch):
        a, b = draw(first_cls, rng), draw(second_cls, rng)
        s = seed * 100_003 + 50_000 + i
        t0 = time.perf_counter()
        df = simulate(TissueSchedule.switch(a, b, at), controller("closed", s), duration=total, rate=rate,
                      noise=Noise.angles(SNR_DB, seed=s))
        rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"switch, seed {s}")
        t_sim = time.perf_counter() - t0
        det = Detector()
        # one calibration for the three estimators (as `estimate` makes for each); no audit: the
        # alarms are the result here, and the audit would re-run the detector on 8 replicas
        cal = calibrate(rec)
        for method in CHANGE_METHODS:
            t0 = time.perf_counter()
            hist = run(estimators.create(method), rec, calibration=cal, detect=det, bound=False, audit=False)
            alarms = np.asarray(hist.attrs["alarms_s"], float)
            # the regression's centred smoothing window sees the switch a few ms early: an alarm
            # within LEAD before it is the switch's (a negative delay), as in bench_detection
            after = alarms[alarms >= at - LEAD]
            before = alarms[alarms < at - LEAD]
            rows.append({"record": i, "method": method, "seed": s, "switch_s": at, "t_sim_s": t_sim,
                         "t_run_s": time.perf_counter() - t0, "constant_s": at - LEAD - det.warmup_s - det.reference_s,
                         "false_alarms": int(before.size), "detected": bool(after.size),
                         "delay_s": float(after[0] - at) if after.size else math.nan,
                         "alarms_after": int(after.size), "alarms_s": " ".join(f"{x:.4f}" for x in alarms)})
        print(f"  switch {i + 1}/{n_switch}: " + ", ".join(
            f"{r['method']} delay {r['delay_s'] * 1e3:.1f} ms, {r['false_alarms']} false"
            for r in rows[-len(CHANGE_METHODS):]),
            file=sys.stderr, flush=True)
    return pd.DataFrame(rows)


def summarise(runs: pd.DataFrame, changes: pd.DataFrame) -> pd.DataFrame:
    rows = []
    ok = runs[runs.error == ""] if "error" in runs else runs
    for loop in (*LOOPS, "all") if len(runs) else ():  # (--records 0: switch records only)
        r = ok if loop == "all" else ok[ok.loop == loop]
        n = len(r)
        if n == 0:
            continue
        rows.append({"what": "classification", "loop": loop, "n": n,
                     "misclassified_full": float(np.mean(r.label != r.true)),
                     "misclassified_kv_only": float(np.mean(r.kv_label != r.true)),
                     "unknown": float(np.mean(r.label == "unknown")),
                     "undecided": float(np.mean(r.label == "undecided")),
                     "selection_accuracy": float(np.mean(r.selection_ok.astype(bool))),
                     "failures": int(len(runs[runs.loop == loop]) - n) if loop != "all" else int(len(runs) - n)})
    # (no switch records with --switches 0: an empty table without columns)
    for method, c in (changes.groupby("method", sort=False) if len(changes) else ()):
        rows.append({"what": "change", "loop": "closed", "method": method, "n": len(c),
                     "detected": float(c.detected.mean()),
                     "median_delay_ms": float(np.nanmedian(c.delay_s) * 1e3) if c.detected.any() else math.nan,
                     "p90_delay_ms": float(np.nanpercentile(c.delay_s, 90) * 1e3) if c.detected.any() else math.nan,
                     "false_alarms_per_100s": float(100.0 * c.false_alarms.sum() / c.constant_s.sum())})
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=200, help="classification records (default 200)")
    ap.add_argument("--switches", type=int, default=20, help="tissue-switch records (default 20)")
    ap.add_argument("--duration", type=float, default=1.0, help="record length, s (switch records: twice it)")
    ap.add_argument("--rate", type=float, default=4000.0, help="sample rate, Hz (default 4 kHz)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/recognition", help="output folder")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        runs = classification_runs(args.records, args.duration, args.rate, args.seed, out / "runs.partial.csv")
        changes = change_runs(args.switches, args.duration, args.rate, args.seed)
    summary = summarise(runs, changes)
    write_all([(runs, out / "runs.csv"), (changes, out / "changes.csv"), (summary, out / "summary.csv")])
    (out / "runs.partial.csv").unlink(missing_ok=True)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(summary.to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print(f"wall time {time.perf_counter() - t0:.0f} s; wrote {out}/runs.csv, changes.csv, summary.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
