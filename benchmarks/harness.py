"""The benchmark harness: run a :class:`~benchmarks.grid.Grid`, write CSV reports and figures.

Work is cut into *jobs*, one per simulated trajectory (sample x controller x tissue schedule):
a job simulates its trajectory once and reuses it for every scenario, noise level, seed and
estimator that shares it. Its results come back as *parts*, one per (trajectory, scenario recipe,
noise level, estimator) with a row per seed, each keyed by a hash of everything that determines
it. The parent process writes every part to ``DIR/parts/<key>.pkl`` (temporary file + rename) as
soon as its job finishes, so an interrupted sweep resumes where it stopped, and a part whose key
exists is never recomputed (two scenario names with the same recipe, such as ``open-loop`` and
``angles-only``, share their parts). Jobs run in processes with joblib (default: one per core)
or on a Dask cluster (``scheduler=``). Results depend only on the grid: the seeds are explicit,
and only the timing columns (:data:`~benchmarks.metrics.TIMING_COLUMNS`) change on a rerun.

Outputs in ``DIR``: ``runs.csv`` (one row per run), ``summary.csv`` (median and IQR over seeds),
``summary.md``, ``error_vs_snr.png``, ``convergence.png`` and ``manifest.json``; the CSV and
Markdown files are written atomically.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd

from microgrip.errors import MicrogripError
from microgrip.measure import Noise, apply_noise
from microgrip.params import GripperParams, ParameterError
from microgrip.records import check_folder

from . import metrics
from .grid import PROFILES, EstimatorSpec, Grid, GridError, SampleSpec, Scenario, load_grid, profile

__all__ = ["bench_command", "run_grid", "resolve_estimators", "plan", "run_job", "Job", "Part", "BenchResult",
           "BenchError", "SCHEMA_VERSION"]

#: Bumped whenever the content of a part changes, so stale parts are not reused.
SCHEMA_VERSION = 2
#: What an angles-only estimator is given (a sensor reading); exact-state adds the derivatives.
ANGLE_COLUMNS = ("t", "theta2", "theta4", "tau2", "tau4")
STATE_COLUMNS = ANGLE_COLUMNS + ("theta2_dot", "theta4_dot", "theta2_ddot", "theta4_ddot")
LABEL_COLUMNS = ("sample", "sample_kind", "c_true", "k_true", "scenario", "measurement", "controller",
                 "estimator", "snr_db", "seed")


class BenchError(ValueError):
    """A bad benchmark request (unknown estimator, bad settings, missing Dask...)."""


# -- planning -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One (trajectory, scenario recipe, noise level, estimator) cell, all its seeds."""

    key: str
    scenario: Scenario
    snr_db: float
    seeds: tuple[int, ...]
    spec: EstimatorSpec
    estimator: type
    curve: bool


@dataclass(frozen=True)
class Job:
    """One trajectory and the parts computed on it."""

    key: str
    grid: Grid
    sample: SampleSpec
    trajectory: Scenario  # the scenario whose controller and switch define the trajectory
    parts: tuple[Part, ...]

    @property
    def cost(self) -> float:
        """Rough relative cost (samples processed, state estimators weighted 100x)."""
        n = self.grid.duration * self.grid.rate
        return n + sum(len(p.seeds) * n / p.spec.decimate * (1 if getattr(p.estimator, "uses_regressors", True)
                                                             else 100) for p in self.parts)


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=repr).encode()).hexdigest()[:20]


def _trajectory_spec(grid: Grid, sample: SampleSpec, sc: Scenario) -> dict:
    exc = grid.dither if sc.controller == "closed-loop" else grid.excitation
    return {"c": repr(float(sample.c)), "k": repr(float(sample.k)), "controller": sc.controller,
            "excitation": asdict(exc), "switch": sc.switch, "switch_at": grid.switch_at if sc.switch else None,
            "duration": grid.duration, "rate": grid.rate, "engine": grid.engine, "rtol": grid.rtol}


