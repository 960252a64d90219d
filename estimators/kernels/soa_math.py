"""Branch-free elementary functions for the structure-of-arrays kernels (:mod:`estimators.filters.joint.kernel_soa`,
:mod:`estimators.filters.dual.kernel_soa`), written so that LLVM vectorises a loop that calls them.

numba compiles ``math.exp`` / ``np.exp`` (and ``sin``, ``cos``) to calls of the C library's scalar functions
unless Intel's SVML is installed, and a loop with such a call does not vectorise; the SoA kernels run the runs of
a batch side by side in their innermost loops, so every function called there must be inlined straight-line code.
``atan2`` is :func:`estimators.kernels.elementary.atan2` (already branch-free).

* :func:`exp`: Cephes' ``exp`` (S. L. Moshier: ``x = k ln 2 + r`` with ``ln 2`` in two parts, ``exp(r) = 1 + 2 r
  P(r^2) / (Q(r^2) - r P(r^2))``), the power ``2^k`` built from its bits (:func:`~estimators.kernels._nb.pow2`); within 2 ulp of
  ``np.exp`` for ``|x| < 708`` (``tests/test_soa.py``). Above ``709.78`` it is ``inf``, below ``-708.39`` it is 0
  (``np.exp`` returns subnormal numbers down to ``-745.1``: the kernels' parameters are clipped to a factor
  ``1e4`` around their prior, far from either end), NaN stays NaN.
* :func:`sin_cos`: Cephes' ``sin`` / ``cos`` (range reduction by ``pi / 4`` in three parts, degree-5/6
  polynomials, the octant's sign and swap by selects); within 2 ulp of numpy's for ``|x| < 1e5`` (away from their
  zeros, where the error is an ulp of the argument's scale) and within 1e-8 absolute up to ``1e8`` (the kinematic model's heading); NaN for an infinite argument, as numpy.
"""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit, pow2, select

_LOG2E = 1.4426950408889634073599
_C1 = 6.93145751953125e-1
_C2 = 1.42860682030941723212e-6
_P0, _P1, _P2 = 1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1
_Q0, _Q1, _Q2, _Q3 = (3.00198505138664455042e-6, 2.52448340349684104192e-3, 2.27265548208155028766e-1,
                      2.00000000000000000009e0)
_MAXLOG = 709.782712893383973096
_MINLOG = -708.39641853226410622


@njit(inline="always")
def exp(x):
    """``exp(x)`` of a float without a branch or a library call (see the module docstring)."""
    xc = min(max(x, -708.0), 709.0)             # NaN: min/max give 708/709 here; put back below
    k = np.floor(_LOG2E * xc + 0.5)
    r = xc - k * _C1
    r = r - k * _C2
    rr = r * r
    px = r * ((_P0 * rr + _P1) * rr + _P2)
    e = px / ((((_Q0 * rr + _Q1) * rr + _Q2) * rr + _Q3) - px)
    e = 1.0 + 2.0 * e
    k1 = np.floor(0.5 * k)                    # 2^k as 2^k1 2^(k - k1): 2^1024 is not a double
    e = (e * pow2(k1)) * pow2(k - k1)
    e = select(x > _MAXLOG, math.inf, e)
    e = select(x < _MINLOG, 0.0, e)
    return select(math.isnan(x), x, e)


_DP1, _DP2, _DP3 = 7.85398125648498535156e-1, 3.77489470793079817668e-8, 2.69515142907905952645e-15
_4_PI = 1.27323954473516268615
_S0, _S1, _S2, _S3, _S4, _S5 = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
                                -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_K0, _K1, _K2, _K3, _K4, _K5 = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
                                2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


@njit(inline="always")
def sin_cos(x):
    """``(sin(x), cos(x))`` of a float without a branch or a library call (see the module docstring)."""
    ax = abs(x)
    j = np.floor(ax * _4_PI)
    j = j + (j - 2.0 * np.floor(0.5 * j))     # an odd octant: the next one (j even)
    yy = ax - j * _DP1
    yy = yy - j * _DP2
    yy = yy - j * _DP3
    zz = yy * yy
    ps = yy + yy * zz * (((((_S0 * zz + _S1) * zz + _S2) * zz + _S3) * zz + _S4) * zz + _S5)
    pc = 1.0 - 0.5 * zz + zz * zz * (((((_K0 * zz + _K1) * zz + _K2) * zz + _K3) * zz + _K4) * zz + _K5)
    q = j - 8.0 * np.floor(0.125 * j)         # the octant mod 8: 0, 2, 4, 6
    swap = (q == 2.0) | (q == 6.0)
    s = select(swap, pc, ps)
    c = select(swap, ps, pc)
    s = select(q >= 4.0, -s, s)
    c = select((q == 2.0) | (q == 4.0), -c, c)
    s = math.copysign(1.0, x) * s
    bad = ~(ax < math.inf)                      # inf or NaN
    return select(bad, math.nan, s), select(bad, math.nan, c)
