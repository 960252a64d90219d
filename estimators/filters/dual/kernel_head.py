"""The packed head ``g`` of the compiled dual UKF, read by name: the sigma-point counts and weights and the dual
options, as the per-run kernel (:mod:`.kernel`) and the kernel across runs (:mod:`.kernel_soa`) both read them."""

from __future__ import annotations

from ...kernels._nb import njit
from ...kernels.layout import (G_CROSS, G_NS, G_NS2, G_OFF_WC, G_OFF_WC2, G_OFF_WM, G_OFF_WM2, G_PINNOV_STATE,
                               G_RECURRENT)


@njit(inline="always")
def dual_weights(g):
    """``(Sx, Sp, Wm, Wc, Wm2, Wc2)``: the state and parameter filters' sigma-point counts and weights (views of
    ``g``), as both layouts' dual UKF steps read them."""
    Sx, Sp = int(g[G_NS]), int(g[G_NS2])
    om, oc, om2, oc2 = int(g[G_OFF_WM]), int(g[G_OFF_WC]), int(g[G_OFF_WM2]), int(g[G_OFF_WC2])
    return Sx, Sp, g[om:om + Sx], g[oc:oc + Sx], g[om2:om2 + Sp], g[oc2:oc2 + Sp]


@njit(inline="always")
def dual_flags(g):
    """``(recurrent, cross, pstate)``: the dual options packed in ``g`` (``DualOptions.recurrent``, ``.cross`` and
    ``.param_innovation == "state"``)."""
    return g[G_RECURRENT] != 0.0, g[G_CROSS] != 0.0, g[G_PINNOV_STATE] != 0.0
