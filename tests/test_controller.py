import numpy as np
import pytest

from microgrip.controller import OpenLoop, SafeGrip, closed_loop
from microgrip.params import ParameterError, paper_case
from microgrip.signals import Sine
from microgrip.simulate import simulate


@pytest.fixture(scope="module")
def grips():
    sg = SafeGrip(excitation=Sine(1e-11, 20.0))
    return sg, {c: simulate(paper_case(c), sg, duration=10.0, rate=1000) for c in (1, 2)}


def test_safe_grip_reaches_th4_ref_on_case_1(grips):
    sg, runs = grips
    df = runs[1]
    assert df.attrs["grip"]["status"] == "reached"
    assert np.mean(df.theta4[df.t > 9]) == pytest.approx(sg.th4_ref, rel=0.02)
    assert np.all(df.tau4 == 0)
    assert df.tau2.abs().max() <= sg.tau_max


def test_safe_grip_reports_case_2_as_not_held(grips):
    sg, runs = grips
    grip = runs[2].attrs["grip"]
    assert not grip["reached"]
    assert grip["status"] in {"creeping", "unreachable"}
    assert "th4" in grip["reason"]


def test_compression_guard_and_torque_limit_are_respected():
    sg = SafeGrip(th4_ref=-5e-5, u_min=-10e-6)
    df = simulate(paper_case(3), sg, duration=3.0, rate=1000)
    assert df.u_true.min() >= sg.u_min * 1.05
    assert df.attrs["grip"]["status"] == "unreachable"
    assert "compression" in df.attrs["grip"]["reason"]
    sg = SafeGrip(th4_ref=-5e-5, tau_max=1e-10)
    df = simulate(paper_case(1), sg, duration=2.0, rate=1000)
    assert df.tau2.abs().max() <= 1e-10 * (1 + 1e-12)
    assert df.attrs["grip"]["status"] == "unreachable" and "torque" in df.attrs["grip"]["reason"]


def test_controller_settings_are_validated():
    with pytest.raises(ParameterError, match="u_min"):
        SafeGrip(u_min=1e-6)
    with pytest.raises(ParameterError, match="ki"):
        SafeGrip(ki=-1.0)
    with pytest.raises(ParameterError, match="excitation"):
        SafeGrip(excitation=3.0)


def test_closed_loop_is_a_python_control_interconnection():
    sys = closed_loop(SafeGrip())
    assert sys.ninputs == 0 and sys.nstates == 7
    assert sys.output_labels == ["theta2", "theta4", "u", "u_dot", "force", "tau2", "tau4"]
    assert closed_loop(OpenLoop()).nstates == 4


# --- discrete blocks ---------------------------------------------------------------------------
import control as ct  # noqa: E402

from microgrip.controller import controller_system  # noqa: E402
from microgrip.dynamics import gripper_system  # noqa: E402
from microgrip.measure import Noise  # noqa: E402
from microgrip.tissue import Zener  # noqa: E402


def _sampled(sig, name, dt):
    return ct.nlsys(None, lambda t, x, u, params: np.array([float(sig(t))]), inputs=0, outputs=[name], dt=dt,
                    name=f"{name}_src")


@pytest.mark.parametrize("tis", [paper_case(1), Zener(k_e=2.5e-3, k_m=5e-3, c_m=1.7e-5)], ids=lambda t: t.model)
def test_python_control_discrete_loop_equals_the_simulators_digital_loop(tis):
    rate = 10_000.0
    dt = 1.0 / rate
    sg = SafeGrip(excitation=Sine(1e-11, 20.0), discrete=True)
    plant = gripper_system(tissue=tis, dt=dt)
    ctrl = controller_system(sg, dt=dt)
    assert plant.dt == dt and ctrl.dt == dt
    assert plant.state_labels == ["theta2", "theta4", "theta2_dot", "theta4_dot", *tis.extra_names]
    assert plant.input_labels == ["tau2", "tau4"]
    assert plant.output_labels == ["theta2", "theta4", "u", "u_dot", "force"]
    loop = ct.interconnect(
        [plant, ctrl, _sampled(sg.reference, "th4_ref", dt), _sampled(sg.excitation, "excitation", dt)],
        connections=[["gripper.tau2", "safe_grip.tau2"], ["gripper.tau4", "safe_grip.tau4"],
                     ["safe_grip.theta2", "gripper.theta2"], ["safe_grip.theta4", "gripper.theta4"],
                     ["safe_grip.th4_ref", "th4_ref_src.th4_ref"],
                     ["safe_grip.excitation", "excitation_src.excitation"]],
        inplist=[], outlist=["gripper.theta2", "gripper.theta4", "gripper.force", "safe_grip.tau2"],
        check_unused=False)
    assert loop.dt == dt
    t = np.arange(201) / rate
    resp = ct.input_output_response(loop, t, 0.0, np.zeros(loop.nstates), params=tis.as_params())
    df = simulate(tis, sg, duration=0.02, rate=rate)
    out = np.asarray(resp.outputs)
    for row, col in enumerate(("theta2", "theta4", "force_true", "tau2")):
        ref = df[col].to_numpy()
        err = np.max(np.abs(out[row] - ref)) / np.max(np.abs(ref))
        assert err <= 1e-9, (col, err)
    if tis.extra_names:
        np.testing.assert_allclose(np.asarray(resp.states)[4], df.F_m_true, rtol=1e-9,
                                   atol=1e-9 * df.F_m_true.abs().max())


def test_closed_loop_with_dt_feeds_the_angle_noise_back():
    dt = 1e-4
    sg = SafeGrip(excitation=Sine(1e-11, 20.0), discrete=True)
    noise = Noise.angles(30, seed=4)
    df = simulate(paper_case(1), sg, duration=0.01, noise=noise)
    table = (df[["theta2", "theta4"]].to_numpy() - df[["theta2_true", "theta4_true"]].to_numpy())
    loop = closed_loop(sg, dt=dt, noise=table)
    assert loop.dt == dt and loop.nstates == 7
    resp = ct.input_output_response(loop, df.t.to_numpy(), 0.0, np.zeros(7), params=paper_case(1).as_params())
    np.testing.assert_allclose(np.asarray(resp.outputs)[5], df.tau2, rtol=1e-9, atol=1e-9 * df.tau2.abs().max())
    np.testing.assert_allclose(np.asarray(resp.outputs)[1], df.theta4_true, rtol=1e-9,
                               atol=1e-9 * df.theta4_true.abs().max())
    with pytest.raises(ParameterError, match="dt"):
        closed_loop(sg)
    with pytest.raises(ParameterError, match="noise"):
        closed_loop(SafeGrip(), noise=table)


@pytest.mark.parametrize("duration", [1.0, 4.0])
def test_a_slow_tone_of_the_excitation_is_not_read_as_creep(duration):
    # the paper's first sample settles in milliseconds (c/k = 3.4 ms); a 2 Hz tone in the excitation
    # used to read as torque drift over the final window ('not settled' at 1 s, 'creeping' at 4 s)
    from microgrip.signals import Multisine

    sg = SafeGrip(excitation=Multisine(1e-11, 2.0, 200.0, 8, seed=0))
    grip = simulate(paper_case(1), sg, duration=duration, rate=10_000).attrs["grip"]
    assert grip["status"] == "reached", grip["reason"]
    # ... while a sample that does creep (the second, c/k ~ 3400 s) still does, under the same excitation
    grip = simulate(paper_case(2), sg, duration=duration, rate=10_000).attrs["grip"]
    assert grip["status"] == "creeping", grip["reason"]
