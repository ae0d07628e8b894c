"""The shared Radau IIA step: accuracy against scipy, holds, sensitivities, physics, errors."""

import math

import numpy as np
import pytest
import scipy.integrate

from microgrip import integrate as I
from microgrip.controller import OpenLoop
from microgrip.dynamics import stored_energy, tissue_accelerations_core
from microgrip.errors import SettingError, SolverError
from microgrip.kinematics import deformation_core
from microgrip.params import PAPER_CASES, GripperParams
from microgrip.signals import Multisine
from microgrip.simulate import simulate
from microgrip.tissue import HuntCrossley, Zener

G = GripperParams()
GP = G.as_array()
H = 1e-4  # 10 kHz
HC = HuntCrossley(k=8.0, b=3e5, n=1.5)
ZE = Zener(k_e=2.5e-3, k_m=5e-3, c_m=1.7e-5)
MODELS = {"case1": PAPER_CASES[1], "case2": PAPER_CASES[2], "case3": PAPER_CASES[3], "hunt-crossley": HC,
          "zener": ZE}
N_REC = 400
T_REC = np.arange(N_REC) * H


def torques(n=N_REC, gain=5.0):
    """A multisine on jaw 2 (5 x the paper-like amplitude: the jaws move ~5e-3 rad) and a sine on jaw 4."""
    t = np.arange(n) * H
    tau = np.zeros((n, 2))
    tau[:, 0] = gain * Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)(t)
    tau[:, 1] = 2e-11 * np.sin(2 * np.pi * 300.0 * t)
    return tau


TAU = torques()
#: Squeezed, moving in phase (u_dot ~ 0: no violent initial transient of the case-2 damper).
X0 = np.array([-1e-3, 2e-4, 0.3, 0.3, 0.0])


def nx_of(tis):
    return 4 + tis.n_extra


def peaks(states):
    """Signal scale per column: the larger jaw's for angles and for rates, its own for F_m."""
    a = np.abs(states).max(axis=0)
    out = a.copy()
    out[:2] = a[:2].max()
    out[2:4] = a[2:4].max()
    return out


def scale_of(tis):
    return I.default_scale(tis.model_id, tis.as_array(), GP)


def continuous(tis, x0, tps, h=H):
    """scipy Radau (rtol 1e-12) through consecutive intervals, torque tps[n] on interval n."""
    p = tis.as_array()
    nx = len(x0)
    atol = 1e-12 * scale_of(tis)

    def make(tp):
        def f(t, y):
            s = t / h
            t2 = I.torque_at(tp, s, 0)
            t4 = I.torque_at(tp, s, 1)
            a2, a4, dxm, *_ = tissue_accelerations_core(y[0], y[1], y[2], y[3], y[4] if nx > 4 else 0.0, t2, t4,
                                                        tis.model_id, p, GP)
            return [y[2], y[3], a2, a4, dxm][:nx]
        return f

    out = [np.asarray(x0, float)]
    for tp in tps:
        sol = scipy.integrate.solve_ivp(make(tp), (0.0, h), out[-1], method="Radau", rtol=1e-12, atol=atol)
        assert sol.success
        out.append(sol.y[:, -1])
    return np.array(out)


@pytest.fixture(scope="module")
def trajectories():
    """A fine-grid record of each model (4 substeps a sample): states on the trajectory."""
    out = {}
    for name, tis in MODELS.items():
        states, _ = I.simulate_record(np.zeros(nx_of(tis)), TAU, "cubic", H, 4, tis.model_id, tis.as_array(), GP)
        out[name] = states
    return out


