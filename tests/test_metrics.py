"""benchmarks.metrics: pure functions, checked against hand-computed values and Monte Carlo."""

import math

import numpy as np
import pandas as pd
import pytest

from benchmarks import metrics as m


def test_relative_error_and_truth_lookup():
    assert m.relative_error(1.1, 1.0) == pytest.approx(0.1)
    t_truth = np.array([0.0, 0.5, 1.0])
    vals = np.array([1.0, 2.0, 2.0])
    assert list(m.truth_at(t_truth, vals, [0.0, 0.49, 0.5, 0.75, 1.0])) == [1.0, 1.0, 2.0, 2.0, 2.0]
    assert m.last_change_time(t_truth, vals) == 0.5
    assert m.last_change_time(t_truth, np.ones(3)) == 0.0


def test_settling_time_enters_and_stays():
    t = np.linspace(0.0, 1.0, 101)
    true = np.full_like(t, 2.0)
    est = np.where(t < 0.3, 3.0, 2.0 * 1.02)  # 50 % off, then 2 % off from t = 0.3
    assert m.settling_time(t, est, true, 0.05) == pytest.approx(0.3)
    assert math.isnan(m.settling_time(t, est, true, 0.01))  # never within 1 %
    # leaves the band at the end: never settled
    est2 = est.copy()
    est2[-1] = 3.0
    assert math.isnan(m.settling_time(t, est2, true, 0.05))
    # measured from the last change of the truth
    assert m.settling_time(t, est, true, 0.05, t_change=0.2) == pytest.approx(0.1)
    assert m.settling_time(t, est, true, 0.05, t_change=0.5) == pytest.approx(0.0)
    # a NaN estimate is outside every band
    est3 = est.copy()
    est3[50] = np.nan
    assert m.settling_time(t, est3, true, 0.05) == pytest.approx(t[51])


def test_error_stats_and_second_half():
    t = np.arange(10.0)
    mask = m.second_half(t, 0.0, 9.0)
    assert mask.sum() == 5  # t >= 4.5
    est = np.arange(10.0) + np.array([0, 0, 0, 0, 0, 1, -1, 1, -1, 3])
    rmse, bias, emax = m.error_stats(est, np.arange(10.0), mask)
    assert rmse == pytest.approx(math.sqrt((1 + 1 + 1 + 1 + 9) / 5))
    assert bias == pytest.approx(3 / 5)
    assert emax == 3.0
    assert all(math.isnan(v) for v in m.error_stats(est, est, np.zeros(10, bool)))


def test_nees_matches_explicit_inverse():
    rng = np.random.default_rng(1)
    n = 50
    ec, ek = rng.normal(0, 1e-6, n), rng.normal(0, 1e-3, n)
    var_c, var_k = np.full(n, 4e-12), np.full(n, 9e-7)
    cov = np.full(n, 0.3 * 2e-6 * 3e-4 * 3)
    expected = np.mean([np.array([a, b]) @ np.linalg.inv([[vc, cv], [cv, vk]]) @ np.array([a, b])
                        for a, b, vc, vk, cv in zip(ec, ek, var_c, var_k, cov, strict=True)])
    got = m.nees(ec, ek, var_c, var_k, cov, np.ones(n, bool))
    assert got == pytest.approx(expected, rel=1e-10)
    # consistent errors average to the dimension, 2
    L = np.linalg.cholesky(np.array([[4.0, 1.0], [1.0, 2.0]]))
    e = rng.standard_normal((20000, 2)) @ L.T
    ones = np.ones(len(e))
    assert m.nees(e[:, 0], e[:, 1], 4 * ones, 2 * ones, 1 * ones, ones.astype(bool)) == pytest.approx(2.0, rel=0.03)
    # no valid covariance left: NaN
    assert math.isnan(m.nees(ec, ek, -var_c, var_k, cov, np.ones(n, bool)))


def test_effective_window():
    assert m.effective_window(0.99) == pytest.approx(199.0)
    assert m.effective_window(1.0) == math.inf
    assert m.effective_window(None) == math.inf
    with pytest.raises(ValueError):
        m.effective_window(0.0)


def test_long_run_variance():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((5000, 2))
    # equals the Bartlett formula written out
    a = x - x.mean(axis=0)
    lag = 7
    brute = np.mean(a * a, axis=0) + sum(2 * (1 - j / (lag + 1)) * np.sum(a[j:] * a[:-j], axis=0) / len(a)
                                         for j in range(1, lag + 1))
    assert np.allclose(m.long_run_variance(x, lag), brute, rtol=1e-12)
    # white: the variance; a 10-sample moving average: ~10 times the plain variance
    assert m.long_run_variance(x[:, 0]) == pytest.approx(1.0, rel=0.1)
    ma = np.convolve(rng.standard_normal(200_000), np.ones(10) / 10, mode="valid")
    assert m.long_run_variance(ma, 40) == pytest.approx(10 * ma.var(), rel=0.1)


