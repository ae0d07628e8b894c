"""Tissue recognition: the posterior probability of each library class, as the record grows.

Choice of method (the issue allowed a bank of one filter per class, or the running estimate and
covariance scored against each class). One estimate per *model* is scored against every class of
that model, and the models against each other:

* a bank of one filter per class would run the same model with different priors; the data decide
  the parameters long before the prior matters (the record's bound is ~1e-4..1e-2 relative, a
  class spread ~10 %), so all filters of one model end at the same estimate, and their
  likelihoods differ only through the prior, which is exactly the term scored here, at the cost
  of one fit per model instead of one filter per class;
* the evidence of class c (model M, log parameters theta ~ N(mu_c, S_c)) is the Laplace
  approximation around the maximum-likelihood fit (theta_hat, C) of M on the data so far::

      log p(D | c) = log L_M - (q_M / 2) log(2 N) + (d / 2) log(2 pi) + (1 / 2) log |C|
                     + log N(theta_hat; mu_c, S_c + C)

  with the initial jaw state (q_M nuisance parameters) integrated out the BIC way. Classes of
  different models compete through log L_M, classes of one model through their priors;
* the posterior is ``p(c | D) ~ p(D | c)`` (equal prior odds), at checkpoints (geometrically
  spaced times, and the end), each fit using only the data up to it: an online answer.

``unknown``: no class explains the data when, for every class, the estimate lies outside the
class's 99.9 % region (``(theta_hat - mu_c)^T (S_c + C)^-1 (theta_hat - mu_c) > chi2_d(0.999)``),
or when a model that no class uses explains the record far better (BIC lower by more than
:data:`MODEL_MARGIN`). ``undecided``: the data so far do not single out a class (top posterior
below :data:`DECIDE`), e.g. too short a record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.stats

from microgrip.errors import EstimationError, NotIdentifiableError, SettingError
from microgrip.integrate import default_substeps
from microgrip.params import GripperParams
from microgrip.records import Record, check_gripper

from .library import Library
from .oe import OEFit, fit_output_error
from .select import MODEL_NAMES, _start

__all__ = ["classify", "Recognition", "NO_FIT", "DECIDE", "MODEL_MARGIN", "OUTSIDE", "checkpoints"]

#: Top posterior needed to name a class (else 'undecided').
DECIDE = 0.9
#: BIC margin by which a model no class uses must beat the library's best for 'unknown'.
MODEL_MARGIN = 20.0
#: Probability content of a class's region (outside it for every class: 'unknown').
OUTSIDE = 0.999
#: The reason of a checkpoint at which no class's model could be fitted (probability NaN).
NO_FIT = "no class's model could be fitted to the data so far"
#: Most simulations of one output-error fit at a checkpoint.
FIT_BUDGET = 30
#: Times a fit that spent its budget unconverged is continued (:func:`_fit`).
CONTINUE = 2


def checkpoints(record: Record, first: float = 0.05, n: int = 8) -> np.ndarray:
    """Sample indices where the posterior is computed: geometric from ``first`` s to the end."""
    t_end = record.duration
    if t_end <= first:
        return np.array([record.n - 1])
    times = np.geomspace(first, t_end, n)
    idx = np.unique(np.clip(np.round(times / record.dt).astype(int), 16, record.n - 1))
    return idx


@dataclass(frozen=True)
class Recognition:
    """The posterior over the classes at each checkpoint, and the label it implies."""

    t: np.ndarray
    labels: tuple[str, ...]
    prob: np.ndarray  # (checkpoints, classes)
    label: tuple[str, ...]
    reason: tuple[str, ...]
    #: The output-error fit of each model behind each checkpoint (model name -> fit; a model that
    #: could not be fitted is absent): what a caller needs for the BIC ranking or the
    #: Kelvin-Voigt estimate without fitting again.
    fits: tuple[dict[str, OEFit], ...] = ()

    def table(self) -> pd.DataFrame:
        """``t, label, p_<class>...``."""
        out = pd.DataFrame({"t": self.t, "label": list(self.label)})
        for j, c in enumerate(self.labels):
            out[f"p_{c}"] = self.prob[:, j]
        return out

    @property
    def final(self) -> tuple[str, float]:
        """(label, its posterior) at the end of the record."""
        lab = self.label[-1]
        p = float(self.prob[-1, self.labels.index(lab)]) if lab in self.labels else float(np.max(self.prob[-1]))
        return lab, p


def _log_gauss(x: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """(log N(x; mu, cov), Mahalanobis distance squared)."""
    d = x - mu
    sign, logdet = np.linalg.slogdet(cov)
    m2 = float(d @ np.linalg.solve(cov, d))
    return -0.5 * (len(x) * math.log(2 * math.pi) + logdet + m2), m2


def _model_terms(fit: OEFit) -> tuple[float, np.ndarray, np.ndarray, float]:
    """(log L - nuisance penalty, theta_hat (log), C (log), BIC) of one fit."""
    p = fit.params
    C = fit.crlb / np.outer(p, p)
    C = 0.5 * (C + C.T)
    q_nuis = fit.n_params - len(p)  # the initial state (and the sensors' offsets, when fitted)
    n_obs = 2 * fit.n
    base = fit.loglik - 0.5 * q_nuis * math.log(n_obs)
    bic = fit.n_params * math.log(n_obs) - 2 * fit.loglik
    return base, np.log(p), C, bic


def _fit(window: Record, g: GripperParams, model: str, hold: str, starts: list, fallback: bool,
         fit_offset: bool = False) -> OEFit | None:
    """The highest-likelihood output-error fit of ``model`` from ``starts`` (None if none could be fitted).

    The maximum-likelihood estimate is the best of the local optima found: Hunt-Crossley's k, b and
    n trade against each other at the record's compression, and a single start can end in the wrong
    valley of n. A fit that spent its budget (:data:`FIT_BUDGET`) before meeting its tolerance is
    continued from where it stopped, up to :data:`CONTINUE` times, instead of being scored half-way.
    """
    # the integrator's own step (not the output-error estimator's finer OE_STEP_LIMIT): the classes are
    # told apart by likelihood differences far above its numerical damping, at half the cost
    nsub = default_substeps(window.dt, g)
    best = None
    for j, st in enumerate(starts):
        try:
            f = fit_output_error(window, g, model=model, hold=hold, start=st, fallback=fallback and j == 0,
                                 max_nfev=FIT_BUDGET, nsub=nsub, fit_offset=fit_offset)
        except (NotIdentifiableError, EstimationError):
            continue
        if best is None or f.loglik > best.loglik:
            best = f
    for _ in range(CONTINUE):
        if best is None or best.converged:
            break
        try:
            f = fit_output_error(window, g, model=model, hold=hold, start=best.params, fallback=False,
                                 max_nfev=FIT_BUDGET, nsub=nsub, fit_offset=fit_offset)
        except (NotIdentifiableError, EstimationError):
            break
        if f.loglik < best.loglik:
            break
        best = f
    return best


def classify(record: Record, library: Library, gripper: GripperParams | None = None, *, hold: str = "zoh",
             at: np.ndarray | None = None, start: int = 0, fit_offset: bool = False) -> Recognition:
    """Posterior over the library's classes at checkpoints of ``record`` (module docstring).

    Parameters
    ----------
    record : Record
        The validated record.
    library : Library
        The classes.
    gripper : GripperParams, optional
        The constants the fits believe.
    hold : {'zoh', 'linear', 'cubic'}
        The record's torque hold (the calibration's).
    at : numpy.ndarray, optional
        Sample indices of the checkpoints (:func:`checkpoints` by default).
    start : int
        First sample of the data used (after a detected change: the sample of the alarm).
    fit_offset : bool
        Fit the angle sensors' offsets as nuisance parameters in every fit (the calibration's
        ``sensor_offset``: give the record with it taken off).
    """
    if not isinstance(record, Record):
        raise SettingError(f"classify needs a microgrip.records.Record (read_record / record_from_frame), got "
                           f"{type(record).__name__}")
    g = check_gripper(gripper, "classify: gripper")
    idx = checkpoints(record) if at is None else np.asarray(at, dtype=int)
    models = tuple(dict.fromkeys([*library.models, *MODEL_NAMES]))  # the library's first, then the rest
    labels = library.labels
    prob = np.zeros((len(idx), len(labels)))
    lab, why = [], []
    prev: dict[str, np.ndarray] = {}
    all_fits: list[dict[str, OEFit]] = []
    for r, i in enumerate(idx):
        window = record.window(start, i + 1)
        terms, kv, fits = {}, None, {}
        all_fits.append(fits)
        for m in models:
            if m in prev:
                starts = [prev[m]]
            else:  # first fit of m: from the Kelvin-Voigt match, and from every class of m's prior mean
                starts = [_start(m, kv, window, g), *(c.tissue.as_array() for c in library.classes if c.model == m)]
            f = _fit(window, g, m, hold, starts, fallback=m not in prev, fit_offset=fit_offset)
            if f is None:
                continue
            if m == "kelvin-voigt":
                kv = f
            prev[m] = f.params
            fits[m] = f
            terms[m] = _model_terms(f)
        logev = np.full(len(labels), -np.inf)
        inside = np.zeros(len(labels), dtype=bool)
        for j, c in enumerate(library.classes):
            if c.model not in terms:
                continue
            base, th, C, _ = terms[c.model]
            d = len(th)
            sign, logdetC = np.linalg.slogdet(C)
            lg, m2 = _log_gauss(th, c.log_mean, c.log_cov + C)
            logev[j] = base + 0.5 * d * math.log(2 * math.pi) + 0.5 * logdetC + lg
            inside[j] = m2 <= scipy.stats.chi2.ppf(OUTSIDE, d)
        if np.all(np.isinf(logev)):
            prob[r] = np.nan
            lab.append("undecided")
            why.append(NO_FIT)
            continue
        w = np.exp(logev - np.max(logev))
        prob[r] = w / w.sum()
        best_lib = min(terms[m][3] for m in library.models if m in terms)
        others = {m: terms[m][3] for m in terms if m not in library.models}
        better = {m: b for m, b in others.items() if b < best_lib - MODEL_MARGIN}
        top = int(np.argmax(prob[r]))
        if better:
            m = min(better, key=better.get)
            lab.append("unknown")
            why.append(f"{m} explains the record better than every class's model (BIC lower by "
                       f"{best_lib - better[m]:.0f}) and no class uses it")
        elif not inside.any():
            lab.append("unknown")
            why.append("the estimate lies outside every class's 99.9 % region")
        elif prob[r, top] < DECIDE:
            lab.append("undecided")
            why.append(f"the top class {labels[top]} has p = {prob[r, top]:.2f} < {DECIDE:g}: more data needed")
        else:
            lab.append(labels[top])
            why.append(f"p = {prob[r, top]:.3g}")
    return Recognition(t=record.t[idx], labels=labels, prob=prob, label=tuple(lab), reason=tuple(why),
                       fits=tuple(all_fits))

