"""reopen() through the runner's change detection: rls and kf follow a tissue switch."""

import numpy as np
import pytest
from conftest import record

from estimators.detect import Detector
from estimators.kalman import KalmanRLS
from estimators.rls import ForgettingFactorRLS
from estimators.runner import run
from microgrip.controller import OpenLoop
from microgrip.measure import Noise
from microgrip.params import Tissue, TissueSchedule
from microgrip.signals import Multisine
from microgrip.simulate import simulate

FIRST, SECOND = Tissue(3e-5, 8e-4), Tissue(6e-5, 1.6e-3)
AT = 0.4
#: the smoothing window spreads the switch over a few ms either side
SPREAD = 0.01


@pytest.fixture(scope="module")
def switched():
    ctrl = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10))
    sched = TissueSchedule.switch(FIRST, SECOND, at=AT)
    from estimators.calibration import calibrate

    rec = record(simulate(sched, ctrl, duration=0.8, noise=Noise.angles(50, seed=4)))
    return rec, calibrate(rec, fit=False)


@pytest.mark.parametrize("make", [lambda: ForgettingFactorRLS(lam=1.0, p0=1e60, joints="2"),
                                  lambda: KalmanRLS(joints="2")], ids=["rls", "kf"])
def test_detected_switch_reopens_and_the_estimate_follows(switched, make):
    rec, cal = switched
    h = run(make(), rec, calibration=cal, bound=False, detect=Detector())
    alarms = h.attrs["alarms_s"]
    assert len(alarms) >= 1 and any(AT - SPREAD <= a <= AT + 0.1 for a in alarms), alarms
    assert all(a >= AT - SPREAD for a in alarms)  # no false alarm before the switch
    first = h[h.t < AT].iloc[-1]
    last = h.iloc[-1]
    truth2 = np.array([SECOND.c, SECOND.k])
    err = last[["c", "k"]].to_numpy(float) - truth2
    sd = last[["c_std", "k_std"]].to_numpy(float)
    assert np.all(np.abs(err) < 4 * sd)  # the second tissue, within its honest sigma
    assert np.all(np.abs(err / truth2) < 0.05)
    # the covariance re-opened at the alarm: right after it, sigma is far above the one before
    after = h[h.t > alarms[0]].iloc[0]
    assert after["k_std"] > 100 * first["k_std"]
    # without detection lam = 1 averages the two tissues
    stale = run(make(), rec, calibration=cal, bound=False).iloc[-1]
    assert np.all(np.abs(stale[["c", "k"]].to_numpy(float) / truth2 - 1) > 0.1)
