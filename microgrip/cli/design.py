"""``microgrip design`` (alias ``design-excitation``): the D-optimal dither for a prior guess of the sample.

Writes the torque record (open loop: ``t, tau2, tau4`` to replay with ``microgrip simulate
--torque``; safe grip: ``t, tau2_dither`` to add to the controller's tau2) and a JSON sidecar with
the design, and prints the predicted Cramér-Rao bound of each parameter beside the default
multisine's: as it is, scaled to the limits (not contact), at the same RMS torque, and at the
same limits (tones scaled, offset re-chosen, contact kept; see :mod:`microgrip.excitation`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from ..errors import SettingError
from ._common import finite, key_value, positive

__all__ = ["add_parser", "run"]

MODELS = ("kelvin-voigt", "hunt-crossley", "zener")


def add_parser(sub) -> None:
    d = sub.add_parser("design", aliases=["design-excitation"],
                       help="design the torque (or safe-grip dither) that minimises the tissue's Cramer-Rao bound")
    # --u-min -30e-6, --offset -3e-9: argparse takes only plain negative numbers as values by itself
    d._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
    d.add_argument("--c", type=positive("--c"), help="prior guess of the sample damping, N s/m (Kelvin-Voigt)")
    d.add_argument("--k", type=positive("--k"), help="prior guess of the sample stiffness, N/m (Kelvin-Voigt)")
    d.add_argument("--model", choices=MODELS, default="kelvin-voigt", help="tissue model (default kelvin-voigt)")
    d.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="prior guess of a model parameter, SI (hunt-crossley: k, b, n; zener: k_e, k_m, c_m)")
    d.add_argument("--tau-max", type=positive("--tau-max"), default=1e-8,
                   help="torque limit |tau2| <= T at every sample, offset included, N m (default 1e-8)")
    d.add_argument("--u-min", type=finite("--u-min"), default=-30e-6,
                   help="compression limit u >= U over the simulated response, m, < 0 (default -30e-6)")
    d.add_argument("--allow-tension", action="store_true",
                   help="let u go above 0 (pull the sample); by default the jaws keep squeezing it")
    d.add_argument("--theta-max", type=_angle,
                   help="largest jaw angle |theta|, rad (default tau_max / k2; 'inf' for none)")
    d.add_argument("--controller", choices=("open-loop", "safe-grip"), default="open-loop",
                   help="open-loop torques (default) or a dither added to the safe grip's tau2")
    d.add_argument("--th4-ref", type=finite("--th4-ref"), help="safe grip set-point of jaw 4, rad (default -5e-6)")
    d.add_argument("--offset", type=finite("--offset"), help="open loop: impose this static torque, N m "
                                                             "(default: chosen by the design)")
    d.add_argument("--sigma-theta", help="angle noise std, rad: one value or THETA2,THETA4 (default: 1 %% of each "
                                         "angle's RMS under the default multisine, i.e. its 40 dB record)")
    d.add_argument("--duration", type=positive("--duration"), required=True, help="record length, s")
    d.add_argument("--rate", type=positive("--rate"), default=10_000.0, help="sample rate, Hz (default 10000)")
    d.add_argument("--max-tones", type=int, default=6, help="most tones of the multisine (default 6)")
    d.add_argument("--criterion", choices=("d", "a"), default="d",
                   help="maximise det of the Fisher information (d, default: the smallest confidence region) or "
                        "minimise the sum of the squared relative bounds (a: no parameter left behind)")
    d.add_argument("--gripper", help="TOML file with [gripper] constants")
    d.add_argument("--out", default="torque.csv", help="output CSV (default torque.csv; the design goes to a .json "
                                                        "beside it)")
    d.set_defaults(func=run)


def _angle(text: str) -> float:
    """--theta-max: a positive angle in rad, or inf."""
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--theta-max must be a number of rad or inf, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"--theta-max must be > 0 rad (or inf), got {text!r}")
    return v


def _tissue(args):
    from ..tissue import tissue_model

    given = key_value("--param", args.param)
    if args.model == "kelvin-voigt":
        for name, v in (("c", args.c), ("k", args.k)):
            if v is not None:
                if name in given:
                    raise SettingError(f"--{name} and --param {name}=... both given; give one")
                given[name] = v
        if "c" not in given or "k" not in given:
            raise SettingError("give the prior guess --c C --k K (N s/m, N/m) of the Kelvin-Voigt sample")
    elif args.c is not None or args.k is not None:
        raise SettingError(f"--c/--k are the Kelvin-Voigt parameters; for --model {args.model} give every parameter "
                           "with --param NAME=VALUE")
    values = {}
    for name, v in given.items():
        try:
            values[name] = float(v)
        except ValueError:
            raise SettingError(f"--param {name} must be a number, got {v!r}") from None
        if not math.isfinite(values[name]):
            raise SettingError(f"--param {name} must be finite, got {v!r}")
    return tissue_model(args.model, **values)


def _sigma(text):
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise SettingError(f"--sigma-theta must be one number or two (THETA2,THETA4), rad; got {text!r}") from None
    if len(vals) not in (1, 2) or not all(math.isfinite(v) and v > 0 for v in vals):
        raise SettingError(f"--sigma-theta must be one or two positive numbers, rad; got {text!r}")
    return vals[0] if len(vals) == 1 else tuple(vals)


def _fmt(v: float) -> str:
    return "inf" if not math.isfinite(v) else f"{v:.3g}"


def run(args) -> int:
    from .. import excitation as ex
    from ..controller import SafeGrip
    from ..params import GripperParams, load_toml
    from ..records import check_output, write_all

    inputs = [args.gripper] if args.gripper else []
    out = check_output(args.out, inputs, "--out")
    side = out.with_suffix(".json") if out.suffix.lower() != ".json" else out.with_name(out.name + ".design.json")
    check_output(side, inputs, "the JSON sidecar")
    gripper = load_toml(args.gripper)[0] if args.gripper else None
    g = gripper or GripperParams()
    tissue = _tissue(args)
    if args.u_min >= 0:
        raise SettingError(f"--u-min is a compression limit and must be < 0 m, got {args.u_min:g}")
    limits = ex.Limits(tau_max=args.tau_max, u_min=args.u_min, keep_contact=not args.allow_tension,
                       theta_max=args.theta_max)
    if args.max_tones < 1 or args.max_tones > 40:
        raise SettingError(f"--max-tones must be in 1..40, got {args.max_tones}")
    controller = "open-loop"
    if args.controller == "safe-grip":
        controller = SafeGrip() if args.th4_ref is None else SafeGrip(th4_ref=args.th4_ref)
    elif args.th4_ref is not None:
        raise SettingError("--th4-ref is the safe grip's set-point: add --controller safe-grip")
    design = ex.design_excitation(tissue, duration=args.duration, rate=args.rate, limits=limits,
                                  controller=controller, sigma_theta=_sigma(args.sigma_theta), gripper=gripper,
                                  offset=args.offset, max_tones=args.max_tones, criterion=args.criterion)
    write_all([(design.table(), out), (design.to_dict(g), side)], inputs=inputs, what="--out")  # all or nothing

    tones = ", ".join(f"{f:.4g} Hz ({a:.3g} N m)" for f, a in zip(design.frequencies, design.amplitudes, strict=True))
    a = design.achieved
    head = "torque" if design.controller == "open-loop" else "safe-grip dither"
    print(f"designed {head}: {len(design.frequencies)} tone(s) {tones}"
          + (f", offset {design.offset:.3g} N m" if design.controller == "open-loop" else "")
          + f"; simulated max |tau2| {_fmt(a['max_abs_tau2_Nm'])} N m, u in [{_fmt(a['min_u_m'])}, "
            f"{_fmt(a['max_u_m'])}] m, max |theta| {_fmt(a['max_abs_theta_rad'])} rad")
    parts = []
    for name, v, d0 in zip(design.param_names, design.crlb, design.crlb_default, strict=True):
        parts.append(f"{name} {_fmt(v)} (default multisine {_fmt(d0)}, ratio {_fmt(v / d0)})")
    print("predicted 1-sigma bound: " + ", ".join(parts))
    parts = [f"{name} ratio {_fmt(v / d1)} ({_fmt(d1)})"
             for name, v, d1 in zip(design.param_names, design.crlb, design.crlb_default_scaled, strict=True)]
    print(f"against the default multisine scaled x{design.default_scale:.3g} to the torque and compression limits: "
          + ", ".join(parts))
    parts = [f"{name} ratio {_fmt(v / d1)} ({_fmt(d1)})"
             for name, v, d1 in zip(design.param_names, design.crlb, design.crlb_default_rms, strict=True)]
    ok = "within" if design.achieved_default_rms["within_limits"] else "outside"
    print(f"against the default multisine scaled x{design.default_rms_scale:.3g} to the same RMS torque "
          f"{design.rms_torque:.3g} N m (its response {ok} the limits): " + ", ".join(parts))
    if design.crlb_default_same_limits is not None:
        parts = [f"{name} ratio {_fmt(v / d1)} ({_fmt(d1)})"
                 for name, v, d1 in zip(design.param_names, design.crlb, design.crlb_default_same_limits, strict=True)]
        how = (f"its tones scaled x{design.default_same_limits_scale:.3g} and its offset re-chosen "
               f"({design.default_same_limits_offset:.3g} N m)" if design.controller == "open-loop" else
               f"its dither scaled x{design.default_same_limits_scale:.3g}")
        contact = "contact kept" if limits.keep_contact or tissue.model == "hunt-crossley" else "tension allowed"
        print(f"against the default multisine at the same limits ({how}, {contact}): " + ", ".join(parts))
    sig = design.sigma_theta
    how = "given" if args.sigma_theta else "40 dB re each angle's RMS under the default multisine"
    print(f"angle noise sigma_theta = {sig[0]:.3g}, {sig[1]:.3g} rad ({how}); the bounds scale with it, the ratios "
          "do not")
    n = len(design.t)
    if design.controller == "open-loop":
        what = (f"replay: microgrip simulate --torque {out} --duration {args.duration:g} --rate {args.rate:g}"
                + (f" --c {tissue.c:g} --k {tissue.k:g}" if tissue.model == "kelvin-voigt" else ""))
    else:
        th4 = controller.th4_ref
        what = (f"use: add it to tau2 under the safe grip, in Python SafeGrip(th4_ref={th4:g}, tau_max="
                f"{limits.tau_max:g}, u_min={limits.u_min:g}, excitation=microgrip.excitation.load_dither("
                f"{str(out)!r})); microgrip simulate takes no dither file")
    print(f"wrote {n} samples to {out} (design in {Path(side).name}); {what}")
    return 0
