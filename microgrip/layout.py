"""Layout of the packed parameter vectors that the compiled kernels read.

One place for every index: the gripper constants of :meth:`GripperParams.as_array`, the safe-grip
gains of :meth:`SafeGrip.as_array`, the tissue models' ids and packed parameters, and the
closed-loop constant array of :func:`microgrip._compiled.pack`. The kernels index plain float
arrays (numba freezes these module-level ints as compile-time constants), so a layout change
is made here and nowhere else.
"""

from __future__ import annotations

__all__ = [
    "GP_D", "GP_L", "GP_TH2H", "GP_TH4H", "GP_UHAT", "GP_I2", "GP_I4", "GP_K2", "GP_K4", "GP_C2", "GP_C4",
    "GP_CTH2", "GP_STH2", "GP_CTH4", "GP_STH4", "N_GP", "GP_NAMES",
    "CP_KP", "CP_KI", "CP_TT", "CP_TAUMAX", "CP_UMIN", "CP_KG", "CP_WF", "N_CP",
    "MODEL_KV", "MODEL_HC", "MODEL_ZENER", "MODEL_NAMES", "MODEL_N_PARAMS", "MODEL_N_EXTRA",
    "KV_C", "KV_K", "HC_K", "HC_B", "HC_N", "ZE_KE", "ZE_KM", "ZE_CM", "MAX_PARAMS", "MAX_EXTRA",
    "N_JAW", "PK_C", "PK_K", "PK_MODE", "PK_KIND_A", "PK_LEN_A", "PK_KIND_B", "PK_LEN_B", "PK_HEAD",
]

# --- GripperParams.as_array() ------------------------------------------------------------------
#: d (m), l (m), th2_hat, th4_hat (rad), u_hat (m), I2, I4 (kg m^2), k2, k4 (N m/rad), c2, c4 (N m s/rad),
#: then derived: cos th2_hat, sin th2_hat, cos th4_hat, sin th4_hat (the compiled kinematics read them
#: instead of calling cos/sin of the neutral angles at every evaluation).
GP_D, GP_L, GP_TH2H, GP_TH4H, GP_UHAT, GP_I2, GP_I4, GP_K2, GP_K4, GP_C2, GP_C4 = range(11)
GP_CTH2, GP_STH2, GP_CTH4, GP_STH4 = range(11, 15)
N_GP = 15
GP_NAMES = ("d", "l", "th2_hat", "th4_hat", "u_hat", "I2", "I4", "k2", "k4", "c2", "c4",
            "cos_th2_hat", "sin_th2_hat", "cos_th4_hat", "sin_th4_hat")

# --- SafeGrip.as_array() -----------------------------------------------------------------------
#: kp (N m/rad), ki (N m/(rad s)), tracking time (s), tau_max (N m), u_min (m), guard gain (N m/m),
#: filter corner (rad/s)
CP_KP, CP_KI, CP_TT, CP_TAUMAX, CP_UMIN, CP_KG, CP_WF = range(7)
N_CP = 7

# --- tissue models -----------------------------------------------------------------------------
MODEL_KV, MODEL_HC, MODEL_ZENER = 0, 1, 2
MODEL_NAMES = ("kelvin-voigt", "hunt-crossley", "zener")
#: Packed parameters per model (indexed by model id) and extra states (Zener's Maxwell force F_m).
MODEL_N_PARAMS = (2, 3, 3)
MODEL_N_EXTRA = (0, 0, 1)
#: Kelvin-Voigt: c (N s/m), k (N/m).
KV_C, KV_K = 0, 1
#: Hunt-Crossley: k (N/m^n), b (N s/m^(n+1)), n (-).
HC_K, HC_B, HC_N = 0, 1, 2
#: Zener (standard linear solid): k_e, k_m (N/m), c_m (N s/m).
ZE_KE, ZE_KM, ZE_CM = 0, 1, 2
MAX_PARAMS = 3
MAX_EXTRA = 1

#: Jaw states theta2, theta4 (rad), theta2_dot, theta4_dot (rad/s); tissue extra states follow.
N_JAW = 4

# --- _compiled.pack(): closed-loop constants -----------------------------------------------------
#: head: c, k, mode, signal a (kind, length), signal b (kind, length); then gp, cp, p_a, p_b.
PK_C, PK_K, PK_MODE, PK_KIND_A, PK_LEN_A, PK_KIND_B, PK_LEN_B = range(7)
PK_HEAD = 7
