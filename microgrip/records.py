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
the file is a readable CSV (comma, semicolon or tab separated, UTF-8); every measured column is
present, numeric and finite; the time axis increases strictly and is uniform (each stamp within
:data:`TIME_JITTER` of a step from the regular grid: rounding in printed time stamps is accepted,
gaps are not); the sample rate resolves the jaws' resonance (and the message suggests the time
unit when it does not: milliseconds are the usual mistake); angles and torques have magnitudes the
gripper can produce (radians, newton metres).

Outputs: :func:`write_csv` and :func:`write_json` write through a temporary file in the target
folder and rename it into place, so an output is either complete or absent; they refuse to write
onto an input file and say so when the target is a folder, lies under a regular file or cannot be
written.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pandas as pd

from .errors import InputError, SettingError
from .params import GripperParams

__all__ = [
    "Record",
    "TorqueRecord",
    "MEASURED_COLUMNS",
    "DERIVATIVE_COLUMNS",
    "TRUTH_SUFFIX",
    "TIME_JITTER",
    "MIN_SAMPLES",
    "record_from_frame",
    "read_record",
    "read_torques",
    "read_table",
    "write_csv",
    "write_json",
    "output_folder",
    "check_output",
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
_DELIMITERS = ",;\t|"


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


@dataclass(frozen=True, eq=False)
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
        for name in ("t", "theta", "tau", "rates", "accelerations"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _frozen(v))
        object.__setattr__(self, "truth", MappingProxyType({k: _frozen(v) for k, v in self.truth.items()}))
        object.__setattr__(self, "attrs", MappingProxyType(dict(self.attrs)))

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
        if not (0 <= start < stop <= self.n) or stop - start < 2:
            raise SettingError(f"Record.window({start}, {stop}) must lie within 0..{self.n} and hold >= 2 samples")
        sl = slice(start, stop)
        return Record(self.t[sl], self.theta[sl], self.tau[sl], self.dt,
                      None if self.rates is None else self.rates[sl],
                      None if self.accelerations is None else self.accelerations[sl],
                      {k: v[sl] for k, v in self.truth.items()}, self.source, self.attrs)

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
        object.__setattr__(self, "t", _frozen(self.t))
        object.__setattr__(self, "tau", _frozen(self.tau))


# ------------------------------------------------------------------------------------ reading
def _sniff_delimiter(first_line: str) -> str:
    counts = {d: first_line.count(d) for d in _DELIMITERS}
    best = max(counts, key=counts.get)
    if counts[best] > 0:
        return best
    return ","


def read_table(path: str | Path, what: str) -> pd.DataFrame:
    """Read a CSV file (comma, semicolon, tab or bar separated, UTF-8) as strings-or-numbers.

    Raises :class:`InputError` when ``path`` is missing, a folder, empty, binary or not CSV.
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p} is a folder, not {what}: give the CSV file's path")
    if not p.exists():
        raise InputError(f"{p}: no such file ({what})")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    if b"\x00" in raw[:4096]:
        raise InputError(f"{p}: not a text file ({what} must be a CSV text file)")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{p}: not UTF-8 text ({what} must be a UTF-8 CSV file)") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{p}: the file is empty ({what} needs a header line and data rows)")
    sep = _sniff_delimiter(lines[0])
    try:
        df = pd.read_csv(io.StringIO(text), sep=sep, comment="#", skipinitialspace=True,
                         dtype=str, keep_default_na=False, quoting=csv.QUOTE_MINIMAL)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, csv.Error, ValueError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{p}: not a readable CSV file ({first})") from None
    df.columns = [str(c).strip() for c in df.columns]
    dup = sorted({c for c in df.columns if list(df.columns).count(c) > 1})
    if dup:
        raise InputError(f"{p}: column(s) {', '.join(dup)} appear more than once; keep one of each")
    if len(df) == 0:
        raise InputError(f"{p}: no data rows after the header ({what} needs samples)")
    return df


def _numeric(df: pd.DataFrame, name: str, where: str) -> np.ndarray:
    col = df[name]
    if col.dtype == object or pd.api.types.is_string_dtype(col):
        text = col.astype(str).str.strip()
        vals = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float)
        bad = np.isnan(vals) & ~text.str.lower().isin(["nan"]).to_numpy()
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{where}: column {name} row {i + 1}: {text.iloc[i]!r} is not a number")
    else:
        try:
            vals = col.to_numpy(dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{where}: column {name} is not numeric") from None
    bad = ~np.isfinite(vals)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{where}: column {name} holds {int(bad.sum())} NaN or infinite value(s), first at "
                         f"row {i + 1}: drop or interpolate them before estimating")
    return vals


def _time_axis(t: np.ndarray, where: str, gripper: GripperParams) -> tuple[np.ndarray, float]:
    n = len(t)
    if n < MIN_SAMPLES:
        raise InputError(f"{where}: {n} sample(s); a record needs at least {MIN_SAMPLES}")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise InputError(f"{where}: the time axis must increase strictly: t = {t[i + 1]:.9g} s at row {i + 2} "
                         f"follows t = {t[i]:.9g} s; sort by t and drop duplicate rows")
    i_idx = np.arange(n, dtype=float)
    t0 = float(t[0])
    dt = float(t[-1] - t[0]) / (n - 1)
    dev = np.abs(t - (t0 + dt * i_idx))
    worst = int(np.argmax(dev))
    if dev[worst] > TIME_JITTER * dt:
        raise InputError(
            f"{where}: the time axis is not uniformly sampled: t = {t[worst]:.9g} s at row {worst + 1} lies "
            f"{dev[worst] / dt:.2g} steps off the grid of step {dt:.6g} s (a gap or a jitter above "
            f"{TIME_JITTER:g} step); resample onto a uniform grid first")
    rate = 1.0 / dt
    need = min_rate(gripper)
    if rate < need:
        hint = ""
        for factor, unit in ((1e3, "milliseconds"), (1e6, "microseconds")):
            if rate * factor >= need:
                hint = f"; if t is in {unit}, divide it by {factor:.0e} (t must be in seconds)"
                break
        raise InputError(
            f"{where}: the sample rate {rate:.4g} Hz (step {dt:.4g} s) cannot resolve the jaws' resonance "
            f"at {need / 2:.0f} Hz: at least {need:.0f} Hz is needed{hint}")
    return t0 + dt * i_idx, float(dt)


def _check_magnitudes(theta: np.ndarray, tau: np.ndarray, where: str, gripper: GripperParams) -> None:
    th_max, tau_max = angle_limit(gripper), torque_limit(gripper)
    for j, name in enumerate(("theta2", "theta4")):
        peak = float(np.max(np.abs(theta[:, j])))
        if peak > th_max:
            raise InputError(
                f"{where}: {name} reaches {peak:.3g}, beyond what the jaws can move (|theta| <= {th_max:.3g} rad; "
                f"the jaws meet near {th_max / 2:.2g} rad each): angles must be in rad, not degrees or microradians")
    for j, name in enumerate(("tau2", "tau4")):
        peak = float(np.max(np.abs(tau[:, j])))
        if peak > tau_max:
            raise InputError(
                f"{where}: {name} reaches {peak:.3g}, far beyond what the comb drives deliver (~1e-9 N m; "
                f"{tau_max:.2g} N m would bend a free jaw by 1 rad): torques must be in N m")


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
    g = gripper if gripper is not None else GripperParams()
    if not isinstance(data, pd.DataFrame):
        raise InputError(f"a record must be a pandas DataFrame with columns {', '.join(MEASURED_COLUMNS)}, "
                         f"got {type(data).__name__}")
    cols = [str(c) for c in data.columns]
    missing = [c for c in MEASURED_COLUMNS if c not in cols]
    if missing:
        stripped = {c.strip().lower(): c for c in cols}
        near = [stripped[m] for m in missing if m in stripped]
        hint = f" (found {', '.join(map(repr, near))}: check spelling and spaces)" if near else ""
        raise InputError(f"{source}: missing column(s) {', '.join(missing)}; a measurement record needs "
                         f"{', '.join(MEASURED_COLUMNS)} (s, rad, rad, N m, N m){hint}; it has "
                         f"{', '.join(cols[:12])}{' ...' if len(cols) > 12 else ''}")
    vals = {c: _numeric(data, c, source) for c in MEASURED_COLUMNS}
    t, dt = _time_axis(vals["t"], source, g)
    theta = np.column_stack([vals["theta2"], vals["theta4"]])
    tau = np.column_stack([vals["tau2"], vals["tau4"]])
    _check_magnitudes(theta, tau, source, g)
    rates = accelerations = None
    if all(c in cols for c in DERIVATIVE_COLUMNS):
        d = {c: _numeric(data, c, source) for c in DERIVATIVE_COLUMNS}
        rates = np.column_stack([d["theta2_dot"], d["theta4_dot"]])
        accelerations = np.column_stack([d["theta2_ddot"], d["theta4_ddot"]])
    truth = {}
    for c in cols:
        if c.endswith(TRUTH_SUFFIX) and len(c) > len(TRUTH_SUFFIX):
            col = pd.to_numeric(data[c], errors="coerce").to_numpy(dtype=float)
            truth[c[: -len(TRUTH_SUFFIX)]] = col
    attrs = dict(data.attrs) if isinstance(data.attrs, dict) else {}
    return Record(t, theta, tau, dt, rates, accelerations, truth, source, attrs)


def read_record(path: str | Path, *, gripper: GripperParams | None = None) -> Record:
    """Read and validate a measurement CSV file (see :func:`record_from_frame`)."""
    df = read_table(path, "a measurement record")
    return record_from_frame(df, gripper=gripper, source=str(path))


def read_torques(path: str | Path, *, gripper: GripperParams | None = None) -> TorqueRecord:
    """Read a torque file with columns ``t`` (s, strictly increasing), ``tau2``, ``tau4`` (N m)."""
    g = gripper if gripper is not None else GripperParams()
    where = str(path)
    df = read_table(path, "a torque file")
    missing = [c for c in ("t", "tau2", "tau4") if c not in df.columns]
    if missing:
        raise InputError(f"{where}: missing column(s) {', '.join(missing)}; a torque file needs t, tau2, tau4 "
                         f"(s, N m, N m); it has {', '.join(map(str, df.columns[:12]))}")
    t, tau2, tau4 = (_numeric(df, c, where) for c in ("t", "tau2", "tau4"))
    if len(t) < 2:
        raise InputError(f"{where}: a torque file needs at least 2 samples, got {len(t)}")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.argmax(d <= 0))
        raise InputError(f"{where}: the time axis must increase strictly: t = {t[i + 1]:.9g} s at row {i + 2} "
                         f"follows t = {t[i]:.9g} s")
    tau = np.column_stack([tau2, tau4])
    limit = torque_limit(g)
    peak = float(np.max(np.abs(tau)))
    if peak > limit:
        raise InputError(f"{where}: a torque reaches {peak:.3g}, far beyond what the comb drives deliver "
                         f"(~1e-9 N m; {limit:.2g} N m bends a free jaw by 1 rad): torques must be in N m")
    return TorqueRecord(t, tau, where)


# ------------------------------------------------------------------------------------ writing
def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def check_output(path: str | Path, inputs: Iterable[str | Path] = (), what: str = "output file") -> Path:
    """``path`` as a Path if an output may be written there, else one :class:`SettingError` line:
    it is one of ``inputs``, a folder, under a regular file, in a missing or unwritable folder."""
    path = Path(path)
    if str(path) == "" or path.name in ("", ".", ".."):
        raise SettingError(f"{what} {str(path)!r} is not a file name")
    for inp in inputs:
        if inp is not None and (_same_file(path, Path(inp)) or path.resolve() == Path(inp).resolve()):
            raise SettingError(f"{what} {path} is also an input: choose another file name "
                               "(inputs are never overwritten)")
    if path.is_dir():
        raise SettingError(f"{what} {path} is a folder: give a file name, e.g. {path / 'out.csv'}")
    parent = path.parent if str(path.parent) else Path(".")
    for anc in [parent, *parent.parents]:
        if anc.exists() and not anc.is_dir():
            raise SettingError(f"{what} {path}: {anc} is a file, not a folder")
        if anc.exists():
            break
    if not parent.exists():
        raise SettingError(f"{what} {path}: the folder {parent} does not exist (create it first)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise SettingError(f"{what} {path}: the folder {parent} is not writable")
    return path


def _atomic(path: Path, write, what: str, binary: bool = False) -> None:
    parent = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise SettingError(f"{what} {path}: cannot write in {parent} ({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", newline="" if not binary else None) as fh:
            write(fh)
        os.replace(tmp, path)
    except OSError as exc:
        raise SettingError(f"{what} {path}: cannot write ({exc.strerror or exc})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_csv(table: pd.DataFrame, path: str | Path, *, inputs: Iterable[str | Path] = (),
              what: str = "output file") -> Path:
    """Write ``table`` to ``path`` atomically (a temporary file renamed into place).

    Refuses to write onto any of ``inputs``, into a folder that does not exist or is not
    writable, or onto a folder; raises :class:`SettingError` with one line saying which.
    Floats are written with 17 significant digits (they round-trip exactly).
    """
    p = check_output(Path(path), inputs, what)
    _atomic(p, lambda fh: table.to_csv(fh, index=False, float_format="%.17g"), what)
    return p


def write_json(obj, path: str | Path, *, inputs: Iterable[str | Path] = (), what: str = "output file") -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (see :func:`write_csv`)."""
    p = check_output(Path(path), inputs, what)
    text = json.dumps(_jsonable(obj), indent=2, sort_keys=False, allow_nan=False)
    _atomic(p, lambda fh: fh.write(text + "\n"), what)
    return p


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


def output_folder(path: str | Path, *, what: str = "output folder") -> Path:
    """Create ``path`` (and its parents) as a folder for outputs; one line if it is a file or unwritable."""
    p = Path(path)
    for anc in [p, *p.parents]:
        if anc.exists() and not anc.is_dir():
            raise SettingError(f"{what} {p}: {anc} is a file, not a folder")
        if anc.exists():
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SettingError(f"{what} {p}: cannot create it ({exc.strerror or exc})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise SettingError(f"{what} {p} is not writable")
    return p
