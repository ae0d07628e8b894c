"""``microgrip`` command line: simulate | estimate | reproduce | bench.

Every bad argument or file gets one line on stderr and exit code 2, and no output file is left
half-written (outputs are written to a temporary file and renamed into place).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import pandas as pd

from .params import ParameterError

__all__ = ["main"]


class UsageError(Exception):
    """A user error: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        raise UsageError(f"{self.prog}: {message} (see --help)")


def write_csv_atomic(df: pd.DataFrame, path: str | Path) -> None:
    """Write ``df`` to ``path`` via a temporary file in the same folder, then rename."""
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise UsageError(f"output folder {path.parent} does not exist")
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        df.to_csv(tmp, index=False, float_format="%.17g")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _positive(name):
    def conv(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be positive and finite, got {text!r}")
        return v
    return conv


def _tissue(args):
    from .params import Tissue, load_toml, paper_case

    gripper, tissue = (None, None)
    if getattr(args, "gripper", None):
        gripper, tissue = load_toml(args.gripper)
    if args.c is not None or args.k is not None:
        if args.c is None or args.k is None:
            raise UsageError("give both --c and --k (N s/m and N/m), or --case")
        tissue = Tissue(args.c, args.k)
    elif args.case is not None or tissue is None:
        tissue = paper_case(args.case or 1)
    return gripper, tissue


def _excitation(kind: str, amplitude: float, duration: float, seed: int, offset: float = 0.0):
    from . import signals as s

    if kind == "step":
        return s.Step(amplitude + offset, t0=0.0)
    if kind == "sine":
        return s.Sine(amplitude, 20.0, offset=offset)
    if kind == "multisine":
        return s.Multisine(amplitude, 2.0, 200.0, 8, offset=offset, seed=seed)
    if kind == "chirp":
        return s.Chirp(amplitude, 1.0, 200.0, duration=duration, offset=offset)
    if kind == "prbs":
        return s.PRBS(amplitude, bit_period=0.005, order=10, offset=offset, seed=seed, duration=duration)
    raise UsageError(f"unknown input {kind!r}")


# --------------------------------------------------------------------------------------- simulate
def _cmd_simulate(args) -> int:
    from .controller import OpenLoop, SafeGrip
    from .measure import Noise
    from .signals import Zero, read_torque_csv
    from .simulate import simulate

    gripper, tissue = _tissue(args)
    if args.torque:
        if args.controller == "safe-grip" and args.controller_given:
            raise UsageError("--torque replays recorded torques in open loop; drop --controller safe-grip")
        tau2, tau4 = read_torque_csv(args.torque)
        ctrl = OpenLoop(tau2, tau4)
    elif args.controller == "open-loop":
        amp = 5e-11 if args.amplitude is None else args.amplitude
        ctrl = OpenLoop(_excitation(args.input, amp, args.duration, args.seed, offset=-1e-10), Zero())
    else:
        amp = 1e-11 if args.amplitude is None else args.amplitude
        exc = Zero() if args.input == "none" else _excitation(args.input, amp, args.duration, args.seed)
        ctrl = SafeGrip(excitation=exc)
    noise = None if args.snr_db is None else Noise.angles(args.snr_db, seed=args.seed)
    df = simulate(tissue, ctrl, gripper=gripper, duration=args.duration, rate=args.rate,
                  engine=args.engine, noise=noise, progress=not args.quiet)
    write_csv_atomic(df, args.out)
    print(f"wrote {len(df)} samples ({args.duration:g} s at {args.rate:g} Hz, engine {args.engine}) "
          f"of c = {tissue.c:g} N s/m, k = {tissue.k:g} N/m to {args.out}")
    grip = df.attrs.get("grip")
    if grip:
        print(f"safe grip: {grip['status']}: {grip['reason']}")
    return 0


# --------------------------------------------------------------------------------------- estimate
_ESTIMATOR_OPTIONS = {  # CLI option -> estimator setting
    "lam": "lam", "p0": "p0", "q": "q", "r": "r", "sigma_theta": "sigma_theta",
}


def _settings_from(args) -> dict:
    settings = {}
    for opt, key in _ESTIMATOR_OPTIONS.items():
        v = getattr(args, opt, None)
        if v is not None:
            settings[key] = v
    for item in args.set or []:
        if "=" not in item:
            raise UsageError(f"--set expects NAME=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        try:
            vals = [float(x) for x in text.split(",")]
            value = vals[0] if len(vals) == 1 else tuple(vals)
        except ValueError:
            value = {"true": True, "false": False}.get(text.lower(), text)
        settings[key.strip()] = value
    return settings


def read_measurements(path: str | Path) -> pd.DataFrame:
    """Read a measurement CSV and check the columns every estimator needs (values are checked by
    the runner: NaN, time axis)."""
    from .regressors import MEASURED_COLUMNS
    from .tables import read_csv

    return read_csv(path, MEASURED_COLUMNS, "a measurement file", UsageError)


def _cmd_estimate(args) -> int:
    import estimators
    from estimators.runner import run

    from .params import GripperParams, load_toml

    gripper = load_toml(args.gripper)[0] if args.gripper else GripperParams()
    try:
        est = estimators.create(args.method, **_settings_from(args))
    except TypeError as exc:
        raise UsageError(f"estimator {args.method!r} does not take that setting ({exc})") from None
    data = read_measurements(args.data)
    hist = run(est, data, gripper)
    out = hist[["t", "c", "k", "c_std", "k_std"]]
    if args.out:
        write_csv_atomic(out, args.out)
    last = out.iloc[-1]
    print(f"{args.method}: c = {last.c:.6g} +- {last.c_std:.2g} N s/m, k = {last.k:.6g} +- {last.k_std:.2g} N/m "
          f"(1 sigma, at t = {last.t:g} s)")
    return 0


# -------------------------------------------------------------------------------------- reproduce
def _cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = reproduce(out, methods=args.methods.split(","), figures=not args.no_figures,
                      progress=not args.quiet)
    with pd.option_context("display.width", 200, "display.max_columns", 20):
        print(table.to_string(index=False))
    print(f"wrote {out / 'reproduce.csv'}" + ("" if args.no_figures else " and figures"))
    ok = table[table.method == "rls"].meets_paper.all()
    print("RLS meets the paper on every case" if ok else "RLS does NOT meet the paper on every case")
    return 0


# ------------------------------------------------------------------------------------------ main
def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="microgrip", description="Estimate a pinched sample's damping c and stiffness k.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("simulate", help="simulate the gripper and write a measurement CSV")
    s.add_argument("--case", type=int, choices=(1, 2, 3), help="paper sample (default 1)")
    s.add_argument("--c", type=_positive("--c"), help="sample damping, N s/m")
    s.add_argument("--k", type=_positive("--k"), help="sample stiffness, N/m")
    s.add_argument("--gripper", help="TOML file with [gripper] (and optionally [tissue])")
    s.add_argument("--controller", choices=("safe-grip", "open-loop"), default=None)
    s.add_argument("--input", choices=("none", "step", "sine", "multisine", "chirp", "prbs"), default="sine",
                   help="excitation: added to tau2 under the safe grip, or tau2 itself in open loop")
    s.add_argument("--amplitude", type=_positive("--amplitude"), help="excitation amplitude, N m")
    s.add_argument("--torque", help="CSV with t, tau2, tau4 to replay (open loop)")
    s.add_argument("--duration", type=_positive("--duration"), default=10.0, help="s (default 10)")
    s.add_argument("--rate", type=_positive("--rate"), default=10_000.0, help="Hz (default 10000)")
    s.add_argument("--snr-db", type=float, help="white noise on theta2, theta4 at this SNR, dB")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--engine", choices=("fast", "control"), default="fast")
    s.add_argument("--out", default="simulation.csv", help="output CSV (default simulation.csv)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_simulate)

    e = sub.add_parser("estimate", help="estimate c and k from a measurement CSV")
    e.add_argument("data", help="CSV with t, theta2, theta4, tau2, tau4 (+ optional rates/accelerations)")
    e.add_argument("--method", required=True, help="estimator name: rls, kf, ekf, ukf, static, ...")
    e.add_argument("--out", help="write t, c, k, c_std, k_std to this CSV")
    e.add_argument("--gripper", help="TOML file with the gripper constants the estimator assumes")
    e.add_argument("--lam", type=float, help="forgetting factor (rls)")
    e.add_argument("--p0", type=float, help="initial covariance scale (rls, kf)")
    e.add_argument("--q", type=float, help="process noise (kf)")
    e.add_argument("--r", type=float, help="measurement noise variance (kf)")
    e.add_argument("--sigma-theta", type=float, help="angle noise std, rad (ekf, ukf)")
    e.add_argument("--set", action="append", metavar="NAME=VALUE", help="any other estimator setting")
    e.set_defaults(func=_cmd_estimate)

    r = sub.add_parser("reproduce", help="the paper's experiment for its three samples")
    r.add_argument("--out", default="reproduce", help="output folder (default ./reproduce)")
    r.add_argument("--methods", default="rls,kf", help="comma-separated estimators (default rls,kf)")
    r.add_argument("--no-figures", action="store_true")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=_cmd_reproduce)

    b = sub.add_parser("bench", help="benchmark sweep (see microgrip bench --help)", add_help=False)
    b.add_argument("rest", nargs=argparse.REMAINDER)
    b.set_defaults(func=None)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "bench":
        from benchmarks.harness import bench_command

        return bench_command(argv[1:])
    try:
        args = _parser().parse_args(argv)
        if args.command == "simulate":
            args.controller_given = args.controller is not None
            args.controller = args.controller or "safe-grip"
        return args.func(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except (ParameterError, ValueError) as exc:  # our validation errors are ValueError subclasses
        print(f"microgrip: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("microgrip: interrupted; no output written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
