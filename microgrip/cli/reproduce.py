"""``microgrip reproduce``: the paper's experiment on its three samples."""

from __future__ import annotations

from pathlib import Path

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    r = sub.add_parser("reproduce", help="the paper's experiment for its three samples")
    r.add_argument("--out", default="reproduce", help="output folder (default ./reproduce)")
    r.add_argument("--methods", default="rls,kf", help="comma-separated estimators (default rls,kf)")
    r.add_argument("--no-figures", action="store_true")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=run)


def run(args) -> int:
    import pandas as pd

    import estimators
    from benchmarks.reproduce import reproduce

    from ..errors import SettingError
    from ..records import staged_folder
    from ._common import progress

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    if not methods:
        raise SettingError(f"--methods needs at least one estimator name, got {args.methods!r}")
    twice = sorted({m for m in methods if methods.count(m) > 1})
    if twice:
        raise SettingError(f"--methods names {', '.join(twice)} more than once")
    for m in methods:
        estimators.get(m)  # unknown names fail before any work
    # written into a temporary folder and moved into --out at the end: a failure leaves nothing
    with staged_folder(args.out, what="--out") as stage:
        table = reproduce(stage, methods=methods, figures=not args.no_figures, progress=progress(args))
    out = Path(args.out)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.to_string(index=False))
    print(f"wrote {out / 'reproduce.csv'}" + ("" if args.no_figures else " and figures"))
    if "rls" in methods:
        ok = table[table.method == "rls"].meets_paper.all()
        print("RLS meets the paper on every case" if ok else "RLS does NOT meet the paper on every case")
    return 0
