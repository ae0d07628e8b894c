"""The estimator protocol: three declared kinds, and the name registry.

Every estimator of the sample's parameters follows one small contract (the river/scikit-learn
idea: the protocol is declared in base classes, and :func:`estimators.checks.check_estimator`
verifies it):

* the constructor only validates and stores settings (keyword arguments, each annotated with its
  type, no mutable defaults); ``None`` for a noise setting means "calibrated from the record"
  (:class:`Context.calibration`), never a silent preset;
* :meth:`Estimator.reset` builds the state for one run from a :class:`Context`;
* :attr:`estimate` (the parameters in SI units, in the order of :attr:`param_names`),
  :attr:`covariance` (their covariance, SI units squared) and :attr:`residual` (the innovation of
  the last update) are read-only copies;
* :meth:`clone` gives a fresh, un-reset copy with the same settings; no history is kept inside.

The kinds, each a base class (dispatch is by ``isinstance``, never by probing attributes):

:class:`RegressionEstimator`
    consumes one row block ``y`` (m,), ``phi`` (m, 2) of paper eqs (7)-(8) per :meth:`update`
    (built by :mod:`microgrip.regressors` for its :attr:`~RegressionEstimator.joints`), and has
    a batch path :meth:`~RegressionEstimator.run_batch` over a whole regression (compiled in the
    built-in estimators, a loop of ``update`` by default).
:class:`StateEstimator`
    consumes the measured angles and the applied torques, ``update(t, theta, tau)``, with the
    same kind of batch path (augmented-state EKF/UKF).
:class:`BatchEstimator`
    needs the whole record at once, :meth:`~BatchEstimator.fit` (the output-error fit).

Register an estimator with :func:`register` and it is available to the CLI, the harness and the
conformance checks by name.
"""

from __future__ import annotations

import abc
import copy
import inspect
import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Literal, NamedTuple, TypeVar, Union

import numpy as np

from microgrip.errors import SettingError
from microgrip.params import GripperParams
from microgrip.reconstruct import SmoothTorque
from microgrip.regressors import Differentiator
from microgrip.validation import number, show

if TYPE_CHECKING:
    from microgrip.calibrate import Calibration
    from microgrip.records import Record

__all__ = [
    "Context",
    "BatchResult",
    "Estimator",
    "RegressionEstimator",
    "StateEstimator",
    "BatchEstimator",
    "register",
    "get",
    "create",
    "available",
    "convert_settings",
    "EstimatorError",
]

#: Deprecated alias kept while the code base moves to :mod:`microgrip.errors`.
EstimatorError = SettingError