def resolve_estimators(grid: Grid) -> list[tuple[EstimatorSpec, type]]:
    """The estimator specs to run and their classes, in table order.

    ``grid.estimators`` None: every registered estimator, tuned by ``grid.tuning`` where it lists
    the name (several labels per name are all run), otherwise with its defaults. Each estimator is
    instantiated once here, so bad settings fail before anything runs.

    Raises
    ------
    BenchError
        An unknown label or estimator name, or settings the estimator rejects.
    """
    import estimators

    registered = estimators.available()
    by_label = {s.label: s for s in grid.tuning}
    if grid.estimators is None:
        specs = []
        for name in registered:
            tuned = [s for s in grid.tuning if s.name == name]
            specs += tuned or [EstimatorSpec(name)]
    else:
        specs = []
        for label in grid.estimators:
            if label in by_label:
                specs.append(by_label[label])
            elif label in registered:
                specs.append(EstimatorSpec(label))
            else:
                raise BenchError(f"unknown estimator {label!r}; registered: {', '.join(registered) or 'none'}"
                                 + (f"; labels of the grid: {', '.join(by_label)}" if by_label else ""))
    if not specs:
        raise BenchError("no estimator to run: none is registered (import your estimator module first)")
    out = []
    for s in specs:
        try:
            cls = estimators.get(s.name)
            cls(**s.kwargs)
        except estimators.EstimatorError as exc:
            raise BenchError(f"estimator {s.label!r}: {exc}") from None
        except TypeError as exc:
            raise BenchError(f"estimator {s.label!r}: bad settings {s.kwargs}: {exc}") from None
        out.append((s, cls))
    return out


def plan(grid: Grid, specs: list[tuple[EstimatorSpec, type]]) -> tuple[list[Job], list[dict]]:
    """Cut ``grid`` into jobs (one per distinct trajectory) and list the table's rows.

    Returns
    -------
    (jobs, rows)
        ``rows``: one dict per row of ``runs.csv``, in table order: the label columns and the
        ``part`` key where its numbers are.
    """
    rows: list[dict] = []
    jobs: dict[str, dict] = {}
    n_random = 0
    for sample in grid.samples():
        rank = n_random if sample.kind == "random" else -1
        n_random += sample.kind == "random"
        for sc in grid.selected_scenarios():
            traj = _trajectory_spec(grid, sample, sc)
            tkey = _digest({"schema": SCHEMA_VERSION, "trajectory": traj})
            job = jobs.setdefault(tkey, {"sample": sample, "trajectory": sc, "parts": {}})
            for spec, cls in specs:
                if spec.max_random is not None and rank >= spec.max_random:
                    continue
                for snr in grid.snr_db:
                    seeds = grid.seeds_for(snr, spec.max_seeds)
                    curve = sample.kind == "paper"
                    recipe = {"measurement": sc.measurement, "mismatch": sc.mismatch}
                    content = {
                        "schema": SCHEMA_VERSION, "trajectory": traj, "recipe": recipe, "snr_db": repr(snr),
                        "seeds": seeds,
                        "estimator": [repr(replace(spec, label=spec.name, max_seeds=None, max_random=None)),
                                      f"{cls.__module__}.{cls.__qualname__}"],
                        "bands": grid.bands, "threshold": grid.identifiability_threshold,
                        "differentiator": ([grid.differentiator_window, grid.differentiator_order]
                                           if sc.measurement == "angles-only" else None),
                        "curve": grid.curve_points if curve else None,
                    }
                    pkey = _digest(content)
                    if pkey not in job["parts"]:
                        job["parts"][pkey] = Part(pkey, sc, snr, seeds, spec, cls, curve)
                    for seed in seeds:
                        rows.append({"sample": sample.name, "sample_kind": sample.kind, "c_true": sample.c,
                                     "k_true": sample.k, "scenario": sc.name, "measurement": sc.measurement,
                                     "controller": sc.controller, "estimator": spec.label, "snr_db": snr,
                                     "seed": seed, "part": pkey})
    out = [Job(k, grid, j["sample"], j["trajectory"], tuple(j["parts"].values())) for k, j in jobs.items()]
    return out, rows


