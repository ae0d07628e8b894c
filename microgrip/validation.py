"""The one place where numbers and settings are checked.

Every frozen dataclass and every estimator constructor validates its fields with these helpers,
so a bad value fails where it is written, with the field's name, the allowed range, the value as
the user typed it (never ``np.float64(...)``), and one error class: :class:`~microgrip.errors.SettingError`
(or the class passed as ``error``).
"""

from __future__ import annotations

import datetime
import math
from collections.abc import Iterable, Mapping
from numbers import Integral, Real
from typing import Any

import numpy as np

from .errors import MicrogripError, SettingError

__all__ = ["show", "number", "integer", "pair", "choice", "flag", "finite_array"]


def show(value: Any) -> str:
    """``value`` as a user would write it: numpy scalars as plain numbers, strings quoted."""
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (Integral, np.integer)):
        return str(int(value))
    if isinstance(value, (Real, np.floating)):
        v = float(value)
        return repr(v) if math.isfinite(v) else str(v)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, (tuple, list)):
        inner = ", ".join(show(v) for v in value[:8]) + (", ..." if len(value) > 8 else "")
        return f"({inner})" if isinstance(value, tuple) else f"[{inner}]"
    if isinstance(value, np.ndarray):
        return show(value.tolist()) if value.size <= 8 else f"an array of shape {value.shape}"
    if isinstance(value, (datetime.date, datetime.time)):  # a TOML date or time
        return f"the date/time {value.isoformat()}"
    if isinstance(value, Mapping):  # a TOML table
        inner = ", ".join(f"{k} = {show(v)}" for k, v in list(value.items())[:4])
        text = f"a table {{{inner}{', ...' if len(value) > 4 else ''}}}"
        return text if len(text) <= 80 else text[:77] + "..."
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_number(value: Any) -> bool:
    return isinstance(value, (Real, np.floating, np.integer)) and not isinstance(value, (bool, np.bool_))


def number(name: str, value: Any, *, positive: bool = False, nonneg: bool = False,
           lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
           unit: str = "", error: type[MicrogripError] = SettingError) -> float:
    """``value`` as a finite float, checked against the given bounds.

    Parameters
    ----------
    name : str
        What the value is, for the message (``"SafeGrip.tau_max"``).
    value : object
        The value to check; booleans and strings are rejected.
    positive, nonneg : bool
        Require > 0 or >= 0.
    lo, hi : float, optional
        Inclusive bounds (exclusive with ``lo_open``/``hi_open``).
    unit : str
        SI unit for the message.
    error : type
        The :class:`MicrogripError` subclass to raise.
    """
    u = f" {unit}" if unit else ""
    in_u = "" if not unit else f" {unit}" if unit.startswith("(") else f" in {unit}"
    if not _is_number(value):
        raise error(f"{name} must be a number{in_u}, got {show(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise error(f"{name} must be a finite number{in_u}, got {show(value)}")
    if positive and not v > 0:
        raise error(f"{name} must be > 0{u}, got {show(value)}")
    if nonneg and not v >= 0:
        raise error(f"{name} must be >= 0{u}, got {show(value)}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise error(f"{name} must be {'>' if lo_open else '>='} {show(lo)}{u}, got {show(value)}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise error(f"{name} must be {'<' if hi_open else '<='} {show(hi)}{u}, got {show(value)}")
    return v


def integer(name: str, value: Any, *, lo: int | None = None, hi: int | None = None,
            error: type[MicrogripError] = SettingError) -> int:
    """``value`` as an int (a float with an integral value is accepted), within [lo, hi]."""
    if _is_number(value) and not isinstance(value, (Integral, np.integer)):
        f = float(value)
        if math.isfinite(f) and f == int(f):
            value = int(f)
    if not isinstance(value, (Integral, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be an integer, got {show(value)}")
    v = int(value)
    if lo is not None and v < lo:
        raise error(f"{name} must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise error(f"{name} must be <= {hi}, got {v}")
    return v


def pair(name: str, value: Any, what: str, *, error: type[MicrogripError] = SettingError,
         **bounds) -> tuple[float, float]:
    """One number (used twice) or exactly two, each checked by :func:`number` with ``bounds``.

    ``what`` names the two entries for the message (``"jaw 2 and jaw 4, rad"``).
    """
    if isinstance(value, (tuple, list, np.ndarray)):
        vals = list(np.asarray(value, dtype=object).ravel()) if isinstance(value, np.ndarray) else list(value)
        if len(vals) != 2:
            raise error(f"{name} must be one number or a pair ({what}), got {show(value)}")
        a, b = (number(name, v, error=error, **bounds) for v in vals)
        return a, b
    v = number(name, value, error=error, **bounds)
    return v, v


def choice(name: str, value: Any, options: Iterable[str], *, error: type[MicrogripError] = SettingError) -> str:
    """``value`` if it is one of ``options`` (strings), else a message listing them."""
    opts = tuple(options)
    if not isinstance(value, str) or value not in opts:
        raise error(f"{name} must be one of {', '.join(map(repr, opts))}, got {show(value)}")
    return value


def flag(name: str, value: Any, *, error: type[MicrogripError] = SettingError) -> bool:
    """``value`` if it is True or False (numpy booleans included)."""
    if not isinstance(value, (bool, np.bool_)):
        raise error(f"{name} must be True or False, got {show(value)}")
    return bool(value)


def finite_array(name: str, value: Any, shape: tuple[int, ...] | None = None, *,
                 error: type[MicrogripError] = SettingError) -> np.ndarray:
    """A fresh float array of finite values (of ``shape`` if given); the caller's is never kept."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise error(f"{name} must be numbers, got {show(value)}") from None
    if shape is not None and arr.shape != shape:
        raise error(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise error(f"{name} must be finite (no NaN or inf), got {show(value)}")
    return arr
