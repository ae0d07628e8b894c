"""The estimate-aware safe grip (issue 10, item 2): force below F whatever the tissue, the grip
reached, the bad settings refused in one line (exit 2 from the CLI, a MicrogripError from the API)."""

import numpy as np
import pandas as pd
import pytest

from microgrip.adaptive import ADAPTIVE_COLUMNS, AdaptiveGrip, dithered_grip_status
from microgrip.cli import main
from microgrip.controller import SafeGrip
from microgrip.errors import MicrogripError, SettingError
from microgrip.measure import ChannelNoise, Noise
from microgrip.params import Tissue
from microgrip.signals import Chirp, Sine
from microgrip.simulate import simulate

F = 1.5e-9  # N: the fixed grip's static force at th4_ref = -5e-6 rad is ~1.0e-9 N
STIFF = Tissue(c=1e-4, k=1e-2)
SOFT = Tissue(c=1e-5, k=1e-4)


def _run(tissue, ctrl, duration=2.5):
    return simulate(tissue, ctrl, duration=duration, rate=10_000.0, noise=Noise.angles(40.0, seed=3))


@pytest.fixture(scope="module")
def adaptive_runs():
    return {name: _run(tis, AdaptiveGrip(force_max=F)) for name, tis in (("stiff", STIFF), ("soft", SOFT))}


@pytest.mark.parametrize("kwargs,needle", [
    ({"force_max": 0.0}, "force_max"),
    ({"force_max": -1e-9}, "force_max"),
    ({"force_max": float("nan")}, "force_max"),
    ({"force_max": F, "estimator": "magic"}, "estimator"),
    ({"force_max": F, "margin": 1.0}, "margin"),
    ({"force_max": F, "u_grip": 40e-6}, "u_grip"),
    ({"force_max": F, "dither": Chirp(1e-11)}, "sum of sines"),
    ({"force_max": F, "dither": Sine(1e-11, 20.0, offset=1e-11)}, "sum of sines"),
    ({"force_max": F, "settle_time": -1.0}, "settle_time"),
    ({"force_max": F, "compression_time": 0.0}, "compression_time"),
    ({"force_max": F, "lag_max": -1.0}, "lag_max"),
    ({"force_max": F, "window": 0.0}, "window"),
    ({"force_max": F, "block_time": -0.05}, "block_time"),
    ({"force_max": F, "long_window": 0.005}, "long_window"),
    ({"force_max": F, "window": 0.03}, "long_window"),
    ({"force_max": F, "select_rel": 0.0}, "select_rel"),
])
def test_bad_settings_are_one_line_errors(kwargs, needle):
    with pytest.raises(MicrogripError) as info:
        AdaptiveGrip(**kwargs)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_dt_must_match_the_record():
    with pytest.raises(SettingError, match="does not match"):
        simulate(STIFF, AdaptiveGrip(force_max=F, dt=1e-3), duration=0.1, rate=10_000.0)
    with pytest.raises(SettingError, match="fast engine"):
        simulate(STIFF, AdaptiveGrip(force_max=F), duration=0.1, rate=10_000.0, engine="control")


@pytest.mark.parametrize("name", ["stiff", "soft"])
def test_force_stays_below_the_limit_and_the_grip_is_reached(adaptive_runs, name):
    df = adaptive_runs[name]
    assert set(ADAPTIVE_COLUMNS) <= set(df.columns)
    peak = float(np.abs(df["force_true"]).max())
    assert peak <= 1.05 * F
    grip = df.attrs["grip"]
    assert grip["reached"], grip["reason"]
    assert grip["force_ratio"] == pytest.approx(peak / F)
    # the grip holds a real force, most of the budget left by the dither (not a timid 0)
    tail = df["force_true"].iloc[-2000:].mean()
    assert -F < tail < -0.5 * F
    assert df["force_bound"].max() <= (1 - AdaptiveGrip(force_max=F).margin) * F * (1 + 1e-12)


def test_online_estimate_converges_on_both(adaptive_runs):
    for name, tis in (("stiff", STIFF), ("soft", SOFT)):
        last = adaptive_runs[name].iloc[-1]
        assert last.k_hat == pytest.approx(tis.k, rel=0.05), name
        assert abs(last.k_hat - tis.k) <= 4 * last.k_std, name


def test_the_dither_adapts_to_the_tissue(adaptive_runs):
    # a stiff sample takes much more force per unit dither: its dither is scaled down further
    assert adaptive_runs["stiff"]["dither_gain"].iloc[-1] < 0.5 * adaptive_runs["soft"]["dither_gain"].iloc[-1]