# -- one job (runs in a worker) -----------------------------------------------------------------
def _simulate(job: Job) -> pd.DataFrame:
    from microgrip.simulate import simulate

    g = job.grid
    return simulate(g.schedule(job.sample, job.trajectory), g.controller(job.trajectory), duration=g.duration,
                    rate=g.rate, engine=g.engine, rtol=g.rtol)


def _measured(clean: pd.DataFrame, measurement: str, snr_db: float, seed: int
              ) -> tuple[pd.DataFrame, tuple[float, float] | None]:
    """What the estimator is given (noisy angles, and the exact derivatives in exact-state), and
    the noise std on (theta2, theta4) in rad (None when noise-free)."""
    cols = list(STATE_COLUMNS if measurement == "exact-state" else ANGLE_COLUMNS)
    if math.isinf(snr_db):
        return clean[cols], None
    noise = Noise.angles(snr_db, seed)
    sigma = (noise.theta2.std(clean["theta2"].to_numpy(float)), noise.theta4.std(clean["theta4"].to_numpy(float)))
    return apply_noise(clean, noise)[cols], sigma


def _decimated(data: pd.DataFrame, decimate: int) -> pd.DataFrame:
    return data if decimate == 1 else data.iloc[::decimate].reset_index(drop=True)


def _lam(est) -> float | None:
    lam = est.settings.get("lam", getattr(est, "lam", None))
    return None if lam is None else float(lam)


@dataclass(frozen=True)
class _Reg:
    """The regression of one data set at the true parameters: for the bound and the noise level."""

    phi: np.ndarray  # (n, m, 2), since the last change of the truth
    residual: np.ndarray  # (n, m), y - phi w_true, N m
    noise_var: np.ndarray  # (m,), long-run variance of the residual, (N m)^2


def _regression(data: pd.DataFrame, truth: pd.DataFrame, gripper: GripperParams, diff, joints: str) -> _Reg:
    from microgrip.regressors import build_regression

    reg = build_regression(data, gripper, joints=joints, differentiator=diff)
    tt = truth["t"].to_numpy(float)
    c_true, k_true = truth["c_true"].to_numpy(float), truth["k_true"].to_numpy(float)
    c = metrics.truth_at(tt, c_true, reg.t)
    k = metrics.truth_at(tt, k_true, reg.t)
    keep = reg.t >= metrics.last_change_time(tt, c_true, k_true)
    residual = reg.y - reg.phi[..., 0] * c[:, None] - reg.phi[..., 1] * k[:, None]
    dt = float(data["t"].iloc[1] - data["t"].iloc[0])
    lag = 2 * diff.window_samples(dt) if diff is not None else None
    if keep.sum() > 1:
        var = metrics.long_run_variance(residual[keep], max_lag=lag)
    else:
        var = np.full(residual.shape[1], np.nan)
    return _Reg(reg.phi[keep], residual[keep], np.atleast_1d(var))


