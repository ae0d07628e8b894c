"""Reports of a sweep: ``runs.csv``, ``summary.csv``, ``summary.md``, the figures, ``manifest.json``.

:func:`assemble` joins the plan's rows (the label columns) with the stored parts' numbers into
the runs table, in table order; :func:`write_reports` writes the tables and figures and
:func:`write_manifest` the record of what the sweep did. Every file is written through a
temporary file and a rename (:func:`benchmarks.store.atomic_write`). Nothing here simulates or
estimates.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from . import metrics
from .grid import Grid
from .plan import LABEL_COLUMNS
from .store import atomic_text, atomic_write

__all__ = ["assemble", "write_reports", "write_manifest", "plot_error_vs_snr", "plot_convergence"]


def assemble(rows: list[dict], payloads: dict[str, dict]) -> tuple[pd.DataFrame, dict]:
    """The runs table and the convergence curves.

    Parameters
    ----------
    rows : list of dict
        The plan's rows (:func:`benchmarks.plan.plan`): label columns and ``part`` key.
    payloads : dict
        Part key -> payload (``seeds``, ``rows``, ``curve``) for every key in ``rows``.

    Returns
    -------
    (runs, curves)
        ``runs``: one row per run, the label columns first, then the metrics in the order the
        runs produced them, ``error``, and the timing columns last. ``curves``: (sample,
        scenario, estimator, snr_db) -> curve of the first seed, where one was kept.
    """
    table, curves = [], {}
    for r in rows:
        p = payloads[r["part"]]
        i = tuple(p["seeds"]).index(r["seed"])
        label = {c: r[c] for c in LABEL_COLUMNS}
        table.append({**label, **p["rows"][i]})
        if i == 0 and p["curve"] is not None:
            curves[(r["sample"], r["scenario"], r["estimator"], r["snr_db"])] = p["curve"]
    runs = pd.DataFrame(table)
    front = list(LABEL_COLUMNS)
    timing = [c for c in metrics.TIMING_COLUMNS if c in runs]
    rest = [c for c in runs.columns if c not in front and c not in timing and c != "error"]
    runs = runs[front + rest + ["error"] + timing]
    return runs, curves


def write_reports(out: Path, grid: Grid, runs: pd.DataFrame, summary: pd.DataFrame, curves: dict) -> dict:
    """Write ``runs.csv``, ``summary.csv``, ``summary.md`` and the two figures into ``out``.

    Returns
    -------
    dict
        Name -> path of each file written.
    """
    files = {"runs": out / "runs.csv", "summary": out / "summary.csv", "summary_md": out / "summary.md"}
    atomic_write(files["runs"], lambda tmp: runs.to_csv(tmp, index=False))
    atomic_write(files["summary"], lambda tmp: summary.to_csv(tmp, index=False))
    atomic_text(files["summary_md"], metrics.summary_markdown(summary, f"Benchmark summary: profile {grid.name}",
                                                              band=grid.bands[0]))
    files["error_vs_snr"] = out / "error_vs_snr.png"
    atomic_write(files["error_vs_snr"], lambda tmp: plot_error_vs_snr(summary, tmp))
    files["convergence"] = out / "convergence.png"
    atomic_write(files["convergence"], lambda tmp: plot_convergence(curves, grid, tmp))
    return files


def write_manifest(out: Path, manifest: dict) -> Path:
    """Write ``manifest`` as ``out/manifest.json`` and return its path."""
    path = out / "manifest.json"
    atomic_text(path, json.dumps(manifest, indent=2, default=str) + "\n")
    return path


def _snr_ticks(levels: Iterable[float]) -> list[float]:
    return sorted(set(levels), key=lambda s: -s)


def plot_error_vs_snr(summary: pd.DataFrame, path) -> None:
    """Median |relative error| (over identifiable samples) against SNR, per estimator and scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = list(dict.fromkeys(summary["scenario"]))
    levels = _snr_ticks(summary["snr_db"])
    pos = {s: i for i, s in enumerate(levels)}
    fig, axes = plt.subplots(len(scenarios), 2, figsize=(10, 2.6 * len(scenarios)), squeeze=False,
                             sharex=True)
    for row, sc in enumerate(scenarios):
        sub = summary[summary["scenario"] == sc]
        for col, p in enumerate(("c", "k")):
            ax = axes[row, col]
            for est, g in sub.groupby("estimator", sort=False):
                med = g.groupby("snr_db")[f"{p}_abs_rel_err_median"].median()
                if med.notna().any():
                    x = [pos[s] for s in med.index]
                    order = np.argsort(x)
                    ax.plot(np.array(x)[order], med.to_numpy()[order], "o-", label=est)
            ax.set_yscale("log")
            ax.set_title(f"{sc}: {p}", fontsize=9)
            ax.set_ylabel("|rel. error|")
            ax.grid(True, which="both", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xticks(range(len(levels)), ["inf" if math.isinf(s) else f"{s:g}" for s in levels])
        ax.set_xlabel("SNR on the angles, dB")
    handles, labels = [], []
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="upper center", ncol=min(len(labels), 6), fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)


def plot_convergence(curves: dict, grid: Grid, path) -> None:
    """|relative error| against time for the first paper sample, first seed, per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    finite = sorted(s for s in grid.snr_db if math.isfinite(s))
    snr = 40.0 if 40.0 in grid.snr_db else (finite[0] if finite else math.inf)
    samples = [k[0] for k in curves]
    sample = samples[0] if samples else None
    scenarios = [s.name for s in grid.selected_scenarios()]
    fig, axes = plt.subplots(len(scenarios), 2, figsize=(10, 2.4 * len(scenarios)), squeeze=False, sharex=True)
    for row, sc in enumerate(scenarios):
        for col, p in enumerate(("c", "k")):
            ax = axes[row, col]
            for (smp, scn, est, s), cv in curves.items():
                if smp == sample and scn == sc and s == snr:
                    ax.plot(cv["t"], np.abs(cv[f"{p}_rel_err"]), label=est, lw=1)
            ax.set_yscale("log")
            ax.set_title(f"{sample}, {sc}, {snr:g} dB: {p}", fontsize=9)
            ax.set_ylabel("|rel. error|")
            ax.grid(True, which="both", alpha=0.3)
            if row == 0 and col == 0 and ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t, s")
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)
