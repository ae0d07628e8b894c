"""Model selection: which tissue model explains a record best.

Each candidate model is fitted by the output-error (maximum-likelihood) fit of :mod:`estimators.oe`
on the same record, torque hold and noise model, and the fits are ranked by an information
criterion::

    AIC = 2 q - 2 log L,     BIC = q log(2 N) - 2 log L

with q the fitted parameters (the tissue's and the initial jaw state's), 2 N the observations
(two angles per sample) and log L the Gaussian log-likelihood at the optimum (each angle's noise
variance at its maximum-likelihood value).

**The ranking uses BIC**, and ``weight`` is its posterior model probability (Schwarz weights,
``exp(-BIC/2)`` normalised; equal prior odds). Why BIC: the candidates nest each other in limits
(Zener with a stiff Maxwell spring *is* Kelvin-Voigt), and for a nested extra parameter the
likelihood-ratio statistic is ~chi^2_1 under the smaller model; AIC then prefers the larger model
in ~16 % of records of the smaller one, BIC (a penalty of log(2N) ~ 10-11 per parameter at
10^4-10^5 samples) in < 0.1 %. Where two models differ by more than the noise, the likelihoods
differ by hundreds to thousands of units and both criteria agree. AIC and the Akaike weights are
reported beside it.

Starting values: Kelvin-Voigt from the regression (as :func:`estimators.oe.fit_output_error`);
the others from the Kelvin-Voigt fit, matched at the record's typical compression: Hunt-Crossley
``k_HC = k delta^(1 - n)``, ``b = c delta^-n`` with n = 1.5; Zener ``k_e = k``, ``c_m = c`` and a
Maxwell spring stiff enough that the arm acts as the Kelvin-Voigt dashpot below ~1 kHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from microgrip.errors import EstimationError, SettingError
from microgrip.params import GripperParams
from microgrip.records import Record, check_gripper
from microgrip.tissue import MODELS, model_class

from .oe import LOG_BOUNDS, OEFit, fit_output_error, matched_start, typical_compression

__all__ = ["select_model", "Selection", "MODEL_NAMES", "COLUMNS"]

#: The candidate models, by name.
MODEL_NAMES = tuple(LOG_BOUNDS)
#: Columns of the ranking table (then the fitted parameters, ``<model>.<name>``).
COLUMNS = ("rank", "model", "n_params", "loglik", "aic", "bic", "weight", "akaike_weight", "sigma_theta2",
           "sigma_theta4", "converged")


@dataclass(frozen=True)
class Selection:
    """The ranking (a table, best first) and each candidate's fit."""

    table: pd.DataFrame
    fits: dict[str, OEFit]

    @property
    def best(self) -> str:
        """The model ranked first."""
        return str(self.table.model.iloc[0])


_typical_compression = typical_compression  # the name it had here


def _start(model: str, kv: OEFit | None, record: Record, gripper: GripperParams):
    if kv is None or model == "kelvin-voigt":
        return None
    c, k = kv.params
    return tuple(matched_start(model, c, k, _typical_compression(record, gripper)))


def _criteria(fit: OEFit) -> tuple[int, float, float]:
    q = fit.n_params
    n_obs = 2 * fit.n
    return q, 2 * q - 2 * fit.loglik, q * math.log(n_obs) - 2 * fit.loglik


def _weights(values: np.ndarray) -> np.ndarray:
    d = values - np.min(values)
    w = np.exp(-0.5 * d)
    return w / w.sum()


def select_model(record: Record, gripper: GripperParams | None = None, *, models=MODEL_NAMES, hold: str = "zoh",
                 sigma_theta=None, fit_offset: bool = False) -> Selection:
    """Fit each of ``models`` to ``record`` and rank them by BIC (see the module docstring).

    Parameters
    ----------
    record : Record
        The validated record.
    gripper : GripperParams, optional
        The constants the fits believe.
    models : sequence of str
        Candidate models (:data:`MODEL_NAMES`).
    hold : {'zoh', 'linear', 'cubic'}
        The record's torque hold (the calibration's).
    sigma_theta : float or (float, float), optional
        Angle noise for the weights (by default each fit's maximum-likelihood value).
    fit_offset : bool
        Fit each model with the angle sensors' offsets as nuisance parameters (the calibration's
        ``sensor_offset``: a model must not win by taking up an offset).

    Raises
    ------
    SettingError
        An unknown or repeated model name.
    EstimationError
        When no candidate could be fitted.
    """
    if not isinstance(record, Record):
        raise SettingError(f"select_model needs a microgrip.records.Record (read_record / record_from_frame), got "
                           f"{type(record).__name__}")
    g = check_gripper(gripper, "select_model: gripper")
    names = (models,) if isinstance(models, str) else tuple(models)  # one name, not its letters
    unknown = [m for m in names if m not in MODELS]
    if unknown or not names or len(set(names)) != len(names):
        raise SettingError(f"--models must be distinct names among {', '.join(MODEL_NAMES)}, got {', '.join(names)}")
    order = sorted(names, key=lambda m: m != "kelvin-voigt")  # Kelvin-Voigt first: it seeds the others
    fits: dict[str, OEFit] = {}
    failures: dict[str, str] = {}
    kv = None
    for m in order:
        try:
            f = fit_output_error(record, g, model=m, hold=hold, sigma_theta=sigma_theta,
                                 start=_start(m, kv, record, g), fit_offset=fit_offset)
        except EstimationError as exc:
            failures[m] = str(exc)
            continue
        fits[m] = f
        if m == "kelvin-voigt":
            kv = f
    if not fits:
        raise EstimationError(f"{record.source}: no candidate model could be fitted ({'; '.join(failures.values())})")
    rows = []
    for m, f in fits.items():
        q, aic, bic = _criteria(f)
        row = {"model": m, "n_params": q, "loglik": f.loglik, "aic": aic, "bic": bic,
               "sigma_theta2": f.sigma_theta[0], "sigma_theta4": f.sigma_theta[1], "converged": f.converged}
        for name, v, var in zip(model_class(m).param_names, f.params, np.diag(f.cov), strict=True):
            row[f"{m}.{name}"] = float(v)
            row[f"{m}.{name}_std"] = float(math.sqrt(var)) if var >= 0 else math.nan
        rows.append(row)
    table = pd.DataFrame(rows)
    table["weight"] = _weights(table.bic.to_numpy())
    table["akaike_weight"] = _weights(table.aic.to_numpy())
    table = table.sort_values("bic", kind="stable").reset_index(drop=True)
    table.insert(0, "rank", np.arange(1, len(table) + 1))
    first = [c for c in COLUMNS if c in table.columns]
    table = table[first + [c for c in table.columns if c not in first]]
    table.attrs["failures"] = failures
    return Selection(table=table, fits=fits)
