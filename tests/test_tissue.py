"""Tissue models: validation, registry, force laws, complex-step partials, Zener relaxation."""

import math

import numba
import numpy as np
import pytest
import scipy.integrate

from microgrip.errors import SettingError
from microgrip.layout import MODEL_HC, MODEL_KV, MODEL_NAMES, MODEL_ZENER
from microgrip.params import PAPER_CASES, Tissue, TissueSchedule
from microgrip.tissue import (
    MODELS,
    HuntCrossley,
    KelvinVoigt,
    Zener,
    force_core,
    force_partials_core,
    model_class,
    tissue_model,
)

rng = np.random.default_rng(11)
KV = KelvinVoigt(c=8.4e-6, k=2.5e-3)
HC = HuntCrossley(k=8.0, b=3e5, n=1.5)  # F ~ 2.5e-10 N at 1e-7 m, like KV case 1
ZE = Zener(k_e=2.5e-3, k_m=5e-3, c_m=1.7e-5)  # relaxation time 3.4 ms
ALL = (KV, HC, ZE)


# --- construction, validation, registry ------------------------------------------------------
@pytest.mark.parametrize("cls, kwargs, word", [
    (KelvinVoigt, {"c": -1.0, "k": 1.0}, "Tissue.c"),
    (HuntCrossley, {"k": 1.0, "b": math.nan, "n": 1.5}, "HuntCrossley.b"),
    (HuntCrossley, {"k": 1.0, "b": 1.0, "n": 3.0}, "HuntCrossley.n"),
    (HuntCrossley, {"k": 1.0, "b": 1.0, "n": 0.9}, "HuntCrossley.n"),
    (Zener, {"k_e": 1.0, "k_m": 0.0, "c_m": 1.0}, "Zener.k_m"),
    (Zener, {"k_e": "stiff", "k_m": 1.0, "c_m": 1.0}, "Zener.k_e"),
])
def test_bad_parameters_name_the_field(cls, kwargs, word):
    with pytest.raises(SettingError, match=word):
        cls(**kwargs)


def test_registry_and_packing():
    assert tuple(MODELS) == MODEL_NAMES
    assert Tissue is KelvinVoigt and isinstance(PAPER_CASES[2], KelvinVoigt)
    for tis in ALL:
        assert model_class(tis.model) is type(tis) and model_class(tis.model_id) is type(tis)
        assert tissue_model(tis.model, **tis.as_params()) == tis
        assert type(tis).from_array(tis.as_array()) == tis
        assert len(tis.as_array()) == len(tis.param_names)
    assert (KV.model_id, HC.model_id, ZE.model_id) == (MODEL_KV, MODEL_HC, MODEL_ZENER)
    assert (KV.n_extra, HC.n_extra, ZE.n_extra) == (0, 0, 1)
    assert ZE.relaxation_time == pytest.approx(3.4e-3)
    with pytest.raises(SettingError, match="tissue model"):
        tissue_model("maxwell", k=1.0)
    with pytest.raises(SettingError, match="missing"):
        tissue_model("zener", k_e=1.0, k_m=1.0)


def test_schedule_takes_any_one_model():
    s = TissueSchedule.switch(ZE, Zener(1e-3, 1e-3, 1e-5), at=0.5)
    assert s.model == "zener"
    np.testing.assert_array_equal(s.parameters([0.1, 0.7]), [ZE.as_array(), [1e-3, 1e-3, 1e-5]])
    with pytest.raises(SettingError, match="parameters"):
        s.values([0.1])
    with pytest.raises(SettingError, match="mixes tissue models"):
        TissueSchedule.switch(KV, HC, at=0.5)
    c, k = TissueSchedule.constant(KV).values([0.0, 1.0])
    assert list(c) == [KV.c, KV.c] and list(k) == [KV.k, KV.k]


# --- force laws --------------------------------------------------------------------------------
def test_kelvin_voigt_force_is_the_papers():
    u, ud = rng.normal(0, 1e-6, 50), rng.normal(0, 1e-3, 50)
    f, g = KV.force(u, ud)
    np.testing.assert_allclose(f, KV.c * ud + KV.k * u, rtol=1e-15)
    assert np.all(g == 0.0)


def test_hunt_crossley_zero_without_contact_and_never_tensile():
    u = rng.uniform(-2e-6, 2e-6, 2000)
    ud = rng.normal(0, 1e-2, 2000)  # fast enough to separate: k - b u_dot < 0 for |ud| > 2.7e-5
    f, _ = HC.force(u, ud)
    assert np.all(f <= 0.0)  # compression only
    assert np.all(f[u >= 0.0] == 0.0)  # no contact, no force
    delta, ddot = -u, -ud
    g = np.maximum(delta, 0.0) ** HC.n * (HC.k + HC.b * ddot)
    inside = (delta > 0) & (g > 0)
    np.testing.assert_allclose(f[inside], -g[inside], rtol=1e-12)
    assert np.all(f[(delta > 0) & (g <= 0)] == 0.0)  # separating faster than the sample recovers
    assert inside.sum() > 300 and ((delta > 0) & (g <= 0)).sum() > 300  # both branches tested


