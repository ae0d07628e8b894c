"""The estimator protocol and the name registry.

Every estimator of the sample's (c, k) follows one small contract:

* the constructor only validates and stores settings (keyword arguments, no mutable defaults);
* :meth:`Estimator.reset` builds the state for one run from a :class:`Context`;
* :meth:`Estimator.update` takes one :class:`Sample`;
* :attr:`estimate` (c in N s/m, k in N/m), :attr:`covariance` (2x2, of c and k, SI) and
  :attr:`residual` (the innovation of the last update) are read-only views of the state;
* :meth:`clone` gives a fresh, un-reset copy with the same settings;
* no history is kept inside: the runner (:mod:`estimators.runner`) records it.

Two kinds exist. *Regression* estimators (``uses_regressors = True``) consume ``y`` and ``phi`` of
paper eqs (7)-(8), built by :mod:`microgrip.regressors`. *State* estimators (``False``) consume
the measured angles and the known torques directly (augmented-state EKF/UKF).

Register a new estimator with :func:`register`, and it is available to the CLI and the benchmark
harness by name.
"""

from __future__ import annotations

import abc
import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar, NamedTuple, TypeVar

import numpy as np

from microgrip.params import GripperParams

__all__ = [
    "Context",
    "Sample",
    "Estimator",
    "EstimatorError",
    "register",
    "get",
    "create",
    "available",
]


class EstimatorError(ValueError):
    """Bad estimator settings or an unknown estimator name."""


@dataclass(frozen=True)
class Context:
    """What an estimator may know about a run before it starts.

    Parameters
    ----------
    gripper : GripperParams
        The gripper constants the estimator *believes* (may differ from the simulated ones).
    dt : float
        Sample period, s.
    theta0 : tuple of float
        First measured (theta2, theta4), rad: the initial state guess of state estimators.
    """

    gripper: GripperParams
    dt: float
    theta0: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise EstimatorError(f"Context.dt must be a positive sample period in s, got {self.dt!r}")


class Sample(NamedTuple):
    """One time step of measurements (SI units).

    ``y`` (shape (m,)) and ``phi`` (shape (m, 2), columns multiply c and k) are set for regression
    estimators; ``theta``/``tau`` are always set.
    """

    t: float
    theta: np.ndarray  # (theta2, theta4), rad
    tau: np.ndarray  # (tau2, tau4), N m
    y: np.ndarray | None = None
    phi: np.ndarray | None = None


class Estimator(abc.ABC):
    """Base class of all (c, k) estimators; see the module docstring for the contract."""

    #: registry name (set by :func:`register`)
    name: ClassVar[str] = ""
    #: True: consumes y, phi of eqs (7)-(8); False: consumes angles and torques
    uses_regressors: ClassVar[bool] = True

    @abc.abstractmethod
    def reset(self, context: Context) -> None:
        """Build a fresh state for a run."""

    @abc.abstractmethod
    def update(self, sample: Sample) -> None:
        """Absorb one sample."""

    @property
    @abc.abstractmethod
    def estimate(self) -> np.ndarray:
        """Current (c, k): c in N s/m, k in N/m. A copy: mutating it changes nothing."""

    @property
    @abc.abstractmethod
    def covariance(self) -> np.ndarray:
        """Current 2x2 covariance of (c, k), SI units squared. A copy."""

    @property
    @abc.abstractmethod
    def residual(self) -> np.ndarray:
        """Innovation of the last update (a priori residual), in the measurement's units."""

    @property
    def settings(self) -> dict:
        """The constructor's keyword arguments, as stored."""
        return dict(self._settings)

    def clone(self) -> Estimator:
        """A fresh copy with the same settings and no state."""
        return type(self)(**copy.deepcopy(self._settings))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self._settings.items())
        return f"{type(self).__name__}({args})"


E = TypeVar("E", bound=type[Estimator])
_REGISTRY: dict[str, type[Estimator]] = {}


def register(name: str) -> Callable[[E], E]:
    """Class decorator: make an estimator available by ``name`` (CLI, harness)."""

    def deco(cls: E) -> E:
        if not (isinstance(cls, type) and issubclass(cls, Estimator)):
            raise EstimatorError(f"register({name!r}) needs an Estimator subclass, got {cls!r}")
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise EstimatorError(f"an estimator named {name!r} is already registered ({_REGISTRY[name].__name__})")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def get(name: str) -> type[Estimator]:
    """The estimator class registered as ``name``."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise EstimatorError(f"unknown estimator {name!r}; available: {', '.join(available())}") from None


def create(name: str, **settings) -> Estimator:
    """Instantiate the estimator registered as ``name`` with ``settings``."""
    return get(name)(**settings)


def available() -> list[str]:
    """Registered estimator names, sorted."""
    return sorted(_REGISTRY)
