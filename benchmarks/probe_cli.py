"""Probe the command line with bad input: every case must end in one line on stderr and exit 2 (or 3
for an estimation or solver failure), with no output left behind and every input untouched.

Run it from the repository (or anywhere the package is importable)::

    python benchmarks/probe_cli.py                 # all cases, a table, probe_cli.csv
    python benchmarks/probe_cli.py --only toml     # the cases whose name or family contains "toml"
    python benchmarks/probe_cli.py --csv out.csv --no-subprocess

Each case runs :func:`microgrip.cli.main` in this process (stdout and stderr captured at the file
descriptors, so output of compiled code and worker processes counts too); the cases marked
``subprocess`` run through the installed ``microgrip`` entry point. The checks, for every case:

* the exit code is one of the expected ones ({2, 3} for bad input; {0} for the few cases that must
  just work, whose stderr must then be empty: no warning, no progress bar);
* stderr is exactly one line (none for exit 0), without ``Traceback``, numpy reprs
  (``np.float64(``, ``array(``), and with the case's expected words (and without its forbidden ones);
* no file or folder appeared in the work folder (no output, no temporary file) except a passing
  case's declared outputs, and every file that was there is byte-identical afterwards.

The case table (:data:`CASES`) is also what ``tests/test_cli_edges.py`` runs, one test per family.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import hashlib
import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Case", "CASES", "Result", "make_workspace", "clone_workspace", "run_case", "problems", "families",
           "main"]

BAD = frozenset({2, 3})
_NUMPY_REPR = re.compile(r"\bnp\.\w+\(|\barray\(|\bdtype=")


@dataclass(frozen=True)
class Case:
    """One probe: ``argv`` (``{ws}`` is replaced by the work folder's path; the command runs in it)."""

    name: str
    family: str
    argv: tuple[str, ...]
    expect: frozenset[int] = BAD
    needle: tuple[str, ...] = ()  # words the message must contain (case-insensitive)
    forbid: tuple[str, ...] = ()  # words it must not contain
    outputs: tuple[str, ...] = ()  # files a passing (exit 0) case may create
    subprocess: bool = False
    fault: str | None = None  # "mkstemp-eacces" | "replace-erofs": an OSError injected at write time
    timeout: float = 300.0


@dataclass
class Result:
    case: Case
    code: int
    stdout: str
    stderr: str
    created: list[str] = field(default_factory=list)
    changed: list[str] = field(default_factory=list)
    produced: list[str] = field(default_factory=list)  # declared outputs that exist, non-empty
    seconds: float = 0.0

    @property
    def message(self) -> str:
        return self.stderr.strip()


# ------------------------------------------------------------------------------------ the work folder
def _toml(ws: Path, name: str, text: bytes | str) -> None:
    (ws / name).write_bytes(text if isinstance(text, bytes) else text.encode())


def make_workspace(ws: Path) -> Path:
    """Create the probe's input files in ``ws`` (a fresh folder): a short simulated record in
    several spellings, torque files, gripper and grid TOML files, a folder, a FIFO, links."""
    import numpy as np

    from microgrip.controller import OpenLoop
    from microgrip.params import Tissue
    from microgrip.signals import Multisine
    from microgrip.simulate import simulate

    ws.mkdir(parents=True, exist_ok=True)
    df = simulate(Tissue(3e-5, 8e-4), OpenLoop(tau2=Multisine(5e-11, 2.0, 200.0, 8, offset=-1e-10)),
                  duration=0.05)
    rec = df[["t", "theta2", "theta4", "tau2", "tau4"]]
    df.to_csv(ws / "rec.csv", index=False)
    rec.to_csv(ws / "semi.csv", sep=";", index=False)
    rec.to_csv(ws / "tab.csv", sep="\t", index=False)
    text = rec.to_csv(index=False)
    lines = text.splitlines()
    (ws / "pipe_mixed.csv").write_text(lines[0].replace(",", "|", 3) + "\n" + "\n".join(lines[1:]) + "\n")
    (ws / "pipe_rows.csv").write_text(lines[0] + "\n" + "\n".join(ln.replace(",", "|") for ln in lines[1:]) + "\n")
    (ws / "nan.csv").write_text(text.replace(lines[50], ",".join(["nan"] + lines[50].split(",")[1:])))
    rec.iloc[::-1].to_csv(ws / "unsorted.csv", index=False)
    rec.iloc[[*range(100), 99, *range(100, len(rec))]].to_csv(ws / "dup_rows.csv", index=False)
    rec.drop(index=range(200, 205)).to_csv(ws / "gap.csv", index=False)
    rec.assign(t=rec.t * 1000).to_csv(ws / "ms.csv", index=False)
    rec.assign(theta2=np.degrees(rec.theta2) * 1e3).to_csv(ws / "degrees.csv", index=False)
    rec.assign(tau2=rec.tau2 * 1e10).to_csv(ws / "big_torque.csv", index=False)
    rec.iloc[:5].to_csv(ws / "five.csv", index=False)
    rec.iloc[:10].to_csv(ws / "ten.csv", index=False)
    rec.rename(columns={"theta2": "Theta2 "}).to_csv(ws / "renamed.csv", index=False)
    (ws / "dup_col.csv").write_text(lines[0] + ",t\n" + "\n".join(ln + ",0" for ln in lines[1:]) + "\n")
    rec.to_csv(ws / "decimal_comma.csv", sep=";", decimal=",", index=False)
    (ws / "extra_field.csv").write_text("\n".join(ln + (",9" if i == 7 else "") for i, ln in enumerate(lines)) + "\n")
    (ws / "quote.csv").write_text(text.replace(lines[3], '"' + lines[3]))
    (ws / "header_only.csv").write_text(lines[0] + "\n")
    (ws / "empty.csv").write_text("")
    (ws / "comments.csv").write_text("# nothing but a comment\n\n# and another\n")
    (ws / "binary.csv").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)))
    (ws / "latin1.csv").write_bytes(("# mesur\xe9 au labo\n" + text).encode("latin-1"))
    (ws / "utf16_nobom.csv").write_bytes(text.encode("utf-16-le"))
    (ws / "many_cols.csv").write_text(",".join(f"c{i}" for i in range(3000)) + "\n" + ",".join("1" * 3000) + "\n")
    (ws / "one_col.csv").write_text("t\n" + "\n".join(str(i / 1e4) for i in range(100)) + "\n")
    rec.assign(t=rec.t.map(lambda v: f"{v:.3f}")).to_csv(ws / "t_3_decimals.csv", index=False)  # 10 kHz in ms digits
    rec.assign(t=1.0).to_csv(ws / "t_constant.csv", index=False)
    rec.to_csv(ws / "rec.csv.gz", index=False, compression="gzip")
    (ws / "quoted_decimal_comma.csv").write_text(  # comma-separated, each number quoted with a decimal comma
        lines[0] + "\n" + "\n".join(",".join(f'"{v.replace(".", ",")}"' for v in ln.split(",")) for ln in lines[1:])
        + "\n")
    # torques
    tq = df[["t", "tau2", "tau4"]]
    tq.to_csv(ws / "tq.csv", index=False)
    tq.to_csv(ws / "tq_tab.csv", sep="\t", index=False)
    tq.assign(tau2=tq.tau2 * 1e10).to_csv(ws / "tq_x1e10.csv", index=False)
    tq.assign(tau2=tq.tau2 * 500).to_csv(ws / "tq_x500.csv", index=False)
    tq.iloc[:50].to_csv(ws / "tq_short.csv", index=False)
    tq.iloc[10:].to_csv(ws / "tq_late.csv", index=False)
    # gripper files
    _toml(ws, "good.toml", "[gripper]\nd = 5.47e-4\n[tissue]\nc = 3e-5\nk = 8e-4\n")
    _toml(ws, "gripper5.toml", "gripper = 5\n")
    _toml(ws, "tissue_no_k.toml", "[tissue]\nc = 1e-5\n")
    _toml(ws, "d_str.toml", '[gripper]\nd = "x"\n')
    _toml(ws, "d_true.toml", "[gripper]\nd = true\n")
    _toml(ws, "d_array.toml", "[gripper]\nd = [1, 2]\n")
    _toml(ws, "d_nested.toml", "[gripper.d]\nx = 1\n")
    _toml(ws, "d_date.toml", "[gripper]\nd = 1979-05-27\n")
    _toml(ws, "d_inf.toml", "[gripper]\nd = inf\n")
    _toml(ws, "d_nan.toml", "[gripper]\nd = nan\n")
    _toml(ws, "d_neg.toml", "[gripper]\nd = -1e-3\n")
    _toml(ws, "unknown_key.toml", "[gripper]\nfoo = 1\n")
    _toml(ws, "unknown_table.toml", "[jaws]\nd = 1\n")
    _toml(ws, "syntax.toml", "this is = = not toml\n")
    _toml(ws, "latin1.toml", b"[gripper]\n# caf\xe9\nd = 5.47e-4\n")
    _toml(ws, "tissue_huge.toml", "[tissue]\nc = 1e300\nk = 1\n")
    _toml(ws, "tissue_over.toml", "[tissue]\nc = 1e-5\nk = 2e3\n")
    _toml(ws, "tissue_str.toml", '[tissue]\nc = "1e-5"\nk = 1e-3\n')
    _toml(ws, "i2_tiny.toml", "[gripper]\nI2 = 1e-300\n")
    _toml(ws, "c2_huge.toml", "[gripper]\nc2 = 1e300\n")
    _toml(ws, "k2_huge.toml", "[gripper]\nk2 = 1e300\n")
    lib = '[tissue.a]\nmodel = "kelvin-voigt"\nc = 3e-5\nk = 8e-4\nspread = 0.1\n'
    _toml(ws, "lib.toml", lib + lib.replace(".a]", ".b]").replace("3e-5", "1e-5"))
    _toml(ws, "lib_empty_label.toml", lib.replace(".a]", '.""]'))
    _toml(ws, "lib_bool.toml", lib.replace("c = 3e-5", "c = true"))
    (ws / "folder.toml").mkdir()
    # grid files
    grids = {
        "grid5": "grid = 5\n", "g_dur_str": '[grid]\nduration_s = "x"\n', "g_dur_true": "[grid]\nduration_s = true\n",
        "g_snr_scalar": "[grid]\nsnr_db = 5\n", "g_sample5": "sample = 5\n",
        "g_sample_str": '[[sample]]\nname = "x"\nc = "a"\nk = 1e-3\n',
        "g_sample_huge": '[[sample]]\nname = "x"\nc = 1e300\nk = 1e-3\n',
        "g_crange": "[grid]\nc_range = [1e-5, 1e300]\nn_random = 2\n",
        "g_switch5": '[[scenario]]\nname = "s"\nswitch = 5\n',
        "g_switch_huge": '[[scenario]]\nname = "s"\nswitch = [1e10, 1.0]\n',
        "g_settings5": '[[estimator]]\nname = "rls"\nsettings = 5\n',
        "g_est_unknown": '[[estimator]]\nname = "nope"\n',
        "g_unknown_key": "[grid]\nfoo = 1\n", "g_syntax": "[grid\n", "g_nested": "[grid.duration_s]\nx = 1\n",
        "g_rate": "[grid]\nrate_hz = 100.0\n", "g_short": "[grid]\nduration_s = 1e-5\n",
        "g_long": "[grid]\nduration_s = 1e300\n", "g_seeds": "[grid]\nseeds = [-1]\n",
        "g_ok": '[grid]\nduration_s = 0.05\nsnr_db = [40.0]\npaper_cases = [1]\nestimators = ["rls"]\n',
    }
    for name, body in grids.items():
        _toml(ws, f"{name}.toml", body)
    _toml(ws, "g_latin1.toml", b"[grid]\n# caf\xe9\n")
    # things that are not what they are named
    (ws / "adir").mkdir()
    (ws / "afile").write_text("a regular file\n")
    (ws / "side.json").mkdir()  # the sidecar of --out side.csv
    (ws / "rec_link.csv").symlink_to("rec.csv")
    os.link(ws / "rec.csv", ws / "rec_hard.csv")
    (ws / "tq_link.csv").symlink_to("tq.csv")
    if hasattr(os, "mkfifo"):
        os.mkfifo(ws / "fifo.csv")
    return ws


