"""Physical parameters of the gripper and of the sample, in SI units.

Everything here is a frozen dataclass validated on construction, so a bad value fails where it is
written, with the name of the field, not deep inside a solver. python-control's ``params`` dicts
are produced only at the boundary (:meth:`Tissue.as_params`). The tissue models live in
:mod:`microgrip.tissue`; ``Tissue`` is the paper's Kelvin-Voigt model
(:class:`~microgrip.tissue.KelvinVoigt`) under its historical name.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, fields
from pathlib import Path

import numpy as np

from .errors import InputError, SettingError
from .tissue import KelvinVoigt, TissueModel, model_class
from .validation import number

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = [
    "GripperParams",
    "Tissue",
    "TissueSchedule",
    "PAPER_CASES",
    "paper_case",
    "load_toml",
    "ParameterError",
    "MAX_RESONANCE_HZ",
]


#: A physically impossible or malformed parameter (the message names the field). The historical
#: name of :class:`~microgrip.errors.SettingError`, kept so that existing ``except`` clauses work.
ParameterError = SettingError

#: Highest jaw resonance a gripper may have, Hz: half of :data:`microgrip.records.MAX_RATE`, the
#: fastest sensor (a record must sample at twice it). Beyond it the constants are in the wrong units.
MAX_RESONANCE_HZ = 5e8

#: The paper's Kelvin-Voigt sample (c N s/m, k N/m); see :class:`microgrip.tissue.KelvinVoigt`.
Tissue = KelvinVoigt


def _check_positive(owner: str, name: str, value: float, hi: float | None = None) -> None:
    number(f"{owner}.{name}", value, positive=True, hi=hi, unit="(SI units)")


@dataclass(frozen=True)
class GripperParams:
    """Geometry and jaw dynamics of the micro-gripper (paper Tables 1 and 2).

    Parameters
    ----------
    d : float
        Hinge distance AD, m.
    l : float
        Jaw length AB = CD, m.
    u_hat : float
        Undeformed sample length BC, m.
    I2, I4 : float
        Jaw inertias about their hinges, kg m^2.
    k2, k4 : float
        Flexure-hinge stiffnesses, N m/rad.
    c2, c4 : float
        Flexure-hinge damping, N m s/rad.

    Notes
    -----
    ``th2_hat`` is derived, ``arccos((d - u_hat) / (2 l))``, so the symmetry relation
    ``u_hat = d - 2 l cos th2_hat`` holds exactly (Table 1 prints it rounded to 1.44 rad).
    """

    d: float = 5.47e-4
    l: float = 1.496e-3
    u_hat: float = 150e-6
    I2: float = 1.25e-14
    I4: float = 1.25e-14
    k2: float = 0.30e-6
    k4: float = 0.30e-6
    c2: float = 1.24e-12
    c4: float = 1.24e-12

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_positive("GripperParams", f.name, getattr(self, f.name))
        if self.u_hat >= self.d:
            raise SettingError(
                f"GripperParams.u_hat ({self.u_hat:g} m) must be shorter than the hinge distance "
                f"d ({self.d:g} m): the jaws lean inwards to touch the sample"
            )
        if self.d - self.u_hat >= 2 * self.l:
            raise SettingError(
                f"GripperParams.l ({self.l:g} m) is too short: jaws of length l cannot bridge "
                f"d - u_hat = {self.d - self.u_hat:g} m (need 2 l > d - u_hat)"
            )
        for jaw, k, inertia in (("2", self.k2, self.I2), ("4", self.k4, self.I4)):
            with np.errstate(all="ignore"):
                f = float(np.sqrt(np.float64(k) / inertia) / (2 * math.pi))
            if not f <= MAX_RESONANCE_HZ:
                raise SettingError(
                    f"GripperParams: jaw {jaw} resonates at {f:.3g} Hz (sqrt(k{jaw} / I{jaw}) / 2 pi with k{jaw} = "
                    f"{k:g} N m/rad, I{jaw} = {inertia:g} kg m^2), beyond what any sensor can sample (at most "
                    f"{MAX_RESONANCE_HZ:.0e} Hz): check k{jaw} and I{jaw} (SI units)"
                )

    @property
    def th2_hat(self) -> float:
        """Neutral orientation of jaw AB, rad."""
        return math.acos((self.d - self.u_hat) / (2.0 * self.l))

    @property
    def th4_hat(self) -> float:
        """Neutral orientation of jaw DC, rad (pi - th2_hat by symmetry)."""
        return math.pi - self.th2_hat

    def as_array(self) -> np.ndarray:
        """Packed constants for the compiled kernels (order fixed by ``layout.GP_*``)."""
        a2, a4 = self.th2_hat, self.th4_hat
        return np.array(
            [self.d, self.l, a2, a4, self.u_hat,
             self.I2, self.I4, self.k2, self.k4, self.c2, self.c4,
             math.cos(a2), math.sin(a2), math.cos(a4), math.sin(a4)],
            dtype=float,
        )

    def scaled(self, factor: float, names: tuple[str, ...] = ("I2", "I4", "k2", "k4", "c2", "c4")) -> GripperParams:
        """A copy with the named constants multiplied by ``factor`` (model-mismatch studies)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        for n in names:
            if n not in values:
                raise SettingError(f"GripperParams has no field {n!r}; fields: {sorted(values)}")
            values[n] = values[n] * factor
        return GripperParams(**values)


