"""The boundary: a measurement record is read and validated once, outputs are written atomically.

Everything downstream of this module (regressors, estimators, runner, CLI) takes a
:class:`Record` and re-validates nothing. A record holds what a sensor measured,

* ``t`` (s), uniformly sampled;
* ``theta2, theta4`` (rad), the jaw angles;
* ``tau2, tau4`` (N m), the torques applied;
* optionally ``theta2_dot, theta4_dot`` (rad/s) and ``theta2_ddot, theta4_ddot`` (rad/s^2) when a
  sensor measures them (never derived or simulated values under these names),

and keeps apart what is *truth* (a simulator's noise-free values, columns ending in ``_true``):
estimators never see it; the harness and tests judge against it.

Checks (each failure is one :class:`~microgrip.errors.InputError` line saying what to fix):
the file is a regular file holding CSV text (UTF-8 with or without BOM, or UTF-16 with its BOM;
comma, semicolon, tab, bar or white-space separated, one delimiter: a header mixing two is named);
every measured column is present once, numeric and finite; the time axis increases strictly and
is uniform (each stamp within :data:`TIME_JITTER` of a step from the regular grid: rounding in
printed time stamps is accepted, gaps are not); the sampling is what estimation needs
(:func:`check_sampling`: at least :data:`MIN_SAMPLES` samples, a rate that resolves the jaws'
resonance, with the time unit suggested when it does not, milliseconds being the usual mistake, and
at most :data:`MAX_RATE`); angles and torques have magnitudes the gripper can produce
(:func:`check_signals`: radians, newton metres). The simulator's command line calls the same two
functions, so it refuses to write what the boundary would refuse to read.

Outputs: :func:`write_all` (and :func:`write_csv`, :func:`write_json`) write through temporary
files in the target folder and rename them into place only when all are complete, so outputs are
either complete or absent; they refuse to write onto an input (under any spelling, or through a
link), onto a folder or anything that is not a regular file, under a regular file, or into a folder
that is missing or not writable, and an OS error at write time (a read-only file system, a refused
permission, a full disk) is one :class:`~microgrip.errors.SettingError` line. A folder of outputs
is staged (:func:`staged_folder`) and appears only when the work succeeded.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
import stat
import tempfile
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pandas as pd

from .errors import InputError, MicrogripError, SettingError
from .params import GripperParams
from .validation import show as _show

__all__ = [
    "Record",
    "TorqueRecord",
    "MEASURED_COLUMNS",
    "DERIVATIVE_COLUMNS",
    "TRUTH_SUFFIX",
    "TIME_JITTER",
    "MIN_SAMPLES",
    "MAX_RATE",
    "MAX_SAMPLES",
    "record_from_frame",
    "read_record",
    "read_torques",
    "read_dither",
    "read_table",
    "check_sampling",
    "n_samples",
    "check_signals",
    "write_csv",
    "write_json",
    "output_folder",
    "check_folder",
    "staged_folder",
    "write_all",
    "check_output",
    "check_gripper",
    "angle_limit",
    "torque_limit",
    "min_rate",
]

#: Columns every measurement record holds: t (s), theta2, theta4 (rad), tau2, tau4 (N m).
MEASURED_COLUMNS = ("t", "theta2", "theta4", "tau2", "tau4")
#: Sensor-measured rates (rad/s) and accelerations (rad/s^2), optional.
DERIVATIVE_COLUMNS = ("theta2_dot", "theta4_dot", "theta2_ddot", "theta4_ddot")
#: Suffix of truth columns (a simulator's noise-free values): never used as measurements.
TRUTH_SUFFIX = "_true"
#: Largest deviation of a time stamp from the uniform grid, as a fraction of the step.
TIME_JITTER = 0.1
#: Fewest samples a record may hold.
MIN_SAMPLES = 10
#: Most samples a simulated record holds (1000 s at 10 kHz): a sanity bound on what is asked for.
MAX_SAMPLES = 10_000_001
#: Highest sample rate accepted, Hz: beyond it no gripper sensor samples (a time axis in the wrong unit).
MAX_RATE = 1e9
_DELIMITERS = ",;\t|"
_WS = r"\s+"  # pandas' separator for runs of white space


def check_gripper(gripper, where: str = "gripper") -> GripperParams:
    """``gripper`` if it is a :class:`GripperParams`, the paper's for None; anything else is one
    :class:`SettingError` line (not an AttributeError deep in a limit)."""
    if gripper is None:
        return GripperParams()
    if not isinstance(gripper, GripperParams):
        raise SettingError(f"{where} must be a GripperParams or None (microgrip.params.load_toml reads one), got "
                           f"{_show(gripper)}")
    return gripper


def _path(path, what: str, error: type[MicrogripError] = InputError) -> Path:
    """``path`` (a str or os.PathLike naming a file) as a Path; anything else is one line."""
    if isinstance(path, (str, os.PathLike)):
        p = Path(path)
        if isinstance(os.fspath(p), str):
            return p
    raise error(f"{what} must be a file name (a str or a pathlib.Path), got {_show(path)}")


def angle_limit(gripper: GripperParams) -> float:
    """Largest plausible |theta| in rad: ``u_hat / l`` (0.1 rad for the paper's gripper).

    At half that angle per jaw the jaws meet (the sample is squeezed to nothing); far beyond it
    the chain is outside its working range.
    """
    return gripper.u_hat / gripper.l


def torque_limit(gripper: GripperParams) -> float:
    """Largest plausible |tau| in N m: the torque that bends a free jaw by 1 rad, ``max(k2, k4) * 1 rad``.

    The paper's comb drives deliver ~1e-9 N m; 3e-7 N m (the paper's hinges) would bend a jaw ten
    times beyond :func:`angle_limit`.
    """
    return max(gripper.k2, gripper.k4) * 1.0


def min_rate(gripper: GripperParams) -> float:
    """Lowest sample rate in Hz that resolves the jaws: twice their natural frequency (Nyquist)."""
    omega = max(math.sqrt(gripper.k2 / gripper.I2), math.sqrt(gripper.k4 / gripper.I4))
    return 2.0 * omega / (2.0 * math.pi)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


_BY_READER = " (build records with read_record or record_from_frame, which check every column)"
_BY_TORQUE_READER = " (read torque files with read_torques, which checks every column)"


def _field(name: str, value, shape: tuple[int, ...] | None, unit: str = "s", *, finite: bool = True,
           what: str = "Record", by: str = _BY_READER) -> np.ndarray:
    """``value`` as a read-only float array of ``shape`` ((n,) when None), finite unless told."""
    try:
        a = _frozen(value)
    except (TypeError, ValueError):
        raise InputError(f"{what}: {name} must be numbers ({unit}), got {type(value).__name__} {_show(value)}"
                         f"{by}") from None
    if (a.ndim != 1) if shape is None else (a.shape != shape):
        want = "(n,)" if shape is None else str(shape)
        raise InputError(f"{what}: {name} must have shape {want}, got {a.shape}{by}")
    if finite and not np.isfinite(a).all():
        raise InputError(f"{what}: {name} holds NaN or infinite values ({unit}){by}")
    return a


@dataclass(frozen=True, eq=False, repr=False)
class Record:
    """One validated measurement record (SI units); build it with :func:`record_from_frame` or
    :func:`read_record`, never by hand.

    Attributes
    ----------
    t : numpy.ndarray
        (n,) time, s: the uniform grid ``t0 + i dt`` (time stamps within :data:`TIME_JITTER` of it
        are taken as on it).
    theta : numpy.ndarray
        (n, 2) measured theta2, theta4, rad.
    tau : numpy.ndarray
        (n, 2) applied tau2, tau4, N m.
    rates, accelerations : numpy.ndarray or None
        (n, 2) sensor-measured rates (rad/s) and accelerations (rad/s^2), when the record has them.
    truth : Mapping[str, numpy.ndarray]
        Truth columns by name without the suffix (``"c"``, ``"k"``, ``"theta2"``...), (n,) each.
    dt : float
        Sample period, s.
    source : str
        Where the record came from (a path, or ``"<DataFrame>"``).
    attrs : Mapping
        Metadata carried along (e.g. the simulator's grip status).

    Every array is read-only; :meth:`window` and :meth:`with_theta` return new records.
    """

    t: np.ndarray
    theta: np.ndarray
    tau: np.ndarray
    dt: float
    rates: np.ndarray | None = None
    accelerations: np.ndarray | None = None
    truth: Mapping[str, np.ndarray] = field(default_factory=dict)
    source: str = "<DataFrame>"
    attrs: Mapping = field(default_factory=dict)

    def __post_init__(self) -> None:
        # what the readers guarantee, checked again for a record built by hand (cheap: no copy of
        # arrays that are already float and contiguous), so that a wrong one fails here in one line
        # and not deep inside an estimator
        t = _field("t", self.t, None)
        n = t.shape[0]
        if n < 2 or not np.all(np.diff(t) > 0):
            raise InputError(f"Record: t must hold >= 2 strictly increasing times, s, got {n} sample(s)"
                             f"{'' if n < 2 else ' not increasing'}{_BY_READER}")
        object.__setattr__(self, "t", t)
        for name, unit in (("theta", "rad"), ("tau", "N m"), ("rates", "rad/s"), ("accelerations", "rad/s^2")):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _field(name, v, (n, 2), unit))
        if not (isinstance(self.dt, (int, float, np.integer, np.floating)) and not isinstance(self.dt, bool)
                and math.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"Record: dt must be a finite number of s > 0, got {self.dt!r}{_BY_READER}")
        object.__setattr__(self, "dt", float(self.dt))
        if not isinstance(self.truth, Mapping) or not isinstance(self.attrs, Mapping):
            raise InputError(f"Record: truth and attrs must be mappings{_BY_READER}")
        truth = {k: _field(f"truth[{k!r}]", v, (n,), finite=False) for k, v in self.truth.items()}
        object.__setattr__(self, "truth", MappingProxyType(truth))
        object.__setattr__(self, "attrs", MappingProxyType(dict(self.attrs)))

    def __repr__(self) -> str:
        sensors = ", rates and accelerations" if self.has_derivatives else ""
        truth = f", truth {', '.join(self.truth)}" if self.truth else ""
        return (f"Record({self.source!r}: {self.n} samples, {self.duration:g} s at {self.rate:g} Hz; angles, "
                f"torques{sensors}{truth})")

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def rate(self) -> float:
        """Sample rate, Hz."""
        return 1.0 / self.dt

    @property
    def duration(self) -> float:
        """t[-1] - t[0], s."""
        return float(self.t[-1] - self.t[0])

    @property
    def has_derivatives(self) -> bool:
        """True when a sensor measured rates and accelerations."""
        return self.rates is not None and self.accelerations is not None

    def window(self, start: int, stop: int) -> Record:
        """Samples ``start:stop`` as a record of their own."""
        if not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in (start, stop)):
            raise SettingError(f"Record.window({_show(start)}, {_show(stop)}) needs two integer sample indices")
        if not (0 <= start < stop <= self.n) or stop - start < 2:
            raise SettingError(f"Record.window({start}, {stop}) must lie within 0..{self.n} and hold >= 2 samples")
        sl = slice(start, stop)
        return Record(self.t[sl], self.theta[sl], self.tau[sl], self.dt,
                      None if self.rates is None else self.rates[sl],
                      None if self.accelerations is None else self.accelerations[sl],
                      {k: v[sl] for k, v in self.truth.items()}, self.source, self.attrs)

    def with_theta(self, theta) -> Record:
        """The same record with other measured angles (n, 2) rad and no sensor columns or truth (a
        replica of the record: e.g. the same torques with another noise draw)."""
        try:
            theta = np.asarray(theta, dtype=float)
        except (TypeError, ValueError):
            theta = np.full(0, np.nan)
        if theta.shape != self.theta.shape or not np.isfinite(theta).all():
            raise SettingError(f"Record.with_theta needs finite angles of shape {self.theta.shape} rad, got "
                               f"shape {theta.shape}")
        return Record(self.t, theta, self.tau, self.dt, source=f"{self.source} (replica)", attrs=self.attrs)

    def minus_offset(self, offset) -> Record:
        """The same record with a constant sensor offset (theta2, theta4) rad taken off the
        measured angles (:attr:`microgrip.calibrate.Calibration.sensor_offset`)."""
        try:
            b = np.asarray(offset, dtype=float)
        except (TypeError, ValueError):
            b = np.full(0, np.nan)
        if b.shape != (2,) or not np.isfinite(b).all():
            raise SettingError(f"Record.minus_offset needs two finite offsets (theta2, theta4) rad, got {offset!r}")
        return Record(self.t, self.theta - b[None, :], self.tau, self.dt, self.rates, self.accelerations,
                      self.truth, self.source, self.attrs)

    def to_frame(self, truth: bool = True) -> pd.DataFrame:
        """The record as a table with the column contract (truth columns suffixed ``_true``)."""
        cols = {"t": self.t, "theta2": self.theta[:, 0], "theta4": self.theta[:, 1],
                "tau2": self.tau[:, 0], "tau4": self.tau[:, 1]}
        if self.has_derivatives:
            cols.update(theta2_dot=self.rates[:, 0], theta4_dot=self.rates[:, 1],
                        theta2_ddot=self.accelerations[:, 0], theta4_ddot=self.accelerations[:, 1])
        if truth:
            cols.update({f"{k}{TRUTH_SUFFIX}": v for k, v in self.truth.items()})
        return pd.DataFrame({k: np.array(v) for k, v in cols.items()})


@dataclass(frozen=True, eq=False)
class TorqueRecord:
    """Recorded torques to replay: ``t`` (n,) s, strictly increasing; ``tau`` (n, 2) N m."""

    t: np.ndarray
    tau: np.ndarray
    source: str = "<DataFrame>"

    def __post_init__(self) -> None:
        t = _field("t", self.t, None, what="TorqueRecord", by=_BY_TORQUE_READER)
        if t.shape[0] < 2 or not np.all(np.diff(t) > 0):
            raise InputError(f"TorqueRecord: t must hold >= 2 strictly increasing times, s{_BY_TORQUE_READER}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "tau", _field("tau", self.tau, (t.shape[0], 2), "N m", what="TorqueRecord",
                                               by=_BY_TORQUE_READER))


# ------------------------------------------------------------------------------------ reading
_EXCEL_SEP = re.compile(r"^sep=.?$", re.IGNORECASE)
_DELIMITER_NAMES = {",": "comma", ";": "semicolon", "\t": "tab", "|": "bar", " ": "space"}


def _show_delim(d: str) -> str:
    return f"{d!r} ({_DELIMITER_NAMES.get(d, 'delimiter')})"


#: Files that are often given for a CSV file, by their first bytes: what they are, what to do.
_BINARY_KINDS = (
    (b"\x1f\x8b", "gzip-compressed data", "decompress it first (gunzip)"),
    (b"BZh91AY&SY", "bzip2-compressed data", "decompress it first (bunzip2)"),
    (b"\xfd7zXZ\x00", "xz-compressed data", "decompress it first (unxz)"),
    (b"\x28\xb5\x2f\xfd", "zstd-compressed data", "decompress it first (unzstd)"),
    (b"PK\x03\x04", "a ZIP archive (an .xlsx workbook is one)", "unzip it, or save the sheet as CSV"),
    (b"\xd0\xcf\x11\xe0", "an Office document (an .xls workbook)", "save the sheet as CSV"),
    (b"\x89HDF", "an HDF5 file", "write the record as CSV"),
)


def _decode(raw: bytes, p: Path, what: str) -> str:
    """The file's text: UTF-8 (with or without BOM), or UTF-16 with its BOM (Excel's "Unicode
    text"); anything else is one line saying what was found."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return raw.decode("utf-16")
        except UnicodeDecodeError:
            raise InputError(f"{p}: starts like UTF-16 text but is not valid UTF-16; save {what} as a UTF-8 "
                             "CSV file") from None
    for magic, kind, fix in _BINARY_KINDS:
        if raw.startswith(magic):
            raise InputError(f"{p}: not a text file but {kind}; {fix} ({what} must be a UTF-8 CSV text file)")
    if b"\x00" in raw:
        raise InputError(f"{p}: not a text file (it holds NUL bytes; {what} must be a UTF-8 CSV text file)")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(f"{p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); save {what} as a "
                         "UTF-8 CSV file") from None


def _header_delimiter(header: str, p: Path) -> str:
    """The delimiter of ``header`` (the first line that is not blank or a comment).

    One of :data:`_DELIMITERS` when exactly one of them occurs, runs of white space when none does
    and the line has several words; two different delimiters in the header is an error that says
    which were seen.
    """
    seen = {d: header.count(d) for d in _DELIMITERS if d in header}
    if len(seen) > 1:
        counts = ", ".join(f"{n} x {_show_delim(d)}" for d, n in seen.items())
        raise InputError(f"{p}: the header line mixes delimiters ({counts}): {header[:60]!r}; separate the columns "
                         "with one delimiter (comma, semicolon or tab)")
    if seen:
        return next(iter(seen))
    return _WS if len(header.split()) > 1 else ","


def _header_names(header: str, sep: str) -> list[str]:
    if sep == _WS:
        return header.split()
    try:
        return [c.strip() for c in next(csv.reader([header], delimiter=sep, skipinitialspace=True))]
    except (csv.Error, StopIteration):
        return [c.strip() for c in header.split(sep)]


def _first_line(text: str) -> str | None:
    """The first line of ``text`` that is not blank or a comment (without building all lines)."""
    pos = 0
    while pos <= len(text):
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        line = text[pos:end]
        if line.strip() and not line.lstrip().startswith("#"):
            return line
        pos = end + 1
    return None


def _read_table(path: str | Path, what: str, numeric: Callable[[str], bool] | None = None,
                need: Sequence[str] = ()) -> tuple[pd.DataFrame, str]:
    """The table in ``path`` as strings, and its delimiter.

    With ``numeric`` (which stripped column names are kept) and every column of ``need`` in the
    header, the table is first parsed as floats (exact, and a quarter of the memory of strings: a
    record of 1e7 rows is ~3 GB of text) and only the kept columns returned; any field that is not
    a number (anywhere: a text column too) falls back to the string table, whose reading says
    which field and why.
    """
    p = _path(path, what)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: no such file ({what})") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: cannot read {what} ({getattr(exc, 'strerror', None) or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p} is a folder, not {what}: give the CSV file's path")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p} is not a regular file (a device, pipe or socket); {what} must be a CSV file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    text = _decode(raw, p, what)
    del raw
    if "\r" in text:
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    first = _first_line(text)
    if first is None:
        raise InputError(f"{p}: the file is empty ({what} needs a header line and data rows)")
    header = first.split("#", 1)[0]
    excel = _EXCEL_SEP.match(header.strip())
    if excel:  # Excel's "sep=;" line names the delimiter; it is not the header (not guessed past: refused)
        raise InputError(f"{p}: the first line {header.strip()!r} is Excel's delimiter hint, not a header; delete "
                         "that line so that the file starts with the column names")
    markup = {"{": "JSON", "<": "HTML or XML (a download that failed?)"}.get(header.lstrip()[:1])
    if markup:
        raise InputError(f"{p}: this is {markup}, not CSV (its first line starts {header.strip()[:20]!r}); {what} "
                         "is a CSV file whose first line names the columns")
    sep = _header_delimiter(header, p)
    names = _header_names(header, sep)
    counts = Counter(names)
    dup = sorted(c for c, k in counts.items() if k > 1 and c)
    if dup:
        raise InputError(f"{p}: column(s) {', '.join(dup[:5])} appear more than once; keep one of each")
    data = text.encode("utf-8")  # the parser's input as bytes: a str buffer takes 4 bytes a character
    del text
    options = dict(sep=sep, comment="#", skipinitialspace=True, keep_default_na=False, quoting=csv.QUOTE_MINIMAL,
                   index_col=False, engine="c" if sep != _WS else "python", encoding="utf-8")
    df = None
    if numeric is not None and sep != _WS and all(c in names for c in need):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                # every column (usecols would let a row with an extra field through unseen)
                df = pd.read_csv(io.BytesIO(data), dtype=float, **options)
            df = df[[c for c in df.columns if numeric(str(c).strip())]]
        except Exception:  # noqa: BLE001  (a field that is not a number, a short row: the string table says)
            df = None
    if df is None:
        try:
            # the data is anybody's file: whatever pandas cannot parse is the file's problem, said in one line
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                df = pd.read_csv(io.BytesIO(data), dtype=str, **options)
        except Exception as exc:  # noqa: BLE001  (pandas' parser errors have no common base class)
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            shown = _show_delim(" " if sep == _WS else sep)
            raise InputError(f"{p}: not a readable CSV file with {shown} delimiters ({first})") from None
    df.columns = [str(c).strip() for c in df.columns]
    if len(df) == 0:
        raise InputError(f"{p}: no data rows after the header ({what} needs samples)")
    return df, (" " if sep == _WS else sep)


