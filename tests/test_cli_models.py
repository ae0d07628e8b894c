"""microgrip simulate: tissue models (--model/--param, TOML [tissue] model), holds (--hold)."""

import numpy as np
import pandas as pd
import pytest

from microgrip.cli import main


def _run(tmp_path, *argv, name="out.csv"):
    out = tmp_path / name
    code = main(["simulate", *argv, "--duration", "0.03", "--quiet", "--out", str(out)])
    return code, out


def test_model_and_params_give_the_models_truth_columns(tmp_path, capsys):
    code, out = _run(tmp_path, "--model", "hunt-crossley", "--param", "k=0.2", "--param", "b=50", "--param", "n=1.5")
    assert code == 0
    df = pd.read_csv(out)
    assert {"k_true", "b_true", "n_true", "force_true"} <= set(df.columns) and "c_true" not in df.columns
    assert df.b_true.iloc[0] == 50 and df.n_true.iloc[-1] == 1.5
    assert (df.force_true <= 0).all()
    assert "hunt-crossley tissue (k = 0.2" in capsys.readouterr().out
    toml = tmp_path / "z.toml"
    toml.write_text('[tissue]\nmodel = "zener"\nk_e = 2.5e-3\nk_m = 5e-3\nc_m = 1.7e-5\n')
    code, out = _run(tmp_path, "--gripper", str(toml), name="z.csv")
    assert code == 0
    df = pd.read_csv(out)
    assert {"k_e_true", "k_m_true", "c_m_true", "F_m_true"} <= set(df.columns) and df.k_m_true.iloc[0] == 5e-3
    code, out = _run(tmp_path, "--param", "c=3e-5", "--param", "k=8e-4", name="kv.csv")  # kelvin-voigt by default
    assert code == 0 and pd.read_csv(out).c_true.iloc[0] == 3e-5


@pytest.mark.parametrize("argv,needle", [
    (["--model", "hunt-crossley", "--param", "k=0.2", "--param", "b=50"], "needs --param n=VALUE"),
    (["--model", "zener", "--param", "k_e=1e-3", "--param", "k_m=2e-3", "--param", "c_m=1e-5", "--param", "c=1"],
     "no such parameter"),
    (["--model", "zener", "--param", "k_e=0", "--param", "k_m=2e-3", "--param", "c_m=1e-5"], "k_e must be > 0"),
    (["--model", "zener", "--param", "k_e=-1e-3", "--param", "k_m=2e-3", "--param", "c_m=1e-5"], "k_e must be > 0"),
    (["--model", "zener", "--param", "k_e=soft", "--param", "k_m=2e-3", "--param", "c_m=1e-5"], "k_e must be a number"),
    (["--model", "hunt-crossley", "--param", "k=1", "--param", "b=2", "--param", "n=3"], "n must be <= 2.5"),
    (["--model", "hunt-crossley", "--param", "k=1", "--param", "k=2"], "given twice"),
    (["--model", "hunt-crossley", "--c", "1e-5", "--k", "1e-3"], "not both"),
    (["--model", "hertz"], "invalid choice"),
    (["--param", "k"], "NAME=VALUE"),
    (["--hold", "cubic"], "--hold zoh"),
    (["--controller", "open-loop", "--hold", "zoh"], "--hold applies"),
])
def test_bad_model_or_hold_one_line_exit_2_no_output(tmp_path, capsys, argv, needle):
    code, out = _run(tmp_path, *argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_toml_tissue_model_errors_are_one_line(tmp_path, capsys):
    toml = tmp_path / "bad.toml"
    for text, needle in (('[tissue]\nmodel = "zener"\nk_e = 1e-3\nk_m = 2e-3\n', "lacks c_m"),
                         ('[tissue]\nmodel = "zener"\nc = 1e-3\n', "unknown key(s) c"),
                         ('[tissue]\nmodel = "maxwell"\n', "tissue model must be one of")):
        toml.write_text(text)
        code, out = _run(tmp_path, "--gripper", str(toml))
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and needle in err, err


def test_digital_safe_grip_and_its_zoh_replay_end_to_end(tmp_path):
    code, digital = _run(tmp_path, "--controller", "safe-grip", "--hold", "zoh", "--snr-db", "30", name="d.csv")
    assert code == 0
    code, clean = _run(tmp_path, "--controller", "safe-grip", "--hold", "zoh", name="c.csv")
    d, c = pd.read_csv(digital), pd.read_csv(clean)
    assert not np.allclose(d.tau2, c.tau2, rtol=1e-3, atol=0)  # the sensor noise went through the loop
    d[["t", "tau2", "tau4"]].to_csv(tmp_path / "tq.csv", index=False)
    code, replay = _run(tmp_path, "--torque", str(tmp_path / "tq.csv"), "--hold", "zoh", name="r.csv")
    assert code == 0
    r = pd.read_csv(replay)
    np.testing.assert_array_equal(r.tau2, d.tau2)
    for col in ("theta2_true", "theta4_true"):
        assert np.max(np.abs(r[col] - d[col])) <= 1e-6 * np.max(np.abs(d[col]))


@pytest.mark.parametrize("argv,needle", [
    (["--model", "zener", "--method", "rls"], "rls estimates Kelvin-Voigt c, k only"),
    (["--model", "zener", "--set", "model=hunt-crossley"], "given twice"),
])
def test_estimate_model_refusals_come_before_any_work(tmp_path, capsys, argv, needle):
    missing = tmp_path / "never-read.csv"  # the refusal is about the settings: the record is not opened
    out = tmp_path / "est.csv"
    assert main(["estimate", str(missing), *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1 and not out.exists()


def test_identifiability_verdict_is_the_records_not_the_methods(tmp_path, capsys):
    # hc-rls's b on this record is ~30x low (its linearisation; the audit puts that into its +-):
    # the bound relative to *its* b would call b unidentifiable (~330 %), relative to the record's
    # own fit (the calibration's, where the bound is evaluated) it is ~10 %: b is identifiable
    sim = tmp_path / "hc.csv"
    assert main(["simulate", "--model", "hunt-crossley", "--param", "k=0.2", "--param", "b=50", "--param", "n=1.5",
                 "--duration", "1", "--snr-db", "40", "--quiet", "--out", str(sim)]) == 0
    capsys.readouterr()
    est = tmp_path / "est.csv"
    assert main(["estimate", str(sim), "--model", "hunt-crossley", "--method", "hc-rls", "--out", str(est)]) == 0
    out = capsys.readouterr().out
    import json

    side = json.loads(est.with_suffix(".json").read_text())
    assert side["estimate"]["b"] < 0.2 * 50            # the method's biased b ...
    assert side["identifiable"]["b"]                   # ... does not make the record's b unidentifiable
    assert "b not identifiable" not in out
    assert side["crlb"]["b"] / 50 < 0.25
