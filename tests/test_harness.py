"""benchmarks.harness, .plan, .execute, .store, .cli and .grid: a tiny sweep, rerun, resume, a results
store that runs no code, Dask, and the CLI's errors."""

import json
import math
import pickle
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import estimators
from benchmarks import execute, harness, plan, store
from benchmarks.cli import bench_command
from benchmarks.grid import PROFILES, SCENARIOS, EstimatorSpec, Grid, load_grid, profile, random_tissues
from benchmarks.metrics import TIMING_COLUMNS
from estimators.base import RegressionEstimator, register
from microgrip.errors import InputError, SettingError


class BatchLeastSquares(RegressionEstimator):
    """A user's estimator (growing-window least squares), registered from outside the package."""

    def __init__(self, *, ridge: float = 0.0):
        self._settings = {"ridge": ridge}

    @property
    def joints(self):
        return "both"

    def reset(self, context):
        self._A = np.zeros((2, 2))
        self._b = np.zeros(2)
        self._w = np.array([1e-9, 1e-7])
        self._e = np.full(2, np.nan)

    def update(self, y, phi):
        y, phi = np.atleast_1d(y), np.atleast_2d(phi)
        self._e = y - phi @ self._w
        s = np.abs(phi).max(axis=0) + 1e-300  # column scaling: c and k columns differ by decades
        self._A += (phi / s).T @ (phi / s)
        self._b += (phi / s).T @ y
        if np.linalg.matrix_rank(self._A) == 2:
            self._w = np.linalg.solve(self._A + self._settings["ridge"] * np.eye(2), self._b) / s

    @property
    def estimate(self):
        return self._w.copy()

    @property
    def covariance(self):
        return np.full((2, 2), np.nan)

    @property
    def residual(self):
        return self._e.copy()


if "user-ls" not in estimators.available():
    register("user-ls")(BatchLeastSquares)

TINY = Grid(name="tiny", paper_cases=(1,), n_random=1, snr_db=(math.inf, 40.0), seeds=(0, 1), duration=0.2,
            scenarios=("exact-state", "angles-only", "open-loop", "tissue-switch"), estimators=("rls", "user-ls"))
TIMING = list(TIMING_COLUMNS)


def _text(path, drop=()):
    """A CSV as strings (byte-level comparison), without the timing columns."""
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    return df.drop(columns=[c for c in df.columns if any(d in c for d in drop)])


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "a"
    return harness.run_grid(TINY, out, jobs=1, progress=False)


def test_rows_columns_and_files(first_run):
    runs = first_run.runs
    assert (runs["error"].fillna("") == "").all(), runs["error"].unique()
    # one row per (sample, scenario, estimator, noise, seed); at inf dB only the first seed
    assert len(runs) == 2 * 4 * 2 * (1 + 2)
    assert set(runs.loc[runs.snr_db == math.inf, "seed"]) == {0}
    assert not runs.duplicated(["sample", "scenario", "estimator", "snr_db", "seed"]).any()
    for col in ("c_rel_err", "k_settle_5pct_s", "c_rmse", "k_bias", "crlb_c_std", "c_efficiency", "identifiable_c",
                "nees", "wall_time_s", "us_per_update"):
        assert col in runs.columns
    for f in ("runs.csv", "summary.csv", "summary.md", "error_vs_snr.png", "convergence.png", "manifest.json"):
        assert (first_run.out / f).stat().st_size > 0
    assert not list(first_run.out.glob(".*.tmp"))
    # the paper setting: exact states, no noise: RLS recovers paper case 1 (0.2 s of data: to 1e-6)
    ex = runs[(runs["sample"] == "paper-1") & (runs.scenario == "exact-state") & (runs.estimator == "rls")
              & (runs.snr_db == math.inf)].iloc[0]
    assert abs(ex.c_rel_err) < 1e-6 and abs(ex.k_rel_err) < 1e-6
    assert ex.identifiable_c and ex.identifiable_k
    # open-loop and angles-only are one recipe: computed once, the same numbers
    a = runs[runs.scenario == "angles-only"].drop(columns=["scenario"] + TIMING).reset_index(drop=True)
    b = runs[runs.scenario == "open-loop"].drop(columns=["scenario"] + TIMING).reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    # noise costs accuracy, and the bound grows with it
    ao = runs[(runs.scenario == "angles-only") & (runs.estimator == "rls") & (runs["sample"] == "paper-1")]
    assert (ao[ao.snr_db == 40.0].crlb_k_rel > ao[ao.snr_db == math.inf].crlb_k_rel.iloc[0]).all()
    # summary: one row per cell, seeds aggregated
    s = first_run.summary
    assert len(s) == 2 * 4 * 2 * 2
    assert set(s.loc[s.snr_db == 40.0, "n_runs"]) == {2} and set(s.loc[s.snr_db == math.inf, "n_runs"]) == {1}


