"""Augmented-state EKF/UKF: integrator, Jacobian, convergence, uncertainty, protocol."""

import math
import pickle

import numpy as np
import pytest
import scipy.integrate

from estimators import create
from estimators.augmented import AugmentedEKF, AugmentedUKF, radau_step
from estimators.base import Context, EstimatorError
from microgrip.calibrate import Calibration
from microgrip.controller import OpenLoop
from microgrip.dynamics import accelerations_core
from microgrip.measure import Noise
from microgrip.params import PAPER_CASES, GripperParams, Tissue
from microgrip.signals import Multisine
from microgrip.simulate import simulate

TISSUE = Tissue(3e-5, 8e-4)
CTRL = OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10))
G = GripperParams()
GP = G.as_array()
STATES = ["theta2_true", "theta4_true", "theta2_dot_true", "theta4_dot_true"]
# jaw-state scales of the step tests: rad, rad, rad/s, rad/s (the filters' own: sigma, sigma omega)
SCALE = np.array([1e-6, 1e-6, 4.9e-3, 4.9e-3])


def context(df, sigma=None):
    """The run's context, calibrated as the runner would: the true noise std (or, for exact angles,
    the filters' floor), the analog torque's cubic hold."""
    th = df[["theta2", "theta4"]].to_numpy()
    if sigma is None:
        sigma = noise_std(df) if "theta2_true" in df and np.any(df.theta2 != df.theta2_true) else (0.0, 0.0)
    cal = Calibration(sigma_theta=sigma, hold="cubic", rate=10_000.0)
    return Context(gripper=G, dt=1e-4, theta0=(th[0, 0], th[0, 1]), calibration=cal)


def feed(est, df, n=None):
    th = df[["theta2", "theta4"]].to_numpy()
    tau = df[["tau2", "tau4"]].to_numpy()
    t = df["t"].to_numpy()
    est.reset(context(df))
    for i in range(len(t) if n is None else n):
        est.update(t[i], th[i].copy(), tau[i].copy())
    return est


@pytest.fixture(scope="module")
def clean():
    return simulate(TISSUE, CTRL, duration=1.0, rate=10_000)


@pytest.fixture(scope="module")
def noisy():
    return simulate(TISSUE, CTRL, duration=1.5, rate=10_000, noise=Noise.angles(40, seed=7))


@pytest.fixture(scope="module")
def case2():
    return simulate(PAPER_CASES[2], CTRL, duration=0.05, rate=10_000)


def noise_std(df):
    return (float(np.std(df.theta2 - df.theta2_true)), float(np.std(df.theta4 - df.theta4_true)))


# --- integrator and Jacobian -----------------------------------------------------------------
@pytest.mark.parametrize("case", [1, 2, 3])
def test_jacobian_matches_central_differences(case):
    tis = PAPER_CASES[case]
    ys = np.array([-3e-4, -1e-4, 0.3, -0.2]) / SCALE
    logp = np.log([tis.c, tis.k])
    ta, tb = (-1e-10, 2e-11), (-1.2e-10, 0.0)
    _, F = radau_step(ys, ta, tb, 1e-4, logp, scale=SCALE, jacobian=True)
    x = np.concatenate([ys, logp])
    fd = np.empty((6, 6))
    for j in range(6):
        d = 1e-3 * max(1.0, abs(x[j])) if j < 4 else 1e-5
        e = np.zeros(6)
        e[j] = d
        fp = radau_step((x + e)[:4], ta, tb, 1e-4, (x + e)[4:], scale=SCALE)
        fm = radau_step((x - e)[:4], ta, tb, 1e-4, (x - e)[4:], scale=SCALE)
        fd[:, j] = (fp - fm) / (2 * d)
    np.testing.assert_allclose(F, fd, rtol=0, atol=1e-6 * np.abs(F).max())
    np.testing.assert_array_equal(F[4:], np.eye(6)[4:])  # random-walk parameters


def _reference(y0, tau_a, tau_b, h, tis):
    def f(t, y):
        tau2 = tau_a[0] + (tau_b[0] - tau_a[0]) * t / h
        tau4 = tau_a[1] + (tau_b[1] - tau_a[1]) * t / h
        a2, a4, _, _, _ = accelerations_core(y[0], y[1], y[2], y[3], tau2, tau4, tis.c, tis.k, GP)
        return [y[2], y[3], a2, a4]

    sol = scipy.integrate.solve_ivp(f, (0.0, h), y0, method="Radau", rtol=1e-10, atol=1e-10 * SCALE)
    return sol.y[:, -1]


