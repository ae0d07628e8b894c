"""Property-based fuzzing of the boundary (hypothesis, derandomized: CI sees the same examples).

(a) the CSV reader: any bytes in a file, any DataFrame -> a Record whose arrays are finite and whose
    time axis is uniform, or an InputError with a one-line message; never another exception;
(b) the TOML readers (gripper files, grid files) likewise;
(c) the command line: random argv from the real option names -> exit 0 with a sane file, or
    exactly one stderr line, exit 2 or 3, and no file.

``MICROGRIP_FUZZ_SCALE=10 pytest tests/test_fuzz.py`` explores further (random examples, ten times as
many); by default the examples are fixed (derandomized) and the file takes ~20 s of CPU.
"""

from __future__ import annotations

import datetime
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from benchmarks import grid as bench_grid
from microgrip.errors import EstimationError, InputError, MicrogripError
from microgrip.params import GripperParams, Tissue, load_toml
from microgrip.records import MEASURED_COLUMNS, Record, read_record, record_from_frame

#: MICROGRIP_FUZZ_SCALE=10 explores: ten times the examples, random ones (CI: 1, the same examples every run).
SCALE = int(os.environ.get("MICROGRIP_FUZZ_SCALE", "1"))
FUZZ = settings(derandomize=SCALE == 1, database=None, deadline=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])
#: What a bad grid file may raise: InputError/SettingError (and the branch's GridError, a ValueError).
GRID_ERRORS = (MicrogripError, *((bench_grid.GridError,) if hasattr(bench_grid, "GridError") else ()))


def _one_line(exc: BaseException) -> None:
    msg = str(exc)
    assert msg and "\n" not in msg and "\r" not in msg, repr(msg)
    assert "np.float64(" not in msg and "Traceback" not in msg, msg


def _sane(rec: Record) -> None:
    assert isinstance(rec, Record) and rec.n >= 10
    for a in (rec.t, rec.theta, rec.tau, rec.rates, rec.accelerations, *rec.truth.values()):
        if a is not None:
            assert np.isfinite(a).all()
    assert rec.dt > 0 and math.isfinite(rec.dt) and math.isfinite(rec.rate)
    # uniform to the resolution of float64 at the stamps' magnitude (1.7e9 s: Unix time)
    tol = 1e-6 * rec.dt + 8 * np.finfo(float).eps * float(np.max(np.abs(rec.t)))
    assert np.max(np.abs(np.diff(rec.t) - rec.dt)) <= tol


# ------------------------------------------------------------------------------------------- (a) CSV
_NUMBER_TEXT = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.floats(min_value=-1e-3, max_value=1e-3).map(lambda v: f"{v:.17g}"),
    st.integers(min_value=-10**30, max_value=10**30).map(str),
    st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e400", "1e-400", "0x10", "True", "1,5", "abc", '"',
                     "1e", "--1", "+.5", "\u00a0", "é", "1_000"]),
)


