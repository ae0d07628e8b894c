"""``microgrip estimate``: estimate the sample's parameters from a measurement record.

The record is calibrated first (angle noise, torque hold: :func:`estimators.calibration.calibrate`),
every setting left out takes its calibrated default, and the answer comes with its standard
deviation, the record's Cramér-Rao bound and an identifiability verdict.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from ..errors import DivergedError, SettingError
from ._common import file_name, key_value

__all__ = ["add_parser", "run", "DEFAULT_METHOD", "IDENTIFIABLE_REL"]

#: The method used when ``--method`` is not given (see the README: why).
DEFAULT_METHOD = "oe"
#: A parameter whose 1-sigma bound exceeds this fraction of its value is "not identifiable".
IDENTIFIABLE_REL = 0.25
#: Samples from which ``estimate`` says on stderr how long it will be silent: 2e5 samples (20 s at
#: 10 kHz) took 27 s of CPU with oe (130 us per sample); with rls and its audit 420-600 us
LONG_RECORD = 200_000
_SHORTCUTS = {"lam": "lam", "p0": "p0", "q": "q", "r": "r", "sigma_theta": "sigma_theta"}


def add_parser(sub) -> None:
    e = sub.add_parser("estimate", help="estimate c and k from a measurement CSV")
    e.add_argument("data", help="CSV with t, theta2, theta4, tau2, tau4 (SI units)")
    e.add_argument("--method", default=None, help=f"estimator name (default {DEFAULT_METHOD}); see the README")
    e.add_argument("--out", type=file_name("--out"),
                   help="write t, each parameter, <p>_std, <p>_crlb to this CSV (+ a .json sidecar)")
    e.add_argument("--gripper", help="TOML file with the gripper constants the estimator assumes")
    e.add_argument("--derivatives", choices=("derive", "measured"), default="derive",
                   help="regression methods: derive rates from the angles (default) or use the record's "
                        "sensor columns theta*_dot, theta*_ddot")
    e.add_argument("--torque-hold", choices=("auto", "zoh", "linear", "cubic"), default="auto",
                   help="how the torques move between samples (default auto: inferred from the record)")
    e.add_argument("--sensor-offset", choices=("auto", "fit", "none"), default="auto",
                   help="constant offsets on the angle sensors' readings: fitted when the record shows them "
                        "(auto, default: a score test), always fitted, or none (the sensors' zero is known)")
    e.add_argument("--model", choices=("kelvin-voigt", "hunt-crossley", "zener"), default=None,
                   help="tissue model to estimate (default kelvin-voigt: c, k; hunt-crossley: k, b, n; zener: k_e, "
                        "k_m, c_m); methods that estimate other models: oe")
    e.add_argument("--preset", choices=("paper",), help="the paper's settings (lambda 0.99, P0 1e20 I, ...)")
    e.add_argument("--lam", help="forgetting factor (rls)")
    e.add_argument("--p0", help="initial covariance scale (rls, kf)")
    e.add_argument("--q", help="process noise (kf)")
    e.add_argument("--r", help="measurement noise variance, (N m)^2 (kf)")
    e.add_argument("--sigma-theta", help="angle noise std, rad (ekf, ukf, oe)")
    e.add_argument("--set", action="append", metavar="NAME=VALUE", help="any other estimator setting")
    e.add_argument("--detect-changes", action="store_true",
                   help="detect tissue changes (CUSUM on the prewhitened residuals, 1 false alarm per 1000 s): "
                        "re-open the estimate at each alarm; adds a 'change' column and lists the alarm times")
    e.add_argument("--quiet", action="store_true", help="only the result lines")
    e.set_defaults(func=run)


def _settings(args, method: str) -> dict:
    import estimators

    texts = {key: getattr(args, opt) for opt, key in _SHORTCUTS.items() if getattr(args, opt) is not None}
    for key, text in key_value("--set", args.set).items():
        if key in texts:
            raise SettingError(f"setting {key} is given twice (as an option and with --set)")
        texts[key] = text
    return estimators.convert_settings(method, texts)


def _fmt_pct(rel: float) -> str:
    return f"{100 * rel:.2g} %" if math.isfinite(rel) else "infinite"


_UNITS = {"c": "N s/m", "k": "N/m", "b": "N s/m^(n+1)", "n": "", "k_e": "N/m", "k_m": "N/m", "c_m": "N s/m"}


def verdicts(names, values, crlb, threshold: float = IDENTIFIABLE_REL) -> dict[str, float]:
    """Relative 1-sigma bound of each parameter that the record cannot determine (> threshold)."""
    out = {}
    for p, v, b in zip(names, values, crlb, strict=True):
        rel = abs(b / v) if (math.isfinite(b) and v != 0 and math.isfinite(v)) else math.inf
        if not rel <= threshold:
            out[p] = rel
    return out


def at_fit_bound(model: str, names, values, rel: float = 1e-3) -> dict[str, float]:
    """The parameters whose output-error fit ``values`` (SI) ends on the fit's bound
    (:data:`estimators.oe.LOG_BOUNDS`, far outside any tissue), with that bound: the record does
    not determine them, whatever the bound's curvature there says."""
    from estimators.oe import LOG_BOUNDS, MODEL_RANGE

    box = LOG_BOUNDS.get(model, {})
    out = {}
    for p, v in zip(names, values, strict=True):
        if p in box and p not in MODEL_RANGE and math.isfinite(v) and v > 0:
            for b in box[p]:
                if abs(math.log(v / b)) <= rel:
                    out[p] = b
    return out


