"""Small dense linear algebra of the Gaussian updates across runs, for the structure-of-arrays kernels.

The functions of :mod:`estimators.kernels.linalg` (one filter at a time) with a last axis over the runs of a
chunk: a matrix ``(n, m, C)``, a vector ``(n, C)``, sigma points ``(S, n, C)``; ``nc <= C`` runs are used. Every
loop over the runs is innermost and branch-free (:func:`~estimators.kernels._nb.select`), so LLVM vectorises it.

Failures are not branches either: where the per-run kernel would stop (a Cholesky pivot that is not positive, a
singular innovation covariance) these functions set ``bad[c] = 1`` and go on with whatever numbers result; the
kernel then hands the step to the numpy reference (:mod:`estimators.filters.joint.kernel_soa`). The innovation
covariances are solved with a Cholesky factorisation (they are symmetric positive definite; the reference uses
LAPACK's LU, the same numbers to rounding): one that is not positive definite also hands the step to the
reference, which then does what it does with it.
"""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit, select


@njit
def cholesky(A, scale, L, bad, nc):
    """Lower Cholesky factor of ``scale * A`` (``A (n, n, C)``) into ``L``; ``bad[c] = 1`` where a pivot is not
    positive (LAPACK's ``potrf`` fails)."""
    n = A.shape[0]
    for j in range(n):
        for i in range(j, n):           # the pivot (i = j) first: the column below divides by it
            for c in range(nc):
                L[i, j, c] = scale * A[i, j, c]
            for k in range(j):
                for c in range(nc):
                    L[i, j, c] -= L[i, k, c] * L[j, k, c]
            if i == j:
                for c in range(nc):
                    s = L[j, j, c]
                    bad[c] = select(s > 0.0, bad[c], 1.0)
                    L[j, j, c] = math.sqrt(s)
            else:
                for c in range(nc):
                    L[i, j, c] = L[i, j, c] / L[j, j, c]
        for i in range(j):
            for c in range(nc):
                L[i, j, c] = 0.0


@njit
def sigma_points(x, P, scale, out, L, bad, nc):
    """``out[:2n+1, :n]`` = ``[x, x + L_i, x - L_i]`` with ``L`` the lower Cholesky factor of ``scale P`` (``x (n,
    C)``, ``P (n, n, C)``, ``L (n, n, C)`` scratch); ``bad[c] = 1`` where the Cholesky fails."""
    n = x.shape[0]
    cholesky(P, scale, L, bad, nc)
    for j in range(n):
        for c in range(nc):
            out[0, j, c] = x[j, c]
    for i in range(n):
        for j in range(n):
            for c in range(nc):
                out[1 + i, j, c] = x[j, c] + L[j, i, c]
                out[1 + n + i, j, c] = x[j, c] - L[j, i, c]


@njit
def unscented_transform(s, m, Wm, Wc, mean, cov, nc):
    """Weighted mean ``(m, C)`` and covariance ``(m, m, C)`` of the first ``m`` components of the points ``s (S, >= m,
    C)`` (the per-run kernel's order of additions: over the points, in order)."""
    S = Wm.shape[0]
    for j in range(m):
        for c in range(nc):
            mean[j, c] = 0.0
    for i in range(S):
        w = Wm[i]
        for j in range(m):
            for c in range(nc):
                mean[j, c] += w * s[i, j, c]
    for a in range(m):
        for b in range(a, m):
            for c in range(nc):
                cov[a, b, c] = 0.0
    for i in range(S):
        w = Wc[i]
        for a in range(m):
            for b in range(a, m):
                for c in range(nc):
                    cov[a, b, c] += ((s[i, a, c] - mean[a, c]) * w) * (s[i, b, c] - mean[b, c])
    for a in range(m):
        for b in range(a + 1, m):
            for c in range(nc):
                cov[b, a, c] = cov[a, b, c]


@njit
def cross_covariance(sx, n, mx, sz, mz, Wc, C, nc):
    """``C (n, m, C) = sum_i Wc_i (sx_i - mx)(sz_i - mz)^T`` of the first ``n`` components of ``sx (S, >= n, C)`` and
    the points ``sz (S, m, C)``."""
    S = Wc.shape[0]
    m = mz.shape[0]
    for a in range(n):
        for b in range(m):
            for c in range(nc):
                C[a, b, c] = 0.0
    for i in range(S):
        w = Wc[i]
        for a in range(n):
            for b in range(m):
                for c in range(nc):
                    C[a, b, c] += ((sx[i, a, c] - mx[a, c]) * w) * (sz[i, b, c] - mz[b, c])


@njit(inline="always")
def matmul(A, B, out, nc, bt=False):
    """``out (n, m, C) = A (n, l, C) B (l, m, C)``, or with ``bt`` ``A B^T`` of ``B (m, l, C)``, run by run (sizes
    from ``out`` and ``A``). Inlined: the callers' loops over the runs stay innermost and vectorised as if written
    out (``bt`` a constant there)."""
    for a in range(out.shape[0]):
        for b in range(out.shape[1]):
            for c in range(nc):
                out[a, b, c] = 0.0
            for i in range(A.shape[1]):
                if bt:
                    for c in range(nc):
                        out[a, b, c] += A[a, i, c] * B[b, i, c]
                else:
                    for c in range(nc):
                        out[a, b, c] += A[a, i, c] * B[i, b, c]