@st.composite
def record_tables(draw):
    """A table that is mostly a good record, then mutated: columns, values, time axis, size."""
    n = draw(st.one_of(st.integers(min_value=10, max_value=200), st.integers(min_value=0, max_value=12)))
    rate = draw(st.one_of(st.just(10_000.0), st.sampled_from([2_000.0, 1_000.0, 1e6, 1e10, 1.6e3])))
    t0 = draw(st.one_of(st.just(0.0), st.sampled_from([1.0, -5.0, 1.7e9, 1e300])))
    t = t0 + np.arange(n) / rate
    time_kind = draw(st.one_of(st.just("uniform"),
                               st.sampled_from(["ms", "unsorted", "duplicated", "jitter", "gap", "rounded"])))
    if n > 2:
        if time_kind == "ms":
            t = t * 1e3
        elif time_kind == "unsorted":
            t = t[draw(st.permutations(list(range(n))))]
        elif time_kind == "duplicated":
            i = draw(st.integers(1, n - 1))
            t[i] = t[i - 1]
        elif time_kind == "jitter":
            t = t + draw(st.floats(0, 0.5)) / rate * np.sin(np.arange(n))
        elif time_kind == "gap":
            t = np.delete(t, draw(st.integers(1, n - 2)))
        elif time_kind == "rounded":
            t = np.round(t, draw(st.integers(3, 8)))
    m = len(t)
    scale = draw(st.one_of(st.just(1.0), st.sampled_from([1e3, 1e6, 1e-6, 1e-300, 1e300])))
    cols = {"t": t, "theta2": 1e-5 * scale * np.sin(300 * np.arange(m) / 1e4),
            "theta4": -1e-7 * np.ones(m), "tau2": 1e-10 * np.cos(np.arange(m)), "tau4": np.zeros(m)}
    extra = draw(st.lists(st.sampled_from(["c_true", "k_true", "theta2_dot", "theta4_dot", "theta2_ddot",
                                           "theta4_ddot", "note", "Unnamed: 0", "t ", " theta2", "x_true"]),
                          max_size=4, unique=True))
    for name in extra:
        cols[name] = np.linspace(0.0, 1.0, m)
    keep = draw(st.one_of(st.just("all"), st.sampled_from(["drop-one", "shuffle"])))
    names = list(cols)
    if keep == "drop-one":
        names.remove(draw(st.sampled_from(names)))
    elif keep == "shuffle":
        names = draw(st.permutations(names))
    table = {k: [repr(float(v)) for v in cols[k]] for k in names}
    for _ in range(draw(st.one_of(st.just(0), st.integers(0, 3)))):  # spoil some fields
        if m and names:
            col = draw(st.sampled_from(names))
            table[col][draw(st.integers(0, m - 1))] = draw(_NUMBER_TEXT)
    return names, table, m


def _encode(names, table, m, sep, eol, encoding, comment) -> bytes:
    lines = [sep.join(names)] + [sep.join(table[c][i] for c in names) for i in range(m)]
    if comment:
        lines.insert(0, "# recorded on the bench, 25 °C")
    text = eol.join(lines) + eol
    try:
        return text.encode(encoding)
    except UnicodeEncodeError:
        return text.encode("utf-8")


@settings(FUZZ, max_examples=600 * SCALE)
@given(record_tables(), st.sampled_from([",", ";", "\t", "|", " "]), st.sampled_from(["\n", "\r\n", "\r"]),
       st.sampled_from(["utf-8", "utf-8-sig", "latin-1", "utf-16", "utf-16-le"]), st.booleans())
def test_csv_reader_gives_a_sane_record_or_one_input_error(tab, sep, eol, encoding, comment):
    names, table, m = tab
    raw = _encode(names, table, m, sep, eol, encoding, comment)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "rec.csv"
        p.write_bytes(raw)
        try:
            rec = read_record(p)
        except InputError as exc:
            event("InputError")
            _one_line(exc)
        else:
            event("Record")
            _sane(rec)


@settings(FUZZ, max_examples=200 * SCALE)
@given(st.binary(max_size=3000))
def test_csv_reader_on_random_bytes(raw):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "rec.csv"
        p.write_bytes(raw)
        try:
            _sane(read_record(p))
        except InputError as exc:
            _one_line(exc)


_CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20), st.booleans(),
                   st.text(max_size=6), st.none(), st.just(np.float32(1e-6)), st.complex_numbers(max_magnitude=1))


@st.composite
def frames(draw):
    n = draw(st.integers(0, 60))
    base = pd.DataFrame({"t": np.arange(n) / 1e4, "theta2": 1e-5 * np.ones(n), "theta4": np.zeros(n),
                         "tau2": 1e-10 * np.ones(n), "tau4": np.zeros(n)})
    for _ in range(draw(st.integers(0, 3))):
        col = draw(st.sampled_from([*MEASURED_COLUMNS, "c_true", "theta2_dot", 7, "t"]))
        kind = draw(st.sampled_from(["cells", "dtype", "drop"]))
        if kind == "drop" and col in base.columns:
            base = base.drop(columns=col)
        elif kind == "dtype" and n:
            dtype = draw(st.sampled_from(["int64", "float32", "object", "bool", "complex", "datetime", "Int64",
                                          "category", "str"]))
            vals = base[col] if col in base.columns else pd.Series(np.zeros(n))
            # a conversion pandas refuses leaves the column as it was (pandas 3 refuses bool -> datetime)
            try:
                if dtype == "datetime":
                    vals = pd.to_datetime(vals, unit="s")
                elif dtype == "str":
                    vals = vals.astype(str)
                else:
                    vals = vals.astype(dtype)
            except (TypeError, ValueError):
                pass
            base[col] = vals.to_numpy() if dtype not in ("Int64", "category") else vals
        elif n:
            cells = draw(st.lists(_CELLS, min_size=n, max_size=n))
            base[col] = pd.Series(cells, dtype=object)
    return base


