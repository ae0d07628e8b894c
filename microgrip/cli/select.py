"""``microgrip select``: rank tissue models by how well they explain a record (output-error fits)."""

from __future__ import annotations

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    from estimators.select import MODEL_NAMES

    s = sub.add_parser("select", help="rank tissue models (kelvin-voigt, hunt-crossley, zener) on a record")
    s.add_argument("data", help="CSV with t, theta2, theta4, tau2, tau4 (SI units)")
    s.add_argument("--models", default=",".join(MODEL_NAMES),
                   help=f"comma-separated candidates (default {','.join(MODEL_NAMES)})")
    s.add_argument("--out", help="write the ranking (model, n_params, loglik, aic, bic, weight, parameters) as CSV")
    s.add_argument("--gripper", help="TOML file with the gripper constants the fits assume")
    s.add_argument("--torque-hold", choices=("auto", "zoh", "linear", "cubic"), default="auto",
                   help="how the torques move between samples (default auto: inferred from the record)")
    s.set_defaults(func=run)


def run(args) -> int:
    import pandas as pd

    from estimators.calibration import calibrate
    from estimators.select import select_model

    from ..errors import SettingError
    from ..params import GripperParams, load_toml
    from ..records import check_output, read_record, write_csv
    from ..tissue import MODELS

    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    bad = [m for m in models if m not in MODELS]
    if bad or not models:
        raise SettingError(f"--models: unknown model(s) {', '.join(bad) or '(none given)'}; choose among "
                           f"{', '.join(MODELS)}")
    inputs = [p for p in (args.data, args.gripper) if p]
    if args.out:
        check_output(args.out, inputs, "--out")
    gripper = load_toml(args.gripper)[0] if args.gripper else GripperParams()
    record = read_record(args.data, gripper=gripper)
    cal = calibrate(record, gripper, hold=None if args.torque_hold == "auto" else args.torque_hold)
    if cal.sensor_offset is not None:  # the models compared on the angles the model means
        print(f"sensor_offset: {cal.how['sensor_offset']}")
        record = record.minus_offset(cal.sensor_offset)
    sel = select_model(record, gripper, models=models, hold=cal.hold, fit_offset=cal.sensor_offset is not None)
    table = sel.table
    if args.out:
        write_csv(table, args.out, inputs=inputs, what="--out")
    shown = table[["rank", "model", "n_params", "loglik", "aic", "bic", "weight"]]
    with pd.option_context("display.width", 160, "display.float_format", "{:.6g}".format):
        print(shown.to_string(index=False))
    for m, why in table.attrs.get("failures", {}).items():
        print(f"{m}: not fitted ({why})")
    best = table.iloc[0]
    print(f"best: {best.model} (weight {best.weight:.3g}; torque hold {cal.hold})")
    return 0
