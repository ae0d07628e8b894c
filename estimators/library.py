"""The tissue library: classes of samples, each a tissue model with typical parameters and a spread.

The TOML format, exactly::

    [tissue.liver]               # one table per class; the name is the label
    model = "kelvin-voigt"       # kelvin-voigt (c, k) | hunt-crossley (k, b, n) | zener (k_e, k_m, c_m)
    c = 3.0e-5                   # the class's typical parameters, SI
    k = 8.0e-4
    spread = 0.10                # relative 1-sigma spread of every parameter within the class (log-normal)

Within a class every parameter is log-normal around its typical value, with std ``log(1 + spread)``
of its logarithm (for small spreads, ``spread`` relative), independently. A bad model name, a
missing or unknown parameter, a non-positive value or spread is one :class:`InputError` line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from microgrip.errors import InputError, MicrogripError
from microgrip.params import read_toml
from microgrip.tissue import MODELS, TissueModel, model_class
from microgrip.validation import number

__all__ = ["TissueClass", "Library", "load_library"]


@dataclass(frozen=True)
class TissueClass:
    """One class: its label, typical sample and relative spread (1 sigma, log-normal)."""

    label: str
    tissue: TissueModel
    spread: float

    @property
    def model(self) -> str:
        return self.tissue.model

    @property
    def log_mean(self) -> np.ndarray:
        """Mean of the log parameters."""
        return np.log(self.tissue.as_array())

    @property
    def log_cov(self) -> np.ndarray:
        """Covariance of the log parameters: diag(log(1 + spread)^2)."""
        s = math.log1p(self.spread)
        return np.eye(len(self.tissue.param_names)) * s * s


@dataclass(frozen=True)
class Library:
    """The classes, in file order."""

    classes: tuple[TissueClass, ...]
    source: str = "<library>"

    def __post_init__(self) -> None:
        if not self.classes:
            raise InputError(f"{self.source}: the library has no [tissue.<label>] table")

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(c.label for c in self.classes)

    @property
    def models(self) -> tuple[str, ...]:
        """The distinct models of the classes, in order of appearance."""
        return tuple(dict.fromkeys(c.model for c in self.classes))


def _class(path: str, label: str, table) -> TissueClass:
    where = f"{path}: [tissue.{label}]"
    if not label.strip():
        raise InputError(f"{path}: a class has an empty label ([tissue.\"{label}\"]); name it, e.g. [tissue.liver]")
    if not isinstance(table, dict):
        raise InputError(f"{where} must be a table of model, parameters and spread")
    model = table.get("model")
    if model not in MODELS:
        raise InputError(f"{where}: model must be one of {', '.join(MODELS)}, got {model!r}")
    cls = model_class(model)
    allowed = set(cls.param_names) | {"model", "spread"}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise InputError(f"{where}: unknown key(s) {', '.join(unknown)}; a {model} class has "
                         f"{', '.join(cls.param_names)} and spread")
    missing = [p for p in (*cls.param_names, "spread") if p not in table]
    if missing:
        raise InputError(f"{where}: missing {', '.join(missing)} (SI units; spread is relative)")
    try:  # each message gets ``where`` once, below
        spread = number("spread", table["spread"], positive=True, hi=10.0, error=InputError)
        values = [number(p, table[p], positive=True, error=InputError) for p in cls.param_names]
        tissue = cls(*values)
    except MicrogripError as exc:
        raise InputError(f"{where}: {exc}") from None
    return TissueClass(label=label, tissue=tissue, spread=spread)


def load_library(path: str | Path) -> Library:
    """Read a tissue library (TOML, the format of the module docstring)."""
    data = read_toml(path, "tissue library")
    extra = sorted(set(data) - {"tissue"})
    if extra:
        raise InputError(f"{path}: unknown table(s) {', '.join(extra)}; a library has only [tissue.<label>] tables")
    tables = data.get("tissue")
    if not isinstance(tables, dict) or not tables:
        raise InputError(f"{path}: the library has no [tissue.<label>] table")
    return Library(tuple(_class(str(path), label, t) for label, t in tables.items()), str(path))