@settings(FUZZ, max_examples=300 * SCALE)
@given(frames())
def test_record_from_frame_gives_a_sane_record_or_one_input_error(df):
    before = df.copy(deep=True)
    try:
        rec = record_from_frame(df)
    except InputError as exc:
        event("InputError")
        _one_line(exc)
    else:
        event("Record")
        _sane(rec)
    pd.testing.assert_frame_equal(df, before)  # never modified


# ------------------------------------------------------------------------------------------ (b) TOML
def _toml_key(k: str) -> str:
    if k.replace("_", "").isalnum() and k.isascii():
        return k
    return '"' + k.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return '"' + v.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(v, (datetime.date, datetime.time)):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dumps(doc: dict) -> str:
    """A small TOML writer: scalars first, then tables, then arrays of tables."""
    out = []
    for k, v in doc.items():
        if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)):
            out.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in doc.items():
        if isinstance(v, dict):
            out.append(f"[{_toml_key(k)}]")
            out += [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in v.items()]
    for k, v in doc.items():
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for entry in v:
                out.append(f"[[{_toml_key(k)}]]")
                out += [f"{_toml_key(a)} = {_toml_value(b)}" for a, b in entry.items()]
    return "\n".join(out) + "\n"


_SCALARS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=1e-15, max_value=1e-2),
    st.integers(-10**6, 10**6), st.booleans(), st.text(max_size=8), st.dates(),
    st.sampled_from([5.47e-4, 1.496e-3, 150e-6, 1.25e-14, 0.3e-6, 1.24e-12, 1e-5, 1e-3, 1e300, -1.0, 0.0]),
)
_VALUES = st.recursive(_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                         st.dictionaries(st.text(max_size=5), inner, max_size=3)),
                       max_leaves=6)
_GRIPPER_KEYS = [*(f.name for f in GripperParams.__dataclass_fields__.values()), "length", ""]
_TABLE = st.dictionaries(st.sampled_from(_GRIPPER_KEYS) | st.text(max_size=6), _VALUES, max_size=5)


_PLAUSIBLE_GRIPPER = st.dictionaries(
    st.sampled_from(["l", "I2", "I4", "k2", "k4", "c2", "c4"]),
    st.floats(min_value=0.5, max_value=2.0), max_size=4).map(
    lambda f: {k: v * getattr(GripperParams(), k) for k, v in f.items()})
_PLAUSIBLE_TISSUE = st.fixed_dictionaries({"c": st.floats(min_value=1e-12, max_value=2.0),
                                           "k": st.floats(min_value=1e-9, max_value=2e3)})


@st.composite
def gripper_docs(draw):
    if draw(st.booleans()):  # mostly right: the accepting branch is exercised too
        doc = {"gripper": draw(_PLAUSIBLE_GRIPPER)}
        if draw(st.booleans()):
            doc["tissue"] = draw(_PLAUSIBLE_TISSUE)
        return doc
    doc = {}
    for key in draw(st.lists(st.sampled_from(["gripper", "tissue", "jaws", "x"]), max_size=3, unique=True)):
        doc[key] = draw(st.one_of(_TABLE, _VALUES,
                                  st.fixed_dictionaries({"c": _SCALARS, "k": _SCALARS}),
                                  st.lists(_TABLE, min_size=1, max_size=2)))
    return doc


def _load(text_or_bytes, loader):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "f.toml"
        p.write_bytes(text_or_bytes if isinstance(text_or_bytes, bytes) else text_or_bytes.encode("utf-8"))
        return loader(p)


