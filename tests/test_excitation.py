"""Excitation design: linearisation, the linear Fisher information against the exact one, the
multiplicative algorithm, limits of designed records, and the command's errors.

Records are short (0.3-0.5 s at 10 kHz); speed and the full comparison against the default
multisine are in ``benchmarks/bench_excitation.py``.
"""

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from microgrip import excitation as ex
from microgrip.cli import main
from microgrip.controller import OpenLoop, SafeGrip
from microgrip.dynamics import gripper_system
from microgrip.errors import SettingError
from microgrip.params import GripperParams, Tissue
from microgrip.simulate import simulate
from microgrip.tissue import tissue_model

CASE1 = Tissue(8.4e-6, 2.5e-3)
VISCOUS = Tissue(1e-3, 1e-5)
RATE = 10_000.0


@pytest.fixture(scope="module")
def design_case1():
    return ex.design_excitation(CASE1, duration=0.4, rate=RATE, offsets=3)


def test_operating_point_balances_and_linearisation_matches_python_control():
    import control as ct

    tau0 = -3e-9
    x = ex.operating_point(CASE1, tau0)
    lin = ex.linearise(CASE1, x, tau0)
    sys = gripper_system(tissue=CASE1)
    f = sys._rhs(0.0, x, np.array([tau0, 0.0]))
    assert np.max(np.abs(f[2:])) < 1e-9 * GripperParams().k2 * abs(x[0]) / GripperParams().I2
    ref = ct.linearize(sys, x, [tau0, 0.0], eps=1e-9)
    np.testing.assert_allclose(lin.A, ref.A, rtol=1e-5, atol=1e-6 * np.max(np.abs(ref.A)))
    np.testing.assert_allclose(lin.B, ref.B[:, 0], rtol=1e-6)
    np.testing.assert_allclose(lin.C[2], ref.C[2], rtol=1e-5, atol=1e-12)  # u row: (s2, -s4, 0, 0)
    # the frequency responses the design uses are python-control's of the same model
    f = np.array([5.0, 300.0, 780.0, 2000.0])
    fr = ct.frequency_response(lin.ss(), 2 * np.pi * f)
    np.testing.assert_allclose(lin.response(f), fr.complex[:, 0, :].T, rtol=1e-8)
    # and the static gain is the operating point's slope: d x_op / d tau0 (central difference)
    dx = (ex.operating_point(CASE1, tau0 * 1.001) - ex.operating_point(CASE1, tau0 * 0.999)) / (0.002 * tau0)
    np.testing.assert_allclose(np.ravel(ct.dcgain(lin.ss()))[:2], dx[:2], rtol=1e-6)


def _tone_record(t, tau0, freqs, amps, phases, ramp, start):
    """Offset faded in from 0, tones (sin) from ``start``, as design_excitation builds them."""
    d = sum(a * np.sin(2 * np.pi * f * t + p) for f, a, p in zip(freqs, amps, phases, strict=True))
    return ex._fade(t, ramp) * tau0 + ex._fade(t - start, ramp) * (t >= start) * d


@pytest.mark.parametrize("tissue,tau0,freqs,amps,tol", [
    # small tones: the linear regime, where the two must agree closely
    (CASE1, -1e-9, [40.0, 300.0, 700.0], [5e-11, 5e-11, 2e-11], 0.001),
    (VISCOUS, -2e-9, [4.0, 60.0], [1e-10, 1e-10], 0.001),
])
def test_linear_fisher_matches_exact_sensitivities_small_tones(tissue, tau0, freqs, amps, tol):
    """F ~ N (M0 + sum a_i^2/2 M(f_i)) against sum_n J_n^T J_n of simulate_record's exact sensitivities
    over the last 0.25 s of a 0.5 s record: settled, and whole periods of every tone (so the tones
    are orthogonal). Parameters only, normalised by the exact diagonal."""
    t = ex._times(0.5, RATE)
    sigma = (1e-6, 1e-8)
    info = ex.frequency_information(tissue, freqs, sigma, tau0=tau0, rate=RATE)
    ramp, start = 0.05, 0.05 + min(3 * info.settle, 0.1)
    i0 = len(t) - 2500  # 0.25 s: 1 period of 4 Hz, 10 of 40 Hz, ...
    assert t[i0] > start + ramp + 3 * info.settle
    tau2 = _tone_record(t, tau0, freqs, amps, np.zeros(len(freqs)), ramp, start)
    exact = ex.record_information(np.column_stack([tau2, 0 * t]), RATE, tissue, sigma, nuisance_x0=False,
                                  start=i0)["F"]
    lin = (len(t) - i0) * (info.M0 + np.einsum("k,kab->ab", np.square(amps) / 2, info.M))
    d = np.sqrt(np.diag(exact))
    np.testing.assert_allclose(lin / np.outer(d, d), exact / np.outer(d, d), atol=2 * tol)
    np.testing.assert_allclose(np.diag(lin), np.diag(exact), rtol=tol)
    # the linear hold's sinc^2 is what makes the high tones agree: without it c is off by ~3 %
    if max(freqs) > 500:
        cont = ex.frequency_information(tissue, freqs, sigma, tau0=tau0)
        lin_c = (len(t) - i0) * (cont.M0 + np.einsum("k,kab->ab", np.square(amps) / 2, cont.M))
        assert lin_c[0, 0] / exact[0, 0] - 1 > 0.02


