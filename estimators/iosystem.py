"""Estimators as discrete python-control blocks (issue 10, item 1).

:func:`iosystem` wraps a registered estimator as a discrete ``control.NonlinearIOSystem`` (timebase
``dt``) with inputs ``theta2, theta4`` (measured angles, rad) and ``tau2, tau4`` (applied torques,
N m) and outputs the estimated parameters and their standard deviations (``c, k, c_std, k_std``
for Kelvin-Voigt, SI units), so that it can be wired by ``control.interconnect`` beside the
discrete gripper (:func:`microgrip.dynamics.gripper_system` with ``dt``) and the digital safe grip
(:func:`microgrip.controller.controller_system` with ``dt``); :func:`estimating_loop` does that.

State. python-control's state vector *is* the estimator's state: each supported estimator class
has a packer that writes every attribute its next update reads into a flat vector and back
(integer ring heads and counters as exact floats). The block's update loads the vector into a
private estimator object, runs its update once (the unvalidated batch step ``_run`` on the row it
built, or the augmented filters' ``_step`` on the sample: the public ``update``'s checks would
only re-check what python-control guarantees) and stores the result, so it
is a pure function of (state, input): nothing carried in the closure matters between calls
(``tests/test_iosystem.py`` checks this by stepping from one state twice with other states in
between). The first ``2 p`` entries of the state are the read-out (the estimate and its std after
the last absorbed sample, exactly the history row of :func:`~estimators.runner.run`), which the
output function returns as it is: python-control evaluates outputs several times a sample in an
interconnection, updates once. Packers exist for the regression estimators ``rls``, ``kf``,
``window``, ``ng`` and ``gradient`` (their honest-covariance sums and rings included; ``window``
carries its whole stored window, ``3 m length`` values: 60 000 at the default 20 000 samples, and
python-control stores the state at every sample, so give a block a window of what the run needs).
The augmented filters ``ekf``, ``ukf`` pack through their own fixed-size state interface
(:meth:`estimators.augmented._Augmented.state_layout`, :mod:`estimators._augmented_state`): the
initial window's sample buffer padded to ``init_window / dt`` samples with its count, the started
flag, the filter's x and P, the state scales, the torque process noise, the last <= 4 samples of
the hold (padded, with their count), the last read-out and every array of the compiled filter's
workspace (its factored Newton matrices and predictor carry over between samples): 7 203 values
for Kelvin-Voigt at 10 kHz and the default 0.1 s window, 5 000 of them the buffer, whatever the
run's phase; the settings, gripper arrays, sigma-point weights and the calibration's prior are
constants of the reset and stay in the private estimator. python-control stores that state at
every sample (~58 kB a sample: 140 MB for 2400 samples): fine for short simulations; give a long
one a shorter ``init_window`` (or ``w0``, which starts the filter at once: the buffer stays unused
but keeps its size). Batch estimators (``oe``, ``static``) need the whole record and cannot be
causal blocks. Anything without a packer is refused (a SettingError) rather than run with a
hidden state.

Timing. At sample k the block's output is the read-out of its state x_k, i.e. the estimate
after the samples it has absorbed *before* k (a one-sample delay, as any discrete block without
feedthrough); the update absorbs sample k. State estimators absorb (t_k, theta_k, tau_k)
directly: the block's output at k + 1 is the history row k of the filter's ``run_batch`` on a
:class:`~estimators.base.Context` without ``smooth_torque`` (through the initial window: the prior
while it buffers, then the filter's read-out from the window's last sample on; the numbers are
the same, bit for bit). Offline, :func:`estimators.runner.run` additionally gives the filter the
record's band-limited torque between samples (``Context.smooth_torque``), which a causal block
cannot have; the filters use it with the ``cubic`` hold only, so for held (``zoh``) torques, e.g.
a ``SafeGrip(discrete=True)`` record, the block's output at k + 1 is ``run()``'s history row k.

Regression estimators and causality. :func:`~estimators.runner.run` derives the rates and
accelerations with a *centred* Savitzky-Golay filter (:class:`~microgrip.regressors.Differentiator`)
over the whole record; a causal block cannot look ahead, so it keeps the last ``2 M + 1`` raw
samples (angles and held torques; ``M`` = ``Differentiator.margin(dt)``) in its state and, once the
window is full, builds the regression row of the sample M samples back, the window's centre,
with the very same filter and kinematics (:func:`microgrip.regressors.regression_rows`). The
estimate therefore lags the input by M samples (plus the one-sample read-out delay): 27 samples,
2.7 ms, for the default 5 ms cubic filter at 10 kHz. In exchange the regression rows are those of
``run`` (same filter on the same numbers): the block's output at k + M + 1 is the history row of
record sample k. The first and last M samples have no regression row, as in ``run``.

Same numbers needs the same ``dt``, to the last bit. A :class:`~microgrip.records.Record` carries
``span / (n - 1)`` of its time stamps, which can be the nominal period plus an ulp (400 samples at
10 kHz: 1.0000000000000002e-4 s); build the block with ``record.dt`` to reproduce ``run`` on a
record. The derivative kernels scale with 1/dt and 1/dt^2, so an ulp of dt moves the rows by
~1e-16 .. 1e-13 relative: ``rls``, ``window``, ``ng``, ``gradient`` then differ by ~1e-12, but
``kf`` by O(1) for hundreds of samples once its estimated noise level (~1e-30 (N m)^2) starts at
sample ``bandwidth + 1`` (the Joseph form's cancellation, :mod:`estimators.kalman`; ``run`` does
the same on two records one ulp of dt apart).

Cost. The regression front end (window slide, the centre's smoothing and derivative sums in
``scipy.ndimage``'s order, the regression row's arithmetic) is compiled, the chain's cos, sin,
arctan2 and sqrt stay numpy's (on float64 scalars: the ufunc loops ``run`` uses), and the
packers copy slices into the private estimator's own arrays: a block update is ~20 us at 10 kHz
on this machine, about three times python-control's own per-sample cost of a trivial block with
the same state (``benchmarks/bench_iosystem.py``: ``ratio_vs_floor``); the compiled batch path
of ``run`` stays 10-25 times faster per sample (``ratio_vs_direct``). The ``ekf`` block calls the
filter's per-sample step (the kernel of ``run_batch`` on one sample, plus its Python overhead) and
copies its ~7 200-value state in and out: at 10 kHz, past the start-up, ~170 us a sample against
~60 us of python-control's floor for that state size and ~16 us of the direct ``run_batch``
(6000 samples: block 1.27 s, floor 0.35 s, direct 0.36 s, both including the initial window's
output-error fit, ~0.2 s); ``ukf`` is alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import control as ct
import numpy as np

from microgrip._numba_cache import cached_jit
from microgrip.calibrate import Calibration
from microgrip.errors import SettingError
from microgrip.kinematics import chain_core
from microgrip.params import GripperParams
from microgrip.regressors import Differentiator, held_torque, joint_rows
from microgrip.validation import number, show

from ._augmented_state import AugmentedState
from .augmented import AugmentedEKF, AugmentedUKF, _Augmented
from .base import BatchResult, Context, Estimator, RegressionEstimator, StateEstimator, create
from .gradient import Gradient, GradientFamily
from .kalman import KalmanRLS
from .ng import NormalisedGradient
from .rls import ForgettingFactorRLS
from .window import SlidingWindowLS

__all__ = ["iosystem", "estimating_loop", "INPUTS", "block_delay"]

#: The block's inputs, in this order: measured angles (rad) and applied torques (N m).
INPUTS = ("theta2", "theta4", "tau2", "tau4")

#: Relative tolerance of "dt matches": a calibration's rate, another block's timebase.
_DT_RTOL = 1e-9


# ---------------------------------------------------------------------------------------------
# Packers: the estimator's complete mutable state <-> a flat vector
# ---------------------------------------------------------------------------------------------
class _Packer:
    """The named array attributes of one (private) estimator object <-> a flat float vector.

    At construction every packed attribute of ``est`` (as it is after ``reset``) is replaced by a
    private contiguous copy that the packer keeps; :meth:`load` writes a state vector into those
    arrays in place (one slice copy per attribute, no allocation; integer arrays, ring-buffer
    heads and counts far below 2^53, are cast from exact floats) and re-attaches any that the
    estimator's update rebound; :meth:`store` writes the attributes' current values into a given
    vector. ``step`` is the estimator's unvalidated batch update ``step(est, Y, Phi)`` on
    ``Y`` (1, m), ``Phi`` (1, m, 2): the public ``update``'s checks are the block's to make once
    (the rows it builds are finite floats of the right shape by construction).
    """

    def __init__(self, est: Estimator, prefix: str, attrs: tuple[str, ...],
                 step: Callable[[Estimator, np.ndarray, np.ndarray], BatchResult]) -> None:
        fields = []
        names: list[str] = []
        i = 0
        for a in attrs:
            *path, last = a.split(".")
            owner = est
            for part in path:
                owner = owner.__dict__[part]  # the packers name attributes explicitly: no getattr fall-backs
            d = owner.__dict__
            arr = np.array(d[last], copy=True, order="C")
            if arr.dtype.kind not in "fi":
                raise TypeError(f"_Packer: attribute {a} has dtype {arr.dtype}")  # a packer's own bug
            d[last] = arr
            fields.append((d, last, arr, arr.reshape(-1), i, i + arr.size))
            names += [f"{prefix}{a.strip('_').replace('.', '_')}_{j}" for j in range(arr.size)]
            i += arr.size
        self._fields = tuple(fields)
        self.size = i
        self.names = tuple(names)
        self.step = step

    def load(self, v: np.ndarray) -> None:
        """Make the estimator's state the vector ``v`` (``size``,), in place."""
        for d, last, arr, flat, lo, hi in self._fields:
            if d[last] is not arr:
                d[last] = arr
            flat[:] = v[lo:hi]

    def store(self, out: np.ndarray) -> None:
        """Write the estimator's state into ``out`` (``size``,), in place."""
        for d, last, arr, flat, lo, hi in self._fields:
            a = d[last]
            out[lo:hi] = flat if a is arr else a.reshape(-1)  # rebound by the update (a fresh read-out)

    def pack(self) -> np.ndarray:
        """The estimator's state as a new vector."""
        out = np.empty(self.size)
        self.store(out)
        return out


