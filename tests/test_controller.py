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