@dataclass(frozen=True)
class Context:
    """What an estimator may know about a run before it starts.

    Parameters
    ----------
    gripper : GripperParams
        The gripper constants the estimator *believes* (may differ from the true ones).
    dt : float
        Sample period, s.
    theta0 : tuple of float
        First measured (theta2, theta4), rad: the initial state guess of state estimators.
    calibration : Calibration, optional
        What was inferred from the record (angle noise, torque hold, a first estimate); the
        source of every setting left at ``None``.
    smooth_torque : microgrip.reconstruct.SmoothTorque, optional
        The record's band-limited torque between its samples, for an offline run that has the
        whole record (:func:`estimators.runner.run` gives it): state estimators with the
        ``cubic`` hold use it in place of the causal cubic for the samples it covers. ``None``
        online (a filter fed sample by sample cannot look ahead).
    regression_noise : tuple of float, optional
        The white-noise variance equivalent to the residuals of each regression row the estimator
        consumes, in the order of its ``joints``, in the rows' units squared ((N m)^2 for torque
        rows, N^2 for force rows): :func:`estimators.runner.regression_noise` of the record's
        regression, which :func:`estimators.runner.run` gives the regression estimators that
        declare ``row_weights``. The weights of a Kalman filter's rows (``kf``'s ``r``). ``None``
        online (the level is then learnt from the data as they arrive).
    """

    gripper: GripperParams
    dt: float
    theta0: tuple[float, float] = (0.0, 0.0)
    calibration: Calibration | None = None
    smooth_torque: SmoothTorque | None = field(default=None, compare=False, repr=False)
    regression_noise: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.gripper, GripperParams):
            raise SettingError(f"Context.gripper must be a GripperParams, got {show(self.gripper)}")
        number("Context.dt", self.dt, positive=True, unit="s")
        th = tuple(float(number("Context.theta0", v, unit="rad")) for v in self.theta0)
        if len(th) != 2:
            raise SettingError(f"Context.theta0 must be (theta2, theta4) in rad, got {show(self.theta0)}")
        object.__setattr__(self, "theta0", th)
        if self.smooth_torque is not None:
            if not isinstance(self.smooth_torque, SmoothTorque):
                raise SettingError(f"Context.smooth_torque must be a microgrip.reconstruct.SmoothTorque or None, "
                                   f"got {show(self.smooth_torque)}")
            if abs(self.smooth_torque.dt - self.dt) > 1e-9 * self.dt:
                raise SettingError(f"Context.smooth_torque's step ({self.smooth_torque.dt:g} s) is not the "
                                   f"context's dt ({self.dt:g} s): build it from the same record")
        if self.regression_noise is not None:
            r = np.atleast_1d(np.asarray(self.regression_noise, dtype=object))
            if r.ndim != 1 or not 1 <= r.size <= 2:
                raise SettingError(f"Context.regression_noise must be one variance per regression row (1 or 2), "
                                   f"got {show(self.regression_noise)}")
            vals = tuple(float(number("Context.regression_noise", v, positive=True)) for v in r)
            object.__setattr__(self, "regression_noise", vals)

    def need_calibration(self, owner: str, setting: str):
        """The calibration, or a SettingError saying that ``setting`` must be given."""
        if self.calibration is None:
            raise SettingError(f"{owner}.{setting} was not given and the record was not calibrated: give "
                               f"{setting}=..., or run through estimators.runner.run (which calibrates)")
        return self.calibration


class BatchResult(NamedTuple):
    """History of a run, one entry per sample (SI units).

    ``estimate`` (n, p): the parameters after each sample; ``covariance`` (n, p, p);
    ``residual`` (n, m): the a priori residual of each sample (N m for regressions, rad for angles).
    """

    estimate: np.ndarray
    covariance: np.ndarray
    residual: np.ndarray


class Estimator(abc.ABC):
    """Base of all estimators; see the module docstring for the contract. Subclass one of
    :class:`RegressionEstimator`, :class:`StateEstimator` or :class:`BatchEstimator`."""

    #: registry name (set by :func:`register`)
    name: ClassVar[str] = ""
    #: the kind, declared by the three base classes
    kind: ClassVar[str] = ""
    _settings: dict

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of the estimated parameters, in the order of :attr:`estimate` (SI units)."""
        return ("c", "k")

    @abc.abstractmethod
    def reset(self, context: Context) -> None:
        """Build a fresh state for a run."""

    @property
    @abc.abstractmethod
    def estimate(self) -> np.ndarray:
        """Current parameters (c N s/m, k N/m for Kelvin-Voigt). A copy."""

    @property
    @abc.abstractmethod
    def covariance(self) -> np.ndarray:
        """Current covariance of :attr:`estimate`, SI units squared. A copy."""

    @property
    @abc.abstractmethod
    def residual(self) -> np.ndarray:
        """Innovation of the last update (a priori residual), in the measurement's units."""

    def reopen(self) -> None:
        """Re-open the parameter covariance to the prior's, keeping the estimate (called after a
        detected change, :mod:`estimators.detect`). Recursive estimators override it."""
        raise SettingError(f"{type(self).__name__} cannot re-open its covariance: change detection needs a "
                           "recursive estimator (rls, kf, ekf, ukf)")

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


def _check_context(owner: str, context) -> Context:
    if not isinstance(context, Context):
        raise SettingError(f"{owner}.reset needs an estimators.Context, got {show(context)}")
    return context


