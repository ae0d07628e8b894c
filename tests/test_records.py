"""The record boundary: what is accepted, what is refused (with what message), and atomic outputs."""

import os

import numpy as np
import pandas as pd
import pytest

from microgrip.errors import InputError, SettingError
from microgrip.params import GripperParams
from microgrip.records import (
    TIME_JITTER,
    angle_limit,
    check_output,
    min_rate,
    output_folder,
    read_record,
    read_torques,
    record_from_frame,
    torque_limit,
    write_csv,
    write_json,
)


def frame(n=400, rate=10_000.0, **cols):
    t = np.arange(n) / rate
    df = pd.DataFrame({"t": t, "theta2": 1e-5 * np.sin(300 * t), "theta4": -1e-7 * np.sin(300 * t),
                       "tau2": 1e-10 * np.cos(300 * t), "tau4": 0.0 * t})
    for k, v in cols.items():
        df[k] = v
    return df


def test_a_good_record_is_frozen_and_keeps_truth_apart():
    df = frame(c_true=3e-5, theta2_true=0.0)
    rec = record_from_frame(df, source="x")
    assert rec.n == 400 and rec.dt == pytest.approx(1e-4) and rec.rate == pytest.approx(1e4)
    assert set(rec.truth) == {"c", "theta2"} and not rec.has_derivatives
    with pytest.raises(ValueError):
        rec.theta[0, 0] = 1.0  # read-only
    with pytest.raises(AttributeError):
        rec.dt = 2.0
    back = rec.to_frame()
    np.testing.assert_array_equal(back.theta2, df.theta2)
    assert "c_true" in back.columns
    w = rec.window(10, 50)
    assert w.n == 40 and w.t[0] == rec.t[10]


def test_rounded_time_stamps_are_accepted_and_regularised():
    df = frame()
    df["t"] = np.round(df["t"] + 3e-6 * np.sin(np.arange(len(df))), 6)  # jitter ~ 0.03 step
    rec = record_from_frame(df)
    np.testing.assert_allclose(np.diff(rec.t), rec.dt, rtol=1e-9)


@pytest.mark.parametrize("change, needle", [
    (lambda d: d.drop(columns="tau2"), "missing column(s) tau2"),
    (lambda d: d.assign(theta2=d.theta2.where(d.index != 17, np.nan)), "theta2 holds 1 NaN"),
    (lambda d: d.assign(theta4=d.theta4.where(d.index != 3, np.inf)), "theta4"),
    (lambda d: d.assign(t=d.t.where(d.index != 10, d.t[9])), "increase strictly"),
    (lambda d: d.drop(index=[100, 101]).reset_index(drop=True), "has a gap: t jumps from"),
    (lambda d: d.drop(index=[100, 101]).reset_index(drop=True), "3 steps of 0.0001 s: about 2 sample(s) missing"),
    (lambda d: d.assign(t=d.t + 3e-5 * np.sin(np.arange(len(d)) ** 2)), "not uniformly sampled"),  # jitter: not a gap
    (lambda d: d.assign(t=np.where(d.index < 200, d.index * 1e-4, 0.02 + (d.index - 200) * 1.2e-4)),
     "(jitter, or a change of rate, above 0.1 step)"),
    (lambda d: d.assign(t=d.t * 1000), "divide it by 1e+03"),  # milliseconds
    (lambda d: d.assign(t=d.t * 1e6), "at least"),
    (lambda d: d.assign(theta2=d.theta2 * 1e6), "rad"),  # microradians
    (lambda d: d.assign(tau2=d.tau2 * 1e10), "N m"),
    (lambda d: d.iloc[:5], "at least 10"),
    (lambda d: d.assign(theta2=d.theta2.astype(str).where(d.index != 4, "abc")), "'abc' is not a number"),
])
def test_bad_records_get_one_clear_line(change, needle):
    with pytest.raises(InputError, match=None) as exc:
        record_from_frame(change(frame()))
    msg = str(exc.value)
    assert needle in msg, msg
    assert "\n" not in msg


