"""Tissue recognition (estimators.classify) and the Hunt-Crossley starts it relies on (issue 9)."""

import math
import warnings

import numpy as np
import pytest

from benchmarks.bench_recognition import HOLD, library, record_of
from estimators.classify import classify
from estimators.library import Library
from estimators.oe import LOG_BOUNDS, _positive_start, hc_starts
from microgrip.tissue import HuntCrossley


@pytest.mark.parametrize("n", [0.5, 1.0, 1.5, 1.78, 2.0, 2.5, 3.0, math.nan])
def test_hunt_crossley_start_keeps_n_inside_its_bounds(n):
    # the old clip to [10 lo, hi / 10] is empty for n in [1, 2.5]: every start went to n = 1
    lo, hi = LOG_BOUNDS["hunt-crossley"]["n"]
    s = _positive_start([0.8, 3e4, n], HuntCrossley)
    assert lo < s[2] < hi
    if 1.1 <= n <= 2.3:
        assert s[2] == n
    assert s[0] == 0.8 and s[1] == 3e4


def test_hc_starts_keep_the_force_at_the_compression():
    p = np.array([0.8, 3e4, 1.5])
    d = 7e-7
    starts = hc_starts(p, d)
    assert len(starts) >= 3 and all(1.0 <= s[2] <= 2.5 for s in starts)
    for s in starts:
        assert s[0] * d ** s[2] == pytest.approx(p[0] * d ** p[2], rel=1e-12)
        assert s[1] * d ** s[2] == pytest.approx(p[1] * d ** p[2], rel=1e-12)


@pytest.fixture(scope="module")
def fat_record():
    # benchmarks/bench_recognition.py --seed 0, record 13 (fat, closed loop): before the fix its
    # Hunt-Crossley fit started at n = 1, the integrator failed for every start and the label was 'unknown'
    tissue = HuntCrossley(k=0.8275606225641298, b=28187.563198542568, n=1.481583738738118)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = record_of(tissue, "closed", 13, 1.0, 4000.0, "fat, closed loop, seed 13")
    return tissue, rec


def test_hunt_crossley_record_that_failed_before_is_classified(fat_record):
    tissue, rec = fat_record
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = classify(rec, library(), hold=HOLD["closed"], at=np.array([rec.n - 1]))
    label, p = r.final
    assert label == "fat" and p > 0.9
    hc = r.fits[-1]["hunt-crossley"]
    assert hc.params[2] == pytest.approx(tissue.n, rel=0.02)
    assert hc.at_bound == ()


def test_class_missing_from_the_library_is_unknown(fat_record):
    _, rec = fat_record
    lib = library()
    without_fat = Library(tuple(c for c in lib.classes if c.label != "fat"), "no fat")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = classify(rec, without_fat, hold=HOLD["closed"], at=np.array([rec.n - 1]))
    assert r.final[0] == "unknown"
    assert "outside every class" in r.reason[-1]


@pytest.mark.parametrize("name, loop, seed", [("fat", "closed", 0), ("cartilage", "closed", 1)])
def test_hunt_crossley_fit_without_a_start_covers_the_truth(name, loop, seed):
    # what `microgrip estimate --model hunt-crossley` and the calibration do: no class prior, the
    # start from the Kelvin-Voigt regression matched in force at the record's compression (before,
    # an arbitrary start and the integrator failed at every start on these records)
    from estimators.oe import fit_output_error

    tissue = {c.label: c.tissue for c in library().classes}[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = record_of(tissue, loop, seed, 1.0, 10_000.0, f"{name}, {loop}, seed {seed}")
        fit = fit_output_error(rec, hold=HOLD[loop], model="hunt-crossley")
    truth = np.array([tissue.k, tissue.b, tissue.n])
    sd = np.sqrt(np.diag(fit.cov))
    assert np.all(np.abs(np.asarray(fit.params) - truth) < 3.0 * sd)


def test_a_start_whose_jacobian_is_not_finite_fails_alone_not_the_record():
    # benchmarks/bench_recognition.py --seed 0, record 86 (cartilage, closed loop): one of the
    # classifier's starts met a Jacobian least_squares could not scale (its SVD raised ValueError:
    # "array must not contain infs or NaNs"), which ended the whole benchmark in a traceback; that
    # start now fails as a SolverError and the other starts classify the record
    tissue = HuntCrossley(k=675.9063592192387, b=27366845.476552837, n=1.4874773947223194)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = record_of(tissue, "closed", 86, 1.0, 4000.0, "cartilage, closed loop, seed 86")
        r = classify(rec, library(), hold=HOLD["closed"], at=np.array([rec.n - 1]))
    label, p = r.final
    assert label == "cartilage" and p > 0.9
