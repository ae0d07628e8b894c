"""A constant offset on the angle sensors: the output-error fit's score test, the fit with the
offsets as nuisance parameters, and the calibration that chooses between them.

The model's angles are zero at the jaws' neutral position; a sensor whose zero is off by a tenth
of the noise moves k by ~10 sigma on a 2 s, 40 dB record, while the residuals' level and whiteness
show nothing."""

import json

import numpy as np
import pandas as pd
import pytest

from estimators.bounds import crlb_history
from estimators.calibration import OFFSET_CHI2, calibrate
from estimators.oe import fit_output_error
from microgrip.calibrate import Calibration
from microgrip.controller import OpenLoop
from microgrip.errors import SettingError
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TISSUE = Tissue(3e-5, 8e-4)


@pytest.fixture(scope="module")
def clean():
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=3))
    df = simulate(TISSUE, ctrl, duration=1.0, rate=10_000.0, noise=Noise.angles(40, seed=21))
    return record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])


def _offset(rec, b):
    return rec.with_theta(rec.theta + np.asarray(b)[None, :])


def _z(fit):
    return (fit.params - TISSUE.as_array()) / np.sqrt(np.diag(fit.cov))


@pytest.fixture(scope="module")
def offset_by():
    # a tenth of theta2's noise std (theta4 the same share of its RMS, the other way)
    def of(rec):
        return np.array([0.1, -0.1]) * np.array(calibrate(rec, hold="cubic").sigma_theta)
    return of


def test_the_score_test_sees_an_offset_a_tenth_of_the_noise_and_predicts_the_refit(clean, offset_by):
    b = 3 * offset_by(clean)
    plain = fit_output_error(_offset(clean, b), hold="cubic")
    test = plain.offset_test
    assert test.statistic > OFFSET_CHI2
    assert abs(_z(plain)[1]) > 3  # k is off, silently
    both = fit_output_error(_offset(clean, b), hold="cubic", fit_offset=True)
    # two independent methods: one Gauss-Newton step at the plain optimum (the score test) and the
    # converged fit with the offsets: the same offsets and the same move of the parameters
    np.testing.assert_allclose(test.offset, both.offset, rtol=0.05)
    np.testing.assert_allclose(test.offset, b, rtol=0.25, atol=3 * max(test.offset_std))
    moved = (np.log(both.params) - np.log(plain.params)) / np.sqrt(np.diag(plain.cov)) * plain.params
    shift = np.array(test.shift)
    assert abs(moved[1] - shift[1]) < 0.1 * abs(shift[1])
    # the likelihood ratio of the two fits is the score statistic's large-sample twin
    lr = 2 * (both.loglik - plain.loglik)
    assert lr == pytest.approx(test.statistic_white, rel=0.2)
    assert abs(_z(both)[1]) < 3


def test_with_the_offsets_fitted_a_constant_offset_changes_nothing_but_the_offsets(clean, offset_by):
    # the model reads theta + b: adding a constant to the readings moves b by it, and nothing else
    a = fit_output_error(clean, hold="cubic", fit_offset=True)
    b = offset_by(clean) * 7
    s = fit_output_error(_offset(clean, b), hold="cubic", fit_offset=True, start=a.params, start_state=a.x0)
    np.testing.assert_allclose(s.params, a.params, rtol=1e-5)
    np.testing.assert_allclose(np.array(s.offset) - np.array(a.offset), b, rtol=1e-3, atol=1e-3 * np.abs(b).max())
    np.testing.assert_allclose(np.sqrt(np.diag(s.cov)), np.sqrt(np.diag(a.cov)), rtol=1e-3)


def test_an_unknown_zero_costs_k_information_and_the_bound_counts_it(clean):
    cal = calibrate(clean, hold="cubic")
    assert cal.sensor_offset is None  # a record without an offset: not fitted
    with_b = Calibration(sigma_theta=cal.sigma_theta, hold=cal.hold, rate=cal.rate, initial=cal.initial,
                         initial_state=cal.initial_state, sensor_offset=(0.0, 0.0))
    idx = np.array([clean.n - 1])
    without, with_ = crlb_history(clean, None, cal, idx)[0], crlb_history(clean, None, with_b, idx)[0]
    # more nuisance parameters never shrink a bound; k's static deflection no longer tells k
    assert np.all(with_ >= without * (1 - 1e-9))
    assert with_[1] > 1.1 * without[1]
    fit = fit_output_error(clean, hold="cubic", fit_offset=True)
    np.testing.assert_allclose(np.sqrt(np.diag(fit.crlb)), with_, rtol=0.05)


