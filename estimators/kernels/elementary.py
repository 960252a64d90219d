"""Elementary functions for the compiled kernels that the C library makes slow.

``atan2``: the four-wheel model's slip angles take two ``atan2`` per evaluation of its ODE, eight per RK4
step, and every sigma point and particle takes a step. glibc's ``atan2`` (what ``math.atan2`` and
``np.arctan2`` compile to in numba) took about 22 ns per call on the project's 2-core Xeon, a third of a
joint UKF step's time at large batch; numpy's own ``arctan2`` loop is SIMD-vectorised (about 2 ns per
element) and XLA's is too, which is why the per-run kernels lost to both at large batch.

This ``atan2`` is Cephes' ``atan`` (S. L. Moshier: range reduction at ``tan(3 pi / 8)`` and ``0.66``, a
degree 4/5 rational approximation, the ``MOREBITS`` correction) of ``|y| / |x|``, the reduced argument
formed from ``|x|`` and ``|y|`` with one division, and the quadrant set from the signs of ``x`` and ``y``;
written without branches (:func:`~estimators.kernels._nb.select`), so that LLVM vectorises it in a loop over
independent points and numba types it as one block (every inlined copy is typed again: with Python's
conditional expressions it had 30 blocks, and the four-wheel model's point step, which inlines eight, took
6 s to compile). Measured
against ``np.arctan2`` over ``|y|, |x|`` from ``1e-6`` to ``1e3`` (``tests/test_compiled.py``): at most 2 ulp;
2.2 ns per call in a vectorised loop, 3 ns scalar. Special values as
``np.arctan2`` for zeros of either sign, NaN and a single infinity; ``(+-inf, +-inf)`` gives NaN (numpy: a
multiple of ``pi / 4``), which a kernel treats as any non-finite result: the numpy reference does that step.
"""

from __future__ import annotations

import math

from ._nb import njit, select

_T3P8 = 2.41421356237309504880          # tan(3 pi / 8)
_MOREBITS = 6.123233995736765886130e-17  # pi / 2 = 1.570796... + MOREBITS (the bits a double drops)
_P0, _P1, _P2, _P3, _P4 = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
                           -1.228866684490136173410e2, -6.485021904942025371773e1)
_Q0, _Q1, _Q2, _Q3, _Q4 = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
                           4.853903996359136964868e2, 1.945506571482613964425e2)
_PI, _PI_2, _PI_4 = math.pi, math.pi / 2.0, math.pi / 4.0


@njit(inline="always")
def atan2(y, x):
    """``atan2(y, x)`` of two floats, within 2 ulp of ``np.arctan2`` (see the module docstring)."""
    ay, ax = abs(y), abs(x)
    big = ay > _T3P8 * ax                   # atan(|y| / |x|) = pi / 2 - atan(|x| / |y|)
    mid = ay > 0.66 * ax                    #                 = pi / 4 + atan((|y| - |x|) / (|y| + |x|))
    xr = select(big, -ax, select(mid, ay - ax, ay)) / select(big, ay, select(mid, ay + ax, ax))
    y0 = select(big, _PI_2, select(mid, _PI_4, 0.0))
    mb = select(big, _MOREBITS, select(mid, 0.5 * _MOREBITS, 0.0))
    z = xr * xr
    p = (((_P0 * z + _P1) * z + _P2) * z + _P3) * z + _P4
    q = ((((z + _Q0) * z + _Q1) * z + _Q2) * z + _Q3) * z + _Q4
    a = y0 + ((xr * (z * p / q) + xr) + mb)         # atan(|y| / |x|) in [0, pi / 2]
    a = select((y == 0.0) & (x == x), 0.0, a)       # 0 / 0 (and y = 0 with x = +-inf): the zero or pi
    a = select(math.copysign(1.0, x) < 0.0, _PI - a, a)     # x < 0 or x = -0: the left half plane
    return math.copysign(a, y)
