"""Pluggable (c, k) estimators; importing this package registers the built-in ones."""

from . import baselines, kalman, rls  # noqa: F401  (register "static", "kf", "rls")
from .base import Context, Estimator, EstimatorError, Sample, available, create, get, register

try:  # the augmented-state EKF/UKF, when present
    from . import augmented  # noqa: F401
except ImportError:
    pass

__all__ = ["Context", "Sample", "Estimator", "EstimatorError", "register", "get", "create", "available"]