def run(args) -> int:
    import estimators
    from estimators.calibration import MISFIT, SHARE, WHITENESS, calibrate, correlated_share
    from estimators.runner import check_settings
    from estimators.runner import run as run_estimator

    from .. import __version__
    from ..errors import NotIdentifiableError
    from ..params import GripperParams, load_toml
    from ..records import check_output, read_record, write_all

    method = DEFAULT_METHOD if args.method is None else args.method  # --method '' is a mistake, not the default
    estimators.get(method)  # an unknown method fails before any work
    settings = _settings(args, method)
    from ..tissue import MODELS

    # a method of one model (its param_names are that model's: rls c, k; hc-rls k, b, n) or of
    # any (a 'model' setting: oe, ekf, ukf)
    own = next((m for m, cls in MODELS.items() if cls.param_names == estimators.create(method).param_names),
               "kelvin-voigt")
    if args.model is not None:
        if "model" in settings:
            raise SettingError("the tissue model is given twice (--model and --set model=...)")
        if "model" in estimators.base._parameters(estimators.get(method)):
            settings.update(estimators.convert_settings(method, {"model": args.model}))
        elif args.model != own:
            label = {"kelvin-voigt": "Kelvin-Voigt", "hunt-crossley": "Hunt-Crossley", "zener": "Zener"}[own]
            raise SettingError(f"--model {args.model}: the method {method} estimates {label} "
                               f"{', '.join(MODELS[own].param_names)} only; use --method oe for the other tissue "
                               "models")
    model = settings.get("model", own)
    if args.preset == "paper":
        from benchmarks.reproduce import paper_estimator

        if settings:
            raise SettingError("--preset paper fixes every setting: drop the other estimator options")
        if method not in ("rls", "kf"):  # paper_estimator's others are the defaults: the preset would be ignored
            raise SettingError(f"--preset paper holds the paper's settings of rls and kf; the method {method} has "
                               "none (it would run with its defaults): drop --preset, or use --method rls or kf")
        est = paper_estimator(method)
    else:
        est = estimators.create(method, **settings)
    if args.derivatives == "measured" and not isinstance(est, estimators.base.RegressionEstimator):
        regression = ", ".join(n for n in estimators.available()
                               if issubclass(estimators.get(n), estimators.base.RegressionEstimator))
        raise SettingError(f"--derivatives measured: the method {method} fits the angles and uses no rates or "
                           f"accelerations; drop --derivatives, or choose a regression method ({regression})")
    inputs = [p for p in (args.data, args.gripper) if p]
    sidecar = None
    if args.out:
        check_output(args.out, inputs, "--out")
        sidecar = Path(args.out).with_suffix(".json")
        if sidecar == Path(args.out):
            sidecar = Path(str(args.out) + ".json")
        check_output(sidecar, inputs, "--out's sidecar")
    gripper = load_toml(args.gripper)[0] if args.gripper else GripperParams()
    check_settings(est, gripper)  # before the work
    record = read_record(args.data, gripper=gripper)
    if not args.quiet and record.n >= LONG_RECORD:  # nothing else is printed until the answer
        print(f"microgrip estimate: {record.n} samples ({record.t[-1] - record.t[0]:.4g} s): the calibration's "
              f"output-error fits and {method} take roughly 0.1-0.5 ms per sample on one core: "
              f"{record.n * 1e-4 / 60:.2g}-{record.n * 5e-4 / 60:.2g} min", file=sys.stderr, flush=True)
    cal = calibrate(record, gripper, hold=None if args.torque_hold == "auto" else args.torque_hold, model=model,
                    sensor_offset=args.sensor_offset)
    detector = None
    if args.detect_changes:
        from estimators.detect import Detector

        detector = Detector()
    hist = run_estimator(est, record, gripper, calibration=cal, derivatives=args.derivatives, detect=detector)
    names = est.param_names
    if len(hist) == 0:
        raise NotIdentifiableError(f"{method} produced no estimate from {args.data}: the record is too short")
    last = hist.iloc[-1]
    values = np.array([float(last[p]) for p in names])
    stds = np.array([float(last[f"{p}_std"]) for p in names])
    crlb = np.array([float(last.get(f"{p}_crlb", math.nan)) for p in names])
    est_cols = hist[list(names)].to_numpy()
    estimated = ~np.all(np.isnan(est_cols), axis=0)  # a parameter a method does not estimate is all-NaN
    if not estimated.any():  # not one number: an answer line without values (kf q=1e300, static window_s=1e300)
        raise NotIdentifiableError(f"{method} gave no estimate of {', '.join(names)} on {args.data} (NaN on every "
                                   "row): its settings or the record leave it nothing to estimate; nothing written "
                                   f"(the default method, {DEFAULT_METHOD}, is the robust reference)")
    if not np.all(np.isfinite(values[estimated])) or np.any(np.abs(values[estimated]) > 1e30):
        raise DivergedError(f"{method} diverged on {args.data}: its final estimate is not finite; nothing written "
                            "(the default method, oe, is the robust reference)")
    # relative to the record's own best estimate (the calibration's output-error fit, where the bound
    # is evaluated) when it is of this model: whether the record determines p is the record's
    # property, not the method's (a biased estimate would otherwise move the verdict)
    ref = values
    if cal.initial is not None and cal.model == model and len(cal.initial) == len(names):
        ref = np.asarray(cal.initial, float)
    unknown = verdicts([p for p, e in zip(names, estimated, strict=True) if e], ref[estimated], crlb[estimated])
    # a fit that ends on its bound (a dead sensor, a record without the tissue in it) has a finite
    # curvature there, but the record has not determined the value
    edge = {} if ref is values else at_fit_bound(model, [p for p, e in zip(names, estimated, strict=True) if e],
                                                 ref[estimated])
    for p in edge:
        unknown[p] = math.inf
    if unknown and len(unknown) == int(estimated.sum()):
        bounds = "; ".join(f"{p}: the fit ends on its bound {edge[p]:g}" if p in edge else
                           f"{p}: 1-sigma bound +-{_fmt_pct(r)}" for p, r in unknown.items())
        raise NotIdentifiableError(f"{args.data}: no parameter is identifiable from this record ({bounds}): "
                                   "it needs excitation that moves the jaws (a dither on tau2), more "
                                   "samples, and both angle channels live (a constant one is a dead sensor)")
    cols = ["t", *names, *(f"{p}_std" for p in names), *(f"{p}_crlb" for p in names),
            *(f"{p}_bias" for p in names), "change"]
    out = hist[[c for c in cols if c in hist.columns]]
    summary = {
        "microgrip": __version__, "record": str(args.data), "method": method, "settings": est.settings,
        "calibration": cal.to_dict(), "time_s": float(last.t),
        "estimate": {p: float(v) for p, v in zip(names, values, strict=True)},
        "std": {p: float(v) for p, v in zip(names, stds, strict=True)},
        "crlb": {p: float(v) for p, v in zip(names, crlb, strict=True)},
        "identifiable": {p: bool(e and p not in unknown) for p, e in zip(names, estimated, strict=True)},
        "floored_to_bound_rows": int(hist.attrs.get("floored", 0)),
        "floor_inflation": hist.attrs.get("floor_inflation"),
    }
    fit_ratio = hist.attrs.get("residual_over_noise_floor")
    if fit_ratio is not None:
        summary["residual_over_noise_floor"] = [float(r) for r in fit_ratio]
    share = correlated_share(record, cal)
    if share is not None:
        summary["residual_autocorrelation"] = list(share)
    bias = {p: float(last[f"{p}_bias"]) for p in names if f"{p}_bias" in hist.columns}
    if bias:  # a regression estimator's audit (estimators.audit): its bias is inside its std
        summary["bias"] = bias
    if detector is not None:
        summary["changes_s"] = list(hist.attrs.get("alarms_s", []))
    if args.out:  # both or neither
        write_all([(out, args.out), (summary, sidecar)], inputs=inputs, what="--out")
    if not args.quiet:
        s2, s4 = cal.sigma_theta
        print(f"calibration: angle noise {s2:.3g} rad (theta2), {s4:.3g} rad (theta4); torque hold {cal.hold}; "
              f"{cal.rate:.6g} Hz")
        for key in ("sigma_theta", "torque_hold"):
            if key in cal.how:
                print(f"  {key}: {cal.how[key]}")
        if cal.sensor_offset is not None:
            print(f"  sensor_offset: {cal.how['sensor_offset']}")
    # (with --detect-changes the record may hold several tissues, which one fit cannot explain)
    if fit_ratio is not None and max(fit_ratio) > MISFIT and detector is None:
        for j, name in enumerate(("theta2", "theta4")):
            if math.isinf(fit_ratio[j]):
                print(f"warning: {name} does not vary like a sensor's reading (no noise: constant or a polynomial "
                      "over the whole record): a dead or disconnected sensor?")
        print(f"warning: the {cal.model} fit leaves residuals {fit_ratio[0]:.3g} (theta2) and {fit_ratio[1]:.3g} "
              "(theta4) times the record's model-free noise floor: the record holds something the model does not "
              "explain (noise on the torque columns, other gripper constants: --gripper, another tissue model: "
              "--model, ranked by microgrip select; other units); the estimates and their bounds assume the model")
    white = cal.whiteness
    if (white is not None and detector is None
            and any(w > WHITENESS and sh > SHARE for w, sh in zip(white, share, strict=True))):
        print(f"warning: the {cal.model} fit's residuals are not white noise (autocorrelation {share[0]:.2f} on "
              f"theta2, {share[1]:.2f} on theta4, whiteness {white[0]:.3g}, {white[1]:.3g}; white noise: "
              f"{1 / math.sqrt(record.n):.2g} and 1): the model misses "
              "part of the record, most often the torque between samples (a continuous torque with content near "
              "the Nyquist frequency, which no hold rebuilds: sample faster, or hold the torque), else another "
              "tissue model (--model) or coloured sensor noise; the estimates and their bounds may be biased")
    inflation = hist.attrs.get("floor_inflation")
    if inflation is not None and max(inflation) > 1.05:
        print("  the residuals are correlated: every method's +- is at least the bound times the calibration "
              "fit's sandwich inflation (" + ", ".join(f"{p} {v:.2f}" for p, v in zip(names, inflation, strict=False))
              + "), what an estimator that assumes white noise can reach")
    parts = []
    for p, v, sd, b, e in zip(names, values, stds, crlb, estimated, strict=True):
        if not e:
            continue
        unit = _UNITS.get(p, "")
        bound = f", bound {b:.2g}" if math.isfinite(b) else ""
        parts.append(f"{p} = {v:.6g} +- {sd:.2g}{bound} {unit}".rstrip())
    print(f"{method}: " + "; ".join(parts) + f" (1 sigma, at t = {float(last.t):g} s)")
    for p, rel in unknown.items():
        if p in edge:
            print(f"{p} not identifiable from this record (its output-error fit ends on the fit's bound, "
                  f"{edge[p]:g} {_UNITS.get(p, '')}".rstrip() + ")")
        else:
            print(f"{p} not identifiable from this record (bound +-{_fmt_pct(rel)})")
    large = [p for p, sd in zip(names, stds, strict=True) if p in bias and abs(bias[p]) > 0.5 * sd]
    if large:
        print(f"{method} is biased on this record (measured on replicas of its output-error fit): "
              + "; ".join(f"{p} by {bias[p]:.2g} {_UNITS.get(p, '')}".rstrip() for p in large)
              + ". Included in its +-; --method oe is unbiased")
    if detector is not None:
        times = hist.attrs.get("alarms_s", [])
        print(f"changes detected at t = {', '.join(f'{x:.4g}' for x in times)} s" if times else "no change detected")
    if args.out:
        print(f"wrote {len(out)} rows to {args.out} and the summary to {sidecar}")
    return 0