def clone_workspace(template: Path, ws: Path) -> Path:
    """A fresh copy of the work folder ``template`` at ``ws``: files copied, links, hard links and
    FIFOs recreated (so a case that spoils an input does not spoil the next one)."""
    if ws.exists():
        shutil.rmtree(ws)
    ws.mkdir(parents=True)
    inodes: dict[int, Path] = {}
    for root, dirs, files in os.walk(template, followlinks=False):
        for name in sorted(dirs + files):
            src = Path(root) / name
            dst = ws / src.relative_to(template)
            st = src.lstat()
            if src.is_symlink():
                dst.symlink_to(os.readlink(src))
            elif stat.S_ISDIR(st.st_mode):
                dst.mkdir()
            elif stat.S_ISFIFO(st.st_mode):
                os.mkfifo(dst)
            elif st.st_ino in inodes:
                os.link(inodes[st.st_ino], dst)
            else:
                shutil.copy2(src, dst)
                inodes[st.st_ino] = dst
    return ws


# ------------------------------------------------------------------------------------ the cases
def _c(name, family, *argv, **kw) -> Case:
    return Case(name, family, tuple(argv), **kw)


SIM = ("simulate", "--duration", "0.01", "--quiet")
EST = ("estimate", "rec.csv", "--method", "rls", "--torque-hold", "zoh")
OK = frozenset({0})

