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
        for c in range(nc):
            L[j, j, c] = scale * A[j, j, c]
        for k in range(j):
            for c in range(nc):
                L[j, j, c] -= L[j, k, c] * L[j, k, c]
        for c in range(nc):
            s = L[j, j, c]
            bad[c] = select(s > 0.0, bad[c], 1.0)
            L[j, j, c] = math.sqrt(s)
        for i in range(j + 1, n):
            for c in range(nc):
                L[i, j, c] = scale * A[i, j, c]
            for k in range(j):
                for c in range(nc):
                    L[i, j, c] -= L[i, k, c] * L[j, k, c]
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
    for col in range(n + 1):
        for i in range(m):              # forward: Lz w = rhs
            for k in range(i):
                for c in range(nc):
                    X[i, col, c] -= Lz[i, k, c] * X[k, col, c]
            for c in range(nc):
                X[i, col, c] = X[i, col, c] / Lz[i, i, c]
        for i in range(m - 1, -1, -1):  # backward: Lz^T x = w
            for k in range(i + 1, m):
                for c in range(nc):
                    X[i, col, c] -= Lz[k, i, c] * X[k, col, c]
            for c in range(nc):
                X[i, col, c] = X[i, col, c] / Lz[i, i, c]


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
    for a in range(n):
        for i in range(m):
            for c in range(nc):
                K[a, i, c] = X[i, a, c]
    for a in range(n):
        for c in range(nc):
            xn[a, c] = 0.0
        for i in range(m):
            for c in range(nc):
                xn[a, c] += K[a, i, c] * ym[i, c]
        for c in range(nc):
            xn[a, c] = x[a, c] + xn[a, c]
    for a in range(n):
        for j in range(m):
            for c in range(nc):
                KS[a, j, c] = 0.0
            for i in range(m):
                for c in range(nc):
                    KS[a, j, c] += K[a, i, c] * Sm[i, j, c]
    for a in range(n):
        for b in range(n):
            for c in range(nc):
                Pn[a, b, c] = 0.0
            for j in range(m):
                for c in range(nc):
                    Pn[a, b, c] += KS[a, j, c] * K[b, j, c]
            for c in range(nc):
                Pn[a, b, c] = P[a, b, c] - Pn[a, b, c]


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
    n, r = Bm.shape[0], Bm.shape[1]
    cholesky(A, 1.0, L, bad, nc)
    for col in range(r):
        for i in range(n):
            for k in range(i):
                for c in range(nc):
                    Bm[i, col, c] -= L[i, k, c] * Bm[k, col, c]
            for c in range(nc):
                Bm[i, col, c] = Bm[i, col, c] / L[i, i, c]
        for i in range(n - 1, -1, -1):
            for k in range(i + 1, n):
                for c in range(nc):
                    Bm[i, col, c] -= L[k, i, c] * Bm[k, col, c]
            for c in range(nc):
                Bm[i, col, c] = Bm[i, col, c] / L[i, i, c]


@njit
def add_sandwich(P, D, S, DS, out, nc):
    """``out = P + (D S) D^T`` (``DS`` scratch receives ``D S``): :func:`estimators.kernels.linalg.add_sandwich`."""
    n, m = D.shape[0], D.shape[1]
    for i in range(n):
        for j in range(m):
            for c in range(nc):
                DS[i, j, c] = 0.0
            for k in range(m):
                for c in range(nc):
                    DS[i, j, c] += D[i, k, c] * S[k, j, c]
    for i in range(n):
        for j in range(n):
            for c in range(nc):
                out[i, j, c] = 0.0
            for k in range(m):
                for c in range(nc):
                    out[i, j, c] += DS[i, k, c] * D[j, k, c]
            for c in range(nc):
                out[i, j, c] = P[i, j, c] + out[i, j, c]