def test_rerun_gives_identical_numbers(first_run, tmp_path):
    second = harness.run_grid(TINY, tmp_path / "b", jobs=2, progress=False)
    assert second.computed == first_run.computed and second.reused == 0
    pd.testing.assert_frame_equal(_text(first_run.out / "runs.csv", TIMING), _text(second.out / "runs.csv", TIMING))
    pd.testing.assert_frame_equal(_text(first_run.out / "summary.csv", ["us_per_update"]),
                                  _text(second.out / "summary.csv", ["us_per_update"]))


def test_resume_recomputes_only_missing_parts(first_run, tmp_path):
    out = tmp_path / "c"
    out.mkdir()
    (out / "parts").mkdir()
    parts = sorted((first_run.out / "parts").glob("*.json"))
    for p in parts[2:]:  # an interrupted run: all but two parts were written
        (out / "parts" / p.name).write_bytes(p.read_bytes())
    res = harness.run_grid(TINY, out, jobs=1, progress=False)
    assert res.computed == 2 and res.reused == len(parts) - 2
    # the reused rows are untouched, timing included; the recomputed ones match but for timing
    pd.testing.assert_frame_equal(_text(first_run.out / "runs.csv", TIMING), _text(out / "runs.csv", TIMING))
    again = harness.run_grid(TINY, out, jobs=1, progress=False)
    assert again.computed == 0 and again.jobs_run == 0
    pd.testing.assert_frame_equal(_text(out / "runs.csv"), _text(again.out / "runs.csv"))


def test_interrupted_run_leaves_parts_and_no_report(tmp_path, monkeypatch):
    out = tmp_path / "d"
    real = execute.run_job
    calls = []

    def flaky(job, done=frozenset()):
        if calls:
            raise KeyboardInterrupt
        calls.append(job.key)
        return real(job, done)

    monkeypatch.setattr(execute, "run_job", flaky)
    with pytest.raises(KeyboardInterrupt):
        harness.run_grid(TINY, out, jobs=1, progress=False)
    written = list((out / "parts").glob("*.json"))
    assert written and not (out / "runs.csv").exists()
    assert not list((out / "parts").glob(".*.tmp"))
    monkeypatch.setattr(execute, "run_job", real)
    res = harness.run_grid(TINY, out, jobs=1, progress=False)
    assert res.reused == len(written) and res.computed > 0


