"""Calibrate a record: its angle noise, its torque hold, a first estimate.

:func:`calibrate` is what :func:`estimators.runner.run` and the CLI call when the user gives no
calibration, so every estimator setting left at ``None`` comes from the record itself:

1. the model-free noise floor of each angle (:func:`microgrip.calibrate.noise_floor`);
2. the output-error fit (:mod:`estimators.oe`) with each candidate torque hold, started from a
   regression estimate; the hold whose simulated angles fit best (highest likelihood) is the
   record's. A digital controller's zero-order hold and a smooth analog torque differ by a
   half-sample delay of the torque: at 200 Hz and 10 kHz a 0.06 rad phase shift of the response,
   which biases the damping by ~10 % if assumed wrong, and which the likelihood tells apart with
   certainty at any useful SNR;
3. the noise level is that fit's maximum-likelihood value (the residual RMS of each angle);
4. a constant offset on the angle sensors: the fit's score test (:class:`estimators.oe.OffsetTest`)
   asks whether the readings hold one. The model's angles are zero at the jaws' neutral position,
   and a sensor whose zero is off by a tenth of the noise std moved k by 10 sigma on a 2 s, 40 dB
   record, with nothing in the residuals' level or whiteness to show it. When the test is
   significant (:data:`OFFSET_CHI2`) and the offset would move a parameter by more than
   :data:`OFFSET_SHIFT` sigma, the hold's fit is refitted with the two offsets as nuisance
   parameters (``Calibration.sensor_offset``): the estimators then see the record with them taken
   off, and the bounds count them (k's bound ~1.4 times wider on such a record: its static
   deflection no longer tells k).

When the fit fails (a solver failure on a pathological record) the noise floor stays and the hold
is the given one or 'zoh', and ``how`` says so.
"""

from __future__ import annotations

import math

import numpy as np

from microgrip.calibrate import HOLDS, Calibration, noise_floor, whiteness
from microgrip.errors import EstimationError, SettingError
from microgrip.params import GripperParams
from microgrip.records import Record, check_gripper
from microgrip.tissue import model_class
from microgrip.validation import choice

__all__ = ["calibrate", "misfit", "residual_inflation", "correlated_share", "MISFIT", "WHITENESS", "SHARE",
           "OFFSET_CHI2", "OFFSET_SHIFT", "SENSOR_OFFSET"]

#: Residuals of the calibration's fit more than this many times the record's model-free noise floor
#: (on either angle) mean the model does not explain the record (see :func:`misfit`).
MISFIT = 2.0
#: The fit's residuals are not the white sensor noise the model assumes when, on either angle,
#: their whiteness statistic (:func:`microgrip.calibrate.whiteness`, 1 for white noise, std 0.32)
#: exceeds WHITENESS (not chance) and their correlated share (:func:`correlated_share`) exceeds
#: SHARE (a model error of substance, not a trace that a long record makes significant). On
#: ``benchmarks/bench_misfit.py``'s 108 right-model records the share is at most 0.15 (2 kHz,
#: 60 dB: the cubic hold's own small error); on its 54 records whose torque between samples no
#: hold rebuilds it is 0.46-0.64 at 2 kHz (every fit that is more than 3 sigma off) and 0.16-0.33
#: at 10 kHz (within 1.1 sigma).
WHITENESS = 5.0
SHARE = 0.25
#: The angle sensors' offsets are fitted when the score test's statistic (chi-square, 2 degrees of
#: freedom, on a record without offsets) exceeds OFFSET_CHI2 (p = 1e-3) and the offsets would move
#: a tissue parameter by more than OFFSET_SHIFT of its sigma (less is inside the error bar).
OFFSET_CHI2 = 13.8
OFFSET_SHIFT = 0.5
#: ``calibrate``'s ``sensor_offset`` choices: test and fit when needed, always fit, never fit.
SENSOR_OFFSET = ("auto", "fit", "none")