def test_limits_follow_the_gripper():
    g = GripperParams()
    assert angle_limit(g) == pytest.approx(0.1, rel=0.01)
    assert torque_limit(g) == pytest.approx(3e-7)
    assert 1.5e3 < min_rate(g) < 1.6e3  # twice the 780 Hz jaw resonance


@pytest.mark.parametrize("content, needle", [
    (b"", "empty"), (b"t,theta2,theta4,tau2,tau4\n", "no data rows"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "not a text file"), (b"t,theta2\n\xff\xfe,1\n", "UTF-8"),
    (b'a,b\n1,"2\n', "not a readable CSV"),
])
def test_unreadable_files(tmp_path, content, needle):
    p = tmp_path / "x.csv"
    p.write_bytes(content)
    with pytest.raises(InputError, match=needle):
        read_record(p)


def test_delimiters_and_bom(tmp_path):
    df = frame()
    for sep in (";", "\t"):
        p = tmp_path / "semi.csv"
        df.to_csv(p, sep=sep, index=False)
        assert read_record(p).n == len(df)
    p = tmp_path / "bom.csv"
    p.write_bytes(b"\xef\xbb\xbf" + df.to_csv(index=False).encode())
    assert read_record(p).n == len(df)


def test_folders_and_missing_files(tmp_path):
    with pytest.raises(InputError, match="is a folder"):
        read_record(tmp_path)
    with pytest.raises(InputError, match="no such file"):
        read_record(tmp_path / "nope.csv")


def test_torque_files(tmp_path):
    p = tmp_path / "tq.csv"
    pd.DataFrame({"t": [0.0, 0.5, 1.0], "tau2": [0.0, 1e-10, 0.0], "tau4": 0.0}).to_csv(p, index=False)
    tq = read_torques(p)
    assert tq.tau.shape == (3, 2) and not tq.tau.flags.writeable
    pd.DataFrame({"t": [0.0, 1.0, 1.0], "tau2": 0.0, "tau4": 0.0}).to_csv(p, index=False)
    with pytest.raises(InputError, match="increase strictly"):
        read_torques(p)
    pd.DataFrame({"t": [0.0, 1.0], "tau2": [0.0, 5.0], "tau4": 0.0}).to_csv(p, index=False)
    with pytest.raises(InputError, match="N m"):
        read_torques(p)
    pd.DataFrame({"t": [0.0, 1.0], "tau2": 0.0}).to_csv(p, index=False)
    with pytest.raises(InputError, match="tau4"):
        read_torques(p)


