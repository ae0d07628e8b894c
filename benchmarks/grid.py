"""The benchmark grid: samples x scenarios x estimators x noise levels x seeds, and the profiles.

Everything here is a frozen dataclass, validated on construction (a
:class:`~microgrip.errors.SettingError` names the field; numbers are checked by
:mod:`microgrip.validation`). A :class:`Grid` is a plain value: the harness turns it into tasks, nothing reads global
settings. Three profiles are defined in code (:data:`PROFILES`); a TOML file overrides or extends
one of them (:func:`load_grid`).

TOML format (every key optional; unknown keys are an error)::

    [grid]
    duration_s = 1.0            # simulated time per trajectory, s
    rate_hz = 10000.0           # sample rate, Hz
    snr_db = [inf, 40.0]        # noise levels on theta2, theta4 (dB re their RMS); inf = none
    seeds = [0, 1, 2]           # noise seeds
    paper_cases = [1, 2, 3]     # which of the paper's three samples
    n_random = 5                # random tissues, log-uniform over c_range x k_range
    random_seed = 20240         # their seed (the first n of a larger draw are the same tissues)
    c_range = [1e-10, 1e-2]     # N s/m
    k_range = [1e-6, 1e-2]      # N/m
    scenarios = ["exact-state", "angles-only"]   # select by name (default: all defined)
    estimators = ["rls", "kf"]  # select by label (default: every registered estimator)
    switch_at = 0.5             # tissue-switch instant, fraction of the run
    differentiator_window_s = 0.002   # Savitzky-Golay window for derived derivatives, s
    differentiator_order = 3
    identifiability_threshold = 0.1   # sqrt(CRLB)/value above which a parameter is "not seen"

    [[sample]]                  # extra samples (added to the paper cases and random tissues)
    name = "liver"
    c = 1e-5                    # N s/m
    k = 1e-3                    # N/m

    [[scenario]]                # a new scenario, or a replacement of a built-in one (same name)
    name = "exact-mismatch"
    measurement = "exact-state" # or "angles-only"
    controller = "open-loop"    # or "closed-loop", "digital-grip"
    mismatch = { I2 = 1.05, I4 = 1.05 }   # factors on the estimator's gripper constants
    switch = [2.0, 0.5]         # factors on (c, k) at switch_at (omit for a constant tissue)

    [[estimator]]               # tuning of a registered estimator (or a second labelled variant)
    name = "rls"
    label = "rls-slow"
    settings = { lam = 0.9999 }
    decimate = 1                # feed every n-th sample
    max_seeds = 10              # run on the first n seeds only
    max_random = 10             # run on the paper/user samples and the first n random tissues only
    nees = false                # report NEES (a Kalman filter's covariance is a covariance)
    noise_setting = ""          # setting that receives the known regression noise variance ("r" for kf)
    angle_noise_setting = ""    # setting that receives the known angle noise std ("sigma_theta" for ekf)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from microgrip.controller import OpenLoop, SafeGrip
from microgrip.errors import MicrogripError, SettingError
from microgrip.params import PAPER_CASES, GripperParams, Tissue, TissueSchedule, read_toml
from microgrip.signals import Multisine
from microgrip.validation import choice, flag, integer, number, show

__all__ = [
    "SampleSpec",
    "Excitation",
    "Scenario",
    "EstimatorSpec",
    "Grid",
    "SCENARIOS",
    "TUNING",
    "PAPER_TUNING",
    "QUICK_TUNING",
    "PROFILES",
    "profile",
    "load_grid",
    "random_tissues",
    "MEASUREMENTS",
    "CONTROLLERS",
]

MEASUREMENTS = ("exact-state", "angles-only")
CONTROLLERS = ("open-loop", "closed-loop", "digital-grip")
_MISMATCH_FIELDS = ("I2", "I4", "k2", "k4", "c2", "c4")


def _name(owner: str, value: Any) -> None:
    if not isinstance(value, str) or not value:
        raise SettingError(f"{owner} must be a non-empty string, got {show(value)}")


@dataclass(frozen=True)
class SampleSpec:
    """One sample (Kelvin-Voigt tissue).

    Parameters
    ----------
    name : str
        Label in the tables (``paper-1``, ``random-007``, or the user's).
    c : float
        Damping, N s/m.
    k : float
        Stiffness, N/m.
    kind : {'paper', 'random', 'user'}
        Where it comes from.
    """

    name: str
    c: float
    k: float
    kind: str = "user"

    def __post_init__(self) -> None:
        _name("SampleSpec.name", self.name)
        number("SampleSpec.c", self.c, positive=True, unit="N s/m")
        number("SampleSpec.k", self.k, positive=True, unit="N/m")
        choice("SampleSpec.kind", self.kind, ("paper", "random", "user"))

    @property
    def tissue(self) -> Tissue:
        return Tissue(c=float(self.c), k=float(self.k))


def random_tissues(n: int, seed: int, c_range: tuple[float, float] = (1e-10, 1e-2),
                   k_range: tuple[float, float] = (1e-6, 1e-2)) -> tuple[SampleSpec, ...]:
    """``n`` tissues drawn log-uniformly over ``c_range`` (N s/m) x ``k_range`` (N/m).

    Each tissue takes one row of a ``(n, 2)`` uniform draw from ``numpy.random.default_rng(seed)``,
    so the first tissues of a larger draw are the same tissues.
    """
    u = np.random.default_rng(seed).uniform(size=(n, 2))
    lc = np.log10(c_range)
    lk = np.log10(k_range)
    c = 10.0 ** (lc[0] + u[:, 0] * (lc[1] - lc[0]))
    k = 10.0 ** (lk[0] + u[:, 1] * (lk[1] - lk[0]))
    return tuple(SampleSpec(f"random-{i:03d}", float(ci), float(ki), "random") for i, (ci, ki) in
                 enumerate(zip(c, k, strict=False)))


@dataclass(frozen=True)
class Excitation:
    """A multisine torque (paper: "generic" input torques): ``n`` sines of ``amplitude`` N m each,
    log-spaced over [f_min, f_max] Hz with Schroeder phases, plus ``offset`` N m (negative
    closes jaw 2 onto the sample)."""

    amplitude: float = 2e-10
    f_min: float = 1.0
    f_max: float = 100.0
    n: int = 8
    offset: float = 0.0

    def __post_init__(self) -> None:
        number("Excitation.amplitude", self.amplitude, positive=True, unit="N m")
        f_min = number("Excitation.f_min", self.f_min, positive=True, unit="Hz")
        number("Excitation.f_max", self.f_max, lo=f_min, unit="Hz")
        number("Excitation.offset", self.offset, unit="N m")
        object.__setattr__(self, "n", integer("Excitation.n", self.n, lo=1))

    def signal(self) -> Multisine:
        return Multisine(self.amplitude, self.f_min, self.f_max, self.n, self.offset)


@dataclass(frozen=True)
class Scenario:
    """How a trajectory is produced and what the estimator is told about it.

    Parameters
    ----------
    name : str
        Label in the tables.
    measurement : {'exact-state', 'angles-only'}
        ``exact-state``: the estimator sees the angles, their exact rates and accelerations and
        the torques (the paper's setting; noise, if any, is on the angles only). ``angles-only``:
        it sees theta2, theta4 (noisy), tau2, tau4; derivatives are derived by the runner.
    controller : {'open-loop', 'closed-loop', 'digital-grip'}
        ``open-loop``: ``OpenLoop(tau2=excitation multisine)``; ``digital-grip``: the digital safe
        grip at the sample rate (``SafeGrip(discrete=True)``: torque held between samples; the
        trajectory is simulated once, on the exact angles, and the noise of each seed is added
        after, so the loop does not feed it back: ``benchmarks/bench_fidelity.py`` does);
        ``closed-loop``: the safe grip
        ``SafeGrip(excitation=dither multisine)``.
    switch : tuple of float, optional
        Factors on (c, k) applied at ``Grid.switch_at`` of the run (a tissue change).
    mismatch : tuple of (str, float)
        Factors on the gripper constants the estimator believes (I2, I4, k2, k4, c2, c4); the
        simulation always uses the true ones.
    description : str
        One line for the README / summary.
    """

    name: str
    measurement: str = "angles-only"
    controller: str = "open-loop"
    switch: tuple[float, float] | None = None
    mismatch: tuple[tuple[str, float], ...] = ()
    description: str = ""

    def __post_init__(self) -> None:
        _name("Scenario.name", self.name)
        owner = f"Scenario {self.name!r}"
        choice(f"{owner}: measurement", self.measurement, MEASUREMENTS)
        choice(f"{owner}: controller", self.controller, CONTROLLERS)
        if self.switch is not None:
            if not isinstance(self.switch, (tuple, list)) or len(self.switch) != 2:
                raise SettingError(f"{owner}: switch must be two factors (c, k), got {show(self.switch)}")
            switch = tuple(number(f"{owner}: switch", v, positive=True) for v in self.switch)
            object.__setattr__(self, "switch", switch)
        for pair in self.mismatch:
            if not isinstance(pair, (tuple, list)) or len(pair) != 2 or pair[0] not in _MISMATCH_FIELDS:
                raise SettingError(f"{owner}: mismatch keys must be among {_MISMATCH_FIELDS}, got {show(pair)}")
            number(f"{owner}: mismatch[{pair[0]}]", pair[1], positive=True)
        object.__setattr__(self, "mismatch", tuple(sorted((str(a), float(b)) for a, b in self.mismatch)))

    def believed_gripper(self, true: GripperParams) -> GripperParams:
        """The gripper constants the estimator is given."""
        g = true
        for name, factor in self.mismatch:
            g = g.scaled(factor, (name,))
        return g


#: The built-in scenarios (a grid file may add or replace them by name).
SCENARIOS: tuple[Scenario, ...] = (
    Scenario("exact-state", "exact-state", "open-loop",
             description="paper setting: angles, rates, accelerations and torques known exactly"),
    Scenario("angles-only", "angles-only", "open-loop",
             description="only theta2, theta4, tau2, tau4 measured; derivatives derived (Savitzky-Golay)"),
    Scenario("tissue-switch", "angles-only", "open-loop", switch=(2.0, 0.5),
             description="c doubles and k halves at mid-run (angles-only)"),
    Scenario("model-mismatch", "angles-only", "open-loop",
             mismatch=(("I2", 1.1), ("I4", 1.1), ("k2", 0.9), ("k4", 0.9), ("c2", 1.1), ("c4", 1.1)),
             description="estimator's I +10 %, k2/k4 -10 %, c2/c4 +10 % (angles-only)"),
    Scenario("closed-loop", "angles-only", "closed-loop",
             description="safe-grip position control with a multisine dither on tau2 (angles-only)"),
    Scenario("open-loop", "angles-only", "open-loop",
             description="reference of closed-loop: open-loop multisine (same task as angles-only)"),
    Scenario("digital-grip", "angles-only", "digital-grip",
             description="the digital safe grip: torques held between samples, as a real controller (angles-only)"),
)

#: A viscous sample (the errors-in-variables case: plain least squares is hundreds of its bound
#: low on c) added to the quick and full profiles.
VISCOUS = SampleSpec("viscous", 3e-3, 8e-4)


@dataclass(frozen=True)
class EstimatorSpec:
    """One estimator of the sweep, by registered name, and its budget.

    Parameters
    ----------
    name : str
        Registered name (``estimators.available()``).
    label : str
        Name in the tables (default: ``name``); two variants of one estimator need two labels.
    settings : tuple of (str, value)
        Keyword arguments of ``estimators.create(name, **settings)``.
    decimate : int
        Feed every ``decimate``-th sample (a longer sample period; the state estimators accept
        any period).
    max_seeds : int, optional
        Run only on the first ``max_seeds`` noise seeds (None: all).
    nees : bool
        Report the NEES: the estimator's covariance is a state covariance (Kalman methods).
    noise_setting : str
        If set, the name of a setting that receives, per run, the per-joint variance of the
        regression's equation error at the true (c, k) ((N m)^2, the long-run variance: see
        :func:`microgrip.regressors.long_run_variance`): the noise level is taken as known, as
        from a sensor's datasheet, so that a Kalman filter's sigma and NEES mean something.
    max_random : int, optional
        Run on the paper and user samples and only the first ``max_random`` random tissues
        (None: all samples).
    angle_noise_setting : str
        If set, the name of a setting that receives, per noisy run, the std of the noise on
        (theta2, theta4), rad (known sensor noise); noise-free runs keep the setting's default.
    """

    name: str
    label: str = ""
    settings: tuple[tuple[str, Any], ...] = ()
    decimate: int = 1
    max_seeds: int | None = None
    nees: bool = False
    noise_setting: str = ""
    angle_noise_setting: str = ""
    max_random: int | None = None

    def __post_init__(self) -> None:
        _name("EstimatorSpec.name", self.name)
        if not self.label:
            object.__setattr__(self, "label", self.name)
        _name("EstimatorSpec.label", self.label)
        owner = f"estimator {self.label!r}"
        object.__setattr__(self, "decimate", integer(f"{owner}: decimate", self.decimate, lo=1))
        if self.max_seeds is not None:
            object.__setattr__(self, "max_seeds", integer(f"{owner}: max_seeds", self.max_seeds, lo=1))
        if self.max_random is not None:
            object.__setattr__(self, "max_random", integer(f"{owner}: max_random", self.max_random, lo=0))
        for name in ("noise_setting", "angle_noise_setting"):
            if not isinstance(getattr(self, name), str):
                raise SettingError(f"{owner}: {name} must be a setting's name, got {show(getattr(self, name))}")
        flag(f"{owner}: nees", self.nees)
        object.__setattr__(self, "settings", tuple(sorted((str(a), b) for a, b in dict(self.settings).items())))

    @property
    def kwargs(self) -> dict:
        return dict(self.settings)


#: Budget and tuning of the built-in estimators, applied when they are registered (quick and full
#: profiles, 2 kHz data). Every seed: ``rls`` (the paper's lam = 0.99, tracks a change in ~0.1 s)
#: and ``rls-0.9995`` (lam = 0.9995, memory ~4000 samples: the low-noise choice for a constant
#: sample), both compiled (~1e6 samples/s). First seed only: ``kf`` (filterpy, ~6e3 samples/s, given
#: the regression noise level as ``r`` so that its sigma and NEES mean something), ``static``
#: (Python loop, ~1e4 samples/s) on the paper samples and the first 20 random tissues, and the
#: augmented ``ekf``/``ukf`` (~2e3 and ~1e3 samples/s measured) on the paper samples and the first
#: 5 random tissues, at the full 2 kHz (at 1 kHz they diverge: the jaw resonance, 780 Hz, is then
#: above Nyquist). ``kf``, ``ekf`` and ``ukf`` are told
#: the noise level (``r``, ``sigma_theta``). A registered estimator not listed here runs with its
#: defaults, on every sample and every seed.
TUNING: tuple[EstimatorSpec, ...] = (
    EstimatorSpec("rls", settings=(("lam", 0.99), ("p0", 1e20), ("joints", "both"))),
    EstimatorSpec("rls", label="rls-0.9995", settings=(("lam", 0.9995), ("p0", 1e20), ("joints", "both"))),
    EstimatorSpec("kf", max_seeds=1, max_random=20, nees=True, noise_setting="r"),
    EstimatorSpec("static", max_seeds=1, max_random=20),
    EstimatorSpec("ekf", max_seeds=1, max_random=5, nees=True, angle_noise_setting="sigma_theta"),
    EstimatorSpec("ukf", max_seeds=1, max_random=5, nees=True, angle_noise_setting="sigma_theta"),
)

#: The quick profile's budget: as :data:`TUNING`, but kf, ekf and ukf on the paper samples only.
QUICK_TUNING: tuple[EstimatorSpec, ...] = tuple(
    replace(e, max_random=0) if e.name in ("kf", "ekf", "ukf") else e for e in TUNING)

#: The paper profile's budget (10 s at 10 kHz = 1e5 samples a run): ``kf`` and ``static`` are fed
#: every 10th sample (1 kHz), ``ekf``/``ukf`` every 5th (2 kHz), on the first seed.
_PAPER_DECIMATE = {"kf": 10, "static": 10, "ekf": 5, "ukf": 5}
PAPER_TUNING: tuple[EstimatorSpec, ...] = tuple(
    replace(e, decimate=_PAPER_DECIMATE.get(e.name, 1), max_random=None) for e in TUNING)


@dataclass(frozen=True)
class Grid:
    """A benchmark sweep (all SI units: s, Hz, N s/m, N/m, N m).

    Parameters
    ----------
    name : str
        Profile name (recorded in the output).
    paper_cases : tuple of int
        The paper's samples to include (1, 2, 3).
    n_random, random_seed, c_range, k_range
        Random tissues, see :func:`random_tissues`.
    extra_samples : tuple of SampleSpec
        User samples.
    scenarios : tuple of str, optional
        Scenario names to run (None: all of ``scenario_defs``).
    scenario_defs : tuple of Scenario
        Scenario definitions.
    estimators : tuple of str, optional
        Estimator labels to run (None: every registered estimator).
    tuning : tuple of EstimatorSpec
        Settings and budget per estimator (:data:`TUNING`); registered estimators missing here run
        with defaults.
    snr_db : tuple of float
        Noise levels on theta2 and theta4, dB re their RMS (``inf``: noise-free).
    seeds : tuple of int
        Noise seeds. At ``inf`` dB only the first is run (the run does not depend on it).
    duration : float
        Simulated time per trajectory, s.
    rate : float
        Sample rate, Hz.
    switch_at : float
        Tissue-switch instant as a fraction of ``duration``.
    excitation : Excitation
        Open-loop tau2.
    dither : Excitation
        Excitation added to the safe grip's tau2.
    differentiator_window : float
        Savitzky-Golay window, s, for derived derivatives (angles-only).
    differentiator_order : int
        Its polynomial order.
    bands : tuple of float
        Relative error bands of the settling times (0.05, 0.01).
    identifiability_threshold : float
        A parameter is flagged not identifiable when sqrt(CRLB)/value exceeds this.
    curve_points : int
        Points kept of each convergence curve (paper samples, first seed) for the plots.
    engine : str
        Simulation engine.
    rtol : float
        Simulation relative tolerance.
    """

    name: str = "custom"
    paper_cases: tuple[int, ...] = (1, 2, 3)
    n_random: int = 0
    random_seed: int = 20240
    c_range: tuple[float, float] = (1e-10, 1e-2)
    k_range: tuple[float, float] = (1e-6, 1e-2)
    extra_samples: tuple[SampleSpec, ...] = ()
    scenarios: tuple[str, ...] | None = None
    scenario_defs: tuple[Scenario, ...] = SCENARIOS
    estimators: tuple[str, ...] | None = None
    tuning: tuple[EstimatorSpec, ...] = TUNING
    snr_db: tuple[float, ...] = (math.inf, 60.0, 40.0, 20.0)
    seeds: tuple[int, ...] = (0,)
    duration: float = 1.0
    rate: float = 2_000.0
    switch_at: float = 0.5
    excitation: Excitation = field(default_factory=lambda: Excitation(2e-10, 1.0, 100.0, 8, 0.0))
    dither: Excitation = field(default_factory=lambda: Excitation(2e-10, 5.0, 100.0, 8, 0.0))
    differentiator_window: float = 0.01
    differentiator_order: int = 3
    bands: tuple[float, ...] = (0.05, 0.01)
    identifiability_threshold: float = 0.1
    curve_points: int = 200
    engine: str = "fast"
    rtol: float = 1e-9

    def __post_init__(self) -> None:
        _name("Grid.name", self.name)
        cases = tuple(integer("paper_cases", c) for c in self.paper_cases)
        for c in cases:
            if c not in PAPER_CASES:
                raise SettingError(f"paper_cases: unknown paper case {c}; choose among "
                                   f"{', '.join(map(str, PAPER_CASES))}")
        object.__setattr__(self, "paper_cases", cases)
        object.__setattr__(self, "n_random", integer("n_random", self.n_random, lo=0))
        object.__setattr__(self, "random_seed", integer("random_seed", self.random_seed, lo=0))
        for name, unit in (("c_range", "N s/m"), ("k_range", "N/m")):
            rng = getattr(self, name)
            if not isinstance(rng, (tuple, list)) or len(rng) != 2:
                raise SettingError(f"{name} must be [low, high] ({unit}), got {show(rng)}")
            lo = number(name, rng[0], positive=True, unit=unit)
            number(name, rng[1], lo=lo, unit=unit)
        if not self.snr_db:
            raise SettingError("snr_db needs at least one noise level")
        for s in self.snr_db:
            if not (isinstance(s, float) and s == math.inf):  # inf: noise-free
                number("snr_db", s, unit="dB")
        object.__setattr__(self, "snr_db", tuple(float(s) for s in self.snr_db))
        if not self.seeds:
            raise SettingError("seeds needs at least one noise seed")
        object.__setattr__(self, "seeds", tuple(integer("seeds", s, lo=0) for s in self.seeds))
        if len(set(self.seeds)) != len(self.seeds):
            raise SettingError(f"seeds must be distinct, got {show(self.seeds)}")
        for name, unit in (("duration", "s"), ("rate", "Hz"), ("differentiator_window", "s"),
                           ("identifiability_threshold", ""), ("rtol", "")):
            number(name, getattr(self, name), positive=True, unit=unit)
        number("switch_at (a fraction of the run)", self.switch_at, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        object.__setattr__(self, "differentiator_order", integer("differentiator_order", self.differentiator_order,
                                                                 lo=2))
        if not self.bands:
            raise SettingError("bands needs at least one relative error band")
        for b in self.bands:
            number("bands (relative errors)", b, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        object.__setattr__(self, "curve_points", integer("curve_points", self.curve_points, lo=1))
        names = [s.name for s in self.scenario_defs]
        if len(set(names)) != len(names):
            raise SettingError(f"scenario names must be unique, got {names}")
        for s in self.scenarios or ():
            if s not in names:
                raise SettingError(f"unknown scenario {s!r}; defined: {', '.join(names)}")
        labels = [e.label for e in self.tuning]
        if len(set(labels)) != len(labels):
            raise SettingError(f"estimator labels must be unique, got {labels}")
        samples = [s.name for s in self.samples()]
        if len(set(samples)) != len(samples):
            raise SettingError(f"sample names must be unique, got {samples}")
        choice("engine", self.engine, ("fast", "control"))

    # -- derived views -------------------------------------------------------------------------
    def samples(self) -> tuple[SampleSpec, ...]:
        """Paper cases, then random tissues, then user samples."""
        paper = tuple(SampleSpec(f"paper-{i}", PAPER_CASES[i].c, PAPER_CASES[i].k, "paper")
                      for i in self.paper_cases)
        rand = random_tissues(self.n_random, self.random_seed, self.c_range, self.k_range)
        return paper + rand + tuple(self.extra_samples)

    def selected_scenarios(self) -> tuple[Scenario, ...]:
        if self.scenarios is None:
            return self.scenario_defs
        by_name = {s.name: s for s in self.scenario_defs}
        return tuple(by_name[n] for n in self.scenarios)

    def seeds_for(self, snr_db: float, max_seeds: int | None = None) -> tuple[int, ...]:
        """Seeds actually run at ``snr_db``: only the first at inf (noise-free runs are identical)."""
        seeds = self.seeds[:max_seeds] if max_seeds else self.seeds
        return seeds[:1] if math.isinf(snr_db) else seeds

    def controller(self, scenario: Scenario):
        if scenario.controller == "closed-loop":
            return SafeGrip(excitation=self.dither.signal())
        if scenario.controller == "digital-grip":
            return SafeGrip(excitation=self.dither.signal(), discrete=True)
        return OpenLoop(tau2=self.excitation.signal())

    def schedule(self, sample: SampleSpec, scenario: Scenario) -> TissueSchedule:
        first = sample.tissue
        if scenario.switch is None:
            return TissueSchedule.constant(first)
        second = Tissue(c=first.c * scenario.switch[0], k=first.k * scenario.switch[1])
        return TissueSchedule.switch(first, second, self.switch_at * self.duration)

    def with_overrides(self, **changes) -> Grid:
        return replace(self, **changes)


#: ``quick``: every estimator and scenario at two noise levels (inf, 40 dB), 2 seeds, the three
#: paper samples and 2 random tissues; 0.5 s at 2 kHz, :data:`QUICK_TUNING` (< 2 min on 2 cores).
#: ``paper``: the paper's three samples, 10 s at 10 kHz (its error figures are over [5, 10] s),
#: every noise level, 3 seeds, :data:`PAPER_TUNING`.
#: ``quick`` and ``full`` also hold the :data:`VISCOUS` sample.
#: ``full``: 3 paper + 100 random samples x every scenario x 5 noise levels x 10 seeds, 1 s at
#: 2 kHz, :data:`TUNING` (< 30 min on 2 cores).
PROFILES: dict[str, Grid] = {
    "quick": Grid(name="quick", n_random=2, snr_db=(math.inf, 40.0), seeds=(0, 1), duration=0.5,
                  tuning=QUICK_TUNING, extra_samples=(VISCOUS,)),
    "paper": Grid(name="paper", n_random=0, seeds=(0, 1, 2), duration=10.0, rate=10_000.0,
                  tuning=PAPER_TUNING),
    "full": Grid(name="full", n_random=100, seeds=tuple(range(10)), snr_db=(math.inf, 60.0, 40.0, 30.0, 20.0),
                 extra_samples=(VISCOUS,)),
}


def profile(name: str) -> Grid:
    """The built-in profile ``name`` (quick, paper, full)."""
    try:
        return PROFILES[name]
    except KeyError:
        raise SettingError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}") from None


# -- TOML -------------------------------------------------------------------------------------------
_GRID_KEYS = {
    "duration_s": "duration", "rate_hz": "rate", "snr_db": "snr_db", "seeds": "seeds",
    "paper_cases": "paper_cases", "n_random": "n_random", "random_seed": "random_seed",
    "c_range": "c_range", "k_range": "k_range", "scenarios": "scenarios", "estimators": "estimators",
    "switch_at": "switch_at", "differentiator_window_s": "differentiator_window",
    "differentiator_order": "differentiator_order", "identifiability_threshold": "identifiability_threshold",
    "bands": "bands", "curve_points": "curve_points", "name": "name",
}
_TUPLE_KEYS = {"snr_db", "seeds", "paper_cases", "c_range", "k_range", "scenarios", "estimators", "bands"}


def _check_keys(path: Path, where: str, table: dict, allowed) -> None:
    if not isinstance(table, dict):
        raise SettingError(f"{path}: {where} must be a table")
    bad = sorted(set(table) - set(allowed))
    if bad:
        raise SettingError(f"{path}: unknown key(s) {bad} in {where}; allowed: {sorted(allowed)}")


def load_grid(path: str | Path, base: Grid) -> Grid:
    """``base`` with the overrides and additions of the TOML file ``path`` (format: module doc).

    ``[[scenario]]`` and ``[[estimator]]`` entries replace the definitions of the same name/label
    and add the others; ``[[sample]]`` entries are added to the samples.

    Parameters
    ----------
    path : path
        The TOML file.
    base : Grid
        The grid it changes (a profile).

    Returns
    -------
    Grid

    Raises
    ------
    microgrip.errors.InputError
        A missing or unreadable file, or not TOML.
    microgrip.errors.SettingError
        Unknown keys, invalid values (the message starts with the file's name).
    """
    path = Path(path)
    data = read_toml(path, "grid file")
    _check_keys(path, "the file", data, {"grid", "sample", "scenario", "estimator"})
    changes: dict[str, Any] = {}
    table = data.get("grid", {})
    _check_keys(path, "[grid]", table, _GRID_KEYS)
    for key, value in table.items():
        attr = _GRID_KEYS[key]
        if attr in _TUPLE_KEYS:
            if not isinstance(value, list):
                raise SettingError(f"{path}: [grid] {key} must be a list, got {value!r}")
            value = tuple(value)
        changes[attr] = value
    for key in ("sample", "scenario", "estimator"):
        if key in data and not (isinstance(data[key], list) and all(isinstance(e, dict) for e in data[key])):
            raise SettingError(f"{path}: {key} must be an array of tables ([[{key}]] entries), got {show(data[key])}")
    try:
        if "sample" in data:
            extra = []
            for i, s in enumerate(data["sample"]):
                _check_keys(path, f"[[sample]] #{i + 1}", s, {"name", "c", "k"})
                if not {"name", "c", "k"} <= set(s):
                    raise SettingError(f"{path}: [[sample]] #{i + 1} needs name, c (N s/m) and k (N/m)")
                extra.append(SampleSpec(s["name"], s["c"], s["k"], "user"))
            changes["extra_samples"] = base.extra_samples + tuple(extra)
        if "scenario" in data:
            defs = {s.name: s for s in base.scenario_defs}
            allowed = {"name", "measurement", "controller", "switch", "mismatch", "description"}
            for i, s in enumerate(data["scenario"]):
                _check_keys(path, f"[[scenario]] #{i + 1}", s, allowed)
                if "name" not in s:
                    raise SettingError(f"{path}: [[scenario]] #{i + 1} needs a name")
                kw = dict(s)
                if "switch" in kw:
                    if not isinstance(kw["switch"], list):
                        raise SettingError(f"{path}: [[scenario]] {s['name']!r}: switch must be two factors [c, k], "
                                        f"got {show(kw['switch'])}")
                    kw["switch"] = tuple(kw["switch"])
                if "mismatch" in kw:
                    if not isinstance(kw["mismatch"], dict):
                        raise SettingError(f"{path}: [[scenario]] {s['name']!r}: mismatch must be a table "
                                           f"such as {{ I2 = 1.1 }}")
                    kw["mismatch"] = tuple(kw["mismatch"].items())
                defs[s["name"]] = Scenario(**kw)
            changes["scenario_defs"] = tuple(defs.values())
        if "estimator" in data:
            specs = {e.label: e for e in base.tuning}
            allowed = {f.name for f in fields(EstimatorSpec)}
            for i, e in enumerate(data["estimator"]):
                _check_keys(path, f"[[estimator]] #{i + 1}", e, allowed)
                if "name" not in e:
                    raise SettingError(f"{path}: [[estimator]] #{i + 1} needs a name (a registered estimator)")
                _registered(e["name"])
                kw = dict(e)
                settings = kw.get("settings", {})
                if not isinstance(settings, dict):
                    raise SettingError(f"{path}: [[estimator]] {e['name']!r}: settings must be a table")
                kw["settings"] = tuple(settings.items())
                spec = EstimatorSpec(**kw)
                specs[spec.label] = spec
            changes["tuning"] = tuple(specs.values())
        grid = replace(base, **changes)
        _check_runs(grid)
    except TypeError as exc:
        raise SettingError(f"{path}: {exc}") from None
    except (SettingError, ValueError) as exc:  # and what a value of the wrong shape raises
        if str(exc).startswith(f"{path}:"):
            raise
        raise SettingError(f"{path}: {exc}") from None
    return grid


def _registered(name) -> None:
    import estimators

    estimators.get(name)  # an unknown name is one line listing the registered ones


def _check_runs(grid: Grid) -> None:
    """What the sweep will simulate is checked when the file is read, not in a worker: every tissue
    (each paper and user sample, the corners of the random tissues' ranges, each switched to its
    second value) within :class:`~microgrip.params.Tissue`'s limits, every believed gripper valid,
    and the sampling a record must have (:func:`microgrip.records.check_sampling`)."""
    from microgrip.records import MAX_SAMPLES, check_sampling, n_samples

    check_sampling(n_samples(grid.duration, grid.rate), grid.rate, GripperParams(),
                   where=f"duration_s = {grid.duration:g} at rate_hz = {grid.rate:g}",
                   error=SettingError, fix_n=": change duration_s or rate_hz", fix_rate=": raise rate_hz",
                   max_n=MAX_SAMPLES)
    tissues = [(f"paper-{i}", PAPER_CASES[i].c, PAPER_CASES[i].k) for i in grid.paper_cases]
    tissues += [(s.name, s.c, s.k) for s in grid.extra_samples]
    if grid.n_random:
        tissues += [(f"random ({name})", c, k) for name, c, k in
                    (("c_range, k_range high", grid.c_range[1], grid.k_range[1]),
                     ("c_range, k_range low", grid.c_range[0], grid.k_range[0]))]
    for sc in grid.selected_scenarios():
        sc.believed_gripper(GripperParams())
        for name, c, k in tissues:
            try:
                Tissue(c=float(c), k=float(k))
                if sc.switch is not None:
                    Tissue(c=float(c) * sc.switch[0], k=float(k) * sc.switch[1])
            except MicrogripError as exc:
                raise SettingError(f"sample {name!r}" + (f" in scenario {sc.name!r}" if sc.switch else "")
                                + f": {exc}") from None
