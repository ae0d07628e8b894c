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
    ({"gripper": {"k2": 1.0}}, "gripper must be a GripperParams"), ({"gripper": {}}, "gripper must be"),
    ({"duration": 1e300}, "more than the 1e\\+07"),  # was numpy's "Maximum allowed size exceeded"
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


# --- every tissue model ------------------------------------------------------------------------
from microgrip.controller import discrete_safe_grip_core, filter_zoh  # noqa: E402
from microgrip.signals import Constant, Replay  # noqa: E402
from microgrip.simulate import columns  # noqa: E402
from microgrip.tissue import HuntCrossley, Zener  # noqa: E402

HC = HuntCrossley(k=8.0, b=3e5, n=1.5)
ZE = Zener(k_e=2.5e-3, k_m=5e-3, c_m=1.7e-5)


def rel_err(a, b, cols):
    return max(float(np.max(np.abs(a[c] - b[c])) / np.max(np.abs(b[c]))) for c in cols)


@pytest.mark.parametrize("tis", [HC, ZE], ids=lambda t: t.model)
def test_engines_agree_for_every_tissue_model(tis):
    sg = SafeGrip(excitation=Sine(1e-11, 20.0))
    fast = simulate(tis, sg, duration=0.04)
    ctrl = simulate(tis, sg, duration=0.04, engine="control")
    assert tuple(fast.columns) == tuple(ctrl.columns) == columns(tis.model)
    cols = ["theta2", "theta4", "force_true", *(f"{n}_true" for n in tis.extra_names)]
    assert rel_err(fast, ctrl, cols) <= 1e-6, rel_err(fast, ctrl, cols)
    for name, value in tis.as_params().items():
        np.testing.assert_array_equal(fast[f"{name}_true"], value)


def test_truth_columns_per_model_and_a_zener_schedule():
    assert columns("kelvin-voigt") == COLUMNS
    assert columns("hunt-crossley")[-4:] == ("force_true", "k_true", "b_true", "n_true")
    assert columns("zener")[-5:] == ("force_true", "F_m_true", "k_e_true", "k_m_true", "c_m_true")
    soft = Zener(k_e=1e-3, k_m=2e-3, c_m=1e-5)
    sched = TissueSchedule.switch(ZE, soft, at=0.0153)  # off the sample grid
    ol = OpenLoop(tau2=Multisine(5e-11, 20.0, 400.0, 4, offset=-1e-10))
    fast = simulate(sched, ol, duration=0.03)
    ctrl = simulate(sched, ol, duration=0.03, engine="control")
    assert rel_err(fast, ctrl, ["theta2", "theta4", "F_m_true"]) <= 1e-6
    assert fast.k_e_true.iloc[0] == 2.5e-3 and fast.k_e_true.iloc[-1] == 1e-3
    # the force is the model's: F = k_e u + F_m, and F_m is continuous across the switch
    np.testing.assert_allclose(fast.force_true, fast.k_e_true * fast.u_true + fast.F_m_true, rtol=1e-12,
                               atol=1e-12 * fast.force_true.abs().max())
    i = int(np.searchsorted(fast.t, 0.0153))
    steps = np.abs(np.diff(fast.F_m_true.to_numpy()))
    assert steps[i - 1] <= 1.5 * max(steps[i - 3], steps[i - 2], steps[i], steps[i + 1])  # no jump at the switch


def test_hunt_crossley_force_never_pulls_and_vanishes_without_contact():
    # a 50 Hz torque around zero opens jaw 2 out of contact and closes it again, three times
    ol = OpenLoop(tau2=Sine(1e-10, 50.0))
    fast = simulate(HC, ol, duration=0.06, rate=20_000)
    ctrl = simulate(HC, ol, duration=0.06, rate=20_000, engine="control")
    ref = simulate(HC, ol, duration=0.06, rate=20_000, rtol=1e-12)
    f, u = fast.force_true.to_numpy(), fast.u_true.to_numpy()
    contact = u < 0
    assert 0.2 < contact.mean() < 0.8 and np.sum(np.diff(contact.astype(int)) == -1) >= 2  # lost, and regained
    assert np.all(f <= 0.0)  # never tensile
    assert np.all(f[~contact] == 0.0)  # exactly zero without contact
    assert np.any(f[contact] < 0.0)
    assert np.any(f[contact] == 0.0)  # in contact but opening faster than k/b: the clip, not a pull
    cols = ["theta2", "theta4", "force_true"]
    assert rel_err(fast, ctrl, cols) <= 1e-6, rel_err(fast, ctrl, cols)
    assert rel_err(fast, ref, cols) <= 1e-6, rel_err(fast, ref, cols)


