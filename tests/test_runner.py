"""The runner contract: validation, history schema, batch path == update loop, no mutation."""

import numpy as np
import pandas as pd
import pytest

from estimators import Context, Estimator, EstimatorError, Sample
from estimators.rls import ForgettingFactorRLS
from estimators.runner import HISTORY_COLUMNS, run
from microgrip.controller import OpenLoop
from microgrip.params import GripperParams, Tissue
from microgrip.regressors import DERIVATIVE_COLUMNS, Differentiator, RegressorError
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TISSUE = Tissue(3e-5, 8e-4)


@pytest.fixture(scope="module")
def data():
    return simulate(TISSUE, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)), duration=0.3)


class LoopedRLS(ForgettingFactorRLS):
    """The same estimator without the batch path: the runner must loop update()."""

    run_batch = None


class Echo(Estimator):
    """A minimal state estimator: reports the measured angles as its 'estimate'."""

    uses_regressors = False

    def __init__(self):
        self._settings = {}

    def reset(self, context):
        self._x = np.array(context.theta0, float)
        self._seen = 0

    def update(self, sample):
        assert sample.y is None and sample.phi is None
        self._x = np.asarray(sample.theta, float).copy()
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
    h = run(ForgettingFactorRLS(), data)
    assert list(h.columns) == [*HISTORY_COLUMNS, "residual_1", "residual_2"]
    assert len(h) == len(data)
    np.testing.assert_array_equal(h["t"], data["t"])
    assert h.attrs["estimator"] == "rls" and h.attrs["derived"] is False
    h1 = run(ForgettingFactorRLS(joints="2"), data)
    assert list(h1.columns) == [*HISTORY_COLUMNS, "residual"]
    assert (h["c_std"] >= 0).all() and (h["k_std"] >= 0).all()


def test_batch_path_equals_update_loop(data):
    noisy = data.drop(columns=list(DERIVATIVE_COLUMNS))
    a = run(ForgettingFactorRLS(lam=0.995), noisy)
    b = run(LoopedRLS(lam=0.995), noisy)
    assert a.attrs["derived"] and len(a) == len(data) - 2 * Differentiator().margin(1e-4)
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12, check_like=False)


def test_state_estimators_see_angles_and_torques(data):
    est = Echo()
    h = run(est, data)
    assert est._seen == len(data) and list(h.columns) == [*HISTORY_COLUMNS, "residual_1", "residual_2"]
    np.testing.assert_array_equal(h["c"], data["theta2"])


def test_the_estimator_ends_in_the_final_state(data):
    est = ForgettingFactorRLS()
    h = run(est, data)
    np.testing.assert_array_equal(est.estimate, h[["c", "k"]].iloc[-1].to_numpy())


def test_exact_data_converges(data):
    h = run(ForgettingFactorRLS(lam=1.0), data)
    # lam = 1 keeps the prior (P0 = 1e20 against sum phi^2 ~ 1e-15): regularised to ~1e-6
    np.testing.assert_allclose(h[["c", "k"]].iloc[-1], [TISSUE.c, TISSUE.k], rtol=1e-5)


def test_inputs_not_mutated(data):
    before = data.copy(deep=True)
    g = GripperParams()
    run(ForgettingFactorRLS(), data, g)
    run(ForgettingFactorRLS(), data, g, differentiator=Differentiator())
    pd.testing.assert_frame_equal(data, before)


def test_validation_messages(data):
    with pytest.raises(RegressorError, match="tau2"):
        run(ForgettingFactorRLS(), data.drop(columns=["tau2"]))
    bad = data.copy()
    bad.loc[5, "theta4"] = np.nan
    with pytest.raises(RegressorError, match="theta4"):
        run(ForgettingFactorRLS(), bad)
    with pytest.raises(RegressorError, match="increase"):
        run(ForgettingFactorRLS(), data.iloc[::-1])
    uneven = data.drop(index=[100, 200])
    with pytest.raises(RegressorError, match="evenly"):
        run(ForgettingFactorRLS(), uneven)
    with pytest.raises(EstimatorError, match="Estimator"):
        run("rls", data)
    with pytest.raises(EstimatorError, match="joints"):
        run(ForgettingFactorRLS(joints="1"), data, joints="2")
    # a state estimator gets the same validation
    with pytest.raises(RegressorError, match="theta4"):
        run(Echo(), bad)


def test_explicit_joints_and_context(data):
    h = run(ForgettingFactorRLS(joints="1"), data, joints="1")
    assert "residual" in h.columns
    ctx = Context(GripperParams(), 1e-4)
    est = ForgettingFactorRLS()
    est.reset(ctx)
    est.update(Sample(0.0, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros((2, 2))))
    np.testing.assert_array_equal(est.residual, [0.0, 0.0])
