"""Pluggable (c, k) estimators; importing this package registers the built-in ones."""

from . import augmented, baselines, kalman, rls  # noqa: F401  (register "ekf", "ukf", "static", "kf", "rls")
from .base import Context, Estimator, EstimatorError, Sample, available, create, get, register

__all__ = ["Context", "Sample", "Estimator", "EstimatorError", "register", "get", "create", "available"]