@njit(inline="always")
def add_product_t(P, sign, A, B, out, nc):
    """``out (n, n', C) = P + sign (A B^T)`` (``sign`` 1.0 or -1.0: exact), the product summed first, as
    :func:`estimators.kernels.linalg.add_sandwich` and ``condition`` do."""
    matmul(A, B, out, nc, True)
    for a in range(out.shape[0]):
        for b in range(out.shape[1]):
            for c in range(nc):
                out[a, b, c] = P[a, b, c] + sign * out[a, b, c]


@njit(inline="always")
def where(on, A, B, out, nc, zero=False):
    """``out = A`` where ``on[c] != 0``, else ``B`` (with ``zero``: else 0; ``(n, m, C)``), run by run without a
    branch."""
    if zero:
        for i in range(out.shape[0]):
            for j in range(out.shape[1]):
                for c in range(nc):
                    out[i, j, c] = select(on[c] != 0.0, A[i, j, c], 0.0)
    else:
        for i in range(out.shape[0]):
            for j in range(out.shape[1]):
                for c in range(nc):
                    out[i, j, c] = select(on[c] != 0.0, A[i, j, c], B[i, j, c])


@njit(inline="always")
def where_vec(on, a, b, out, nc):
    """:func:`where` of vectors ``(n, C)``."""
    for i in range(out.shape[0]):
        for c in range(nc):
            out[i, c] = select(on[c] != 0.0, a[i, c], b[i, c])


@njit(inline="always")
def copy_vec(a, out, nc):
    """``out = a`` of vectors ``(n, C)``."""
    for i in range(out.shape[0]):
        for c in range(nc):
            out[i, c] = a[i, c]


@njit(inline="always")
def copy_into(A, out, nc, transpose=False):
    """``out = A``, or with ``transpose`` ``out[i, j] = A[j, i]`` (``out (n, m, C)``; ``A`` at least as large: its
    leading block)."""
    if transpose:
        for i in range(out.shape[0]):
            for j in range(out.shape[1]):
                for c in range(nc):
                    out[i, j, c] = A[j, i, c]
    else:
        for i in range(out.shape[0]):
            for j in range(out.shape[1]):
                for c in range(nc):
                    out[i, j, c] = A[i, j, c]


@njit(inline="always")
def flag_nonfinite(A, bad, nc):
    """``bad[c] = 1`` where an entry of run ``c`` of ``A (n, m, C)`` is not finite."""
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            for c in range(nc):
                bad[c] = select(math.isfinite(A[i, j, c]), bad[c], 1.0)


@njit(inline="always")
def flag_nonfinite_vec(a, bad, nc):
    """:func:`flag_nonfinite` of a vector ``(n, C)``."""
    for i in range(a.shape[0]):
        for c in range(nc):
            bad[c] = select(math.isfinite(a[i, c]), bad[c], 1.0)


@njit(inline="always")
def innovation(z, zh, S, N, y, nc):
    """``y = z - zh`` and ``S += N`` (``z, zh, y (m, C)``, ``S, N (m, m, C)``; ``N`` may be larger: its leading block):
    an unscented transform's innovation and its covariance with the noise."""
    for i in range(y.shape[0]):
        for c in range(nc):
            y[i, c] = z[i, c] - zh[i, c]
        for j in range(y.shape[0]):
            for c in range(nc):
                S[i, j, c] += N[i, j, c]


@njit
def add_matrix(A, B, nc):
    """``A += B`` of ``(n, m, C)`` arrays (``B`` may be larger: its leading block)."""
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            for c in range(nc):
                A[i, j, c] += B[i, j, c]


