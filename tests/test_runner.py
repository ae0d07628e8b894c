"""The runner contract: dispatch by declared kind, history schema, batch path == update loop,
no mutation, the calibration reaches the estimators."""

import numpy as np
import pandas as pd
import pytest
from conftest import record

from estimators import Context, RegressionEstimator, StateEstimator
from estimators.calibration import calibrate
from estimators.rls import ForgettingFactorRLS
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.errors import SettingError
from microgrip.params import GripperParams, Tissue
from microgrip.regressors import Differentiator
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TISSUE = Tissue(3e-5, 8e-4)
BASE = ["t", "c", "k", "c_std", "k_std", "cov_ck"]


@pytest.fixture(scope="module")
def data():
    df = simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=0.3,
                  rate_sensor=True)
    return record(df)


class LoopedRLS(ForgettingFactorRLS):
    """The same estimator with the protocol's default batch path: a loop of update()."""

    run_batch = RegressionEstimator.run_batch


class Echo(StateEstimator):
    """A minimal state estimator: reports the measured angles as its 'estimate'."""

    def __init__(self):
        self._settings = {}

    def reset(self, context):
        self._x = np.array(context.theta0, float)
        self._seen = 0
        self.calibration = context.calibration

    def update(self, t, theta, tau):
        self._x = np.asarray(theta, float).copy()
        self._seen += 1

    @property
    def estimate(self):
        return self._x.copy()

    @property
    def covariance(self):
        return np.eye(2)

    @property
    def residual(self):
        return np.zeros(2)


def test_history_schema(data):
    h = run(ForgettingFactorRLS(joints="both"), data, derivatives="measured")
    assert list(h.columns) == [*BASE, "residual_1", "residual_2", "c_crlb", "k_crlb"]
    assert len(h) == data.n
    # the stated sigma is never below the record's Cramer-Rao bound
    assert (h["c_std"] >= h["c_crlb"]).all() and (h["k_std"] >= h["k_crlb"]).all()
    np.testing.assert_array_equal(h["t"], data.t)
    assert h.attrs["estimator"] == "rls" and h.attrs["kind"] == "regression"
    assert h.attrs["derivatives"] == "measured"
    h1 = run(ForgettingFactorRLS(joints="2"), data, derivatives="measured", bound=False)
    assert list(h1.columns) == [*BASE, "residual"]
    assert (h["c_std"] >= 0).all() and (h["k_std"] >= 0).all()


def test_batch_path_equals_update_loop(data):
    a = run(ForgettingFactorRLS(lam=0.995), data)
    b = run(LoopedRLS(lam=0.995), data)
    assert a.attrs["derivatives"] == "derive" and len(a) == data.n - 2 * Differentiator().margin(1e-4)
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12, check_like=False, check_dtype=False)


def test_state_estimators_see_angles_and_torques_and_the_calibration(data):
    est = Echo()
    cal = calibrate(data, hold="zoh")
    h = run(est, data, calibration=cal)
    assert est._seen == data.n and list(h.columns) == [*BASE, "residual_1", "residual_2", "c_crlb", "k_crlb"]
    np.testing.assert_array_equal(h["c"], data.theta[:, 0])
    assert est.calibration is cal


def test_the_estimator_ends_in_the_final_state(data):
    est = ForgettingFactorRLS()
    h = run(est, data, derivatives="measured")
    np.testing.assert_array_equal(est.estimate, h[["c", "k"]].iloc[-1].to_numpy())


def test_exact_data_converges(data):
    h = run(ForgettingFactorRLS(lam=1.0), data, derivatives="measured")
    # lam = 1 keeps the prior (P0 = 1e20 against sum phi^2 ~ 1e-15): regularised to ~1e-6
    np.testing.assert_allclose(h[["c", "k"]].iloc[-1], [TISSUE.c, TISSUE.k], rtol=1e-5)