def test_calibration_fits_the_offsets_only_where_the_record_shows_them(clean, offset_by):
    cal = calibrate(clean, hold="cubic")
    assert cal.sensor_offset is None and cal.how["sensor_offset"].startswith("none: score test")
    b = 3 * offset_by(clean)
    cal_b = calibrate(_offset(clean, b), hold="cubic")
    assert cal_b.sensor_offset is not None and cal_b.how["sensor_offset"].startswith("fitted")
    np.testing.assert_allclose(cal_b.sensor_offset, b, rtol=0.25, atol=3e-2 * np.abs(b).max())
    assert cal_b.to_dict()["sensor_offset_rad"] == list(cal_b.sensor_offset)
    never = calibrate(_offset(clean, b), hold="cubic", sensor_offset="none")
    assert never.sensor_offset is None
    with pytest.raises(SettingError, match="sensor_offset"):
        calibrate(clean, hold="cubic", sensor_offset="sometimes")
    with pytest.raises(SettingError, match="sensor_offset"):
        Calibration(sigma_theta=(1e-6, 1e-6), hold="zoh", rate=1e4, sensor_offset=(1e-6, float("nan")))
    with pytest.raises(SettingError, match="minus_offset"):
        clean.minus_offset([1e-6])


def test_estimate_takes_the_offset_off_and_keeps_its_sigma_honest(tmp_path, capsys, clean, offset_by):
    from microgrip.cli import main

    rec = _offset(clean, 3 * offset_by(clean))
    path = tmp_path / "offset.csv"
    pd.DataFrame({"t": rec.t, "theta2": rec.theta[:, 0], "theta4": rec.theta[:, 1], "tau2": rec.tau[:, 0],
                  "tau4": rec.tau[:, 1]}).to_csv(path, index=False)
    for mode in ("auto", "none"):
        capsys.readouterr()
        out_csv = tmp_path / f"{mode}.csv"
        assert main(["estimate", str(path), "--torque-hold", "cubic", "--sensor-offset", mode,
                     "--out", str(out_csv)]) == 0
        text = capsys.readouterr().out
        side = json.loads(out_csv.with_suffix(".json").read_text())
        z = (side["estimate"]["k"] - TISSUE.k) / side["std"]["k"]
        if mode == "auto":
            assert "sensor_offset: fitted" in text and "sensor_offset_rad" in side["calibration"]
            assert abs(z) < 3 and side["std"]["k"] >= side["crlb"]["k"] * (1 - 1e-9)
        else:
            assert "sensor_offset" not in text and abs(z) > 3  # the failure the test is there for


def test_a_large_offset_neither_misleads_the_choice_of_hold_nor_sends_the_fit_to_its_grid(clean):
    # theta4's zero off by ~80 of its noise std (a jaw-4 torque bias of 1 % of tau2's RMS reads
    # so): without the offsets fitted 'linear' fitted the smooth torque's record better than
    # 'cubic', and with the offsets then fitted on 'linear' c came out 8 sigma off
    b = np.array([0.0, 80.0]) * np.array(calibrate(clean, hold="cubic").sigma_theta)
    rec = _offset(clean, b)
    cal = calibrate(rec)
    assert cal.hold == "cubic" and cal.sensor_offset is not None
    np.testing.assert_allclose(cal.sensor_offset, b, atol=0.05 * b[1])
    z = (np.array(cal.initial) - TISSUE.as_array()) / np.sqrt(np.diag(cal.initial_cov))
    assert np.all(np.abs(z) < 3), z
    # the residuals far above the noise are the offset's, not a poor start's: no grid of starts
    # (it took ~450 simulations and ended where it began)
    plain = fit_output_error(rec, hold="cubic", start=cal.initial, start_state=cal.initial_state)
    assert plain.nfev < 120
