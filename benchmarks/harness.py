"""The benchmark harness: run a :class:`~benchmarks.grid.Grid`, write CSV reports and figures.

:func:`run_grid` composes the four steps, each its own module:

* :mod:`benchmarks.plan`: the grid cut into jobs (one per simulated trajectory) and parts (one
  per trajectory, scenario recipe, noise level and estimator, a row per seed), content-keyed;
  estimator resolution and budgets;
* :mod:`benchmarks.store`: the parts already in ``DIR/parts`` (JSON, checked on load; a file
  that fails a check is reported and recomputed), and each new part saved as soon as its job
  finishes, so an interrupted sweep resumes where it stopped;
* :mod:`benchmarks.execute`: the missing parts computed, in joblib processes (default: one per
  core) or on a Dask cluster (``scheduler=``);
* :mod:`benchmarks.report`: ``runs.csv`` (one row per run), ``summary.csv`` (median and IQR over
  seeds), ``summary.md``, ``error_vs_snr.png``, ``convergence.png`` and ``manifest.json``.

Results depend only on the grid: the seeds are explicit, and only the timing columns
(:data:`~benchmarks.metrics.TIMING_COLUMNS`) change on a rerun. The command line is
:mod:`benchmarks.cli` (``microgrip bench``); :func:`bench_command` is kept here for it.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from . import execute, metrics, report
from .grid import EstimatorSpec, Grid
from .plan import plan, resolve_estimators
from .store import SCHEMA_VERSION, PartStore

__all__ = ["run_grid", "bench_command", "resolve_estimators", "BenchResult", "SCHEMA_VERSION", "LOGGER"]

#: Where the sweep's notes go (part files set aside); ``microgrip bench`` prints them on stderr.
LOGGER = logging.getLogger("benchmarks")


@dataclass
class BenchResult:
    """What :func:`run_grid` did: output files, and parts computed now vs reused from ``DIR/parts``.

    ``notes`` lists the stored part files that were set aside (and recomputed), one line each.
    """

    out: Path
    runs: pd.DataFrame
    summary: pd.DataFrame
    computed: int = 0
    reused: int = 0
    jobs_run: int = 0
    wall_time_s: float = 0.0
    files: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def run_grid(grid: Grid, out: str | Path, *, jobs: int | None = None, scheduler: str | None = None,
             progress: bool = True, specs: list[tuple[EstimatorSpec, type]] | None = None) -> BenchResult:
    """Run ``grid`` and write the reports into ``out``.

    Parameters
    ----------
    grid : Grid
        The sweep.
    out : path
        Output directory (created). Parts already in ``out/parts`` are reused when they pass the
        store's checks; the others are reported (one warning each on :data:`LOGGER`) and
        recomputed.
    jobs : int, optional
        Worker processes (joblib); default: one per core. 1 runs in this process.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://host:port``): run there instead of joblib.
    progress : bool
        Show a tqdm progress bar (one step per trajectory).
    specs : list, optional
        Resolved estimators (:func:`resolve_estimators`); resolved from the registry if None.

    Returns
    -------
    BenchResult

    Raises
    ------
    microgrip.errors.SettingError
        An unknown estimator or bad settings, or an unreachable scheduler.
    """
    t_start = time.perf_counter()
    specs = resolve_estimators(grid) if specs is None else specs
    out = Path(out)
    job_list, rows = plan(grid, specs)
    client = execute.connect(scheduler) if scheduler is not None else None
    by_key = {p.key: p for j in job_list for p in j.parts}
    store = PartStore(out / "parts", execute.row_columns(grid.bands))
    store.root.mkdir(parents=True, exist_ok=True)
    payloads, notes = store.scan(by_key.values())
    for note in notes:
        LOGGER.warning(note)
    done = frozenset(payloads)
    pending = sorted((j for j in job_list if any(p.key not in done for p in j.parts)), key=lambda j: -j.cost)
    n_jobs = jobs if jobs is not None else (os.cpu_count() or 1)
    computed = 0
    try:
        for results in execute.execute(pending, done, n_jobs, client, progress):
            for key, payload in results:
                payloads[key] = store.save(key, payload, by_key[key])
                computed += 1
    finally:
        if client is not None:
            client.close()
    total_parts = sum(len(j.parts) for j in job_list)
    runs, curves = report.assemble(rows, payloads)
    summary = metrics.summarise(runs, grid.bands)
    files = report.write_reports(out, grid, runs, summary, curves)
    wall = time.perf_counter() - t_start
    manifest = {"profile": grid.name, "parts": total_parts, "computed": computed,
                "reused": total_parts - computed, "trajectories": len(job_list), "jobs_run": len(pending),
                "rows": len(runs), "estimators": [s.label for s, _ in specs], "wall_time_s": wall,
                "workers": "dask:" + scheduler if scheduler else n_jobs, "part_schema": SCHEMA_VERSION,
                "notes": notes, "grid": repr(grid)}
    files["manifest"] = report.write_manifest(out, manifest)
    return BenchResult(out, runs, summary, computed, total_parts - computed, len(pending), wall, files, notes)


def bench_command(argv: list[str]) -> int:
    """``microgrip bench`` (see :func:`benchmarks.cli.bench_command`); kept here for ``microgrip.cli``."""
    from .cli import bench_command as command

    return command(argv)
