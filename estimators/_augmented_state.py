"""The augmented filters' run state as one flat float vector of fixed length.

:class:`AugmentedState` is what :meth:`estimators.augmented._Augmented.state_layout` returns: the
interface by which :func:`estimators.iosystem` keeps an ``ekf`` / ``ukf`` run's state as
python-control's state vector. Its length is fixed by the filter's settings and the reset's
context (model: nx jaw(+tissue) states and np parameters; ``n_window`` = the initial window in
samples), whatever the run's phase (buffering the initial window, or filtering):

====================  ========================  ==================================================
entries               length                    what
====================  ========================  ==================================================
``started``           1                         1.0 once the filter runs (window fitted or ``w0``)
``k``                 1                         samples absorbed by the filter
``nbuf``              1                         samples in the initial window's buffer
``nhist``             1                         samples kept for the torque hold (<= 4)
``qa_set``            1                         1.0 once the torque process noise is known
``qa``                2                         the torque process noise, (rad/s^2)^2 s
``x``, ``P``          N, N^2                    scaled state and its covariance (N = nx + np)
``sc``, ``ang_max``   nx, 2                     state scales, scaled angle bound
``hist_t, hist_tau``  4, 8                      the last samples (s, N m), padded with zeros
``last_*``            np + np^2 + 2 + 4         the last read-out: estimate (SI), its covariance,
                                                innovation (rad) and its covariance (rad^2)
``buf_*``             5 n_window                the initial window's samples (t, theta, tau)
``work_*``            2124 (Kelvin-Voigt)      every array of the compiled filter's workspace
                                                (``_augmented_kernels.FilterWork``: the Newton
                                                matrices and the predictor carry over between
                                                samples; complex entries as (re, im), integer
                                                ones as exact floats, at the end of the vector)
====================  ========================  ==================================================

Kelvin-Voigt at 10 kHz with the default ``init_window`` (1000 samples): 7 203 entries, 5 000 of
them the initial window's buffer and 2 124 the workspace. Before the start the entries of ``x``
.. ``ang_max`` and ``work_*`` are unused (zeros and a fresh workspace); a loaded vector fully
determines the next update (nothing else of the run changes between samples).

Speed: the layout owns one float and one integer array; the run's state attributes are views into
them after :meth:`AugmentedState.load`, which is then two array copies, and :meth:`~AugmentedState.store`
copies back only what an update rebound (x, P, the read-out, the hold's samples: small), plus the
workspace's arrays once, when the filter starts (``_Run.start`` makes a fresh one).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from microgrip.errors import SettingError

from . import _augmented_kernels as _K

if TYPE_CHECKING:
    from .augmented import _Augmented, _Run

__all__ = ["AugmentedState"]

#: The padded length of the hold's sample history (``_Augmented._filter`` keeps the last <= 4).
HIST = 4


def _leaves(tup: tuple, prefix: str) -> list[tuple[str, np.ndarray]]:
    """The arrays of a namedtuple of arrays and namedtuples (FilterWork, its Workspaces), in order."""
    out: list[tuple[str, np.ndarray]] = []
    for name, val in zip(type(tup)._fields, tup, strict=True):
        if isinstance(val, tuple):
            out += _leaves(val, f"{prefix}{name}_")
        else:
            out.append((f"{prefix}{name}", val))
    return out


def _rebuild(tup: tuple, it) -> tuple:
    """A namedtuple of ``tup``'s shape whose arrays are the next ones of ``it``."""
    return type(tup)(*(_rebuild(v, it) if isinstance(v, tuple) else next(it) for v in tup))


