"""Tissue models: the force of the sample along BC as a function of its deformation.

Every model is a frozen, validated dataclass in SI units and has a compiled counterpart in
:func:`force_core`, selected by a numeric model id (:mod:`microgrip.layout`):

=================  ==========================================  ==========================  =====
model              force F (N, tension positive)               parameters                  extra
=================  ==========================================  ==========================  =====
``kelvin-voigt``   F = c u_dot + k u                           c N s/m, k N/m              --
``hunt-crossley``  delta = -u; F = -max(0, delta^n (k + b      k N/m^n, b N s/m^(n+1),     --
                   delta_dot)) if delta > 0, else 0            n in [1, 2.5]
``zener``          F = k_e u + F_m,                            k_e, k_m N/m, c_m N s/m     F_m N
                   dF_m/dt = k_m u_dot - (k_m / c_m) F_m
=================  ==========================================  ==========================  =====

u (m) is the deformation u~ - u_hat (< 0 is compression), u_dot its rate (m/s). Hunt-Crossley
acts only in contact (delta > 0) and never pulls: it is the contact force of a viscoelastic
sphere. Zener (the standard linear solid) is a spring k_e in parallel with a Maxwell arm
(spring k_m in series with a dashpot c_m); its extra state is the arm's force F_m, zero when
relaxed. :class:`KelvinVoigt` is the paper's model, also known as :class:`microgrip.params.Tissue`.

:func:`force_core` is written so that complex arguments give complex-step derivatives: it
branches on real parts only, uses no ``max``/``abs`` on values, and computes delta^n as
exp(n log delta).
"""

from __future__ import annotations

from dataclasses import astuple, dataclass
from typing import ClassVar

import numpy as np
from numba.extending import register_jitable

from ._numba_cache import cached_jit
from .errors import SettingError
from .layout import (
    HC_B,
    HC_K,
    HC_N,
    KV_C,
    KV_K,
    MODEL_HC,
    MODEL_KV,
    MODEL_NAMES,
    MODEL_ZENER,
    ZE_CM,
    ZE_KE,
    ZE_KM,
)
from .validation import choice, number, show

__all__ = [
    "TissueModel",
    "KelvinVoigt",
    "HuntCrossley",
    "Zener",
    "MODELS",
    "tissue_model",
    "model_class",
    "force_core",
    "force_partials_core",
    "force_logp_partials_core",
]

#: Complex-step size (dimensionless: relative to the argument's scale). No subtraction takes
#: place, so there is no cancellation and any tiny value works.
CS_STEP = 1e-30


@register_jitable(inline="always")
def force_core(model_id, p, u, u_dot, xm):
    """Sample force and the rate of its extra state, for packed parameters ``p``.

    Parameters
    ----------
    model_id : int
        :data:`~microgrip.layout.MODEL_KV`, ``MODEL_HC`` or ``MODEL_ZENER``.
    p : array
        Packed parameters (:meth:`TissueModel.as_array`).
    u, u_dot : float or complex
        Deformation (m) and its rate (m/s); u < 0 is compression.
    xm : float or complex
        Extra state (Zener: F_m, N); ignored by the models without one.

    Returns
    -------
    (F, dxm) : force along BC (N, tension positive) and d(xm)/dt (N/s; 0 without extra state).
    Called with complex arguments (all of them), the imaginary parts carry a complex step.
    """
    if model_id == MODEL_HC:
        delta = -u
        if delta.real > 0.0:
            g = np.exp(p[HC_N] * np.log(delta)) * (p[HC_K] - p[HC_B] * u_dot)
            if g.real > 0.0:
                return -g, 0.0 * xm
        return 0.0 * u, 0.0 * xm
    if model_id == MODEL_ZENER:
        return p[ZE_KE] * u + xm, p[ZE_KM] * u_dot - (p[ZE_KM] / p[ZE_CM]) * xm
    return p[KV_C] * u_dot + p[KV_K] * u, 0.0 * xm


