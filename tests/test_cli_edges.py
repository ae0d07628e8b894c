"""Bad input at the command line: one line on stderr, exit 2 (3 for a failed estimation or solver),
no output left behind, inputs untouched. One test per defect family, parametrised over the cases of
``benchmarks/probe_cli.py`` (the probe that found them), and direct tests of the one place where
each kind of check now lives."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from benchmarks import probe_cli
from microgrip.cli import main
from microgrip.errors import InputError, SettingError

IN_PROCESS = [c for c in probe_cli.CASES if not c.subprocess]


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return probe_cli.make_workspace(tmp_path_factory.mktemp("probe") / "template")


@pytest.fixture
def ws(template, tmp_path):
    return probe_cli.clone_workspace(template, tmp_path / "ws")


def _cases(*families):
    cases = [c for c in IN_PROCESS if c.family in families]
    assert cases, families
    return pytest.mark.parametrize("case", cases, ids=[c.name for c in cases])


def _holds(case, ws):
    res = probe_cli.run_case(case, ws)
    assert probe_cli.problems(res) == [], (res.code, res.stderr[-2000:])
    return res


# ---------------------------------------------------------------------------------- the families
@_cases("out-path")
def test_outputs_that_cannot_be_written_are_refused_before_any_work(case, ws):
    """--out: a folder, under a file, in a missing folder, a FIFO, an input under any spelling or link."""
    _holds(case, ws)


@_cases("write-time")
def test_write_time_os_errors_are_one_line_and_leave_nothing(case, ws):
    """EACCES / EROFS when writing (what root meets on a read-only file system)."""
    _holds(case, ws)


@_cases("reproduce-methods")
def test_reproduce_methods_are_checked_before_any_work(case, ws):
    res = _holds(case, ws)
    assert not (ws / "rp").exists() and res.stdout == ""


@_cases("plausibility", "solver")
def test_absurd_but_finite_values_get_a_limit_or_a_solver_error(case, ws):
    """Tissue's limits wherever a tissue enters (CLI, gripper TOML, grid TOML); SolverError otherwise."""
    res = _holds(case, ws)
    assert res.code == (3 if case.family == "solver" and "c2" in case.name else 2)


@_cases("toml")
def test_toml_of_the_wrong_shape(case, ws):
    """simulate --gripper, estimate --gripper, bench --grid."""
    _holds(case, ws)


@_cases("numbers", "sampling")
def test_numbers_and_sampling_simulate_refuses_what_estimate_would(case, ws):
    _holds(case, ws)


@_cases("settings")
def test_estimator_settings_given_as_text(case, ws):
    _holds(case, ws)


@_cases("files")
def test_input_files_and_their_messages(case, ws):
    """Folders are not 'no such file'; mixed delimiters say what was seen; no FIFO is read."""
    _holds(case, ws)


@_cases("argv")
def test_the_command_line_itself(case, ws):
    _holds(case, ws)


@_cases("quiet-success")
def test_success_is_quiet(case, ws):
    """Exit 0: the output exists and stderr is empty (no warning, no progress bar off a terminal)."""
    _holds(case, ws)


@pytest.mark.parametrize("case", [c for c in probe_cli.CASES if c.subprocess][:4],
                         ids=lambda c: c.name)
def test_through_the_installed_entry_point(case, ws):
    _holds(case, ws)


# ---------------------------------------------------------------------------------- direct checks
class _Reached(Exception):
    """Raised in place of the calibration: everything before it (the boundary) was accepted."""


@pytest.fixture
def reach_calibration(monkeypatch):
    """estimate up to the calibration only: what it was given, as the boundary read it."""
    import estimators.calibration

    seen = {}

    def stop(record, gripper=None, **kwargs):
        seen["record"] = record
        raise _Reached

    monkeypatch.setattr(estimators.calibration, "calibrate", stop)
    return seen


def test_set_joints_2_is_converted_by_the_annotated_type(ws, reach_calibration, monkeypatch):
    import estimators

    assert estimators.convert_settings("rls", {"joints": "2", "lam": "0.995"}) == {"joints": "2", "lam": 0.995}
    assert estimators.create("rls", joints="2").settings["joints"] == "2"
    monkeypatch.chdir(ws)
    with pytest.raises(_Reached):
        main(["estimate", "rec.csv", "--method", "rls", "--set", "joints=2", "--torque-hold", "zoh"])