# --- torque holds ----------------------------------------------------------------------------
def test_torque_polynomials_interpolate_the_samples():
    rng = np.random.default_rng(2)
    tau = rng.normal(0, 1e-10, (6, 2))
    s = np.array([-2.0, -1.0, 0.0, 1.0])

    def at(tp, x):
        return np.array([[I.torque_at(tp, v, j) for j in range(2)] for v in x])

    zoh = I.torque_poly(0, tau, 3)
    np.testing.assert_array_equal(at(zoh, [0.0, 0.5, 0.999]), np.tile(tau[3], (3, 1)))
    lin = I.torque_poly(1, tau, 3)
    np.testing.assert_allclose(at(lin, s[2:]), tau[3:5], rtol=1e-14)
    np.testing.assert_allclose(at(lin, [0.25]), [0.75 * tau[3] + 0.25 * tau[4]], rtol=1e-13)
    cub = I.torque_poly(3, tau, 3)
    np.testing.assert_allclose(at(cub, s), tau[1:5], rtol=1e-12, atol=1e-24)
    # causal: the cubic of interval n does not use tau[n + 2]
    other = tau.copy()
    other[5] += 1.0
    np.testing.assert_array_equal(I.torque_poly(3, other, 3), cub)
    # a cubic through cubic data is exact everywhere
    t = np.arange(6.0)
    cubic_data = np.column_stack([1 + 2 * t - t**2 + 0.5 * t**3, 3 - t**3])
    tp = I.torque_poly(3, cubic_data, 3)
    x = np.linspace(0, 1, 7)
    want = np.column_stack([1 + 2 * (3 + x) - (3 + x) ** 2 + 0.5 * (3 + x) ** 3, 3 - (3 + x) ** 3])
    np.testing.assert_allclose(at(tp, x), want, rtol=1e-12)
    # lower order at the record's start: linear at n = 0, the parabola through 3 samples at n = 1
    np.testing.assert_array_equal(I.torque_poly(3, tau, 0), I.torque_poly(1, tau, 0))
    q = I.torque_poly(3, tau, 1)
    assert np.all(q[3] == 0.0)
    np.testing.assert_allclose(at(q, [-1.0, 0.0, 1.0]), tau[0:3], rtol=1e-12, atol=1e-24)
    # non-uniform spacing: the cubic drops to the parabola (through the spaced sample)
    q = I.torque_poly(3, tau, 3, 2.0, 1.0)
    assert np.all(q[3] == 0.0)
    np.testing.assert_allclose(at(q, [-2.0]), [tau[2]], rtol=1e-12)


# --- the step against scipy ------------------------------------------------------------------
@pytest.mark.parametrize("name", list(MODELS))
def test_step_matches_scipy_radau(name, trajectories):
    # states on the trajectory; case 2 has h lambda ~ -300, Hunt-Crossley a kinked force
    tis = MODELS[name]
    states = trajectories[name]
    peak = peaks(states)
    for n in (100, 250, 390):
        tp = I.torque_poly(3, TAU, n)
        ref = continuous(tis, states[n], [tp])[-1]
        one = I.step(states[n], tp, H, tis)
        two = I.step(states[n], tp, H, tis, nsub=2)
        # local error of order 6 in h: ~1e-6 of the signal at omega h = 0.49, 32 x less in 2 substeps
        assert np.all(np.abs(one - ref) <= 3e-6 * peak), (one - ref) / peak
        assert np.all(np.abs(two - ref) <= 1e-7 * peak), (two - ref) / peak


@pytest.mark.parametrize("hold", I.HOLDS)
@pytest.mark.parametrize("name", ["case1", "case2", "zener"])
def test_holds_match_a_continuous_simulation_with_the_same_piecewise_torque(hold, name):
    tis = MODELS[name]
    n = 40
    x0 = X0[:nx_of(tis)]
    tau = TAU[:n]
    hid = I.HOLD_IDS[hold]
    ref = continuous(tis, x0, [I.torque_poly(hid, tau, k) for k in range(n - 1)])
    peak = peaks(ref)
    fine, _ = I.simulate_record(x0, tau, hold, H, 4, tis.model_id, tis.as_array(), GP)
    coarse, _ = I.simulate_record(x0, tau, hold, H, 1, tis.model_id, tis.as_array(), GP)
    # global error after 40 steps: ~40 local errors (~1e-6 of the signal at 1 substep, 4^6 x less at 4)
    assert np.all(np.abs(fine - ref) <= 3e-7 * peak), np.abs(fine - ref).max(axis=0) / peak
    assert np.all(np.abs(coarse - ref) <= 1e-4 * peak), np.abs(coarse - ref).max(axis=0) / peak


