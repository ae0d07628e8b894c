"""The RLS covariance over the probe grid: SPD at every step, never above P0 with the guard on.

54 points: P0 in {1e4, 1e12, 1e20} x lambda in {0.95, 0.99, 1} x regressor scale (SI) in
{1e-12, 1e-6, 1} x {at rest, constant excitation}, 1e5 samples each, both joints stacked (their
rows parallel, as in the gripper). Every step of the batch history is checked, in SI units, as a
user would: finite, symmetric, Cholesky succeeds, both eigenvalues positive.
"""

import itertools

import numpy as np
import pytest

from estimators import Context
from estimators.rls import ForgettingFactorRLS
from microgrip.params import GripperParams

CTX = Context(GripperParams(), 1e-4)
N = 100_000
W_TRUE = np.array([8.4e-6, 2.5e-3])  # paper case 1: c N s/m, k N/m
# Joint 1 and joint 2 rows are parallel (y1 = -s2 (u_dot, u) w, y2 = +s4 (u_dot, u) w), and the
# constant excitation has one direction: both exactly, in binary, or the rounding of the rows
# would itself carry information (~1e-13 of the prior per sample at p0 = 1e20, scale 1) about the
# direction the test expects to stay unexcited.
ROWS = np.array([-1.0, 0.5])
REST = slice(int(0.4 * N), int(0.7 * N))  # the stretch with phi = 0 in the at-rest record
DIRECTION = np.array([0.75, 0.5])  # the one regressor direction of the constant excitation
GRID = list(itertools.product([1e4, 1e12, 1e20], [0.95, 0.99, 1.0], [1e-12, 1e-6, 1.0], ["rest", "constant"]))


def record(kind, scale, seed=0):
    """(Y (N, 2), Phi (N, 2, 2)): at rest (u_dot = 0: phi = (0, u) with u constant, and phi = 0
    for a stretch) or a constant excitation (one fixed regressor direction); seeded noise."""
    rng = np.random.default_rng(seed)
    base = np.empty((N, 2))
    if kind == "rest":
        base[:] = (0.0, 1.0)
        base[REST] = 0.0
    else:
        base[:] = DIRECTION
    Phi = scale * ROWS[None, :, None] * base[:, None, :]
    Y = Phi @ W_TRUE + 1e-6 * scale * rng.standard_normal((N, 2))
    return Y, Phi


def run(p0, lam, scale, kind, guard):
    est = ForgettingFactorRLS(lam=lam, p0=p0, windup_guard=guard, joints="both", covariance="p")  # the U-D P itself
    est.reset(CTX)
    return est, est.run_batch(*record(kind, scale))


def assert_spd_every_step(P):
    assert np.isfinite(P).all(), "covariance not finite"
    np.testing.assert_array_equal(P[:, 0, 1], P[:, 1, 0])
    np.linalg.cholesky(P)  # raises LinAlgError at the first step that is not positive definite
    ev = np.linalg.eigvalsh(P)
    bad = np.flatnonzero(~(ev[:, 0] > 0))
    assert bad.size == 0, f"eigenvalue <= 0 at step {bad[0]}: {ev[bad[0]]}"
    return ev


@pytest.mark.parametrize("p0, lam, scale, kind", GRID)
def test_guard_on_spd_and_never_above_p0(p0, lam, scale, kind):
    est, res = run(p0, lam, scale, kind, guard=True)
    assert np.isfinite(res.estimate).all() and np.isfinite(res.residual).all()
    ev = assert_spd_every_step(res.covariance)
    # forgetting never makes the estimator less certain than its prior
    assert ev[:, 1].max() / p0 <= 1.0 + 1e-12
    np.testing.assert_array_equal(est.covariance, res.covariance[-1])
    P = res.covariance
    if kind == "rest":
        # u_dot = 0: nothing is learnt about c, and nothing about it is forgotten either
        np.testing.assert_allclose(P[:, 0, 0], p0, rtol=1e-14)
        np.testing.assert_array_equal(res.estimate[:, 0], 1e-9)
        # no data at all (phi = 0): the covariance does not move
        np.testing.assert_array_equal(P[REST], np.broadcast_to(P[REST.start - 1], P[REST].shape))
    else:
        # the direction orthogonal to the excitation keeps the prior's variance: up to what the
        # rounding of the U-D factors leaks into it, ~(2.2e-16 |h|)^2 of the prior per sample
        # (6e-9 after 1e5 samples of |h| = 1e10, the scaled regressor at p0 = 1e20, scale 1)
        ortho = np.array([-DIRECTION[1], DIRECTION[0]]) / np.hypot(*DIRECTION)
        np.testing.assert_allclose(np.einsum("i,nij,j->n", ortho, P, ortho), p0, rtol=1e-7)


@pytest.mark.parametrize("p0, lam, scale, kind", GRID)
def test_guard_off_finite_and_spd(p0, lam, scale, kind):
    est, res = run(p0, lam, scale, kind, guard=False)
    assert np.isfinite(res.estimate).all() and np.isfinite(res.residual).all()
    ev = assert_spd_every_step(res.covariance)
    assert ev[:, 1].max() <= 1.01e150  # exponential forgetting grows P by design: bounded, finite
    if lam == 1.0:
        assert ev[:, 1].max() / p0 <= 1.0 + 1e-12  # no forgetting: RLS only learns


@pytest.mark.parametrize("p0, scale, kind", [(1e12, 1e-6, "rest"), (1e20, 1.0, "constant")])
def test_without_forgetting_the_guard_changes_nothing(p0, scale, kind):
    _, on = run(p0, 1.0, scale, kind, guard=True)
    _, off = run(p0, 1.0, scale, kind, guard=False)
    np.testing.assert_array_equal(on.covariance, off.covariance)
    np.testing.assert_array_equal(on.estimate, off.estimate)
