"""Pluggable estimators of the sample's parameters; importing this package registers the built-in ones."""

# registers "ekf", "ukf", "static", "iv", "kf", "oe", "rls"
from . import augmented, baselines, iv, kalman, oe, rls  # noqa: F401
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
BUILTIN = ("oe", "rls", "iv", "kf", "ekf", "ukf", "static")

__all__ = ["BUILTIN", "Context", "BatchResult", "Estimator", "RegressionEstimator", "StateEstimator", "BatchEstimator",
           "EstimatorError", "register", "get", "create", "available", "convert_settings", "iosystem",
           "estimating_loop"]
