"""Speed and accuracy of the augmented-state EKF and UKF, against baselines in the same process (CSV).

Speed (``speed``): samples/s of ``run_batch`` (the compiled loop: Kelvin-Voigt, 10 kHz, the default
step: 2 Radau steps per sample) started from ``w0`` (the filter alone) and from the record (with the initial
output-error window), and of ``update()`` per sample; baselines in the same process: filterpy's
``KalmanFilter`` loop (2 states, ``predict(); update(z)``, the reference of
``benchmarks/bench_estimators.py``) and the compiled plain simulation (``integrate.record_core``,
what one Radau step per sample costs). Wall-clock and CPU (process) time, best of ``--repeat``;
the ratios to the baselines are the machine-independent figures.

Accuracy (``accuracy``): Monte-Carlo over noise seeds on the records of
:mod:`benchmarks._filter_records` (open loop, the simulator's safe grip, a digital safe grip with
held torques), each calibrated as the runner does (:func:`estimators.calibration.calibrate`, hold
known or inferred; noise-free records with the model-free noise floor only, i.e. no CRLB), its
Cramér-Rao bound the output-error fit's on the whole record. Per run: the
estimate, its std, the error in CRLBs, the 2-sigma coverage (in SI with the reported covariance,
and in log p), divergences. The summary groups by configuration: median efficiency
(|error| / sqrt(CRLB), where the CRLB is below 10 %), coverage, median sigma/CRLB, divergences.

Grid (``grid``): the same over log-uniform tissues (c 1e-11..1e-2 N s/m, k 1e-6..1e-2 N/m), all
record kinds, 30/40/60 dB and noise-free, 2 and 10 kHz: what counts there is that nothing
diverges or crashes.

Usage::

    python benchmarks/bench_augmented.py speed [--samples 40000] [--repeat 3] [--out speed.csv]
    python benchmarks/bench_augmented.py accuracy [--kinds open,grip,digital] [--rates 10000,2000]
        [--snr 40] [--seeds 20] [--tissues realistic,case1,case2,case3] [--duration 4] [--hold known] [--out runs.csv]
        [--summary summary.csv]
    python benchmarks/bench_augmented.py grid [--n-tissues 8] [--snrs 30,40,60,clean] [--seeds 1]
        [--duration 1] [--out grid.csv] [--summary grid_summary.csv]
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
import traceback

import numpy as np
import pandas as pd

from benchmarks._filter_records import HOLD_OF, KINDS, log_uniform_tissues, make_record
from estimators.augmented import AugmentedEKF, AugmentedUKF
from estimators.base import Context
from microgrip.errors import DivergedError, MicrogripError
from microgrip.params import PAPER_CASES, GripperParams, Tissue

FILTERS = {"ekf": AugmentedEKF, "ukf": AugmentedUKF,
           "ukf-merwe": functools.partial(AugmentedUKF, points="merwe"),
           "ukf-auto": functools.partial(AugmentedUKF, points="auto"),
           "ukf-simplex": functools.partial(AugmentedUKF, points="simplex")}
#: The realistic sample and the paper's three.
PAPER_TISSUES = {"realistic": Tissue(3e-5, 8e-4), "case1": PAPER_CASES[1], "case2": PAPER_CASES[2],
                 "case3": PAPER_CASES[3]}
#: Efficiency is reported where the record's relative CRLB is below this.
CRLB_LIMIT = 0.10


# ---------------------------------------------------------------------------------------------
# speed
# ---------------------------------------------------------------------------------------------
def _best(fn, repeat: int) -> tuple[float, float]:
    """(best wall, best CPU) seconds of ``fn()`` over ``repeat`` calls."""
    wall = cpu = math.inf
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - w0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def _filterpy_kf(n: int) -> None:
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(0)
    z = rng.normal(size=(n, 1))
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.array([[1.0, 1e-4], [0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0]])
    kf.P = np.eye(2)
    kf.Q = 1e-6 * np.eye(2)
    kf.R = np.eye(1)
    for i in range(n):
        kf.predict()
        kf.update(z[i])


def speed(args) -> pd.DataFrame:
    from estimators.calibration import calibrate
    from microgrip import integrate as I

    tis = PAPER_TISSUES["realistic"]
    duration = (args.samples - 1) / 10_000.0
    rec = make_record("open", tis, 10_000.0, duration, 40.0, 0)
    cal = calibrate(rec, hold="cubic")
    ctx = Context(GripperParams(), rec.dt, tuple(rec.theta[0]), cal)
    n = rec.n
    rows = []

    def row(what, wall, cpu, samples):
        rows.append({"what": what, "samples": samples, "wall_s": wall, "cpu_s": cpu,
                     "samples_per_s_wall": samples / wall, "samples_per_s_cpu": samples / cpu})
        print(f"{what:34s} {samples / wall:12,.0f} samples/s wall {samples / cpu:12,.0f} cpu", flush=True)

    # baselines
    n_kf = min(n, 20_000)
    _filterpy_kf(10)
    row("baseline filterpy KalmanFilter", *_best(lambda: _filterpy_kf(n_kf), args.repeat), n_kf)
    p = tis.as_array()
    gp = GripperParams().as_array()
    sc = I.default_scale(tis.model_id, p, gp)
    ys_out = np.empty((n, 4))
    s_out = np.empty((1, 4, 6))

    def simulate_plain():
        ws = I.make_workspace(4, 2)
        I.record_core(np.zeros(4), np.ascontiguousarray(rec.tau), 3, rec.dt, 1, tis.model_id, p, gp, sc, 0, ys_out,
                      s_out, ws)

    simulate_plain()
    row("baseline plain Radau simulation", *_best(simulate_plain, args.repeat), n)
    for name in args.filters.split(","):
        cls = FILTERS[name]
        for label, kw in (("from w0", {"w0": (tis.c, tis.k), "log_std0": 0.1}), ("from the record", {})):
            est = cls(**kw)

            def run(est=est):
                est.reset(ctx)
                est.run_batch(rec.t, rec.theta, rec.tau)

            run()  # compile outside the timing
            row(f"{name} run_batch {label}", *_best(run, args.repeat), n)
        est = cls(w0=(tis.c, tis.k), log_std0=0.1)
        m = min(n, 5000)

        def loop(est=est, m=m):
            est.reset(ctx)
            for i in range(m):
                est.update(rec.t[i], rec.theta[i], rec.tau[i])
                _ = est.estimate, est.covariance, est.residual

        loop()
        row(f"{name} update() per sample", *_best(loop, args.repeat), m)
    df = pd.DataFrame(rows)
    kf = df.loc[df.what == "baseline filterpy KalmanFilter", "samples_per_s_cpu"].iloc[0]
    df["x_filterpy_kf"] = df["samples_per_s_cpu"] / kf
    return df


# ---------------------------------------------------------------------------------------------
# accuracy
# ---------------------------------------------------------------------------------------------
def _calibration(rec, kind: str, hold_mode: str, clean: bool):
    from estimators.calibration import calibrate

    hold = HOLD_OF[kind] if hold_mode == "known" or clean else None
    # noise-free records: the model-free noise floor (0: the filters floor it at 1e-9 of the
    # angles' RMS); the output-error calibration of such a record spends ~100 s in its fallback grid
    return calibrate(rec, GripperParams(), hold=hold, fit=not clean)


def run_one(kind: str, label: str, tis: Tissue, rate: float, snr, seed: int, duration: float, hold_mode: str,
            filters=("ekf", "ukf")) -> list[dict]:
    """All filters on one record: one row each."""
    from estimators.bounds import crlb_history

    base = {"kind": kind, "tissue": label, "c_true": tis.c, "k_true": tis.k, "rate": rate,
            "snr_db": "clean" if snr is None else snr, "seed": seed, "duration": duration}
    try:
        rec = make_record(kind, tis, rate, duration, snr, seed)
        t0 = time.perf_counter()
        cal = _calibration(rec, kind, hold_mode, snr is None)
        crlb = crlb_history(rec, GripperParams(), cal, np.array([rec.n - 1]))[0]  # NaN without a fit
        t_cal = time.perf_counter() - t0
    except Exception as exc:  # the record or its calibration: not the filters' result
        return [{**base, "filter": f, "status": "no record", "message": f"{type(exc).__name__}: {exc}"}
                for f in filters]
    truth = np.array([tis.c, tis.k])
    out = []
    for f in filters:
        row = {**base, "filter": f, "hold": cal.hold, "sigma_theta": cal.sigma_theta[0], "calibration_s": t_cal,
               "c_crlb": crlb[0], "k_crlb": crlb[1],
               "oe_c": cal.initial[0] if cal.initial else np.nan, "oe_k": cal.initial[1] if cal.initial else np.nan}
        est = FILTERS[f]()
        est.reset(Context(GripperParams(), rec.dt, tuple(rec.theta[0]), cal))
        t0 = time.perf_counter()
        try:
            res = est.run_batch(rec.t, rec.theta, rec.tau)
        except DivergedError as exc:
            out.append({**row, "status": "diverged", "message": str(exc)})
            continue
        except MicrogripError as exc:
            out.append({**row, "status": "error", "message": f"{type(exc).__name__}: {exc}"})
            continue
        except Exception as exc:  # a traceback is a bug: keep it
            out.append({**row, "status": "crash", "message": "".join(traceback.format_exception_only(exc)).strip()})
            continue
        w = res.estimate[-1]
        sd = np.sqrt(np.diag(res.covariance[-1]))
        lsd = np.sqrt(np.diag(est.log_covariance))
        for j, q in enumerate(("c", "k")):
            row[q] = w[j]
            row[f"{q}_sd"] = sd[j]
            row[f"{q}_logsd"] = lsd[j]
            row[f"{q}_err_crlb"] = (w[j] - truth[j]) / crlb[j]
            row[f"{q}_crlb_rel"] = crlb[j] / truth[j]
            row[f"{q}_sd_crlb"] = sd[j] / crlb[j]
            row[f"{q}_covered"] = bool(abs(w[j] - truth[j]) <= 2 * sd[j])
            row[f"{q}_log_covered"] = bool(abs(math.log(w[j] / truth[j])) <= 2 * lsd[j])
        row.update(status="ok", filter_s=time.perf_counter() - t0, outliers=est.outliers,
                   undetermined=",".join(est.initialisation.get("undetermined", ())),
                   start=est.initialisation.get("how", ""))
        out.append(row)
    return out


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (kind, rate, snr, tissue, filter): median efficiency, coverage, sigma/CRLB, failures."""
    keys = ["kind", "rate", "snr_db", "tissue", "filter"]
    rows = []
    for key, g in df.groupby(keys, sort=False):
        ok = g[g.status == "ok"]
        r = dict(zip(keys, key, strict=True))
        r.update(runs=len(g), diverged=int((g.status == "diverged").sum()),
                 errors=int(g.status.isin(["error", "crash"]).sum()), no_record=int((g.status == "no record").sum()))
        for q in ("c", "k"):
            if len(ok):
                rel = ok[f"{q}_crlb_rel"]
                r[f"{q}_crlb_rel"] = float(rel.median())
                eff = ok.loc[rel < CRLB_LIMIT, f"{q}_err_crlb"].abs()
                r[f"{q}_efficiency"] = float(eff.median()) if len(eff) else np.nan
                r[f"{q}_coverage"] = float(ok[f"{q}_covered"].mean())
                r[f"{q}_log_coverage"] = float(ok[f"{q}_log_covered"].mean())
                r[f"{q}_sd_crlb"] = float(ok[f"{q}_sd_crlb"].median())
        rows.append(r)
    return pd.DataFrame(rows)