#: Every attribute an update of the honest covariance reads (Newey-West sums and rings; the
#: Bartlett weights are constants of the bandwidth and stay in the block's private estimator).
_HAC = ("_hac", "_ring", "_rmeta", "_qacc", "_qring", "_qmeta")


def _rls_packer(est: ForgettingFactorRLS) -> _Packer:
    return _Packer(est, "rls", ("_theta", "_ud", "_residual", *_HAC), ForgettingFactorRLS._run)


def _kf_packer(est: KalmanRLS) -> _Packer:
    lrv = ("_r", "_lrv", "_lrv_ring", "_lrv_meta") if est.__dict__["_lrv"] is not None else ("_r",)
    return _Packer(est, "kf", ("_kf.x", "_kf.P", "_residual", *lrv, *_HAC), KalmanRLS._run)


def _window_packer(est: SlidingWindowLS) -> _Packer:
    # the stored window (length x m x 3: phi, y of each row), its head/count/rebuild counter,
    # the sums it slides, the Newey-West sums, the prior mean (moved by reopen) and the read-outs;
    # the Bartlett weights, the prior weight and the rebuild period are constants of the settings
    return _Packer(est, "window", ("_w", "_w0", "_buf", "_meta", "_sums", "_qacc", "_cov", "_residual"),
                   SlidingWindowLS._run)