CASES: tuple[Case, ...] = (
    # -- output paths, for every command -----------------------------------------------------------
    _c("simulate --out folder", "out-path", *SIM, "--out", "adir", needle=("folder",)),
    _c("simulate --out under a file", "out-path", *SIM, "--out", "afile/x.csv", needle=("afile",)),
    _c("simulate --out in a missing folder", "out-path", *SIM, "--out", "nodir/x.csv", needle=("nodir",)),
    _c("simulate --out = --torque", "out-path", *SIM, "--torque", "tq.csv", "--out", "tq.csv", needle=("input",)),
    _c("simulate --out = --torque (./ spelling)", "out-path", *SIM, "--torque", "tq.csv", "--out", "./tq.csv",
       needle=("input",)),
    _c("simulate --out = --torque (absolute)", "out-path", *SIM, "--torque", "tq.csv", "--out", "{ws}/tq.csv",
       needle=("input",)),
    _c("simulate --out = symlink to --torque", "out-path", *SIM, "--torque", "tq.csv", "--out", "tq_link.csv",
       needle=("input",)),
    _c("simulate --out = --gripper", "out-path", *SIM, "--gripper", "good.toml", "--out", "good.toml",
       needle=("input",)),
    _c("simulate --out a FIFO", "out-path", *SIM, "--out", "fifo.csv", needle=("regular file",)),
    _c("simulate --out empty", "out-path", *SIM, "--out", "", needle=("file name",)),
    _c("simulate --out a 304-byte name (refused before the work)", "out-path", *SIM, "--out", "x" * 300 + ".csv",
       needle=("304 bytes",)),
    _c("estimate --out = input", "out-path", *EST, "--out", "rec.csv", needle=("input",)),
    _c("estimate --out = input (./ spelling)", "out-path", *EST, "--out", "./rec.csv", needle=("input",)),
    _c("estimate --out = input (via ..)", "out-path", *EST, "--out", "adir/../rec.csv", needle=("input",)),
    _c("estimate --out = input (absolute)", "out-path", *EST, "--out", "{ws}/rec.csv", needle=("input",)),
    _c("estimate --out = symlink to input", "out-path", *EST, "--out", "rec_link.csv", needle=("input",)),
    _c("estimate --out = hard link to input", "out-path", *EST, "--out", "rec_hard.csv", needle=("input",)),
    _c("estimate --out folder", "out-path", *EST, "--out", "adir", needle=("folder",)),
    _c("estimate --out under a file", "out-path", *EST, "--out", "afile/est.csv", needle=("afile",)),
    _c("estimate --out in a missing folder", "out-path", *EST, "--out", "nodir/est.csv", needle=("nodir",)),
    _c("estimate --out ''", "out-path", *EST, "--out", "", needle=("file name",)),
    _c("estimate --out whose sidecar is a folder", "out-path", *EST, "--out", "side.csv", needle=("side.json",)),
    _c("estimate --out a FIFO", "out-path", *EST, "--out", "fifo.csv", needle=("regular file",)),
    _c("estimate --out = --gripper", "out-path", *EST, "--gripper", "good.toml", "--out", "good.toml",
       needle=("input",)),
    _c("reproduce --out a file", "out-path", "reproduce", "--out", "afile", "--quiet", needle=("afile",)),
    _c("reproduce --out under a file", "out-path", "reproduce", "--out", "afile/sub", "--quiet", needle=("afile",)),
    _c("reproduce --out = the record", "out-path", "reproduce", "--out", "rec.csv", "--quiet", needle=("rec.csv",)),
    _c("bench --out a file", "out-path", "bench", "--out", "afile", "--quiet", needle=("afile",)),
    _c("bench --out under a file", "out-path", "bench", "--out", "afile/sub", "--quiet", needle=("afile",)),
    _c("bench --out = --grid", "out-path", "bench", "--grid", "g_ok.toml", "--out", "g_ok.toml", "--quiet",
       needle=("input",)),
    # -- write-time failures (a read-only file system, a refused permission: root passes os.access)
    _c("simulate: EACCES creating the temporary file", "write-time", *SIM, "--out", "w.csv",
       fault="mkstemp-eacces", needle=("permission",)),
    _c("simulate: EROFS renaming into place", "write-time", *SIM, "--out", "w.csv", fault="replace-erofs",
       needle=("read-only",)),
    # -- reproduce's methods: refused before any work, no folder left -----------------------------
    _c("reproduce --methods foo", "reproduce-methods", "reproduce", "--methods", "foo", "--out", "rp", "--quiet",
       needle=("foo",)),
    _c("reproduce --methods rls,foo", "reproduce-methods", "reproduce", "--methods", "rls,foo", "--out", "rp",
       "--quiet", needle=("foo",)),
    _c("reproduce --methods ''", "reproduce-methods", "reproduce", "--methods", "", "--out", "rp", "--quiet"),
    _c("reproduce --methods ,,", "reproduce-methods", "reproduce", "--methods", ",,", "--out", "rp", "--quiet"),
    _c("reproduce --methods rls,rls", "reproduce-methods", "reproduce", "--methods", "rls,rls", "--out", "rp",
       "--quiet", needle=("rls",)),
    # -- absurd but finite: plausibility limits, or a SolverError ------------------------------------
    _c("simulate --c 1e300", "plausibility", *SIM, "--c", "1e300", "--k", "1", "--out", "o.csv", needle=("c",)),
    _c("simulate --c 2 (above the cap)", "plausibility", *SIM, "--c", "2", "--k", "1", "--out", "o.csv"),
    _c("simulate --k 1e4 (above the cap)", "plausibility", *SIM, "--c", "1e-5", "--k", "1e4", "--out", "o.csv"),
    _c("simulate --torque x1e10", "plausibility", *SIM, "--torque", "tq_x1e10.csv", "--out", "o.csv",
       needle=("N m",)),
    _c("simulate --torque x500 (jaws beyond reach)", "plausibility", *SIM, "--torque", "tq_x500.csv", "--out",
       "o.csv", needle=("theta",)),
    _c("simulate --amplitude 1e300", "plausibility", *SIM, "--input", "step", "--amplitude", "1e300", "--out",
       "o.csv"),
    _c("simulate --amplitude 1e-3 open loop", "plausibility", *SIM, "--controller", "open-loop", "--amplitude",
       "1e-3", "--out", "o.csv"),
    _c("simulate [tissue] c = 1e300", "plausibility", *SIM, "--gripper", "tissue_huge.toml", "--out", "o.csv"),
    _c("simulate [tissue] k = 2e3", "plausibility", *SIM, "--gripper", "tissue_over.toml", "--out", "o.csv"),
    _c("estimate [tissue] c = 1e300", "plausibility", *EST, "--gripper", "tissue_huge.toml", "--out", "o.csv"),
    _c("bench [[sample]] c = 1e300", "plausibility", "bench", "--grid", "g_sample_huge.toml", "--out", "ob",
       "--quiet"),
    _c("bench c_range up to 1e300", "plausibility", "bench", "--grid", "g_crange.toml", "--out", "ob", "--quiet"),
    _c("bench switch x1e10", "plausibility", "bench", "--grid", "g_switch_huge.toml", "--out", "ob", "--quiet"),
    _c("simulate I2 = 1e-300", "solver", *SIM, "--gripper", "i2_tiny.toml", "--out", "o.csv"),
    _c("simulate c2 = 1e300 (fast)", "solver", *SIM, "--gripper", "c2_huge.toml", "--out", "o.csv"),
    _c("simulate c2 = 1e300 (control)", "solver", "simulate", "--duration", "0.001", "--quiet", "--engine",
       "control", "--gripper", "c2_huge.toml", "--out", "o.csv"),
    _c("simulate k2 = 1e300 (no sensor samples it)", "plausibility", *SIM, "--gripper", "k2_huge.toml", "--out",
       "o.csv", needle=("resonates", "k2"), forbid=("inf Hz is needed",)),
    _c("design k2 = 1e300", "plausibility", "design", "--c", "3e-5", "--k", "8e-4", "--duration", "0.05",
       "--gripper", "k2_huge.toml", "--out", "d.csv", needle=("resonates", "k2")),
    _c("estimate k2 = 1e300", "plausibility", *EST, "--gripper", "k2_huge.toml", "--out", "o.csv",
       needle=("resonates", "k2")),
    _c("classify: a record too short for any fit", "sampling", "classify", "ten.csv", "--library", "lib.toml",
       "--out", "o.csv", expect=frozenset({3}), needle=("no class", "samples")),
    *(_c(f"classify --library {f}", "toml", "classify", "rec.csv", "--library", f, "--out", "o.csv", needle=need,
         forbid=forbid)
      for f, need, forbid in (("lib_empty_label.toml", ("empty label",), ()),
                              ("lib_bool.toml", ("c must be a number",), ("]: lib_bool.toml",)))),
    # -- TOML of the wrong shape -------------------------------------------------------------------------
    *(_c(f"{cmd} --gripper {f}", "toml", *(SIM if cmd == "simulate" else EST), "--gripper", f, "--out", "o.csv",
         needle=(f,), forbid=("no such file",) if f == "folder.toml" else ())
      for cmd in ("simulate", "estimate")
      for f in ("gripper5.toml", "tissue_no_k.toml", "folder.toml", "latin1.toml", "d_str.toml", "d_true.toml",
                "d_array.toml", "d_nested.toml", "d_date.toml", "d_inf.toml", "d_nan.toml", "d_neg.toml",
                "unknown_key.toml", "unknown_table.toml", "syntax.toml", "tissue_str.toml", "missing.toml")),
    *(_c(f"bench --grid {f}", "toml", "bench", "--grid", f, "--out", "ob", "--quiet", needle=(f,))
      for f in ("grid5.toml", "g_dur_str.toml", "g_dur_true.toml", "g_snr_scalar.toml", "g_sample5.toml",
                "g_sample_str.toml", "g_switch5.toml", "g_settings5.toml", "g_est_unknown.toml",
                "g_unknown_key.toml", "g_syntax.toml", "g_nested.toml", "g_latin1.toml", "folder.toml",
                "missing.toml", "g_seeds.toml")),
    _c("bench --grid rate below Nyquist", "sampling", "bench", "--grid", "g_rate.toml", "--out", "ob", "--quiet",
       needle=("rate",)),
    _c("bench --grid < 10 samples", "sampling", "bench", "--grid", "g_short.toml", "--out", "ob", "--quiet",
       needle=("sample",)),
    _c("bench --grid duration 1e300", "sampling", "bench", "--grid", "g_long.toml", "--out", "ob", "--quiet"),
    # -- numbers on the command line ---------------------------------------------------------------
    *(_c(f"simulate --snr-db {v}", "numbers", *SIM, "--snr-db", v, "--out", "o.csv", needle=("snr",))
      for v in ("-inf", "nan", "-1e3", "-41", "abc", "")),
    _c("simulate --snr-db=-inf", "numbers", *SIM, "--snr-db=-inf", "--out", "o.csv", needle=("snr",)),
    *(_c(f"simulate --seed {v}", "numbers", *SIM, "--seed", v, "--out", "o.csv", needle=("seed",))
      for v in ("-1", "1.5", "abc")),
    *(_c(f"simulate --duration {v}", "numbers", "simulate", "--quiet", "--duration", v, "--out", "o.csv",
         needle=("duration",)) for v in ("0", "-1", "nan", "inf", "1e300")),
    *(_c(f"simulate --rate {v}", "numbers", *SIM, "--rate", v, "--out", "o.csv", needle=("rate",))
      for v in ("0", "-5", "1e300", "inf")),
    *(_c(f"simulate --amplitude {v}", "numbers", *SIM, "--amplitude", v, "--out", "o.csv", needle=("amplitude",))
      for v in ("-1e-11", "nan", "0")),
    _c("simulate --torque --input sine (ignored)", "numbers", *SIM, "--torque", "tq.csv", "--input", "sine", "--out",
       "o.csv", needle=("--torque", "--input")),
    _c("simulate --torque --amplitude (ignored)", "numbers", *SIM, "--torque", "tq.csv", "--amplitude", "1e-11",
       "--out", "o.csv", needle=("--torque", "--amplitude")),
    _c("simulate --input none --amplitude", "numbers", *SIM, "--controller", "open-loop", "--input", "none",
       "--amplitude", "1e-11", "--out", "o.csv", needle=("--amplitude", "none")),
    _c("simulate --c -1e-5 --k 1e-3", "numbers", *SIM, "--c", "-1e-5", "--k", "1e-3", "--out", "o.csv"),
    _c("simulate --c without --k", "numbers", *SIM, "--c", "1e-5", "--out", "o.csv", needle=("--k",)),
    _c("simulate --case 4", "numbers", *SIM, "--case", "4", "--out", "o.csv", needle=("case",)),
    *(_c(f"design {' '.join(a)}", "numbers", "design", "--c", "3e-5", "--k", "8e-4", "--duration", "0.05", *a,
         "--out", "d.csv", needle=need)
      for a, need in ((("--duration", "1e6"), ("samples",)), (("--rate", "1e300"), ("rate",)),
                      (("--rate", "2e9"), ("rate",)), (("--theta-max", "1e-300"), ("theta_max",)),
                      (("--u-min", "-1e-300"), ("u_min",)))),
    # -- sampling: simulate refuses what estimate would refuse --------------------------------------
    _c("simulate 6 samples", "sampling", "simulate", "--quiet", "--duration", "0.0005", "--out", "o.csv",
       needle=("10",)),
    _c("simulate 1 s at 1 kHz (below Nyquist)", "sampling", "simulate", "--quiet", "--duration", "1", "--rate",
       "1000", "--out", "o.csv", needle=("1559",)),
    _c("simulate 0.01 s at 100 Hz", "sampling", "simulate", "--quiet", "--duration", "0.01", "--rate", "100",
       "--out", "o.csv"),
    _c("simulate --torque not covering the span", "sampling", *SIM[:-3], "--duration", "1", "--quiet", "--torque",
       "tq.csv", "--out", "o.csv", needle=("covers",)),
    _c("simulate --torque ending early", "sampling", *SIM, "--torque", "tq_short.csv", "--out", "o.csv",
       needle=("covers",)),
    _c("simulate --torque starting late", "sampling", *SIM, "--torque", "tq_late.csv", "--out", "o.csv",
       needle=("covers",)),
    # -- estimator settings ------------------------------------------------------------------------
    *(_c(f"estimate --set {v}", "settings", *EST, "--set", v, "--out", "o.csv")
      for v in ("bogus=1", "lam=abc", "lam=", "=3", "lam", "lam=nan", "lam=inf", "lam=1.5", "p0=1e400",
                "joints=7", "windup_guard=maybe", "w0=1", "w0=1,2,3")),
    _c("estimate --set lam twice", "settings", *EST, "--set", "lam=0.9", "--set", "lam=0.8", "--out", "o.csv",
       needle=("twice",)),
    _c("estimate --lam and --set lam", "settings", *EST, "--lam", "0.9", "--set", "lam=0.8", "--out", "o.csv",
       needle=("twice",)),
    _c("estimate --method magic", "settings", "estimate", "rec.csv", "--method", "magic", "--out", "o.csv",
       needle=("magic",)),
    _c("estimate --method ''", "settings", "estimate", "rec.csv", "--method", "", "--out", "o.csv",
       needle=("unknown estimator",)),
    _c("estimate --derivatives measured --method oe (ignored)", "settings", "estimate", "rec.csv", "--method", "oe",
       "--derivatives", "measured", "--out", "o.csv", needle=("--derivatives", "regression")),
    _c("estimate --sigma-theta 1 (rad beyond the jaws' reach)", "settings", "estimate", "rec.csv", "--method", "oe",
       "--sigma-theta", "1,2", "--out", "o.csv", needle=("sigma_theta", "largest angle")),
    _c("design --sigma-theta 1 (rad beyond the jaws' reach)", "settings", "design", "--c", "3e-5", "--k", "8e-4",
       "--duration", "0.05", "--sigma-theta", "1", "--out", "d.csv", needle=("sigma_theta", "largest angle")),
    _c("estimate --method ekf --set init_window=1 (longer than the record)", "settings", "estimate", "rec.csv",
       "--method", "ekf", "--set", "init_window=1", "--out", "o.csv", needle=("did not start", "init_window")),
    _c("estimate --method iv --set window_s=1e300", "settings", "estimate", "rec.csv", "--method", "iv", "--set",
       "window_s=1e300", "--out", "o.csv", needle=("window_s",)),
    _c("estimate --method sinusoidal --set frequency=1e300", "settings", "estimate", "rec.csv", "--method",
       "sinusoidal", "--set", "frequency=1e300", "--out", "o.csv", needle=("Nyquist",)),
    _c("estimate --method static --set window_s=1e300 (no estimate on any row)", "settings", "estimate", "rec.csv",
       "--method", "static", "--set", "window_s=1e300", "--out", "o.csv", expect=frozenset({3}),
       needle=("no estimate",)),
    _c("estimate --method kf --set q=1e300", "settings", "estimate", "rec.csv", "--method", "kf", "--set", "q=1e300",
       "--out", "o.csv", expect=frozenset({3}), needle=("kf",)),
    _c("estimate --preset paper --method oe (no paper settings: ignored)", "settings", "estimate", "rec.csv",
       "--method", "oe", "--preset", "paper", "--out", "o.csv", needle=("--preset", "rls")),
    _c("estimate --preset paper --lam 0.9", "settings", "estimate", "rec.csv", "--method", "rls", "--preset",
       "paper", "--lam", "0.9", "--out", "o.csv"),
    # -- files and messages ------------------------------------------------------------------------
    _c("estimate a folder", "files", "estimate", "adir", "--method", "rls", "--out", "o.csv",
       needle=("folder",), forbid=("no such file",)),
    _c("estimate a missing file", "files", "estimate", "missing.csv", "--method", "rls", "--out", "o.csv",
       needle=("no such file",)),
    _c("estimate a FIFO", "files", "estimate", "fifo.csv", "--method", "rls", "--out", "o.csv",
       needle=("regular file",), subprocess=True, timeout=120),
    *(_c(f"estimate {f}", "files", "estimate", f, "--method", "rls", "--torque-hold", "zoh", "--out", "o.csv",
         needle=need)
      for f, need in (("pipe_mixed.csv", ("delimiter",)), ("pipe_rows.csv", ("delimiter",)), ("nan.csv", ("NaN",)),
                      ("unsorted.csv", ("increase",)), ("dup_rows.csv", ("duplicate",)), ("ms.csv", ("milli",)),
                      ("gap.csv", ("gap", "5 sample(s) missing")),
                      ("degrees.csv", ("rad",)), ("big_torque.csv", ("N m",)), ("five.csv", ("10",)),
                      ("renamed.csv", ("theta2",)), ("dup_col.csv", ("more than once",)),
                      ("decimal_comma.csv", ("decimal",)), ("extra_field.csv", ("fields",)), ("quote.csv", ()),
                      ("header_only.csv", ("no data",)), ("empty.csv", ("empty",)), ("comments.csv", ("empty",)),
                      ("binary.csv", ("text",)), ("latin1.csv", ("UTF-8",)), ("utf16_nobom.csv", ("text",)),
                      ("many_cols.csv", ("missing",)), ("one_col.csv", ("missing",)),
                      ("t_3_decimals.csv", ("too few digits",)), ("t_constant.csv", ("every row",)),
                      ("rec.csv.gz", ("gzip",)), ("quoted_decimal_comma.csv", ("decimal comma",)))),
    _c("simulate --torque folder", "files", *SIM, "--torque", "adir", "--out", "o.csv", needle=("folder",),
       forbid=("no such file",)),
    _c("simulate --torque missing", "files", *SIM, "--torque", "missing.csv", "--out", "o.csv",
       needle=("no such file",)),
    _c("simulate --torque pipe-mixed", "files", *SIM, "--torque", "pipe_mixed.csv", "--out", "o.csv",
       needle=("delimiter",)),
    _c("simulate --torque a measurement record without tau", "files", *SIM, "--torque", "one_col.csv", "--out",
       "o.csv", needle=("tau2",)),
    # -- the command line itself -------------------------------------------------------------------
    _c("unknown command", "argv", "frobnicate"),
    _c("no command", "argv"),
    _c("simulate --engine rk45", "argv", *SIM, "--engine", "rk45", "--out", "o.csv", needle=("engine",)),
    _c("simulate --out without value", "argv", *SIM, "--out"),
    _c("estimate without a record", "argv", "estimate"),
    _c("bench --jobs 0", "argv", "bench", "--jobs", "0", "--out", "ob", "--quiet", needle=("jobs",)),
    _c("bench --jobs x", "argv", "bench", "--jobs", "x", "--out", "ob", "--quiet", needle=("jobs",)),
    _c("bench --profile nope", "argv", "bench", "--profile", "nope", "--out", "ob", "--quiet", needle=("nope",)),
    _c("bench without --out", "argv", "bench", "--quiet", needle=("--out",)),
    # -- what must just work, quietly (exit 0, empty stderr) ---------------------------------------
    _c("simulate, quiet", "quiet-success", *SIM, "--out", "ok1.csv", expect=OK, outputs=("ok1.csv",)),
    _c("simulate without --quiet (stderr not a terminal)", "quiet-success", "simulate", "--duration", "0.01",
       "--snr-db", "40", "--out", "ok2.csv", expect=OK, outputs=("ok2.csv",)),
    _c("simulate --torque tab-separated", "quiet-success", *SIM, "--torque", "tq_tab.csv", "--duration", "0.05",
       "--out", "ok3.csv", expect=OK, outputs=("ok3.csv",)),
    _c("simulate at the highest rate (1e9 Hz)", "quiet-success", "simulate", "--duration", "1e-6", "--rate", "1e9",
       "--quiet", "--out", "ok6.csv", expect=OK, outputs=("ok6.csv",)),
    _c("simulate --engine control", "quiet-success", "simulate", "--duration", "0.002", "--engine", "control",
       "--quiet", "--out", "ok4.csv", expect=OK, outputs=("ok4.csv",)),
    # -- a handful through the installed entry point --------------------------------------------------
    _c("[entry point] estimate a folder", "subprocess", "estimate", "adir", "--method", "rls", subprocess=True,
       needle=("folder",), forbid=("no such file",)),
    _c("[entry point] simulate --c 1e300", "subprocess", *SIM, "--c", "1e300", "--k", "1", "--out", "o.csv",
       subprocess=True),
    _c("[entry point] simulate --snr-db -inf", "subprocess", *SIM, "--snr-db", "-inf", "--out", "o.csv",
       subprocess=True),
    _c("[entry point] estimate --out = input", "subprocess", *EST, "--out", "rec_link.csv", subprocess=True),
    _c("[entry point] reproduce --methods foo", "subprocess", "reproduce", "--methods", "foo", "--out", "rp",
       subprocess=True),
    _c("[entry point] bench --out under a file", "subprocess", "bench", "--out", "afile/x", "--quiet",
       subprocess=True),
    _c("[entry point] simulate --gripper latin1.toml", "subprocess", *SIM, "--gripper", "latin1.toml", "--out",
       "o.csv", subprocess=True),
    _c("[entry point] simulate I2 = 1e-300", "subprocess", *SIM, "--gripper", "i2_tiny.toml", "--out", "o.csv",
       subprocess=True),
    _c("[entry point] simulate, without --quiet", "subprocess", "simulate", "--duration", "0.01", "--snr-db", "30",
       "--out", "ok5.csv", subprocess=True, expect=OK, outputs=("ok5.csv",)),
)


