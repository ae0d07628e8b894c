"""Change detection on abrupt tissue switches: delay, missed switches, false alarms, re-convergence.

Each record holds a Kelvin-Voigt sample A (c = 3e-5 N s/m, k = 8e-4 N/m) for ``--before`` s, then
sample B for ``--after`` s (:meth:`microgrip.params.TissueSchedule.switch`), at ``--rate`` Hz with
``--snr`` dB angle noise, open loop (a multisine on jaw 2) and under the digital safe grip. The
switches (B):

* ``c x2``: c doubled; ``k x0.5``: k halved; ``both``: c doubled and k halved;
* ``x1.5``: c and k both 1.5 times larger (the smallest change).

``--tissue hunt-crossley``: sample A is bench_false_alarms' Hunt-Crossley sample (k = 0.8 N/m^1.5,
b = 3e4 N s/m^2.5, n = 1.5: A's force at 1 um compression), and the switches act on b where they
act on c, and on k (n stays); the judged parameters are then b and k, and a Hunt-Crossley filter
is given as NAME:MODEL (``--methods ekf:hunt-crossley``).

Each regression estimator (``--methods``) runs with :class:`estimators.detect.Detector` on its
defaults (as ``microgrip estimate --detect-changes``). Per record and method:

* **delay**: the first alarm at or after ``switch - LEAD`` minus the switch time. The regression's
  smoothing window (5 ms, centred) lets the residuals see the switch up to ~3 ms before it, so an
  alarm within ``LEAD`` = 5 ms before the switch is the switch's (a negative delay); missed when
  there is none;
* **false alarms**: alarms before ``switch - LEAD`` (per 100 s of constant tissue, counted over
  ``before - warmup - reference``, the time the detector decides), and alarms after the first
  detection (``extra``: the detector restarts after each alarm);
* **back within 3x CRLB**: the first time after the switch from which both estimates stay within
  3 times the Cramér-Rao bound of sample B's data since the switch (evaluated at B's true
  parameters and the true state at the switch) until the end of the record; NaN when they never
  do. The bound falls with time, so this also asks that the estimator stay efficient: the
  regression estimators are not (on constant tissue their c is 5-40 times the output-error
  bound), so the run also reports ``|error| / CRLB`` of c and k 0.2 s after the switch, and the
  same for the **oracle**: the estimator started afresh at the switch on sample B's data alone
  (what a detector with no delay and a perfect re-open would give). Detection costs nothing when
  the two agree.

Writes ``runs.csv`` (one row per record and method) and ``summary.csv`` (per switch, loop and
method: median and 90th-percentile delay, missed, false alarms per 100 s, median time back) via
:func:`microgrip.records.write_all`. Usage::

    python benchmarks/bench_detection.py [--records 3] [--before 3] [--after 1] [--snr 40]
                                         [--rate 10000] [--methods rls,kf,iv] [--out results/detection]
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
from estimators.bounds import crlb_history
from estimators.calibration import calibrate
from estimators.detect import Detector
from estimators.runner import run
from microgrip.calibrate import Calibration
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.measure import Noise
from microgrip.params import Tissue, TissueSchedule
from microgrip.records import record_from_frame, write_all
from microgrip.signals import Multisine
from microgrip.simulate import simulate
from microgrip.tissue import HuntCrossley, TissueModel

A = Tissue(3e-5, 8e-4)
SWITCHES = {"c x2": Tissue(6e-5, 8e-4), "k x0.5": Tissue(3e-5, 4e-4), "both": Tissue(6e-5, 4e-4),
            "x1.5": Tissue(4.5e-5, 1.2e-3)}
#: ``--tissue hunt-crossley``: bench_false_alarms' Hunt-Crossley sample (matched to A at 1 um
#: compression) and the same four switches on its (b, k)
HC_K, HC_B = 8e-4 * 1e-6 ** -0.5, 3e-5 * 1e-6 ** -1.5
HC_A = HuntCrossley(k=HC_K, b=HC_B, n=1.5)
HC_SWITCHES = {"c x2": HuntCrossley(k=HC_K, b=2 * HC_B, n=1.5), "k x0.5": HuntCrossley(k=0.5 * HC_K, b=HC_B, n=1.5),
               "both": HuntCrossley(k=0.5 * HC_K, b=2 * HC_B, n=1.5),
               "x1.5": HuntCrossley(k=1.5 * HC_K, b=1.5 * HC_B, n=1.5)}
LOOPS = ("open-loop", "digital-grip")
#: An alarm up to this long before the switch is the switch's (the centred smoothing window), s.
LEAD = 0.005
STATE = ["theta2_true", "theta4_true", "theta2_dot_true", "theta4_dot_true"]


def controller(loop: str, seed: int):
    if loop == "open-loop":
        return OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=seed))
    return SafeGrip(excitation=Multisine(2e-11, 2.0, 200.0, 8, seed=seed), discrete=True)


def after_switch(df: pd.DataFrame, at: float):
    seg = df[df.t >= at].reset_index(drop=True)
    return seg, record_from_frame(seg[["t", "theta2", "theta4", "tau2", "tau4"]], source="after the switch")


def bound_after(df: pd.DataFrame, at: float, tissue: TissueModel, cal: Calibration, t_eval: np.ndarray) -> np.ndarray:
    """(len(t_eval), p) 1-sigma CRLB of the tissue's parameters from sample B's data between the
    switch and each time."""
    seg, rec = after_switch(df, at)
    calb = Calibration(sigma_theta=cal.sigma_theta, hold=cal.hold, rate=cal.rate,
                       initial=tuple(float(v) for v in tissue.as_array()), model=tissue.model,
                       initial_state=tuple(float(v) for v in seg[STATE].iloc[0]))
    idx = np.clip(np.searchsorted(seg.t.to_numpy(), t_eval), 0, len(seg) - 1)
    return crlb_history(rec, None, calb, idx)


def _judged(truth: TissueModel) -> list[str]:
    """The parameters a switch moves, damping first: c and k (Hunt-Crossley: b and k; its exponent n
    stays)."""
    return ["b", "k"] if truth.model == "hunt-crossley" else list(truth.param_names)


def _truth(truth: TissueModel) -> np.ndarray:
    return np.array([truth.as_params()[p] for p in _judged(truth)])


def _bound_cols(truth: TissueModel, crlb: np.ndarray) -> np.ndarray:
    names = list(truth.param_names)
    return crlb[:, [names.index(p) for p in _judged(truth)]]


def time_back(h: pd.DataFrame, at: float, truth: TissueModel, crlb: np.ndarray) -> float:
    """First time after the switch from which |estimate - truth| <= 3 CRLB for c and k (Hunt-Crossley:
    k and b) to the end."""
    crlb = _bound_cols(truth, crlb)
    err = np.abs(h[_judged(truth)].to_numpy(float) - _truth(truth))
    inside = np.all(err <= 3.0 * crlb, axis=1)
    inside[~np.isfinite(err).all(axis=1)] = False
    out = np.flatnonzero(~inside)
    if out.size == 0:
        return 0.0
    last = out[-1]
    return math.nan if last == len(h) - 1 else float(h.t.iloc[last + 1] - at)


def ratio_at(h: pd.DataFrame, truth: TissueModel, crlb: np.ndarray, t: float) -> tuple[float, float]:
    """|estimate - truth| / CRLB of c and k (Hunt-Crossley: b and k) at the first row at or after ``t``."""
    crlb = _bound_cols(truth, crlb)
    i = min(int(np.searchsorted(h.t.to_numpy(), t)), len(h) - 1)
    err = np.abs(h[_judged(truth)].to_numpy(float)[i] - _truth(truth))
    return float(err[0] / crlb[i, 0]), float(err[1] / crlb[i, 1])


def create_method(method: str):
    """An estimator by name; NAME:MODEL for a model's filter (``ekf:hunt-crossley``)."""
    name, _, model = method.partition(":")
    return estimators.create(name, model=model) if model else estimators.create(name)