def test_fixed_grip_with_the_same_dither_over_squeezes_the_stiff_sample():
    ctrl = SafeGrip(discrete=True, excitation=AdaptiveGrip(force_max=F).dither)
    df = _run(STIFF, ctrl)
    assert float(np.abs(df["force_true"]).max()) > 2 * F
    # and without a dither it cannot settle on the soft one within the record
    soft = _run(SOFT, SafeGrip(discrete=True))
    assert not soft.attrs["grip"]["reached"]


def test_dithered_status_judges_the_controller_torque():
    t = np.linspace(0, 2, 20001)
    tau = 1e-9 + 1e-10 * np.sin(2 * np.pi * 2.0 * t)  # a 2 Hz tone left in the torque
    ctrl = SafeGrip(th4_ref=-5e-6, discrete=True)
    th4 = np.full_like(t, -5e-6)
    assert dithered_grip_status(ctrl, t, th4, tau, np.full_like(t, -1e-7), 2.0)["reached"]


def test_cli_writes_the_record(tmp_path, capsys):
    out = tmp_path / "adaptive.csv"
    assert main(["simulate", "--c", "1e-4", "--k", "1e-2", "--controller", "adaptive-grip", "--force-max", "1.5e-9",
                 "--duration", "0.5", "--snr-db", "40", "--quiet", "--out", str(out)]) == 0
    df = pd.read_csv(out)
    assert {"force_bound", "k_hat", "th4_ref"} <= set(df.columns) and len(df) == 5001
    assert np.abs(df["force_true"]).max() <= 1.05 * 1.5e-9
    assert "adaptive grip:" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["--controller", "adaptive-grip", "--force-max", "0"], "--force-max"),
    (["--controller", "adaptive-grip", "--force-max", "-1e-9"], "--force-max"),
    (["--controller", "adaptive-grip"], "--force-max"),
    (["--force-max", "1e-9"], "adaptive-grip"),
    (["--controller", "adaptive-grip", "--force-max", "1e-9", "--input", "chirp"], "--input"),
    (["--controller", "adaptive-grip", "--force-max", "1e-9", "--hold", "cubic"], "--hold"),
])
def test_cli_bad_settings_one_line_exit_2(tmp_path, capsys, argv, needle):
    out = tmp_path / "out.csv"
    assert main(["simulate", "--duration", "0.1", "--quiet", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


@pytest.mark.parametrize("sigma2", [3e-6, 1.3e-5])
def test_the_online_sigma_covers_a_creeping_sample(sigma2):
    # a creeping sample (c/k = 5.4 s) with much noise on theta2: the damping regressor's energy is
    # 94.5 % (3e-6 rad) and 98.4 % (1.3e-5 rad) noise. The least-squares sigma put c 6.6 and 214
    # sigmas off; with the compensation's own uncertainty the error is within 3 sigma, and at the
    # compensation's floor neither c nor k is claimed at all. The static force at the cap
    # (settle_time=0): the default push-and-hold grip holds this sample at ~0.2 F, where even 3e-6 rad
    # leaves the damping regressor at the floor (c_std inf, nothing claimed)
    tis = Tissue(c=9.656e-4, k=1.7735e-4)
    noise = Noise(theta2=ChannelNoise(sigma=sigma2), theta4=ChannelNoise(sigma=3e-8), seed=1)
    last = simulate(tis, AdaptiveGrip(force_max=F, settle_time=0.0), duration=3.0, rate=10_000, noise=noise).iloc[-1]
    for p in ("c", "k"):
        err, sd = last[f"{p}_hat"] - getattr(tis, p), last[f"{p}_std"]
        assert sd == np.inf or abs(err) <= 3 * sd, (p, err, sd)
    assert (last.c_std == np.inf) == (sigma2 > 1e-5)


VISCOUS = Tissue(c=6e-4, k=3e-4)  # c / k = 2 s
SEEDS = (11, 12, 13)


@pytest.fixture(scope="module")
def viscous_runs():
    # one online estimator at each window (long_window=None): what each window's estimate is worth
    return {(w, seed): simulate(VISCOUS, AdaptiveGrip(force_max=F, window=w, long_window=None), duration=3.0,
                                rate=10_000.0, noise=Noise.angles(40.0, seed=seed)) for w in (0.005, 0.02)
            for seed in SEEDS}


def _z(df, p, t0=0.3):
    sel = df[df["t"] >= t0]
    sd = sel[f"{p}_std"].to_numpy()
    fin = np.isfinite(sd)
    return ((sel[f"{p}_hat"].to_numpy() - getattr(VISCOUS, p)) / sd)[fin]


@pytest.mark.parametrize("window", [0.005, 0.02])
def test_the_reported_sigma_covers_a_viscous_sample(viscous_runs, window):
    # the batch-means sigma (plus the compensation's own) over every row from 1 s on where it is
    # finite, pooled over three noise seeds: the error within 2 sigma about as often as claimed, and
    # not far outside (the least-squares sigma put c 4-10 of its sigmas off on such samples). Before
    # ~0.6 s (a few blocks) it can still be too small: on one of these seeds c was > 4 sigma off there
    for p in ("c", "k"):
        z = np.concatenate([_z(viscous_runs[(window, seed)], p, t0=1.0) for seed in SEEDS])
        assert len(z) > 10_000, p
        assert np.mean(np.abs(z) <= 2.0) >= 0.9, (p, np.mean(np.abs(z) <= 2.0))
        assert np.mean(np.abs(z) <= 4.0) >= 0.99, (p, np.mean(np.abs(z) <= 4.0))


def test_a_longer_window_makes_the_online_damping_informative_early(viscous_runs):
    # at 5 ms the angle noise is most of the damping regressor's energy and the online c at 1 s is
    # ~0.2-0.6 of the truth; at 20 ms the derivative's noise is ~60 times smaller (the window's cube)
    err = {w: np.median([abs(viscous_runs[(w, seed)]["c_hat"].iloc[10_000] / VISCOUS.c - 1.0) for seed in SEEDS])
           for w in (0.005, 0.02)}
    assert err[0.02] <= 0.3 and err[0.02] <= 0.5 * err[0.005], err
    for seed in SEEDS:  # the control law is the same; the force limit holds either way
        for w in (0.005, 0.02):
            assert float(np.abs(viscous_runs[(w, seed)]["force_true"]).max()) <= 1.05 * F


CREEPING = Tissue(c=4e-4, k=1.2e-4)  # relaxation time c / k = 3.3 s: a Kelvin-Voigt sample that creeps


@pytest.fixture(scope="module")
def creeping_run():
    return _run(CREEPING, AdaptiveGrip(force_max=F), duration=3.0)


def test_a_creeping_sample_is_held_steady_within_3_s(creeping_run):
    # physics: with |force| <= B a Kelvin-Voigt sample reaches compression u no sooner than
    # T ln(1 / (1 - k |u| / B)) and then holds k u at once: a static reference small against B is
    # reachable in a fraction of T = c / k, so a steady grip within 3 s is possible at T = 3.3 s.
    # The grip pushes at its cap for settle_time, then holds the compression reached (compression loop)
    df = creeping_run
    assert float(np.abs(df["force_true"]).max()) <= 1.05 * F
    grip = df.attrs["grip"]
    assert grip["reached"], grip["reason"]
    last = df[df["t"] >= 2.0]
    force, u = -float(last["force_true"].mean()), -float(last["u_true"].mean())
    # steady: the sample no longer creeps, its force is its spring's (c du/dt ~ 0) ...
    assert abs(force - CREEPING.k * u) <= 0.05 * force, (force, CREEPING.k * u)
    assert float(np.ptp(last["u_true"])) <= 0.05 * u
    # ... and it is a grip: at least a third of what a perfect push at the static cap (0.7 B, B = 0.9 F)
    # brings in the 1 s settle time, 0.7 B (1 - exp(-1 s / T)), and no more than F
    ideal = 0.7 * 0.9 * F * (1.0 - np.exp(-1.0 / (CREEPING.c / CREEPING.k)))
    assert ideal / 3.0 <= force <= F, (force / F, ideal / F)


def test_the_law_uses_the_long_window_on_a_creeping_sample_and_the_short_on_a_stiff_one(adaptive_runs,
                                                                                      creeping_run):
    # two online estimators (5 ms and 20 ms windows); the law takes the one whose reported sigma is the
    # smallest relative to its estimate (the 20 ms one only once that is <= select_rel). On the creeping
    # sample the 5 ms one's angle noise is most of the damping regressor's energy (its c ~0.5-0.8 of
    # the truth at 3 s, its reported sigma mostly inf): the law is on the 20 ms one from 2 s on and its
    # final estimate is within 15 %; on the stiff sample the 5 ms one (the dither's upper tones carry c)
    # from 0.5 s on
    ctrl = AdaptiveGrip(force_max=F)
    assert ctrl.windows == (0.005, 0.02)
    creep, stiff = creeping_run, adaptive_runs["stiff"]
    assert (creep.loc[creep["t"] >= 2.0, "est_window"] == ctrl.long_window).all()
    assert (stiff.loc[stiff["t"] >= 0.5, "est_window"] == ctrl.window).all()
    last = creep.iloc[-1]
    assert last.c_hat == pytest.approx(CREEPING.c, rel=0.15) and last.k_hat == pytest.approx(CREEPING.k, rel=0.15)
    # the 5 ms estimator alone (the former default) on the same record's noise: c far lower
    short = _run(CREEPING, AdaptiveGrip(force_max=F, long_window=None), duration=3.0).iloc[-1]
    assert short.c_hat < 0.85 * CREEPING.c and abs(last.c_hat - CREEPING.c) < 0.5 * abs(short.c_hat - CREEPING.c)
    # the sigma the law switched on covers the truth
    assert abs(last.c_hat - CREEPING.c) <= 2 * last.c_std and abs(last.k_hat - CREEPING.k) <= 2 * last.k_std


def _loop_gain(w, k, c, ki, kp, tl, ctrl, h=1e-4):
    from microgrip import _adaptive_kernels as K
    from microgrip.kinematics import deformation_gp_core
    from microgrip.params import GripperParams

    gp = GripperParams().as_array()
    _, s2, s4 = deformation_gp_core(0.0, 0.0, gp)
    _, g4 = K._open_loop(w, k, c, gp, 0.5 * (s2 + s4))
    jw = 1j * w
    wf = ctrl.filter_frequency
    return (kp + ki / jw) / (1.0 + jw * tl) * wf * wf / (jw + wf) ** 2 * np.exp(-0.5 * jw * h) * g4


@pytest.mark.parametrize("k_hat", [1e-4, 1e-3, 1e-2])
@pytest.mark.parametrize("t_hat", [0.01, 0.3, 3.0, 30.0])
@pytest.mark.parametrize("rel", [0.1, 0.5])
def test_the_creep_lag_keeps_the_th4_loop_safe_over_the_box(k_hat, t_hat, rel):
    # the gains (creep lag included) for a box of half-width rel: at every corner one crossover, at
    # most the design's wc, with a phase margin of at least 45 deg (the lag is at most the box's
    # shortest c / k and backs off where the plant's pole c q / (1 + k q) nears 1 / wc)
    from microgrip import _adaptive_kernels as K
    from microgrip.kinematics import deformation_gp_core
    from microgrip.params import GripperParams

    ctrl = AdaptiveGrip(force_max=F, lag_max=10.0)
    gp = GripperParams().as_array()
    _, s2, s4 = deformation_gp_core(0.0, 0.0, gp)
    c_hat = k_hat * t_hat
    box = (k_hat * (1 - rel), k_hat * (1 + rel), c_hat * (1 - rel), c_hat * (1 + rel))
    ap, s = ctrl.as_array(), 0.5 * (s2 + s4)
    tl = K.creep_lag(*box, ctrl.crossover, ctrl.lag_max, gp, s)
    ki, kp = K.schedule_gains(*box, tl, ap, gp, s)
    assert 0.0 <= tl <= box[2] / box[1]
    w = np.logspace(-3, 4.5, 4000)
    for k in box[:2]:
        for c in box[2:]:
            L = np.array([_loop_gain(x, k, c, ki, kp, tl, ctrl) for x in w])
            cross = np.nonzero((np.abs(L[:-1]) >= 1.0) & (np.abs(L[1:]) < 1.0))[0]
            assert len(cross) == 1 and w[cross[0]] <= 1.01 * ctrl.crossover, (k, c, w[cross])
            assert 180.0 + np.degrees(np.angle(L[cross[0]])) >= 45.0, (k, c)


def test_the_creep_lag_makes_a_creeping_loop_an_integrator():
    # c / k = 3.3 s, box +-10 %: without the lag |L| ~ 1 from 1 / T to wc (th4 creeps to its
    # reference with time constant ~T); with it |L(j w)| w is flat within a factor 2 from 0.1 / T to wc
    from microgrip import _adaptive_kernels as K
    from microgrip.kinematics import deformation_gp_core
    from microgrip.params import GripperParams

    ctrl = AdaptiveGrip(force_max=F, lag_max=10.0)
    gp = GripperParams().as_array()
    _, s2, s4 = deformation_gp_core(0.0, 0.0, gp)
    k, c = CREEPING.k, CREEPING.c
    box, s = (0.9 * k, 1.1 * k, 0.9 * c, 1.1 * c), 0.5 * (s2 + s4)
    tl = K.creep_lag(*box, ctrl.crossover, ctrl.lag_max, gp, s)
    ki, kp = K.schedule_gains(*box, tl, ctrl.as_array(), gp, s)
    w = np.logspace(np.log10(0.1 * k / c), np.log10(ctrl.crossover), 50)
    lw = np.array([abs(_loop_gain(x, k, c, ki, kp, tl, ctrl)) * x for x in w])
    assert lw.max() / lw.min() <= 2.0
    assert 0.5 * ctrl.crossover <= lw[-1] <= ctrl.crossover