def test_dask_cluster_gives_the_local_numbers(first_run, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        res = harness.run_grid(TINY, tmp_path / "e", scheduler=cluster.scheduler_address, progress=False)
    assert res.computed == first_run.computed
    pd.testing.assert_frame_equal(_text(first_run.out / "runs.csv", TIMING), _text(res.out / "runs.csv", TIMING))


# -- the results store: data only, checked on load ------------------------------------------------
class _Planted:
    """Unpickling this creates ``marker``: a pickle that runs code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _planted_pickle(marker) -> bytes:
    return pickle.dumps({"seeds": (0,), "rows": [_Planted(marker)], "curve": None})


def _copy_parts(first_run, out) -> list[Path]:
    (out / "parts").mkdir(parents=True)
    for p in (first_run.out / "parts").glob("*.json"):
        shutil.copy(p, out / "parts" / p.name)
    return sorted((out / "parts").glob("*.json"))


def test_planted_pickle_is_never_unpickled(first_run, tmp_path):
    live = tmp_path / "proof"
    pickle.loads(_planted_pickle(live))  # the plant is live: unpickling it runs code
    assert live.exists()
    marker = tmp_path / "pwned"
    out = tmp_path / "shared"
    parts = _copy_parts(first_run, out)
    # a pickle named like an old part, with its JSON gone; another one in place of a JSON part
    parts[0].unlink()
    parts[0].with_suffix(".pkl").write_bytes(_planted_pickle(marker))
    parts[1].write_bytes(_planted_pickle(marker))
    res = harness.run_grid(TINY, out, jobs=1, progress=False)
    assert not marker.exists()
    assert res.computed == 2 and res.reused == len(parts) - 2
    assert len(res.notes) == 2
    assert any(f"parts/{parts[1].name}" in n and "not JSON" in n for n in res.notes)
    assert any("1 pickled part file(s)" in n for n in res.notes)
    assert json.loads(parts[0].read_text())["key"] == parts[0].stem  # recomputed as JSON
    pd.testing.assert_frame_equal(_text(first_run.out / "runs.csv", TIMING), _text(out / "runs.csv", TIMING))


def _truncated(path, others):
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    return "truncated or not JSON"


def _wrong_key(path, others):
    path.write_bytes(others[0].read_bytes())  # a valid part file, of another part
    return f"holds part '{others[0].stem}', not '{path.stem}'"


def _old_schema(path, others):
    doc = json.loads(path.read_text())
    path.write_text(json.dumps({**doc, "schema": store.SCHEMA_VERSION - 1}))
    return f"schema {store.SCHEMA_VERSION - 1}, this microgrip reads schema {store.SCHEMA_VERSION}"


def _foreign(path, others):
    path.write_text('{"hello": "world"}')
    return "not a microgrip part file"


def _bad_column(path, others):
    doc = json.loads(path.read_text())
    doc["rows"][0]["c_hat"] = "0.1; import os"
    path.write_text(json.dumps(doc))
    return "['c_hat'] must be numbers"


def _missing_column(path, others):
    doc = json.loads(path.read_text())
    del doc["rows"][0]["k_rel_err"]
    path.write_text(json.dumps(doc))
    return "misses column(s) ['k_rel_err']"


@pytest.mark.parametrize("damage", [_truncated, _wrong_key, _old_schema, _foreign, _bad_column, _missing_column])
def test_unusable_part_is_noted_once_and_recomputed(first_run, tmp_path, caplog, damage):
    out = tmp_path / "damaged"
    parts = _copy_parts(first_run, out)
    why = damage(parts[3], parts[4:])
    with caplog.at_level("WARNING", logger="benchmarks"):
        res = harness.run_grid(TINY, out, jobs=1, progress=False)
    assert res.computed == 1 and res.reused == len(parts) - 1
    assert len(res.notes) == 1 and [r.getMessage() for r in caplog.records] == res.notes
    note = res.notes[0]
    assert f"ignoring parts/{parts[3].name}: " in note and why in note and "\n" not in note
    assert json.loads((out / "manifest.json").read_text())["notes"] == res.notes
    pd.testing.assert_frame_equal(_text(first_run.out / "runs.csv", TIMING), _text(out / "runs.csv", TIMING))
    pd.testing.assert_frame_equal(_text(first_run.out / "summary.csv", ["us_per_update"]),
                                  _text(out / "summary.csv", ["us_per_update"]))
    # the recomputed file is good again: nothing to note on the next run
    assert harness.run_grid(TINY, out, jobs=1, progress=False).notes == []


def test_cli_prints_one_warning_line_per_unusable_part(first_run, tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli"
    parts = _copy_parts(first_run, out)
    parts[0].write_text("")
    monkeypatch.setattr("benchmarks.cli.profile", lambda name: TINY)
    assert harness.bench_command(["--out", str(out), "--jobs", "1", "--quiet"]) == 0
    warnings = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("microgrip bench: warning:")]
    assert len(warnings) == 1 and f"parts/{parts[0].name}" in warnings[0]


def test_part_round_trip_is_exact():
    part = plan.Part("k" * 20, SCENARIOS[0], 40.0, (3, 1), EstimatorSpec("rls"), object, True)
    cols = execute.row_columns((0.05,))
    full = {c: 0.1 + i / 7 for i, c in enumerate(cols)}
    full.update(error="", grip="ok: holds", n_updates=np.int64(981), identifiable_c=np.bool_(True),
                identifiable_k=False, c_hat=math.nan, k_hat=math.inf, c_bias=-math.inf, dt_s=np.float64(5e-4))
    rows = [full, {"dt_s": 1e-300, "error": "ValueError: bad", "grip": ""}]
    curve = pd.DataFrame({"t": [0.0, 0.1], "c_rel_err": [math.nan, 1 / 3], "k_rel_err": [math.inf, -2e-17]})
    text = store.encode_part(part.key, {"seeds": part.seeds, "rows": rows, "curve": curve})
    back = store.decode_part(text, part, cols)
    assert back["seeds"] == (3, 1)
    assert [list(r) for r in back["rows"]] == [list(r) for r in rows]  # column order kept
    assert back["rows"][0]["n_updates"] == 981 and type(back["rows"][0]["n_updates"]) is int
    assert back["rows"][0]["identifiable_c"] is True and math.isnan(back["rows"][0]["c_hat"])
    assert all(back["rows"][0][c] == v for c, v in full.items() if c != "c_hat")
    pd.testing.assert_frame_equal(back["curve"], curve)
    with pytest.raises(InputError, match="seeds"):
        store.decode_part(text, replace(part, seeds=(1, 3)), cols)
    with pytest.raises(InputError, match="unknown column"):
        store.decode_part(text, part, [c for c in cols if c != "c_hat"])
    with pytest.raises(InputError, match="keeps none"):
        store.decode_part(text, replace(part, curve=False), cols)


def test_no_file_is_ever_unpickled():
    """No module of the tool reads a file with pickle (joblib pickles in memory only; the installed
    conformance checks round-trip estimators through ``pickle.loads(pickle.dumps(...))`` in memory)."""
    root = Path(__file__).resolve().parents[1]
    banned = ("pickle.load(", "read_pickle", "joblib.load", "allow_pickle=True", "import dill",
              "import cloudpickle", "Unpickler")
    for pkg in ("microgrip", "estimators", "benchmarks"):
        for f in (root / pkg).rglob("*.py"):
            text = f.read_text()
            assert not [b for b in banned if b in text], f


def test_registered_estimators_join_by_default():
    specs = plan.resolve_estimators(replace(TINY, estimators=None))
    labels = [s.label for s, _ in specs]
    assert "user-ls" in labels and "rls" in labels and "rls-0.9995" in labels
    assert set(estimators.available()) <= {s.name for s, _ in specs}


def _tiny_toml(tmp_path, extra=""):
    f = tmp_path / "tiny.toml"
    f.write_text(f"""
[grid]
duration_s = 0.2
snr_db = [inf, 40.0]
seeds = [0]
paper_cases = [1]
n_random = 0
scenarios = ["exact-state", "liver-mismatch"]
estimators = ["rls", "rls-fast"]

[[sample]]
name = "liver"
c = 1e-5
k = 1e-3

[[scenario]]
name = "liver-mismatch"
measurement = "exact-state"
mismatch = {{ I2 = 1.05 }}

[[estimator]]
name = "rls"
label = "rls-fast"
settings = {{ lam = 0.95 }}
{extra}""")
    return f


def test_cli_runs_a_grid_file(tmp_path, capsys):
    out = tmp_path / "out"
    assert bench_command(["--profile", "quick", "--grid", str(_tiny_toml(tmp_path)), "--out", str(out),
                                  "--jobs", "1", "--quiet"]) == 0
    runs = pd.read_csv(out / "runs.csv")
    assert set(runs["sample"]) == {"paper-1", "liver", "viscous"}  # the quick profile holds the viscous sample
    assert set(runs["scenario"]) == {"exact-state", "liver-mismatch"}
    assert set(runs["estimator"]) == {"rls", "rls-fast"}
    assert "runs" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--profile", "huge"], "unknown profile 'huge'"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--grid", "missing.toml"], "no such grid file"),
    ([], None),  # --out missing: argparse's message
])
def test_cli_bad_arguments_exit_2_with_one_line_and_no_output(tmp_path, capsys, argv, message):
    out = tmp_path / "never"
    args = argv if argv == [] else [*argv, "--out", str(out)]
    assert bench_command(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("microgrip bench: error:") and "\n" not in err
    if message:
        assert message in err
    assert not out.exists()


@pytest.mark.parametrize("extra, message", [
    ('[[estimator]]\nname = "nope"\n', "unknown estimator"),
    ('[[estimator]]\nname = "rls"\nlabel = "bad-lam"\nsettings = { lam = 2.0 }\n', "lam"),
    ('[grid]\nbogus = 1\n', None),  # a second [grid] table: invalid TOML
    ('[[scenario]]\nname = "x"\nmeasurement = "telepathy"\n', "measurement must be one of"),
])
def test_cli_bad_grid_files(tmp_path, capsys, extra, message):
    f = _tiny_toml(tmp_path, extra)
    if "bad-lam" in extra:
        f.write_text(f.read_text().replace('estimators = ["rls", "rls-fast"]', 'estimators = ["rls", "bad-lam"]'))
    if "nope" in extra:
        f.write_text(f.read_text().replace('estimators = ["rls", "rls-fast"]', 'estimators = ["nope"]'))
    out = tmp_path / "never"
    assert bench_command(["--grid", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("microgrip bench: error:") and "\n" not in err
    if message:
        assert message in err
    assert not out.exists()


def test_cli_scheduler_without_dask(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails as if not installed
    out = tmp_path / "never"
    assert bench_command(["--scheduler", "tcp://127.0.0.1:1", "--out", str(out)]) == 2
    assert "pip install microgrip[cluster]" in capsys.readouterr().err
    assert not out.exists()


def test_grid_file_errors_name_the_problem(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text("[grid]\nsnr_db = 40\n")
    with pytest.raises(SettingError, match="snr_db must be a list"):
        load_grid(f, profile("quick"))
    f.write_text("[grid]\nscenarios = ['nope']\n")
    with pytest.raises(SettingError, match="unknown scenario 'nope'"):
        load_grid(f, profile("quick"))
    f.write_text("[[sample]]\nname = 'x'\nc = -1.0\nk = 1.0\n")
    with pytest.raises(SettingError, match=r"g.toml: SampleSpec.c must be > 0 N s/m, got -1.0"):
        load_grid(f, profile("quick"))
    f.write_text("[grid]\nseeds = [0, true]\n")
    with pytest.raises(SettingError, match="seeds must be an integer, got True"):
        load_grid(f, profile("quick"))
    f.write_text("[grid\n")
    with pytest.raises(InputError, match="not valid TOML"):
        load_grid(f, profile("quick"))
    with pytest.raises(InputError, match="no such grid file"):
        load_grid(tmp_path / "missing.toml", profile("quick"))
    with pytest.raises(InputError, match="cannot read"):
        load_grid(tmp_path, profile("quick"))  # a folder


def test_profiles_cover_the_issue():
    names = {s.name for s in SCENARIOS}
    assert {"exact-state", "angles-only", "tissue-switch", "model-mismatch", "closed-loop", "open-loop"} <= names
    quick, full, paper = PROFILES["quick"], PROFILES["full"], PROFILES["paper"]
    assert len(quick.selected_scenarios()) == len(SCENARIOS) and len(quick.snr_db) >= 2
    assert len(full.samples()) >= 100 and len(full.seeds) >= 10
    assert set(full.snr_db) == {math.inf, 60.0, 40.0, 30.0, 20.0}
    assert {"digital-grip"} <= names and "viscous" in {s.name for s in full.samples()}
    assert paper.duration == 10.0 and [s.name for s in paper.samples()] == ["paper-1", "paper-2", "paper-3"]
    with pytest.raises(SettingError, match="unknown profile"):
        profile("nope")


def test_random_tissues_are_seeded_log_uniform_and_prefix_stable():
    a = random_tissues(50, 7)
    assert random_tissues(5, 7) == a[:5]
    c = np.array([s.c for s in a])
    k = np.array([s.k for s in a])
    assert ((c >= 1e-10) & (c <= 1e-2)).all() and ((k >= 1e-6) & (k <= 1e-2)).all()
    assert np.log10(c).std() > 1.5  # spread over decades, not clustered
    assert random_tissues(5, 8) != a[:5]


def test_estimator_spec_validation():
    with pytest.raises(SettingError, match="decimate must be >= 1, got 0"):
        EstimatorSpec("rls", decimate=0)
    with pytest.raises(SettingError, match="max_seeds"):
        EstimatorSpec("rls", max_seeds=0)
    with pytest.raises(SettingError, match="decimate must be an integer"):
        EstimatorSpec("rls", decimate=True)
    with pytest.raises(SettingError, match=r"switch_at \(a fraction of the run\) must be < 1"):
        Grid(switch_at=1.0)
    with pytest.raises(SettingError, match="Excitation.f_max must be >= 10.0 Hz"):
        Grid(excitation=replace(Grid().excitation, f_min=10.0, f_max=5.0))
    assert EstimatorSpec("rls", settings=(("lam", 0.9),)).kwargs == {"lam": 0.9}