def read_table(path: str | Path, what: str) -> pd.DataFrame:
    """Read a CSV file (comma, semicolon, tab, bar or space separated; UTF-8, or UTF-16 with a BOM)
    as strings.

    Raises :class:`InputError` when ``path`` is missing, a folder, not a regular file, empty,
    binary, not UTF-8, mixes delimiters in its header or is not CSV.
    """
    return _read_table(path, what)[0]


_NA_TEXT = ("nan", "+nan", "-nan", "inf", "+inf", "-inf", "infinity", "+infinity", "-infinity")
_DECIMAL_COMMA = re.compile(r"^[-+]?\d*,\d+([eE][-+]?\d+)?$")


def _not_a_number(where: str, name: str, row: int, text: str, sep: str | None) -> InputError:
    hint = ""
    if text == "":
        hint = " (an empty field: fill it, or drop the row)"
    elif text.strip('"').strip() == name:
        hint = " (a second header line: were two files joined? keep the first header only)"
    elif _DECIMAL_COMMA.match(text):  # (with comma delimiters, a quoted "0,5")
        hint = " (a decimal comma: write numbers with a decimal point, 0.5 not 0,5)"
    else:
        others = [d for d in (*_DELIMITERS, " ") if d in text and d != sep]
        if others and sep is not None:
            hint = (f" (it holds {', '.join(map(_show_delim, others))} while the header is separated by "
                    f"{_show_delim(sep)}: the file mixes delimiters; use one)")
    shown = text if len(text) <= 40 else text[:37] + "..."
    return InputError(f"{where}: column {name} row {row + 1}: {shown!r} is not a number{hint}")


