"""Every built-in estimator passes the installed conformance suite, check by check.

The parametrisation is over the built-in names (``estimators.BUILTIN``), not over whatever other
test files registered before collection, so the result does not depend on collection order; a
user estimator is checked by calling ``estimators.checks.check_estimator`` on it (below).
"""

import numpy as np
import pytest

import estimators
from estimators import RegressionEstimator, create, register
from estimators.checks import check_estimator, checks
from estimators.rls import ForgettingFactorRLS

CHECKS = list(checks())


@pytest.mark.parametrize("check", CHECKS, ids=[c.__name__ for c in CHECKS])
@pytest.mark.parametrize("name", estimators.BUILTIN)
def test_builtin_estimators_conform(name, check):
    check(create(name))


def test_a_broken_plugin_is_caught():
    class Forgetful(ForgettingFactorRLS):
        """Keeps a reference to the caller's y and scribbles on it."""

        def update(self, y, phi):
            super().update(y, phi)
            np.asarray(y)[...] = 0.0

    with pytest.raises(AssertionError, match="modified its input"):
        check_estimator(Forgetful())


@register("test-plugin-rls")
class Plugin(ForgettingFactorRLS):
    """A user estimator: registered by name, picklable (module level), checked by the suite."""


def test_a_registered_plugin_joins_by_name():
    assert isinstance(create("test-plugin-rls"), RegressionEstimator)
    check_estimator(create("test-plugin-rls"))
