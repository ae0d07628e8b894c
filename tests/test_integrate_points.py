"""integrate.step_points_core: the sigma points of a UKF in one call, sharing the mean's Newton matrices."""

import numpy as np
import pytest

from microgrip import integrate as I
from microgrip.params import PAPER_CASES, GripperParams
from microgrip.tissue import Zener

GP = GripperParams().as_array()
H = 1e-4


def _points(tis, spread_logp, seed=0, m=13):
    """m states and parameter sets around a squeezed, moving state (scaled units of default_scale)."""
    rng = np.random.default_rng(seed)
    p = tis.as_array()
    sc = I.default_scale(tis.model_id, p, GP)
    nx = len(sc)
    x = np.array([-3e-4, -1e-4, 0.3, -0.2, 1e-9][:nx]) / sc
    Y = x + rng.normal(0.0, 3.0, (m, nx))
    Y[0] = x
    Pp = p * np.exp(rng.normal(0.0, spread_logp, (m, len(p))))
    Pp[0] = p
    if tis.model == "zener":
        Pp = np.clip(Pp, 1e-12, 1e2)
    return Y, Pp, sc


def _alone(Y, Pp, tp, nsub, model_id, sc):
    out = Y.copy()
    for i in range(len(Y)):
        ws = I.make_workspace(Y.shape[1], Pp.shape[1])
        S = np.zeros((Y.shape[1], Y.shape[1] + Pp.shape[1]))
        assert I.step_core(out[i], tp, H, nsub, model_id, Pp[i], GP, sc, I.SENS_NONE, S, ws) == I.STATUS_OK
    return out


@pytest.mark.parametrize("name, tis, spread", [("case1", PAPER_CASES[1], 0.01), ("case2", PAPER_CASES[2], 0.3),
                                                ("case3", PAPER_CASES[3], 2.0),
                                                ("zener", Zener(k_e=2.5e-3, k_m=5e-3, c_m=1.7e-5), 0.1)])
@pytest.mark.parametrize("nsub", [1, 3])
def test_rows_equal_their_own_steps(name, tis, spread, nsub):
    Y, Pp, sc = _points(tis, spread)
    nx, n_p = Y.shape[1], Pp.shape[1]
    tp = I.torque_poly(1, np.array([[-1e-10, 2e-11], [-1.2e-10, 0.0]]), 0)
    want = _alone(Y, Pp, tp, nsub, tis.model_id, sc)
    ws, ws_row = I.make_workspace(nx, n_p), I.make_workspace(nx, n_p)
    status = np.full(len(Y), -1, dtype=np.int64)
    # twice: the second call starts from the kept matrices and predictor (of the same interval here)
    for _ in range(2):
        got = Y.copy()
        failed = I.step_points_core(got, Pp, tp, H, nsub, tis.model_id, GP, sc, ws, ws_row, np.zeros((3, nx)),
                                    status)
        assert failed == 0 and np.all(status == I.STATUS_OK)
        # the same Radau solution to the Newton tolerance (1e-9 in scaled units), whatever the start
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)
    stats = I.workspace_stats(ws_row)
    assert stats["steps"] == 2 * (len(Y) - 1) * nsub


def test_rows_share_the_means_matrices():
    tis = PAPER_CASES[1]
    Y, Pp, sc = _points(tis, 1e-3)
    nx, n_p = Y.shape[1], Pp.shape[1]
    tp = I.torque_poly(0, np.array([[-1e-10, 0.0]]), 0)
    ws, ws_row = I.make_workspace(nx, n_p), I.make_workspace(nx, n_p)
    status = np.zeros(len(Y), dtype=np.int64)
    I.step_points_core(Y.copy(), Pp, tp, H, 1, tis.model_id, GP, sc, ws, ws_row, np.zeros((3, nx)), status)
    assert I.workspace_stats(ws)["factorisations"] == 1
    assert I.workspace_stats(ws_row)["factorisations"] == 0  # close points: row 0's matrices converge


def test_shape_mismatch_is_a_status_not_a_crash():
    tis = PAPER_CASES[1]
    Y, Pp, sc = _points(tis, 0.0)
    status = np.zeros(len(Y), dtype=np.int64)
    wrong = I.make_workspace(5, 3)
    n = I.step_points_core(Y, Pp, np.zeros((4, 2)), H, 1, tis.model_id, GP, sc, I.make_workspace(4, 2), wrong,
                           np.zeros((3, 4)), status)
    assert n == len(Y) and np.all(status == I.STATUS_SHAPE)