def test_linear_fisher_of_the_designed_multisine_within_3_percent(design_case1):
    """The designed record drives the jaws to ~0.03 rad: the linear prediction of its information
    still agrees with the exact sensitivities' to 3 % (diagonal) on the settled samples."""
    d = design_case1
    sigma = d.sigma_theta
    info = ex.frequency_information(CASE1, d.frequencies, sigma, tau0=d.offset, rate=RATE)
    i0 = int(np.searchsorted(d.t, d.dither_start + d.ramp))
    exact = ex.record_information(np.column_stack([d.tau2, d.tau4]), RATE, CASE1, sigma, nuisance_x0=False,
                                  start=i0)["F"]
    lin = (len(d.t) - i0) * (info.M0 + np.einsum("k,kab->ab", np.square(d.amplitudes) / 2, info.M))
    np.testing.assert_allclose(np.diag(lin), np.diag(exact), rtol=0.03)
    # and the bounds it reports (the whole record, the initial state a nuisance) within 5 %
    np.testing.assert_allclose(d.crlb_linear, d.crlb, rtol=0.05)


def test_multiplicative_algorithm_increases_log_det_monotonically():
    rng = np.random.default_rng(3)
    K, p = 60, 3
    G = rng.standard_normal((K, 2, p)) * rng.uniform(0.1, 3.0, (K, 1, 1))
    M = np.einsum("kja,kjb->kab", G, G)  # rank-2 candidates
    w, hist = ex.d_optimal(M, iterations=400, tol=1e-9)
    assert len(hist) > 20
    assert np.all(np.diff(hist) >= -1e-12)
    assert abs(w.sum() - 1) < 1e-12 and np.all(w >= 0)
    # Kiefer-Wolfowitz: at the optimum max_i tr(F^-1 M_i) = p
    F = np.einsum("k,kab->ab", w, M)
    dk = np.einsum("ab,kba->k", np.linalg.inv(F), M)
    assert dk.max() < p * 1.02
    # with a fixed prior term (the offset's information) it still never decreases
    F0 = 0.5 * np.eye(p)
    _, hist0 = ex.d_optimal(M, F0, iterations=400, tol=1e-9)
    assert np.all(np.diff(hist0) >= -1e-12) and hist0[-1] > hist0[0]


def test_a_optimal_weights_minimise_the_trace_as_a_general_solver_does():
    # the multiplicative A-optimal algorithm against scipy's SLSQP on the simplex (an independent
    # method), with and without a prior term; its history never decreases
    import scipy.optimize

    rng = np.random.default_rng(5)
    K, p = 12, 2
    G = rng.standard_normal((K, 1, p)) * rng.uniform(0.1, 3.0, (K, 1, 1)) * np.array([1.0, 30.0])
    M = np.einsum("kja,kjb->kab", G, G)  # rank-1 candidates, parameters of very different scales
    for F0 in (None, 0.05 * np.diag([1.0, 900.0])):
        w, hist = ex.a_optimal(M, F0, iterations=5000, tol=1e-10)
        assert np.all(np.diff(hist) >= -1e-12) and len(hist) > 5
        assert abs(w.sum() - 1) < 1e-12 and np.all(w >= 0)
        base = np.zeros((p, p)) if F0 is None else F0

        def trace(v, base=base):
            return float(np.trace(np.linalg.inv(base + np.einsum("k,kab->ab", v, M))))

        ref = scipy.optimize.minimize(trace, np.full(K, 1.0 / K), method="SLSQP", bounds=[(0, 1)] * K,
                                      constraints=[{"type": "eq", "fun": lambda v: v.sum() - 1}],
                                      options={"ftol": 1e-14, "maxiter": 500})
        assert trace(w) <= ref.fun * (1 + 1e-4)
        # and it is not the D-optimal design: the criteria differ
        wd, _ = ex.d_optimal(M, F0, iterations=5000, tol=1e-10)
        assert trace(w) < trace(wd)