def families() -> list[str]:
    """The families of :data:`CASES`, in order."""
    return list(dict.fromkeys(c.family for c in CASES))


# ------------------------------------------------------------------------------------ running
def _snapshot(ws: Path) -> dict[str, str]:
    """Every path under ``ws`` (hidden ones too) and, for regular files, a hash of the content."""
    out: dict[str, str] = {}
    for root, dirs, files in os.walk(ws, followlinks=False):
        for name in dirs + files:
            p = Path(root) / name
            rel = str(p.relative_to(ws))
            st = p.lstat()
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif os.path.isfile(p) and not p.is_symlink() and (st.st_mode & 0o170000) == 0o100000:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                out[rel] = "dir" if p.is_dir() else "special"
    return out


@contextlib.contextmanager
def _capture() -> Iterator[dict]:
    """Capture fds 1 and 2 (and sys.stdout/sys.stderr, which then write to them)."""
    got: dict = {}
    tmp_out, tmp_err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    old_sys = sys.stdout, sys.stderr
    for s in old_sys:
        with contextlib.suppress(Exception):
            s.flush()
    saved = os.dup(1), os.dup(2)
    os.dup2(tmp_out.fileno(), 1)
    os.dup2(tmp_err.fileno(), 2)
    sys.stdout = open(1, "w", closefd=False, buffering=1, encoding="utf-8", errors="backslashreplace")  # noqa: SIM115
    sys.stderr = open(2, "w", closefd=False, buffering=1, encoding="utf-8", errors="backslashreplace")  # noqa: SIM115
    try:
        yield got
    finally:
        for s in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                s.flush()
                s.close()
        sys.stdout, sys.stderr = old_sys
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        for key, f in (("stdout", tmp_out), ("stderr", tmp_err)):
            f.seek(0)
            got[key] = f.read().decode("utf-8", errors="backslashreplace")
            f.close()