def test_outputs_are_atomic_and_never_overwrite_inputs(tmp_path):
    src = tmp_path / "in.csv"
    frame().to_csv(src, index=False)
    before = src.read_bytes()
    with pytest.raises(SettingError, match="also an input"):
        write_csv(frame(), src, inputs=[src])
    with pytest.raises(SettingError, match="also an input"):
        write_csv(frame(), tmp_path / "." / "in.csv", inputs=[str(src)])
    assert src.read_bytes() == before
    with pytest.raises(SettingError, match="is a folder"):
        write_csv(frame(), tmp_path)
    with pytest.raises(SettingError, match="is a file, not a folder"):
        write_csv(frame(), src / "out.csv")
    with pytest.raises(SettingError, match="does not exist"):
        write_csv(frame(), tmp_path / "missing" / "out.csv")
    out = write_csv(frame(), tmp_path / "out.csv")
    assert pd.read_csv(out).shape == (400, 5)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    j = write_json({"a": np.float64(1.5), "b": np.nan, "c": np.arange(2)}, tmp_path / "o.json")
    assert j.read_text().split() == ["{", '"a":', "1.5,", '"b":', "null,", '"c":', "[", "0,", "1", "]", "}"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
def test_unwritable_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(SettingError, match="not writable"):
            check_output(ro / "x.csv")
    finally:
        ro.chmod(0o700)


def test_output_folder(tmp_path):
    assert output_folder(tmp_path / "a" / "b").is_dir()
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(SettingError, match="is a file"):
        output_folder(f)
    with pytest.raises(SettingError, match="is a file"):
        output_folder(f / "sub")


def test_jitter_tolerance_is_stated():
    assert 0 < TIME_JITTER < 0.5


@pytest.mark.parametrize("change, needle", [
    (lambda d: d.set_axis(pd.MultiIndex.from_tuples([(c, "x") for c in d.columns]), axis=1), "MultiIndex"),
    (lambda d: d.set_index("t"), "reset_index"),
    (lambda d: d.rename(columns={"t": "t (s)", "theta2": "Theta2 [rad]"}), "no units in the name"),
    (lambda d: d.assign(tau4=None), "empty field"),  # a missing cell is not the text 'nan'
    (lambda d: d.assign(tau4=d.tau4.astype(object).where(d.index != 7, pd.NA)), "row 8: '' is not a number"),
])
def test_odd_frames_get_a_hint(change, needle):
    with pytest.raises(InputError) as exc:
        record_from_frame(change(frame()))
    msg = str(exc.value)
    assert needle in msg, msg
    assert "'nan' is not a number" not in msg
    assert "\n" not in msg


@pytest.mark.parametrize("make, needle", [
    (lambda text: "sep=,\n" + text, "Excel's delimiter hint"),
    (lambda text: text + text, "second header line"),
])
def test_odd_csv_files_get_a_hint(tmp_path, make, needle):
    path = tmp_path / "r.csv"
    path.write_text(make(frame().to_csv(index=False)))
    with pytest.raises(InputError, match=needle):
        read_record(path)


@pytest.mark.parametrize("field, value", [("k2", 1e300), ("I4", 1e-300)])
def test_a_gripper_no_sensor_can_sample_is_refused(field, value):
    from microgrip.params import MAX_RESONANCE_HZ
    from microgrip.records import MAX_RATE

    assert MAX_RESONANCE_HZ == MAX_RATE / 2  # a record samples at least twice the jaws' resonance
    with pytest.raises(SettingError, match=r"resonates at .* Hz.*check k\d and I\d"):
        GripperParams(**{field: value})


def test_time_stamps_rounded_to_repeats_are_not_called_duplicate_rows(tmp_path):
    # 10 kHz written with 3 decimals: every stamp repeats ten times, with different readings; the
    # fix is more digits, never "drop duplicate rows" (which would throw the samples away)
    df = frame()
    p = tmp_path / "ms_digits.csv"
    df.assign(t=df.t.map(lambda v: f"{v:.3f}")).to_csv(p, index=False)
    with pytest.raises(InputError, match="too few digits") as exc:
        read_record(p)
    assert "drop duplicate" not in str(exc.value) and "do not drop" in str(exc.value)
    # a truly duplicated row keeps its advice; a constant t says so
    with pytest.raises(InputError, match="drop duplicate rows"):
        record_from_frame(df.iloc[[*range(100), 99, *range(100, len(df))]])
    with pytest.raises(InputError, match="every row"):
        record_from_frame(df.assign(t=1.0))


def test_a_record_at_the_highest_rate_reads_back():
    from microgrip.records import MAX_RATE

    rec = record_from_frame(frame(n=1001, rate=MAX_RATE))  # its stamps give 1/dt a few ulp above MAX_RATE
    assert rec.rate == pytest.approx(MAX_RATE)
    with pytest.raises(InputError, match="beyond any gripper sensor"):
        record_from_frame(frame(n=1001, rate=1.001 * MAX_RATE))


def test_a_record_built_by_hand_is_checked():
    from microgrip.records import Record

    rec = record_from_frame(frame())
    t, th, tau = rec.t, rec.theta, rec.tau
    for args, needle in (((t, th[:10], tau, rec.dt), r"theta must have shape \(400, 2\), got \(10, 2\)"),
                         ((t, th[:, 0], tau, rec.dt), "theta must have shape"),
                         ((t, th, tau * np.nan, rec.dt), "tau holds NaN"),
                         ((["a"] * 400, th, tau, rec.dt), "t must be numbers"),
                         ((t[::-1], th, tau, rec.dt), "strictly increasing"),
                         ((t, th, tau, 0.0), "dt must be"), ((t, th, tau, float("nan")), "dt must be")):
        with pytest.raises(InputError, match=needle) as exc:
            Record(*args)
        assert "record_from_frame" in str(exc.value)
    with pytest.raises(SettingError, match="integer"):
        rec.window(0.5, 10)
    with pytest.raises(SettingError, match="two finite offsets"):
        rec.minus_offset("ab")
    with pytest.raises(SettingError, match="finite angles"):
        rec.with_theta([["a", "b"]])
    assert rec.window(np.int64(0), np.int64(10)).n == 10


def test_numbers_read_exactly_with_or_without_other_text_columns(tmp_path):
    # the reader parses an all-number file as floats (a quarter of the memory of strings) and
    # falls back to strings when any field is text: both give the same, exact values
    rng = np.random.default_rng(3)
    df = frame(theta2=1e-5 * rng.standard_normal(400), tau2=1e-10 * rng.standard_normal(400), c_true=3e-5)
    fast, slow = tmp_path / "fast.csv", tmp_path / "slow.csv"
    df.to_csv(fast, index=False, float_format="%.17g")
    df.assign(note="a label").to_csv(slow, index=False, float_format="%.17g")
    a, b = read_record(fast), read_record(slow)
    for x, y in ((a.theta, b.theta), (a.tau, b.tau), (a.t, b.t), (a.truth["c"], b.truth["c"])):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.theta[:, 0], df.theta2.to_numpy())
    assert set(a.truth) == set(b.truth) == {"c"}