def _numeric(df: pd.DataFrame, name: str, where: str, sep: str | None = None) -> np.ndarray:
    col = df[name]
    if isinstance(col, pd.DataFrame):
        raise InputError(f"{where}: column {name} appears more than once; keep one")
    dtype = col.dtype
    if pd.api.types.is_bool_dtype(dtype):
        raise InputError(f"{where}: column {name} holds True/False values, not numbers")
    if pd.api.types.is_complex_dtype(dtype):
        raise InputError(f"{where}: column {name} holds complex numbers; give real values")
    if pd.api.types.is_datetime64_any_dtype(dtype) or pd.api.types.is_timedelta64_dtype(dtype):
        raise InputError(f"{where}: column {name} holds dates or durations; give plain numbers (t in seconds)")
    if pd.api.types.is_numeric_dtype(dtype):
        vals = col.to_numpy(dtype=float, na_value=np.nan)
    else:
        # a missing cell (None, pd.NA, a short CSV row) is an empty field, not the text 'nan'
        text = col.astype(str).str.strip().where(col.notna().to_numpy(), "")
        vals = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
        bad = np.isnan(vals) & ~text.str.lower().isin(_NA_TEXT).to_numpy()
        if bad.any():
            i = int(np.argmax(bad))
            raise _not_a_number(where, name, i, str(text.iloc[i]), sep)
    bad = ~np.isfinite(vals)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{where}: column {name} holds {int(bad.sum())} NaN or infinite value(s), first at "
                         f"row {i + 1}: drop or interpolate them before estimating")
    return vals