@register_jitable
def force_logp_partials_core(model_id, p, pcx, u, u_dot, xm, n_logp, dfp, dgp):
    """dF/dlog p_j into ``dfp[j]``, d(dxm/dt)/dlog p_j into ``dgp[j]``, j < ``n_logp``, by complex steps.

    ``pcx`` is a complex work array of len(p). One kernel call per parameter.
    """
    for j in range(p.shape[0]):
        pcx[j] = complex(p[j], 0.0)
    uc = complex(u, 0.0)
    vc = complex(u_dot, 0.0)
    xc = complex(xm, 0.0)
    for j in range(n_logp):
        pcx[j] = complex(p[j], CS_STEP * p[j])  # d/dlog p = p d/dp
        f, g = force_core(model_id, pcx, uc, vc, xc)
        dfp[j] = f.imag / CS_STEP
        dgp[j] = g.imag / CS_STEP
        pcx[j] = complex(p[j], 0.0)


@register_jitable
def force_partials_core(model_id, p, pcx, u, u_dot, xm, n_extra, n_logp, dfp, dgp):
    """Force, extra-state rate and their partial derivatives by complex steps of :func:`force_core`.

    ``pcx`` is a complex work array of ``len(p)``. Returns ``(F, g, F_u, F_ud, F_x, g_u, g_ud,
    g_x)`` with g = d(xm)/dt, and writes dF/dlog p_j into ``dfp[j]`` and dg/dlog p_j into
    ``dgp[j]`` for j < ``n_logp`` (0 skips them). One call of the kernel per direction: 2 (+1 with
    an extra state) + ``n_logp``.
    """
    for j in range(p.shape[0]):
        pcx[j] = complex(p[j], 0.0)
    hu = CS_STEP * (abs(u) + 1e-12)
    hv = CS_STEP * (abs(u_dot) + 1e-12)
    hx = CS_STEP * (abs(xm) + 1e-12)
    uc = complex(u, 0.0)
    vc = complex(u_dot, 0.0)
    xc = complex(xm, 0.0)
    f, g = force_core(model_id, pcx, complex(u, hu), vc, xc)
    f_u = f.imag / hu
    g_u = g.imag / hu
    f0 = f.real
    g0 = g.real
    f, g = force_core(model_id, pcx, uc, complex(u_dot, hv), xc)
    f_v = f.imag / hv
    g_v = g.imag / hv
    f_x = 0.0
    g_x = 0.0
    if n_extra > 0:
        f, g = force_core(model_id, pcx, uc, vc, complex(xm, hx))
        f_x = f.imag / hx
        g_x = g.imag / hx
    if n_logp > 0:
        force_logp_partials_core(model_id, p, pcx, u, u_dot, xm, n_logp, dfp, dgp)
    return f0, g0, f_u, f_v, f_x, g_u, g_v, g_x


@cached_jit()
def _force_many(model_id, p, u, u_dot, xm, f_out, g_out):
    for i in range(u.shape[0]):
        f, g = force_core(model_id, p, u[i], u_dot[i], xm[i])
        f_out[i] = f
        g_out[i] = g


#: Plausibility limits of a sample between micro-jaws (SI): beyond them the sample is no longer soft
#: tissue and the jaw dynamics become arbitrarily stiff. 1 N s/m is ~1e6 times the hinge damping
#: seen at the contact (c2 / l^2), 1e3 N/m ~1e4 times the hinge stiffness (k2 / l^2).
MAX_DAMPING = 1.0
MAX_STIFFNESS = 1e3


