"""Where numba keeps microgrip's compiled kernels: a per-user cache directory, never the package.

numba's ``cache=True`` writes ``*.nbi``/``*.nbc`` files beside the source by default, i.e. into
``site-packages/estimators/__pycache__``. pip does not remove them on uninstall, and the
directory they leave behind shadows a later editable install as a namespace package; on a
read-only installation numba cannot cache at all and the import fails. Every cached microgrip
kernel is therefore defined through :func:`cached_jit`, which points numba at the directory
below while the kernel is defined (numba fixes a kernel's cache location at that moment) and
restores ``numba.config.CACHE_DIR`` afterwards, so other numba users in the process are not
affected.

The setting, resolved once at import (the first candidate that can be created and written):

==========================================  ===================================================
``$NUMBA_CACHE_DIR/microgrip/<key>``        if the user set ``NUMBA_CACHE_DIR`` (respected:
                                            microgrip's kernels go below it)
``$XDG_CACHE_HOME/microgrip/numba/<key>``   else, if ``XDG_CACHE_HOME`` is an absolute path
``~/.cache/microgrip/numba/<key>``          else (Windows: ``%LOCALAPPDATA%\\microgrip\\numba``)
``<tmp>/microgrip-<uid>/numba/<key>``       fallback: the system temporary directory, in a
                                            directory owned by the user and closed to others
                                            (numba's cache files are pickles: a directory
                                            others can write to would let them run code)
none                                        nothing writable: kernels are compiled in every
                                            process (a few seconds), never an error
==========================================  ===================================================

:data:`CACHE_DIR` is the directory in use (``None``: uncached). Clearing it (or the whole
``~/.cache/microgrip/numba``) is always safe: kernels are recompiled on next use.

``<key>`` (:data:`KEY`) is a hash of microgrip's version, numba's version and the source of
every module of ``microgrip`` and ``estimators`` that mentions numba: those that define
kernels (``njit``, :func:`cached_jit`) and those whose ``register_jitable`` functions and module
constants get compiled into them. numba keys its own cache on the file of the kernel's
Python function only, so without this an edit of ``kinematics.py`` would leave stale kernels
that inlined the old code. Any edit of those modules gives a new directory; old ones are
left behind (small) until cleared.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from importlib import metadata
from pathlib import Path

import numba

__all__ = ["CACHE_DIR", "KEY", "cached_jit", "package_roots", "kernel_sources", "source_key",
           "cache_dir_candidates", "usable_dir"]

#: The two packages whose modules may define or feed compiled kernels.
PACKAGES = ("microgrip", "estimators")


def package_roots() -> dict[str, Path]:
    """Directory of each of :data:`PACKAGES`, installed side by side (also in an editable install)."""
    here = Path(__file__).resolve().parent
    return {name: here.parent / name for name in PACKAGES}


def kernel_sources(roots: dict[str, Path]) -> list[tuple[str, Path]]:
    """``(name, path)`` of the ``*.py`` files below ``roots`` (package -> directory) that mention
    numba, sorted by name; ``name`` is the path relative to the roots' parent (``estimators/rls.py``)."""
    out = []
    for pkg, root in sorted(roots.items()):
        for path in Path(root).rglob("*.py"):
            try:
                if b"numba" in path.read_bytes():
                    out.append((f"{pkg}/{path.relative_to(root).as_posix()}", path))
            except OSError:
                continue
    return sorted(out)


def source_key(roots: dict[str, Path], version: str) -> str:
    """16 hex digits of a hash of ``version``, numba's version and the :func:`kernel_sources` text."""
    h = hashlib.sha256(f"microgrip {version}\nnumba {numba.__version__}\n{sys.implementation.cache_tag}\n"
                       .encode())
    for name, path in kernel_sources(roots):
        h.update(f"{name}\n".encode())
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def cache_dir_candidates(key: str, environ=os.environ) -> list[Path]:
    """Where the kernels for ``key`` may go, in order of preference (see the module docstring)."""
    out = []
    explicit = environ.get("NUMBA_CACHE_DIR", "")
    if explicit:
        out.append(Path(explicit) / "microgrip" / key)
    if os.name == "nt":
        base = environ.get("LOCALAPPDATA", "")
        if base:
            out.append(Path(base) / "microgrip" / "numba" / key)
    else:
        xdg = environ.get("XDG_CACHE_HOME", "")
        if xdg and os.path.isabs(xdg):  # the XDG spec: relative values are to be ignored
            out.append(Path(xdg) / "microgrip" / "numba" / key)
        home = environ.get("HOME", "")
        if home and os.path.isabs(home):
            out.append(Path(home) / ".cache" / "microgrip" / "numba" / key)
    return out


def _private_tmp(key: str) -> Path | None:
    """``<tmp>/microgrip-<uid>/numba/<key>`` if ``<tmp>/microgrip-<uid>`` is ours and closed to others."""
    tmp = tempfile.gettempdir()
    if os.path.abspath(tmp) == os.path.abspath(os.getcwd()):
        return None  # tempfile's last resort: not a temporary directory
    uid = os.getuid() if hasattr(os, "getuid") else None
    top = Path(tmp) / f"microgrip-{uid if uid is not None else os.environ.get('USERNAME', 'user')}"
    try:
        top.mkdir(mode=0o700, exist_ok=True)
        st = top.lstat()
    except OSError:
        return None
    if uid is not None and (st.st_uid != uid or st.st_mode & 0o022 or not top.is_dir() or top.is_symlink()):
        return None
    return top / "numba" / key


def usable_dir(path: Path) -> bool:
    """Create ``path`` if needed and check that a file can be written there (as numba does)."""
    try:
        path.mkdir(parents=True, exist_ok=True, mode=0o700)
        tempfile.TemporaryFile(dir=path).close()
    except OSError:
        return False
    return True


def _resolve(key: str) -> str | None:
    for path in cache_dir_candidates(key):
        if usable_dir(path):
            return str(path)
    tmp = _private_tmp(key)
    if tmp is not None and usable_dir(tmp):
        return str(tmp)
    return None


def _version() -> str:
    try:
        return metadata.version("microgrip")
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "unknown"


#: Hash of the version and the kernel sources: the last component of :data:`CACHE_DIR`.
KEY: str = source_key(package_roots(), _version())
#: The directory microgrip's kernels are cached in, or None (nothing writable: uncached).
CACHE_DIR: str | None = _resolve(KEY)


def cached_jit(**options):
    """``numba.njit(cache=True, **options)`` with the kernel cached in :data:`CACHE_DIR`.

    Uncached (``cache=False``) when no directory is writable or numba cannot use it: a kernel
    is then compiled in every process, but defining it never fails and never writes into the
    package.
    """

    def decorate(fn):
        if CACHE_DIR is not None:
            saved = numba.config.CACHE_DIR
            numba.config.CACHE_DIR = CACHE_DIR
            try:
                kernel = numba.njit(cache=True, **options)(fn)
            except RuntimeError:  # numba found no usable cache location after all
                kernel = None
            finally:
                numba.config.CACHE_DIR = saved
            if kernel is not None:
                # numba falls back to the package directory if ours failed in the meantime: refuse
                where = getattr(getattr(kernel, "_cache", None), "_cache_path", None)
                if where is None or Path(where).is_relative_to(CACHE_DIR):
                    return kernel
        return numba.njit(cache=False, **options)(fn)

    return decorate