def test_measured_derivatives_need_a_sensor():
    df = simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=0.05)
    rec = record(df)
    assert not rec.has_derivatives and "theta2_dot" in rec.truth  # truth kept apart
    with pytest.raises(Exception, match="sensor columns"):
        run(ForgettingFactorRLS(), rec, derivatives="measured")


def test_bad_arguments(data):
    with pytest.raises(SettingError, match="Estimator"):
        run("rls", data)
    with pytest.raises(SettingError, match="Record"):
        run(ForgettingFactorRLS(), data.to_frame())
    with pytest.raises(SettingError, match="gripper"):
        run(ForgettingFactorRLS(), data, gripper="paper")


def test_single_updates_and_context():
    ctx = Context(GripperParams(), 1e-4)
    est = ForgettingFactorRLS(joints="both")
    est.reset(ctx)
    est.update(np.zeros(2), np.zeros((2, 2)))
    np.testing.assert_array_equal(est.residual, [0.0, 0.0])
    with pytest.raises(SettingError, match="shape"):
        est.update(np.zeros(3), np.zeros((2, 2)))
    with pytest.raises(SettingError, match="NaN"):
        est.update(np.array([np.nan, 0.0]), np.zeros((2, 2)))


@pytest.mark.parametrize("name", ["oe", "ekf"])
def test_an_angle_noise_beyond_the_jaws_reach_is_refused_before_any_work(data, name, monkeypatch):
    # sigma_theta = 1 rad (a value in other units) was accepted and biased oe's k by 8 sigma
    import estimators.calibration
    from estimators import create

    def never(*args, **kwargs):
        raise AssertionError("calibrated before the settings were checked")

    monkeypatch.setattr(estimators.calibration, "calibrate", never)
    with pytest.raises(SettingError, match=r"sigma_theta = 1 rad \(theta2\) is beyond the largest angle"):
        run(create(name, sigma_theta=(1.0, 1e-7)), data)


def test_calibrate_and_select_refuse_what_is_not_a_record_or_a_gripper(data):
    # an AttributeError deep inside before
    from estimators.select import select_model

    for call in (lambda: calibrate(data, "g"), lambda: select_model(data, "g")):
        with pytest.raises(SettingError, match="gripper must be a GripperParams"):
            call()
    for call in (lambda: calibrate(data.to_frame()), lambda: select_model(data.to_frame())):
        with pytest.raises(SettingError, match="needs a microgrip.records.Record"):
            call()


def test_a_filter_that_never_starts_within_the_record_is_refused(data):
    # a 0.3 s record and a 0.5 s initial window: the read-out is still the prior at the end, which
    # under the filter's name would pass for its answer
    from estimators.augmented import AugmentedEKF
    from estimators.calibration import Calibration

    cal = Calibration(sigma_theta=(1e-7, 1e-7), hold="zoh", rate=1.0 / data.dt)
    est = AugmentedEKF(init_window=0.5, w0=(3e-5, 8e-4))
    assert run(est, data, calibration=cal, bound=False).shape[0] == data.n  # w0: started at once
    with pytest.raises(SettingError, match=r"did not start within the record \(0\.3 s\).*init_window"):
        run(AugmentedEKF(init_window=0.5), data, calibration=cal, bound=False)
    h = run(AugmentedEKF(init_window=0.05), data, calibration=cal, bound=False)
    assert np.isfinite(h[["c", "k"]].to_numpy()).all()


class Buffering(Echo):
    """A state estimator whose read-out stays its prior: the base class's ``started`` overridden."""

    @property
    def started(self):
        return False


def test_the_runner_asks_the_protocol_whether_the_estimator_started(data):
    from estimators.calibration import Calibration

    assert Echo().started  # the base class's default
    cal = Calibration(sigma_theta=(1e-7, 1e-7), hold="zoh", rate=1.0 / data.dt)
    with pytest.raises(SettingError, match="Buffering did not start"):
        run(Buffering(), data, calibration=cal, bound=False)
