"""``microgrip classify``: which library class is the sample, with its posterior probability."""

from __future__ import annotations

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    c = sub.add_parser("classify", help="recognise the sample among the classes of a tissue library (TOML)")
    c.add_argument("data", help="CSV with t, theta2, theta4, tau2, tau4 (SI units)")
    c.add_argument("--library", required=True, help="TOML tissue library ([tissue.<label>] tables; see the README)")
    c.add_argument("--out", help="write t, label, p_<class>... at each checkpoint as CSV")
    c.add_argument("--gripper", help="TOML file with the gripper constants the fits assume")
    c.add_argument("--torque-hold", choices=("auto", "zoh", "linear", "cubic"), default="auto",
                   help="how the torques move between samples (default auto: inferred from the record)")
    c.set_defaults(func=run)


def run(args) -> int:
    from estimators.calibration import calibrate
    from estimators.classify import NO_FIT, classify
    from estimators.library import load_library

    from ..errors import NotIdentifiableError
    from ..params import GripperParams, load_toml
    from ..records import check_output, read_record, write_csv

    inputs = [p for p in (args.data, args.library, args.gripper) if p]
    if args.out:
        check_output(args.out, inputs, "--out")
    library = load_library(args.library)
    gripper = load_toml(args.gripper)[0] if args.gripper else GripperParams()
    record = read_record(args.data, gripper=gripper)
    cal = calibrate(record, gripper, hold=None if args.torque_hold == "auto" else args.torque_hold)
    if cal.sensor_offset is not None:  # the classes compared on the angles the model means
        print(f"sensor_offset: {cal.how['sensor_offset']}")
        record = record.minus_offset(cal.sensor_offset)
    rec = classify(record, library, gripper, hold=cal.hold, fit_offset=cal.sensor_offset is not None)
    if rec.reason[-1] == NO_FIT:  # not an answer: nothing could be fitted, even to the whole record
        raise NotIdentifiableError(f"{args.data}: no class's model could be fitted to the record ({record.n} samples): "
                                   "record longer, with excitation that moves the jaws")
    table = rec.table()
    if args.out:
        write_csv(table, args.out, inputs=inputs, what="--out")
    for t, lab, why in zip(rec.t, rec.label, rec.reason, strict=True):
        print(f"t = {t:.4g} s: {lab} ({why})")
    label, p = rec.final
    print(f"label: {label} (p = {p:.2f})")
    return 0