@settings(FUZZ, max_examples=400 * SCALE)
@given(gripper_docs())
def test_gripper_toml_gives_parameters_or_one_input_error(doc):
    try:
        g, t = _load(dumps(doc), load_toml)
    except InputError as exc:
        event("InputError")
        _one_line(exc)
    else:
        event("parameters")
        assert isinstance(g, GripperParams) and (t is None or isinstance(t, Tissue))
        assert t is None or (0 < t.c <= 1.0 and 0 < t.k <= 1e3)


@settings(FUZZ, max_examples=200 * SCALE)
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200),
                 st.text(alphabet="[]=\"'.#\n abcdk0123456789e-+tissuegripper", max_size=120)))
def test_toml_readers_on_raw_text(raw):
    for loader in (load_toml, lambda p: bench_grid.load_grid(p, bench_grid.profile("quick"))):
        try:
            _load(raw, loader)
        except GRID_ERRORS as exc:
            _one_line(exc)


_GRID_KEYS = ["duration_s", "rate_hz", "snr_db", "seeds", "paper_cases", "n_random", "c_range", "k_range",
              "scenarios", "estimators", "switch_at", "differentiator_order", "bands", "foo"]


@st.composite
def grid_docs(draw):
    if draw(st.booleans()):  # mostly right
        doc = {"grid": draw(st.fixed_dictionaries(
            {}, optional={"duration_s": st.sampled_from([0.05, 0.5, 1.0, 1e-4, 1e4]),
                          "rate_hz": st.sampled_from([2000.0, 10000.0, 1000.0, 1e9]),
                          "snr_db": st.lists(st.sampled_from([math.inf, 40.0, 20.0, -50.0]), min_size=1, max_size=3),
                          "seeds": st.lists(st.integers(0, 5), min_size=1, max_size=3, unique=True),
                          "n_random": st.integers(0, 3),
                          "c_range": st.tuples(st.floats(1e-12, 1e-6), st.floats(1e-6, 10.0)).map(list),
                          "estimators": st.lists(st.sampled_from(["rls", "kf", "nope"]), min_size=1, max_size=2,
                                                 unique=True)}))}
        if draw(st.booleans()):
            doc["sample"] = [{"name": "s", "c": draw(st.floats(1e-12, 2.0)), "k": draw(st.floats(1e-9, 2e3))}]
        if draw(st.booleans()):
            doc["scenario"] = [{"name": "sw", "measurement": "angles-only", "controller": "open-loop",
                                "switch": [draw(st.floats(0.1, 1e6)), draw(st.floats(0.1, 10.0))]}]
        return doc
    doc = {}
    if draw(st.booleans()):
        doc["grid"] = draw(st.dictionaries(st.sampled_from(_GRID_KEYS), _VALUES | st.lists(_SCALARS, max_size=3),
                                           max_size=4))
    for key, fields_ in (("sample", ["name", "c", "k", "z"]), ("scenario", ["name", "switch", "mismatch",
                                                                            "measurement", "controller"]),
                         ("estimator", ["name", "label", "settings", "decimate"])):
        if draw(st.booleans()):
            doc[key] = draw(st.one_of(_SCALARS, st.lists(st.dictionaries(st.sampled_from(fields_), _VALUES,
                                                                         max_size=4), min_size=1, max_size=2)))
    return doc


@settings(FUZZ, max_examples=300 * SCALE)
@given(grid_docs())
def test_grid_toml_gives_a_grid_or_one_error(doc):
    try:
        grid = _load(dumps(doc), lambda p: bench_grid.load_grid(p, bench_grid.profile("quick")))
    except GRID_ERRORS as exc:
        event("error")
        _one_line(exc)
    else:
        event("Grid")
        assert isinstance(grid, bench_grid.Grid)
        for sample in grid.samples():  # every tissue the sweep would simulate is plausible
            Tissue(sample.c, sample.k)


# ------------------------------------------------------------------------------------------- (c) CLI
class _Reached(EstimationError):
    """Raised in place of estimate's calibration: the inputs were all accepted (exit 3, one line)."""


@pytest.fixture(scope="module")
def cli_ws(tmp_path_factory):
    from benchmarks import probe_cli

    return probe_cli.make_workspace(tmp_path_factory.mktemp("fuzz") / "template")


