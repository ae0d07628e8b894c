"""The one error hierarchy of microgrip.

Every error that microgrip raises *on purpose* is a :class:`MicrogripError`; its message is one
line that says what is wrong and how to fix it. The command line maps each class to one line on
stderr and an exit code (:attr:`MicrogripError.exit_code`); anything else that escapes is a
programming error and keeps its traceback.

=====================  =========  ===================================================================
class                  exit code  raised when
=====================  =========  ===================================================================
InputError             2          a record or file is malformed, missing, implausible
SettingError           2          a parameter, option or setting is impossible or unknown
NotIdentifiableError   3          the record cannot determine what was asked (with the bound)
DivergedError          3          an estimator diverged (its state is no longer finite or sane)
SolverError            3          an integrator or optimiser failed on finite, valid inputs
=====================  =========  ===================================================================

``InputError`` and ``SettingError`` are also ``ValueError``: code that already catches bad values
keeps working.
"""

from __future__ import annotations

import re
from typing import ClassVar

__all__ = [
    "MicrogripError",
    "InputError",
    "SettingError",
    "EstimationError",
    "NotIdentifiableError",
    "DivergedError",
    "SolverError",
    "EXIT_BAD_INPUT",
    "EXIT_ESTIMATION_FAILED",
]

#: Exit code of the CLI for bad input or settings.
EXIT_BAD_INPUT = 2
#: Exit code of the CLI when an estimation failed, diverged or could not decide.
EXIT_ESTIMATION_FAILED = 3


class MicrogripError(Exception):
    """Base of every deliberate microgrip error; ``str(exc)`` is one line for the user."""

    exit_code: ClassVar[int] = EXIT_BAD_INPUT

    def __str__(self) -> str:
        # one line, whatever the caller put in (a path with a newline, a quoted repr...), and
        # numbers as the user writes them: a message built with {x!r} of a numpy scalar says
        # np.float64(1.5) under numpy 2; the user wrote 1.5
        text = " ".join(super().__str__().split())
        return _NUMPY_BOOL.sub(r"\1", _NUMPY_SCALAR.sub(r"\1", text))


_NUMPY_SCALAR = re.compile(r"\bnp\.(?:float|int|uint|bool|complex|str)_?\d*\(([^()]*)\)")
_NUMPY_BOOL = re.compile(r"\bnp\.(True|False)_")


class InputError(MicrogripError, ValueError):
    """A record or file that cannot be used as it is (missing, malformed, implausible)."""


class SettingError(MicrogripError, ValueError):
    """A parameter, option or setting that is impossible, out of range or unknown."""


class EstimationError(MicrogripError):
    """Base of the failures of an estimation on valid input (exit code 3)."""

    exit_code: ClassVar[int] = EXIT_ESTIMATION_FAILED


class NotIdentifiableError(EstimationError):
    """The record cannot determine the requested quantity; the message gives the bound."""


class DivergedError(EstimationError):
    """An estimator's state left the finite, physical range: its estimate is not an answer."""


class SolverError(EstimationError):
    """A numerical solver (integrator, optimiser) failed on finite, validated inputs."""
