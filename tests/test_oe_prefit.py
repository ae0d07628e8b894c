"""The output-error fit's pre-fit on a long record's opening reaches the optimum the whole-record
search reaches (it only changes where the search starts)."""

import numpy as np

from estimators import oe
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import Tissue
from microgrip.records import record_from_frame
from microgrip.signals import Multisine
from microgrip.simulate import simulate


def test_prefit_reaches_the_whole_record_optimum():
    tissue = Tissue(c=3.7e-9, k=1.2e-3)  # little damping: the regression start of c is poor
    df = simulate(tissue, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=0)),
                  duration=oe.PREFIT_MIN * 1e-4, rate=10_000.0, noise=Noise.angles(40.0, seed=3))
    rec = record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])
    assert rec.n >= oe.PREFIT_MIN
    direct = oe.fit_output_error(rec, hold="cubic", prefit=False)
    staged = oe.fit_output_error(rec, hold="cubic")
    assert direct.converged and staged.converged
    sd = np.sqrt(np.diag(direct.crlb))
    np.testing.assert_array_less(np.abs(staged.params - direct.params), 1e-3 * sd)  # the same optimum
    assert abs(staged.loglik - direct.loglik) < 1e-3
    np.testing.assert_allclose(staged.sigma_theta, direct.sigma_theta, rtol=1e-6)
    assert np.all(np.abs(staged.params - tissue.as_array()) <= 3 * sd)


def _record(tissue, seconds, seed):
    df = simulate(tissue, OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10, seed=0)),
                  duration=seconds, rate=10_000.0, noise=Noise.angles(40.0, seed=seed))
    return record_from_frame(df[["t", "theta2", "theta4", "tau2", "tau4"]])


def test_scan_finds_the_damping_the_regression_cannot_give():
    # nearly undamped (the paper's third sample): the derived regression's c is negative; the scan's
    # cost, the residual after the best initial state, is smallest within a decade of the truth
    tissue = Tissue(c=8.4e-11, k=2.5e-5)
    rec = _record(tissue, 0.5, 1)
    g = oe.GripperParams()
    w = oe.regression_start(rec, g, "cubic")
    assert w[0] <= 0  # the case the scan is for
    cls = oe.model_class("kelvin-voigt")
    x0 = oe._initial_state(rec, 4)
    start = oe._positive_start(w, cls)
    got = oe._scan_start(rec, g, cls, "cubic", oe.noise_floor(rec), oe.oe_substeps(rec.dt, g), x0, start,
                         np.array([True, False]))
    assert got[1] == start[1]  # the usable parameter is kept
    assert abs(np.log10(got[0] / tissue.c)) < 1.0
    # without the initial state projected out the guessed state's transient decides: the cost falls
    # towards the smallest damping of the range
    plain = oe._scan_start(rec, g, cls, "cubic", oe.noise_floor(rec), oe.oe_substeps(rec.dt, g), x0, start,
                           np.array([True, False]), project=False)
    assert plain[0] < 1e-3 * tissue.c


def test_a_parameter_the_opening_cannot_see_reaches_the_whole_record_optimum():
    # the paper's second sample: the opening eighth puts k on its bound; the whole record fixes it
    tissue = Tissue(c=8.4e-3, k=2.5e-6)
    rec = _record(tissue, oe.PREFIT_MIN * 1e-4, 2)
    opening = oe.fit_output_error(rec.window(0, rec.n // oe.PREFIT_FRACTION), hold="cubic", prefit=False)
    assert "k" in opening.at_bound or np.sqrt(opening.crlb[1, 1]) > opening.params[1]
    direct = oe.fit_output_error(rec, hold="cubic", prefit=False)
    staged = oe.fit_output_error(rec, hold="cubic")
    sd = np.sqrt(np.diag(direct.crlb))
    np.testing.assert_array_less(np.abs(staged.params - direct.params), 1e-2 * sd)
    assert abs(staged.loglik - direct.loglik) < 1e-2
