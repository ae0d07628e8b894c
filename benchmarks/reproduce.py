"""The paper's numerical experiment (section 5), end to end.

Three samples, 10 s each, exact states and accelerations (as the paper assumes: an ideal rate sensor), the paper's
estimator settings (lambda = 0.99, P0 = 1e20 I, w0 = (1e-9, 1e-7)), and the paper's figure of merit:
the largest estimation error over t in [5, 10] s, against ~1e-14 (c) and ~1e-13 (k).

The paper's input torques are "generic" and not given. We use the safe grip (its set-point is
reached on case 1) with a multisine added to tau2: a manipulation that excites u and u_dot
independently, which is all the regression needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from microgrip.controller import SafeGrip
from microgrip.params import PAPER_CASES, GripperParams
from microgrip.records import record_from_frame, write_csv
from microgrip.signals import Multisine
from microgrip.simulate import simulate

__all__ = ["PAPER_ERRORS", "ReproduceSettings", "reproduce", "paper_estimator"]

#: The paper's reported error after 5 s (section 5): c ~1e-14, k ~1e-13; case 3 "even smaller".
PAPER_ERRORS = {"c": 1e-14, "k": 1e-13}
COLUMNS = ["case", "method", "c_true", "k_true", "c_final", "k_final", "max_abs_err_c_5_10",
           "max_abs_err_k_5_10", "paper_err_c", "paper_err_k", "meets_paper"]


@dataclass(frozen=True)
class ReproduceSettings:
    """The experiment's settings: duration (s), sample rate (Hz), excitation added to tau2."""

    duration: float = 10.0
    rate: float = 10_000.0
    excitation: Multisine = Multisine(2e-11, 2.0, 200.0, 8, seed=1)
    window: tuple[float, float] = (5.0, 10.0)


def paper_estimator(method: str):
    """The estimator ``method`` with the paper's settings (P0 = 1e20, w0 = (1e-9, 1e-7))."""
    import estimators
    from estimators.kalman import KalmanRLS
    from estimators.rls import ForgettingFactorRLS

    if method == "rls":
        return ForgettingFactorRLS.paper()
    if method == "kf":  # the paper's remark: RLS is a special case of the Kalman filter (Q = 0, R = 1)
        return KalmanRLS(q=0.0, r=1.0, p0=1e20, w0=(1e-9, 1e-7), joints="both", covariance="p")
    return estimators.create(method)


def reproduce(out_dir: str | Path | None = None, methods=("rls", "kf"),
              settings: ReproduceSettings | None = None, figures: bool = True,
              progress: bool = False) -> pd.DataFrame:
    """Run the paper's experiment; write ``reproduce.csv`` (and figures) into ``out_dir``.

    Returns
    -------
    pandas.DataFrame
        One row per (case, method), columns :data:`COLUMNS`; errors in N s/m (c) and N/m (k).
    """
    from estimators.calibration import calibrate
    from estimators.runner import run

    s = settings or ReproduceSettings()
    gripper = GripperParams()
    rows, curves = [], {}
    for case, tissue in PAPER_CASES.items():
        data = simulate(tissue, SafeGrip(excitation=s.excitation), duration=s.duration, rate=s.rate,
                        rate_sensor=True, progress=progress)
        record = record_from_frame(data, gripper=gripper, source=f"paper case {case}")
        # exact states, no noise: nothing to calibrate but the (known) torque hold, and no noise to
        # bound (an output-error fit of 1e5 exact samples would only cost minutes)
        cal = calibrate(record, gripper, hold="cubic", fit=False)
        for method in methods:
            hist = run(paper_estimator(method), record, gripper, calibration=cal, derivatives="measured",
                       bound=False)
            win = (hist.t >= s.window[0]) & (hist.t <= s.window[1])
            err_c = float(np.max(np.abs(hist.c[win] - tissue.c)))
            err_k = float(np.max(np.abs(hist.k[win] - tissue.k)))
            rows.append({"case": case, "method": method, "c_true": tissue.c, "k_true": tissue.k,
                         "c_final": float(hist.c.iloc[-1]), "k_final": float(hist.k.iloc[-1]),
                         "max_abs_err_c_5_10": err_c, "max_abs_err_k_5_10": err_k,
                         "paper_err_c": PAPER_ERRORS["c"], "paper_err_k": PAPER_ERRORS["k"],
                         "meets_paper": bool(err_c <= PAPER_ERRORS["c"] and err_k <= PAPER_ERRORS["k"])})
            curves[case, method] = hist
    table = pd.DataFrame(rows, columns=COLUMNS)
    if out_dir is not None:
        out = Path(out_dir)
        write_csv(table, out / "reproduce.csv")
        if figures:
            for (case, method), hist in curves.items():
                _figure(hist, PAPER_CASES[case], case, method, s.window, out / f"case{case}_{method}.png")
    return table


def _figure(hist, tissue, case, method, window, path):
    """Like the paper's Figures 2-13: estimates against truth from t = 0, errors over [5, 10] s."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 6), constrained_layout=True)
    win = (hist.t >= window[0]) & (hist.t <= window[1])
    for j, (name, true, unit) in enumerate((("c", tissue.c, "N s/m"), ("k", tissue.k, "N/m"))):
        ax[0, j].plot(hist.t, hist[name], label=f"{name} estimate")
        ax[0, j].axhline(true, ls=":", color="k", label="true")
        ax[0, j].set(xlabel="t (s)", ylabel=f"{name} ({unit})", title=f"case {case}, {method}: {name}")
        ax[0, j].legend()
        ax[1, j].plot(hist.t[win], hist[name][win] - true)
        ax[1, j].set(xlabel="t (s)", ylabel=f"{name} error ({unit})", title=f"error after {window[0]:g} s")
    fig.savefig(path, dpi=90)
    plt.close(fig)