def _regression(n, rng, noise=1e-3):
    phi = np.stack([rng.normal(0, 1.0, (n, 2)), rng.normal(0, 3.0, (n, 2))], axis=2)  # (n, m=2, 2)
    w = np.array([0.5, -2.0])
    y = phi @ w + noise * rng.standard_normal((n, 2)) * np.array([1.0, 2.0])
    return phi, y, w


def test_regression_crlb_formula_window_and_edge_cases():
    rng = np.random.default_rng(3)
    phi, y, w = _regression(400, rng)
    res = y - phi @ w
    bound, sigma, n = m.regression_crlb(phi, res)
    info = sum(phi[:, j].T @ phi[:, j] / np.mean(res[:, j] ** 2) for j in range(2))
    assert n == 400
    assert np.allclose(bound, np.linalg.inv(info), rtol=1e-10)
    assert np.allclose(sigma, np.sqrt(np.mean(res ** 2, axis=0)))
    # the window keeps the last samples only
    b50, _, n50 = m.regression_crlb(phi, res, window=50.4)
    assert n50 == 50
    assert np.allclose(b50, m.regression_crlb(phi[-50:], res[-50:])[0])
    # given noise variances replace the residual's
    b_given, _, _ = m.regression_crlb(phi, res, noise_var=[4e-6, 4e-6])
    info_given = sum(phi[:, j].T @ phi[:, j] / 4e-6 for j in range(2))
    assert np.allclose(b_given, np.linalg.inv(info_given))
    # exact data: zero bound; collinear regressors: infinite bound
    assert np.all(m.regression_crlb(phi, np.zeros_like(res))[0] == 0)
    collinear = np.repeat(phi[..., :1], 2, axis=2)
    assert np.all(np.isinf(m.regression_crlb(collinear, res)[0]))
    with pytest.raises(ValueError):
        m.regression_crlb(phi[:, 0], res)


def test_regression_crlb_is_the_least_squares_variance():
    """Monte Carlo: the variance of the (weighted) least-squares fit attains the bound."""
    rng = np.random.default_rng(4)
    phi, _, w = _regression(200, rng)
    sd = np.array([1e-3, 2e-3])
    fits = []
    for _ in range(400):
        y = phi @ w + sd * rng.standard_normal((200, 2))
        A = sum(phi[:, j].T @ phi[:, j] / sd[j] ** 2 for j in range(2))
        b = sum(phi[:, j].T @ y[:, j] / sd[j] ** 2 for j in range(2))
        fits.append(np.linalg.solve(A, b))
    emp = np.cov(np.array(fits).T)
    bound, _, _ = m.regression_crlb(phi, np.zeros((200, 2)) + 1.0, noise_var=sd ** 2)
    assert np.allclose(np.diag(emp), np.diag(bound), rtol=0.2)


def test_identifiable_and_band_label():
    assert m.identifiable(1e-3, 1.0, 0.1)
    assert not m.identifiable(0.2, 1.0, 0.1)
    assert not m.identifiable(math.inf, 1.0, 0.1)
    assert not m.identifiable(math.nan, 1.0, 0.1)
    assert m.band_label(0.05) == "5pct" and m.band_label(0.005) == "0p5pct"


def _history(t, c, k, sd=(1e-7, 1e-5)):
    n = len(t)
    return pd.DataFrame({"t": t, "c": c, "k": k, "c_std": np.full(n, sd[0]), "k_std": np.full(n, sd[1]),
                         "cov_ck": np.zeros(n)})


def test_run_metrics_on_a_known_history():
    t = np.linspace(0, 1, 1001)
    truth = pd.DataFrame({"t": t, "c_true": np.full_like(t, 1e-5), "k_true": np.full_like(t, 1e-3)})
    c = np.where(t < 0.2, 2e-5, 1e-5 * 1.003)
    k = np.where(t < 0.4, 0.0, 1e-3 * 0.99)
    hist = _history(t, c, k)
    crlb = np.diag([(1e-8) ** 2, (1e-4) ** 2])
    row = m.run_metrics(hist, truth, crlb=crlb, crlb_window=123, identifiability_threshold=0.05, with_nees=True)
    assert row["n_updates"] == 1001
    assert row["c_rel_err"] == pytest.approx(0.003) and row["k_rel_err"] == pytest.approx(-0.01)
    assert row["c_settle_5pct_s"] == pytest.approx(0.2) and row["c_settle_1pct_s"] == pytest.approx(0.2)
    assert row["k_settle_5pct_s"] == pytest.approx(0.4) and math.isnan(row["k_settle_1pct_s"])  # 1 % is not "within"
    assert row["c_rmse"] == pytest.approx(3e-8) and row["c_bias"] == pytest.approx(3e-8)
    assert row["k_rmse_rel"] == pytest.approx(0.01)
    assert row["c_std"] == 1e-7
    assert row["crlb_c_std"] == pytest.approx(1e-8) and row["crlb_k_rel"] == pytest.approx(0.1)
    assert row["c_efficiency"] == pytest.approx(3.0)
    assert row["identifiable_c"] and not row["identifiable_k"]
    assert row["crlb_window"] == 123
    # NEES over the second half: (3e-8/1e-7)^2 + (1e-5/1e-5)^2
    assert row["nees"] == pytest.approx(0.09 + 1.0)
    assert math.isnan(m.run_metrics(hist, truth)["nees"])