def test_zener_relaxes_from_its_instantaneous_to_its_equilibrium_stiffness():
    slow = Zener(k_e=2.5e-3, k_m=5e-3, c_m=5e-4)  # relaxation time c_m / k_m = 0.1 s
    df = simulate(slow, OpenLoop(Constant(-3e-10)), duration=1.5, rate=2000)
    f, u, fm = df.force_true.to_numpy(), df.u_true.to_numpy(), df.F_m_true.to_numpy()
    np.testing.assert_allclose(f, slow.k_e * u + fm, rtol=1e-12, atol=1e-12 * np.abs(f).max())
    # F_m obeys its law, dF_m/dt = k_m u_dot - F_m / tau (once the jaws' ringing, sampled coarsely, is gone)
    late = (df.t > 0.3).to_numpy()
    rate = np.gradient(fm, df.t)[late][1:-1]
    law = (slow.k_m * df.u_dot_true - fm / slow.relaxation_time).to_numpy()[late][1:-1]
    assert np.max(np.abs(rate - law)) <= 0.01 * np.max(np.abs(law))
    apparent = f / np.where(u == 0, np.nan, u)
    early = apparent[((df.t > 0.005) & (df.t < 0.02)).to_numpy()]
    assert np.all(early > slow.k_e + 0.7 * slow.k_m)  # barely relaxed: ~k_e + k_m
    assert np.all(np.diff(apparent[late]) < 0)  # relaxing monotonically ...
    end = df.iloc[-1]
    assert apparent[-1] == pytest.approx(slow.k_e, rel=1e-5)  # ... to k_e
    from microgrip.kinematics import chain
    from microgrip.params import GripperParams

    s4 = chain(end.theta2, end.theta4).s4
    assert GripperParams().k4 * end.theta4 / (s4 * end.u_true) == pytest.approx(slow.k_e, rel=1e-5)


def test_non_kelvin_voigt_initial_state_may_give_the_extra_state():
    df = simulate(ZE, OpenLoop(), duration=0.002, initial_state=(0, 0, 0, 0, 1e-9))
    assert df.F_m_true.iloc[0] == 1e-9 and abs(df.F_m_true.iloc[-1]) < 1e-9
    with pytest.raises(ParameterError, match="F_m"):
        simulate(ZE, OpenLoop(), duration=0.002, initial_state=(0, 0, 0))


# --- replay with a hold --------------------------------------------------------------------------
def test_zoh_replay_agrees_between_engines_and_with_the_compiled_zoh_integrator():
    from microgrip import integrate as I
    from microgrip.params import GripperParams

    t = np.arange(201) / 10_000
    tau2 = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)(t) + 3e-11 * np.sign(np.sin(2 * np.pi * 700 * t))
    ol = OpenLoop(Replay(tuple(t), tuple(tau2), hold="zoh"))
    fast = simulate(paper_case(1), ol, duration=0.02)
    ctrl = simulate(paper_case(1), ol, duration=0.02, engine="control")
    tis = paper_case(1)
    ref, _ = I.simulate_record(np.zeros(4), np.column_stack([tau2, 0 * tau2]), "zoh", 1e-4, 40, tis.model_id,
                               tis.as_array(), GripperParams().as_array())
    ref = pd.DataFrame(ref[:, :2], columns=["theta2", "theta4"])
    np.testing.assert_array_equal(fast.tau2, tau2)
    assert rel_err(fast, ref, ["theta2", "theta4"]) <= 1e-6
    assert rel_err(ctrl, ref, ["theta2", "theta4"]) <= 1e-7  # the clamp at each jump (see simulate)


# --- the digital safe grip -----------------------------------------------------------------------
def _digital(**kwargs):
    return SafeGrip(excitation=Sine(1e-11, 20.0), discrete=True, **kwargs)