@contextlib.contextmanager
def _fault(kind: str | None) -> Iterator[None]:
    """Inject an OSError at write time: what a read-only file system or a refused permission does
    (as root, os.access says yes to both)."""
    if kind is None:
        yield
        return
    if kind == "mkstemp-eacces":
        target, name = tempfile, "mkstemp"
        exc = PermissionError(errno.EACCES, "Permission denied")
    elif kind == "replace-erofs":
        target, name = os, "replace"
        exc = OSError(errno.EROFS, "Read-only file system")
    else:
        raise ValueError(kind)
    original = getattr(target, name)

    def failing(*args, **kwargs):
        raise exc

    setattr(target, name, failing)
    try:
        yield
    finally:
        setattr(target, name, original)


def _entry_point() -> list[str]:
    exe = shutil.which("microgrip") or str(Path(sys.executable).with_name("microgrip"))
    return [exe] if Path(exe).exists() else [sys.executable, "-m", "microgrip.cli"]


def run_case(case: Case, ws: Path, template: Path | None = None, inspect=None) -> Result:
    """Run ``case`` in the work folder ``ws`` and return what happened (nothing is judged here).

    ``inspect(ws, result)``, if given, is called before the case's outputs are removed. With
    ``template`` (the pristine work folder), ``ws`` is rebuilt from it after a case that changed or
    left anything."""
    argv = [a.replace("{ws}", str(ws)) for a in case.argv]
    before = _snapshot(ws)
    cwd = os.getcwd()
    t0 = time.perf_counter()
    if case.subprocess:
        try:
            proc = subprocess.run(_entry_point() + argv, cwd=ws, capture_output=True, text=True,
                                  timeout=case.timeout, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                  errors="backslashreplace")
            code, out, err = proc.returncode, proc.stdout, proc.stderr
        except subprocess.TimeoutExpired as exc:
            code, out, err = -9, "", f"TIMEOUT after {case.timeout:g} s {exc.stderr or ''}"
    else:
        from microgrip.cli import main

        os.chdir(ws)
        try:
            with _capture() as got, _fault(case.fault):
                try:
                    code = main(argv)
                except SystemExit as exc:
                    code = exc.code if isinstance(exc.code, int) else 1
                except BaseException:  # noqa: BLE001  (what a user would see: a traceback)
                    traceback.print_exc()
                    code = 1
        finally:
            os.chdir(cwd)
        out, err = got["stdout"], got["stderr"]
    seconds = time.perf_counter() - t0
    after = _snapshot(ws)
    created = sorted(set(after) - set(before) - set(case.outputs))
    changed = sorted(k for k in before if after.get(k) != before[k])
    produced = [n for n in case.outputs if (ws / n).is_file() and (ws / n).stat().st_size > 0]
    res = Result(case, code if isinstance(code, int) else 1, out, err, created=created, changed=changed,
                 produced=produced, seconds=seconds)
    if inspect is not None:
        inspect(ws, res)
    for name in case.outputs:  # a passing case's outputs go, for the next case
        p = ws / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    if (created or changed) and template is not None:  # so that one failure does not spill into the next case
        clone_workspace(template, ws)
    else:
        for rel in created:
            p = ws / rel
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            elif os.path.lexists(p):
                p.unlink()
    return res