def _gradient_packer(est: GradientFamily) -> _Packer:
    # estimate, running column statistics (sums, row count, peaks), the error propagation's sums
    # and ring, the per-row gains (scratch, written before read) and the read-outs
    return _Packer(est, est.name, ("_w", "_colsum", "_hac", "_ring", "_rmeta", "_gains", "_cov", "_residual"),
                   GradientFamily._run)


def _augmented_packer(est: _Augmented) -> AugmentedState:
    # the augmented filters' own fixed-size state interface (estimators._augmented_state): the
    # initial window's buffer padded with its count, the filter's x, P, scales, the hold's last
    # samples, the read-out and the compiled filter's whole workspace; the settings, the gripper's
    # arrays, the sigma-point weights and the calibration's prior are constants of the reset
    return est.state_layout()


_PACKERS: dict[type, Callable[[Estimator], _Packer | AugmentedState]] = {
    ForgettingFactorRLS: _rls_packer,
    KalmanRLS: _kf_packer,
    SlidingWindowLS: _window_packer,
    NormalisedGradient: _gradient_packer,
    Gradient: _gradient_packer,
    AugmentedEKF: _augmented_packer,
    AugmentedUKF: _augmented_packer,
}


def _packer(est: Estimator) -> _Packer | AugmentedState:
    make = _PACKERS.get(type(est))
    if make is not None:
        return make(est)
    name = est.name or type(est).__name__
    if not isinstance(est, (RegressionEstimator, StateEstimator)):
        raise SettingError(f"estimator {name!r} needs the whole record at once ({est.kind} kind): it cannot be a "
                           f"causal discrete block; use a recursive one ({', '.join(_supported())})")
    raise SettingError(f"estimator {name!r} has no state packing for a python-control block (its state would be "
                       f"hidden from python-control); supported: {', '.join(_supported())}")


