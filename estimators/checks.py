"""``check_estimator``: the conformance suite of the estimator protocol, installed for plugin authors.

Like scikit-learn's ``check_estimator`` and river's ``checks``: write an estimator, register it,
and run ::

    from estimators.checks import check_estimator
    check_estimator(MyEstimator())

Each check raises ``AssertionError`` with a message naming the contract it saw broken (see
:mod:`estimators.base`). :func:`checks` yields them one by one (the test suite parametrises over
it), so a failure names its check. The checks run on a short simulated record (exact angles and
rates, a multisine on jaw 2, then rest; c = 3e-5 N s/m, k = 8e-4 N/m) built once per process.
"""

from __future__ import annotations

import functools
import inspect
import pickle
import typing
from collections.abc import Callable, Iterator

import numpy as np

from microgrip.calibrate import Calibration
from microgrip.errors import MicrogripError
from microgrip.params import GripperParams, Tissue
from microgrip.records import Record
from microgrip.tissue import HuntCrossley

from .base import (
    BatchEstimator,
    Context,
    Estimator,
    RegressionEstimator,
    StateEstimator,
    _parameters,
    convert_settings,
)

__all__ = ["check_estimator", "checks", "reference_record", "reference_record_hc", "TISSUE", "TISSUE_HC"]

#: The tissue of the reference record.
TISSUE = Tissue(3e-5, 8e-4)
#: The tissue of the Hunt-Crossley reference record (for estimators of (k, b, n)): compressed
#: ~1 um throughout (the torque's offset exceeds its multisine), |b delta_dot / k| up to ~1.
TISSUE_HC = HuntCrossley(k=0.8, b=1e3, n=1.5)


@functools.lru_cache(maxsize=1)
def reference_record() -> Record:
    """0.6 s of a multisine on jaw 2 then 0.3 s at rest, exact angles and rates, 10 kHz."""
    import pandas as pd

    from microgrip.controller import OpenLoop
    from microgrip.records import record_from_frame
    from microgrip.signals import Constant, Multisine
    from microgrip.simulate import simulate

    a = simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=0.6,
                 rate_sensor=True)
    x0 = a[["theta2_true", "theta4_true", "theta2_dot_true", "theta4_dot_true"]].iloc[-1].to_numpy()
    b = simulate(TISSUE, OpenLoop(tau2=Constant(-1e-10)), duration=0.3, initial_state=x0, rate_sensor=True)
    b = b.iloc[1:].assign(t=b["t"].iloc[1:] + a["t"].iloc[-1])
    return record_from_frame(pd.concat([a, b], ignore_index=True), source="the conformance record")