def test_a_criterion_trades_the_precise_parameter_for_the_other():
    # a viscous sample (c/k = 0.05 s): D-optimality makes c far more precise than k, A-optimality
    # (the sum of squared relative bounds) gives k more and c less, and keeps the limits
    tissue = Tissue(c=7.6e-5, k=1.5e-3)
    lim = ex.Limits(tau_max=1e-8, u_min=-30e-6, keep_contact=False)
    dd = ex.design_excitation(tissue, duration=0.5, rate=RATE, limits=lim, compare=False)
    da = ex.design_excitation(tissue, duration=0.5, rate=RATE, limits=lim, compare=False, criterion="a")
    rel_d, rel_a = dd.crlb / tissue.as_array(), da.crlb / tissue.as_array()
    assert rel_a[1] < 0.8 * rel_d[1] and rel_a[0] > rel_d[0]
    assert np.sum(rel_a ** 2) < np.sum(rel_d ** 2)
    assert da.achieved["within_limits"]
    with pytest.raises(SettingError, match="criterion"):
        ex.design_excitation(tissue, duration=0.5, rate=RATE, limits=lim, criterion="e")


def test_crest_phases_beat_zero_phases():
    f = np.array([100.0, 200.0, 300.0, 400.0, 500.0])
    a = np.ones(5)
    gains = np.ones((1, 5))
    t = np.arange(0, 0.01, 2e-5)  # one period of 100 Hz, 20 samples per period of 500 Hz
    _, r0 = ex.crest_phases(f, a, gains, [1.0], [1.0], t, optimise=False, starts=2)
    _, r = ex.crest_phases(f, a, gains, [1.0], [1.0], t, starts=2)
    assert r < 0.75 * 5 and r <= r0  # Schroeder-level crest: sum of amplitudes is 5


def _room_left(df, lim) -> float:
    """Assert that a simulate() record keeps every limit of ``lim`` (contact included); return the
    smallest share of a channel's range it leaves unused."""
    th = df[["theta2_true", "theta4_true"]].abs().to_numpy().max()
    assert df["tau2"].abs().max() <= lim.tau_max
    assert df["u_true"].min() >= lim.u_min
    assert df["u_true"].max() <= 1e-12 * abs(lim.u_min)  # contact kept
    assert th <= lim.angle_bound()
    return min(1 - df["tau2"].abs().max() / lim.tau_max, 1 - df["u_true"].min() / lim.u_min, 1 - th / lim.angle_bound())


@pytest.mark.parametrize("tissue", [CASE1, VISCOUS, Tissue(1e-9, 1e-2)])
def test_designed_open_loop_torque_respects_the_limits_in_simulate(tissue):
    d = ex.design_excitation(tissue, duration=0.3, rate=RATE, compare=False, offsets=4)
    lim = d.limits
    assert np.max(np.abs(d.tau2)) <= lim.tau_max
    df = simulate(tissue, OpenLoop(d.signal()), duration=0.3, rate=RATE)
    # the binding limit is used: some channel within 2 % of its range
    assert _room_left(df, lim) < 0.02
    assert np.all(np.isfinite(d.crlb)) and np.all(d.crlb > 0)


