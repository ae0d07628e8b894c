"""The record's calibration: the residual whiteness check against its null distribution and a
model that misses part of the record."""

import numpy as np
import pytest

from estimators.calibration import WHITENESS, calibrate
from microgrip.calibrate import WHITENESS_LAGS, Calibration, whiteness
from microgrip.controller import OpenLoop
from microgrip.errors import SettingError
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate


def test_whiteness_of_white_noise_is_its_chi_square_mean():
    # n sum rho_l^2 / L is chi2_L / L for white noise: mean 1, std sqrt(2 / L)
    rng = np.random.default_rng(11)
    w = np.array([whiteness(rng.normal(size=5000)) for _ in range(200)])
    assert abs(w.mean() - 1.0) < 0.06
    assert abs(w.std() - np.sqrt(2 / WHITENESS_LAGS)) < 0.06
    assert w.max() < WHITENESS


def test_whiteness_of_correlated_residuals_grows_with_n():
    # AR(1) with a = 0.3: rho_l = a^l, so n sum rho^2 / L = n a^2 (1 - a^2L) / (1 - a^2) / L
    rng = np.random.default_rng(12)
    a, n = 0.3, 20000
    e = rng.normal(size=n)
    x = np.empty(n)
    x[0] = e[0]
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    expected = n * a ** 2 / (1 - a ** 2) / WHITENESS_LAGS
    assert whiteness(x) == pytest.approx(expected, rel=0.15)
    assert np.isnan(whiteness(np.zeros(100))) and np.isnan(whiteness(np.ones(5)))


def test_calibration_whiteness_is_validated():
    with pytest.raises(SettingError, match="whiteness"):
        Calibration(sigma_theta=(1e-6, 1e-6), hold="zoh", rate=1e4, whiteness=(1.0, -2.0))
    cal = Calibration(sigma_theta=(1e-6, 1e-6), hold="zoh", rate=1e4, whiteness=(1.0, 2.0))
    assert cal.to_dict()["residual_whiteness"] == [1.0, 2.0]


def _record(rate, top, oversample, seed):
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, top, 8, offset=-1e-10, seed=3))
    df = simulate(Tissue(3e-5, 8e-4), ctrl, duration=1.0, rate=oversample * rate,
                  noise=Noise.angles(40, seed=seed)).iloc[::oversample]
    return record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]].reset_index(drop=True))


def test_the_fit_residuals_are_white_where_the_model_explains_the_record_and_not_where_it_cannot():
    # a record of the model (torque band 2-200 Hz, any hold rebuilds it): white residuals; a
    # continuous torque with tones up to 0.42 of the 2 kHz rate, sampled from a 20 kHz simulation:
    # no hold rebuilds the torque between samples, the residuals carry it
    right = calibrate(_record(2000.0, 200.0, 1, seed=5))
    assert max(right.whiteness) < 2.0
    wrong = calibrate(_record(2000.0, 840.0, 10, seed=5))
    assert max(wrong.whiteness) > 10 * WHITENESS


def test_estimate_warns_where_no_hold_rebuilds_the_torque(tmp_path, capsys):
    import json

    import pandas as pd

    from estimators.calibration import SHARE
    from microgrip.cli import main

    for name, top, over in (("right", 200.0, 1), ("wrong", 840.0, 10)):
        rec = _record(2000.0, top, over, seed=6)
        path = tmp_path / f"{name}.csv"
        pd.DataFrame({"t": rec.t, "theta2": rec.theta[:, 0], "theta4": rec.theta[:, 1], "tau2": rec.tau[:, 0],
                      "tau4": rec.tau[:, 1]}).to_csv(path, index=False)
        capsys.readouterr()
        assert main(["estimate", str(path), "--out", str(tmp_path / f"{name}_est.csv")]) == 0
        out = capsys.readouterr().out
        share = json.loads((tmp_path / f"{name}_est.json").read_text())["residual_autocorrelation"]
        assert ("residuals are not white noise" in out) == (name == "wrong"), out
        assert (max(share) > SHARE) == (name == "wrong")