def n_samples(duration: float, rate: float) -> int:
    """Samples of a simulated record, ``round(duration * rate) + 1`` (huge, never an overflow)."""
    x = float(duration) * float(rate)
    return int(round(x)) + 1 if x < 1e18 else 10**18


def check_sampling(n: int, rate: float, gripper: GripperParams | None = None, *, where: str,
                   error: type[MicrogripError] = InputError, fix_n: str = "", fix_rate: str | None = None,
                   max_n: int | None = None) -> None:
    """The one check of a record's sampling: at least :data:`MIN_SAMPLES` samples (and at most
    ``max_n``: :data:`MAX_SAMPLES` for what is to be simulated), a rate that resolves the jaws
    (:func:`min_rate`) and at most :data:`MAX_RATE`.

    ``fix_n`` and ``fix_rate`` end the messages (what to change; ``fix_rate`` about a rate too low,
    while a rate too high is "lower it" when ``fix_rate`` is given); without ``fix_rate`` a rate
    that is too low suggests the time unit (milliseconds are the usual mistake).
    """
    g = check_gripper(gripper)
    if n < MIN_SAMPLES:
        raise error(f"{where}: {n} sample(s); a record needs at least {MIN_SAMPLES}{fix_n}")
    if max_n is not None and n > max_n:
        raise error(f"{where}: {n:.3g} samples, more than the {max_n - 1:.0e} one simulation holds{fix_n}")
    need = min_rate(g)
    if not rate >= need:
        hint = fix_rate
        if hint is None:
            hint = ""
            for factor, unit in ((1e3, "milliseconds"), (1e6, "microseconds")):
                if rate * factor >= need:
                    hint = f"; if t is in {unit}, divide it by {factor:.0e} (t must be in seconds)"
                    break
        step = 1 / rate if rate > 0 else math.inf
        raise error(f"{where}: the sample rate {rate:.4g} Hz (step {step:.4g} s) cannot resolve the jaws' "
                    f"resonance at {need / 2:.4g} Hz: at least {need:.4g} Hz is needed{hint}")
    # (a record sampled at exactly MAX_RATE gives a rate a few ulp above it from its time stamps)
    if not rate <= MAX_RATE * (1 + 1e-9):
        # (fix_rate says what to do about a rate too low: here the rate is to come down)
        raise error(f"{where}: the sample rate {rate:.10g} Hz is beyond any gripper sensor (at most {MAX_RATE:.0e} "
                    f"Hz){': t must be in seconds' if fix_rate is None else ': lower it'}")