@dataclass(frozen=True)
class TissueSchedule:
    """Piecewise-constant tissue: ``tissues[i]`` holds from ``times[i]`` until ``times[i+1]``.

    Use it when the jaw slides onto other tissue during a run. ``times[0]`` must be 0. The tissues
    may be of any model of :mod:`microgrip.tissue`, one model throughout the schedule (the
    state of a Zener sample would have no meaning for a Kelvin-Voigt one).
    """

    times: tuple[float, ...]
    tissues: tuple[TissueModel, ...]

    def __post_init__(self) -> None:
        if len(self.times) != len(self.tissues) or not self.times:
            raise SettingError("TissueSchedule needs one start time per tissue (at least one)")
        if self.times[0] != 0.0:
            raise SettingError(f"TissueSchedule.times[0] must be 0.0 s, got {self.times[0]!r}")
        if any(not math.isfinite(t) for t in self.times) or any(
            b <= a for a, b in zip(self.times, self.times[1:], strict=False)
        ):
            raise SettingError(f"TissueSchedule.times must be finite and increasing, got {self.times}")
        for t in self.tissues:
            if not isinstance(t, TissueModel):
                raise ParameterError(f"TissueSchedule.tissues must hold tissue models (Tissue, HuntCrossley, "
                                     f"Zener), got {t!r}")
        models = sorted({t.model for t in self.tissues})
        if len(models) > 1:
            raise ParameterError(f"TissueSchedule mixes tissue models {models}: use one model throughout a "
                                 f"schedule (switch parameters, not models)")

    @classmethod
    def constant(cls, tissue: TissueModel) -> TissueSchedule:
        return cls((0.0,), (tissue,))

    @classmethod
    def switch(cls, first: TissueModel, second: TissueModel, at: float) -> TissueSchedule:
        """``first`` until ``at`` seconds, then ``second``."""
        return cls((0.0, float(at)), (first, second))

    @property
    def model(self) -> str:
        """The tissue model's name (``"kelvin-voigt"``, ``"hunt-crossley"``, ``"zener"``)."""
        return self.tissues[0].model

    def _index(self, t) -> np.ndarray:
        return np.searchsorted(np.asarray(self.times), np.asarray(t, dtype=float), side="right") - 1

    def parameters(self, t: np.ndarray) -> np.ndarray:
        """Packed parameters (``len(t)``, n_params) in effect at each time in ``t`` (SI)."""
        return np.array([tis.as_array() for tis in self.tissues])[self._index(t)]

    def values(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True (c, k) at each time in ``t`` (Kelvin-Voigt schedules; others: :meth:`parameters`)."""
        if self.model != KelvinVoigt.model:
            raise ParameterError(f"TissueSchedule.values gives (c, k) of Kelvin-Voigt tissue; this schedule is "
                                 f"{self.model}: use TissueSchedule.parameters(t)")
        p = self.parameters(t)
        return p[..., 0], p[..., 1]


# The paper's three samples (section 5).
PAPER_CASES: dict[int, Tissue] = {
    1: Tissue(c=8.4e-6, k=2.5e-3),
    2: Tissue(c=8.4e-3, k=2.5e-6),
    3: Tissue(c=8.4e-11, k=2.5e-5),
}


def paper_case(n: int | str) -> Tissue:
    """The paper's sample ``n`` (1, 2 or 3)."""
    try:
        return PAPER_CASES[int(n)]
    except (KeyError, ValueError):
        raise SettingError(f"unknown paper case {n!r}: choose 1, 2 or 3") from None


def read_toml(path: str | Path, what: str = "TOML file") -> dict:
    """The table of the TOML file ``path``: the one reader of TOML files (gripper files, grid files).

    UTF-8 (a BOM is accepted). Each failure is one :class:`InputError` line: missing, a folder, not a
    regular file, unreadable, not UTF-8 (with the offending byte's line), not TOML (with tomllib's
    position).
    """
    import stat

    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise InputError(f"{p}: no such {what}") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{p}: cannot read the {what} ({getattr(exc, 'strerror', None) or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p} is a folder, not a {what} (cannot read a folder): give the TOML file's path")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{p} is not a regular file (a device, pipe or socket); a {what} must be a TOML file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise InputError(f"{p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); a {what} must be "
                         "UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "TOMLDecodeError"
        raise InputError(f"{p}: not valid TOML ({first})") from None


def load_toml(path: str | Path) -> tuple[GripperParams, TissueModel | None]:
    """Read ``[gripper]`` and optional ``[tissue]`` tables from a TOML file.

    Missing gripper fields take the paper's values; unknown keys are an error (no silent typos).
    ``[tissue]`` holds Kelvin-Voigt's ``c, k``, or ``model = "hunt-crossley"`` (``k, b, n``) or
    ``model = "zener"`` (``k_e, k_m, c_m``) and that model's parameters (SI units).
    """
    from .validation import show

    path = Path(path)
    data = read_toml(path, "gripper file")
    unknown = set(data) - {"gripper", "tissue"}
    if unknown:
        raise InputError(f"{path}: unknown table(s) {', '.join(sorted(unknown))}; expected [gripper] and [tissue]")

    def build(cls, key: str, model: str | None = None):
        table = data.get(key, {})
        if not isinstance(table, dict):
            raise InputError(f"{path}: {key} must be a table ([{key}] with name = value lines), got {show(table)}")
        if model is not None:  # [tissue] model = "...": the model's own parameters
            table = {k: v for k, v in table.items() if k != "model"}
        names = [f.name for f in fields(cls) if f.init]
        bad = sorted(set(table) - set(names))
        if bad:
            allowed = ", ".join(names) + ("" if model is None else f" (the {model} model; and model)")
            raise InputError(f"{path}: unknown key(s) {', '.join(bad)} in [{key}]; allowed: {allowed}")
        required = [f.name for f in fields(cls) if f.init and f.default is MISSING and f.default_factory is MISSING]
        absent = [n for n in required if n not in table]
        if absent:
            raise InputError(f"{path}: [{key}] lacks {', '.join(absent)} (SI units)")
        try:
            return cls(**table)
        except SettingError as exc:
            raise InputError(f"{path}: [{key}]: {exc}") from None

    gripper = build(GripperParams, "gripper")
    tissue = None
    if "tissue" in data:
        table = data["tissue"]
        if isinstance(table, dict) and "model" in table:
            try:
                cls = model_class(table["model"])
            except SettingError as exc:
                raise InputError(f"{path}: [tissue] {exc}") from None
            tissue = build(cls, "tissue", model=cls.model)
        else:
            tissue = build(Tissue, "tissue")
    return gripper, tissue
