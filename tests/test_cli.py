"""The command line: outputs, and bad input that gets one line, exit code 2 and no output file."""

import numpy as np
import pandas as pd
import pytest

from benchmarks.reproduce import ReproduceSettings, reproduce
from microgrip.cli import main


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "sim.csv"
    assert main(["simulate", "--c", "3e-5", "--k", "8e-4", "--controller", "open-loop", "--input", "multisine",
                 "--duration", "0.5", "--rate-sensor", "--quiet", "--out", str(path)]) == 0
    return path


def test_simulate_writes_the_schema(measured):
    df = pd.read_csv(measured)
    assert list(df.columns[:5]) == ["t", "theta2", "theta4", "tau2", "tau4"]
    assert {"theta2_dot", "theta2_ddot", "theta2_dot_true", "u_true", "force_true"} <= set(df.columns)
    assert len(df) == 5001 and df.c_true.iloc[0] == 3e-5


def test_estimate_rls_recovers_the_tissue_from_exact_states(measured, tmp_path, capsys):
    out = tmp_path / "est.csv"
    assert main(["estimate", str(measured), "--method", "rls", "--derivatives", "measured", "--out", str(out)]) == 0
    est = pd.read_csv(out)
    assert list(est.columns)[:5] == ["t", "c", "k", "c_std", "k_std"]
    assert est.c.iloc[-1] == pytest.approx(3e-5, rel=1e-6) and est.k.iloc[-1] == pytest.approx(8e-4, rel=1e-6)
    assert "rls: c = " in capsys.readouterr().out


def _bad_csv(tmp_path, measured, kind):
    df = pd.read_csv(measured)[["t", "theta2", "theta4", "tau2", "tau4"]].iloc[:500]
    path = tmp_path / f"{kind}.csv"
    if kind == "missing":
        df.drop(columns="tau2").to_csv(path, index=False)
    elif kind == "nan":
        df.loc[100, "theta2"] = np.nan
        df.to_csv(path, index=False)
    elif kind == "backwards":
        df.loc[200, "t"] = df.loc[10, "t"]
        df.to_csv(path, index=False)
    elif kind == "uneven":
        df = df.drop(index=[50, 51, 52])
        df.to_csv(path, index=False)
    elif kind == "binary":
        path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00")
    return path


@pytest.mark.parametrize("kind,needle", [("missing", "tau2"), ("nan", "theta2"), ("backwards", "t"),
                                         ("uneven", "t"), ("binary", "")])