def _supported() -> list[str]:
    return sorted(cls.name for cls in _PACKERS)


def _readout(est: Estimator) -> np.ndarray:
    w = np.asarray(est.estimate, float)
    with np.errstate(invalid="ignore"):
        var = np.diagonal(np.asarray(est.covariance, float))
        std = np.sqrt(np.where(var >= 0, var, np.nan))
    return np.concatenate([w, std])


# ---------------------------------------------------------------------------------------------
# The regression front end, compiled: the centre of Differentiator.centre, bit for bit
# ---------------------------------------------------------------------------------------------
def _correlation_weights(kernel: np.ndarray) -> tuple[np.ndarray, int]:
    """``scipy.ndimage.convolve1d``'s view of a convolution kernel: the reversed weights and the
    branch its C loop takes (1 symmetric, -1 antisymmetric, 0 general; the same |difference| <=
    DBL_EPSILON test), so that :func:`_correlate_at` repeats its sums in its order."""
    w = np.ascontiguousarray(np.asarray(kernel, dtype=float)[::-1])
    n = len(w)
    h = n // 2
    if n % 2 == 0:
        return w, 0
    eps = np.finfo(float).eps
    if all(abs(w[h + i] - w[h - i]) <= eps for i in range(1, h + 1)):
        return w, 1
    if all(abs(w[h + i] + w[h - i]) <= eps for i in range(1, h + 1)):
        return w, -1
    return w, 0


@cached_jit()
def _correlate_at(x, col, c, w, kind):
    """``convolve1d`` of column ``col`` of ``x`` at row ``c`` (its support inside ``x``): the
    arithmetic of ``NI_Correlate1D`` (scipy/ndimage/src/ni_filters.c), term by term."""
    s1 = len(w) // 2
    s2 = len(w) - s1 - 1
    if kind > 0:
        acc = x[c, col] * w[s1]
        for j in range(-s1, 0):
            acc += (x[c + j, col] + x[c - j, col]) * w[s1 + j]
    elif kind < 0:
        acc = x[c, col] * w[s1]
        for j in range(-s1, 0):
            acc += (x[c + j, col] - x[c - j, col]) * w[s1 + j]
    else:
        acc = x[c + s2, col] * w[s1 + s2]
        for j in range(-s1, s2):
            acc += x[c + j, col] * w[s1 + j]
    return acc


@cached_jit()
def _centre(win, ws, ks, w1, k1, w2, k2, smooth, out):
    """:meth:`Differentiator.centre` of the window ``win`` (nw, q) into ``out`` (3, q) (smoothed,
    rate, acceleration at the centre); ``smooth`` (5, q) scratch: the smoothed centre +- 2."""
    mid = win.shape[0] // 2
    q = win.shape[1]
    for col in range(q):
        for i in range(5):
            smooth[i, col] = _correlate_at(win, col, mid - 2 + i, ws, ks)
        out[0, col] = smooth[2, col]
        out[1, col] = _correlate_at(smooth, col, 2, w1, k1)
        out[2, col] = _correlate_at(smooth, col, 2, w2, k2)