def calibrate(record: Record, gripper: GripperParams | None = None, *, hold: str | None = None,
              model: str = "kelvin-voigt", fit: bool = True, sensor_offset: str = "auto") -> Calibration:
    """The record's :class:`~microgrip.calibrate.Calibration` (see the module docstring).

    Parameters
    ----------
    record : Record
        The validated record.
    gripper : GripperParams, optional
        The constants the estimators believe.
    hold : {'zoh', 'linear', 'cubic'}, optional
        The torque hold if known; inferred from the record otherwise.
    model : str
        Tissue model of the first estimate.
    fit : bool
        Run the output-error fit (default). False: only the model-free noise floor, and the given
        hold (or 'zoh').
    sensor_offset : {'auto', 'fit', 'none'}
        Constant offsets on the angle sensors: fitted when the record shows them (default, step 4
        of the module docstring), always fitted, or never (the sensors' zero known).
    """
    if not isinstance(record, Record):
        raise SettingError(f"calibrate needs a microgrip.records.Record (read_record / record_from_frame), got "
                           f"{type(record).__name__}")
    g = check_gripper(gripper, "calibrate: gripper")
    if hold is not None:
        choice("hold", hold, HOLDS)
    choice("sensor_offset", sensor_offset, SENSOR_OFFSET)
    floor = noise_floor(record)
    how = {"sigma_theta": "model-free: robust high-order differences of the angles"}
    if not fit:
        how["torque_hold"] = "given" if hold else "assumed zoh (not inferred)"
        return Calibration(sigma_theta=floor, hold=hold or "zoh", rate=record.rate, how=how)
    from microgrip.integrate import default_substeps

    from .oe import fit_output_error

    candidates = (hold,) if hold else HOLDS
    # the holds are compared at the integrator's own step (the likelihoods differ by tens to
    # thousands); the winner is then refitted at the fit's finer default (OE_STEP_LIMIT)
    coarse = default_substeps(record.dt, g) if len(candidates) > 1 else None
    fits = {}
    start = state = None
    for h in candidates:  # each hold from the same start, no fallback: a poor fit is the answer
        try:
            f = fit_output_error(record, g, model=model, hold=h, start=start, start_state=state,
                                 fallback=len(candidates) == 1, max_nfev=60 if len(candidates) == 1 else 20,
                                 nsub=coarse)
        except EstimationError as exc:
            how[f"fit_{h}"] = str(exc)
            continue
        fits[h] = f
        if start is None:
            start, state = f.params, f.x0
    h = max(fits.values(), key=lambda f: f.loglik).hold if fits else None
    compared = dict(fits)  # every hold at the same step, before the winner's refit
    if len(fits) > 1:  # the winner, at the fine step, to convergence (and the fallback if poor)
        try:
            fits[h] = fit_output_error(record, g, model=model, hold=h, start=fits[h].params, start_state=fits[h].x0)
        except EstimationError as exc:
            how[f"fit_{h}"] = str(exc)
    if not fits:
        how["torque_hold"] = ("given" if hold else "assumed zoh") + ": the output-error fit failed"
        return Calibration(sigma_theta=floor, hold=hold or "zoh", rate=record.rate, how=how)
    best = max(fits.values(), key=lambda f: f.loglik)
    how["sigma_theta"] = "maximum likelihood: RMS of the output-error residuals"
    if hold:
        how["torque_hold"] = "given"
    else:
        ll = ", ".join(f"{h} {f.loglik - best.loglik:+.4g}" for h, f in fits.items())
        how["torque_hold"] = f"the best output-error fit of the angles (log-likelihood relative to the best: {ll})"
    white = _whiteness(record, best.residual)
    fit = _sensor_offset(record, g, model, best, sensor_offset, how, testable=white is not None,
                         holds=fits if len(fits) > 1 else None, coarse=coarse)
    if fit is not best:  # refitted with the offsets: its own residuals
        best, white = fit, _whiteness(record, fit.residual)
    how["initial"] = f"output-error fit ({best.nfev} simulations)"
    # the holds' own uncertainty (with offsets fitted the first comparison was skewed: not used)
    spread = _hold_std(compared, best, white) if len(compared) > 1 and best.offset is None else None
    if spread is not None:
        names = model_class(model).param_names
        sd = np.sqrt(np.diag(best.cov))
        open_ = [f"{p} {v:.2g}" for p, v, sdv in zip(names, spread, sd, strict=True) if v > 0.5 * sdv]
        if open_:
            how["torque_hold"] += ("; the holds are not told apart: their likelihood-weighted spread ("
                                   + ", ".join(open_) + ") is added to every sigma")
    return Calibration(sigma_theta=best.sigma_theta, hold=best.hold, rate=record.rate, initial=tuple(best.params),
                       initial_cov=best.cov, initial_crlb=best.crlb, initial_state=tuple(best.x0), model=model, how=how,
                       whiteness=white, sensor_offset=best.offset, hold_std=spread)


def _inflation(white, cov, crlb) -> np.ndarray | None:
    """sqrt(diag(cov) / diag(crlb)) (>= 1) when ``white`` says the residuals are not white."""
    if white is None or cov is None or crlb is None or not max(white) > WHITENESS:
        return None
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.sqrt(np.diag(cov) / np.diag(crlb))
    return np.where(np.isfinite(r), np.fmax(r, 1.0), 1.0)


