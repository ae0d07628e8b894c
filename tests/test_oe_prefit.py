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
