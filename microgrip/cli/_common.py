"""What the commands share: the argument parser that raises instead of printing usage, and the
argument types (each a one-line :class:`~microgrip.errors.SettingError` when wrong)."""

from __future__ import annotations

import argparse
import math
import re
import sys

from ..errors import MicrogripError, SettingError

__all__ = ["Parser", "positive", "finite", "nonneg_int", "snr_db", "file_name", "key_value", "progress"]

# what argparse should take as a negative number (a value), not as an option: -1, -1.5, -1e-3,
# -inf, -nan (its own pattern knows only -1 and -1.5, so "--snr-db -inf" said "expected one argument")
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """argparse, with its errors as one-line SettingErrors (exit 2) instead of usage text, and
    negative numbers in any notation taken as values."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message):
        # "microgrip: simulate: argument --rate: ..." (the CLI puts "microgrip: " in front)
        where = self.prog.split(" ", 1)[1] + ": " if " " in self.prog else ""
        raise SettingError(f"{where}{message} (see --help)")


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


def nonneg_int(name: str):
    """Argument type: an integer >= 0 (a noise seed)."""
    def conv(text: str) -> int:
        try:
            v = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= 0, got {text!r}") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} must be >= 0, got {text!r}")
        return v
    return conv


def snr_db(name: str):
    """Argument type: a signal-to-noise ratio in dB, checked where noise is defined
    (:class:`microgrip.measure.ChannelNoise`: finite and >= its floor, or inf for none)."""
    def conv(text: str) -> float:
        from ..measure import ChannelNoise

        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number of dB, got {text!r}") from None
        try:
            return ChannelNoise(snr_db=v).snr_db
        except MicrogripError as exc:
            raise argparse.ArgumentTypeError(str(exc).replace("ChannelNoise.snr_db", name)) from None
    return conv


def file_name(name: str):
    """Argument type: a non-empty path (``--out ''`` is a mistake, not "no output")."""
    def conv(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"{name} needs a file name, got {text!r}")
        return text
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


def progress(args) -> bool:
    """Show a progress bar: unless ``--quiet``, and only on a terminal (a bar in a captured stderr
    is noise, and would not leave an error alone on its line)."""
    if getattr(args, "quiet", False):
        return False
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False