@njit
def symmetrize(P, nc):
    """In place ``(P + P^T) / 2`` of ``P (n, n, C)``."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            for c in range(nc):
                v = 0.5 * (P[i, j, c] + P[j, i, c])
                P[i, j, c] = v
                P[j, i, c] = v


@njit
def condition_work(n, m, C):
    """Scratch arrays of :func:`condition` for a state of ``n`` and a measurement of ``m``."""
    return np.empty((m, C)), np.empty((m, m, C)), np.empty((m, m, C)), np.empty((m, n + 1, C)), np.empty((n, m, C))


@njit(inline="always")
def cholesky_solve(L, Bm, r, nc):
    """``Bm[:, :r] <- A^-1 Bm[:, :r]`` in place, by forward and backward substitution with the Cholesky factor ``L (n,
    n, C)`` of ``A`` (``Bm (n, >= r, C)``)."""
    n = L.shape[0]
    for col in range(r):
        for i in range(n):              # forward: L w = rhs
            for k in range(i):
                for c in range(nc):
                    Bm[i, col, c] -= L[i, k, c] * Bm[k, col, c]
            for c in range(nc):
                Bm[i, col, c] = Bm[i, col, c] / L[i, i, c]
        for i in range(n - 1, -1, -1):  # backward: L^T x = w
            for k in range(i + 1, n):
                for c in range(nc):
                    Bm[i, col, c] -= L[k, i, c] * Bm[k, col, c]
            for c in range(nc):
                Bm[i, col, c] = Bm[i, col, c] / L[i, i, c]


@njit
def solve_masked(S, obs, y, Cm, n, wk, bad, nc):
    """The masked innovation covariance ``Sm`` (``S`` on the observed channels ``obs (m, C)`` (1.0 / 0.0), a unit
    decoupled variance on the missing ones: :func:`estimators.linalg.mask_missing`) and the solution ``X (m, n + 1,
    C)`` of ``Sm X = [Cm^T, ym]`` (``ym`` the masked innovation; ``Cm (n, m, C)`` or ``None``-like: ``n = 0``) by
    Cholesky, in ``wk`` (:func:`condition_work`); ``bad[c] = 1`` where ``Sm`` is not positive definite."""
    m = obs.shape[0]
    ym, Sm, Lz, X, _ = wk
    for i in range(m):
        for c in range(nc):
            ym[i, c] = select(obs[i, c] != 0.0, y[i, c], 0.0)
        for j in range(m):
            for c in range(nc):
                both = (obs[i, c] != 0.0) & (obs[j, c] != 0.0)
                Sm[i, j, c] = select(both, S[i, j, c], 1.0 if i == j else 0.0)
        for a in range(n):
            for c in range(nc):
                X[i, a, c] = select(obs[i, c] != 0.0, Cm[a, i, c], 0.0)
        for c in range(nc):
            X[i, n, c] = ym[i, c]
    cholesky(Sm, 1.0, Lz, bad, nc)
    cholesky_solve(Lz, X, n + 1, nc)


@njit
def condition(x, P, y, S, Cm, obs, xn, Pn, K, nis, wk, bad, nc):
    """:func:`estimators.kernels.linalg.condition` across runs: ``xn = x + K y``, ``Pn = P - K Sm K^T``, ``K = Cm
    Sm^-1`` on the channels ``obs (m, C)`` (1.0 observed, 0.0 not), ``nis (C,)`` the NIS; ``x (n, C)``, ``P (n, n,
    C)``, ``y (m, C)``, ``S (m, m, C)``, ``Cm (n, m, C)``."""
    n = x.shape[0]
    m = y.shape[0]
    solve_masked(S, obs, y, Cm, n, wk, bad, nc)
    ym, Sm, _, X, KS = wk
    for c in range(nc):
        nis[c] = 0.0
    for i in range(m):
        for c in range(nc):
            nis[c] += ym[i, c] * X[i, n, c]
    copy_into(X, K, nc, True)
    for a in range(n):
        for c in range(nc):
            xn[a, c] = 0.0
        for i in range(m):
            for c in range(nc):
                xn[a, c] += K[a, i, c] * ym[i, c]
        for c in range(nc):
            xn[a, c] = x[a, c] + xn[a, c]
    matmul(K, Sm, KS, nc)
    add_product_t(P, -1.0, KS, K, Pn, nc)


@njit
def quad_form(y, S, obs, out, wk, bad, nc):
    """:func:`estimators.kernels.linalg.quad_form` across runs, ``y' Sm^-1 y`` on the channels ``obs``, into ``out
    (C,)``; ``bad[c] = 1`` where ``Sm`` is not positive definite or the result not finite (the reference's ``inf``
    paths go to the reference)."""
    m = y.shape[0]
    solve_masked(S, obs, y, S, 0, wk, bad, nc)
    ym, _, _, X, _ = wk
    for c in range(nc):
        out[c] = 0.0
    for i in range(m):
        for c in range(nc):
            out[c] += ym[i, c] * X[i, 0, c]
    for c in range(nc):
        bad[c] = select(math.isfinite(out[c]), bad[c], 1.0)
    return out


@njit
def solve_spd(A, Bm, L, bad, nc):
    """Solve ``A X = Bm`` in place (``A (n, n, C)`` symmetric positive definite, ``Bm (n, r, C)`` becomes ``X``) by
    Cholesky (``L (n, n, C)`` scratch); ``bad[c] = 1`` where ``A`` is not positive definite (the per-run kernel's LU
    fails only where ``A`` is exactly singular: the reference does the others)."""
    cholesky(A, 1.0, L, bad, nc)
    cholesky_solve(L, Bm, Bm.shape[1], nc)


@njit
def add_sandwich(P, D, S, DS, out, nc):
    """``out = P + (D S) D^T`` (``DS`` scratch receives ``D S``): :func:`estimators.kernels.linalg.add_sandwich`."""
    matmul(D, S, DS, nc)
    add_product_t(P, 1.0, DS, D, out, nc)