def test_step_matches_radau_reference_on_stiff_case2(case2):
    # a state on the simulated trajectory (slow manifold), eigenvalues down to ~ -3e6 1/s
    tis = PAPER_CASES[2]
    for i in (100, 250, 400):
        row, nxt = case2.iloc[i], case2.iloc[i + 1]
        y0 = row[STATES].to_numpy(float)
        ta, tb = (row.tau2, row.tau4), (nxt.tau2, nxt.tau4)
        ref = _reference(y0, ta, tb, 1e-4, tis)
        got = radau_step(y0 / SCALE, ta, tb, 1e-4, np.log([tis.c, tis.k]), scale=SCALE)[:4] * SCALE
        # within 1e-3 of the scales: 1e-9 rad (angles ~2e-4 rad), 5e-6 rad/s (rates ~0.2 rad/s)
        assert np.all(np.abs(got - ref) <= 1e-3 * SCALE), (got - ref) / SCALE


def test_step_is_stable_and_dissipative_on_case2():
    # far from equilibrium, zero torque, 1 s of steps: decays to rest, never grows (h lambda ~ -300)
    tis = PAPER_CASES[2]
    x = np.concatenate([np.array([-5e-4, 3e-4, 1.0, -1.0]) / SCALE, np.log([tis.c, tis.k])])
    norms = []
    for _ in range(10_000):
        x = radau_step(x[:4], (0.0, 0.0), (0.0, 0.0), 1e-4, x[4:], scale=SCALE)
        norms.append(np.abs(x[:4] * SCALE).max())
    assert np.isfinite(norms).all()
    assert norms[-1] < 1e-3 * norms[0]
    assert max(norms) <= 1.0  # the 1 rad/s initial rate is the largest component


# --- estimation --------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [AugmentedEKF, AugmentedUKF])
def test_noise_free_convergence(cls, clean):
    est = feed(cls(), clean)
    c, k = est.estimate
    assert abs(c / TISSUE.c - 1) < 1e-4
    assert abs(k / TISSUE.k - 1) < 5e-4
    assert np.abs(est.residual).max() < 1e-8  # rad, with angles ~1e-4 rad


@pytest.fixture(scope="module")
def noisy_runs(noisy):
    sig = noise_std(noisy)
    return {cls.name: feed(cls(sigma_theta=sig), noisy) for cls in (AugmentedEKF, AugmentedUKF)}


@pytest.mark.parametrize("name", ["ekf", "ukf"])
def test_noisy_two_sigma_covers_truth(name, noisy_runs):
    est = noisy_runs[name]
    w = est.estimate
    std = np.sqrt(np.diag(est.covariance))
    truth = np.array([TISSUE.c, TISSUE.k])
    assert np.all(np.abs(w - truth) <= 2 * std), (w, std)
    assert abs(w[0] / truth[0] - 1) < 0.02 and abs(w[1] / truth[1] - 1) < 0.01
    assert np.all(std < 0.01 * truth)  # the interval is informative, not just wide


def test_ekf_and_ukf_agree_within_uncertainty(noisy_runs):
    e, u = noisy_runs["ekf"], noisy_runs["ukf"]
    std = np.sqrt(np.maximum(np.diag(e.covariance), np.diag(u.covariance)))
    assert np.all(np.abs(e.estimate - u.estimate) <= std)
    # and their (log) covariances are alike
    np.testing.assert_allclose(np.diag(e.log_covariance), np.diag(u.log_covariance), rtol=0.5)


def test_covariance_is_lognormal_of_log_covariance(noisy_runs):
    # the filters estimate log p: the SI covariance is the log-normal one, ~ the delta method when narrow
    est = noisy_runs["ukf"]
    w, V = est.estimate, est.log_covariance
    d = np.diag(V)
    lognormal = np.outer(w, w) * np.exp(0.5 * (d[:, None] + d[None, :])) * np.expm1(V)
    np.testing.assert_allclose(est.covariance, lognormal, rtol=1e-9)
    np.testing.assert_allclose(est.covariance, np.diag(w) @ V @ np.diag(w), rtol=1e-3)
    assert est.covariance.shape == (2, 2) and np.allclose(est.covariance, est.covariance.T)


# --- protocol --------------------------------------------------------------------------------
def test_registered_and_configurable():
    assert isinstance(create("ekf"), AugmentedEKF) and isinstance(create("ukf"), AugmentedUKF)
    assert AugmentedEKF.kind == AugmentedUKF.kind == "state"
    u = create("ukf", sigma_theta=(1e-6, 1e-7), alpha=0.8)
    assert u.settings["sigma_theta"] == (1e-6, 1e-7) and u.settings["alpha"] == 0.8


