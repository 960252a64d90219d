"""Compiled small dense linear algebra of the Gaussian updates (one filter at a time).

Ports of :mod:`estimators.filters.linalg` and of the sigma-point helpers of :mod:`estimators.filters.gaussian`. A kernel
never repairs anything: where the numpy reference would repair a covariance or catch a
``LinAlgError`` (a failed Cholesky, an exactly singular innovation covariance) these functions report
failure and the caller hands the whole step to the numpy reference, so the rare paths are the
reference's by construction.
"""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit


@njit
def cholesky(A, L):
    """Lower Cholesky factor of ``A (n, n)`` into ``L``; False where LAPACK's ``potrf`` fails (a pivot
    ``<= 0`` or NaN)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not (s > 0.0):
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit
def is_pd(A, L):
    """True where ``numpy.linalg.cholesky(A)`` succeeds (``L (n, n)`` scratch)."""
    return cholesky(A, L)


@njit
def lu_solve(A, Bm, M):
    """Solve ``A X = Bm`` in place (``Bm (n, r)`` becomes ``X``; ``M (n, n)`` scratch) by LU with partial
    pivoting (LAPACK ``gesv``); False for an exactly singular ``A`` (where numpy raises ``LinAlgError``)."""
    n = A.shape[0]
    r = Bm.shape[1]
    copy2(M, A)
    for j in range(n):
        p = j
        best = abs(M[j, j])
        for i in range(j + 1, n):
            v = abs(M[i, j])
            if v > best:
                best = v
                p = i
        if M[p, j] == 0.0:
            return False
        if p != j:
            for c in range(n):
                t = M[j, c]
                M[j, c] = M[p, c]
                M[p, c] = t
            for c in range(r):
                t = Bm[j, c]
                Bm[j, c] = Bm[p, c]
                Bm[p, c] = t
        piv = M[j, j]
        for i in range(j + 1, n):
            f = M[i, j] / piv
            M[i, j] = f
            for c in range(j + 1, n):
                M[i, c] -= f * M[j, c]
            for c in range(r):
                Bm[i, c] -= f * Bm[j, c]
    for c in range(r):
        for i in range(n - 1, -1, -1):
            s = Bm[i, c]
            for k in range(i + 1, n):
                s -= M[i, k] * Bm[k, c]
            Bm[i, c] = s / M[i, i]
    return True


@njit
def copy1(dst, src):
    """``dst[:] = src`` of vectors by index (an array assignment would compile numba's shape-mismatch message,
    string formatting included, into every kernel that uses one)."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit
def copy2(dst, src):
    """``dst[:, :] = src`` of matrices by index (see :func:`copy1`)."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


@njit
def symmetrize(P):
    """In place ``(P + P^T) / 2``."""
    n = P.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = v
            P[j, i] = v


@njit
def sigma_points(x, P, scale, out, A, L):
    """``out (2n+1, n)``: ``[x, x + L_i, x - L_i]`` with ``L`` the lower Cholesky factor of ``scale P``;
    False where the Cholesky fails (``A, L (n, n)`` scratch)."""
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            A[i, j] = scale * P[i, j]
    if not cholesky(A, L):
        return False
    for j in range(n):
        out[0, j] = x[j]
    for i in range(n):
        for j in range(n):
            out[1 + i, j] = x[j] + L[j, i]
            out[1 + n + i, j] = x[j] - L[j, i]
    return True


@njit
def unscented_transform(s, Wm, Wc, mean, cov):
    """Weighted mean ``(m,)`` and covariance ``(m, m)`` (without noise) of points ``s (S, m)``."""
    S, m = s.shape
    # the points in the outer loop: every entry's sum runs over the points in order (as a loop over the points
    # per entry would, the same rounding), but the entries' additions are independent, so they pipeline
    # instead of waiting on one chain of dependent additions per entry
    mean[:] = 0.0
    for i in range(S):
        for j in range(m):
            mean[j] += Wm[i] * s[i, j]
    cov[:, :] = 0.0
    for i in range(S):
        for a in range(m):
            da = (s[i, a] - mean[a]) * Wc[i]
            for b in range(a, m):
                cov[a, b] += da * (s[i, b] - mean[b])
    for a in range(m):
        for b in range(a + 1, m):
            cov[b, a] = cov[a, b]


@njit
def cross_covariance(sx, mx, sz, mz, Wc, C):
    """``C (n, m) = sum_i Wc_i (sx_i - mx)(sz_i - mz)^T``."""
    S, n = sx.shape
    m = sz.shape[1]
    C[:, :] = 0.0
    for i in range(S):      # points outermost, as in unscented_transform
        for a in range(n):
            da = (sx[i, a] - mx[a]) * Wc[i]
            for b in range(m):
                C[a, b] += da * (sz[i, b] - mz[b])


@njit(inline="always")
def innovation(z, zh, S, N, y):
    """``y = z - zh`` and ``S += N``: an unscented transform's innovation and its covariance with the noise."""
    for i in range(y.shape[0]):
        y[i] = z[i] - zh[i]
        for j in range(y.shape[0]):
            S[i, j] += N[i, j]


