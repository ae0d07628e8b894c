"""numba's cache: per user, outside the package, keyed on the kernel sources; never fatal."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numba
import pytest

from microgrip import _numba_cache as nc

ROOTS = nc.package_roots()


def _inside(path, root):
    return Path(path).resolve().is_relative_to(Path(root).resolve())


def _compiled_files():
    """numba cache files in the packages' directories, with their modification times."""
    return {p: p.stat().st_mtime_ns for root in ROOTS.values() for ext in ("*.nbi", "*.nbc")
            for p in Path(root).rglob(ext)}


def test_cache_dir_is_outside_the_packages_and_ends_in_the_key():
    assert set(ROOTS) == {"microgrip", "estimators"} and all((r / "__init__.py").is_file() for r in ROOTS.values())
    if nc.CACHE_DIR is None:
        pytest.skip("no writable cache directory in this environment")
    assert Path(nc.CACHE_DIR).name == nc.KEY
    assert not any(_inside(nc.CACHE_DIR, root) for root in ROOTS.values())


def test_the_compiled_rls_kernel_is_cached_there():
    from estimators import rls

    if nc.CACHE_DIR is None:
        pytest.skip("no writable cache directory in this environment")
    assert _inside(rls.rls_kernel._cache._cache_path, nc.CACHE_DIR)  # numba's locator, fixed at definition
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")  # restored for everyone else


def test_kernel_sources_are_the_modules_that_compile_or_inline():
    names = {name for name, _ in nc.kernel_sources(ROOTS)}
    assert {"estimators/rls.py", "estimators/augmented.py", "microgrip/kinematics.py", "microgrip/dynamics.py",
            "microgrip/signals.py", "microgrip/controller.py", "microgrip/_compiled.py"} <= names
    assert not {"microgrip/params.py", "microgrip/cli.py", "estimators/base.py"} & names


@pytest.fixture
def source_copy(tmp_path):
    roots = {}
    for name, root in ROOTS.items():
        roots[name] = tmp_path / name
        shutil.copytree(root, roots[name], ignore=shutil.ignore_patterns("__pycache__"))
    return roots


def test_key_changes_with_the_text_of_an_inlined_module(source_copy):
    key = nc.source_key(source_copy, "0.1.0")
    assert nc.source_key(source_copy, "0.1.0") == key  # deterministic
    assert nc.source_key(source_copy, "0.1.1") != key  # the version
    kin = source_copy["microgrip"] / "kinematics.py"  # inlined (register_jitable) by the compiled engines
    kin.write_text(kin.read_text() + "\n# an edit\n")
    edited = nc.source_key(source_copy, "0.1.0")
    assert edited != key
    params = source_copy["microgrip"] / "params.py"  # no compiled code: no recompilation
    params.write_text(params.read_text() + "\n# an edit\n")
    assert nc.source_key(source_copy, "0.1.0") == edited


def test_candidates_respect_an_explicit_numba_cache_dir():
    env = {"NUMBA_CACHE_DIR": "/data/numba", "XDG_CACHE_HOME": "/x/cache", "HOME": "/home/me"}
    got = [p.as_posix() for p in nc.cache_dir_candidates("abc", env)]
    if os.name != "nt":
        assert got == ["/data/numba/microgrip/abc", "/x/cache/microgrip/numba/abc",
                       "/home/me/.cache/microgrip/numba/abc"]
        # a relative XDG_CACHE_HOME is ignored (XDG spec); nothing set, nothing proposed
        assert [p.as_posix() for p in nc.cache_dir_candidates("abc", {"XDG_CACHE_HOME": "rel", "HOME": "/h"})] == [
            "/h/.cache/microgrip/numba/abc"]
    assert nc.cache_dir_candidates("abc", {}) == []


def test_unusable_directory_is_detected(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    assert not nc.usable_dir(blocker / "sub")  # even as root: a file cannot hold a directory
    assert nc.usable_dir(tmp_path / "fine" / "deep")


def test_uncached_when_no_directory(monkeypatch):
    monkeypatch.setattr(nc, "CACHE_DIR", None)
    before = numba.config.CACHE_DIR

    @nc.cached_jit()
    def twice(x):
        return 2.0 * x

    assert twice(1.5) == 3.0
    assert type(twice._cache).__name__ == "NullCache"
    assert numba.config.CACHE_DIR == before


_SCRIPT = textwrap.dedent("""
    import json, sys, tempfile
    if sys.argv[1] == "no-tmp":
        tempfile.tempdir = sys.argv[2]  # the temporary-directory fallback is unusable too
    import numpy as np
    import microgrip._numba_cache as nc
    from estimators import Context
    from estimators.rls import ForgettingFactorRLS
    from microgrip.params import GripperParams

    est = ForgettingFactorRLS(lam=0.99, joints="1")
    est.reset(Context(GripperParams(), 1e-4))
    phi = np.array([[[1e-10, 2e-8]], [[-3e-10, 1e-8]], [[2e-10, -1e-8]]])
    res = est.run_batch(phi @ np.array([8.4e-6, 2.5e-3]), phi)
    print(json.dumps({"cache_dir": nc.CACHE_DIR, "estimate": res.estimate.tolist()}))
""")


def _in_process():
    """What the script computes, here."""
    import numpy as np

    from estimators import Context
    from estimators.rls import ForgettingFactorRLS
    from microgrip.params import GripperParams

    est = ForgettingFactorRLS(lam=0.99, joints="1")
    est.reset(Context(GripperParams(), 1e-4))
    phi = np.array([[[1e-10, 2e-8]], [[-3e-10, 1e-8]], [[2e-10, -1e-8]]])
    return est.run_batch(phi @ np.array([8.4e-6, 2.5e-3]), phi).estimate


@pytest.mark.parametrize("fallback", ["tmp", "no-tmp"])
def test_unwritable_home_still_works(tmp_path, fallback):
    """HOME and XDG_CACHE_HOME unusable (below a regular file: unwritable even for root), no
    NUMBA_CACHE_DIR: import and a compiled RLS batch work, cached in a private temporary
    directory or, if that is unusable too, not cached; nothing is written into the package."""
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(HOME=str(blocker / "home"), XDG_CACHE_HOME=str(blocker / "xdg"), TMPDIR=str(tmp),
               MPLCONFIGDIR=str(tmp_path / "mpl"))  # matplotlib (via filterpy) needs one writable directory
    before = _compiled_files()
    out = subprocess.run([sys.executable, "-c", _SCRIPT, fallback, str(blocker / "tmp")], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["estimate"] == _in_process().tolist()  # the compiled batch ran, and ran the same
    if fallback == "tmp":
        assert got["cache_dir"] is not None and _inside(got["cache_dir"], tmp)
        assert list(Path(got["cache_dir"]).rglob("*.nbi"))  # it did cache there
        if hasattr(os, "getuid"):
            assert (Path(got["cache_dir"]).parents[1].stat().st_mode & 0o077) == 0  # closed to others
    else:
        assert got["cache_dir"] is None
    assert _compiled_files() == before