class AugmentedState:
    """One ``_Augmented`` run's mutable state <-> a flat float vector of fixed length.

    Parameters
    ----------
    est : _Augmented
        The filter, after ``reset`` (its run's layout; a later ``reset`` makes it stale).
    run : _Run
        ``est``'s run.

    Attributes
    ----------
    size : int
        The vector's length.
    names : tuple of str
        One label per entry (``<filter>_<entry>_<i>``).
    """

    def __init__(self, est: _Augmented, run: _Run) -> None:
        self._est = est
        self._run = run
        nx, n_p, n, nw = run.nx, run.np, run.n, run.n_window
        template = _K.make_work(nx, n_p, run.n_points)
        leaves = _leaves(template, "work_")
        floats: list[tuple[str, tuple, np.dtype]] = [
            ("started", (), np.float64), ("k", (), np.float64), ("nbuf", (), np.float64),
            ("nhist", (), np.float64), ("qa_set", (), np.float64), ("qa", (2,), np.float64),
            ("x", (n,), np.float64), ("P", (n, n), np.float64), ("sc", (nx,), np.float64),
            ("ang_max", (2,), np.float64), ("hist_t", (HIST,), np.float64), ("hist_tau", (HIST, 2), np.float64),
            ("last_w", (n_p,), np.float64), ("last_cov", (n_p, n_p), np.float64), ("last_e", (2,), np.float64),
            ("last_s", (2, 2), np.float64), ("buf_t", (nw,), np.float64), ("buf_theta", (nw, 2), np.float64),
            ("buf_tau", (nw, 2), np.float64)]
        ints: list[tuple[str, tuple, np.dtype]] = []
        for name, arr in leaves:
            kind = arr.dtype.kind
            if kind == "i":
                ints.append((name, arr.shape, np.int64))
            elif kind in "fc" and arr.dtype.itemsize in (8, 16):
                floats.append((name, arr.shape, arr.dtype))
            else:  # pragma: no cover - a workspace array of another type: this module's own bug
                raise TypeError(f"AugmentedState: workspace array {name} has dtype {arr.dtype}")
        width = {np.dtype(np.float64): 1, np.dtype(np.complex128): 2}
        nf = sum(int(np.prod(shape)) * width[np.dtype(dt)] for _, shape, dt in floats)
        ni = sum(int(np.prod(shape)) for _, shape, _ in ints)
        self._f = np.zeros(nf)
        self._i = np.zeros(ni, dtype=np.int64)
        self._nf = nf
        self.size = nf + ni
        views: dict[str, np.ndarray] = {}
        names: list[str] = []
        prefix = est.name or type(est).__name__
        lo = 0
        for name, shape, dt in floats:
            w = width[np.dtype(dt)]
            m = int(np.prod(shape))
            flat = self._f[lo:lo + w * m]
            views[name] = (flat.view(np.complex128) if w == 2 else flat).reshape(shape)
            parts = ("_re", "_im") if w == 2 else ("",)
            names += ([f"{prefix}_{name}"] if shape == () else
                      [f"{prefix}_{name}_{j}{part}" for j in range(m) for part in parts])
            lo += w * m
        lo = 0
        for name, shape, _ in ints:
            m = int(np.prod(shape))
            views[name] = self._i[lo:lo + m].reshape(shape)
            names += [f"{prefix}_{name}_{j}" for j in range(m)]
            lo += m
        assert len(names) == self.size
        self.names = tuple(names)
        self._v = views
        self._leaf_views = tuple(views[name] for name, _ in leaves)
        for dst, (_, src) in zip(self._leaf_views, leaves, strict=True):
            dst[...] = src  # a fresh workspace: what the filter starts from
        self._work = _rebuild(template, iter(self._leaf_views))
        self._last = (views["last_w"], views["last_cov"], views["last_e"], views["last_s"])
        self._hist_t, self._hist_tau = views["hist_t"], views["hist_tau"]
        self._x, self._P, self._sc, self._ang, self._qa = views["x"], views["P"], views["sc"], views["ang_max"], \
            views["qa"]
        self._buf = (views["buf_t"], views["buf_theta"], views["buf_tau"])

    def _need_run(self) -> _Run:
        run = self._est.__dict__["_run"]
        if run is not self._run:
            raise SettingError(f"{type(self._est).__name__}: its state layout is stale (reset since it was made); "
                               "call state_layout() again after reset")
        return run

    def load(self, v: np.ndarray) -> None:
        """Make the run's state the vector ``v`` (``size``,): its attributes become views of a copy of it."""
        run = self._need_run()
        f = self._f
        f[:] = v[:self._nf]
        self._i[:] = v[self._nf:]  # exact small integers
        started = f[0] != 0.0
        nh = int(f[3])
        run.started = bool(started)
        run.k = int(f[1])
        run.nbuf = int(f[2])
        run.qa = self._qa if f[4] != 0.0 else None
        if started:
            run.x, run.P, run.sc, run.ang_max, run.work = self._x, self._P, self._sc, self._ang, self._work
        else:
            run.x = run.P = run.sc = run.ang_max = run.work = None
        run.hist_t = self._hist_t[:nh]
        run.hist_tau = self._hist_tau[:nh]
        run.last = self._last
        run.buf_t, run.buf_theta, run.buf_tau = self._buf

    def store(self, out: np.ndarray) -> None:
        """Write the run's state into ``out`` (``size``,)."""
        run = self._need_run()
        f = self._f
        nh = len(run.hist_t)
        f[0] = 1.0 if run.started else 0.0
        f[1] = run.k
        f[2] = run.nbuf
        f[3] = nh
        qa = run.qa
        f[4] = 0.0 if qa is None else 1.0
        if qa is not None and qa is not self._qa:
            self._qa[:] = qa
        if run.started:
            for dst, src in ((self._x, run.x), (self._P, run.P), (self._sc, run.sc), (self._ang, run.ang_max)):
                if src is not dst:
                    dst[...] = src
            if run.work is not self._work:  # a fresh workspace (the start), or the run's own (a reset)
                for dst, src in zip(self._leaf_views, (a for _, a in _leaves(run.work, "")), strict=True):
                    dst[...] = src
        self._hist_t[:nh] = run.hist_t
        self._hist_t[nh:] = 0.0
        self._hist_tau[:nh] = run.hist_tau
        self._hist_tau[nh:] = 0.0
        for dst, src in zip(self._last, run.last, strict=True):
            if src is not dst:
                dst[...] = src
        for dst, src in zip(self._buf, (run.buf_t, run.buf_theta, run.buf_tau), strict=True):
            if src is not dst:
                dst[...] = src
        out[:self._nf] = f
        out[self._nf:] = self._i

    def pack(self) -> np.ndarray:
        """The run's state as a new vector."""
        out = np.empty(self.size)
        self.store(out)
        return out