class TissueModel:
    """Base of the tissue models: packing, force evaluation, validation helpers.

    Subclasses are frozen dataclasses whose fields are the parameters, in packing order.
    """

    model: ClassVar[str]
    model_id: ClassVar[int]
    param_names: ClassVar[tuple[str, ...]]
    param_units: ClassVar[tuple[str, ...]]
    n_extra: ClassVar[int] = 0
    extra_names: ClassVar[tuple[str, ...]] = ()
    extra_units: ClassVar[tuple[str, ...]] = ()
    _label: ClassVar[str]

    def _check(self, name: str, value, **bounds) -> None:
        unit = self.param_units[self.param_names.index(name)]
        object.__setattr__(self, name, number(f"{self._label}.{name}", value, unit=unit, **bounds))

    def as_array(self) -> np.ndarray:
        """Packed parameters for the compiled kernels, in :attr:`param_names` order (SI)."""
        return np.array(astuple(self), dtype=float)

    def as_params(self) -> dict[str, float]:
        """python-control ``params`` (parameter name -> value, SI)."""
        return dict(zip(self.param_names, astuple(self), strict=True))

    @classmethod
    def from_array(cls, p) -> TissueModel:
        """The model with packed parameters ``p`` (validated)."""
        vals = np.asarray(p, dtype=float).ravel()
        if vals.shape != (len(cls.param_names),):
            raise SettingError(f"{cls._label}: expected {len(cls.param_names)} packed parameters "
                               f"{cls.param_names}, got {show(p)}")
        return cls(*vals.tolist())

    def force(self, u, u_dot, xm=None) -> tuple[np.ndarray, np.ndarray]:
        """Force (N, tension positive) and d(xm)/dt (N/s), vectorised over u (m), u_dot (m/s), xm (N)."""
        u, u_dot = np.broadcast_arrays(np.asarray(u, float), np.asarray(u_dot, float))
        x = np.zeros(u.shape) if xm is None else np.broadcast_to(np.asarray(xm, float), u.shape)
        shape = u.shape
        uf, vf, xf = (np.ascontiguousarray(a, dtype=float).ravel() for a in (u, u_dot, x))
        f = np.empty(uf.shape[0])
        g = np.empty(uf.shape[0])
        _force_many(self.model_id, self.as_array(), uf, vf, xf, f, g)
        return f.reshape(shape), g.reshape(shape)

    def energy(self, u, xm=None) -> np.ndarray:
        """Elastic energy stored in the sample, J (vectorised)."""
        raise NotImplementedError


@dataclass(frozen=True)
class KelvinVoigt(TissueModel):
    """Kelvin-Voigt sample (the paper's): spring k in parallel with damper c, F = c u_dot + k u.

    Parameters
    ----------
    c : float
        Sample damping, N s/m (the paper prints "N m s/rad"; the numbers are used as printed).
    k : float
        Sample stiffness, N/m (the paper prints "N m/rad").

    Notes
    -----
    Also available as :class:`microgrip.params.Tissue` (its historical name, which its error
    messages keep).
    """

    c: float
    k: float

    model: ClassVar[str] = "kelvin-voigt"
    model_id: ClassVar[int] = MODEL_KV
    param_names: ClassVar[tuple[str, ...]] = ("c", "k")
    param_units: ClassVar[tuple[str, ...]] = ("N s/m", "N/m")
    _label: ClassVar[str] = "Tissue"

    def __post_init__(self) -> None:
        self._check("c", self.c, positive=True, hi=MAX_DAMPING)
        self._check("k", self.k, positive=True, hi=MAX_STIFFNESS)

    def energy(self, u, xm=None) -> np.ndarray:
        return 0.5 * self.k * np.square(np.asarray(u, float))


@dataclass(frozen=True)
class HuntCrossley(TissueModel):
    """Hunt-Crossley contact: F = -max(0, delta^n (k + b delta_dot)) in contact, 0 without.

    The compression is delta = -u (m), its rate delta_dot = -u_dot (m/s). The force never pulls
    (no tension) and vanishes when contact is lost (delta <= 0).

    Parameters
    ----------
    k : float
        Contact stiffness, N/m^n.
    b : float
        Contact damping, N s/m^(n+1).
    n : float
        Exponent, in [1, 2.5] (1.5 for Hertzian contact of a sphere).
    """

    k: float
    b: float
    n: float

    model: ClassVar[str] = "hunt-crossley"
    model_id: ClassVar[int] = MODEL_HC
    param_names: ClassVar[tuple[str, ...]] = ("k", "b", "n")
    param_units: ClassVar[tuple[str, ...]] = ("N/m^n", "N s/m^(n+1)", "")
    _label: ClassVar[str] = "HuntCrossley"

    def __post_init__(self) -> None:
        self._check("k", self.k, positive=True, hi=1e15)
        self._check("b", self.b, positive=True, hi=1e20)
        self._check("n", self.n, lo=1.0, hi=2.5)

    def energy(self, u, xm=None) -> np.ndarray:
        delta = np.maximum(-np.asarray(u, float), 0.0)
        return self.k * delta ** (self.n + 1.0) / (self.n + 1.0)