def test_run_columns_are_the_keys_of_run_metrics():
    t = np.linspace(0, 1, 11)
    truth = pd.DataFrame({"t": t, "c_true": np.ones_like(t), "k_true": np.ones_like(t)})
    for bands in ((0.05, 0.01), (0.2,)):
        row = m.run_metrics(_history(t, np.ones_like(t), np.ones_like(t)), truth, bands=bands)
        assert tuple(row) == m.run_columns(bands)
    assert tuple(m.convergence_curve(_history(t, t + 1, t + 1), truth, 5).columns) == m.CURVE_COLUMNS


def test_run_metrics_tissue_switch_uses_the_truth_at_each_time():
    t = np.linspace(0, 1, 101)
    c_true = np.where(t < 0.5, 1.0, 2.0)
    truth = pd.DataFrame({"t": t, "c_true": c_true, "k_true": np.ones_like(t)})
    c = np.where(t < 0.7, 1.0, 2.0)  # follows 0.2 s after the switch
    row = m.run_metrics(_history(t, c, np.ones_like(t)), truth)
    assert row["c_rel_err"] == 0.0
    assert row["c_settle_5pct_s"] == pytest.approx(0.2)
    assert row["c_maxerr"] == 1.0


def _runs():
    rows = []
    for est, c_err in (("good", 0.01), ("bad", 0.2), ("konly", math.nan)):
        for seed, jitter in enumerate((0.5, 1.0, 1.5, 2.0)):
            for sample, ident_c in (("s1", True), ("s2", False)):
                rows.append({"sample": sample, "sample_kind": "random", "c_true": 1.0, "k_true": 1.0,
                             "scenario": "angles-only", "estimator": est, "snr_db": 40.0, "seed": seed,
                             "c_rel_err": -c_err * jitter, "k_rel_err": 0.001 * jitter,
                             "c_settle_5pct_s": 0.1, "k_settle_5pct_s": 0.1, "c_settle_1pct_s": 0.2,
                             "k_settle_1pct_s": 0.2, "c_rmse_rel": c_err, "k_rmse_rel": 0.001,
                             "c_bias_rel": 0.0, "k_bias_rel": 0.0, "c_efficiency": 1.0, "k_efficiency": 1.0,
                             "crlb_c_rel": 0.01 if ident_c else 0.5, "crlb_k_rel": 0.001, "nees": math.nan,
                             "identifiable_c": ident_c, "identifiable_k": True, "us_per_update": 1.0,
                             "c_hat": 1.0 - c_err * jitter, "k_hat": 1.0 + 0.001 * jitter,
                             "c_covered": {"good": 1.0, "bad": 0.0}.get(est, math.nan), "k_covered": 1.0,
                             "c_oe_efficiency": 100 * c_err * jitter, "k_oe_efficiency": 0.1 * jitter,
                             "error": "DivergedError: gone" if (est == "bad" and seed == 3) else ""})
    return pd.DataFrame(rows)


def test_summarise_median_iqr_and_hidden_parameters():
    s = m.summarise(_runs())
    assert len(s) == 6 and set(s["n_runs"]) == {4}
    good1 = s[(s.estimator == "good") & (s["sample"] == "s1")].iloc[0]
    # |c error| over seeds: 0.005, 0.01, 0.015, 0.02 -> median 0.0125, IQR 0.0075
    assert good1["c_abs_rel_err_median"] == pytest.approx(0.0125)
    assert good1["c_abs_rel_err_iqr"] == pytest.approx(0.0075)
    good2 = s[(s.estimator == "good") & (s["sample"] == "s2")].iloc[0]
    assert not good2["identifiable_c"]
    assert math.isnan(good2["c_abs_rel_err_median"]) and math.isnan(good2["c_efficiency_median"])
    assert good2["k_abs_rel_err_median"] == pytest.approx(0.00125)  # k still reported
    # coverage over the seeds, and the failed / diverged runs of each cell
    bad1 = s[(s.estimator == "bad") & (s["sample"] == "s1")].iloc[0]
    assert good1["c_coverage"] == 1.0 and bad1["c_coverage"] == 0.0 and math.isnan(good2["c_coverage"])
    assert (good1["failures"], good1["diverged"], bad1["failures"], bad1["diverged"]) == (0, 0, 1, 1)
    assert good1["c_oe_efficiency_median"] == pytest.approx(1.25)
    md = m.summary_markdown(s)
    assert "## Overview" in md and "| angles-only | good | 40 |" in md


def test_best_estimator_ranks_and_penalises_missing_parameters():
    ranking = m.best_estimator(m.summarise(_runs()), 40.0)
    assert list(ranking["estimator"]) == ["good", "bad", "konly"]
    assert ranking.iloc[0]["score"] == pytest.approx(np.median([0.0125, 0.00125]))
    assert math.isinf(ranking.iloc[2]["score"])