@cached_jit()
def _rows(cen, s2, s4, u, consts, rows, Y, Phi):
    """:func:`microgrip.regressors.regression_rows` of one sample from the centre ``cen`` (3, 4:
    smoothed, rate, acceleration of theta2, theta4, tau2, tau4) and its chain's ``s2, s4, u``
    (computed by numpy: its transcendental functions are the regression's), the same operations
    in the same order; ``consts`` = (I2, c2, k2, I4, c4, k4); writes ``Y`` (1, m), ``Phi`` (1, m, 2)."""
    ud = s2 * cen[1, 0] - s4 * cen[1, 1]
    for j in range(len(rows)):
        if rows[j] == 0:
            Y[0, j] = consts[0] * cen[2, 0] + consts[1] * cen[1, 0] + consts[2] * cen[0, 0] - cen[0, 2]
            Phi[0, j, 0] = -s2 * ud
            Phi[0, j, 1] = -s2 * u
        else:
            Y[0, j] = consts[3] * cen[2, 1] + consts[4] * cen[1, 1] + consts[5] * cen[0, 1] - cen[0, 3]
            Phi[0, j, 0] = s4 * ud
            Phi[0, j, 1] = s4 * u


@cached_jit()
def _advance(x, u, out, i_count, i_tau, i_win, i_est, zoh, ws, ks, w1, k1, w2, k2, smooth, cen):
    """The regression block's front end: ``out`` = ``x`` with one more sample (count, previous
    torque, the raw window slid by one sample, the held torque of :func:`held_torque`); once the
    window is full, its centre into ``cen`` (:func:`_centre`) and True."""
    for i in range(out.shape[0]):
        out[i] = x[i]
    count = x[i_count]
    if zoh and count > 0.0:  # the staircase's local average
        h2 = 0.5 * (u[2] + x[i_tau])
        h4 = 0.5 * (u[3] + x[i_tau + 1])
    else:
        h2 = u[2]
        h4 = u[3]
    out[i_count] = count + 1.0
    out[i_tau] = u[2]
    out[i_tau + 1] = u[3]
    for i in range(i_win, i_est - 4):
        out[i] = x[i + 4]
    out[i_est - 4] = u[0]
    out[i_est - 3] = u[1]
    out[i_est - 2] = h2
    out[i_est - 1] = h4
    nw = (i_est - i_win) // 4
    if count + 1.0 < nw:
        return False
    _centre(out[i_win:i_est].reshape(nw, 4), ws, ks, w1, k1, w2, k2, smooth, cen)
    return True


@cached_jit()
def _readout_row(W, C, out):
    """The history row of :func:`estimators.runner.history_frame` into ``out[:2 p]``: the estimate
    ``W[0]`` and the square roots of the variances ``C[0]`` (NaN where negative)."""
    p = W.shape[1]
    for j in range(p):
        out[j] = W[0, j]
        v = C[0, j, j]
        out[p + j] = math.sqrt(v) if v >= 0.0 else math.nan


def block_delay(estimator: Estimator | str, dt: float, differentiator: Differentiator | None = None) -> int:
    """Samples by which the block's output lags :func:`estimators.runner.run`'s history.

    Parameters
    ----------
    estimator : Estimator or str
        The estimator (or its registry name).
    dt : float
        Sample period, s.
    differentiator : Differentiator, optional
        Regression estimators: the filter (``Differentiator()`` by default).

    Returns
    -------
    int
        1 for state estimators (the output is the state's read-out), ``1 + M`` for regression
        estimators, ``M = differentiator.margin(dt)`` (the centred window's half and stencil).
    """
    est = create(estimator) if isinstance(estimator, str) else estimator
    if isinstance(est, RegressionEstimator):
        return 1 + (differentiator or Differentiator()).margin(number("block_delay: dt", dt, positive=True, unit="s"))
    return 1