def _p90(d: pd.Series) -> float:
    return float(np.nanpercentile(d, 90)) if d.notna().any() else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=int, default=3, help="records per switch and loop (default 3)")
    ap.add_argument("--before", type=float, default=3.0, help="constant tissue before the switch, s (default 3)")
    ap.add_argument("--after", type=float, default=1.0, help="record after the switch, s (default 1)")
    ap.add_argument("--snr", type=float, default=40.0, help="angle noise, dB (default 40)")
    ap.add_argument("--rate", type=float, default=10_000.0, help="sample rate, Hz (default 10000)")
    ap.add_argument("--methods", default="rls,kf,iv", help="comma-separated recursive estimators (rls, kf, iv, "
                    "ekf, ukf, ...)")
    ap.add_argument("--switches", default=",".join(SWITCHES), help="comma-separated switches (default all)")
    ap.add_argument("--tissue", choices=("kelvin-voigt", "hunt-crossley"), default="kelvin-voigt",
                    help="the samples' model (hunt-crossley: the switches act on b for c, and on k; use "
                         "NAME:MODEL methods such as ekf:hunt-crossley)")
    ap.add_argument("--out", default="results/detection", help="output folder")
    a = ap.parse_args(argv)
    det = Detector()
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    switches = [s.strip() for s in a.switches.split(",") if s.strip()]
    at = a.before
    decided = max(a.before - LEAD - det.warmup_s - det.reference_s, 0.0)
    rows = []
    first, table = (HC_A, HC_SWITCHES) if a.tissue == "hunt-crossley" else (A, SWITCHES)
    for name in switches:
        b = table[name]
        for loop in LOOPS:
            for seed in range(a.records):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    df = simulate(TissueSchedule.switch(first, b, at), controller(loop, seed),
                                  duration=a.before + a.after, rate=a.rate, noise=Noise.angles(a.snr, seed=2000 + seed))
                rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]], source=f"{loop} {name} {seed}")
                cal = calibrate(rec, hold="cubic" if loop == "open-loop" else "zoh", fit=False)
                crlbs = {}  # per row grid: a regression's rows stop short of the record's ends, a filter's do not
                for m in methods:
                    t0 = time.perf_counter()
                    h = run(create_method(m), rec, calibration=cal, detect=det, bound=False)
                    wall = time.perf_counter() - t0
                    alarms = np.asarray(h.attrs.get("alarms_s", []), float)
                    false = alarms[alarms < at - LEAD]
                    hits = alarms[alarms >= at - LEAD]
                    post = h[h.t >= at]
                    key = (len(post), float(post.t.iloc[0]) if len(post) else math.nan)
                    if key not in crlbs:
                        crlbs[key] = bound_after(df, at, b, cal, post.t.to_numpy())
                    crlb = crlbs[key]
                    # another model's estimator (ekf on a Hunt-Crossley sample) is judged on its alarms only
                    judged = set(_judged(b)) <= set(h.columns)
                    back = time_back(post, at, b, crlb) if hits.size and judged else math.nan
                    rc, rk = ratio_at(post.reset_index(drop=True), b, crlb, at + 0.2) if judged else (math.nan,) * 2
                    oc, ok = math.nan, math.nan
                    if judged:
                        oracle = run(create_method(m), after_switch(df, at)[1], calibration=cal, bound=False)
                        oc, ok = ratio_at(oracle, b, bound_after(df, at, b, cal, oracle.t.to_numpy()), at + 0.2)
                    rows.append({"switch": name, "loop": loop, "seed": seed, "method": m, "switch_s": at,
                                 "decided_s": decided, "false_alarms": int(false.size), "detected": bool(hits.size),
                                 "delay_ms": 1e3 * float(hits[0] - at) if hits.size else math.nan,
                                 "extra_alarms": int(max(hits.size - 1, 0)), "back_within_3crlb_s": back,
                                 "c_err_crlb_200ms": rc, "k_err_crlb_200ms": rk,
                                 "oracle_c_err_crlb_200ms": oc, "oracle_k_err_crlb_200ms": ok,
                                 "alarm_times_s": ";".join(f"{x:.4f}" for x in alarms), "wall_s": wall})
                    r = rows[-1]
                    print(f"{name:6s} {loop:12s} seed {seed} {m:3s}: delay {r['delay_ms']:6.1f} ms, "
                          f"{r['false_alarms']} false, {r['extra_alarms']} extra, back within 3 CRLB after "
                          f"{back:.3f} s; |err|/CRLB at +0.2 s c {rc:.1f} k {rk:.1f} (oracle {oc:.1f}, {ok:.1f})",
                          flush=True)
    runs = pd.DataFrame(rows)
    summary = (runs.groupby(["switch", "loop", "method"], sort=False)
               .agg(records=("detected", "size"), missed=("detected", lambda d: int((~d).sum())),
                    median_delay_ms=("delay_ms", "median"),
                    p90_delay_ms=("delay_ms", _p90),
                    false_alarms=("false_alarms", "sum"), extra_alarms=("extra_alarms", "sum"),
                    decided_s=("decided_s", "sum"), median_back_s=("back_within_3crlb_s", "median"),
                    never_back=("back_within_3crlb_s", lambda d: int(d.isna().sum())),
                    c_err_crlb_200ms=("c_err_crlb_200ms", "median"), k_err_crlb_200ms=("k_err_crlb_200ms", "median"),
                    oracle_c=("oracle_c_err_crlb_200ms", "median"), oracle_k=("oracle_k_err_crlb_200ms", "median"))
               .reset_index())
    summary["false_alarms_per_100s"] = 100.0 * summary.false_alarms / summary.decided_s
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_all([(runs, out / "runs.csv"), (summary, out / "summary.csv")])
    with pd.option_context("display.width", 200):
        print(summary.drop(columns=["decided_s"]).to_string(index=False))
    tot = runs.false_alarms.sum()
    print(f"all: median delay {np.nanmedian(runs.delay_ms):.1f} ms, {int((~runs.detected).sum())} missed of "
          f"{len(runs)}, {tot} false alarms in {runs.decided_s.sum():.0f} s of constant tissue "
          f"({100 * tot / runs.decided_s.sum():.2f} per 100 s), {runs.extra_alarms.sum()} extra alarms after "
          f"the switches; back within 3 CRLB: {int(runs.back_within_3crlb_s.notna().sum())} of {len(runs)} runs; "
          f"median |err|/CRLB at +0.2 s: c {runs.c_err_crlb_200ms.median():.1f}, "
          f"k {runs.k_err_crlb_200ms.median():.1f} "
          f"(oracle: c {runs.oracle_c_err_crlb_200ms.median():.1f}, k {runs.oracle_k_err_crlb_200ms.median():.1f})")
    print(f"wrote {out / 'runs.csv'} and {out / 'summary.csv'} ({det}, {a.tissue}, {a.snr:g} dB, {a.rate:g} Hz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