def _hold_std(compared: dict, best, white) -> tuple[float, ...]:
    """Per tissue parameter, the root mean square of its move from the chosen hold's fit to each
    other hold's, weighted by the holds' likelihoods (SI): what the choice of hold leaves open.
    ``compared``: each hold's fit at the same integrator step. With white residuals the weights are
    the likelihoods themselves, and a hold behind by tens (10 kHz) to thousands weighs nothing.
    Coloured residuals overstate the likelihoods' gaps by about the sandwich inflation squared:
    with AR(1) noise (0.8) the gaps were 40-90 in favour of the true 'cubic' on 8 of 9 records,
    4-13 by an AR-whitened likelihood (inflation 2.5-2.9), and on the 9th 'linear' led by 2.3
    (AR-whitened: 'cubic' by 0.2), with its c 5.6 of its inflated sigma off."""
    infl = _inflation(white, best.cov, best.crlb)
    scale = 1.0 if infl is None else float(np.mean(infl ** 2))
    fits = list(compared.values())
    ll = np.array([f.loglik for f in fits]) / scale
    w = np.exp(ll - ll.max())
    w /= w.sum()
    ref = compared[best.hold].params
    moves = np.array([f.params - ref for f in fits])
    return tuple(float(v) for v in np.sqrt(w @ moves ** 2))


def _sensor_offset(record: Record, g: GripperParams, model: str, best, mode: str, how: dict, *, testable: bool,
                   holds: dict | None = None, coarse: int | None = None):
    """The hold's fit with the sensors' offsets fitted when ``mode`` and the fit's score test ask
    for it (``how['sensor_offset']`` says what was done), else ``best`` itself. ``testable``: the
    fit's residuals are a sensor's noise (:func:`_whiteness` is not None), not the integrator's
    error on noise-free angles. ``holds``: each candidate hold's fit (at the integrator's step
    ``coarse``) when the hold was chosen among them; with the offsets fitted it is chosen again
    (:func:`_offset_hold`)."""
    from .oe import fit_output_error

    test = best.offset_test
    if mode == "none":
        how["sensor_offset"] = "none (given: the sensors read zero at the jaws' neutral position)"
        return best
    if mode == "auto" and (test is None or not testable):
        how["sensor_offset"] = "none (not testable on this record)"
        return best
    names = model_class(model).param_names
    if test is not None:
        j = int(np.argmax(np.abs(test.shift)))
        said = (f"score test {test.statistic:.3g} (chi-square, 2 dof: p = {test.p_value:.2g}); an offset of "
                f"{test.offset[0]:.3g} rad on theta2 and {test.offset[1]:.3g} rad on theta4 would move {names[j]} by "
                f"{test.shift[j]:+.2g} sigma")
        if mode == "auto" and not (test.statistic > OFFSET_CHI2 and abs(test.shift[j]) > OFFSET_SHIFT):
            how["sensor_offset"] = f"none: {said}"
            return best
    else:
        said = "fitting them was asked for"
    try:
        # from the fit without them (the offsets enter linearly): no grid of starts, which that fit had
        fit = fit_output_error(record, g, model=model, hold=best.hold, start=best.params, start_state=best.x0,
                               fit_offset=True, fallback=False)
    except EstimationError as exc:
        how["sensor_offset"] = f"none: the fit with the offsets failed ({exc}); {said}"
        return best
    if holds is not None:  # an offset left in the angles also skews the holds' likelihoods
        fit = _offset_hold(record, g, model, holds, fit, coarse, how)
    how["sensor_offset"] = _fitted(fit, said)
    return fit


def _fitted(fit, said: str) -> str:
    """``how['sensor_offset']`` of a fit with the offsets."""
    return (f"fitted, {fit.offset[0]:.3g} rad (theta2) and {fit.offset[1]:.3g} rad (theta4), the reading minus the "
            f"angle, taken off the record and counted in the bounds: {said}")