# ---------------------------------------------------------------------------------------------
# The block
# ---------------------------------------------------------------------------------------------
def iosystem(estimator: Estimator | str, dt: float, gripper: GripperParams | None = None,
             calibration: Calibration | None = None, *, theta0: tuple[float, float] = (0.0, 0.0),
             differentiator: Differentiator | None = None, hold: str | None = None,
             name: str = "estimator") -> ct.NonlinearIOSystem:
    """An estimator as a discrete python-control block (see the module docstring).

    Parameters
    ----------
    estimator : Estimator or str
        A registered estimator's name (default settings) or an instance (cloned: the block does
        not touch it). Supported: ``rls``, ``kf``, ``window``, ``ng``, ``gradient``, ``ekf``, ``ukf``.
    dt : float
        Sample period, s: the block's timebase; must match the calibration's rate and the other
        blocks' timebase. To reproduce :func:`~estimators.runner.run` on a record, its
        ``record.dt`` (module docstring).
    gripper : GripperParams, optional
        The gripper constants the estimator believes; the paper's by default.
    calibration : Calibration, optional
        The source of settings left at ``None`` and of the torque hold of the regression
        (:func:`estimators.calibration.calibrate` of a pilot record). A block cannot calibrate
        itself from a record it has not seen yet.
    theta0 : (float, float)
        First measured (theta2, theta4), rad: state estimators' initial guess (as
        :func:`~estimators.runner.run` takes the record's first row). The block's context has no
        ``smooth_torque`` (module docstring, Timing).
    differentiator : Differentiator, optional
        Regression estimators: the smoothing filter (``Differentiator()`` by default).
    hold : {'zoh', 'linear', 'cubic'}, optional
        Regression estimators: the torque hold (:func:`microgrip.regressors.held_torque`); the
        calibration's, else 'zoh' (a digital controller's torque is held).
    name : str
        System name (the prefix of its signals in an interconnection).

    Returns
    -------
    control.NonlinearIOSystem
        Discrete (``dt``), inputs :data:`INPUTS`, outputs the parameters and ``<p>_std`` (SI).
        Its attribute ``x0`` is the initial state (the reset estimator's), and ``delay`` the
        output's lag behind :func:`~estimators.runner.run`'s history, samples
        (:func:`block_delay`).

    Raises
    ------
    SettingError
        Unknown estimator, one that cannot be a block, non-positive dt, dt that does not match
        the calibration.
    """
    est = create(estimator) if isinstance(estimator, str) else estimator
    if not isinstance(est, Estimator):
        raise SettingError(f"iosystem needs an estimators.Estimator or a registered name, got {show(estimator)}")
    est = est.clone()
    dt = number("iosystem: dt", dt, positive=True, unit="s")
    if not isinstance(name, str) or not name.strip():
        raise SettingError(f"iosystem: name must be a non-empty string (the prefix of its signals), got {show(name)}")
    g = gripper if gripper is not None else GripperParams()
    if not isinstance(g, GripperParams):
        raise SettingError(f"iosystem: gripper must be a GripperParams or None, got {show(gripper)}")
    if calibration is not None:
        if not isinstance(calibration, Calibration):
            raise SettingError(f"iosystem: calibration must be a Calibration or None, got {show(calibration)}")
        if not math.isclose(calibration.rate * dt, 1.0, rel_tol=_DT_RTOL):
            raise SettingError(f"iosystem: dt = {dt:g} s does not match the calibration's rate "
                               f"({calibration.rate:g} Hz, dt = {1.0 / calibration.rate:g} s)")
    if differentiator is not None and not isinstance(differentiator, Differentiator):
        raise SettingError(f"iosystem: differentiator must be a Differentiator or None, got {show(differentiator)}")
    est.reset(Context(gripper=g, dt=dt, theta0=tuple(theta0), calibration=calibration))
    packer = _packer(est)
    names = est.param_names
    p = len(names)
    outputs = [*names, *(f"{n}_std" for n in names)]
    if isinstance(est, RegressionEstimator):
        hold = hold if hold is not None else (calibration.hold if calibration is not None else "zoh")
        held_torque(np.zeros((1, 2)), hold)  # validates hold
        sys, x0 = _regression_block(est, packer, dt, g, differentiator or Differentiator(), hold, outputs, name)
    else:
        sys, x0 = _state_block(est, packer, dt, outputs, name)
    sys.x0 = x0
    sys.delay = block_delay(est, dt, differentiator)
    sys.estimator_name = est.name or type(est).__name__
    assert len(x0) == sys.nstates and 2 * p == sys.noutputs
    return sys