_PATHS = ["o.csv", "adir", "afile", "afile/x.csv", "nodir/x.csv", "rec.csv", "./rec.csv", "rec_link.csv", "",
          "good.toml", "tq.csv", "o.json", "fifo.csv", "adir/../o.csv"]
_NUMBERS = ["0", "-1", "1e-3", "0.01", "0.02", "1", "nan", "inf", "-inf", "1e300", "-1e-3", "abc", "", "1e-11",
            "3e-5", "8e-4", "2", "10000", "2000", "100", "1e9", "40", "-41"]


@st.composite
def simulate_argv(draw):
    if draw(st.booleans()):  # mostly right
        argv = ["simulate", "--quiet", "--duration", draw(st.sampled_from(["0.01", "0.005", "0.002"]))]
        argv += draw(st.sampled_from([[], ["--case", "2"], ["--c", "3e-5", "--k", "8e-4"], ["--gripper", "good.toml"],
                                      ["--controller", "open-loop", "--input", "multisine"],
                                      ["--torque", "tq.csv"], ["--torque", "tq_tab.csv"]]))
        argv += draw(st.sampled_from([[], ["--snr-db", "40"], ["--snr-db", "inf"], ["--seed", "7"], ["--rate-sensor"],
                                      ["--rate", "2000"], ["--input", "prbs"], ["--amplitude", "1e-11"]]))
        return [*argv, "--out", draw(st.sampled_from(["o.csv", "adir/o.csv", "o.json", "adir", "rec.csv"]))]
    argv = ["simulate", "--quiet", "--duration", draw(st.sampled_from(["0.01", "0.005", "0.002", "0.0005", "0",
                                                                        "-1", "nan", "abc", "1e300"]))]
    options = {
        "--case": st.sampled_from(["1", "2", "3", "4", "x"]),
        "--c": st.sampled_from(_NUMBERS), "--k": st.sampled_from(_NUMBERS),
        "--gripper": st.sampled_from(["good.toml", "gripper5.toml", "d_str.toml", "tissue_huge.toml", "folder.toml",
                                      "latin1.toml", "missing.toml", "c2_huge.toml", "i2_tiny.toml"]),
        "--controller": st.sampled_from(["safe-grip", "open-loop", "pid"]),
        "--input": st.sampled_from(["none", "step", "sine", "multisine", "chirp", "prbs", "noise"]),
        "--amplitude": st.sampled_from(_NUMBERS),
        "--torque": st.sampled_from(["tq.csv", "tq_tab.csv", "tq_x1e10.csv", "tq_short.csv", "adir", "missing.csv",
                                     "pipe_mixed.csv", "rec.csv"]),
        "--rate": st.sampled_from(["10000", "2000", "1000", "100", "1e9", "0", "1e300", "nan"]),
        "--snr-db": st.sampled_from(["40", "20", "inf", "-inf", "nan", "-41", "1e308", "x"]),
        "--seed": st.sampled_from(["0", "1", "-1", "1.5", "99999999999999999999"]),
        "--engine": st.sampled_from(["fast", "control", "rk45"]),
    }
    for opt in draw(st.lists(st.sampled_from(sorted(options)), max_size=4, unique=True)):
        argv += [opt, draw(options[opt])]
    if draw(st.booleans()):
        argv.append("--rate-sensor")
    if "--engine" in argv and argv[argv.index("--engine") + 1] == "control":
        argv[argv.index("--duration") + 1] = "0.002"  # Radau through python-control is slow
    argv += ["--out", draw(st.sampled_from(_PATHS))]
    return argv


