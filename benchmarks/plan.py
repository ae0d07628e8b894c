"""Planning a sweep: a :class:`~benchmarks.grid.Grid` cut into jobs and parts, each content-keyed.

Work is cut into *jobs*, one per simulated trajectory (sample x controller x tissue schedule):
a job simulates its trajectory once and reuses it for every scenario, noise level, seed and
estimator that shares it. Its results are *parts*, one per (trajectory, scenario recipe, noise
level, estimator) with a row per seed, each keyed by a hash of everything that determines it, so
a part whose key is already stored is never recomputed, and two scenario names with the same
recipe (such as ``open-loop`` and ``angles-only``) share their parts.

The estimator budgets of the grid (``max_seeds``, ``max_random``) are applied here; nothing in
this module simulates, estimates or touches a file.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace

from microgrip.errors import MicrogripError, SettingError

from .grid import EstimatorSpec, Grid, SampleSpec, Scenario

__all__ = ["KEY_VERSION", "LABEL_COLUMNS", "Part", "Job", "resolve_estimators", "plan"]

#: Bumped whenever what a part's numbers mean changes (a metric's definition, a new column), so
#: parts stored under the old keys are not reused. It is hashed into every key.
KEY_VERSION = 2
#: Columns of ``runs.csv`` that say which cell a row is (filled from the plan, not from a part).
LABEL_COLUMNS = ("sample", "sample_kind", "c_true", "k_true", "scenario", "measurement", "controller",
                 "estimator", "snr_db", "seed")


@dataclass(frozen=True)
class Part:
    """One (trajectory, scenario recipe, noise level, estimator) cell, all its seeds.

    Attributes
    ----------
    key : str
        Content hash (20 hex digits): the part's name in the store.
    scenario : Scenario
        The first scenario of the grid with this recipe (measurement and mismatch).
    snr_db : float
        Noise level on the angles, dB (inf: noise-free).
    seeds : tuple of int
        Noise seeds, one row each, in this order.
    spec : EstimatorSpec
        The estimator's settings and budget.
    estimator : type
        Its class (resolved by :func:`resolve_estimators`).
    curve : bool
        Keep the convergence curve of the first seed (paper samples only).
    """

    key: str
    scenario: Scenario
    snr_db: float
    seeds: tuple[int, ...]
    spec: EstimatorSpec
    estimator: type
    curve: bool


@dataclass(frozen=True)
class Job:
    """One trajectory and the parts computed on it."""

    key: str
    grid: Grid
    sample: SampleSpec
    trajectory: Scenario  # the scenario whose controller and switch define the trajectory
    parts: tuple[Part, ...]

    @property
    def cost(self) -> float:
        """Rough relative cost (samples processed, state estimators weighted 100x)."""
        n = self.grid.duration * self.grid.rate
        return n + sum(len(p.seeds) * n / p.spec.decimate * (1 if getattr(p.estimator, "uses_regressors", True)
                                                             else 100) for p in self.parts)


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=repr).encode()).hexdigest()[:20]


def _trajectory_spec(grid: Grid, sample: SampleSpec, sc: Scenario) -> dict:
    exc = grid.dither if sc.controller in ("closed-loop", "digital-grip") else grid.excitation
    return {"c": repr(float(sample.c)), "k": repr(float(sample.k)), "controller": sc.controller,
            "excitation": asdict(exc), "switch": sc.switch, "switch_at": grid.switch_at if sc.switch else None,
            "duration": grid.duration, "rate": grid.rate, "engine": grid.engine, "rtol": grid.rtol}


def resolve_estimators(grid: Grid) -> list[tuple[EstimatorSpec, type]]:
    """The estimator specs to run and their classes, in table order.

    ``grid.estimators`` None: every registered estimator, tuned by ``grid.tuning`` where it lists
    the name (several labels per name are all run), otherwise with its defaults. Each estimator is
    instantiated once here, so bad settings fail before anything runs.

    Parameters
    ----------
    grid : Grid
        The sweep.

    Returns
    -------
    list of (EstimatorSpec, type)
        Each spec and its registered class.

    Raises
    ------
    microgrip.errors.SettingError
        An unknown label or estimator name, or settings the estimator rejects.
    """
    import estimators

    registered = estimators.available()
    by_label = {s.label: s for s in grid.tuning}
    if grid.estimators is None:
        specs = []
        for name in registered:
            tuned = [s for s in grid.tuning if s.name == name]
            specs += tuned or [EstimatorSpec(name)]
    else:
        specs = []
        for label in grid.estimators:
            if label in by_label:
                specs.append(by_label[label])
            elif label in registered:
                specs.append(EstimatorSpec(label))
            else:
                raise SettingError(f"unknown estimator {label!r}; registered: {', '.join(registered) or 'none'}"
                                   + (f"; labels of the grid: {', '.join(by_label)}" if by_label else ""))
    if not specs:
        raise SettingError("no estimator to run: none is registered (import your estimator module first)")
    out = []
    for s in specs:
        try:
            cls = estimators.get(s.name)
            cls(**s.kwargs)
        except (MicrogripError, ValueError) as exc:  # estimators.EstimatorError is a ValueError
            raise SettingError(f"estimator {s.label!r}: {exc}") from None
        except TypeError as exc:
            raise SettingError(f"estimator {s.label!r}: bad settings {s.kwargs}: {exc}") from None
        out.append((s, cls))
    return out


def plan(grid: Grid, specs: list[tuple[EstimatorSpec, type]]) -> tuple[list[Job], list[dict]]:
    """Cut ``grid`` into jobs (one per distinct trajectory) and list the table's rows.

    Parameters
    ----------
    grid : Grid
        The sweep.
    specs : list of (EstimatorSpec, type)
        The resolved estimators (:func:`resolve_estimators`).

    Returns
    -------
    (jobs, rows)
        ``jobs``: one :class:`Job` per distinct trajectory, in grid order. ``rows``: one dict per
        row of ``runs.csv``, in table order: the :data:`LABEL_COLUMNS` and the ``part`` key where
        its numbers are.
    """
    rows: list[dict] = []
    jobs: dict[str, dict] = {}
    n_random = 0
    for sample in grid.samples():
        rank = n_random if sample.kind == "random" else -1
        n_random += sample.kind == "random"
        for sc in grid.selected_scenarios():
            traj = _trajectory_spec(grid, sample, sc)
            tkey = _digest({"schema": KEY_VERSION, "trajectory": traj})
            job = jobs.setdefault(tkey, {"sample": sample, "trajectory": sc, "parts": {}})
            for spec, cls in specs:
                if spec.max_random is not None and rank >= spec.max_random:
                    continue
                for snr in grid.snr_db:
                    seeds = grid.seeds_for(snr, spec.max_seeds)
                    curve = sample.kind == "paper"
                    recipe = {"measurement": sc.measurement, "mismatch": sc.mismatch}
                    content = {
                        "schema": KEY_VERSION, "trajectory": traj, "recipe": recipe, "snr_db": repr(snr),
                        "seeds": seeds,
                        "estimator": [repr(replace(spec, label=spec.name, max_seeds=None, max_random=None)),
                                      f"{cls.__module__}.{cls.__qualname__}"],
                        "bands": grid.bands, "threshold": grid.identifiability_threshold,
                        "differentiator": ([grid.differentiator_window, grid.differentiator_order]
                                           if sc.measurement == "angles-only" else None),
                        "curve": grid.curve_points if curve else None,
                    }
                    pkey = _digest(content)
                    if pkey not in job["parts"]:
                        job["parts"][pkey] = Part(pkey, sc, snr, seeds, spec, cls, curve)
                    for seed in seeds:
                        rows.append({"sample": sample.name, "sample_kind": sample.kind, "c_true": sample.c,
                                     "k_true": sample.k, "scenario": sc.name, "measurement": sc.measurement,
                                     "controller": sc.controller, "estimator": spec.label, "snr_db": snr,
                                     "seed": seed, "part": pkey})
    out = [Job(k, grid, j["sample"], j["trajectory"], tuple(j["parts"].values())) for k, j in jobs.items()]
    return out, rows