def test_zener_force_and_state_rate():
    u, ud, fm = 3e-7, -2e-4, 1e-10
    f, g = ZE.force(u, ud, fm)
    assert f == pytest.approx(ZE.k_e * u + fm, rel=1e-15)
    assert g == pytest.approx(ZE.k_m * ud - ZE.k_m / ZE.c_m * fm, rel=1e-15)


def test_zener_relaxation_after_a_step_in_u():
    # u ramps to u0 in 1e-4 relaxation times, then holds: F jumps to (k_e + k_m) u0 and decays to
    # k_e u0 with time constant c_m / k_m
    u0, tr, tau_r = -1e-7, 3.4e-7, ZE.relaxation_time
    p = ZE.as_array()

    def rhs(t, y):
        ud = u0 / tr if t < tr else 0.0
        u = u0 * min(t / tr, 1.0)
        return [force_core(MODEL_ZENER, p, u, ud, y[0])[1]]

    ramp = scipy.integrate.solve_ivp(rhs, (0.0, tr), [0.0], method="Radau", rtol=1e-12, atol=1e-24)
    t = np.linspace(tr, 10 * tau_r, 200)
    sol = scipy.integrate.solve_ivp(rhs, (tr, t[-1]), ramp.y[:, -1], method="Radau", t_eval=t, rtol=1e-11,
                                    atol=1e-24)
    f = ZE.k_e * u0 + sol.y[0]
    expected = ZE.k_e * u0 + ZE.k_m * u0 * np.exp(-(t - tr / 2) / tau_r)  # ramp centred at tr/2
    np.testing.assert_allclose(f, expected, rtol=1e-6)
    assert f[0] == pytest.approx((ZE.k_e + ZE.k_m) * u0, rel=1e-4)
    assert f[-1] == pytest.approx(ZE.k_e * u0, rel=1e-4)
    # the fitted time constant of F - k_e u0
    slope = np.polyfit(t, np.log(sol.y[0] / (ZE.k_m * u0)), 1)[0]
    assert -1.0 / slope == pytest.approx(tau_r, rel=1e-6)


# --- complex-step partials -------------------------------------------------------------------
@numba.njit(cache=False)
def _partials(model_id, p, u, ud, xm, n_extra):
    pcx = np.zeros(p.shape[0], dtype=np.complex128)
    dfp = np.zeros(p.shape[0])
    dgp = np.zeros(p.shape[0])
    out = force_partials_core(model_id, p, pcx, u, ud, xm, n_extra, p.shape[0], dfp, dgp)
    return np.array(out), dfp, dgp


@pytest.mark.parametrize("tis", ALL, ids=lambda t: t.model)
def test_complex_step_partials_match_central_differences(tis):
    p = tis.as_array()
    point = (-2e-7, 3e-5, 4e-10)  # in contact, compressing slowly (both HC factors active)
    got, dfp, dgp = _partials(tis.model_id, p, *point, tis.n_extra)

    def fg(u, ud, xm, q):
        return np.array(force_core(tis.model_id, q, u, ud, xm))

    base = fg(*point, p)
    np.testing.assert_array_equal(got[:2], base)
    for k, (name, scale) in enumerate((("u", 1e-7), ("u_dot", 1e-5), ("xm", 1e-10))):
        d = 1e-6 * scale
        e = np.zeros(3)
        e[k] = d
        num = (fg(*(np.add(point, e)), p) - fg(*(np.subtract(point, e)), p)) / (2 * d)
        ana = got[[2 + k, 5 + k]] if k < 2 or tis.n_extra else np.zeros(2)
        if k == 2 and not tis.n_extra:
            continue
        np.testing.assert_allclose(ana, num, rtol=1e-7, atol=1e-9 * np.abs(num).max() + 1e-300, err_msg=name)
    for j in range(len(p)):
        d = 1e-6
        qp, qm = p.copy(), p.copy()
        qp[j] *= math.exp(d)
        qm[j] *= math.exp(-d)
        num = (fg(*point, qp) - fg(*point, qm)) / (2 * d)
        np.testing.assert_allclose([dfp[j], dgp[j]], num, rtol=1e-7, atol=1e-9 * np.abs(num).max() + 1e-300)