def test_design_beats_the_default_and_writes_the_documented_waveform(design_case1):
    d = design_case1
    assert np.all(d.crlb < d.crlb_default / 3) and np.all(d.crlb < d.crlb_default_scaled)
    # and at equal RMS torque (the default scaled up, limits not enforced): c ~10x, k ~1.4x better
    assert d.default_rms_scale > 1
    assert d.crlb[0] < 0.3 * d.crlb_default_rms[0] and d.crlb[1] < 0.9 * d.crlb_default_rms[1]
    t = d.t
    rms_default = np.sqrt(np.mean((d.default_rms_scale * ex.DEFAULT_INPUT(t)) ** 2))
    np.testing.assert_allclose(rms_default, d.rms_torque, rtol=1e-12)
    # (it gets there by breaking the limits: more torque peak, compression and tension)
    assert not d.achieved_default_rms["within_limits"] and d.achieved["within_limits"]
    # the JSON's waveform formula reproduces the record
    rebuilt = _tone_record(d.t, d.offset, d.frequencies, d.amplitudes, d.phases, d.ramp, d.dither_start)
    np.testing.assert_allclose(rebuilt, d.tau2, rtol=0, atol=1e-6 * np.max(np.abs(d.tau2)))
    js = d.to_dict()
    assert js["design"]["frequencies_hz"] is not None and set(js["predicted_crlb"]) == {"c", "k"}


def test_default_at_the_same_limits_keeps_every_limit_from_a_feasible_offset(design_case1):
    """The fair yardstick: the default's tones and a re-chosen offset within every limit the design
    keeps, contact included, on its own simulated response and on the other engine's."""
    d = design_case1
    lim, g = d.limits, GripperParams()
    a = d.achieved_default_same_limits
    assert a["within_limits"] and a["max_u_m"] <= 0.0
    assert np.all(np.isfinite(d.crlb_default_same_limits)) and np.all(d.crlb_default_same_limits > 0)
    # a closing offset inside the design's search range (2-95 % of what the static limits allow)
    top = ex._static_limit(CASE1, g, lim)
    assert -0.95 * top * (1 + 1e-9) <= d.default_same_limits_offset <= -0.02 * top * (1 - 1e-9)
    ex._check_offset(CASE1, g, lim, d.default_same_limits_offset)  # raises if the offset alone broke a limit
    # the tones scaled up, and the record built from the sidecar's numbers is the one replayed
    assert d.default_same_limits_scale > 1
    sig = d.default_same_limits_signal()
    w = ex._fade(d.t, d.ramp)
    tones = ex._fade(d.t - d.dither_start, d.ramp) * (d.t >= d.dither_start) * (ex.DEFAULT_INPUT(d.t)
                                                                                 - ex.DEFAULT_INPUT.offset)
    np.testing.assert_allclose(sig(d.t), w * d.default_same_limits_offset + d.default_same_limits_scale * tones,
                               rtol=0, atol=1e-9 * lim.tau_max)
    df = simulate(CASE1, OpenLoop(sig), duration=d.duration, rate=RATE)
    # the largest scale: some channel within 2 % of its range
    assert _room_left(df, lim) < 0.02
    js = d.to_dict()
    assert set(js["default_same_limits_crlb"]) == {"c", "k"} and js["achieved_default_same_limits"]["within_limits"]
    assert js["default_same_limits_offset_Nm"] == d.default_same_limits_offset


def test_default_at_the_same_limits_uses_the_compression_range_for_k():
    """On a viscous sample k's information is static: the yardstick's offset goes to the compression
    bound, so its k bound is far below the default's as it is (offset -1e-10 N m)."""
    t = ex._times(0.4, RATE)
    sigma = ex.default_sigma(VISCOUS, 0.4, RATE)
    lim = ex.Limits()
    crlb, s, off, Y = ex.default_bounds_same_limits(VISCOUS, 0.4, RATE, lim, sigma, start=0.1, ramp=0.04, offsets=4)
    assert ex._achieved(Y, lim, GripperParams())["within_limits"]
    assert Y[:, 1].min() < 0.95 * lim.u_min  # within 5 % of the compression bound
    as_is = ex.record_information(np.column_stack([ex.DEFAULT_INPUT(t), 0 * t]), RATE, VISCOUS, sigma)["crlb"]
    assert crlb[1] < 0.1 * as_is[1]
    assert s > 0 and -lim.tau_max < off < 0


def test_default_at_the_same_limits_keeps_hunt_crossley_contact():
    tis = tissue_model("hunt-crossley", k=8.0, b=3e5, n=1.5)
    lim = ex.Limits(keep_contact=False)
    crlb, s, off, Y = ex.default_bounds_same_limits(tis, 0.3, RATE, lim, ex.default_sigma(tis, 0.3, RATE),
                                                    start=0.06, ramp=0.03, offsets=3)
    assert Y[:, 1].max() <= 0.0 and off < 0 and np.all(np.isfinite(crlb))