def _one_run(part: Part, grid: Grid, data: pd.DataFrame, truth: pd.DataFrame, believed: GripperParams, diff,
             regs: dict, angle_sigma: tuple[float, float] | None) -> tuple[dict, pd.DataFrame | None]:
    from estimators.runner import run

    row: dict = {"dt_s": float(data["t"].iloc[1] - data["t"].iloc[0]), "error": ""}
    hist = None
    try:
        est = part.estimator(**part.spec.kwargs)
        joints = getattr(est, "joints", "both")
        if joints not in regs:
            regs[joints] = _regression(data, truth, believed, diff, joints)
        reg = regs[joints]
        told = {}
        if part.spec.noise_setting:
            var = tuple(float(v) for v in reg.noise_var)
            told[part.spec.noise_setting] = var[0] if len(var) == 1 else var
        if part.spec.angle_noise_setting and angle_sigma is not None:
            told[part.spec.angle_noise_setting] = tuple(float(v) for v in angle_sigma)
        if told:
            est = part.estimator(**{**part.spec.kwargs, **told})
        bound = metrics.regression_crlb(reg.phi, reg.residual, metrics.effective_window(_lam(est)),
                                        noise_var=reg.noise_var)
        # the bound is known even if the estimator fails below
        row.update(metrics.bound_metrics(bound[0], float(truth["c_true"].iloc[-1]), float(truth["k_true"].iloc[-1]),
                                         grid.identifiability_threshold))
        t0 = time.perf_counter()
        hist = run(est, data, believed, differentiator=diff)
        wall = time.perf_counter() - t0
        row.update(metrics.run_metrics(hist, truth, bands=grid.bands, crlb=bound[0], crlb_window=bound[2],
                                       identifiability_threshold=grid.identifiability_threshold,
                                       with_nees=part.spec.nees))
        row["wall_time_s"] = wall
        row["us_per_update"] = 1e6 * wall / max(len(hist), 1)
    except Exception as exc:  # one failing run must not sink a 30-minute sweep: it is reported
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
        hist = None
    return row, hist


def run_job(job: Job, done: frozenset[str] = frozenset()) -> list[tuple[str, dict]]:
    """Simulate ``job``'s trajectory once and compute its parts not in ``done``.

    The noisy data of each (recipe, noise level, seed) is made once and fed to every estimator.

    Returns
    -------
    list of (str, dict)
        ``(part key, {"seeds": (...), "rows": [dict per seed], "curve": DataFrame or None})``. A
        failing simulation or estimator is reported in the rows' ``error`` column, not raised.
    """
    from microgrip.regressors import Differentiator

    todo = [p for p in job.parts if p.key not in done]
    if not todo:
        return []
    g = job.grid
    try:
        clean = _simulate(job)
    except (RuntimeError, ParameterError, ValueError) as exc:
        msg = f"simulation failed: {type(exc).__name__}: {exc}".splitlines()[0][:300]
        return [(p.key, {"seeds": p.seeds, "rows": [{"error": msg, "grip": ""} for _ in p.seeds], "curve": None})
                for p in todo]
    grip = clean.attrs["grip"]["status"] if "grip" in clean.attrs else ""
    clean.attrs = {}  # pandas deep-copies attrs on every column access: 20 % of a run's time
    truth = clean[["t", "c_true", "k_true"]]
    results = {p.key: {"seeds": p.seeds, "rows": [None] * len(p.seeds), "curve": None} for p in todo}
    groups: dict[tuple, list[Part]] = {}
    for p in todo:
        groups.setdefault((p.scenario.measurement, p.scenario.mismatch, p.snr_db), []).append(p)
    for (measurement, _, snr), parts in groups.items():
        sc = parts[0].scenario
        believed = sc.believed_gripper(GripperParams())
        diff = Differentiator(g.differentiator_window, g.differentiator_order) \
            if measurement == "angles-only" else None
        for seed in dict.fromkeys(s for p in parts for s in p.seeds):
            base, angle_sigma = _measured(clean, measurement, snr, seed)
            cache: dict[int, tuple[pd.DataFrame, dict]] = {}
            for p in parts:
                if seed not in p.seeds:
                    continue
                if p.spec.decimate not in cache:
                    cache[p.spec.decimate] = (_decimated(base, p.spec.decimate), {})
                data, regs = cache[p.spec.decimate]
                row, hist = _one_run(p, g, data, truth, believed, diff, regs, angle_sigma)
                row["grip"] = grip
                i = p.seeds.index(seed)
                results[p.key]["rows"][i] = row
                if p.curve and i == 0 and hist is not None:
                    results[p.key]["curve"] = metrics.convergence_curve(hist, truth, g.curve_points)
    return [(k, v) for k, v in results.items()]


