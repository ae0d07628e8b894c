import numpy as np
import pytest

from microgrip.signals import PRBS, Chirp, Multisine, Ramp, Replay, SignalError, Sine, Step


def test_sine_step_ramp_values():
    t = np.array([0.0, 0.0125, 0.025])
    np.testing.assert_allclose(Sine(2.0, 20.0)(t), [0.0, 2.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(Step(3.0, t0=0.01)(t), [0.0, 3.0, 3.0])
    np.testing.assert_allclose(Ramp(1.0, rise=0.025)(t), [0.0, 0.5, 1.0])


def test_multisine_is_a_sum_of_its_components_and_seeded():
    m = Multisine(1.0, 1.0, 100.0, 5, offset=0.5, seed=4)
    f, phi = m.components()
    t = np.linspace(0, 1, 1001)
    ref = 0.5 + sum(np.sin(2 * np.pi * fi * t + p) for fi, p in zip(f, phi, strict=False))
    np.testing.assert_allclose(m(t), ref, atol=1e-12)
    np.testing.assert_array_equal(m(t), Multisine(1.0, 1.0, 100.0, 5, offset=0.5, seed=4)(t))


def test_chirp_instantaneous_frequency_sweeps():
    c = Chirp(1.0, f0=10.0, f1=50.0, duration=1.0)
    t = np.linspace(0, 1, 200001)
    x = c(t)
    crossings = t[1:][np.diff(np.signbit(x)) != 0]
    # mean frequency 20 Hz over the first half, 40 Hz over the second: 10 and 20 periods
    assert np.sum(crossings < 0.5) / 2 == pytest.approx(10.0, abs=0.5)
    assert np.sum(crossings > 0.5) / 2 == pytest.approx(20.0, abs=0.5)


def test_prbs_is_a_max_length_sequence_of_two_levels():
    p = PRBS(2.0, bit_period=0.01, order=5, offset=1.0, seed=3, duration=0.31)
    t = (np.arange(31) + 0.5) * 0.01
    v = p(t)
    assert set(np.unique(v)) == {-1.0, 3.0}
    assert np.sum(v == 3.0) == 16  # an m-sequence of order 5 has 16 ones and 15 zeros
    assert len(p.breakpoints()) > 5


def test_replay_interpolates_linearly_and_rejects_bad_axes():
    r = Replay((0.0, 1.0, 3.0), (0.0, 2.0, 0.0))
    np.testing.assert_allclose(r([0.5, 2.0, 5.0]), [1.0, 1.0, 0.0])
    with pytest.raises(SignalError, match="increase"):
        Replay((0.0, 1.0, 1.0), (0, 1, 2))




def test_replay_holds_zoh_piecewise_constant_and_jumps_at_every_sample():
    r = Replay((0.0, 1.0, 3.0), (1.0, 2.0, -1.0), hold="zoh")
    np.testing.assert_array_equal(r([-1.0, 0.0, 0.5, 0.999, 1.0, 2.9, 3.0, 7.0]), [1, 1, 1, 1, 2, 2, -1, -1])
    np.testing.assert_array_equal(r.breakpoints(), [1.0, 3.0])
    assert len(Replay((0.0, 1.0), (0.0, 1.0)).breakpoints()) == 0  # linear: no jumps
    with pytest.raises(SignalError, match="hold"):
        Replay((0.0, 1.0), (0.0, 1.0), hold="spline")


def test_replay_cubic_is_the_integrators_causal_cubic():
    from microgrip import integrate as I

    rng = np.random.default_rng(4)
    h = 1e-4
    t = np.arange(12) * h
    v = rng.normal(0.0, 1e-10, 12)
    tau = np.column_stack([v, np.zeros(12)])
    for hold, hid in (("cubic", 3), ("linear", 1), ("zoh", 0)):
        r = Replay(tuple(t), tuple(v), hold=hold)
        for n in range(11):  # the first intervals degrade to linear, then quadratic, as the integrator's
            s = np.array([0.0, 0.3, 0.75, 0.999])
            tp = I.torque_poly(hid, tau, n)
            want = [I.torque_at(tp, x, 0) for x in s]
            np.testing.assert_allclose(r(t[n] + s * h), want, rtol=1e-9, atol=1e-22)
    # non-uniform spacing: the quadratic through the last three samples (exact for a parabola)
    tn = np.array([0.0, 1.0, 1.5, 3.0, 3.2, 4.0])
    par = 2.0 - tn + 0.5 * tn**2
    x = np.linspace(3.2, 4.0, 5)
    np.testing.assert_allclose(Replay(tuple(tn), tuple(par), hold="cubic")(x), 2.0 - x + 0.5 * x**2, rtol=1e-12)