@pytest.mark.parametrize("content, needle", [
    (b"\x1f\x8b\x08\x00\x00\x00", "gzip"), (b"PK\x03\x04\x14\x00", "ZIP archive"),
    (b'{"t": {"0": 0.0}}', "JSON"), (b"<html><body>Not Found</body></html>\n", "HTML"),
])
def test_files_that_are_not_csv_are_named(tmp_path, content, needle):
    p = tmp_path / "x.csv"
    p.write_bytes(content)
    with pytest.raises(InputError, match=needle):
        read_record(p)


def test_a_torque_record_built_by_hand_is_checked():
    from microgrip.records import TorqueRecord

    for args, needle in ((([0.0, 1.0], [[0.0, 0.0]]), r"tau must have shape \(2, 2\)"),
                         (([1.0, 0.0], [[0.0, 0.0]] * 2), "strictly increasing"),
                         (([0.0, 1.0], [[0.0, np.nan]] * 2), "NaN")):
        with pytest.raises(InputError, match=needle):
            TorqueRecord(*args)
    assert TorqueRecord([0.0, 1.0], [[0.0, 1e-10]] * 2).tau.shape == (2, 2)


def test_the_boundary_refuses_a_gripper_or_a_path_of_the_wrong_type(tmp_path):
    # each was an AttributeError or a TypeError from pathlib deep inside
    from microgrip.records import check_output, write_all

    df = frame()
    p = tmp_path / "r.csv"
    df.to_csv(p, index=False)
    for call in (lambda: record_from_frame(df, gripper="x"), lambda: read_record(p, gripper=5),
                 lambda: read_torques(p, gripper={})):
        with pytest.raises(SettingError, match="gripper must be a GripperParams"):
            call()
    for bad in (None, 3, b"r.csv", [str(p)]):
        with pytest.raises(InputError, match="must be a file name"):
            read_record(bad)
        with pytest.raises(SettingError, match="must be a file name"):
            check_output(bad)
    with pytest.raises(SettingError, match=r"\(object, path\) pairs"):
        write_all([df])
    with pytest.raises(SettingError, match="must be a file name"):
        write_csv(df, None)


def test_time_stamps_too_large_for_their_step_say_so():
    # 10 kHz stamps near 1e12 s (a float resolves 1.2e-4 s there): they repeat and jitter; the advice
    # was "sort by t and drop duplicate rows" (or "resample"): the fix is to subtract the start
    df = frame()
    for t0 in (3e11, 1e12):
        with pytest.raises(InputError, match=r"subtract the start time"):
            record_from_frame(df.assign(t=df.t + t0))
    assert record_from_frame(df.assign(t=df.t + 1.7e9)).dt == pytest.approx(1e-4, rel=1e-4)  # epoch seconds: fine
