"""Pluggable (c, k) estimators; importing this package registers the built-in ones."""

from .base import Context, Estimator, EstimatorError, Sample, available, create, get, register

__all__ = ["Context", "Sample", "Estimator", "EstimatorError", "register", "get", "create", "available"]
