import numpy as np
import pandas as pd
import pytest

from microgrip.controller import OpenLoop, SafeGrip
from microgrip.measure import ChannelNoise, Noise
from microgrip.params import ParameterError, TissueSchedule, paper_case
from microgrip.signals import Multisine, Sine
from microgrip.simulate import COLUMNS, SENSOR_DERIVATIVE_COLUMNS, simulate


@pytest.mark.parametrize("case", [1, 2, 3])
def test_engines_agree_on_paper_cases(case):
    sg = SafeGrip(excitation=Sine(1e-11, 20.0))
    fast = simulate(paper_case(case), sg, duration=0.04, engine="fast")
    ctrl = simulate(paper_case(case), sg, duration=0.04, engine="control")
    for col in ("theta2", "theta4"):
        err = np.max(np.abs(fast[col] - ctrl[col])) / np.max(np.abs(ctrl[col]))
        assert err <= 1e-6, (col, err)


def test_engines_agree_in_open_loop_across_a_tissue_switch():
    sched = TissueSchedule.switch(paper_case(1), paper_case(3), at=0.02)
    ol = OpenLoop(tau2=Multisine(5e-11, 20.0, 400.0, 4, offset=-1e-10))
    fast = simulate(sched, ol, duration=0.04)
    ctrl = simulate(sched, ol, duration=0.04, engine="control")
    err = np.max(np.abs(fast.theta2 - ctrl.theta2)) / np.max(np.abs(ctrl.theta2))
    assert err <= 1e-6
    assert fast.c_true.iloc[0] == 8.4e-6 and fast.c_true.iloc[-1] == 8.4e-11


def test_schema_units_and_consistency():
    df = simulate(paper_case(1), duration=0.01, rate=5000)
    assert tuple(df.columns) == COLUMNS
    assert len(df) == 51 and df.t.iloc[-1] == pytest.approx(0.01)
    assert not set(SENSOR_DERIVATIVE_COLUMNS) & set(df.columns)  # no rate sensor unless asked
    assert set(SENSOR_DERIVATIVE_COLUMNS) <= set(simulate(paper_case(1), duration=0.01, rate_sensor=True).columns)
    # derivative columns are consistent with the angles
    np.testing.assert_allclose(np.gradient(df.theta2, df.t)[5:-5], df.theta2_dot_true[5:-5],
                               atol=0.02 * df.theta2_dot_true.abs().max())


def test_noise_snr_is_relative_to_channel_rms_and_seeded():
    clean = simulate(paper_case(1), OpenLoop(Multisine(5e-11, offset=-1e-10)), duration=0.2)
    noisy = simulate(paper_case(1), OpenLoop(Multisine(5e-11, offset=-1e-10)), duration=0.2,
                     noise=Noise.angles(40, seed=3))
    again = simulate(paper_case(1), OpenLoop(Multisine(5e-11, offset=-1e-10)), duration=0.2,
                     noise=Noise.angles(40, seed=3))
    pd.testing.assert_frame_equal(noisy, again)
    np.testing.assert_array_equal(noisy.theta2_true, clean.theta2)
    e = noisy.theta2 - noisy.theta2_true
    rms = np.sqrt(np.mean(clean.theta2**2))
    assert np.std(e) == pytest.approx(rms * 1e-2, rel=0.05)
    sig = simulate(paper_case(1), duration=0.05, noise=Noise(tau2=ChannelNoise(sigma=1e-12), seed=1))
    assert np.std(sig.tau2 - sig.tau2_true) == pytest.approx(1e-12, rel=0.1)
    np.testing.assert_array_equal(sig.theta2, sig.theta2_true)  # exact angles: truth == measurement


@pytest.mark.parametrize("kwargs,match", [
    ({"duration": -1.0}, "duration"), ({"rate": float("nan")}, "rate"), ({"engine": "rk4"}, "engine"),
    ({"controller": "pid"}, "controller"), ({"initial_state": (1, 2)}, "initial_state"),
])
def test_bad_arguments_get_clear_errors(kwargs, match):
    kwargs = {"duration": 0.01, **kwargs}
    with pytest.raises(ParameterError, match=match):
        simulate(paper_case(1), **kwargs)


@pytest.mark.parametrize("mode", ["safe-grip", "open-loop"])
@pytest.mark.parametrize("case", [1, 2])
def test_fast_engine_jacobian_matches_central_differences(mode, case):
    from microgrip import _compiled
    from microgrip.params import GripperParams

    tis, g = paper_case(case), GripperParams()
    if mode == "safe-grip":
        ctrl = SafeGrip(excitation=Sine(1e-11, 20.0))
        specs, m, cp = (ctrl.reference.spec(), ctrl.excitation.spec()), 1, ctrl.as_array()
    else:
        ctrl = OpenLoop(tau2=Multisine(5e-11, 20.0, 400.0, 4, offset=-1e-10))
        specs, m, cp = (ctrl.tau2.spec(), ctrl.tau4.spec()), 0, SafeGrip().as_array()
    q = _compiled.pack(g.as_array(), tis.c, tis.k, m, cp, *specs)
    scale = np.array([1e-6, 1e-6, 1e-4, 1e-4, 1e-11, 1e-6, 1e-4])
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(0.0, 30.0, 7) * scale  # includes squeezed states where the guard is active
        jac = _compiled.packed_jac(0.013, x, q)
        fd = np.empty((7, 7))
        for j in range(7):
            d = 1e-4 * scale[j]  # the dynamics are nearly linear at this scale: round-off dominates below
            xp, xm = x.copy(), x.copy()
            xp[j] += d
            xm[j] -= d
            fd[:, j] = (_compiled.packed_rhs(0.013, xp, q) - _compiled.packed_rhs(0.013, xm, q)) / (2 * d)
        # central differences are good to ~1e-9 of each row's largest term here
        tol = 1e-7 * np.abs(fd).max(axis=1, keepdims=True) * np.ones((1, 7))
        assert np.all(np.abs(jac - fd) <= tol), (jac - fd) / np.maximum(tol, 1e-300)