def test_holds_differ_as_the_torques_they_hold():
    tis = MODELS["case1"]
    x = {h: I.simulate_record(np.zeros(4), TAU[:200], h, H, 1, 0, tis.as_array(), GP)[0] for h in I.HOLDS}
    # zoh lags by half a sample: it differs from linear/cubic by far more than those from each other
    d_zoh = np.abs(x["zoh"] - x["cubic"]).max()
    d_lin = np.abs(x["linear"] - x["cubic"]).max()
    assert d_zoh > 20 * d_lin > 0.0


def test_record_agrees_with_the_fast_engine():
    # two independent integrators: LSODA on the continuous multisine vs Radau on its cubic hold
    tis = MODELS["case1"]
    sig = Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)
    df = simulate(tis, OpenLoop(tau2=sig), duration=0.05, rate=10_000)
    tau = df[["tau2", "tau4"]].to_numpy()
    states, _ = I.simulate_record(np.zeros(4), tau, "cubic", H, 2, 0, tis.as_array(), GP)
    ref = df[["theta2_true", "theta4_true", "theta2_dot_true", "theta4_dot_true"]].to_numpy()
    peak = peaks(ref)
    assert np.all(np.abs(states - ref).max(axis=0) <= 1e-4 * peak)  # the cubic hold's error, ~1e-5


# --- Jacobians and sensitivities -------------------------------------------------------------
def _central(f, x0, steps):
    """Central differences of f at x0 along each (vector) step; the steps of log p are
    Richardson-extrapolated (2 step sizes): log n of Hunt-Crossley enters through delta^n, a
    steep function, and smaller steps hit the round-off of x."""
    cols = []
    for e, richardson in steps:
        d1 = (f(x0 + e) - f(x0 - e)) / 2.0
        if richardson:
            d2 = (f(x0 + e / 2) - f(x0 - e / 2)) / 1.0
            d1 = (4.0 * d2 - d1) / 3.0
        cols.append(d1)
    return np.stack(cols, axis=-1)


def _steps(tis):
    """(step vector, richardson) for (x, log p): 1e-2 of the state scales, 2e-3 in log p."""
    sc = scale_of(tis)
    nx, n_p = len(sc), len(tis.as_array())
    out = []
    for j in range(nx + n_p):
        e = np.zeros(nx + n_p)
        e[j] = 1e-2 * sc[j] if j < nx else 2e-3
        out.append((e, j >= nx))
    return out, np.array([1e-2 * v for v in sc] + [2e-3] * n_p)


def _fd_step(tis, x, tp, nsub):
    """Central differences of one step w.r.t. (x, log p)."""
    nx = len(x)
    cls, lp = type(tis), np.log(tis.as_array())
    steps, size = _steps(tis)

    def f(v):
        return I.step(v[:nx], tp, H, cls.from_array(np.exp(v[nx:])), nsub=nsub)

    return _central(f, np.concatenate([x, lp]), steps) / size


def _record_fd(tis, x0, tau, nsub, hold="cubic"):
    """Central differences of the whole simulated record w.r.t. (x0, log p)."""
    nx = len(x0)
    sc = scale_of(tis)
    steps, size = _steps(tis)

    def f(v):
        return I.simulate_record(v[:nx], tau, hold, H, nsub, tis.model_id, np.exp(v[nx:]), GP, sc)[0]

    return _central(f, np.concatenate([x0, np.log(tis.as_array())]), steps) / size


def _rel(a, b):
    """max |a - b| per entry over the largest |b| of its column (SI columns differ by decades)."""
    col = np.abs(b).max(axis=tuple(range(b.ndim - 1)), keepdims=True)
    return np.abs(a - b) / np.where(col > 0, col, 1.0)


