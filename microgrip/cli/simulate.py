"""``microgrip simulate``: simulate the gripper and write a measurement record (CSV)."""

from __future__ import annotations

import argparse

import numpy as np

from ..errors import InputError, SettingError
from ._common import key_value, nonneg_int, positive, progress, snr_db

__all__ = ["add_parser", "run"]

INPUTS = ("none", "step", "sine", "multisine", "chirp", "prbs")
MODELS = ("kelvin-voigt", "hunt-crossley", "zener")


def add_parser(sub) -> None:
    s = sub.add_parser("simulate", help="simulate the gripper and write a measurement CSV")
    s.add_argument("--case", type=int, choices=(1, 2, 3), help="paper sample (default 1)")
    s.add_argument("--c", type=positive("--c"), help="sample damping, N s/m")
    s.add_argument("--k", type=positive("--k"), help="sample stiffness, N/m")
    s.add_argument("--model", choices=MODELS, default=None,
                   help="tissue model (default kelvin-voigt); its parameters by --param")
    s.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="a tissue parameter (SI), repeatable: kelvin-voigt c, k; hunt-crossley k, b, n; "
                        "zener k_e, k_m, c_m")
    s.add_argument("--gripper", help="TOML file with [gripper] (and optionally [tissue])")
    s.add_argument("--controller", choices=("safe-grip", "open-loop", "adaptive-grip"), default=None,
                   help="safe-grip position control (default), open-loop torques, or the estimate-aware safe grip "
                        "(adaptive-grip: needs --force-max; a digital controller at --rate)")
    s.add_argument("--force-max", type=positive("--force-max"), metavar="F",
                   help="adaptive-grip: the largest |force| on the sample, N (e.g. 1.5e-9)")
    s.add_argument("--input", choices=INPUTS, default=None,
                   help="excitation: added to tau2 under the safe grip (default sine), or tau2 itself in open loop "
                        "(default sine); the adaptive grip's dither (default multisine, or sine, or none)")
    s.add_argument("--amplitude", type=positive("--amplitude"), help="excitation amplitude, N m")
    s.add_argument("--torque", help="CSV with t, tau2, tau4 to replay (open loop)")
    s.add_argument("--hold", choices=("zoh", "linear", "cubic"), default=None,
                   help="between samples: the --torque replay's hold (default linear); with the safe grip, "
                        "zoh makes it a digital controller at --rate that holds tau2 and reads the noisy angles")
    s.add_argument("--duration", type=positive("--duration"), default=10.0, help="s (default 10)")
    s.add_argument("--rate", type=positive("--rate"), default=10_000.0, help="Hz (default 10000)")
    s.add_argument("--snr-db", type=snr_db("--snr-db"),
                   help="white noise on theta2, theta4 at this SNR (dB re each RMS; inf for none)")
    s.add_argument("--rate-sensor", action="store_true",
                   help="also write theta*_dot, theta*_ddot as measured by an ideal sensor (the paper's setting)")
    s.add_argument("--seed", type=nonneg_int("--seed"), default=0, help="noise and excitation seed (default 0)")
    s.add_argument("--engine", choices=("fast", "control"), default="fast")
    s.add_argument("--out", default="simulation.csv", help="output CSV (default simulation.csv)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run)


def _tissue(args):
    from ..params import Tissue, load_toml, paper_case

    gripper, tissue = (None, None)
    if args.gripper:
        gripper, tissue = load_toml(args.gripper)
    if args.model is not None or args.param:
        return gripper, _model_tissue(args)
    if args.c is not None or args.k is not None:
        if args.c is None or args.k is None:
            raise SettingError("give both --c and --k (N s/m and N/m), or --case")
        if args.case is not None:
            raise SettingError("give either --case or --c and --k, not both")
        tissue = Tissue(args.c, args.k)
    elif args.case is not None or tissue is None:
        tissue = paper_case(args.case or 1)
    return gripper, tissue


def _model_tissue(args):
    """The sample of ``--model`` and its ``--param NAME=VALUE`` (each checked, one line if wrong)."""
    from ..tissue import model_class

    cls = model_class(args.model or "kelvin-voigt")
    names = ", ".join(f"{n} ({u})" if u else n for n, u in zip(cls.param_names, cls.param_units, strict=True))
    if args.c is not None or args.k is not None or args.case is not None:
        given = "--case" if args.case is not None else "--c/--k"
        raise SettingError(f"give either {given} or --model/--param, not both (the {cls.model} model takes "
                           f"--param {' '.join(f'{n}=...' for n in cls.param_names)})")
    params = key_value("--param", args.param)
    unknown = [k for k in params if k not in cls.param_names]
    if unknown:
        raise SettingError(f"--param {unknown[0]}: the {cls.model} model has no such parameter; its parameters: "
                           f"{names}")
    missing = [n for n in cls.param_names if n not in params]
    if missing:
        raise SettingError(f"--model {cls.model} needs --param {' '.join(f'{n}=VALUE' for n in missing)} "
                           f"(its parameters: {names})")
    try:
        values = {name: positive(f"--param {name}")(text) for name, text in params.items()}
    except argparse.ArgumentTypeError as exc:
        raise SettingError(str(exc)) from None
    try:
        return cls(**values)
    except SettingError as exc:
        raise SettingError(f"--param: {exc}") from None


def _describe(tissue) -> str:
    if tissue.model == "kelvin-voigt":
        return f"c = {tissue.c:g} N s/m, k = {tissue.k:g} N/m"
    units = dict(zip(tissue.param_names, tissue.param_units, strict=True))
    return f"{tissue.model} tissue (" + ", ".join(f"{n} = {v:g}{' ' + units[n] if units[n] else ''}"
                                                 for n, v in tissue.as_params().items()) + ")"


def _excitation(kind: str, amplitude: float, duration: float, seed: int, offset: float = 0.0):
    from .. import signals as s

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
    raise SettingError(f"unknown input {kind!r}; choose one of {', '.join(INPUTS)}")


def _check_sampling(args, gripper) -> None:
    """What estimate would refuse is refused before the work: too few samples, a rate below the
    jaws' Nyquist rate (the one check: :func:`microgrip.records.check_sampling`), too many samples."""
    from ..records import MAX_SAMPLES, check_sampling, n_samples

    check_sampling(n_samples(args.duration, args.rate), args.rate, gripper,
                   where=f"simulate: --duration {args.duration:g} s at --rate {args.rate:g} Hz",
                   error=SettingError, fix_n=": change --duration or --rate", fix_rate=": raise --rate",
                   max_n=MAX_SAMPLES)


def _adaptive(args, g):
    """The :class:`~microgrip.adaptive.AdaptiveGrip` of the options (each wrong one a one-line SettingError)."""
    from ..adaptive import AdaptiveGrip
    from ..records import torque_limit
    from ..signals import Multisine, Sine

    if args.force_max is None:
        raise SettingError("--controller adaptive-grip needs --force-max F (N, > 0): the force the sample may feel")
    top = torque_limit(g) / g.l  # the force whose moment at a jaw tip bends a jaw by 1 rad
    if args.force_max > top:
        raise SettingError(f"--force-max {args.force_max:g} N is beyond any force this gripper exerts (a jaw bent "
                           f"by 1 rad presses with {top:.3g} N): give the limit in N, e.g. 1.5e-9")
    if args.torque:
        raise SettingError("--torque replays recorded torques in open loop; drop --controller adaptive-grip")
    if args.hold not in (None, "zoh"):
        raise SettingError(f"--hold {args.hold}: the adaptive grip is digital and holds its torque (--hold zoh)")
    args.input = args.input or "multisine"
    if args.input not in ("sine", "multisine", "none"):
        raise SettingError(f"--input {args.input}: the adaptive grip predicts its dither's force from tones: use "
                           "--input multisine (default), sine or none")
    if args.input == "none":
        dither = Sine(0.0, 20.0)
    elif args.input == "sine":
        dither = Sine(1e-11 if args.amplitude is None else args.amplitude, 20.0)
    else:
        dither = Multisine(2e-11 if args.amplitude is None else args.amplitude, 2.0, 200.0, 8)
    return AdaptiveGrip(force_max=args.force_max, dither=dither)


def run(args) -> int:
    from ..controller import OpenLoop, SafeGrip
    from ..measure import Noise
    from ..params import GripperParams
    from ..records import (
        MIN_SAMPLES,
        check_output,
        check_signals,
        read_torques,
        record_from_frame,
        torque_limit,
        write_csv,
    )
    from ..signals import Replay, Zero
    from ..simulate import simulate
    from ..validation import number

    gripper, tissue = _tissue(args)
    g = gripper if gripper is not None else GripperParams()
    warning = None
    inputs = [p for p in (args.torque, args.gripper) if p]
    check_output(args.out, inputs, "--out")  # fail before the work, not after
    _check_sampling(args, g)
    if args.amplitude is not None:
        number("--amplitude", args.amplitude, positive=True, hi=torque_limit(g), unit="N m")
    if args.hold is not None and not args.torque and args.controller == "open-loop":
        raise SettingError("--hold applies to a --torque replay, or to the safe grip (--hold zoh: a digital "
                           "controller)")
    if args.input == "none" and args.amplitude is not None:
        raise SettingError("--amplitude sets the excitation's size, and --input none has none: drop one of them")
    if args.force_max is not None and args.controller != "adaptive-grip":
        raise SettingError("--force-max sets the adaptive grip's force limit: add --controller adaptive-grip")
    if args.controller == "adaptive-grip":
        ctrl = _adaptive(args, g)
    elif args.torque:
        if args.controller == "safe-grip":
            raise SettingError("--torque replays recorded torques in open loop; drop --controller safe-grip")
        shaped = [o for o, v in (("--input", args.input), ("--amplitude", args.amplitude)) if v is not None]
        if shaped:
            raise SettingError(f"--torque replays the file's torques as they are: drop {' and '.join(shaped)} (they "
                               "shape a generated excitation)")
        rec = read_torques(args.torque, gripper=g)
        if rec.t[0] > 0.0 or rec.t[-1] < args.duration:
            raise SettingError(f"--torque {args.torque} covers t = {rec.t[0]:g}..{rec.t[-1]:g} s, not the simulated "
                               f"0..{args.duration:g} s: shorten --duration or extend the file")
        inside = int(np.count_nonzero(rec.t <= args.duration))
        if inside < MIN_SAMPLES and rec.t[-1] >= 100 * args.duration:  # a replay of a fraction of one step
            warning = (f"warning: only {inside} sample(s) of --torque {args.torque} lie within the simulated "
                       f"0..{args.duration:g} s (it runs to t = {rec.t[-1]:g} s): the simulation replays a sliver of "
                       "it; if its t is in milliseconds, divide it by 1e3 (t must be in seconds)")
        hold = args.hold or "linear"
        ctrl = OpenLoop(Replay(tuple(rec.t), tuple(rec.tau[:, 0]), hold=hold),
                        Replay(tuple(rec.t), tuple(rec.tau[:, 1]), hold=hold))
    elif args.controller == "open-loop":
        args.input = args.input or "sine"
        amp = 5e-11 if args.amplitude is None else args.amplitude
        exc = Zero() if args.input == "none" else _excitation(args.input, amp, args.duration, args.seed, offset=-1e-10)
        ctrl = OpenLoop(exc, Zero())
    else:
        args.input = args.input or "sine"
        amp = 1e-11 if args.amplitude is None else args.amplitude
        exc = Zero() if args.input == "none" else _excitation(args.input, amp, args.duration, args.seed)
        if args.hold not in (None, "zoh"):
            raise SettingError(f"--hold {args.hold}: a digital safe grip holds its torque until the next sample "
                               "(--hold zoh); a linear or cubic hold would need the next sample's torque")
        ctrl = SafeGrip(excitation=exc, discrete=args.hold == "zoh")
    noise = None if args.snr_db is None else Noise.angles(args.snr_db, seed=args.seed)
    df = simulate(tissue, ctrl, gripper=gripper, duration=args.duration, rate=args.rate, engine=args.engine,
                  noise=noise, rate_sensor=args.rate_sensor, progress=progress(args))
    # the record must pass the boundary estimate reads through: refuse it here, not there
    where = f"simulate: the simulated record ({_describe(tissue)})"
    check_signals(df[["theta2", "theta4"]].to_numpy(), df[["tau2", "tau4"]].to_numpy(), g, where=where,
                  error=SettingError, advice=": lower the torques (--amplitude, --torque) or stiffen the sample")
    try:
        record_from_frame(df, gripper=g, source=where)
    except InputError as exc:
        raise SettingError(str(exc)) from None
    write_csv(df, args.out, inputs=inputs, what="--out")
    print(f"wrote {len(df)} samples ({args.duration:g} s at {args.rate:g} Hz, engine {args.engine}) "
          f"of {_describe(tissue)} to {args.out}")
    if warning:
        print(warning)
    grip = df.attrs.get("grip")
    if grip and "force_ratio" in grip:
        print(f"adaptive grip: {grip['status']}: {grip['reason']}; peak |force| = {grip['force_ratio']:.3f} "
              f"--force-max (held {-grip['force_ref']:.3g} N)")
    elif grip:
        print(f"safe grip: {grip['status']}: {grip['reason']}")
    return 0