def _configs(args, tissues: dict[str, Tissue], snrs) -> list[tuple]:
    kinds = args.kinds.split(",")
    for k in kinds:
        if k not in KINDS:
            raise SystemExit(f"unknown record kind {k!r}; choose from {', '.join(KINDS)}")
    rates = [float(r) for r in args.rates.split(",")]
    return [(kind, label, tis, rate, snr, seed) for kind in kinds for rate in rates for snr in snrs
            for label, tis in tissues.items() for seed in range(args.seeds)]


def _parse_snr(text: str):
    return None if text.strip() in ("clean", "none", "inf") else float(text)


def _run_all(configs, args) -> pd.DataFrame:
    rows = []
    t0 = time.perf_counter()
    for i, (kind, label, tis, rate, snr, seed) in enumerate(configs):
        got = run_one(kind, label, tis, rate, snr, seed, args.duration, args.hold, tuple(args.filters.split(",")))
        rows += got
        msg = " ".join(f"{r['filter']}:{r['status']}" + (f" c {r['c_err_crlb']:+.1f} k {r['k_err_crlb']:+.1f}"
                                                          if r["status"] == "ok" else "") for r in got)
        print(f"[{i + 1}/{len(configs)} {time.perf_counter() - t0:.0f} s] {kind} {label} {rate:g} Hz "
              f"{'clean' if snr is None else snr} seed {seed}: {msg}", flush=True)
    return pd.DataFrame(rows)