@pytest.mark.parametrize("name,params", [("zener", dict(k_e=1e-3, k_m=2e-3, c_m=1e-4)),
                                         ("hunt-crossley", dict(k=8.0, b=3e5, n=1.5))])
def test_other_models_design_within_limits(name, params):
    tis = tissue_model(name, **params)
    d = ex.design_excitation(tis, duration=0.3, rate=RATE)
    assert d.achieved["within_limits"] and d.achieved["max_u_m"] <= 0.0
    assert np.all(np.isfinite(d.crlb)) and np.all(d.crlb < d.crlb_default)
    assert d.achieved_default_same_limits["within_limits"] and d.achieved_default_same_limits["max_u_m"] <= 0.0


def test_safe_grip_dither_respects_the_limits(tmp_path):
    tis = Tissue(1e-5, 2e-4)  # the default set-point compresses it by ~5 um: room for a dither
    d = ex.design_excitation(tis, duration=0.3, rate=RATE, controller="safe-grip", compare=False)
    assert d.controller == "safe-grip" and d.achieved["within_limits"]
    assert np.all(d.tau2[d.t < 0.05] == 0.0)  # nothing before the set-point ramp is over
    assert list(d.table().columns) == ["t", "tau2_dither"]
    path = tmp_path / "dither.csv"
    d.table().to_csv(path, index=False)
    sig = ex.load_dither(path)
    np.testing.assert_allclose(sig(d.t), d.tau2, atol=1e-25)
    # the default dither at the same limits: faded in after the set-point ramp, scaled, contact kept
    grip = replace(SafeGrip(), tau_max=d.limits.tau_max, u_min=d.limits.u_min)
    crlb, s, off, Y = ex.default_bounds_same_limits(tis, 0.3, RATE, d.limits, d.sigma_theta, grip=grip,
                                                    start=d.dither_start, ramp=d.ramp)
    a = ex._achieved(Y, d.limits, GripperParams())
    assert a["within_limits"] and a["max_u_m"] <= 0.0 and off == 0.0 and s > 0 and np.all(np.isfinite(crlb))


def test_safe_grip_that_cannot_hold_its_set_point_is_refused():
    with pytest.raises(ex.SettingError, match="no excitation can satisfy|holds jaw 4"):
        ex.design_excitation(Tissue(8.4e-11, 2.5e-5), duration=0.3, rate=RATE, controller="safe-grip")