@st.composite
def estimate_argv(draw):
    if draw(st.booleans()):  # mostly right: reaches the calibration
        argv = ["estimate", draw(st.sampled_from(["rec.csv", "semi.csv", "tab.csv"])), "--method",
                draw(st.sampled_from(["rls", "kf", "ekf", "ukf", "static"]))]
        argv += draw(st.sampled_from([[], ["--set", "joints=2"], ["--torque-hold", "zoh"], ["--gripper", "good.toml"],
                                      ["--derivatives", "measured"], ["--preset", "paper"]]))
        return [*argv, "--out", draw(st.sampled_from(["e.csv", "adir/e.csv", "rec.csv", "e.json", "afile/e.csv"]))]
    argv = ["estimate", draw(st.sampled_from(["rec.csv", "semi.csv", "tab.csv", "adir", "missing.csv", "nan.csv",
                                              "pipe_mixed.csv", "ms.csv", "dup_col.csv", "empty.csv", "fifo.csv"]))]
    options = {
        "--method": st.sampled_from(["rls", "kf", "ekf", "static", "magic"]),
        "--gripper": st.sampled_from(["good.toml", "gripper5.toml", "d_nested.toml", "folder.toml", "syntax.toml"]),
        "--derivatives": st.sampled_from(["derive", "measured", "guess"]),
        "--torque-hold": st.sampled_from(["auto", "zoh", "cubic", "spline"]),
        "--lam": st.sampled_from(["0.99", "1.5", "abc", "", "nan"]),
        "--p0": st.sampled_from(["1e6", "-1", "1e400"]),
        "--set": st.sampled_from(["joints=2", "joints=7", "lam=0.995", "lam=", "=3", "bogus=1", "w0=1e-9,1e-7", "w0=1",
                                  "windup_guard=false"]),
        "--out": st.sampled_from(_PATHS),
        "--preset": st.sampled_from(["paper", "other"]),
    }
    for opt in draw(st.lists(st.sampled_from(sorted(options)), max_size=4, unique=True)):
        argv += [opt, draw(options[opt])]
    return argv


def _holds(argv, template, expect_file: bool):
    """Run ``argv`` in a copy of ``template``: exit 0 with a sane output file (checked by ``read_record``
    for simulate), or one stderr line, exit 2 or 3, nothing left behind; inputs untouched either way."""
    from benchmarks import probe_cli

    out = os.path.normpath(argv[argv.index("--out") + 1]) if "--out" in argv else None
    seen = {}

    def inspect(ws, res):
        if res.code == 0 and expect_file and out:
            seen["record"] = read_record(ws / out)

    with tempfile.TemporaryDirectory() as d:
        ws = probe_cli.clone_workspace(template, Path(d) / "ws")
        outputs = (out,) if out else ()
        if out and out != "." and argv[0] == "estimate":
            outputs += (str(Path(out).with_suffix(".json")),)
        case = probe_cli.Case("fuzz", "fuzz", tuple(argv), expect=frozenset({0, 2, 3}), outputs=outputs)
        res = probe_cli.run_case(case, ws, inspect=inspect)
    lines = [ln for ln in res.stderr.replace("\r", "\n").split("\n") if ln.strip()]
    event(f"exit {res.code}")
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    # inputs untouched (an existing file named by --out may be replaced by a successful run)
    assert not set(res.changed) - (set(outputs) if res.code == 0 else set()), res.changed
    if res.code == 0:
        assert lines == [], res.stderr
        if expect_file and out:
            assert res.produced[:1] == [out]
            _sane(seen["record"])
    else:
        assert res.code in (2, 3) and len(lines) == 1, (res.code, res.stderr)
        assert "np.float64(" not in res.stderr
        assert not res.created, res.created  # nothing left behind (and, above, nothing changed)


@settings(FUZZ, max_examples=200 * SCALE, suppress_health_check=list(HealthCheck))
@given(argv=simulate_argv())
def test_cli_simulate_fuzz(cli_ws, argv):
    _holds(argv, cli_ws, expect_file=True)


@pytest.fixture(scope="module")
def stop_at_calibration():
    import estimators.calibration

    mp = pytest.MonkeyPatch()

    def stop(*args, **kwargs):
        raise _Reached("reached the calibration: every input was accepted")

    mp.setattr(estimators.calibration, "calibrate", stop)
    yield
    mp.undo()


@settings(FUZZ, max_examples=150 * SCALE, suppress_health_check=list(HealthCheck))
@given(argv=estimate_argv())
def test_cli_estimate_input_edges_fuzz(cli_ws, stop_at_calibration, argv):
    """estimate's inputs (record, gripper file, options, settings, output paths) are all checked before
    the estimation: a run that gets that far stops at the calibration, with one line and exit 3."""
    _holds(argv, cli_ws, expect_file=False)