def _state_block(est: _Augmented, packer: AugmentedState, dt: float, outputs, name):
    p = len(outputs) // 2
    p2 = 2 * p
    x0 = np.concatenate([_readout(est), packer.pack()])

    def updfcn(t, x, u, params):
        # python-control's times increase and its inputs are float arrays: the unvalidated step
        u = np.asarray(u, dtype=float)
        packer.load(x[p2:])
        est._step(float(t), u[0:2], u[2:4])
        out = np.empty(p2 + packer.size)  # the new state (python-control keeps what it is given)
        _readout_row(est.estimate.reshape(1, p), est.covariance.reshape(1, p, p), out)
        packer.store(out[p2:])
        return out

    def outfcn(t, x, u, params):
        return x[:p2]

    states = [*(f"out_{o}" for o in outputs), *packer.names]
    return ct.nlsys(updfcn, outfcn, states=states, inputs=list(INPUTS), outputs=outputs, dt=dt, name=name), x0


def _regression_block(est, packer: _Packer, dt: float, g: GripperParams, diff: Differentiator, hold: str,
                      outputs, name):
    p = len(outputs) // 2
    p2 = 2 * p
    m = diff.margin(dt)
    nw = 2 * m + 1  # == window_samples + 4: the centre's rates need the smoothed centre +- 2
    # state: read-out (2p), samples seen, previous torque (2), the raw window (nw, 4) oldest first
    i_count, i_tau, i_win = p2, p2 + 1, p2 + 3
    i_est = i_win + 4 * nw
    x0 = np.concatenate([_readout(est), [0.0, 0.0, 0.0], np.zeros(4 * nw), packer.pack()])
    (ws, ks), (w1, k1), (w2, k2) = (_correlation_weights(k) for k in diff.centre_kernels(dt))
    smooth = np.empty((5, 4))
    cen = np.empty((3, 4))
    geometry = (g.d, g.l, g.th2_hat, g.th4_hat, g.u_hat)  # kinematics.chain's, in its order
    consts = np.array([g.I2, g.c2, g.k2, g.I4, g.c4, g.k4])
    rows = np.array(joint_rows(est.joints), dtype=np.int64)
    Y = np.empty((1, len(rows)))
    Phi = np.empty((1, len(rows), 2))
    zoh = hold == "zoh"
    step = packer.step
    assert i_est - i_win == 4 * nw

    def updfcn(t, x, u, params):
        x = np.asarray(x, dtype=float)
        out = np.empty(x.shape[0])  # the new state (python-control keeps what it is given)
        if _advance(x, np.asarray(u, dtype=float), out, i_count, i_tau, i_win, i_est, zoh, ws, ks, w1, k1, w2, k2,
                    smooth, cen):
            # numpy float64 scalars: the same ufunc loops (cos, sin, arctan2, sqrt) as the record's
            # arrays in run(), and IEEE arithmetic, at a fifth of the cost of 1-element arrays
            _, _, u_, s2, s4 = chain_core(cen[0, 0], cen[0, 1], *geometry)
            _rows(cen, s2, s4, u_, consts, rows, Y, Phi)
            packer.load(x[i_est:])
            res = step(est, Y, Phi)
            _readout_row(res.estimate, res.covariance, out)
            packer.store(out[i_est:])
        return out

    def outfcn(t, x, u, params):
        return x[:p2]

    states = [*(f"out_{o}" for o in outputs), "samples", "tau2_prev", "tau4_prev",
              *(f"window_{i}_{s}" for i in range(nw) for s in ("theta2", "theta4", "tau2", "tau4")), *packer.names]
    return ct.nlsys(updfcn, outfcn, states=states, inputs=list(INPUTS), outputs=outputs, dt=dt, name=name), x0