@pytest.mark.parametrize("name", ["semi.csv", "tab.csv"])
def test_semicolon_and_tab_records_just_work(ws, reach_calibration, name, monkeypatch):
    from microgrip.records import read_record

    monkeypatch.chdir(ws)
    with pytest.raises(_Reached):
        main(["estimate", name, "--method", "rls", "--torque-hold", "zoh"])
    got, ref = reach_calibration["record"], read_record(ws / "rec.csv")
    np.testing.assert_array_equal(got.t, ref.t)
    np.testing.assert_array_equal(got.theta, ref.theta)
    np.testing.assert_array_equal(got.tau, ref.tau)


def test_a_space_separated_or_utf16_record_just_works(ws):
    from microgrip.records import read_record

    ref = read_record(ws / "rec.csv")
    df = ref.to_frame(truth=False)
    (ws / "space.csv").write_text(df.to_csv(sep=" ", index=False, float_format="%.17g"))
    (ws / "utf16.csv").write_bytes(df.to_csv(sep="\t", index=False, float_format="%.17g").encode("utf-16"))
    for name in ("space.csv", "utf16.csv"):
        np.testing.assert_array_equal(read_record(ws / name).theta, ref.theta)


def test_mixed_delimiters_say_what_was_seen(ws):
    from microgrip.records import read_record

    with pytest.raises(InputError, match=r"mixes delimiters \(1 x ',' \(comma\), 3 x '\|' \(bar\)\)"):
        read_record(ws / "pipe_mixed.csv")
    with pytest.raises(InputError, match=r"holds '\|' \(bar\) while the header is separated by ','"):
        read_record(ws / "pipe_rows.csv")


