"""``microgrip`` command line: simulate | estimate | select | classify | reproduce | design | bench.

Every deliberate error (:class:`microgrip.errors.MicrogripError`) becomes one line on stderr and
the error's exit code: 2 for bad input or settings, 3 when an estimation failed, diverged or
could not decide. Nothing is written then: outputs go through a temporary file renamed into place
(:mod:`microgrip.records`). Anything else that escapes is a programming error and keeps its
traceback. This package is the only part of microgrip that imports upward (estimators,
benchmarks).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import warnings
from contextlib import contextmanager

from ..errors import MicrogripError
from . import classify, design, estimate, reproduce, select, simulate
from ._common import Parser

__all__ = ["main"]

_COMMANDS = (simulate, estimate, select, classify, reproduce, design)


def _parser() -> Parser:
    p = Parser(prog="microgrip", description="Estimate a pinched sample's damping c and stiffness k.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for cmd in _COMMANDS:
        cmd.add_parser(sub)
    sub.add_parser("bench", help="benchmark sweep (see microgrip bench --help)", add_help=False)
    return p


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so that every temporary output is removed on the way out."""


def _on_sigterm(signum, frame):
    raise _Terminated()


@contextmanager
def _quiet_libraries():
    """Numerical warnings and log records of the libraries underneath are not the user's business:
    a result is either reported (with its verdict) or refused with one line. This holds in this
    process (warnings filters, a handler that swallows unhandled log records) and in the worker
    processes it starts (joblib/loky, Dask: they inherit ``PYTHONWARNINGS``)."""
    saved_env = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = "ignore"
    null = logging.NullHandler()
    root = logging.getLogger()
    root.addHandler(null)
    term = None
    if threading.current_thread() is threading.main_thread():
        try:
            term = signal.signal(signal.SIGTERM, _on_sigterm)
        except (ValueError, OSError):  # not allowed here (an embedding interpreter)
            term = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        if term is not None:
            signal.signal(signal.SIGTERM, term)
        root.removeHandler(null)
        if saved_env is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = saved_env


def _stdout_to_devnull() -> None:
    """Point fd 1 at /dev/null, so that the interpreter's final flush of a closed pipe is silent."""
    if sys.stdout is None:
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # not a real file (captured, replaced): nothing to flush
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (0, 2 or 3; 130 when interrupted, 143 when
    terminated, 141 when standard output is a pipe whose reader has gone)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        with _quiet_libraries():
            if argv and argv[0] == "bench":
                from benchmarks.harness import bench_command

                return bench_command(argv[1:])
            try:
                args = _parser().parse_args(argv)
            except SystemExit as exc:  # --help, --version: argparse printed it
                return exc.code if isinstance(exc.code, int) else 0
            return args.func(args)
    except MicrogripError as exc:
        print(f"microgrip: {exc}", file=sys.stderr)
        return exc.exit_code
    except _Terminated:
        print("microgrip: terminated; no output written", file=sys.stderr)
        return 143
    except BrokenPipeError:
        # stdout's reader went away (microgrip ... | head): the outputs are written (before any
        # report is printed); what a SIGPIPE would end: quietly, 128 + 13, and no flush at exit
        _stdout_to_devnull()
        return 141
    except KeyboardInterrupt:
        print("microgrip: interrupted; no output written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
