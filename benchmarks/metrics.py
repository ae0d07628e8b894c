"""Benchmark metrics: pure functions of an estimate history and the truth (SI units).

One run (sample, scenario, estimator, noise level, seed) becomes one row of ``runs.csv``
(:func:`run_metrics`); :func:`summarise` aggregates the rows over seeds (median and interquartile
range) and :func:`summary_markdown` renders them. Nothing here simulates, estimates or writes files.

Conventions
-----------
* Relative errors are ``(estimate - true) / true`` against the true value *at that time* (a
  tissue switch changes it), dimensionless.
* "Second half" is ``t >= (t_0 + t_end) / 2`` of the simulated run.
* Settling times are measured from the last change of the true value (0, or the switch) until
  the relative error enters a band and stays in it to the end; NaN when it never does.
* The Cramér-Rao bound is that of the linear regression ``y = Phi w + e`` with white Gaussian
  ``e`` of the variance found at the true parameters, per joint: ``(sum_j Phi_j^T Phi_j /
  sigma_j^2)^-1`` over the estimator's effective window, the last ``(1 + lam) / (1 - lam)``
  samples for a forgetting factor ``lam < 1`` and every sample since the last change otherwise.
  The harness takes ``sigma_j^2`` as the long-run variance of the equation error, so that the
  correlation a smoothing differentiator puts into it is counted.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

__all__ = [
    "relative_error",
    "truth_at",
    "last_change_time",
    "settling_time",
    "second_half",
    "error_stats",
    "nees",
    "effective_window",
    "long_run_variance",
    "regression_crlb",
    "identifiable",
    "bound_metrics",
    "band_label",
    "run_metrics",
    "run_columns",
    "convergence_curve",
    "CURVE_COLUMNS",
    "summarise",
    "summary_markdown",
    "best_estimator",
    "GROUP_KEYS",
    "TIMING_COLUMNS",
]

#: Columns identifying a cell of the grid (one row of summary.csv per cell).
GROUP_KEYS = ("sample", "sample_kind", "c_true", "k_true", "scenario", "estimator", "snr_db")
#: Columns that measure time on this machine: the only ones allowed to differ between reruns.
TIMING_COLUMNS = ("wall_time_s", "us_per_update")
#: Columns of a convergence curve (:func:`convergence_curve`).
CURVE_COLUMNS = ("t", "c_rel_err", "k_rel_err")


def relative_error(estimate, true) -> np.ndarray:
    """``(estimate - true) / true``, element-wise (dimensionless)."""
    estimate = np.asarray(estimate, float)
    true = np.asarray(true, float)
    return (estimate - true) / true


def truth_at(t_truth, values, t) -> np.ndarray:
    """Piecewise-constant truth ``values`` (given at ``t_truth``) sampled at times ``t``."""
    t_truth = np.asarray(t_truth, float)
    idx = np.searchsorted(t_truth, np.asarray(t, float), side="right") - 1
    return np.asarray(values, float)[np.clip(idx, 0, len(t_truth) - 1)]


def last_change_time(t, *series) -> float:
    """The last instant (s) at which any of ``series`` changes value (``t[0]`` if none does)."""
    t = np.asarray(t, float)
    last = 0
    for s in series:
        s = np.asarray(s, float)
        changed = np.nonzero(s[1:] != s[:-1])[0]
        if changed.size:
            last = max(last, int(changed[-1]) + 1)
    return float(t[last])


def settling_time(t, estimate, true, band: float, t_change: float = 0.0) -> float:
    """Time (s) from ``t_change`` until ``|relative error| <= band`` holds to the end.

    Parameters
    ----------
    t : array_like
        Times of the estimates, s.
    estimate, true : array_like
        Estimate and true value at ``t`` (any unit, the same for both).
    band : float
        Relative error band, e.g. 0.05.
    t_change : float
        Last change of the true value, s; earlier samples are ignored.

    Returns
    -------
    float
        Seconds; NaN if the error is outside the band at the last sample (never settles) or
        there is no sample after ``t_change``. A NaN estimate counts as outside.
    """
    t = np.asarray(t, float)
    after = t >= t_change
    if not after.any():
        return math.nan
    err = np.abs(relative_error(np.asarray(estimate, float)[after], np.asarray(true, float)[after]))
    inside = err <= band  # NaN compares False: outside
    if not inside[-1]:
        return math.nan
    outside = np.nonzero(~inside)[0]
    first_ok = 0 if outside.size == 0 else int(outside[-1]) + 1
    return float(t[after][first_ok] - t_change)


def second_half(t, t_start: float, t_end: float) -> np.ndarray:
    """Boolean mask of ``t >= (t_start + t_end) / 2``."""
    return np.asarray(t, float) >= 0.5 * (t_start + t_end)


def error_stats(estimate, true, mask) -> tuple[float, float, float]:
    """(RMSE, bias, max |error|) of ``estimate - true`` over ``mask``, in their unit (NaN if empty)."""
    e = np.asarray(estimate, float)[mask] - np.asarray(true, float)[mask]
    if e.size == 0:
        return math.nan, math.nan, math.nan
    with np.errstate(over="ignore"):  # a diverged estimate's RMSE is inf, and says so
        return float(np.sqrt(np.mean(e * e))), float(np.mean(e)), float(np.max(np.abs(e)))


def nees(err_c, err_k, var_c, var_k, cov_ck, mask) -> float:
    """Mean normalised estimation error squared ``e^T P^-1 e`` over ``mask`` (2 if consistent).

    ``err_*`` are estimate - truth (SI), ``var_*``, ``cov_ck`` the reported covariance entries.
    Samples whose covariance is not positive definite are skipped; NaN if none is left.
    """
    ec, ek = np.asarray(err_c, float)[mask], np.asarray(err_k, float)[mask]
    a, d, b = (np.asarray(x, float)[mask] for x in (var_c, var_k, cov_ck))
    # Scale-free form: correlation r and normalised errors avoid the 1e-30 determinants.
    with np.errstate(invalid="ignore", divide="ignore"):
        sc, sk = np.sqrt(a), np.sqrt(d)
        r = b / (sc * sk)
        zc, zk = ec / sc, ek / sk
        val = (zc * zc - 2.0 * r * zc * zk + zk * zk) / (1.0 - r * r)
    ok = (a > 0) & (d > 0) & (np.abs(r) < 1) & np.isfinite(val)
    return float(np.mean(val[ok])) if ok.any() else math.nan


def effective_window(lam: float | None) -> float:
    """Memory of a forgetting factor in samples, ``(1 + lam) / (1 - lam)``; inf for None or 1."""
    if lam is None or lam >= 1.0:
        return math.inf
    if not 0.0 < lam < 1.0:
        raise ValueError(f"a forgetting factor is in (0, 1], got {lam!r}")
    return (1.0 + lam) / (1.0 - lam)


def long_run_variance(x, max_lag: int | None = None) -> np.ndarray:
    """Long-run (zero-frequency) variance of each column of ``x`` (Bartlett / Newey-West).

    ``sum_{|j| <= L} (1 - |j| / (L + 1)) gamma_j`` with ``gamma_j`` the lag-j autocovariance
    (about the mean), floored at 1e-3 of the plain variance. For white noise it is the variance;
    for noise smoothed over a window of W samples it is about W times larger, which is the
    variance of white noise carrying the same information per sample.

    Parameters
    ----------
    x : array_like
        Shape (n,) or (n, m).
    max_lag : int, optional
        Bandwidth L, samples; ``ceil(4 (n / 100)^(2/9))`` by default. Give a few filter windows
        for smoothed data.

    Returns
    -------
    numpy.ndarray
        Shape (m,) (0-d for 1-D input), in the unit of ``x`` squared.
    """
    a = np.asarray(x, float)
    one_d = a.ndim == 1
    a = a.reshape(len(a), -1)
    n = len(a)
    if n < 2:
        raise ValueError("long_run_variance needs at least 2 samples")
    lag = int(math.ceil(4 * (n / 100.0) ** (2.0 / 9.0))) if max_lag is None else int(max_lag)
    lag = max(0, min(lag, n - 1))
    a = a - a.mean(axis=0)
    spec = np.fft.rfft(a, n=2 * n, axis=0)  # zero-padded: linear, not circular, correlation
    acov = np.fft.irfft(spec * np.conj(spec), n=2 * n, axis=0)[:lag + 1] / n
    weights = 1.0 - np.arange(lag + 1) / (lag + 1.0)
    g0 = acov[0]
    out = g0 + 2.0 * (weights[1:, None] * acov[1:]).sum(axis=0)
    out = np.maximum(out, 1e-3 * g0)
    return out[0] if one_d else out


def regression_crlb(phi, residual, window: float = math.inf, noise_var=None) -> tuple[np.ndarray, np.ndarray, int]:
    """Cramér-Rao bound of (c, k) for the regression ``y = Phi w + e``, per-joint white noise.

    Parameters
    ----------
    phi : array_like, shape (n, m, 2)
        Regressors (columns multiply c and k), m equations (joints) per sample.
    residual : array_like, shape (n, m)
        ``y - Phi w_true``: the equation error at the true parameters, N m. Its mean square per
        joint is the noise variance ``sigma_j^2``.
    window : float
        Use the last ``window`` samples (rounded, at least 2); inf: all.
    noise_var : array_like, shape (m,), optional
        Noise variance per joint, (N m)^2, instead of the residual's mean square (e.g. its
        long-run variance when the residual is serially correlated).

    Returns
    -------
    (crlb, sigma, n) : (ndarray (2, 2), ndarray (m,), int)
        The bound (SI units squared: (N s/m)^2, (N/m)^2), the per-joint noise std (N m) and the
        number of samples used. A singular information matrix gives an infinite bound; a zero
        noise (exact data) gives a zero bound.
    """
    phi = np.asarray(phi, float)
    res = np.asarray(residual, float)
    if phi.ndim != 3 or phi.shape[-1] != 2 or res.shape != phi.shape[:2]:
        raise ValueError(f"phi must be (n, m, 2) and residual (n, m), got {phi.shape} and {res.shape}")
    n = phi.shape[0]
    if math.isfinite(window):
        n = int(min(n, max(2, round(window))))
    phi, res = phi[-n:], res[-n:]
    sigma = np.sqrt(np.mean(res * res, axis=0) if noise_var is None else np.asarray(noise_var, float))
    info = np.zeros((2, 2))
    for j in range(phi.shape[1]):
        a = phi[:, j, :].T @ phi[:, j, :]
        if sigma[j] == 0.0:
            if np.any(a):
                return np.zeros((2, 2)), sigma, n
            continue
        info += a / sigma[j] ** 2
    scale = np.sqrt(np.diag(info))
    if not np.all(scale > 0) or not np.all(np.isfinite(scale)):
        return np.full((2, 2), math.inf), sigma, n
    normed = info / np.outer(scale, scale)
    if np.linalg.cond(normed) > 1e14:
        return np.full((2, 2), math.inf), sigma, n
    return np.linalg.inv(normed) / np.outer(scale, scale), sigma, n


def identifiable(bound_std: float, value: float, threshold: float) -> bool:
    """Whether the bound lets the parameter be seen: ``bound_std / |value| <= threshold``."""
    return bool(np.isfinite(bound_std) and bound_std / abs(value) <= threshold)


def band_label(band: float) -> str:
    """Column tag of a settling band: 0.05 -> '5pct'."""
    return f"{band * 100:g}pct".replace(".", "p")


def run_metrics(history: pd.DataFrame, truth: pd.DataFrame, *, bands=(0.05, 0.01), crlb=None,
                crlb_window: float = math.nan, identifiability_threshold: float = 0.1,
                with_nees: bool = False) -> dict:
    """Metrics of one run.

    Parameters
    ----------
    history : pandas.DataFrame
        The runner's output: ``t`` (s), ``c`` (N s/m), ``k`` (N/m), ``c_std``, ``k_std``,
        ``cov_ck`` (reported covariance, SI). NaN estimates (an estimator that does not estimate
        a parameter) give NaN metrics for it.
    truth : pandas.DataFrame
        ``t``, ``c_true``, ``k_true`` of the simulated run (the full time axis).
    bands : sequence of float
        Relative bands of the settling times.
    crlb : ndarray (2, 2), optional
        Cramér-Rao bound of (c, k), see :func:`regression_crlb`.
    crlb_window : float
        Samples the bound covers (reported as is).
    identifiability_threshold : float
        ``sqrt(CRLB) / value`` above which a parameter is flagged not identifiable.
    with_nees : bool
        Compute the NEES (the reported covariance is a state covariance).

    Returns
    -------
    dict
        Column name -> value; see the README for the list and units.
    """
    t = history["t"].to_numpy(float)
    tt = truth["t"].to_numpy(float)
    out: dict = {"n_updates": int(len(t))}
    true = {p: truth_at(tt, truth[f"{p}_true"].to_numpy(float), t) for p in ("c", "k")}
    t_change = last_change_time(tt, truth["c_true"].to_numpy(float), truth["k_true"].to_numpy(float))
    late = second_half(t, float(tt[0]), float(tt[-1]))
    for p in ("c", "k"):
        est = history[p].to_numpy(float)
        tv = true[p]
        out[f"{p}_hat"] = float(est[-1])
        out[f"{p}_rel_err"] = float(relative_error(est[-1], tv[-1]))
        for b in bands:
            out[f"{p}_settle_{band_label(b)}_s"] = settling_time(t, est, tv, b, t_change)
        rmse, bias, emax = error_stats(est, tv, late)
        ref = abs(float(tv[-1]))
        out[f"{p}_rmse"], out[f"{p}_bias"], out[f"{p}_maxerr"] = rmse, bias, emax
        out[f"{p}_rmse_rel"], out[f"{p}_bias_rel"] = rmse / ref, bias / ref
        out[f"{p}_std"] = float(history[f"{p}_std"].to_numpy(float)[-1])
        # the stated sigma judged on the final estimate: z-score and whether 2 sigma covers the truth;
        # and the error against the record's output-error bound (the runner's <p>_crlb), when known
        err = float(est[-1] - tv[-1])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = float(np.float64(err) / np.float64(out[f"{p}_std"]))
            bound = float(history[f"{p}_crlb"].to_numpy(float)[-1]) if f"{p}_crlb" in history else math.nan
            out[f"{p}_z"] = z
            out[f"{p}_covered"] = math.nan if math.isnan(z) else float(abs(z) <= 2.0)
            out[f"{p}_oe_crlb"] = bound
            out[f"{p}_oe_efficiency"] = float(abs(np.float64(err)) / np.float64(bound))
    if with_nees:
        out["nees"] = nees(history["c"] - true["c"], history["k"] - true["k"], history["c_std"] ** 2,
                           history["k_std"] ** 2, history["cov_ck"], late)
    else:
        out["nees"] = math.nan
    out.update(bound_metrics(crlb, float(true["c"][-1]), float(true["k"][-1]), identifiability_threshold))
    for p in ("c", "k"):
        with np.errstate(divide="ignore", invalid="ignore"):
            out[f"{p}_efficiency"] = float(np.float64(out[f"{p}_rmse"]) / np.float64(out[f"crlb_{p}_std"]))
    out["crlb_window"] = crlb_window
    return out


def run_columns(bands=(0.05, 0.01)) -> tuple[str, ...]:
    """The keys of :func:`run_metrics` for settling ``bands``, in its order."""
    per = {p: (f"{p}_hat", f"{p}_rel_err", *(f"{p}_settle_{band_label(b)}_s" for b in bands), f"{p}_rmse",
               f"{p}_bias", f"{p}_maxerr", f"{p}_rmse_rel", f"{p}_bias_rel", f"{p}_std", f"{p}_z", f"{p}_covered",
               f"{p}_oe_crlb", f"{p}_oe_efficiency") for p in ("c", "k")}
    bound = tuple(f"{x}_{p}" if x == "identifiable" else f"crlb_{p}_{x}" for p in ("c", "k")
                  for x in ("std", "rel", "identifiable"))
    return ("n_updates", *per["c"], *per["k"], "nees", *bound, "c_efficiency", "k_efficiency", "crlb_window")


def bound_metrics(crlb, c_true: float, k_true: float, identifiability_threshold: float = 0.1) -> dict:
    """``crlb_<p>_std`` (SI), ``crlb_<p>_rel`` and ``identifiable_<p>`` for p = c, k.

    ``crlb`` is the (2, 2) bound of (c, k) or None (then NaN and not identifiable).
    """
    bound = np.full((2, 2), math.nan) if crlb is None else np.asarray(crlb, float)
    out: dict = {}
    for i, (p, ref) in enumerate((("c", abs(c_true)), ("k", abs(k_true)))):
        std = float(np.sqrt(bound[i, i])) if bound[i, i] >= 0 else math.nan
        out[f"crlb_{p}_std"] = std
        out[f"crlb_{p}_rel"] = std / ref
        out[f"identifiable_{p}"] = identifiable(std, ref, identifiability_threshold)
    return out


def convergence_curve(history: pd.DataFrame, truth: pd.DataFrame, points: int = 200) -> pd.DataFrame:
    """``t`` (s), ``c_rel_err``, ``k_rel_err`` at about ``points`` evenly spaced samples (for plots)."""
    t = history["t"].to_numpy(float)
    idx = np.unique(np.linspace(0, len(t) - 1, max(2, min(points, len(t)))).round().astype(int))
    tt = truth["t"].to_numpy(float)
    out = {"t": t[idx]}
    for p in ("c", "k"):
        tv = truth_at(tt, truth[f"{p}_true"].to_numpy(float), t[idx])
        out[f"{p}_rel_err"] = relative_error(history[p].to_numpy(float)[idx], tv)
    return pd.DataFrame(out)


def _iqr(x: pd.Series) -> float:
    x = x.dropna()
    if not len(x):
        return math.nan
    with np.errstate(invalid="ignore"):  # inf - inf (a diverged run) is an undefined spread: NaN
        return float(x.quantile(0.75) - x.quantile(0.25))


def summarise(runs: pd.DataFrame, bands=(0.05, 0.01)) -> pd.DataFrame:
    """Aggregate ``runs`` over seeds: median and interquartile range per grid cell.

    Error metrics are taken in absolute value (``c_abs_rel_err`` etc.). Where the bound says a
    parameter cannot be seen (``identifiable_<p>`` false in any of the cell's runs), its error,
    settling and efficiency columns are NaN (blank in the CSV), not a misleading number.

    Returns
    -------
    pandas.DataFrame
        :data:`GROUP_KEYS`, ``n_runs``, ``identifiable_c``, ``identifiable_k`` and
        ``<metric>_median``, ``<metric>_iqr`` columns, in the order of ``runs``.
    """
    df = runs.copy()
    per_param = []
    for p in ("c", "k"):
        df[f"{p}_abs_rel_err"] = df[f"{p}_rel_err"].abs()
        df[f"{p}_abs_bias_rel"] = df[f"{p}_bias_rel"].abs()
        per_param.append([f"{p}_abs_rel_err", *[f"{p}_settle_{band_label(b)}_s" for b in bands],
                          f"{p}_rmse_rel", f"{p}_abs_bias_rel", f"{p}_efficiency", f"{p}_oe_efficiency"])
    common = ["crlb_c_rel", "crlb_k_rel", "nees", "us_per_update"]
    metrics = per_param[0] + per_param[1] + common
    keys = list(GROUP_KEYS)
    grouped = df.groupby(keys, sort=False, dropna=False)
    agg = grouped[metrics].median()
    agg.columns = [f"{m}_median" for m in metrics]
    iqr = grouped[metrics].agg(_iqr)
    iqr.columns = [f"{m}_iqr" for m in metrics]
    # over the seeds: the fraction whose 2-sigma interval covers the truth (about 0.95 for an honest
    # sigma), failures (a one-line error) and divergences among them
    df["_failed"] = df["error"].fillna("").astype(str) != ""
    df["_diverged"] = df["error"].fillna("").astype(str).str.contains("Diverged|diverged|not finite")
    for p in ("c", "k"):
        df["_diverged"] |= ~df["_failed"] & ~np.isfinite(df[f"{p}_hat"].astype(float)) & df[f"{p}_hat"].notna()
    grouped = df.groupby(keys, sort=False, dropna=False)
    counts = pd.concat([grouped[f"{p}_covered"].mean().rename(f"{p}_coverage") for p in ("c", "k")]
                       + [grouped["_failed"].sum().rename("failures"), grouped["_diverged"].sum().rename("diverged")],
                       axis=1)
    out = pd.concat([grouped.size().rename("n_runs"),
                     grouped["identifiable_c"].all(), grouped["identifiable_k"].all(), counts, agg, iqr], axis=1)
    for p, cols in zip(("c", "k"), per_param, strict=False):
        hidden = ~out[f"identifiable_{p}"].astype(bool)
        for m in cols:
            out.loc[hidden, [f"{m}_median", f"{m}_iqr"]] = math.nan
        out.loc[hidden, f"{p}_coverage"] = math.nan
    order = ["n_runs", "identifiable_c", "identifiable_k", "c_coverage", "k_coverage", "failures", "diverged"]
    for m in metrics:
        order += [f"{m}_median", f"{m}_iqr"]
    return out[order].reset_index()


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return ""
        return f"{v:.3g}"
    return str(v)


def _table(df: pd.DataFrame) -> str:
    head = "| " + " | ".join(df.columns) + " |"
    rule = "|" + "|".join("---" for _ in df.columns) + "|"
    rows = ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([head, rule, *rows])


def summary_markdown(summary: pd.DataFrame, title: str = "Benchmark summary", max_rows: int = 400,
                     band: float = 0.05) -> str:
    """``summary`` as readable Markdown.

    First an overview over samples (per scenario, estimator and noise level: the median over the
    identifiable samples of the per-sample medians, and how many samples were identifiable), then
    the per-sample table: all of it if it has at most ``max_rows`` rows, else the paper samples
    only (the complete table is ``summary.csv``). Blank cells: not identifiable or not computed.
    """
    s = summary
    lines = [f"# {title}", "",
             "Relative errors are |estimate - true| / true (final value); settling in s; blank = "
             "not identifiable by the Cramer-Rao bound, or never settled.", ""]
    ov = s.groupby(["scenario", "estimator", "snr_db"], sort=False).agg(
        samples=("sample", "size"),
        ident_c=("identifiable_c", "sum"),
        ident_k=("identifiable_k", "sum"),
        c_err=("c_abs_rel_err_median", "median"),
        k_err=("k_abs_rel_err_median", "median"),
        c_settle=(f"c_settle_{band_label(band)}_s_median", "median"),
        k_settle=(f"k_settle_{band_label(band)}_s_median", "median"),
        c_eff=("c_efficiency_median", "median"),
        k_eff=("k_efficiency_median", "median"),
        us_per_update=("us_per_update_median", "median"),
    ).reset_index()
    lines += ["## Overview (median over samples)", "", _table(ov), ""]
    tag = band_label(band)
    cols = ["sample", "scenario", "estimator", "snr_db", "n_runs", "c_abs_rel_err_median", "c_abs_rel_err_iqr",
            "k_abs_rel_err_median", "k_abs_rel_err_iqr", f"c_settle_{tag}_s_median", f"k_settle_{tag}_s_median",
            "c_efficiency_median", "k_efficiency_median", "crlb_c_rel_median", "crlb_k_rel_median", "nees_median"]
    cols = [c for c in cols if c in s.columns]
    part = s if len(s) <= max_rows else s[s["sample_kind"] == "paper"]
    heading = "## Per sample" if part is s else "## Paper samples (all samples: summary.csv)"
    lines += [heading, "", _table(part[cols]), ""]
    return "\n".join(lines)


def best_estimator(summary: pd.DataFrame, snr_db: float, scenario: str = "angles-only",
                   samples=None, common: bool = True) -> pd.DataFrame:
    """Estimators ranked for one noise level and scenario, best first.

    The score of an estimator on a sample is the larger of its median c and k errors, counting
    only the parameters the bound says are identifiable there; an identifiable parameter that the
    estimator does not estimate (NaN) scores inf. The ranking is by the median score over
    ``samples`` (default: all; with ``common``, only those on which every estimator ran, since a
    budget may run the slow ones on a subset). Returns one row per estimator: ``estimator``, ``c_err``,
    ``k_err`` (median over samples of the per-sample median errors), ``score``, ``samples``.
    """
    s = summary[(summary["scenario"] == scenario) & (summary["snr_db"] == float(snr_db))]
    if samples is not None:
        s = s[s["sample"].isin(list(samples))]
    if common and len(s):
        shared = set.intersection(*s.groupby("estimator")["sample"].agg(set))
        s = s[s["sample"].isin(shared)]
    terms = []
    for p in ("c", "k"):
        err = s[f"{p}_abs_rel_err_median"].astype(float)
        terms.append(err.fillna(math.inf).where(s[f"identifiable_{p}"].astype(bool)))
    s = s.assign(score=pd.concat(terms, axis=1).max(axis=1, skipna=True))
    out = s.groupby("estimator", sort=False).agg(c_err=("c_abs_rel_err_median", "median"),
                                                 k_err=("k_abs_rel_err_median", "median"),
                                                 score=("score", "median"), samples=("sample", "nunique"))
    return out.sort_values("score", kind="stable").reset_index()