def problems(res: Result) -> list[str]:
    """What is wrong with ``res`` (empty: the case holds)."""
    case, msg = res.case, res.message
    out: list[str] = []
    if res.code not in case.expect:
        out.append(f"exit {res.code}, expected {'/'.join(map(str, sorted(case.expect)))}")
    lines = [ln for ln in res.stderr.replace("\r", "\n").split("\n") if ln.strip()]
    if case.expect == OK:
        if lines:
            out.append(f"stderr not empty on success ({len(lines)} line(s))")
        missing = sorted(set(case.outputs) - set(res.produced))
        if missing:
            out.append("no output: " + ", ".join(missing))
    else:
        if len(lines) != 1:
            out.append(f"{len(lines)} stderr lines, expected 1")
    if "Traceback" in res.stderr:
        out.append("traceback")
    if _NUMPY_REPR.search(res.stderr):
        out.append("numpy repr in message")
    low = msg.lower()
    for w in case.needle:
        if case.expect != OK and w.lower() not in low:
            out.append(f"message lacks {w!r}")
    for w in case.forbid:
        if w.lower() in low:
            out.append(f"message says {w!r}")
    if res.created:
        out.append("left behind: " + ", ".join(res.created[:3]))
    if res.changed:
        out.append("changed input: " + ", ".join(res.changed[:3]))
    return out


