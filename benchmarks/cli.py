"""``microgrip bench``: the command line of the benchmark sweep.

A bad request (argument, profile, grid file, estimator, scheduler) is one line on stderr,
``microgrip bench: error: ...``, and the exit code of its :class:`~microgrip.errors.MicrogripError`
(2), before anything is written. Notes of the sweep (part files set aside) are printed as
``microgrip bench: warning: ...`` lines.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from microgrip.errors import MicrogripError, SettingError
from microgrip.records import check_folder
from microgrip.validation import integer

from .grid import PROFILES, load_grid, profile
from .harness import LOGGER, run_grid
from .plan import resolve_estimators

__all__ = ["bench_command"]

PROG = "microgrip bench"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line instead of usage + message
        raise SettingError(message)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Run the estimator benchmark sweep and write CSV reports.")
    p.add_argument("--profile", default="quick", help=f"built-in grid: {', '.join(PROFILES)} (default quick)")
    p.add_argument("--out", required=True, type=Path, help="output directory (resumes from DIR/parts)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed scheduler at ADDRESS (pip install microgrip[cluster])")
    p.add_argument("--grid", type=Path, default=None, metavar="FILE.toml",
                   help="override or extend the profile's grid (see benchmarks.grid)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def _prepare(argv: list[str]):
    """Parse and check everything before anything is written."""
    args = _parser().parse_args(argv)
    if args.jobs is not None:
        integer("--jobs", args.jobs, lo=1)
    grid = profile(args.profile)
    if args.grid is not None:
        grid = load_grid(args.grid, grid)
    specs = resolve_estimators(grid)
    if args.scheduler is not None:
        try:
            import dask.distributed  # noqa: F401
        except ImportError:
            raise SettingError("--scheduler needs Dask: pip install microgrip[cluster]") from None
    # a file, under a file, an input, unwritable: refused now, before any work
    check_folder(args.out, what="--out", inputs=[args.grid] if args.grid is not None else [])
    return args, grid, specs


def bench_command(argv: list[str]) -> int:
    """``microgrip bench`` entry point; parses ``argv`` (without the subcommand).

    Parameters
    ----------
    argv : list of str
        The arguments after ``bench``.

    Returns
    -------
    int
        0 on success (also for ``--help``); for a bad request the error's ``exit_code`` (2), with
        one line on stderr and nothing written.
    """
    try:
        args, grid, specs = _prepare(argv)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except MicrogripError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{PROG}: warning: %(message)s"))
    handler.setLevel(logging.WARNING)
    LOGGER.addHandler(handler)
    try:
        res = run_grid(grid, args.out, jobs=args.jobs, scheduler=args.scheduler,
                       progress=not args.quiet and sys.stderr.isatty(), specs=specs)
    except MicrogripError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    finally:
        LOGGER.removeHandler(handler)
    n_err = int((res.runs["error"].fillna("") != "").sum())
    print(f"{PROG}: {len(res.runs)} runs ({res.computed} parts computed, {res.reused} reused) in "
          f"{res.wall_time_s:.1f} s -> {res.out}" + (f"; {n_err} runs failed (see the error column)" if n_err else ""))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(bench_command(sys.argv[1:]))
