"""The estimate-aware safe grip against the fixed one on random tissues (issue 10, item 2).

For each of ``--tissues`` random Kelvin-Voigt samples (k log-uniform over 1e-4..1e-2 N/m, c over
1e-6..1e-3 N s/m; seeded), a ``--duration`` s record at ``--rate`` Hz with white angle noise at
``--snr`` dB (fed back: every controller here is digital and reads the noisy angles) under:

* ``adaptive``: :class:`microgrip.adaptive.AdaptiveGrip` with ``force_max = --force-max`` (defaults);
* ``fixed``: ``SafeGrip(discrete=True)`` at its defaults (th4_ref = -5e-6 rad, no dither);
* ``fixed-dither``: the same with the adaptive grip's full dither (``Multisine(2e-11, 2, 200, 8)``)
  added to tau2: what estimating c with the fixed grip takes.

Per record: the peak |force_true| / F over the whole record, whether the grip was reached
(:func:`~microgrip.adaptive.dithered_grip_status`, the dither taken out of the judged torque; the
fixed grip's own status for ``fixed``), and the final c, k of
``estimators.runner.run(estimators.create("oe"), record)`` on the recorded angles and torques:
relative error, error / CRLB, error / sigma and whether |error| <= 2 sigma. ``summary.csv`` per
controller and per relaxation-time class (c / k below or above ``--slow`` s: a Kelvin-Voigt
sample creeps towards its static deformation with that time constant, so a record of a few
seconds cannot hold a steady grip on the slow ones).

Usage::

    python benchmarks/bench_adaptive_grip.py [--tissues 50] [--duration 3] [--force-max 1.5e-9] [--snr 40]
                                             [--rate 10000] [--only 0,2] [--jobs 1] [--out results/adaptive_grip]
"""

from __future__ import annotations

import argparse
import hashlib
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

import estimators
from estimators.runner import run
from microgrip.adaptive import AdaptiveGrip, dithered_grip_status
from microgrip.controller import SafeGrip
from microgrip.errors import MicrogripError
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame, write_all

TISSUE_SEED = 20261010
CONTROLLERS = ("adaptive", "fixed", "fixed-dither")


def tissues(n: int) -> list[Tissue]:
    """``n`` seeded Kelvin-Voigt samples: k log-uniform 1e-4..1e-2 N/m, c log-uniform 1e-6..1e-3 N s/m."""
    rng = np.random.default_rng(TISSUE_SEED)
    return [Tissue(c=float(10 ** rng.uniform(-6, -3)), k=float(10 ** rng.uniform(-4, -2))) for _ in range(n)]


def controller(name: str, force_max: float):
    if name == "adaptive":
        return AdaptiveGrip(force_max=force_max)
    if name == "fixed":
        return SafeGrip(discrete=True)
    return SafeGrip(discrete=True, excitation=AdaptiveGrip(force_max=force_max).dither)


