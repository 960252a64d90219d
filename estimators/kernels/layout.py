"""Packed layouts shared by the compiled kernels and their Python drivers.

The kernels take few, large arguments (every argument of a numba call costs interpreter time at
``B = 1``): per run a float state row ``[belief | dynamic float state]`` and an int state row, one
constant row (noise covariances, known parameters, parameter clip limits) and one global float vector
``g`` (sizes, options, sigma-point weights, health tables). The offsets below are those of ``g``'s
header and of the dynamic state; the belief layouts are per filter family (``estimators.kernels.*``).
"""

from __future__ import annotations

# --- g header (float64 vector); variable-length sections start at the offsets stored in it
G_NX, G_NZ, G_K, G_NTH, G_NU = 0, 1, 2, 3, 4
G_GAMMA, G_W, G_DIVW, G_MAXREJ = 5, 6, 7, 8
G_SWON, G_SWREL, G_SWHOLD = 9, 10, 11
G_SCALE, G_SCALE2, G_NS, G_NS2 = 12, 13, 14, 15
G_RECURRENT, G_CROSS, G_PINNOV_STATE, G_REDRAW = 16, 17, 18, 19
G_OFF_MC, G_OFF_IDX, G_OFF_WM, G_OFF_WC, G_OFF_WM2, G_OFF_WC2 = 20, 21, 22, 23, 24, 25
G_OFF_LOW, G_OFF_HIGH, G_OFF_GATE, G_LB = 26, 27, 28, 29
G_NREQ = 30          # the requested parameters (the first of k; the considered ones follow)
G_WLAGS, G_WHIGH, G_WW = 31, 32, 33   # the whiteness test's lags, bound and window (estimators.core.health)
G_HEADER = 34

# --- dynamic float state, after the belief (offsets relative to the start of the dynamic part)
# [qp (k) | t_run | nis_sum | switch_time | below_since | phi0 (k) | phi_tol (k) | nis_buf (W) | log_likelihood |
#  white_pos | white_filled | white_c ((lags + 1) * nz) | white_buf (Ww * nz: slot-major)]
DF_TRUN, DF_NISSUM, DF_SWT, DF_BELOW = 0, 1, 2, 3     # after qp
# --- dynamic int state: [filled, dof_sum, over_steps, reject_run, divergence, repairs, missing, rejected,
#     param_on | dof_buf (W)]
DI_FILLED, DI_DOFSUM, DI_OVER, DI_REJRUN, DI_DIV, DI_REPAIRS, DI_MISSING, DI_REJECTED, DI_PON = range(9)
DI_LEN = 9

# --- health outputs, rows of (T, 9, B) float / (T, 5, B) int / (T, 6, B) bool
HF_FIELDS = ("nis", "nis_mean", "nis_low", "nis_high", "switch_off_time", "ess", "whiteness", "whiteness_high",
             "log_likelihood")
HI_FIELDS = ("dof", "divergence", "repairs", "missing", "rejected")
HB_FIELDS = ("inconsistent", "overconfident", "underconfident", "diverged", "param_filter_on", "correlated")
NHF, NHI, NHB = len(HF_FIELDS), len(HI_FIELDS), len(HB_FIELDS)

# --- per-run status of a kernel call (B, 3) int: steps done, code, channel
ST_OK, ST_FALLBACK, ST_BAD_U, ST_INF_Z = 0, 1, 2, 3


def dyn_float_len(k: int, W: int, nz: int, Ww: int, lags: int) -> int:
    return k + 4 + 2 * k + W + 3 + (lags + 1) * nz + Ww * nz


def dyn_int_len(W: int) -> int:
    return DI_LEN + W


# --- the tyre laws of the full-layout kernels (:mod:`estimators.kernels.model_full`), the number they are told
LINEAR, MAGIC_FORMULA = 0, 1


def tyre_id(model) -> int:
    """The tyre law of a four-wheel :class:`~vehicle_env.models.VehicleModel` as the kernels number it."""
    return MAGIC_FORMULA if getattr(model, "tyre", "linear") == "magic-formula" else LINEAR
