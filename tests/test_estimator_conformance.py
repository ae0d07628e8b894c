"""Every registered estimator honours the protocol of estimators/base.py.

Parametrised over ``estimators.available()``, so estimators registered later (EKF/UKF, user
ones) are covered automatically. An estimator that cannot estimate c declares
``estimates_c = False`` and is checked on k only.
"""

import pickle

import numpy as np
import pandas as pd
import pytest
from conftest import motion_then_rest

import estimators
from estimators import Context, Sample, create
from estimators.runner import run
from microgrip.params import GripperParams, Tissue
from microgrip.regressors import build_regression

TISSUE = Tissue(3e-5, 8e-4)
TRUTH = np.array([TISSUE.c, TISSUE.k])
NAMES = estimators.available()


@pytest.fixture(scope="module")
def record():
    """0.6 s of multisine (rich excitation), then 0.3 s holding the offset (rest), exact states."""
    return motion_then_rest(TISSUE, 0.6, 0.3)[1]


@pytest.fixture(scope="module")
def short(record):
    return record.iloc[:800].reset_index(drop=True)


def _samples(est, data):
    """The samples the runner would feed ``est`` (regression rows or angles/torques)."""
    th = data[["theta2", "theta4"]].to_numpy()
    tau = data[["tau2", "tau4"]].to_numpy()
    t = data["t"].to_numpy()
    if est.uses_regressors:
        reg = build_regression(data, joints=getattr(est, "joints", "both"))
        return [Sample(reg.t[i], th[j], tau[j], reg.y[i], reg.phi[i]) for i, j in enumerate(reg.index)]
    return [Sample(t[i], th[i], tau[i]) for i in range(len(t))]


def _ctx(data):
    return Context(GripperParams(), float(data["t"].iloc[1] - data["t"].iloc[0]),
                   (float(data["theta2"].iloc[0]), float(data["theta4"].iloc[0])))


def _state(est):
    return est.estimate, est.covariance, est.residual


def _same(a, b):
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("name", NAMES)
def test_settings_are_stored_plainly(name):
    est = create(name)
    assert isinstance(est.settings, dict)
    assert est.settings == create(name, **est.settings).settings
    assert est.name == name


@pytest.mark.parametrize("name", NAMES)
def test_clone_starts_fresh(name, short):
    samples = _samples(create(name), short)
    used = create(name)
    used.reset(_ctx(short))
    for s in samples[:300]:
        used.update(s)
    clone = used.clone()
    assert type(clone) is type(used) and clone.settings == used.settings and clone is not used
    fresh = create(name)
    for e in (clone, fresh):
        e.reset(_ctx(short))
        for s in samples:
            e.update(s)
    _same(_state(clone), _state(fresh))


@pytest.mark.parametrize("name", NAMES)
def test_inputs_not_mutated(name, short):
    before = short.copy(deep=True)
    run(create(name), short)
    pd.testing.assert_frame_equal(short, before)
    est = create(name)
    samples = _samples(est, short)[:50]
    copies = [[None if a is None else np.array(a, copy=True) for a in s[1:]] for s in samples]
    est.reset(_ctx(short))
    for s in samples:
        est.update(s)
    for s, c in zip(samples, copies, strict=True):
        for a, b in zip(s[1:], c, strict=True):
            if a is not None:
                np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", NAMES)
def test_properties_are_copies(name, short):
    est = create(name)
    est.reset(_ctx(short))
    for s in _samples(est, short)[:100]:
        est.update(s)
    before = [np.array(x, copy=True) for x in _state(est)]
    for x in _state(est):
        np.asarray(x)[...] = 12345.0
    _same(before, _state(est))
    assert np.shape(est.estimate) == (2,) and np.shape(est.covariance) == (2, 2)


@pytest.mark.parametrize("name", NAMES)
def test_pickling_round_trips(name, short):
    est = create(name)
    est2 = pickle.loads(pickle.dumps(est))
    assert est2.settings == est.settings
    samples = _samples(est, short)
    ctx = _ctx(short)
    est.reset(ctx)
    est2.reset(ctx)
    for s in samples[:200]:
        est.update(s)
        est2.update(s)
    est3 = pickle.loads(pickle.dumps(est))
    _same(_state(est), _state(est3))
    for s in samples[200:]:
        est.update(s)
        est3.update(s)
    _same(_state(est), _state(est3))


@pytest.mark.parametrize("name", NAMES)
def test_runs_are_repeatable(name, short):
    a = run(create(name), short)
    b = run(create(name), short)
    pd.testing.assert_frame_equal(a, b)


@pytest.mark.parametrize("name", NAMES)
def test_noise_free_data_converges(name, record):
    est = create(name)
    h = run(est, record)
    last = h[["c", "k"]].iloc[-1].to_numpy(float)
    cov = est.covariance
    if getattr(type(est), "estimates_c", True):
        assert last[0] == pytest.approx(TISSUE.c, rel=1e-2)
        assert np.isfinite(h["c"]).all()
    assert last[1] == pytest.approx(TISSUE.k, rel=1e-2)
    assert cov[1, 1] >= 0 and np.isfinite(cov[1, 1])
    finite = np.isfinite(cov)
    np.testing.assert_array_equal(cov[finite], cov.T[finite])