def one_job(i: int, tissue: Tissue, name: str, force_max: float, duration: float, rate: float, snr: float) -> dict:
    from microgrip.simulate import simulate

    row = {"tissue": i, "c_true": tissue.c, "k_true": tissue.k, "relax_s": tissue.c / tissue.k, "controller": name,
           "failure": ""}
    seed = int.from_bytes(hashlib.sha256(f"{i}|{snr}|{rate}".encode()).digest()[:4], "big")  # shared by the loops
    ctrl = controller(name, force_max)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            df = simulate(tissue, ctrl, duration=duration, rate=rate, noise=Noise.angles(snr, seed=seed))
    except MicrogripError as exc:
        row["failure"] = f"simulate: {type(exc).__name__}: {exc}"
        return row
    row["sim_s"] = time.perf_counter() - t0
    row["peak_ratio"] = float(np.abs(df["force_true"]).max() / force_max)
    row["final_force_ratio"] = float(np.abs(df["force_true"].iloc[-len(df) // 10:].mean()) / force_max)
    if name == "adaptive":
        status = df.attrs["grip"]
    elif name == "fixed-dither":
        exc = ctrl.excitation(df["t"].to_numpy())
        status = dithered_grip_status(ctrl, df["t"].to_numpy(), df["theta4_true"].to_numpy(),
                                      df["tau2"].to_numpy() - exc, df["u_true"].to_numpy(), 2.0)
    else:
        status = df.attrs["grip"]
    row.update(reached=bool(status["reached"]), status=status["status"])
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"tissue {i} {name}")
            h = run(estimators.create("oe"), rec)
    except MicrogripError as exc:
        row["failure"] = f"oe: {type(exc).__name__}: {exc}"
        return row
    row["oe_s"] = time.perf_counter() - t0
    last = h.iloc[-1]
    for p in ("c", "k"):
        truth = getattr(tissue, p)
        err = float(last[p] - truth)
        sd, bound = float(last[f"{p}_std"]), float(last[f"{p}_crlb"])
        row.update({f"{p}_hat": float(last[p]), f"{p}_rel_err": err / truth, f"{p}_std": sd, f"{p}_crlb": bound,
                    f"{p}_err_over_crlb": err / bound, f"{p}_z": err / sd, f"{p}_within_2sd": bool(abs(err) <= 2 * sd)})
    return row


def summarise(runs: pd.DataFrame, slow: float) -> pd.DataFrame:
    out = []
    runs = runs.assign(relax=np.where(runs["relax_s"] < slow, f"c/k < {slow:g} s", f"c/k >= {slow:g} s"))
    for (name, cls), g in [*((k, g) for k, g in runs.groupby(["controller", "relax"], sort=False)),
                           *(((k, "all"), g) for k, g in runs.groupby("controller", sort=False))]:
        ok = g[g["failure"].fillna("") == ""]
        row = {"controller": name, "tissues": cls, "records": len(g), "failures": int(len(g) - len(ok))}
        pr = ok["peak_ratio"].dropna()
        if len(pr):
            row.update(peak_ratio_median=float(pr.median()), peak_ratio_p90=float(pr.quantile(0.9)),
                       peak_ratio_max=float(pr.max()), within_1_05F=float((pr <= 1.05).mean()),
                       within_F=float((pr <= 1.0).mean()))
        if "reached" in ok:
            row["grip_reached"] = float(ok["reached"].astype(float).mean())
        for p in ("c", "k"):
            col = f"{p}_within_2sd"
            if col in ok and ok[col].notna().any():
                sel = ok[ok[col].notna()]
                row[f"{p}_within_2sd"] = float(sel[col].astype(float).mean())
                row[f"{p}_abs_err_over_crlb_median"] = float(sel[f"{p}_err_over_crlb"].abs().median())
                row[f"{p}_abs_rel_err_median"] = float(sel[f"{p}_rel_err"].abs().median())
        out.append(row)
    return pd.DataFrame(out).sort_values(["controller", "tissues"], kind="stable")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tissues", type=int, default=50, help="random tissues (default 50)")
    ap.add_argument("--duration", type=float, default=3.0, help="record length, s (default 3)")
    ap.add_argument("--force-max", type=float, default=1.5e-9, help="F, N (default 1.5e-9)")
    ap.add_argument("--snr", type=float, default=40.0, help="angle SNR, dB (default 40)")
    ap.add_argument("--rate", type=float, default=10_000.0, help="Hz (default 10000)")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), help=f"default {','.join(CONTROLLERS)}")
    ap.add_argument("--only", default="", help="comma-separated tissue indices of the --tissues list to run "
                    "(default all), e.g. the slow ones at a longer --duration")
    ap.add_argument("--slow", type=float, default=0.3, help="relaxation-time class boundary c/k, s (default 0.3)")
    ap.add_argument("--jobs", type=int, default=1, help="processes (default 1: the machine is shared)")
    ap.add_argument("--out", default="results/adaptive_grip", help="output folder (default results/adaptive_grip)")
    a = ap.parse_args(argv)
    from joblib import Parallel, delayed

    t0 = time.perf_counter()
    names = a.controllers.split(",")
    try:
        only = {int(v) for v in a.only.split(",") if v.strip()}
    except ValueError:
        ap.error(f"--only takes comma-separated tissue indices, got {a.only!r}")
    if only and not only <= set(range(a.tissues)):
        ap.error(f"--only: indices {sorted(only - set(range(a.tissues)))} are not below --tissues {a.tissues}")
    todo = [(i, tis, name, a.force_max, a.duration, a.rate, a.snr) for i, tis in enumerate(tissues(a.tissues))
            for name in names if not only or i in only]
    print(f"{len(todo)} records ({a.tissues} tissues x {len(names)} controllers), {a.jobs} jobs", flush=True)
    rows = Parallel(n_jobs=a.jobs, verbose=5)(delayed(one_job)(*job) for job in todo)
    runs = pd.DataFrame(rows)
    summary = summarise(runs, a.slow)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out / "runs.csv"), (summary, out / "summary.csv")])
    with pd.option_context("display.width", 250, "display.max_columns", 40, "display.precision", 3):
        print(summary.to_string(index=False))
    print(f"wrote {out / 'runs.csv'} and {out / 'summary.csv'} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