def test_digital_safe_grip_approaches_the_continuous_one_as_its_rate_rises():
    cont = simulate(paper_case(1), SafeGrip(excitation=Sine(1e-11, 20.0)), duration=0.1, rate=80_000)
    errs = []
    for rate in (10_000, 20_000, 80_000):
        d = simulate(paper_case(1), _digital(), duration=0.1, rate=rate)
        c = cont.iloc[::80_000 // rate].reset_index(drop=True)
        errs.append(rel_err(d, c, ["theta2_true", "theta4_true", "tau2"]))
    assert errs[0] > errs[1] > errs[2] and errs[2] < 5e-3, errs
    assert errs[0] / errs[2] > 4  # first order in the sample time (hold, integrator, sampled filter)


def test_digital_torques_are_the_held_law_of_the_measured_angles():
    from microgrip.params import GripperParams

    noise = Noise.angles(30, seed=5)
    sg = _digital()
    d = simulate(paper_case(1), sg, duration=0.03, noise=noise)
    clean = simulate(paper_case(1), sg, duration=0.03)
    assert d.attrs["digital"] is True and d.attrs["engine"] == "fast"
    # the controller read the noisy angles: the noise is in tau2 and, through the loop, in the truth
    assert not np.allclose(d.tau2, clean.tau2, rtol=1e-3, atol=0)
    assert not np.array_equal(d.theta2_true, clean.theta2_true)
    # the measured columns are truth + the seeded per-channel draws, as apply_noise draws them
    from microgrip.measure import unit_draws

    draws = unit_draws(noise, len(d))
    sd = (d.theta4 - d.theta4_true) / draws["theta4"]
    np.testing.assert_allclose(sd, sd.iloc[0], rtol=1e-6)
    assert sd.iloc[0] == pytest.approx(np.sqrt(np.mean(clean.theta4**2)) * 10 ** (-30 / 20), rel=1e-12)
    # replaying the law on the recorded, measured angles gives the recorded torques, sample by sample
    gp, cp, dt = GripperParams().as_array(), sg.as_array(), 1e-4
    fz = filter_zoh(sg.filter_frequency, dt)
    z = f = fd = 0.0
    ref, exc = sg.reference(d.t.to_numpy()), sg.excitation(d.t.to_numpy())
    for k in range(len(d)):
        tau, z, f, fd, _, _ = discrete_safe_grip_core(z, f, fd, d.theta2[k], d.theta4[k], ref[k], exc[k], cp, gp, fz,
                                                      dt)
        assert tau == pytest.approx(d.tau2[k], rel=1e-9, abs=1e-22)
    assert np.all(d.tau4 == 0.0)
    again = simulate(paper_case(1), sg, duration=0.03, noise=noise)
    pd.testing.assert_frame_equal(d, again)  # seeded


@pytest.mark.parametrize("noisy", [False, True])
def test_replaying_the_digital_torques_with_zoh_reproduces_the_loop(noisy):
    """The recorded tau2 is what was applied, held over each interval (a linear hold is not), and
    the truth columns of a noisy loop are the noise-free physics of the torques it applied."""
    noise = Noise.angles(30, seed=2) if noisy else None
    d = simulate(paper_case(1), _digital(), duration=0.05, noise=noise)
    t = tuple(d.t)
    zoh = simulate(paper_case(1), OpenLoop(Replay(t, tuple(d.tau2), hold="zoh"), Replay(t, tuple(d.tau4), hold="zoh")),
                   duration=0.05)
    lin = simulate(paper_case(1), OpenLoop(Replay(t, tuple(d.tau2))), duration=0.05)
    cols = ["theta2_true", "theta4_true", "theta2_dot_true", "force_true"]
    assert rel_err(zoh, d, cols) <= 1e-6, rel_err(zoh, d, cols)
    assert rel_err(lin, d, cols) > 1e-3


def test_digital_engines_agree_sample_for_sample_across_a_tissue_switch():
    sched = TissueSchedule((0.0, 0.01, 0.01525), (HC, HuntCrossley(k=4.0, b=1e5, n=1.5),
                                                 HuntCrossley(k=12.0, b=3e5, n=1.4)))  # on and off the grid
    fast = simulate(sched, _digital(), duration=0.025, noise=Noise.angles(40, seed=1))
    ctrl = simulate(sched, _digital(), duration=0.025, noise=Noise.angles(40, seed=1), engine="control")
    assert ctrl.attrs["engine"] == "control"
    assert rel_err(fast, ctrl, ["theta2", "theta4", "tau2", "force_true"]) <= 1e-9
    assert list(fast.n_true.iloc[[0, 150, -1]]) == [1.5, 1.5, 1.4]


def test_digital_settings_are_checked():
    with pytest.raises(ParameterError, match="tracking_time"):
        simulate(paper_case(1), _digital(), duration=0.1, rate=50.0)
    with pytest.raises(ParameterError, match="substeps"):
        simulate(paper_case(1), SafeGrip(), duration=0.01, substeps=2)
    with pytest.raises(ParameterError, match="discrete"):
        SafeGrip(discrete="yes")


@pytest.mark.parametrize("mode", ["safe-grip", "open-loop"])
@pytest.mark.parametrize("tis", [HC, ZE, paper_case(2)], ids=lambda t: t.model)
def test_fast_engine_jacobian_of_any_model_matches_central_differences(mode, tis):
    from microgrip import _compiled
    from microgrip.params import GripperParams
    from microgrip.simulate import state_scale

    g = GripperParams()
    if mode == "safe-grip":
        ctrl = SafeGrip(excitation=Sine(1e-11, 20.0))
        specs, m, cp = (ctrl.reference.spec(), ctrl.excitation.spec()), 1, ctrl.as_array()
    else:
        ctrl = OpenLoop(tau2=Multisine(5e-11, 20.0, 400.0, 4, offset=-1e-10))
        specs, m, cp = (ctrl.tau2.spec(), ctrl.tau4.spec()), 0, SafeGrip().as_array()
    q = _compiled.pack_model(g.as_array(), tis.model_id, tis.as_array(), m, cp, *specs)
    scale = state_scale(tis, g)
    n = len(scale)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.normal(0.0, 30.0, n) * scale
        x[0], x[1] = -abs(x[0]) - 20 * scale[0], abs(x[1])  # squeezed: Hunt-Crossley in contact, off its kinks
        jac = _compiled.model_jac(0.013, x, q)
        fd = np.empty((n, n))
        for j in range(n):
            d = 1e-4 * scale[j]
            xp, xm = x.copy(), x.copy()
            xp[j] += d
            xm[j] -= d
            fd[:, j] = (_compiled.model_rhs(0.013, xp, q) - _compiled.model_rhs(0.013, xm, q)) / (2 * d)
        tol = 1e-6 * np.abs(fd).max(axis=1, keepdims=True) * np.ones((1, n))
        assert np.all(np.abs(jac - fd) <= tol), (jac - fd) / np.maximum(tol, 1e-300)