@dataclass(frozen=True)
class Zener(TissueModel):
    """Standard linear solid: spring k_e in parallel with a Maxwell arm (spring k_m, dashpot c_m).

    F = k_e u + F_m with dF_m/dt = k_m u_dot - (k_m / c_m) F_m; F_m (N) is an extra state. A step
    in u relaxes the force from (k_e + k_m) u to k_e u with time constant c_m / k_m.

    Parameters
    ----------
    k_e : float
        Equilibrium (parallel) stiffness, N/m.
    k_m : float
        Maxwell-arm stiffness, N/m.
    c_m : float
        Maxwell-arm damping, N s/m.
    """

    k_e: float
    k_m: float
    c_m: float

    model: ClassVar[str] = "zener"
    model_id: ClassVar[int] = MODEL_ZENER
    param_names: ClassVar[tuple[str, ...]] = ("k_e", "k_m", "c_m")
    param_units: ClassVar[tuple[str, ...]] = ("N/m", "N/m", "N s/m")
    n_extra: ClassVar[int] = 1
    extra_names: ClassVar[tuple[str, ...]] = ("F_m",)
    extra_units: ClassVar[tuple[str, ...]] = ("N",)
    _label: ClassVar[str] = "Zener"

    def __post_init__(self) -> None:
        self._check("k_e", self.k_e, positive=True, hi=MAX_STIFFNESS)
        self._check("k_m", self.k_m, positive=True, hi=MAX_STIFFNESS)
        self._check("c_m", self.c_m, positive=True, hi=MAX_DAMPING)

    @property
    def relaxation_time(self) -> float:
        """c_m / k_m, s."""
        return self.c_m / self.k_m

    def energy(self, u, xm=None) -> np.ndarray:
        u = np.asarray(u, float)
        fm = np.zeros_like(u) if xm is None else np.asarray(xm, float)
        return 0.5 * self.k_e * np.square(u) + 0.5 * np.square(fm) / self.k_m


#: The registry: model name -> class (ids are the positions in layout.MODEL_NAMES).
MODELS: dict[str, type[TissueModel]] = {
    KelvinVoigt.model: KelvinVoigt,
    HuntCrossley.model: HuntCrossley,
    Zener.model: Zener,
}
assert tuple(MODELS) == MODEL_NAMES and all(MODELS[n].model_id == i for i, n in enumerate(MODEL_NAMES))


def model_class(model: str | int) -> type[TissueModel]:
    """The tissue class of a model name (``"zener"``) or numeric id."""
    if isinstance(model, (int, np.integer)) and not isinstance(model, bool):
        if 0 <= int(model) < len(MODEL_NAMES):
            return MODELS[MODEL_NAMES[int(model)]]
        raise SettingError(f"tissue model id must be one of {list(range(len(MODEL_NAMES)))}, got {show(model)}")
    return MODELS[choice("tissue model", model, MODEL_NAMES)]


def tissue_model(name: str, **params) -> TissueModel:
    """A tissue model by name, e.g. ``tissue_model("hunt-crossley", k=8.0, b=3e5, n=1.5)``."""
    cls = model_class(name)
    missing = [p for p in cls.param_names if p not in params]
    unknown = sorted(set(params) - set(cls.param_names))
    if missing or unknown:
        raise SettingError(f"tissue model {name!r} takes parameters {', '.join(cls.param_names)} "
                           f"(SI: {', '.join(cls.param_units)}); missing {missing}, unknown {unknown}")
    return cls(**params)