def _offset_hold(record: Record, g: GripperParams, model: str, fits: dict, fit, coarse, how: dict):
    """The torque hold chosen again with the sensors' offsets fitted, ``fit`` (the first choice's
    fit with them) or the better hold's. An offset left in the readings is a model error that the
    holds' fits take up differently: a 2 s, 10 kHz open-loop record of a smooth torque with an
    offset of 7 noise std on theta2 chose 'linear' over the true 'cubic' by 15 in log-likelihood,
    and its c came out 8 sigma off; with the offsets fitted 'cubic' wins by thousands."""
    from .oe import fit_output_error

    again = {}
    for h, f in fits.items():  # at the integrator's own step, as the first comparison
        s = fit if h == fit.hold else f
        try:
            again[h] = fit_output_error(record, g, model=model, hold=h, start=s.params, start_state=s.x0,
                                        fit_offset=True, fallback=False, max_nfev=20, nsub=coarse)
        except EstimationError as exc:
            how[f"fit_{h}_offset"] = str(exc)
    if not again:
        return fit
    h = max(again.values(), key=lambda f: f.loglik).hold
    ll = ", ".join(f"{k} {f.loglik - again[h].loglik:+.4g}" for k, f in again.items())
    how["torque_hold"] += f"; chosen again with the sensors' offsets fitted: {h} ({ll})"
    if h == fit.hold:
        return fit
    try:  # the new winner at the fit's fine step, to convergence
        return fit_output_error(record, g, model=model, hold=h, start=again[h].params, start_state=again[h].x0,
                                fit_offset=True, fallback=False)
    except EstimationError as exc:
        how[f"fit_{h}_offset"] = str(exc)
        return fit


def _whiteness(record: Record, residual) -> tuple[float, float] | None:
    """:func:`microgrip.calibrate.whiteness` of each angle's fit residual; None for a fit at the
    integrator's own accuracy (a noise-free record: its residual is the integrator's error)."""
    from .oe import NOISE_FREE_FIT

    out = []
    for j in range(2):
        r = residual[:, j]
        signal = float(np.sqrt(np.mean(np.square(record.theta[:, j] - record.theta[:, j].mean()))))
        rms = float(np.sqrt(np.mean(np.square(r))))
        w = whiteness(r)
        if not (rms > NOISE_FREE_FIT * signal) or not math.isfinite(w):
            return None
        out.append(w)
    return (out[0], out[1])


def residual_inflation(calibration: Calibration) -> np.ndarray | None:
    """Per tissue parameter, the calibration fit's sigma over its white-noise bound,
    ``sqrt(initial_cov / initial_crlb)`` on the diagonal (>= 1), when the fit's residuals are not
    white (:attr:`~microgrip.calibrate.Calibration.whiteness` above :data:`WHITENESS` on either
    angle); None when they are, or without a fit.

    The fit's covariance is then the Newey-West sandwich of its scores: the record's noise is
    coloured (a sensor's bandwidth, a low-passed readout) or the model leaves something out, and
    the white-noise bound understates what any estimator that assumes white noise can reach. On a
    2 s, 10 kHz record with AR(1) angle noise (coefficient 0.8) the sandwich was 2.5-2.9 times the
    bound, and ``ekf`` and ``ukf``, whose sigma sat at the bound, were up to 5.7 of it off (``oe``
    2.1 of its sandwich sigma). :func:`estimators.runner.run` floors every method's sigma at the
    bound times this factor.
    """
    return _inflation(calibration.whiteness, calibration.initial_cov, calibration.initial_crlb)


def misfit(record: Record, calibration: Calibration) -> tuple[float, float] | None:
    """RMS of the calibration's output-error residuals over the record's model-free noise floor,
    per angle (theta2, theta4); None when the calibration holds no fit. A channel whose floor is
    zero (constant, or a low-order polynomial, over the whole record: a dead sensor) reads inf
    when the fit leaves any residual on it, 1 when it leaves none.

    Both measure the same white noise when the model explains the record: at most 1.08 on 108
    records of the right model (``benchmarks/bench_misfit.py``: open loop and the digital grip,
    30-60 dB, 2-10 kHz, both engines; median 0.99 and 0.91). Above :data:`MISFIT` the
    residuals hold something the model does not: noise on the torque columns (30-60 dB on tau2
    gave 5-98 on theta4), other gripper constants, another tissue model, other units; the
    estimates and their bounds then assume a model the record contradicts. Below 1 the floor is
    the larger (signal left in the high-order differences of a coarsely sampled record): no
    verdict.
    """
    if calibration.initial is None:
        return None
    floor = noise_floor(record)
    out = []
    for s, f in zip(calibration.sigma_theta, floor, strict=True):
        out.append(s / f if f > 0 else (math.inf if s > 0 else 1.0))
    return (out[0], out[1])


def correlated_share(record: Record, calibration: Calibration) -> tuple[float, float] | None:
    """Root-mean-square autocorrelation of the calibration fit's residuals over the lags of
    :func:`microgrip.calibrate.whiteness`, per angle: ``sqrt(whiteness / n)``, n the record's
    samples. For a residual of white noise plus a smooth model error it is about the error's share
    of the residual variance; white noise gives ~1 / sqrt(n). None where the whiteness is."""
    w = calibration.whiteness
    if w is None:
        return None
    return (math.sqrt(w[0] / record.n), math.sqrt(w[1] / record.n))