def _time_axis(t: np.ndarray, where: str, gripper: GripperParams,
               readings: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """The uniform grid of the time stamps ``t`` and its step; ``readings`` (n, m), the other
    measured columns, tell a duplicated row from a time stamp repeated by rounding."""
    n = len(t)
    if n < MIN_SAMPLES:
        check_sampling(n, math.inf, gripper, where=where)
    with np.errstate(all="ignore"):
        d = np.diff(t)
        span = float(t[-1] - t[0])
    if not (np.isfinite(d).all() and math.isfinite(span)):
        raise InputError(f"{where}: the time stamps are too large (|t| up to {float(np.max(np.abs(t))):.3g} s): "
                         "t must be in seconds")
    resolution = float(np.spacing(np.max(np.abs(t))))  # what a float resolves at the stamps' magnitude
    if span > 0 and resolution > 2 * TIME_JITTER * span / (n - 1):  # (rounding: half of it)
        raise InputError(f"{where}: t reaches {float(np.max(np.abs(t))):.6g} s, where a float resolves only "
                         f"{resolution:.2g} s, too coarse for the step of ~{span / (n - 1):.3g} s (the stamps jitter "
                         "or repeat): subtract the start time (t - t[0]) before writing the record")
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        if span == 0:
            raise InputError(f"{where}: t is {t[0]:.9g} s on every row: the column t must hold each sample's time "
                             "in seconds")
        step = span / (n - 1)
        if (d[i] == 0 and not np.any(d < 0) and float(np.min(d[d > 0])) > 1.5 * step
                and (readings is None or not np.array_equal(readings[i], readings[i + 1]))):
            # not a duplicated row: distinct samples whose stamps were printed with too few digits
            # (the stamps advance by a quantum coarser than the step, and repeat in between)
            repeats = int(np.count_nonzero(d == 0))
            raise InputError(f"{where}: t = {t[i]:.9g} s repeats at rows {i + 1} and {i + 2} with different "
                             f"readings ({repeats} repeated stamp(s) in all): the time stamps were written with too "
                             f"few digits for the step of ~{step:.3g} s; write t with more digits (e.g. "
                             "float_format='%.17g') or rebuild it as t0 + i / rate (do not drop these rows)")
        raise InputError(f"{where}: the time axis must increase strictly: t = {t[i + 1]:.9g} s at row {i + 2} "
                         f"follows t = {t[i]:.9g} s; sort by t and drop duplicate rows")
    # the grid t0 + i dt through the first and last stamps, computed on t scaled to [0, 1] (no
    # overflow or underflow whatever the unit)
    i_idx = np.arange(n, dtype=float)
    u = (t - t[0]) / span
    frac = i_idx / (n - 1)
    dev = np.abs(u - frac)
    worst = int(np.argmax(dev))
    dt = span / (n - 1)
    step = 1.0 / (n - 1)  # dt on the [0, 1] scale
    if dev[worst] > TIME_JITTER * step:
        # a gap (rows missing) is named as such, in steps of the typical (median) spacing: the grid
        # through the end stamps has a step stretched by the gap
        d = np.diff(u)
        typical = float(np.median(d))
        j = int(np.argmax(d))
        steps = d[j] / typical
        regular = np.mean(np.abs(d - typical) > TIME_JITTER * typical) < 0.01  # not a jittered clock
        if steps > 1.5 and abs(steps - round(steps)) < TIME_JITTER and regular:
            raise InputError(
                f"{where}: the time axis has a gap: t jumps from {t[j]:.9g} s (row {j + 1}) to {t[j + 1]:.9g} s "
                f"(row {j + 2}), {steps:.3g} steps of {typical * span:.6g} s: about "
                f"{max(round(steps) - 1, 1)} sample(s) missing; cut the record at the gap, or "
                "resample onto a uniform grid first")
        raise InputError(
            f"{where}: the time axis is not uniformly sampled: t = {t[worst]:.9g} s at row {worst + 1} lies "
            f"{dev[worst] / step:.2g} steps off the grid of step {dt:.6g} s (jitter, or a change of rate, above "
            f"{TIME_JITTER:g} step); resample onto a uniform grid first")
    with np.errstate(all="ignore"):
        rate = 1.0 / dt
    check_sampling(n, rate, gripper, where=where)
    grid = t[0] + span * frac
    return grid, float(dt)


def check_signals(theta: np.ndarray | None, tau: np.ndarray | None, gripper: GripperParams | None = None, *,
                  where: str, error: type[MicrogripError] = InputError, advice: str | None = None) -> None:
    """The one check of magnitudes: angles within :func:`angle_limit`, torques within
    :func:`torque_limit` (``theta``, ``tau``: (n, 2) arrays, either may be None).

    ``advice`` ends the message (default: the unit each must be in).
    """
    g = check_gripper(gripper)
    th_max, tau_max = angle_limit(g), torque_limit(g)
    if theta is not None:
        for j, name in enumerate(("theta2", "theta4")):
            peak = float(np.max(np.abs(theta[:, j]))) if len(theta) else 0.0
            if peak > th_max:
                tail = advice if advice is not None else ": angles must be in rad, not degrees or microradians"
                raise error(f"{where}: {name} reaches {peak:.3g}, beyond what the jaws can move (|theta| <= "
                            f"{th_max:.3g} rad; the jaws meet near {th_max / 2:.2g} rad each){tail}")
    if tau is not None:
        for j, name in enumerate(("tau2", "tau4")):
            peak = float(np.max(np.abs(tau[:, j]))) if len(tau) else 0.0
            if peak > tau_max:
                tail = advice if advice is not None else ": torques must be in N m"
                raise error(f"{where}: {name} reaches {peak:.3g}, far beyond what the comb drives deliver (~1e-9 N m; "
                            f"{tau_max:.2g} N m would bend a free jaw by 1 rad){tail}")


def record_from_frame(data: pd.DataFrame, *, gripper: GripperParams | None = None,
                      source: str = "<DataFrame>") -> Record:
    """Validate a measurement table and return it as a :class:`Record`.

    Parameters
    ----------
    data : pandas.DataFrame
        Columns :data:`MEASURED_COLUMNS` (SI), optionally :data:`DERIVATIVE_COLUMNS` (all four, or
        they are ignored) and truth columns ending in ``_true``; other columns are ignored. Not
        modified.
    gripper : GripperParams, optional
        The gripper the record comes from (sets the plausible angle, torque and rate limits); the
        paper's by default.
    source : str
        For messages: where the data came from.

    Raises
    ------
    InputError
        Missing or non-numeric columns, NaN/inf, a bad time axis, implausible magnitudes.
    """
    return _record(data, gripper, source, None)


_UNIT_SUFFIX = re.compile(r"\s*[\(\[].*$")


def _record(data, gripper: GripperParams | None, source: str, sep: str | None) -> Record:
    g = check_gripper(gripper)
    if not isinstance(data, pd.DataFrame):
        raise InputError(f"a record must be a pandas DataFrame with columns {', '.join(MEASURED_COLUMNS)}, "
                         f"got {type(data).__name__}")
    if isinstance(data.columns, pd.MultiIndex):
        raise InputError(f"{source}: the columns are a MultiIndex ({data.columns.nlevels} level(s)); give one level "
                         f"named {', '.join(MEASURED_COLUMNS)}, e.g. data.columns.get_level_values(0)")
    cols = [c.strip() if isinstance(c, str) else str(c) for c in data.columns]
    dup = sorted(c for c, k in Counter(cols).items() if k > 1)
    if dup:
        raise InputError(f"{source}: column(s) {', '.join(dup[:5])} appear more than once; keep one of each")
    frame = data if cols == list(data.columns) else data.set_axis(cols, axis=1)
    missing = [c for c in MEASURED_COLUMNS if c not in cols]
    if missing:
        # a near miss: other case, spaces, or a unit in the name ("t (s)", "theta2 [rad]")
        stripped = {_UNIT_SUFFIX.sub("", c).strip().lower(): c for c in cols}
        near = [stripped[m] for m in missing if m in stripped]
        hint = (f" (found {', '.join(map(repr, near))}: name the columns exactly {', '.join(MEASURED_COLUMNS)}, "
                "lower case, no units in the name)") if near else ""
        index = [str(n) for n in data.index.names if n is not None and str(n).strip() in missing]
        if index:
            hint += f" ({', '.join(index)} is the frame's index: data.reset_index() makes it a column)"
        shown = ", ".join(c if len(c) <= 30 else c[:27] + "..." for c in cols[:12])
        raise InputError(f"{source}: missing column(s) {', '.join(missing)}; a measurement record needs "
                         f"{', '.join(MEASURED_COLUMNS)} (s, rad, rad, N m, N m){hint}; it has "
                         f"{shown}{' ...' if len(cols) > 12 else ''}")
    vals = {c: _numeric(frame, c, source, sep) for c in MEASURED_COLUMNS}
    t, dt = _time_axis(vals["t"], source, g, np.column_stack([vals[c] for c in MEASURED_COLUMNS[1:]]))
    theta = np.column_stack([vals["theta2"], vals["theta4"]])
    tau = np.column_stack([vals["tau2"], vals["tau4"]])
    check_signals(theta, tau, g, where=source)
    rates = accelerations = None
    if all(c in cols for c in DERIVATIVE_COLUMNS):
        d = {c: _numeric(frame, c, source, sep) for c in DERIVATIVE_COLUMNS}
        rates = np.column_stack([d["theta2_dot"], d["theta4_dot"]])
        accelerations = np.column_stack([d["theta2_ddot"], d["theta4_ddot"]])
    truth = {}
    for c in cols:
        if c.endswith(TRUTH_SUFFIX) and len(c) > len(TRUTH_SUFFIX) and c not in MEASURED_COLUMNS:
            # truth is never estimated from: a column that is not all finite numbers is left out
            try:
                col = _numeric(frame, c, source, sep)
            except InputError:
                continue
            truth[c[: -len(TRUTH_SUFFIX)]] = col
    attrs = dict(data.attrs) if isinstance(data.attrs, dict) else {}
    return Record(t, theta, tau, dt, rates, accelerations, truth, source, attrs)


def _record_column(name: str) -> bool:
    """The columns a record reads: the measured ones, the sensors' derivatives, truth."""
    return name in MEASURED_COLUMNS or name in DERIVATIVE_COLUMNS or (
        name.endswith(TRUTH_SUFFIX) and len(name) > len(TRUTH_SUFFIX))


def read_record(path: str | Path, *, gripper: GripperParams | None = None) -> Record:
    """Read and validate a measurement CSV file (see :func:`record_from_frame`)."""
    df, sep = _read_table(path, "a measurement record", _record_column, MEASURED_COLUMNS)
    return _record(df, gripper, str(path), sep)


def _timed_columns(path: str | Path, names: tuple[str, ...], units: str, what: str) -> tuple[np.ndarray, ...]:
    """``t`` (s, >= 2 samples, strictly increasing) and the columns ``names`` of a CSV file, each
    numeric and finite (one :class:`InputError` line otherwise)."""
    where = str(path)
    cols = ("t", *names)
    df, sep = _read_table(path, what, lambda c: c in cols, cols)
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise InputError(f"{where}: missing column(s) {', '.join(missing)}; {what} needs {', '.join(cols)} "
                         f"({units}); it has {', '.join(map(str, df.columns[:12]))}")
    vals = tuple(_numeric(df, c, where, sep) for c in cols)
    t = vals[0]
    if len(t) < 2:
        raise InputError(f"{where}: {what} needs at least 2 samples, got {len(t)}")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise InputError(f"{where}: the time axis must increase strictly: t = {t[i + 1]:.9g} s at row {i + 2} "
                         f"follows t = {t[i]:.9g} s")
    return vals


def read_torques(path: str | Path, *, gripper: GripperParams | None = None) -> TorqueRecord:
    """Read a torque file with columns ``t`` (s, strictly increasing), ``tau2``, ``tau4`` (N m)."""
    g = check_gripper(gripper)
    t, tau2, tau4 = _timed_columns(path, ("tau2", "tau4"), "s, N m, N m", "a torque file")
    tau = np.column_stack([tau2, tau4])
    check_signals(None, tau, g, where=str(path))
    return TorqueRecord(t, tau, str(path))


def read_dither(path: str | Path, *, gripper: GripperParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a safe-grip dither file (``microgrip design --controller safe-grip``): columns ``t``
    (s, strictly increasing) and ``tau2_dither`` (N m, within :func:`torque_limit`); returns both."""
    g = check_gripper(gripper)
    t, dither = _timed_columns(path, ("tau2_dither",), "s, N m", "a dither file")
    check_signals(None, np.column_stack([dither, np.zeros_like(dither)]), g, where=str(path))
    return t, dither


# ------------------------------------------------------------------------------------ writing
def _resolve(p: Path) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError, ValueError):  # a symlink loop, an unreadable folder
        return Path(os.path.abspath(p))


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists() and os.path.samefile(a, b):
            return True
    except (OSError, ValueError):
        pass
    return _resolve(a) == _resolve(b)


def _folder_problem(folder: Path) -> str | None:
    """Why nothing can be written in ``folder`` (which should exist), or None."""
    for anc in [folder, *folder.parents]:
        try:
            st = anc.stat()
        except (FileNotFoundError, NotADirectoryError):
            continue
        except (OSError, ValueError) as exc:
            return f"{anc} cannot be used ({getattr(exc, 'strerror', None) or exc})"
        if not stat.S_ISDIR(st.st_mode):
            return f"{anc} is a file, not a folder"
        break
    return None


def check_output(path: str | Path, inputs: Iterable[str | Path] = (), what: str = "output file") -> Path:
    """``path`` as a Path if an output may be written there, else one :class:`SettingError` line:
    it is one of ``inputs`` (under any spelling, or through a link), a folder, not a regular file
    (a device, a pipe), under a regular file, in a missing or unwritable folder."""
    path = _path(path, what, SettingError)
    if str(path) == "" or Path(path).name in ("", ".", ".."):
        raise SettingError(f"{what} {str(path)!r} is not a file name")
    path = Path(path)
    for inp in inputs:
        if inp is not None and _same_file(path, Path(inp)):
            raise SettingError(f"{what} {path} is also an input: choose another file name "
                               "(inputs are never overwritten)")
    try:
        st = path.stat()
    except (OSError, ValueError):
        st = None
    if st is not None and stat.S_ISDIR(st.st_mode):
        raise SettingError(f"{what} {path} is a folder: give a file name, e.g. {path / 'out.csv'}")
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise SettingError(f"{what} {path} exists and is not a regular file (a device, pipe or socket): "
                           "give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    problem = _folder_problem(parent)
    if problem:
        raise SettingError(f"{what} {path}: {problem}")
    if not parent.is_dir():
        raise SettingError(f"{what} {path}: the folder {parent} does not exist (create it first)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SettingError(f"{what} {path}: the folder {parent} is not writable")
    try:  # known before the work, not at the rename after it
        name_max = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        name_max = 255
    size = len(os.fsencode(path.name))
    if size > name_max:
        shown = path.name if len(path.name) <= 40 else path.name[:37] + "..."
        raise SettingError(f"{what} {shown}: the file name is {size} bytes long, more than the {name_max} its folder "
                           "allows: choose a shorter name")
    return path


def _tmp_prefix(path: Path) -> str:
    return f".{path.name[:60]}."  # a temporary name stays within the file system's name limit


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def write_all(outputs: Sequence[tuple[object, str | Path]], *, inputs: Iterable[str | Path] = (),
              what: str = "output file") -> list[Path]:
    """Write several outputs all or nothing: each ``(obj, path)`` (a DataFrame as CSV, anything
    else as JSON) goes to a temporary file in its folder; only when all are complete are they
    renamed into place. Any failure (a check of :func:`check_output`, a full disk, a read-only file
    system, a permission refused at write time) is one :class:`SettingError` line and leaves no
    new file behind.
    """
    inputs = [i for i in inputs if i is not None]
    if not all(isinstance(o, (tuple, list)) and len(o) == 2 for o in outputs):
        raise SettingError(f"write_all needs (object, path) pairs, got {_show(list(outputs))}")
    paths = [check_output(path, inputs, what) for _, path in outputs]
    for i, a in enumerate(paths):
        for b in paths[:i]:
            if _same_file(a, b):
                raise SettingError(f"{what} {a} would be written twice (two outputs share the name): choose "
                                   "another file name")
    staged: list[tuple[str, Path]] = []
    try:
        for (obj, _), path in zip(outputs, paths, strict=True):
            parent = path.parent if str(path.parent) else Path(".")
            try:
                fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path), suffix=".tmp", dir=parent)
            except OSError as exc:
                raise SettingError(f"{what} {path}: cannot write in {parent} ({_reason(exc)})") from None
            staged.append((tmp, path))
            try:
                with os.fdopen(fd, "w", newline="", encoding="utf-8") as fh:
                    if isinstance(obj, pd.DataFrame):
                        obj.to_csv(fh, index=False, float_format="%.17g")
                    else:
                        fh.write(json.dumps(_jsonable(obj), indent=2, sort_keys=False, allow_nan=False) + "\n")
                os.chmod(tmp, _mode(path))
            except OSError as exc:
                raise SettingError(f"{what} {path}: cannot write ({_reason(exc)})") from None
        placed: list[Path] = []
        try:
            for tmp, path in staged:
                existed = path.exists()
                os.replace(tmp, path)
                if not existed:
                    placed.append(path)
        except BaseException as exc:  # an OS error, or Ctrl-C / SIGTERM between two renames
            for q in placed:  # all or nothing: the outputs already renamed go again
                with _suppress_os():
                    q.unlink()
            if isinstance(exc, OSError):
                raise SettingError(f"{what} {path}: cannot write ({_reason(exc)})") from None
            raise
    finally:
        for tmp, _ in staged:
            with _suppress_os():
                if os.path.lexists(tmp):
                    os.unlink(tmp)
    return paths


def _mode(path: Path) -> int:
    """The permissions an output gets: those of the file it replaces, else what the umask gives a
    new file (a temporary file is created 0600)."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


@contextmanager
def _suppress_os():
    try:
        yield
    except OSError:
        pass


def write_csv(table: pd.DataFrame, path: str | Path, *, inputs: Iterable[str | Path] = (),
              what: str = "output file") -> Path:
    """Write ``table`` to ``path`` atomically (a temporary file renamed into place).

    Refuses to write onto any of ``inputs``, into a folder that does not exist or is not
    writable, or onto a folder; raises :class:`SettingError` with one line saying which.
    Floats are written with 17 significant digits (they round-trip exactly).
    """
    if not isinstance(table, pd.DataFrame):
        raise SettingError(f"write_csv needs a pandas DataFrame, got {type(table).__name__}")
    return write_all([(table, path)], inputs=inputs, what=what)[0]


def write_json(obj, path: str | Path, *, inputs: Iterable[str | Path] = (), what: str = "output file") -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (see :func:`write_csv`)."""
    if isinstance(obj, pd.DataFrame):
        obj = obj.to_dict(orient="list")
    return write_all([(obj, path)], inputs=inputs, what=what)[0]


def _jsonable(v):
    """Plain JSON values: numpy scalars and arrays as numbers and lists, NaN/inf as null."""
    if isinstance(v, Mapping):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    return str(v)


def check_folder(path: str | Path, *, what: str = "output folder", inputs: Iterable[str | Path] = ()) -> Path:
    """``path`` as a Path if it is, or can be created as, a folder for outputs; else one
    :class:`SettingError` line (it or a parent is a file, it is an input, its nearest existing
    parent is not writable). Nothing is created."""
    p = _path(path, what, SettingError)
    if str(p) == "":
        raise SettingError(f"{what} '' is not a folder name")
    for inp in inputs:
        if inp is not None and _same_file(p, Path(inp)):
            raise SettingError(f"{what} {p} is also an input: choose another folder")
    problem = _folder_problem(p)
    if problem:
        raise SettingError(f"{what} {p}: {problem}")
    anchor = next((a for a in [p, *p.parents] if a.is_dir()), Path("."))
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise SettingError(f"{what} {p}: {anchor} is not writable")
    return p


def output_folder(path: str | Path, *, what: str = "output folder") -> Path:
    """Create ``path`` (and its parents) as a folder for outputs; one line if it is a file or unwritable."""
    p = check_folder(path, what=what)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SettingError(f"{what} {p}: cannot create it ({_reason(exc)})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise SettingError(f"{what} {p} is not writable")
    return p


@contextmanager
def staged_folder(path: str | Path, *, what: str = "output folder",
                  inputs: Iterable[str | Path] = ()) -> Iterator[Path]:
    """A temporary folder to write outputs into; when the block ends without an error, its files are
    moved into ``path`` (created then), so a failure leaves neither ``path`` nor any output.

    Raises :class:`SettingError` (one line) when ``path`` cannot be a folder or cannot be written.
    """
    p = check_folder(path, what=what, inputs=inputs)
    anchor = next((a for a in [p, *p.parents] if a.is_dir()), Path("."))
    try:
        stage = Path(tempfile.mkdtemp(prefix=_tmp_prefix(p if p.name else Path("out")), suffix=".tmp", dir=anchor))
    except OSError as exc:
        raise SettingError(f"{what} {p}: cannot write in {anchor} ({_reason(exc)})") from None
    try:
        yield stage
        created = [a for a in [p, *p.parents] if not a.exists()]
        placed: list[Path] = []
        try:
            p.mkdir(parents=True, exist_ok=True)
            for f in sorted(stage.iterdir()):
                target = p / f.name
                existed = target.exists()
                os.replace(f, target)
                if not existed:
                    placed.append(target)
        except BaseException as exc:  # an OS error, or Ctrl-C / SIGTERM while moving the files
            for q in placed:
                with _suppress_os():
                    shutil.rmtree(q) if q.is_dir() else q.unlink()
            for a in created:  # innermost first
                with _suppress_os():
                    a.rmdir()
            if isinstance(exc, OSError):
                raise SettingError(f"{what} {p}: cannot write ({_reason(exc)})") from None
            raise
    finally:
        shutil.rmtree(stage, ignore_errors=True)
