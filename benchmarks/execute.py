"""Executing a sweep: one job in a worker, and the loop that runs the jobs (joblib or Dask).

:func:`run_job` simulates a job's trajectory once, makes the measured data of each (recipe, noise
level, seed) once, feeds it to every estimator that shares it and computes the metrics of each
run. It is a pure function of the job: the seeds are explicit, and only the timing columns
(:data:`~benchmarks.metrics.TIMING_COLUMNS`) change on a rerun. :func:`execute` runs jobs in
processes with joblib (default: one per core) or on a Dask cluster, with a tqdm progress bar, and
yields their results as they finish; it writes nothing (the caller stores each result).

This is the one module that calls the simulator, the estimator runner and the estimators
(:func:`_make_estimator`, :func:`_estimate`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd

from microgrip.errors import MicrogripError, SettingError
from microgrip.measure import Noise, apply_noise
from microgrip.params import GripperParams

from . import metrics
from .grid import Grid
from .plan import Job, Part

__all__ = ["ANGLE_COLUMNS", "STATE_COLUMNS", "row_columns", "run_job", "connect", "execute"]

#: What an angles-only estimator is given (a sensor reading); exact-state adds the derivatives.
ANGLE_COLUMNS = ("t", "theta2", "theta4", "tau2", "tau4")
STATE_COLUMNS = ANGLE_COLUMNS + ("theta2_dot", "theta4_dot", "theta2_ddot", "theta4_ddot")


def row_columns(bands) -> tuple[str, ...]:
    """Every column a run's row (one seed of a part) may hold, for settling ``bands``.

    A successful run has all of them; a failed one has ``error`` (the message), ``grip`` and
    whatever was known before it failed (the bound, the sample period).
    """
    return ("dt_s", "error", *metrics.run_columns(bands), *metrics.TIMING_COLUMNS, "grip")


# -- the one place that calls the simulator, the runner and the estimators -------------------------
def _simulate(job: Job) -> pd.DataFrame:
    from microgrip.simulate import simulate

    g = job.grid
    return simulate(g.schedule(job.sample, job.trajectory), g.controller(job.trajectory), duration=g.duration,
                    rate=g.rate, engine=g.engine, rtol=g.rtol)


def _make_estimator(part: Part, told: dict | None = None):
    """A fresh estimator of ``part``, with its settings and the noise levels it is ``told``."""
    return part.estimator(**{**part.spec.kwargs, **(told or {})})


def _record(data: pd.DataFrame):
    from microgrip.records import record_from_frame

    return record_from_frame(data, source="bench data")


def _calibration(data: pd.DataFrame, believed: GripperParams, hold: str, noisy: bool):
    """The calibration every estimator of one data set shares. Noisy angles-only data of one tissue
    get the output-error fit, as ``microgrip estimate`` does: the record's bound (``<p>_crlb``, the
    harness's ``<p>_oe_efficiency``), the regression audit, the filters' start; noise-free,
    exact-state or tissue-switch data only the noise floor and the known hold (the paper's setting)."""
    from estimators.calibration import calibrate

    rec = _record(data)
    try:
        return calibrate(rec, believed, hold=hold, fit=noisy and not rec.has_derivatives)
    except MicrogripError:  # the fit failed: the estimators still run on the noise floor
        return calibrate(rec, believed, hold=hold, fit=False)


def _estimate(est, data: pd.DataFrame, believed: GripperParams, diff, cal) -> pd.DataFrame:
    """The estimate history of ``est`` fed ``data`` (the estimator runner's public contract)."""
    from estimators.runner import run

    rec = _record(data)
    return run(est, rec, believed, calibration=cal, derivatives="measured" if rec.has_derivatives else "derive",
               differentiator=diff, bound=cal.initial is not None)


# -- one job (runs in a worker) -----------------------------------------------------------------
def _measured(clean: pd.DataFrame, measurement: str, snr_db: float, seed: int
              ) -> tuple[pd.DataFrame, tuple[float, float] | None]:
    """What the estimator is given (noisy angles, and the exact derivatives in exact-state), and
    the noise std on (theta2, theta4) in rad (None when noise-free)."""
    cols = list(STATE_COLUMNS if measurement == "exact-state" else ANGLE_COLUMNS)
    if measurement == "exact-state":  # an ideal rate sensor: the simulator's exact derivatives
        clean = clean.assign(**{c: clean[f"{c}_true"] for c in STATE_COLUMNS[len(ANGLE_COLUMNS):]})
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

    rec = _record(data)
    reg = build_regression(rec, gripper, joints=joints, differentiator=diff,
                           derivatives="measured" if rec.has_derivatives else "derive")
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
             regs: dict, angle_sigma: tuple[float, float] | None, cal) -> tuple[dict, pd.DataFrame | None]:
    row: dict = {"dt_s": float(data["t"].iloc[1] - data["t"].iloc[0]), "error": ""}
    hist = None
    try:
        est = _make_estimator(part)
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
            est = _make_estimator(part, told)
        bound = metrics.regression_crlb(reg.phi, reg.residual, metrics.effective_window(_lam(est)),
                                        noise_var=reg.noise_var)
        # the bound is known even if the estimator fails below
        row.update(metrics.bound_metrics(bound[0], float(truth["c_true"].iloc[-1]), float(truth["k_true"].iloc[-1]),
                                         grid.identifiability_threshold))
        t0 = time.perf_counter()
        hist = _estimate(est, data, believed, diff, cal)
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

    Parameters
    ----------
    job : Job
        The trajectory and its parts (:func:`benchmarks.plan.plan`).
    done : frozenset of str
        Keys of the parts already stored: skipped.

    Returns
    -------
    list of (str, dict)
        ``(part key, {"seeds": (...), "rows": [dict per seed], "curve": DataFrame or None})``,
        the rows' columns among :func:`row_columns`. A failing simulation or estimator is
        reported in the rows' ``error`` column, not raised.
    """
    from microgrip.regressors import Differentiator

    todo = [p for p in job.parts if p.key not in done]
    if not todo:
        return []
    g = job.grid
    try:
        clean = _simulate(job)
    except (MicrogripError, RuntimeError, ValueError) as exc:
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
            cache: dict[int, tuple[pd.DataFrame, dict, object]] = {}
            hold = "zoh" if job.trajectory.controller == "digital-grip" else "cubic"
            for p in parts:
                if seed not in p.seeds:
                    continue
                if p.spec.decimate not in cache:
                    data = _decimated(base, p.spec.decimate)
                    # a tissue switch has no single-tissue fit (and the fit's fallback starts would be
                    # spent on it): the paper's setting there
                    fit = angle_sigma is not None and job.trajectory.switch is None
                    cache[p.spec.decimate] = (data, {}, _calibration(data, believed, hold, fit))
                data, regs, cal = cache[p.spec.decimate]
                row, hist = _one_run(p, g, data, truth, believed, diff, regs, angle_sigma, cal)
                row["grip"] = grip
                i = p.seeds.index(seed)
                results[p.key]["rows"][i] = row
                if p.curve and i == 0 and hist is not None:
                    results[p.key]["curve"] = metrics.convergence_curve(hist, truth, g.curve_points)
    return [(k, v) for k, v in results.items()]


# -- the execution loop -------------------------------------------------------------------------
def connect(scheduler: str):
    """A Dask client of the scheduler at ``scheduler`` (Dask is imported only here).

    Raises
    ------
    microgrip.errors.SettingError
        Dask is not installed, or the scheduler cannot be reached.
    """
    try:
        from dask.distributed import Client
    except ImportError:
        raise SettingError("--scheduler needs Dask: pip install microgrip[cluster]") from None
    try:
        return Client(scheduler, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SettingError(f"cannot reach the Dask scheduler at {scheduler!r}: {exc}") from None


def execute(jobs: list[Job], done: frozenset[str], n_jobs: int, client, progress: bool
            ) -> Iterator[list[tuple[str, dict]]]:
    """Results of ``jobs`` (:func:`run_job`) as they finish, in any order.

    Parameters
    ----------
    jobs : list of Job
        The jobs to run.
    done : frozenset of str
        Keys of the parts already stored (not recomputed).
    n_jobs : int
        joblib worker processes (1: in this process).
    client : dask.distributed.Client or None
        Run on this Dask cluster instead of joblib.
    progress : bool
        Show a tqdm bar, one step per job (trajectory).
    """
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
