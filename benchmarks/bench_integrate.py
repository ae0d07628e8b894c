"""Speed of the shared Radau IIA step (microgrip.integrate) against today's step, same process.

Kelvin-Voigt sample (paper case 1 by default), 10 kHz, one Radau step per sample, a multisine
torque on jaw 2 (5e-11 N m x 8 tones 2-200 Hz, offset -1e-10 N m), cubic hold. All timings are
of compiled loops over the record's samples (no Python per step), best of ``--repeat``:

* ``baseline``: the frozen step of commit 6a89414 (``benchmarks/_radau_baseline.py``), fresh
  Newton matrices at every step, as the EKF/UKF used it; with and without its exact Jacobian;
* ``fresh``: :func:`microgrip.integrate.step_core` from each sample's state with a reset
  workspace (no predictor, matrices factored at the step start): the filters' situation;
* ``record``: :func:`microgrip.integrate.record_core` over the record (predictor from the
  previous step, Newton matrices kept while they converge): the output-error fit's situation;
* ``simulate_record``: the Python wrapper, wall time for the whole record (validation, SI
  conversion of the sensitivities included).

Also prints the cheap sensitivities' error against the exact ones over the record. Usage::

    python benchmarks/bench_integrate.py [--duration 4] [--case 1] [--repeat 5] [--out integrate.csv]
"""

from __future__ import annotations

import argparse
import sys
import time

import numba
import numpy as np
import pandas as pd

from benchmarks import _radau_baseline as old
from microgrip import integrate as I
from microgrip.params import PAPER_CASES, GripperParams
from microgrip.signals import Multisine

RATE = 10_000.0


@numba.njit(cache=False)
def _loop_baseline(xs6, tps, h, gp, sc, want):
    xo = np.empty(6)
    fo = np.empty((6, 6))
    acc = 0.0
    for n in range(xs6.shape[0] - 1):
        old._step_one(xs6[n], tps[n], h, 1, gp, sc, want, xo, fo)
        acc += xo[0]
    return acc


@numba.njit(cache=False)
def _loop_fresh(ys_all, tps, h, model_id, p, gp, sc, mode, ws):
    nx = ys_all.shape[1]
    nc = nx + p.shape[0]
    ys = np.empty(nx)
    S = np.zeros((nx, nc))
    acc = 0.0
    for n in range(ys_all.shape[0] - 1):
        ys[:] = ys_all[n]
        S[:] = 0.0
        for r in range(nx):
            S[r, r] = 1.0
        ws.info[0] = 0.0  # no Newton matrices kept
        ws.info[3] = 0.0  # no predictor
        ws.info[2] = 1.0
        I.step_core(ys, tps[n], h, 1, model_id, p, gp, sc, mode, S, ws)
        acc += ys[0]
    return acc


def _best(fn, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0, help="record length, s (10 kHz)")
    ap.add_argument("--case", type=int, default=1, choices=(1, 2, 3), help="paper case")
    ap.add_argument("--repeat", type=int, default=5, help="timings: best of this many")
    ap.add_argument("--out", help="CSV file to write")
    args = ap.parse_args(argv)

    g = GripperParams()
    gp = g.as_array()
    tis = PAPER_CASES[args.case]
    p = tis.as_array()
    h = 1.0 / RATE
    n = int(round(args.duration * RATE)) + 1
    t = np.arange(n) * h
    tau = np.zeros((n, 2))
    tau[:, 0] = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)(t)
    sc = I.default_scale(tis.model_id, p, gp)
    nx = len(sc)

    t0 = time.perf_counter()
    states, _ = I.simulate_record(np.zeros(nx), tau[:50], "cubic", h, 1, tis.model_id, p, gp, sc, "cheap")
    I.simulate_record(np.zeros(nx), tau[:50], "cubic", h, 1, tis.model_id, p, gp, sc, "exact")
    print(f"compile (record, all modes): {time.perf_counter() - t0:.1f} s", flush=True)

    states, _ = I.simulate_record(np.zeros(nx), tau, "cubic", h, 1, tis.model_id, p, gp, sc)
    ys_all = states / sc
    tps = np.array([I.torque_poly(3, tau, k) for k in range(n - 1)] + [np.zeros((4, 2))])
    xs6 = np.column_stack([ys_all, np.tile(np.log(p), (n, 1))])
    steps = n - 1
    rows = []

    def record(name, mode_name, seconds, extra=None):
        us = seconds / steps * 1e6
        rows.append({"case": args.case, "what": name, "sensitivities": mode_name, "steps": steps,
                     "total_s": seconds, "us_per_step": us, **(extra or {})})

    _loop_baseline(xs6[:3], tps[:3], h, gp, sc, False)
    _loop_baseline(xs6[:3], tps[:3], h, gp, sc, True)
    base = {}
    for want, name in ((False, "none"), (True, "exact")):
        s = _best(lambda want=want: _loop_baseline(xs6, tps, h, gp, sc, want), args.repeat)
        base[name] = s
        record("baseline", name, s)

    ws = I.make_workspace(nx, len(p))
    for mode, name in enumerate(I.SENSITIVITIES):
        _loop_fresh(ys_all[:3], tps[:3], h, tis.model_id, p, gp, sc, mode, ws)
        s = _best(lambda mode=mode: _loop_fresh(ys_all, tps, h, tis.model_id, p, gp, sc, mode, ws), args.repeat)
        record("fresh", name, s)

    ys_out = np.empty((n, nx))
    s_out = np.empty((n, nx, nx + len(p)))
    for mode, name in enumerate(I.SENSITIVITIES):
        holder = {}

        def run(mode=mode, holder=holder):
            w = I.make_workspace(nx, len(p))
            I.record_core(ys_all[0].copy(), tau, 3, h, 1, tis.model_id, p, gp, sc, mode, ys_out, s_out, w)
            holder["ws"] = w

        s = _best(run, args.repeat)
        stats = I.workspace_stats(holder["ws"])
        record("record", name, s, {"newton_per_step": stats["newton_iterations"] / steps,
                                   "lu_per_step": stats["factorisations"] / steps})

    for want in ("none", "cheap", "exact"):
        s = _best(lambda want=want: I.simulate_record(np.zeros(nx), tau, "cubic", h, 1, tis.model_id, p, gp, sc,
                                                      want), max(1, args.repeat // 2))
        record("simulate_record", want, s)

    _, s_cheap = I.simulate_record(np.zeros(nx), tau, "cubic", h, 1, tis.model_id, p, gp, sc, "cheap")
    _, s_exact = I.simulate_record(np.zeros(nx), tau, "cubic", h, 1, tis.model_id, p, gp, sc, "exact")
    col_scale = np.abs(s_exact).max(axis=0)  # (nx, nc): each entry's largest magnitude over the record
    rel = np.abs(s_cheap - s_exact).max(axis=0) / np.where(col_scale > 0, col_scale, 1.0)

    df = pd.DataFrame(rows)
    for r in rows:
        b = base.get("exact" if r["sensitivities"] != "none" else "none")
        r["speedup_vs_baseline"] = b / r["total_s"] if b else np.nan
    df = pd.DataFrame(rows)
    with pd.option_context("display.width", 160, "display.max_columns", 20):
        print(df.drop(columns=["case"]).to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"cheap vs exact sensitivities over {args.duration:g} s: max |error| / max |exact| per entry: "
          f"states {rel[:, :nx].max():.2e}, log-parameter columns {rel[:, nx:].max():.2e}")
    if args.out:
        df.to_csv(args.out, index=False)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