def _short(text: str, n: int) -> str:
    text = " | ".join(ln.strip() for ln in text.strip().splitlines() if ln.strip())
    return text if len(text) <= n else text[: n - 3] + "..."


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="probe_cli", description=__doc__.split("\n\n")[0])
    ap.add_argument("--csv", default="probe_cli.csv", help="where to write case, exit code, message (CSV)")
    ap.add_argument("--only", default=None, help="run the cases whose name or family contains this")
    ap.add_argument("--no-subprocess", action="store_true", help="skip the entry-point cases")
    ap.add_argument("--workdir", default=None, help="work folder (default: a temporary one, removed)")
    args = ap.parse_args(argv)

    import pandas as pd

    cases = [c for c in CASES if args.only is None or args.only in c.name or args.only in c.family]
    if args.no_subprocess:
        cases = [c for c in cases if not c.subprocess]
    if os.geteuid() != 0:
        print("probe_cli: not root: permission cases run as they are (EACCES injected all the same)")
    tmp = None if args.workdir else tempfile.mkdtemp(prefix="probe_cli.")
    base = Path(args.workdir or tmp)
    template = make_workspace(base / "template")
    ws = clone_workspace(template, base / "ws")
    rows = []
    try:
        for i, case in enumerate(cases, 1):
            res = run_case(case, ws, template)
            bad = problems(res)
            rows.append({"case": case.name, "family": case.family, "mode": "entry point" if case.subprocess else
                         "in-process", "exit_code": res.code, "ok": not bad, "problems": "; ".join(bad),
                         "message": _short(res.stderr, 400), "seconds": round(res.seconds, 3)})
            mark = "ok  " if not bad else "FAIL"
            print(f"{i:3d} {mark} {res.code:3d}  {case.name[:48]:48s}  {_short('; '.join(bad) or res.stderr, 90)}",
                  flush=True)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    table = pd.DataFrame(rows, columns=["case", "family", "mode", "exit_code", "ok", "problems", "message", "seconds"])
    table.to_csv(args.csv, index=False)
    n_bad = int((~table.ok).sum())
    by_family = table.groupby("family", sort=False).ok.agg(["size", "sum"])
    print()
    print(" ".join(f"{fam}: {int(r['sum'])}/{int(r['size'])}" for fam, r in by_family.iterrows()))
    print(f"{len(table) - n_bad}/{len(table)} cases hold, {n_bad} fail; table in {args.csv}")
    return 0 if n_bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
