import numpy as np
import pytest

from microgrip.kinematics import (
    chain,
    contact_points,
    deformation_core,
    deformation_gp_core,
    deformation_grad_core,
    deformation_rate,
)
from microgrip.params import GripperParams

rng = np.random.default_rng(7)
TH2 = rng.uniform(-5e-3, 5e-3, 200)
TH4 = rng.uniform(-5e-3, 5e-3, 200)


def test_closure_distance_between_contact_points_is_u_tilde():
    b, c = contact_points(TH2, TH4)
    ch = chain(TH2, TH4)
    np.testing.assert_allclose(np.linalg.norm(c - b, axis=-1), ch.u_tilde, rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(c[:, 1] - b[:, 1], c[:, 0] - b[:, 0]), ch.th3, atol=1e-12)


def test_neutral_configuration():
    g = GripperParams()
    ch = chain(0.0, 0.0, g)
    assert abs(ch.u) < 1e-18 and abs(ch.th3) < 1e-15
    assert ch.s2 == pytest.approx(g.l * np.sin(g.th2_hat), rel=1e-14) and ch.s2 == pytest.approx(ch.s4)


def test_s2_s4_are_the_partial_derivatives_of_u_tilde():
    h = 1e-9
    d2 = (chain(TH2 + h, TH4).u_tilde - chain(TH2 - h, TH4).u_tilde) / (2 * h)
    d4 = (chain(TH2, TH4 + h).u_tilde - chain(TH2, TH4 - h).u_tilde) / (2 * h)
    ch = chain(TH2, TH4)
    np.testing.assert_allclose(d2, ch.s2, rtol=1e-6)
    np.testing.assert_allclose(d4, -ch.s4, rtol=1e-6)


def test_u_dot_equals_numerical_derivative_of_u():
    t = np.linspace(0.0, 0.02, 20001)
    th2 = -1e-3 * np.sin(2 * np.pi * 50 * t)
    th4 = 4e-4 * np.cos(2 * np.pi * 80 * t)
    u = chain(th2, th4).u
    ud = deformation_rate(th2, th4, np.gradient(th2, t, edge_order=2), np.gradient(th4, t, edge_order=2))
    num = np.gradient(u, t, edge_order=2)
    np.testing.assert_allclose(num[5:-5], ud[5:-5], atol=1e-6 * np.max(np.abs(ud)))


def test_closing_jaw2_compresses_and_symmetric_closing_keeps_bc_horizontal():
    assert chain(-1e-3, 0.0).u < 0
    ch = chain(-2e-3, 2e-3)
    assert abs(ch.th3) < 1e-14 and ch.u < 0


def test_atan2_free_core_agrees_with_chain_to_round_off():
    g = GripperParams()
    ch = chain(TH2, TH4, g)
    u, s2, s4 = deformation_core(TH2, TH4, g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)
    np.testing.assert_allclose(s2, ch.s2, rtol=1e-13)
    np.testing.assert_allclose(s4, ch.s4, rtol=1e-13)
    # u = u~ - u_hat: both carry the round-off of u~ (~1.5e-4 m), ~1e-20 m
    np.testing.assert_allclose(u, ch.u, rtol=0, atol=1e-12 * g.u_hat)


def test_compiled_kinematics_agree_with_chain_and_carry_no_cancellation():
    g = GripperParams()
    gp = g.as_array()
    ch = chain(TH2, TH4, g)
    big = np.array([0.04, 0.07, -0.2])  # the series (|th| <= SMALL_ANGLE) and libm branches
    for k, (th2, th4) in enumerate(zip(np.concatenate([TH2, big]), np.concatenate([TH4, -big]), strict=True)):
        u, s2, s4 = deformation_gp_core(th2, th4, gp)
        ref = chain(th2, th4, g)
        assert s2 == pytest.approx(ref.s2, rel=1e-13) and s4 == pytest.approx(ref.s4, rel=1e-13)
        assert u == pytest.approx(ref.u, rel=0, abs=1e-12 * g.u_hat)
        if k < len(TH2):
            assert u == pytest.approx(ch.u[k], rel=0, abs=1e-12 * g.u_hat)
    # tiny displacements: u ~ 1e-16 m, relative precision kept (u~ - u_hat would lose 12 digits)
    u, _, _ = deformation_gp_core(-1e-13, 0.0, gp)
    assert u == pytest.approx(-1e-13 * g.l * np.sin(g.th2_hat), rel=1e-9)
    assert deformation_gp_core(0.0, 0.0, gp)[0] == 0.0  # the neutral configuration, exactly


def test_analytic_lever_arm_derivatives_match_complex_steps():
    g = GripperParams()
    gp = g.as_array()
    h = 1e-30
    for th2, th4 in zip(np.concatenate([TH2, [0.07]]), np.concatenate([TH4, [-0.1]]), strict=True):
        out = deformation_grad_core(th2, th4, gp)
        u, s2, s4 = deformation_gp_core(th2, th4, gp)
        assert out[:3] == (u, s2, s4)
        d2 = deformation_gp_core(complex(th2, h), complex(th4, 0.0), gp)
        d4 = deformation_gp_core(complex(th2, 0.0), complex(th4, h), gp)
        assert d2[0].imag / h == pytest.approx(s2, rel=1e-12)  # du/dth2 = s2
        assert d4[0].imag / h == pytest.approx(-s4, rel=1e-12)  # du/dth4 = -s4
        for got, want in ((out[3], d2[1]), (out[4], d4[1]), (out[5], d2[2]), (out[6], d4[2])):
            assert got == pytest.approx(want.imag / h, rel=1e-10, abs=1e-12 * g.l)