class RegressionEstimator(Estimator):
    """An estimator fed the regression of paper eqs (7)-(8), one sample (row block) at a time."""

    kind: ClassVar[str] = "regression"
    #: What one row of :meth:`update` holds (``rows`` of :func:`microgrip.regressors.build_regression`):
    #: 'torque', paper eqs (7)-(8) as they stand (y N m, phi columns multiply c and k), or 'force',
    #: each row divided by its lever arm (y the sample's force F N, phi = (u_dot m/s, u m)): the form
    #: an estimator of a model nonlinear in (u, u_dot) needs. The runner builds the rows it declares.
    rows: ClassVar[str] = "torque"
    #: True for an estimator that weights its rows by their noise level: the runner then computes
    #: the record's level (``Context.regression_noise``), which costs a pass over the regression.
    row_weights: ClassVar[bool] = False

    @property
    def differentiator(self) -> Differentiator | None:
        """The smoothing filter the estimator's rows should be built with when the caller gives
        none (:func:`estimators.runner.run`); None (the default) for ``Differentiator()``."""
        return None

    @property
    @abc.abstractmethod
    def joints(self) -> str:
        """The regression rows consumed: '1' (jaw 2's equation), '2' (jaw 4's) or 'both'."""

    @abc.abstractmethod
    def update(self, y: np.ndarray, phi: np.ndarray) -> None:
        """Absorb one sample: ``y`` (m,) N m, ``phi`` (m, 2) (columns multiply c and k)."""

    def run_batch(self, Y: np.ndarray, Phi: np.ndarray) -> BatchResult:
        """Absorb ``Y`` (n, m) and ``Phi`` (n, m, 2) and return the history. Must equal looping
        :meth:`update` (subclasses override it with a compiled loop)."""
        n, m = Y.shape
        W = np.empty((n, len(self.param_names)))
        P = np.empty((n, W.shape[1], W.shape[1]))
        E = np.empty((n, m))
        for i in range(n):
            self.update(Y[i], Phi[i])
            W[i], P[i], E[i] = self.estimate, self.covariance, self.residual
        return BatchResult(W, P, E)


class StateEstimator(Estimator):
    """An estimator fed the measured angles and applied torques, one sample at a time."""

    kind: ClassVar[str] = "state"

    @abc.abstractmethod
    def update(self, t: float, theta: np.ndarray, tau: np.ndarray) -> None:
        """Absorb one sample: time ``t`` (s), ``theta`` (2,) rad, ``tau`` (2,) N m."""

    @property
    def started(self) -> bool:
        """Whether the read-out is the estimator's own: False while it still buffers the samples it
        starts from (the augmented filters' ``init_window``), its read-out meanwhile its prior.
        :func:`estimators.runner.run` refuses a record that ends before the start. True here."""
        return True

    def run_batch(self, t: np.ndarray, theta: np.ndarray, tau: np.ndarray) -> BatchResult:
        """Absorb a whole record and return the history; must equal looping :meth:`update`."""
        n = len(t)
        p = len(self.param_names)
        W = np.empty((n, p))
        P = np.empty((n, p, p))
        E = np.empty((n, 2))
        for i in range(n):
            self.update(float(t[i]), theta[i], tau[i])
            W[i], P[i], E[i] = self.estimate, self.covariance, self.residual
        return BatchResult(W, P, E)


class BatchEstimator(Estimator):
    """An estimator that needs the whole record at once (offline)."""

    kind: ClassVar[str] = "batch"
    #: True when the covariance omits a bias the estimator shares with the regressions (errors in
    #: variables): :func:`estimators.runner.run` then audits it (:mod:`estimators.audit`).
    audited: ClassVar[bool] = False

    @abc.abstractmethod
    def fit(self, record: Record) -> BatchResult:
        """Estimate from the whole record; the history's rows are the estimate's evolution
        (constant, or a growing-window sequence)."""


E = TypeVar("E", bound=type[Estimator])
_REGISTRY: dict[str, type[Estimator]] = {}
_KINDS = (RegressionEstimator, StateEstimator, BatchEstimator)


