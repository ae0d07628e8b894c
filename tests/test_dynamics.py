import control as ct
import numpy as np
import pytest
import scipy.optimize

from microgrip.controller import OpenLoop
from microgrip.dynamics import accelerations, gripper_system, stored_energy
from microgrip.kinematics import chain
from microgrip.params import GripperParams, Tissue, paper_case
from microgrip.signals import Constant, Zero
from microgrip.simulate import simulate


@pytest.mark.parametrize("case", [1, 2, 3])
def test_linearize_matches_analytic_small_signal_model(case):
    g, tis = GripperParams(), paper_case(case)
    lin = ct.linearize(gripper_system(g), np.zeros(4), np.zeros(2), params=tis.as_params())
    s = g.l * np.sin(g.th2_hat)
    ks, cs = tis.k * s**2, tis.c * s**2
    K = np.array([[g.k2 + ks, -ks], [-ks, g.k4 + ks]])
    C = np.array([[g.c2 + cs, -cs], [-cs, g.c4 + cs]])
    Minv = np.diag([1 / g.I2, 1 / g.I4])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ C]])
    B = np.vstack([np.zeros((2, 2)), Minv])
    np.testing.assert_allclose(lin.A, A, rtol=1e-4, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(lin.B, B, rtol=1e-6)


def test_passivity_stored_energy_never_increases_with_zero_torque():
    tis = paper_case(1)
    df = simulate(tis, OpenLoop(Zero(), Zero()), duration=0.05, rate=50_000,
                  initial_state=(-1e-3, 2e-4, 0.5, -0.2))
    e = stored_energy(df.theta2, df.theta4, df.theta2_dot_true, df.theta4_dot_true, tis).to_numpy()
    assert e[-1] < 0.1 * e[0]
    assert np.max(np.diff(e)) <= 1e-7 * e[0]  # integration error only, no energy created


def test_symmetric_torques_give_mirror_motion():
    df = simulate(paper_case(1), OpenLoop(Constant(-2e-10), Constant(2e-10)), duration=0.05)
    np.testing.assert_allclose(df.theta2, -df.theta4, atol=1e-9 * df.theta2.abs().max())
    th3 = chain(df.theta2, df.theta4).th3
    assert np.max(np.abs(th3)) < 1e-9


@pytest.mark.parametrize("case", [1, 3])
def test_static_stiffness_relation_at_steady_state(case):
    tis = paper_case(case)
    df = simulate(tis, OpenLoop(Constant(-3e-10), Zero()), duration=1.5, rate=2000)
    end = df.iloc[-1]
    assert abs(end.theta2_dot_true) < 1e-9 and abs(end.theta4_dot_true) < 1e-9  # at rest (rad/s)
    s4 = chain(end.theta2, end.theta4).s4
    k_est = GripperParams().k4 * end.theta4 / (s4 * end.u_true)
    assert k_est == pytest.approx(tis.k, rel=1e-6)
    # independent check: solve the static equations directly
    def residual(th):
        a2, a4, *_ = accelerations(th[0] * 1e-3, th[1] * 1e-3, 0, 0, -3e-10, 0, tis)
        return [a2, a4]
    th = scipy.optimize.fsolve(residual, [end.theta2 * 1e3, end.theta4 * 1e3], xtol=1e-14) * 1e-3
    np.testing.assert_allclose([end.theta2, end.theta4], th, rtol=1e-7)


def test_accelerations_sign_conventions():
    a2, a4, u, ud, f = accelerations(-1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, Tissue(1e-6, 1e-3))
    assert u < 0 and f < 0  # squeezed: compression, force negative
    assert a2 > 0  # jaw 2 pushed back open
    assert a4 < 0  # passive jaw 4 pushed open (th4 < 0)