# --- the command ------------------------------------------------------------------------------
def test_cli_writes_torque_sidecar_and_prints_the_bounds(tmp_path, capsys):
    out = tmp_path / "torque.csv"
    assert main(["design", "--c", "8.4e-6", "--k", "2.5e-3", "--duration", "0.3", "--u-min", "-25e-6",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "predicted 1-sigma bound: c " in text and "(default multisine " in text and ", k " in text
    assert "to the same RMS torque" in text and "outside the limits" in text
    assert "against the default multisine at the same limits (its tones scaled x" in text and "contact kept" in text
    df = pd.read_csv(out)
    assert list(df.columns) == ["t", "tau2", "tau4"] and len(df) == 3001
    side = json.loads((tmp_path / "torque.json").read_text())
    assert side["limits"]["u_min_m"] == -25e-6 and side["predicted_crlb"]["c"] > 0
    assert side["achieved_default_same_limits"]["min_u_m"] >= -25e-6 and side["default_same_limits_crlb"]["k"] > 0
    # replayable by the simulator as it is
    sim = tmp_path / "sim.csv"
    assert main(["simulate", "--torque", str(out), "--c", "8.4e-6", "--k", "2.5e-3", "--duration", "0.3",
                 "--quiet", "--out", str(sim)]) == 0
    s = pd.read_csv(sim)
    assert s["u_true"].min() >= -25e-6 and s["tau2"].abs().max() <= 1e-8


@pytest.mark.parametrize("argv,needle", [
    (["--c", "-1e-5", "--k", "1e-3"], "--c"),
    (["--c", "10", "--k", "1e-3"], "c"),
    (["--c", "1e-5", "--k", "0"], "--k"),
    (["--c", "1e-5", "--k", "1e-3", "--tau-max", "0"], "--tau-max"),
    (["--c", "1e-5", "--k", "1e-3", "--tau-max", "1"], "tau_max"),
    (["--c", "1e-5", "--k", "1e-3", "--u-min", "1e-6"], "u-min"),
    (["--c", "1e-5", "--k", "1e-3", "--u-min", "0"], "u-min"),
    (["--c", "1e-5", "--k", "1e-3", "--duration", "0.0005"], "at least 10"),
    (["--c", "1e-5", "--k", "1e-3", "--rate", "1000"], "1559 Hz"),
    (["--c", "1e-5", "--k", "1e-3", "--model", "maxwell"], "--model"),
    (["--model", "zener", "--param", "k_e=1e-3"], "missing"),
    (["--c", "1e-5", "--k", "1e-3", "--param", "bogus=1"], "bogus"),
    (["--k", "1e-3"], "--c C --k K"),
    (["--c", "1e-5", "--k", "1e-3", "--offset", "-9e-9"], "no excitation can satisfy"),
    (["--c", "1e-5", "--k", "1e-3", "--offset", "2e-9"], "no excitation can satisfy"),
    (["--c", "1e-5", "--k", "1e-3", "--frobnicate", "1"], "unrecognized arguments: --frobnicate"),
    (["--c", "1e-5", "--k", "1e-3", "--max-tones", "many"], "--max-tones"),
    (["--c", "1e-5", "--k", "1e-3", "--max-tones", "0"], "--max-tones"),
    (["--c", "1e-5", "--k", "1e-3", "--sigma-theta", "1e-6,-1"], "--sigma-theta"),
    (["--c", "1e-5", "--k", "1e-3", "--th4-ref", "-1e-5"], "--controller safe-grip"),
])
def test_cli_errors_one_line_exit_2_no_output(tmp_path, capsys, argv, needle):
    out = tmp_path / "torque.csv"
    argv = ["design", "--duration", "0.3", *argv, "--out", str(out)] if "--duration" not in argv else \
        ["design-excitation", *argv, "--out", str(out)]  # the alias too
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists() and not (tmp_path / "torque.json").exists()


def test_cli_sidecar_in_the_way_writes_nothing(tmp_path, capsys):
    (tmp_path / "torque.json").mkdir()  # the sidecar's name is taken by a folder
    out = tmp_path / "torque.csv"
    assert main(["design", "--c", "1e-5", "--k", "1e-3", "--duration", "0.3", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "torque.json" in err, err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["torque.json"]


def test_design_refuses_a_gripper_of_the_wrong_type_and_noise_beyond_the_jaws_reach():
    with pytest.raises(SettingError, match="gripper must be a GripperParams"):
        ex.design_excitation(Tissue(3e-5, 8e-4), duration=0.05, gripper="g")  # was an AttributeError
    with pytest.raises(SettingError, match="largest angle the jaws reach"):
        ex.design_excitation(Tissue(3e-5, 8e-4), duration=0.05, sigma_theta=1.0)  # rad: other units


def test_an_offset_that_breaks_a_limit_shows_the_bound_it_breaks():
    # 1 us: the jaws cannot close; the message showed u in [-2.67e-10, 0] "outside [-3e-05, 0]"
    # (the bounds without the margin, which u was inside)
    with pytest.raises(SettingError, match=r"outside \[-2.99e-05, -1.5e-07\] \(the limits less their margin") as exc:
        ex.design_excitation(Tissue(3e-5, 8e-4), duration=1e-6, rate=1e9)
    assert "[-2.67e-10, 0]" in str(exc.value)


@pytest.mark.parametrize("body, needle", [
    ("t,tau2_dither\n0,0\n0.1,abc\n0.2,0\n", "'abc' is not a number"),  # was numpy's ValueError
    ("t,tau2_dither\n0,0\n0.1,\n0.2,0\n", "an empty field"),  # was numpy's ValueError
    ("t;tau2_dither\n0;0\n0,1;1e-11\n0,2;0\n", "decimal comma"),  # was numpy's ValueError
    ("t,tau2_dither\n0,0\n0.1,1e300\n0.2,0\n", "N m"),  # was accepted
    ("t,tau2_dither\n0,0\n0.2,0\n0.1,0\n", "increase strictly"),
    ("t,tau2\n0,0\n0.1,0\n", "tau2_dither"),
])
def test_a_bad_dither_file_is_one_input_error(tmp_path, body, needle):
    from microgrip.errors import InputError

    path = tmp_path / "dither.csv"
    path.write_text(body)
    with pytest.raises(InputError, match=needle) as exc:
        ex.load_dither(path)
    assert str(path) in str(exc.value)