def _print_summary(summary: pd.DataFrame) -> None:
    cols = ["kind", "rate", "snr_db", "tissue", "filter", "runs", "diverged", "errors"]
    for q in ("c", "k"):
        cols += [f"{q}_crlb_rel", f"{q}_efficiency", f"{q}_coverage", f"{q}_log_coverage", f"{q}_sd_crlb"]
    cols = [c for c in cols if c in summary.columns]
    with pd.option_context("display.width", 250, "display.max_columns", 40, "display.max_rows", 500):
        print(summary[cols].to_string(index=False, float_format=lambda v: f"{v:.3g}"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sp = sub.add_parser("speed", help="samples/s against baselines")
    sp.add_argument("--samples", type=int, default=40_000)
    sp.add_argument("--repeat", type=int, default=3)
    sp.add_argument("--filters", default="ekf,ukf", help=f"comma-separated, of {', '.join(FILTERS)}")
    sp.add_argument("--out")
    for name in ("accuracy", "grid"):
        a = sub.add_parser(name)
        a.add_argument("--kinds", default=",".join(KINDS))
        a.add_argument("--rates", default="10000,2000")
        a.add_argument("--seeds", type=int, default=20 if name == "accuracy" else 1)
        a.add_argument("--duration", type=float, default=4.0 if name == "accuracy" else 1.0)
        a.add_argument("--hold", choices=("known", "infer"), default="known",
                       help="the calibration's torque hold: the record kind's (known) or inferred")
        a.add_argument("--filters", default="ekf,ukf", help=f"comma-separated, of {', '.join(FILTERS)}")
        a.add_argument("--out")
        a.add_argument("--summary")
        if name == "accuracy":
            a.add_argument("--snr", default="40")
            a.add_argument("--tissues", default=",".join(PAPER_TISSUES))
        else:
            a.add_argument("--snrs", default="30,40,60,clean")
            a.add_argument("--n-tissues", type=int, default=8)
            a.add_argument("--tissue-seed", type=int, default=1)
    args = ap.parse_args(argv)
    unknown = [f for f in args.filters.split(",") if f not in FILTERS]
    if unknown:
        raise SystemExit(f"unknown filter {', '.join(unknown)}; choose from {', '.join(FILTERS)}")
    if args.cmd == "speed":
        df = speed(args)
        print(f"(ratios to filterpy's KalmanFilter loop, CPU time: "
              f"{', '.join(f'{w}: {x:.2f}' for w, x in zip(df.what, df.x_filterpy_kf, strict=True))})")
        if args.out:
            df.to_csv(args.out, index=False)
        return 0
    if args.cmd == "accuracy":
        tissues = {t: PAPER_TISSUES[t] for t in args.tissues.split(",")}
        snrs = [_parse_snr(s) for s in args.snr.split(",")]
    else:
        tissues = {f"c={t.c:.2g},k={t.k:.2g}": t
                   for t in log_uniform_tissues(args.n_tissues, args.tissue_seed)}
        snrs = [_parse_snr(s) for s in args.snrs.split(",")]
    df = _run_all(_configs(args, tissues, snrs), args)
    if args.out:
        df.to_csv(args.out, index=False)
    summary = summarise(df)
    _print_summary(summary)
    if args.summary:
        summary.to_csv(args.summary, index=False)
    bad = df[df.status.isin(["diverged", "error", "crash"])]
    for _, r in bad.iterrows():
        print(f"{r['filter']} {r['status']}: {r['kind']} {r['tissue']} {r['rate']:g} Hz {r['snr_db']} seed "
              f"{r['seed']}: {r['message']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