def register(name: str) -> Callable[[E], E]:
    """Class decorator: make an estimator available by ``name`` (CLI, harness, checks)."""

    def deco(cls: E) -> E:
        if not (isinstance(cls, type) and issubclass(cls, _KINDS)):
            raise SettingError(f"register({name!r}) needs a subclass of RegressionEstimator, StateEstimator or "
                               f"BatchEstimator, got {show(cls)}")
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise SettingError(f"an estimator named {name!r} is already registered ({_REGISTRY[name].__name__})")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def get(name: str) -> type[Estimator]:
    """The estimator class registered as ``name``."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise SettingError(f"unknown estimator {show(name)}; available: {', '.join(available())}") from None


def _parameters(cls: type[Estimator]) -> dict[str, inspect.Parameter]:
    params = {}
    for klass in reversed(cls.__mro__):
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        for p in inspect.signature(init).parameters.values():
            if p.kind is p.KEYWORD_ONLY:
                params[p.name] = p
    return params


def create(name: str, **settings) -> Estimator:
    """Instantiate the estimator registered as ``name``; an unknown setting is one clear error."""
    cls = get(name)
    allowed = _parameters(cls)
    unknown = sorted(set(settings) - set(allowed))
    if unknown:
        raise SettingError(f"estimator {name!r} has no setting {', '.join(map(repr, unknown))}; its settings: "
                           f"{', '.join(sorted(allowed)) or 'none'}")
    return cls(**settings)


def available() -> list[str]:
    """Registered estimator names, sorted."""
    return sorted(_REGISTRY)


# ---------------------------------------------------------------------------- settings from text
_TRUE = {"true", "yes", "on", "1"}
_FALSE = {"false", "no", "off", "0"}


def _convert(owner: str, key: str, text: str, hint) -> object:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (Union, types.UnionType):
        if type(None) in args and text.strip().lower() in ("none", "null", ""):
            return None
        errors = []
        for a in (a for a in args if a is not type(None)):
            try:
                return _convert(owner, key, text, a)
            except SettingError as exc:
                errors.append(str(exc))
        raise SettingError(errors[-1] if errors else f"{owner} setting {key}: cannot read {text!r}")
    if origin is Literal:
        if text in args:
            return text
        raise SettingError(f"{owner} setting {key} must be one of {', '.join(map(repr, args))}, got {text!r}")
    if origin is tuple:
        parts = [p.strip() for p in text.split(",")]
        inner = [a for a in args if a is not Ellipsis]
        if Ellipsis not in args and len(parts) != len(inner):
            raise SettingError(f"{owner} setting {key} needs {len(inner)} comma-separated values, got {text!r}")
        types_ = inner * len(parts) if Ellipsis in args else inner
        return tuple(_convert(owner, key, p, a) for p, a in zip(parts, types_, strict=True))
    if hint is bool:
        low = text.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise SettingError(f"{owner} setting {key} must be true or false, got {text!r}")
    if hint is int:
        try:
            return int(text.strip())
        except ValueError:
            raise SettingError(f"{owner} setting {key} must be an integer, got {text!r}") from None
    if hint is float:
        try:
            v = float(text.strip())
        except ValueError:
            raise SettingError(f"{owner} setting {key} must be a number, got {text!r}") from None
        if math.isnan(v):
            raise SettingError(f"{owner} setting {key} must be a number, got {text!r}")
        return v
    if hint is str:
        return text
    raise SettingError(f"{owner} setting {key} cannot be given as text (type {hint})")


def convert_settings(name: str, texts: dict[str, str]) -> dict[str, object]:
    """Settings given as text (the CLI's ``--set NAME=VALUE``), converted by the estimator's
    constructor annotations: ``joints=2`` stays the string '2', ``lam=0.995`` becomes a float,
    ``w0=1e-6,1e-4`` a pair, ``windup_guard=false`` a bool."""
    cls = get(name)
    params = _parameters(cls)
    hints = {}
    for klass in reversed(cls.__mro__):
        init = klass.__dict__.get("__init__")
        if init is not None:
            hints.update(typing.get_type_hints(init, globalns=vars(inspect.getmodule(klass))))
    out = {}
    for key, text in texts.items():
        if key not in params:
            raise SettingError(f"estimator {name!r} has no setting {key!r}; its settings: {', '.join(sorted(params))}")
        hint = hints.get(key)
        if hint is None:
            raise SettingError(f"estimator {name!r} setting {key!r} has no type annotation; it cannot be set as text")
        out[key] = _convert(name, key, text, hint)
    return out