def test_estimate_rejects_malformed_input_cleanly(measured, tmp_path, capsys, kind, needle):
    out = tmp_path / "est.csv"
    assert main(["estimate", str(_bad_csv(tmp_path, measured, kind)), "--method", "rls", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err
    assert not out.exists()


@pytest.mark.parametrize("argv,needle", [
    (["estimate", "nofile.csv", "--method", "rls"], "no such file"),
    (["estimate", "{measured}", "--method", "magic"], "unknown estimator"),
    (["estimate", "{measured}", "--method", "rls", "--lam", "1.5"], "lam"),
    (["estimate", "{measured}", "--method", "rls", "--set", "bogus=1"], "bogus"),
    (["simulate", "--duration", "-1"], "duration"),
    (["simulate", "--c", "1e-5"], "--k"),
    (["simulate", "--engine", "rk45"], "engine"),
    (["simulate", "--torque", "missing.csv"], "no such file"),
    (["frobnicate"], "invalid choice"),
])
def test_bad_arguments_one_line_exit_2_no_output(measured, tmp_path, capsys, argv, needle):
    out = tmp_path / "out.csv"
    argv = [a.replace("{measured}", str(measured)) for a in argv] + ["--out", str(out)] * (argv[0] != "frobnicate")
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_replay_of_a_recorded_torque(tmp_path):
    t = np.linspace(0, 0.05, 501)
    pd.DataFrame({"t": t, "tau2": -1e-10 * np.ones_like(t), "tau4": np.zeros_like(t)}).to_csv(tmp_path / "tq.csv")
    assert main(["simulate", "--torque", str(tmp_path / "tq.csv"), "--duration", "0.05", "--quiet",
                 "--out", str(tmp_path / "r.csv")]) == 0
    df = pd.read_csv(tmp_path / "r.csv")
    np.testing.assert_allclose(df.tau2, -1e-10)


def test_a_torque_file_in_milliseconds_is_warned_about(tmp_path, capsys):
    # t in ms (0..50 for 50 ms) covers any short simulation: the replay took a sliver of it, silently
    t = np.linspace(0, 50.0, 501)
    pd.DataFrame({"t": t, "tau2": -1e-10 * np.cos(t), "tau4": 0.0}).to_csv(tmp_path / "tq_ms.csv", index=False)
    pd.DataFrame({"t": t / 1e3, "tau2": -1e-10 * np.cos(t), "tau4": 0.0}).to_csv(tmp_path / "tq.csv", index=False)
    for name, warned in (("tq_ms.csv", True), ("tq.csv", False)):
        assert main(["simulate", "--torque", str(tmp_path / name), "--duration", "0.05", "--quiet",
                     "--out", str(tmp_path / "r.csv")]) == 0
        out = capsys.readouterr()
        assert ("divide it by 1e3" in out.out) == warned and out.err == ""


def test_reproduction_meets_the_paper_with_rls(tmp_path):
    table = reproduce(tmp_path, methods=("rls",), settings=ReproduceSettings(), figures=True)
    assert table.meets_paper.all(), table
    assert (table.max_abs_err_c_5_10 <= 1e-14).all() and (table.max_abs_err_k_5_10 <= 1e-13).all()
    saved = pd.read_csv(tmp_path / "reproduce.csv")
    assert list(saved.columns) == ["case", "method", "c_true", "k_true", "c_final", "k_final", "max_abs_err_c_5_10",
                                   "max_abs_err_k_5_10", "paper_err_c", "paper_err_k", "meets_paper"]
    assert (tmp_path / "case2_rls.png").stat().st_size > 10_000


def test_estimate_warns_when_the_model_does_not_explain_the_record(tmp_path, capsys):
    # the same record twice: as simulated (the fit's residuals are the noise: ratio ~1, no warning),
    # and with 30 dB of white noise added to its tau2 column (the model, driven by the noisy
    # torque, cannot explain the angles: a warning, the ratio in the sidecar)
    import json

    from estimators.calibration import MISFIT

    sim = tmp_path / "sim.csv"
    assert main(["simulate", "--case", "1", "--controller", "open-loop", "--input", "multisine", "--duration",
                 "0.3", "--snr-db", "40", "--seed", "2", "--quiet", "--out", str(sim)]) == 0
    df = pd.read_csv(sim)[["t", "theta2", "theta4", "tau2", "tau4"]]
    noisy = df.copy()
    rms = float(np.sqrt(np.mean(df.tau2 ** 2)))
    noisy["tau2"] += np.random.default_rng(0).normal(0.0, rms * 10 ** (-30 / 20), len(df))
    ratios = {}
    for name, frame in (("clean", df), ("noisy", noisy)):
        path = tmp_path / f"{name}.csv"
        frame.to_csv(path, index=False)
        capsys.readouterr()
        # (the hold given: the open loop's continuous torque is cubic; three holds' fits of the
        # noisy record, which none explains, tripled the time)
        assert main(["estimate", str(path), "--torque-hold", "cubic", "--out", str(tmp_path / f"{name}_est.csv")]) == 0
        out = capsys.readouterr().out
        ratios[name] = json.loads((tmp_path / f"{name}_est.json").read_text())["residual_over_noise_floor"]
        assert ("warning: the kelvin-voigt fit leaves residuals" in out) == (name == "noisy"), out
        if name == "clean":  # nor is it flagged by the whiteness check
            assert "not white noise" not in out, out
    assert max(abs(r - 1.0) for r in ratios["clean"]) < 0.2
    assert max(ratios["noisy"]) > MISFIT


def test_a_dead_angle_sensor_is_not_an_answer(tmp_path, capsys):
    # theta4 and tau4 all zero (a disconnected sensor): the output-error fit ends on both of its
    # bounds, whose curvature gave a "k = 1e-10 +- 7e-12" before: now exit 3, the reason, no file;
    # with theta4 frozen at its mean instead the calibration reads the constant as the sensor's
    # offset (its score test), and with it taken off nothing of the tissue is left: exit 3 too; with
    # the sensors' zero given (--sensor-offset none) the estimate says the channel has no noise
    sim = tmp_path / "sim.csv"
    assert main(["simulate", "--c", "3e-5", "--k", "8e-4", "--controller", "open-loop", "--input", "multisine",
                 "--duration", "0.3", "--snr-db", "40", "--seed", "3", "--quiet", "--out", str(sim)]) == 0
    df = pd.read_csv(sim)[["t", "theta2", "theta4", "tau2", "tau4"]]
    dead = df.assign(theta4=0.0, tau4=0.0)
    path = tmp_path / "dead.csv"
    dead.to_csv(path, index=False)
    capsys.readouterr()
    # (the hold given: the three holds' fits of a record no hold explains would triple the time)
    assert main(["estimate", str(path), "--torque-hold", "cubic", "--out", str(tmp_path / "est.csv")]) == 3
    err = capsys.readouterr().err
    assert "no parameter is identifiable" in err and "ends on its bound" in err and "dead sensor" in err, err
    assert not list(tmp_path.glob("est*"))
    frozen = df.assign(theta4=float(df.theta4.mean()))
    path = tmp_path / "frozen.csv"
    frozen.to_csv(path, index=False)
    assert main(["estimate", str(path), "--torque-hold", "cubic"]) == 3
    assert "dead sensor" in capsys.readouterr().err
    main(["estimate", str(path), "--torque-hold", "cubic", "--sensor-offset", "none"])
    out = capsys.readouterr().out
    assert "theta4 does not vary like a sensor's reading" in out, out


def test_a_force_limit_beyond_the_gripper_is_refused(tmp_path, capsys):
    # 1e300 N was accepted and the grip status reported a target jaw angle of 1e302 rad
    out = tmp_path / "sim.csv"
    assert main(["simulate", "--controller", "adaptive-grip", "--force-max", "1e300", "--out", str(out)]) == 2
    assert "beyond any force this gripper exerts" in capsys.readouterr().err
    assert not out.exists()