def test_estimate_writes_both_outputs_or_neither(tmp_path, monkeypatch):
    """The CSV and its JSON sidecar: a failure renaming the second takes the first away again."""
    from microgrip import records

    real = os.replace
    calls = []

    def second_fails(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(records.os, "replace", second_fails)
    table = pd.DataFrame({"t": [0.0, 1.0], "c": [1.0, 2.0]})
    with pytest.raises(SettingError, match="No space left on device"):
        records.write_all([(table, tmp_path / "e.csv"), ({"a": 1}, tmp_path / "e.json")], what="--out")
    assert sorted(os.listdir(tmp_path)) == []


@pytest.mark.parametrize("staged", [False, True], ids=["write_all", "staged_folder"])
def test_ctrl_c_between_two_renames_takes_the_first_output_away(tmp_path, monkeypatch, staged):
    """Both outputs or neither, also when the interruption falls between the two renames."""
    from microgrip import records

    real = os.replace
    calls = []

    def interrupted(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(records.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        if staged:
            with records.staged_folder(tmp_path / "out") as stage:
                (stage / "a.csv").write_text("1\n")
                (stage / "b.csv").write_text("2\n")
        else:
            records.write_all([(pd.DataFrame({"t": [0.0]}), tmp_path / "e.csv"), ({"a": 1}, tmp_path / "e.json")])
    assert len(calls) == 2
    assert os.listdir(tmp_path) == []

def test_two_outputs_with_one_name_are_refused(tmp_path):
    from microgrip.records import write_all

    with pytest.raises(SettingError, match="written twice"):
        write_all([(pd.DataFrame({"a": [1]}), tmp_path / "x.csv"), ({}, tmp_path / "./x.csv")])
    assert os.listdir(tmp_path) == []


def test_staged_folder_publishes_only_on_success(tmp_path):
    from microgrip.records import staged_folder

    out = tmp_path / "a" / "b"
    with pytest.raises(RuntimeError), staged_folder(out) as stage:
        (stage / "x.csv").write_text("1\n")
        raise RuntimeError("the work failed")
    assert os.listdir(tmp_path) == []
    with staged_folder(out) as stage:
        (stage / "x.csv").write_text("1\n")
    assert os.listdir(out) == ["x.csv"] and sorted(os.listdir(out.parent)) == ["b"]
    (out / "keep.txt").write_text("mine\n")
    with staged_folder(out) as stage:
        (stage / "x.csv").write_text("2\n")
    assert sorted(os.listdir(out)) == ["keep.txt", "x.csv"] and (out / "x.csv").read_text() == "2\n"


def test_sigterm_during_a_write_removes_the_temporary_file(tmp_path, monkeypatch, capsys):
    from microgrip import records

    def killed(src, dst):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM should have interrupted the rename")

    monkeypatch.setattr(records.os, "replace", killed)
    out = tmp_path / "sim.csv"
    before = signal.getsignal(signal.SIGTERM)
    assert main(["simulate", "--duration", "0.01", "--quiet", "--out", str(out)]) == 143
    assert capsys.readouterr().err.strip() == "microgrip: terminated; no output written"
    assert os.listdir(tmp_path) == []
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def test_a_closed_stdout_pipe_is_not_a_traceback(tmp_path):
    """microgrip simulate ... | head -0: the output is written, then exit 141 (SIGPIPE's) with no traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader has gone before anything is printed
    out = tmp_path / "sim.csv"
    try:
        proc = subprocess.run([sys.executable, "-m", "microgrip.cli", "simulate", "--duration", "0.01", "--quiet",
                               "--out", str(out)], stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=300,
                              cwd=Path(__file__).resolve().parents[1])
    finally:
        os.close(write_end)
    assert proc.returncode == 141, proc.stderr
    assert proc.stderr == ""
    assert out.is_file() and out.stat().st_size > 0

@pytest.mark.filterwarnings("ignore")  # scipy's ODEintWarning: the library call, outside the CLI
def test_solver_failures_are_solver_errors():
    from microgrip.controller import OpenLoop
    from microgrip.errors import SolverError
    from microgrip.params import GripperParams, Tissue
    from microgrip.signals import Step
    from microgrip.simulate import simulate

    g = GripperParams(c2=1e300)
    with pytest.raises(SolverError, match="LSODA failed.*check the tissue"):
        simulate(Tissue(1e-5, 1e-3), OpenLoop(Step(1e-10)), gripper=g, duration=0.01)


def test_messages_never_show_numpy_reprs():
    from microgrip.errors import MicrogripError

    msg = str(MicrogripError(f"x = {np.float64(1.5)!r}, n = {np.int64(3)!r}, ok = {np.bool_(True)!r}\nmore"))
    assert msg == "x = 1.5, n = 3, ok = True more"


_WARNING_WORKERS = textwrap.dedent("""
    import sys, warnings
    import numpy as np
    import microgrip.simulate as sim
    from microgrip.cli import main

    def noisy(_):
        import warnings
        from numba.core.errors import NumbaPerformanceWarning
        from pandas.errors import PerformanceWarning
        from scipy.integrate import IntegrationWarning
        for cls in (UserWarning, RuntimeWarning, NumbaPerformanceWarning, PerformanceWarning, IntegrationWarning):
            warnings.warn("a library's warning", cls)
        np.log(np.zeros(1))  # a numpy RuntimeWarning
        return 0

    real = sim.simulate

    def simulate(*args, **kwargs):
        from joblib import Parallel, delayed
        Parallel(n_jobs=2)(delayed(noisy)(i) for i in range(4))  # worker processes
        noisy(0)  # and this one
        return real(*args, **kwargs)

    sim.simulate = simulate
    sys.exit(main(sys.argv[1:]))
""")


def test_library_warnings_do_not_reach_stderr_also_from_worker_processes(tmp_path):
    out = tmp_path / "sim.csv"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    proc = subprocess.run([sys.executable, "-c", _WARNING_WORKERS, "simulate", "--duration", "0.01",
                           "--out", str(out)], capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "" and out.stat().st_size > 0


def test_sampling_and_magnitude_checks_live_in_records():
    """What simulate refuses is what the record boundary refuses (the same functions)."""
    from microgrip.params import GripperParams
    from microgrip.records import MIN_SAMPLES, check_sampling, min_rate

    g = GripperParams()
    with pytest.raises(InputError, match="at least 10"):
        check_sampling(MIN_SAMPLES - 1, 1e4, g, where="x")
    with pytest.raises(SettingError, match="raise --rate"):
        check_sampling(1000, 0.99 * min_rate(g), g, where="x", error=SettingError, fix_rate=": raise --rate")
    check_sampling(MIN_SAMPLES, min_rate(g), g, where="x")


def test_device_outputs_are_never_replaced(tmp_path):
    from microgrip.records import check_output

    with pytest.raises(SettingError, match="not a regular file"):
        check_output("/dev/null")
    assert Path("/dev/null").is_char_device()


def test_outputs_get_the_umask_mode_not_the_temporary_files_0600(tmp_path):
    from microgrip.records import write_csv

    mask = os.umask(0o022)
    try:
        out = write_csv(pd.DataFrame({"a": [1.0]}), tmp_path / "o.csv")
        assert out.stat().st_mode & 0o777 == 0o644
        out.chmod(0o640)
        write_csv(pd.DataFrame({"a": [2.0]}), out)  # a replaced file keeps its mode
        assert out.stat().st_mode & 0o777 == 0o640
    finally:
        os.umask(mask)