# -- execution ----------------------------------------------------------------------------------
@dataclass
class BenchResult:
    """What :func:`run_grid` did: output files, and parts computed now vs reused from ``DIR/parts``."""

    out: Path
    runs: pd.DataFrame
    summary: pd.DataFrame
    computed: int = 0
    reused: int = 0
    jobs_run: int = 0
    wall_time_s: float = 0.0
    files: dict = field(default_factory=dict)


def _atomic_write(path: Path, write) -> None:
    """Write via ``write(tmp_path)`` to a temporary file beside ``path``, then rename it over."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _atomic_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def _part_path(out: Path, key: str) -> Path:
    return out / "parts" / f"{key}.pkl"


def _save_part(out: Path, key: str, payload: dict) -> None:
    _atomic_write(_part_path(out, key), lambda tmp: pd.to_pickle(payload, tmp))


def _connect(scheduler: str):
    """A Dask client of the scheduler at ``scheduler`` (Dask is imported only here)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise BenchError("--scheduler needs Dask: pip install microgrip[cluster]") from None
    try:
        return Client(scheduler, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise BenchError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None


def _execute(jobs: list[Job], done: frozenset[str], n_jobs: int, client, progress: bool
             ) -> Iterator[list[tuple[str, dict]]]:
    """Results of ``jobs`` as they finish: on the Dask ``client`` if given, else joblib processes."""
    from tqdm.auto import tqdm

    bar = tqdm(total=len(jobs), unit="trajectory", desc="bench", disable=not progress)
    try:
        if client is not None:
            from dask.distributed import as_completed

            futures = [client.submit(run_job, j, done, pure=False) for j in jobs]
            for fut in as_completed(futures):
                yield fut.result()
                bar.update()
        else:
            from joblib import Parallel, delayed

            results = Parallel(n_jobs=n_jobs, return_as="generator_unordered")(
                delayed(run_job)(j, done) for j in jobs)
            for res in results:
                yield res
                bar.update()
    finally:
        bar.close()


def run_grid(grid: Grid, out: str | Path, *, jobs: int | None = None, scheduler: str | None = None,
             progress: bool = True, specs: list[tuple[EstimatorSpec, type]] | None = None) -> BenchResult:
    """Run ``grid`` and write the reports into ``out``.

    Parameters
    ----------
    grid : Grid
        The sweep.
    out : path
        Output directory (created). Parts already in ``out/parts`` are reused.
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
    """
    t_start = time.perf_counter()
    specs = resolve_estimators(grid) if specs is None else specs
    out = Path(out)
    job_list, rows = plan(grid, specs)
    client = _connect(scheduler) if scheduler is not None else None
    (out / "parts").mkdir(parents=True, exist_ok=True)
    done = frozenset(p.key for j in job_list for p in j.parts if _part_path(out, p.key).exists())
    pending = sorted((j for j in job_list if any(p.key not in done for p in j.parts)), key=lambda j: -j.cost)
    n_jobs = jobs if jobs is not None else (os.cpu_count() or 1)
    computed = 0
    try:
        for results in _execute(pending, done, n_jobs, client, progress):
            for key, payload in results:
                _save_part(out, key, payload)
                computed += 1
    finally:
        if client is not None:
            client.close()
    total_parts = sum(len(j.parts) for j in job_list)
    runs, curves = _assemble(out, rows)
    summary = metrics.summarise(runs, grid.bands)
    files = _write_reports(out, grid, runs, summary, curves)
    wall = time.perf_counter() - t_start
    manifest = {"profile": grid.name, "parts": total_parts, "computed": computed,
                "reused": total_parts - computed, "trajectories": len(job_list), "jobs_run": len(pending),
                "rows": len(runs), "estimators": [s.label for s, _ in specs], "wall_time_s": wall,
                "workers": "dask:" + scheduler if scheduler else n_jobs, "grid": repr(grid)}
    _atomic_text(out / "manifest.json", json.dumps(manifest, indent=2, default=str) + "\n")
    files["manifest"] = out / "manifest.json"
    return BenchResult(out, runs, summary, computed, total_parts - computed, len(pending), wall, files)


def _assemble(out: Path, rows: list[dict]) -> tuple[pd.DataFrame, dict]:
    payloads: dict[str, dict] = {}
    table, curves = [], {}
    for r in rows:
        key = r["part"]
        if key not in payloads:
            payloads[key] = pd.read_pickle(_part_path(out, key))
        p = payloads[key]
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


# -- reports ------------------------------------------------------------------------------------
def _write_reports(out: Path, grid: Grid, runs: pd.DataFrame, summary: pd.DataFrame, curves: dict) -> dict:
    files = {"runs": out / "runs.csv", "summary": out / "summary.csv", "summary_md": out / "summary.md"}
    _atomic_write(files["runs"], lambda tmp: runs.to_csv(tmp, index=False))
    _atomic_write(files["summary"], lambda tmp: summary.to_csv(tmp, index=False))
    _atomic_text(files["summary_md"], metrics.summary_markdown(summary, f"Benchmark summary: profile {grid.name}",
                                                               band=grid.bands[0]))
    files["error_vs_snr"] = out / "error_vs_snr.png"
    _atomic_write(files["error_vs_snr"], lambda tmp: plot_error_vs_snr(summary, tmp))
    files["convergence"] = out / "convergence.png"
    _atomic_write(files["convergence"], lambda tmp: plot_convergence(curves, grid, tmp))
    return files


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


# -- command line -------------------------------------------------------------------------------
class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line instead of usage + message
        raise _ArgError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="microgrip bench", description="Run the estimator benchmark sweep and write CSV reports.")
    p.add_argument("--profile", default="quick", help=f"built-in grid: {', '.join(PROFILES)} (default quick)")
    p.add_argument("--out", required=True, type=Path, help="output directory (resumes from DIR/parts)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed scheduler at ADDRESS (pip install microgrip[cluster])")
    p.add_argument("--grid", type=Path, default=None, metavar="FILE.toml",
                   help="override or extend the profile's grid (see benchmarks.grid)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def bench_command(argv: list[str]) -> int:
    """``microgrip bench`` entry point; parses ``argv`` (without the subcommand).

    Returns 0 on success, 2 with one line on stderr for a bad request (nothing is written then).
    """
    prog = "microgrip bench"
    try:
        args = _parser().parse_args(argv)
    except _ArgError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    try:
        if args.jobs is not None and args.jobs < 1:
            raise BenchError(f"--jobs must be >= 1, got {args.jobs}")
        grid = profile(args.profile)
        if args.grid is not None:
            grid = load_grid(args.grid, grid)
        specs = resolve_estimators(grid)
        if args.scheduler is not None:
            try:
                import dask.distributed  # noqa: F401
            except ImportError:
                raise BenchError("--scheduler needs Dask: pip install microgrip[cluster]") from None
        check_folder(args.out, what="--out", inputs=[args.grid])  # a file, under a file, unwritable: now
    except (GridError, BenchError, MicrogripError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    try:
        res = run_grid(grid, args.out, jobs=args.jobs, scheduler=args.scheduler,
                       progress=not args.quiet and sys.stderr.isatty(),
                       specs=specs)
    except BenchError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    n_err = int((res.runs["error"].fillna("") != "").sum())
    print(f"{prog}: {len(res.runs)} runs ({res.computed} parts computed, {res.reused} reused) in "
          f"{res.wall_time_s:.1f} s -> {res.out}" + (f"; {n_err} runs failed (see the error column)" if n_err else ""))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(bench_command(sys.argv[1:]))