@pytest.mark.parametrize("kwargs, word", [
    ({"w0": (1e-6, -1.0)}, "w0"),
    ({"w0": 3.0}, "w0"),
    ({"sigma_theta": 0.0}, "sigma_theta"),
    ({"sigma_theta": (1e-7, 1e-7, 1e-7)}, "sigma_theta"),
    ({"log_std0": math.nan}, "log_std0"),
    ({"torque_noise": -1.0}, "torque_noise"),
    ({"param_walk": "x"}, "param_walk"),
    ({"substeps": 0}, "substeps"),
    ({"hold": "spline"}, "hold"),
    ({"rate_std0": 0}, "rate_std0"),
])
@pytest.mark.parametrize("cls", [AugmentedEKF, AugmentedUKF])
def test_bad_settings_name_the_setting(cls, kwargs, word):
    with pytest.raises(EstimatorError, match=word):
        cls(**kwargs)


def test_bad_filter_specific_settings():
    with pytest.raises(EstimatorError, match="alpha"):
        AugmentedUKF(alpha=2.0)
    with pytest.raises(EstimatorError, match="max_log_step"):
        AugmentedEKF(max_log_step=0.0)
    with pytest.raises(TypeError):
        AugmentedEKF(alpha=0.5)  # a UKF setting is not silently accepted


@pytest.mark.parametrize("cls", [AugmentedEKF, AugmentedUKF])
def test_an_initial_window_beyond_any_record_is_a_setting_error(cls):
    # its buffer is allocated at reset: 1e300 s was numpy's "Maximum allowed dimension exceeded"
    est = cls(init_window=1e300)
    cal = Calibration(sigma_theta=(1e-7, 1e-7), hold="zoh", rate=1e4)
    with pytest.raises(EstimatorError, match="init_window = 1e\\+300 s is 1e\\+304 samples"):
        est.reset(Context(gripper=G, dt=1e-4, calibration=cal))


@pytest.mark.parametrize("cls", [AugmentedEKF, AugmentedUKF])
def test_state_handling(cls, clean):
    est = cls()
    with pytest.raises(EstimatorError, match="reset"):
        est.estimate  # noqa: B018
    with pytest.raises(EstimatorError, match="calibrat"):
        est.reset(Context(gripper=G, dt=1e-4))  # sigma_theta and hold from nowhere: refused, not preset
    est.reset(context(clean))
    assert np.isnan(est.residual).all()
    w = est.estimate
    w[:] = 0.0
    assert np.all(est.estimate > 0)  # read-outs are copies
    feed(est, clean, n=200)
    with pytest.raises(EstimatorError, match="increase"):
        est.update(0.0, np.zeros(2), np.zeros(2))
    with pytest.raises(EstimatorError, match="theta"):
        est.update(1.0, np.array([np.nan, 0.0]), np.zeros(2))


@pytest.mark.parametrize("cls", [AugmentedEKF, AugmentedUKF])
def test_pickle_mid_run_continues_identically(cls, clean):
    a = feed(cls(), clean, n=300)
    b = pickle.loads(pickle.dumps(a))
    rows = clean.iloc[300:400]
    for r in rows.itertuples():
        s = (r.t, np.array([r.theta2, r.theta4]), np.array([r.tau2, r.tau4]))
        a.update(*s)
        b.update(*s)
    np.testing.assert_array_equal(a.estimate, b.estimate)
    np.testing.assert_array_equal(a.covariance, b.covariance)
    c = a.clone()
    assert c.settings == a.settings
    with pytest.raises(EstimatorError, match="reset"):
        c.estimate  # noqa: B018


@pytest.mark.parametrize("cls", [AugmentedEKF, AugmentedUKF])
def test_process_noise_is_applied(cls, noisy):
    # the random walk on (log c, log k) keeps the parameter covariance from collapsing
    start = {"w0": (2 * TISSUE.c, 0.5 * TISSUE.k), "log_std0": 1.0}  # started at once: 400 samples filtered
    still = feed(cls(**start), noisy, n=400).log_covariance
    walk = feed(cls(param_walk=(0.5, 0.5), **start), noisy, n=400).log_covariance
    assert np.all(np.diag(still) < 1e-2)  # the data did reach the parameters
    assert np.all(np.diag(walk) > 1.5 * np.diag(still))
    # unmodelled torque on the jaws loosens the fit of the angles: larger parameter uncertainty
    loose = feed(cls(torque_noise=1e-12, **start), noisy, n=400).log_covariance
    assert np.all(np.diag(loose) > 1.5 * np.diag(still))