#: Measured error of the cheap sensitivities against the exact ones, max over entries of
#: |cheap - exact| / max |exact| of the column, with ~3x margin: (one step, 300-sample record
#: state columns, record log-parameter columns). The cheap path freezes J over each step; where J
#: changes within a step it is off by O(1) in the parameter columns: case 2 (the damper force
#: c u_dot enters J through the lever arms' derivatives, J changes ~1 % a step) and Hunt-Crossley
#: (stiffness ~ delta^(n-1), ~10 % a step). Use 'exact' there.
CHEAP_BOUNDS = {
    "case1": (1e-4, 1e-4, 5e-4),
    "case2": (2e-2, 3e-3, 1.0),
    "case3": (1e-5, 1e-6, 1e-6),
    "hunt-crossley": (5e-2, 3e-2, 1.0),
    "zener": (1e-4, 1e-3, 3e-3),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_exact_step_jacobian_matches_central_differences(name, trajectories):
    tis = MODELS[name]
    n = 250  # in contact and compressing (Hunt-Crossley: away from its kinks)
    x = trajectories[name][n]
    tp = I.torque_poly(3, TAU, n)
    for nsub in (1, 3):
        _, d_exact = I.step(x, tp, H, tis, nsub=nsub, sensitivities="exact")
        fd = _fd_step(tis, x, tp, nsub)
        assert _rel(d_exact, fd).max() <= 1e-5, _rel(d_exact, fd)
        _, d_cheap = I.step(x, tp, H, tis, nsub=nsub, sensitivities="cheap")
        assert _rel(d_cheap, d_exact).max() <= CHEAP_BOUNDS[name][0], _rel(d_cheap, d_exact)


@pytest.mark.parametrize("name", ["case1", "case2", "case3", "zener", "hunt-crossley"])
def test_record_sensitivities_match_finite_differences_of_the_whole_record(name):
    tis = MODELS[name]
    x0 = X0[:nx_of(tis)]
    tau = TAU[:300]
    if name == "hunt-crossley":
        # squeezed harder, gentler oscillation: contact throughout and the force never clipped
        # (finite differences across its kinks are not derivatives; |b u_dot| / k < 0.03 here)
        x0 = np.array([-4e-3, -1e-3, 0.1, 0.1])
        tau = np.column_stack([Multisine(2e-10, 2.0, 200.0, 8, offset=-2e-9)(T_REC[:300]), np.zeros(300)])
    nx = len(x0)
    args = (x0, tau, "cubic", H, 1, tis.model_id, tis.as_array(), GP)
    _, s_exact = I.simulate_record(*args, want_sens="exact")
    _, s_cheap = I.simulate_record(*args, want_sens=True)
    fd = _record_fd(tis, x0, tau, 1)
    assert s_exact.shape == (300, nx, nx + len(tis.as_array()))
    np.testing.assert_array_equal(s_exact[0], np.eye(nx, s_exact.shape[2]))
    # the differences carry ~2e-5 of noise in the weakest columns: case 2's log k (k u ~1e-5 of
    # c u_dot), Hunt-Crossley's log b (~7e-5: |b u_dot| / k < 0.03)
    bound = 2e-4 if name == "hunt-crossley" else 5e-5
    assert _rel(s_exact, fd).max() <= bound, _rel(s_exact, fd).max(axis=(0, 1))
    err = _rel(s_cheap, s_exact).max(axis=(0, 1))
    assert err[:nx].max() <= CHEAP_BOUNDS[name][1], err
    assert err[nx:].max() <= CHEAP_BOUNDS[name][2], err


# --- physics ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["case1", "case2", "case3", "hunt-crossley", "zener"])
def test_energy_never_increases_with_zero_torque(name):
    tis = MODELS[name]
    nx = nx_of(tis)
    x0 = np.array([-1e-3, 2e-4, 0.5, -0.2, 0.0][:nx])  # squeezed, moving
    states, _ = I.simulate_record(x0, np.zeros((2000, 2)), "zoh", H, 2, tis.model_id, tis.as_array(), GP)
    e = stored_energy(*states[:, :4].T, tis, G, states[:, 4] if nx > 4 else None)
    assert np.max(np.diff(e)) <= 1e-9 * e[0]  # integration error only
    assert e[-1] < 0.5 * e[0]


def test_zener_dashpot_dissipates_what_the_energy_loses():
    # zero torque, jaws held by the hinge dampers only: dE/dt = -c2 w2^2 - c4 w4^2 - F_m^2 / c_m
    tis = ZE
    x0 = np.array([-1e-3, 2e-4, 0.5, -0.2, 0.0])
    states, _ = I.simulate_record(x0, np.zeros((1001, 2)), "zoh", H, 8, tis.model_id, tis.as_array(), GP)
    e = stored_energy(*states[:, :4].T, tis, G, states[:, 4])
    loss = G.c2 * states[:, 2] ** 2 + G.c4 * states[:, 3] ** 2 + states[:, 4] ** 2 / tis.c_m
    predicted = scipy.integrate.trapezoid(loss, dx=H)
    assert e[0] - e[-1] == pytest.approx(predicted, rel=1e-3)


def test_hunt_crossley_jaws_separate_without_pulling():
    # jaw 2 pushed open: the sample is left behind, contact lost, the force stays zero
    tis = HC
    tau = np.zeros((600, 2))
    tau[:, 0] = 3e-10
    states, _ = I.simulate_record(np.zeros(4), tau, "zoh", H, 1, tis.model_id, tis.as_array(), GP)
    u, s2, s4 = deformation_core(states[:, 0], states[:, 1], G.d, G.l, G.th2_hat, G.th4_hat, G.u_hat)
    f, _ = tis.force(u, s2 * states[:, 2] - s4 * states[:, 3])
    assert u[-1] > 0 and np.all(f == 0.0)
    assert np.all(np.abs(states[:, 1]) < 1e-15)  # the passive jaw never feels the sample


# --- settings and failures -------------------------------------------------------------------
def test_default_substeps_and_scale():
    assert I.default_substeps(1e-4) == 1
    assert I.default_substeps(5e-4) == 5
    sc = I.default_scale(ZE.model_id, ZE.as_array(), GP, angle=1e-6)
    assert sc.shape == (5,) and sc[2] == pytest.approx(1e-6 * math.sqrt(G.k2 / G.I2))


@pytest.mark.parametrize("kwargs, word", [
    ({"hold": "spline"}, "hold"),
    ({"tau": np.zeros((5, 3))}, "tau"),
    ({"tau": np.full((5, 2), np.nan)}, "tau"),
    ({"nsub": 0}, "nsub"),
    ({"x0": np.zeros(5)}, "x0"),
    ({"sc": -np.ones(4)}, "sc"),
    ({"p": np.array([-1.0, 1.0])}, "Tissue.c"),
    ({"model_id": 7}, "model id"),
    ({"want_sens": "fast"}, "sensitivities"),
    ({"h": 0.0}, "h"),
])
def test_bad_settings_raise_setting_errors(kwargs, word):
    args = {"x0": np.zeros(4), "tau": np.zeros((5, 2)), "hold": "zoh", "h": H, "nsub": 1, "model_id": 0,
            "p": PAPER_CASES[1].as_array(), "gp": GP, "sc": None, "want_sens": False}
    args.update(kwargs)
    with pytest.raises(SettingError, match=word):
        I.simulate_record(**args)


def test_compiled_api_refuses_work_arrays_of_another_model():
    zener_ws = I.make_workspace(5, 3)
    ys = np.zeros(4)
    S = np.eye(4, 6)
    sc = scale_of(MODELS["case1"])
    st = I.step_core(ys, np.zeros((4, 2)), H, 1, 0, MODELS["case1"].as_array(), GP, sc, I.SENS_CHEAP, S, zener_ws)
    assert st == I.STATUS_SHAPE
    df = simulate(ZE, OpenLoop(), duration=0.01)  # simulate sizes its own work arrays for every model
    assert "F_m_true" in df.columns


def test_solver_failure_is_a_solver_error_naming_the_sample():
    # the jaws spun through the sample by 1e5 rad/s^2 ... the integrator must say where, not return garbage
    tau = np.zeros((50, 2))
    tau[:, 0] = -0.1  # N m: a torque in the wrong units
    tau[:, 1] = 0.1
    with pytest.raises(SolverError, match=r"sample \d+ .*try nsub="):
        I.simulate_record(np.zeros(4), tau, "zoh", H, 1, 0, PAPER_CASES[1].as_array(), GP)