@functools.lru_cache(maxsize=1)
def reference_record_hc() -> Record:
    """0.6 s of a multisine on jaw 2 (always compressing) on :data:`TISSUE_HC`, exact angles and
    rates, 10 kHz: the noise-free check of estimators of Hunt-Crossley (k, b, n)."""
    from microgrip.controller import OpenLoop
    from microgrip.records import record_from_frame
    from microgrip.signals import Multisine
    from microgrip.simulate import simulate

    a = simulate(TISSUE_HC, OpenLoop(tau2=Multisine(1e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=0.6,
                 rate_sensor=True)
    return record_from_frame(a, source="the Hunt-Crossley conformance record")


def _calibration(rec: Record) -> Calibration:
    # exact angles: a tiny noise level (1e-6 of the angles' RMS) keeps the Kalman methods regular
    # and a first estimate 5 % off the truth with a 5 % std, as calibrate() would give (an
    # output-error fit): estimators that start from it must still converge; batch fits start there
    rms = float(np.sqrt(np.mean(rec.theta ** 2)))
    first = np.array([1.05 * TISSUE.c, 0.95 * TISSUE.k])
    return Calibration(sigma_theta=(1e-6 * rms, 1e-6 * rms), hold="cubic", rate=rec.rate,
                       initial=tuple(first), initial_cov=np.diag((0.05 * first) ** 2),
                       how={"sigma_theta": "conformance record: exact angles",
                            "initial": "conformance record: 5 % off the truth"})


def _context(rec: Record) -> Context:
    return Context(GripperParams(), rec.dt, (float(rec.theta[0, 0]), float(rec.theta[0, 1])), _calibration(rec))


def _samples(est: Estimator, rec: Record, n: int | None = None) -> list[tuple]:
    """The per-sample arguments of ``est.update`` for the record (first ``n``)."""
    from microgrip.regressors import build_regression

    if isinstance(est, RegressionEstimator):
        reg = build_regression(rec, joints=est.joints, derivatives="measured", rows=est.rows)
        rows = [(reg.y[i], reg.phi[i]) for i in range(len(reg.t))]
    else:
        rows = [(float(rec.t[i]), rec.theta[i], rec.tau[i]) for i in range(rec.n)]
    return rows if n is None else rows[:n]


def _state(est: Estimator) -> tuple[np.ndarray, ...]:
    return tuple(np.array(x, dtype=float, copy=True) for x in (est.estimate, est.covariance, est.residual))


def _same(a, b, what: str) -> None:
    for x, y in zip(a, b, strict=True):
        if not np.array_equal(x, y, equal_nan=True):
            raise AssertionError(f"{what}: {x!r} != {y!r}")


def _feed(est: Estimator, rec: Record, n: int | None = None) -> Estimator:
    est.reset(_context(rec))
    if isinstance(est, BatchEstimator):
        est.fit(rec)
        return est
    for s in _samples(est, rec, n):
        est.update(*s)
    return est


def _online(est: Estimator) -> bool:
    return isinstance(est, (RegressionEstimator, StateEstimator))


# ---------------------------------------------------------------------------------- the checks
def check_declared_kind(est: Estimator) -> None:
    """The estimator subclasses exactly one declared kind and names its parameters."""
    kinds = [k for k in (RegressionEstimator, StateEstimator, BatchEstimator) if isinstance(est, k)]
    assert len(kinds) == 1, f"{type(est).__name__} must subclass exactly one of RegressionEstimator, " \
                            "StateEstimator, BatchEstimator"
    names = est.param_names
    assert isinstance(names, tuple) and names and all(isinstance(p, str) for p in names), \
        f"param_names must be a non-empty tuple of str, got {names!r}"
    if isinstance(est, RegressionEstimator):
        assert est.joints in ("1", "2", "both"), f"joints must be '1', '2' or 'both', got {est.joints!r}"


def check_settings_are_plain(est: Estimator) -> None:
    """Settings are the constructor's keyword arguments: stored, re-usable, typed for the CLI."""
    cls = type(est)
    s = est.settings
    assert isinstance(s, dict), "settings must be a dict"
    again = cls(**s)
    assert again.settings == s, f"{cls.__name__}(**settings).settings differs: {again.settings} != {s}"
    params = _parameters(cls)
    assert set(s) <= set(params), f"settings {sorted(set(s) - set(params))} are not constructor keywords"
    hints = {}
    for klass in reversed(cls.__mro__):
        init = klass.__dict__.get("__init__")
        if init is not None:
            hints.update(typing.get_type_hints(init, globalns=vars(inspect.getmodule(klass))))
    missing = sorted(p for p in params if p not in hints)
    assert not missing, f"constructor keywords without a type annotation (the CLI converts by type): {missing}"
    if est.name:
        assert convert_settings(est.name, {}) == {}


def check_reset_required(est: Estimator) -> None:
    """Reading the state before reset() is one clear MicrogripError, not an AttributeError."""
    fresh = est.clone()
    try:
        fresh.estimate  # noqa: B018
    except MicrogripError:
        return
    raise AssertionError("estimate before reset() must raise a MicrogripError (call reset first)")


def check_clone_starts_fresh(est: Estimator) -> None:
    """clone() copies the settings and none of the state."""
    rec = reference_record()
    used = _feed(est.clone(), rec, 300)
    clone = used.clone()
    assert type(clone) is type(used) and clone.settings == used.settings and clone is not used
    _same(_state(_feed(clone, rec)), _state(_feed(est.clone(), rec)), "a clone of a used estimator differs from a "
                                                                       "fresh one")


def check_inputs_not_mutated(est: Estimator) -> None:
    """update() never writes into the caller's arrays."""
    if not _online(est):
        return
    rec = reference_record()
    e = est.clone()
    samples = _samples(e, rec, 60)
    copies = [tuple(np.array(a, copy=True) for a in s) for s in samples]
    e.reset(_context(rec))
    for s in samples:
        e.update(*s)
    for s, c in zip(samples, copies, strict=True):
        _same(tuple(np.asarray(a) for a in s), c, "update() modified its input")


def check_readouts_are_copies(est: Estimator) -> None:
    """estimate, covariance and residual are copies of the state, of the declared shapes."""
    e = _feed(est.clone(), reference_record(), 100)
    before = _state(e)
    for x in (e.estimate, e.covariance, e.residual):
        np.asarray(x)[...] = 12345.0
    _same(before, _state(e), "writing into a read-out changed the estimator")
    p = len(e.param_names)
    assert np.shape(e.estimate) == (p,), f"estimate must have shape ({p},), got {np.shape(e.estimate)}"
    assert np.shape(e.covariance) == (p, p), f"covariance must have shape ({p}, {p})"


def check_pickle_round_trip(est: Estimator) -> None:
    """A pickled estimator, fresh or mid-run, continues identically (harness workers need it)."""
    rec = reference_record()
    assert pickle.loads(pickle.dumps(est.clone())).settings == est.settings
    if not _online(est):
        return
    a = est.clone()
    samples = _samples(a, rec, 400)
    a.reset(_context(rec))
    for s in samples[:200]:
        a.update(*s)
    b = pickle.loads(pickle.dumps(a))
    for s in samples[200:]:
        a.update(*s)
        b.update(*s)
    _same(_state(a), _state(b), "an unpickled estimator diverged from the original")


def check_repeatable(est: Estimator) -> None:
    """Two runs of the same settings on the same record are identical (no hidden randomness)."""
    rec = reference_record()
    _same(_state(_feed(est.clone(), rec)), _state(_feed(est.clone(), rec)), "two identical runs differ")


def check_batch_equals_loop(est: Estimator) -> None:
    """run_batch over a record equals looping update() over it."""
    if not _online(est):
        return
    rec = reference_record()
    a = est.clone()
    a.reset(_context(rec))
    samples = _samples(a, rec, 500)
    if isinstance(a, RegressionEstimator):
        res = a.run_batch(np.array([s[0] for s in samples]), np.array([s[1] for s in samples]))
    else:
        res = a.run_batch(rec.t[:500], rec.theta[:500], rec.tau[:500])
    b = est.clone()
    b.reset(_context(rec))
    for s in samples[:-1]:
        b.update(*s)
    b.update(*samples[-1])
    np.testing.assert_allclose(res.estimate[-1], b.estimate, rtol=1e-10, atol=0,
                               err_msg="run_batch's last estimate differs from the update() loop's")
    np.testing.assert_allclose(res.covariance[-1], b.covariance, rtol=1e-8, atol=0,
                               err_msg="run_batch's last covariance differs from the update() loop's")


def check_noise_free_convergence(est: Estimator) -> None:
    """On exact data every estimated parameter ends within 1 % of the truth, with a sane covariance
    (the Kelvin-Voigt record; the Hunt-Crossley one for an estimator of its (k, b, n))."""
    if tuple(est.param_names) == HuntCrossley.param_names:
        e = _feed(est.clone(), reference_record_hc())
        truth = dict(zip(HuntCrossley.param_names, TISSUE_HC.as_array(), strict=True))
    else:
        e = _feed(est.clone(), reference_record())
        truth = {"c": TISSUE.c, "k": TISSUE.k}
    w, cov = e.estimate, e.covariance
    for i, p in enumerate(e.param_names):
        if p not in truth or (np.isnan(w[i]) and np.isinf(cov[i, i])):
            continue  # a parameter this estimator does not estimate (NaN, infinite variance)
        assert abs(w[i] / truth[p] - 1) <= 1e-2, f"{p} = {w[i]:.6g} on exact data, truth {truth[p]:.6g}"
        assert np.isfinite(cov[i, i]) and cov[i, i] >= 0, f"variance of {p} is {cov[i, i]!r}"
    finite = np.isfinite(cov)
    np.testing.assert_array_equal(cov[finite], cov.T[finite], err_msg="covariance is not symmetric")


def check_hostile_input_is_refused(est: Estimator) -> None:
    """A NaN sample is one MicrogripError and leaves the state as it was."""
    if not _online(est):
        return
    rec = reference_record()
    e = _feed(est.clone(), rec, 50)
    before = _state(e)
    s = list(_samples(e, rec, 51)[-1])
    i = 0 if isinstance(e, RegressionEstimator) else 1  # y, or theta
    s[i] = np.full_like(np.asarray(s[i], float), np.nan)
    try:
        e.update(*s)
    except MicrogripError:
        _same(before, _state(e), "a refused sample changed the state")
        return
    raise AssertionError("update() with NaN must raise a MicrogripError")


_CHECKS: tuple[Callable[[Estimator], None], ...] = (
    check_declared_kind, check_settings_are_plain, check_reset_required, check_clone_starts_fresh,
    check_inputs_not_mutated, check_readouts_are_copies, check_pickle_round_trip, check_repeatable,
    check_batch_equals_loop, check_noise_free_convergence, check_hostile_input_is_refused,
)


def checks() -> Iterator[Callable[[Estimator], None]]:
    """The checks, one by one (each takes the estimator and raises AssertionError on a breach)."""
    yield from _CHECKS


def check_estimator(est: Estimator) -> None:
    """Run every check on ``est`` (an instance; it is cloned, never modified)."""
    if not isinstance(est, Estimator):
        raise AssertionError(f"check_estimator needs an Estimator instance, got {type(est).__name__}")
    for check in checks():
        check(est)
