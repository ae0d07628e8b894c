"""Pluggable estimators of the sample's parameters; importing this package registers the built-in ones."""

from . import augmented, baselines, gradient, hc_rls, iv, kalman, ng, oe, rls, sinusoidal, window  # noqa: F401  (register the built-ins)
from .base import (
    BatchEstimator,
    BatchResult,
    Context,
    Estimator,
    EstimatorError,
    RegressionEstimator,
    StateEstimator,
    available,
    convert_settings,
    create,
    get,
    register,
)
from .iosystem import estimating_loop, iosystem

#: The estimators that ship with microgrip (the registry may hold more: user plugins).
BUILTIN = ("oe", "rls", "iv", "kf", "ekf", "ukf", "static", "window", "ng", "gradient", "sinusoidal", "hc-rls")

__all__ = ["BUILTIN", "Context", "BatchResult", "Estimator", "RegressionEstimator", "StateEstimator", "BatchEstimator",
           "EstimatorError", "register", "get", "create", "available", "convert_settings", "iosystem",
           "estimating_loop"]
