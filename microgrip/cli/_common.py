"""What the commands share: the argument parser that raises instead of printing usage, and the
argument types (each a one-line :class:`~microgrip.errors.SettingError` when wrong)."""

from __future__ import annotations

import argparse
import math

from ..errors import SettingError

__all__ = ["Parser", "positive", "finite", "key_value"]


class Parser(argparse.ArgumentParser):
    """argparse, with its errors as one-line SettingErrors (exit 2) instead of usage text."""

    def error(self, message):
        raise SettingError(f"{self.prog}: {message} (see --help)")


def finite(name: str):
    """Argument type: a finite float."""
    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return v
    return conv


def positive(name: str):
    """Argument type: a positive finite float."""
    def conv(text: str) -> float:
        v = finite(name)(text)
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text!r}")
        return v
    return conv


def key_value(option: str, items: list[str] | None) -> dict[str, str]:
    """``NAME=VALUE`` items as a dict of strings (converted later by the receiver's types)."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise SettingError(f"{option} expects NAME=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise SettingError(f"{option} expects NAME=VALUE, got {item!r}")
        if key in out:
            raise SettingError(f"{option} {key} is given twice")
        out[key] = text.strip()
    return out