# ---------------------------------------------------------------------------------------------
# The loop: discrete gripper + digital safe grip + estimator
# ---------------------------------------------------------------------------------------------
def estimating_loop(block: ct.NonlinearIOSystem, ctrl, gripper: GripperParams | None = None, tissue=None, *,
                    dt: float, noise: np.ndarray | None = None, nsub: int | None = None) -> ct.InterconnectedSystem:
    """The discrete gripper, the digital safe grip and an estimator block, closed by ``control.interconnect``.

    Parameters
    ----------
    block : control.NonlinearIOSystem
        An :func:`iosystem` block of timebase ``dt``.
    ctrl : SafeGrip
        The safe grip (run as the digital law at ``dt``).
    gripper : GripperParams, optional
        The true gripper; the paper's by default.
    tissue : TissueModel, optional
        The sample (its parameters are python-control params of the loop); paper case 1 by default.
    dt : float
        Sample period, s.
    noise : numpy.ndarray, optional
        (n, 2) angle-sensor noise, rad, added at sample k to what the controller *and* the
        estimator read (the gripper's own outputs stay clean).
    nsub : int, optional
        Radau steps per sample of the gripper (its default by default).

    Returns
    -------
    control.InterconnectedSystem
        No inputs; outputs ``theta2, theta4`` (measured, rad), ``tau2, tau4`` (N m, held over the
        sample), ``u`` (m), ``force`` (N) and the block's outputs. State: gripper, safe grip,
        estimator, in that order; start it from ``[x_gripper, x_safe_grip, block.x0]`` (zeros and
        ``block.x0`` for the grip at rest).
    """
    from microgrip.controller import SafeGrip, _noise_source, _source, controller_system
    from microgrip.dynamics import gripper_system

    dt = number("estimating_loop: dt", dt, positive=True, unit="s")
    if not isinstance(block, ct.NonlinearIOSystem) or not hasattr(block, "x0"):
        raise SettingError(f"estimating_loop: block must be an estimators.iosystem(...), got {show(block)}")
    if not (isinstance(block.dt, float) and math.isclose(block.dt, dt, rel_tol=_DT_RTOL)):
        raise SettingError(f"estimating_loop: the estimator block's dt ({block.dt} s) does not match the loop's "
                           f"dt = {dt:g} s")
    if not isinstance(ctrl, SafeGrip):
        raise SettingError(f"estimating_loop: ctrl must be a SafeGrip, got {show(ctrl)}")
    bdt = block.dt
    plant = gripper_system(gripper, tissue, dt=bdt, nsub=nsub)
    parts = [plant, controller_system(ctrl, gripper, dt=bdt), _source(ctrl.reference, "th4_ref", bdt),
             _source(ctrl.excitation, "excitation", bdt), block]
    bn = block.name
    th2 = [["safe_grip.theta2", "gripper.theta2"], [f"{bn}.theta2", "gripper.theta2"]]
    th4 = [["safe_grip.theta4", "gripper.theta4"], [f"{bn}.theta4", "gripper.theta4"]]
    outlist = ["gripper.theta2", "gripper.theta4"]
    if noise is not None:
        table = np.asarray(noise, dtype=float)
        if table.ndim != 2 or table.shape[1] != 2 or not np.isfinite(table).all():
            raise SettingError(f"estimating_loop: noise must be finite, of shape (n, 2), got shape {table.shape}")
        parts.append(_noise_source(table, bdt))
        for c in th2:
            c.append("angle_noise.theta2_noise")
        for c in th4:
            c.append("angle_noise.theta4_noise")
        outlist = [["gripper.theta2", "angle_noise.theta2_noise"], ["gripper.theta4", "angle_noise.theta4_noise"]]
    connections = [
        ["gripper.tau2", "safe_grip.tau2"], ["gripper.tau4", "safe_grip.tau4"], *th2, *th4,
        [f"{bn}.tau2", "safe_grip.tau2"], [f"{bn}.tau4", "safe_grip.tau4"],
        ["safe_grip.th4_ref", "th4_ref_source.th4_ref"], ["safe_grip.excitation", "excitation_source.excitation"],
    ]
    outlist += ["safe_grip.tau2", "safe_grip.tau4", "gripper.u", "gripper.force",
                *(f"{bn}.{o}" for o in block.output_labels)]
    names = ["theta2", "theta4", "tau2", "tau4", "u", "force", *block.output_labels]
    return ct.interconnect(parts, connections=connections, inplist=[], outlist=outlist, outputs=names,
                           name="estimating_loop")
