"""``microgrip`` command line: simulate | estimate | select | classify | reproduce | design | bench.

Every deliberate error (:class:`microgrip.errors.MicrogripError`) becomes one line on stderr and
the error's exit code: 2 for bad input or settings, 3 when an estimation failed, diverged or
could not decide. Nothing is written then: outputs go through a temporary file renamed into place
(:mod:`microgrip.records`). Anything else that escapes is a programming error and keeps its
traceback. This package is the only part of microgrip that imports upward (estimators,
benchmarks).
"""

from __future__ import annotations

import sys
import warnings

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


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (0, 2 or 3; 130 when interrupted)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        with warnings.catch_warnings():
            # numerical warnings of the libraries underneath are not the user's business: a
            # result is either reported (with its verdict) or refused with one line
            warnings.simplefilter("ignore")
            if argv and argv[0] == "bench":
                from benchmarks.harness import bench_command

                return bench_command(argv[1:])
            args = _parser().parse_args(argv)
            return args.func(args)
    except MicrogripError as exc:
        print(f"microgrip: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("microgrip: interrupted; no output written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