@njit(inline="always")
def masked_system(y, S, obs, ym, Sm):
    """``ym``, ``Sm``: ``y`` and ``S`` on the observed channels ``obs (m,)`` (bool), a missing channel's entries 0 and
    its diagonal 1 (it then takes no part in a solve)."""
    m = y.shape[0]
    for i in range(m):
        ym[i] = y[i] if obs[i] else 0.0
        for j in range(m):
            if obs[i] and obs[j]:
                Sm[i, j] = S[i, j]
            elif i == j:
                Sm[i, j] = 1.0
            else:
                Sm[i, j] = 0.0


@njit
def condition(x, P, y, S, C, obs, xn, Pn, K, wk):
    """:func:`estimators.filters.linalg.kalman_condition` of one filter on the channels ``obs (m,)`` (bool):
    ``xn = x + K y``, ``Pn = P - K S K^T``, ``K = C S^-1`` into ``xn, Pn, K (n, m)``; ``wk``: scratch of
    :func:`condition_work`.

    Returns ``(ok, nis)``; ``ok`` False for an exactly singular (masked) ``S``.
    """
    n = x.shape[0]
    m = y.shape[0]
    ym, Sm, X, KS, M = wk
    masked_system(y, S, obs, ym, Sm)
    for i in range(m):
        for a in range(n):
            X[i, a] = C[a, i] if obs[i] else 0.0
        X[i, n] = ym[i]
    if not lu_solve(Sm, X, M):
        return False, 0.0
    nis = 0.0
    for i in range(m):
        nis += ym[i] * X[i, n]
    for a in range(n):
        for i in range(m):
            K[a, i] = X[i, a]
    for a in range(n):
        acc = 0.0
        for i in range(m):
            acc += K[a, i] * ym[i]
        xn[a] = x[a] + acc
    mm(K, Sm, KS)
    mm(KS, K.T, Pn)
    for a in range(n):
        for b in range(n):
            Pn[a, b] = P[a, b] - Pn[a, b]
    return True, nis


@njit
def condition_work(n, m):
    """Scratch arrays of :func:`condition` for a state of ``n`` and a measurement of ``m``."""
    return np.empty(m), np.empty((m, m)), np.empty((m, n + 1)), np.empty((n, m)), np.empty((m, m))


@njit
def quad_form(y, S, obs):
    """:func:`estimators.filters.dual.base.joint_nis` of one filter: ``y' S^-1 y`` on the channels ``obs``; ``inf`` for a
    non-finite or exactly singular ``S``."""
    m = y.shape[0]
    Sm = np.empty((m, m))
    w = np.empty((m, 1))
    fin = True
    for i in range(m):
        if not math.isfinite(y[i]):
            fin = False
        for j in range(m):
            if not math.isfinite(S[i, j]):
                fin = False
    if not fin:
        return math.inf
    ym = np.empty(m)
    masked_system(y, S, obs, ym, Sm)
    for i in range(m):
        w[i, 0] = ym[i]
    if not lu_solve(Sm, w, np.empty((m, m))):
        return math.inf
    acc = 0.0
    for i in range(m):
        acc += ym[i] * w[i, 0]
    return acc


@njit
def mm(A, B, out):
    """``out = A @ B`` (explicit loops: small matrices, and fast to compile)."""
    n, p = A.shape
    q = B.shape[1]
    for i in range(n):
        for j in range(q):
            acc = 0.0
            for k in range(p):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit
def mm_bt(A, B, out):
    """``out = A @ B^T`` (:func:`mm` of the transposed view: the same loops)."""
    mm(A, B.T, out)


@njit
def add_sandwich(P, D, S, DS, out):
    """``out = P + D S D^T``; ``DS`` (work) receives ``D S``."""
    mm(D, S, DS)
    mm(DS, D.T, out)
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = P[i, j] + out[i, j]


@njit
def sandwich_into(A, P, AP, out):
    """``out = A P A^T`` with the work array ``AP (n, m)`` receiving ``A P``."""
    mm(A, P, AP)
    mm_bt(AP, A, out)


@njit
def sandwich(A, P, out):
    """``out = A P A^T`` (allocates its work array: :func:`sandwich_into` in a step loop)."""
    sandwich_into(A, P, np.empty((A.shape[0], A.shape[1])), out)


@njit
def joseph_into(P, K, H, R, out, IKH, AP, KR):
    """Joseph form ``(I - K H) P (I - K H)^T + K R K^T`` symmetrised, into ``out (n, n)``; ``P (n, n)``,
    ``K (n, m)``, ``H (m, n)``, ``R (m, m)``; work arrays ``IKH, AP (n, n)``, ``KR (n, m)``."""
    n = P.shape[0]
    m = K.shape[1]
    mm(K, H, IKH)
    for i in range(n):
        for j in range(n):
            IKH[i, j] = (1.0 if i == j else 0.0) - IKH[i, j]
    sandwich_into(IKH, P, AP, out)
    mm(K, R, KR)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(m):
                acc += KR[i, k] * K[j, k]
            out[i, j] = out[i, j] + acc
    symmetrize(out)


@njit
def joseph(P, K, H, R, out):
    """:func:`joseph_into` allocating its work arrays."""
    n = P.shape[0]
    joseph_into(P, K, H, R, out, np.empty((n, n)), np.empty((n, n)), np.empty((n, K.shape[1])))
