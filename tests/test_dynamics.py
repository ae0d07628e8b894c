import control as ct
import numpy as np
import pytest
import scipy.optimize

from microgrip.controller import OpenLoop
from microgrip.dynamics import (
    accelerations,
    accelerations_core,
    gripper_system,
    jacobian_core,
    stored_energy,
    tissue_accelerations_core,
)
from microgrip.errors import SettingError
from microgrip.kinematics import chain
from microgrip.params import GripperParams, Tissue, paper_case
from microgrip.signals import Constant, Zero
from microgrip.simulate import simulate
from microgrip.tissue import HuntCrossley, Zener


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


# --- tissue models ---------------------------------------------------------------------------
HC = HuntCrossley(k=8.0, b=3e5, n=1.5)
ZE = Zener(k_e=2.5e-3, k_m=5e-3, c_m=1.7e-5)
MODELS_UNDER_TEST = (paper_case(1), paper_case(2), HC, ZE)


def test_generic_core_is_the_kelvin_voigt_core_for_kelvin_voigt():
    gp = GripperParams().as_array()
    rng = np.random.default_rng(5)
    for tis in (paper_case(1), paper_case(2), paper_case(3)):
        for _ in range(20):
            th = rng.normal(0, 1e-3, 2)
            w = rng.normal(0, 0.3, 2)
            tau = rng.normal(0, 1e-10, 2)
            old = accelerations_core(th[0], th[1], w[0], w[1], tau[0], tau[1], tis.c, tis.k, gp)
            new = tissue_accelerations_core(th[0], th[1], w[0], w[1], 0.0, tau[0], tau[1], tis.model_id,
                                            tis.as_array(), gp)
            assert new[2] == 0.0
            # the same model; the compiled kinematics differ from chain()'s by round-off
            np.testing.assert_allclose(np.array(new[:2] + new[3:]), np.array(old), rtol=1e-9,
                                       atol=1e-12 * np.abs(old).max())


@pytest.mark.parametrize("tis", MODELS_UNDER_TEST, ids=lambda t: f"{t.model}")
def test_analytic_jacobian_matches_complex_steps_of_the_model(tis):
    gp = GripperParams().as_array()
    p = tis.as_array()
    nx, n_p = 4 + tis.n_extra, len(p)
    x = np.array([-3e-4, -1e-4, 0.3, -0.2, 2e-8][:nx])  # squeezed (u < 0), moving
    tau = (-1e-10, 2e-11)
    jac = np.zeros((nx, nx + n_p))
    out = jacobian_core(tis.model_id, p, np.zeros(n_p, complex), gp, *x[:4], x[4] if nx > 4 else 0.0, *tau,
                        tis.n_extra, n_p, np.zeros(n_p), np.zeros(n_p), jac)

    def f(xc, pc):
        a2, a4, dxm, *_ = tissue_accelerations_core(*xc[:4], xc[4] if nx > 4 else 0j, *tau, tis.model_id, pc, gp)
        return np.array([xc[2], xc[3], a2, a4, dxm][:nx])

    h = 1e-30
    base = f(x.astype(complex), p.astype(complex)).real
    np.testing.assert_allclose(np.array(out)[:nx - 2], base[2:], rtol=1e-14)
    ref = np.empty((nx, nx + n_p))
    for j in range(nx):
        xc = x.astype(complex)
        xc[j] += 1j * h * max(abs(x[j]), 1e-12)
        ref[:, j] = f(xc, p.astype(complex)).imag / (h * max(abs(x[j]), 1e-12))
    for j in range(n_p):
        pc = p.astype(complex)
        pc[j] = p[j] * (1 + 1j * h)
        ref[:, nx + j] = f(x.astype(complex), pc).imag / h
    colmax = np.abs(ref).max(axis=0)
    assert np.all(np.abs(jac - ref) <= 1e-10 * np.abs(ref) + 1e-12 * colmax), (jac - ref) / colmax


def test_gripper_system_with_a_zener_sample_adds_its_state():
    g = GripperParams()
    sys = gripper_system(g, ZE)
    assert sys.nstates == 5 and sys.state_labels[-1] == "F_m"
    lin = ct.linearize(sys, np.zeros(5), np.zeros(2), params=ZE.as_params())
    jac = np.zeros((5, 8))
    jacobian_core(ZE.model_id, ZE.as_array(), np.zeros(3, complex), g.as_array(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                  0.0, 1, 0, np.zeros(3), np.zeros(3), jac)
    np.testing.assert_allclose(lin.A, jac[:, :5], rtol=1e-4, atol=1e-6 * np.abs(jac).max())
    with pytest.raises(SettingError, match="tissue="):
        gripper_system(g, tissue_model="hunt-crossley")
    with pytest.raises(SettingError, match="one model"):
        gripper_system(g, HC, tissue_model="zener")
    hc = gripper_system(g, HC)
    assert hc.nstates == 4 and set(hc.params) == {"k", "b", "n"}


@pytest.mark.parametrize("tis", MODELS_UNDER_TEST, ids=lambda t: f"{t.model}")
def test_discrete_gripper_update_is_a_zoh_step_of_the_compiled_integrator(tis):
    from microgrip import integrate as I

    g, dt = GripperParams(), 1e-4
    nx = 4 + tis.n_extra
    x = np.array([-3e-4, -1e-4, 0.3, -0.2, 2e-10][:nx])
    tau = np.array([[-1e-10, 2e-11], [5e-10, -4e-10]])  # the second row must not matter (zoh)
    sys = gripper_system(g, tis, dt=dt, nsub=3)
    assert sys.isdtime(strict=True) and sys.nstates == nx
    new = sys.dynamics(0.0, x, tau[0])
    states, _ = I.simulate_record(x, tau, "zoh", dt, 3, tis.model_id, tis.as_array(), g.as_array())
    np.testing.assert_allclose(new, states[1], rtol=1e-10, atol=1e-10 * np.abs(states[1]).max())
    assert np.array_equal(sys.dynamics(0.0, x, tau[0]), new)  # a pure function of (state, input, params)
    out = sys.output(0.0, x, tau[0])
    cont = gripper_system(g, tis).output(0.0, x, tau[0])
    np.testing.assert_allclose(out, cont, rtol=1e-12)
    with pytest.raises(SettingError, match="dt"):
        gripper_system(g, tis, nsub=2)
