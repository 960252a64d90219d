"""Batched linear algebra of the Gaussian updates, shared by every filter.

All functions act on stacks of small matrices (``(B, n, n)``, ``B`` filters)
and are pure. They are written for the small sizes of this project (``n`` up
to about 10), where the cost of a step is the number of NumPy calls, not the
flops: the updates use one LAPACK solve for the gain and the NIS together, and
the Joseph form is written once here.

Conventions (filterpy's): ``P`` state covariance, ``S`` innovation covariance,
``C`` state-measurement cross covariance, ``K = C S^-1`` the gain.
"""

from __future__ import annotations

import numpy as np

__all__ = ["T", "symmetrize", "repair_covariance", "sane", "mask_missing", "solve_gain", "kalman_condition",
           "joseph_update", "quad_form"]


def T(a: np.ndarray) -> np.ndarray:
    """Transpose of the last two axes."""
    return np.swapaxes(a, -1, -2)


def symmetrize(P: np.ndarray) -> np.ndarray:
    """``(P + P^T) / 2``."""
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def sane(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Replace non-finite matrices of ``P (B, n, n)`` by the identity; returns ``(P, broken (B,))``."""
    broken = ~np.isfinite(P).all(axis=(-2, -1))
    if broken.any():
        P = np.where(broken[:, None, None], np.eye(P.shape[-1]), P)
    return P, broken


def repair_covariance(P: np.ndarray, floor: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Symmetrise ``P (B, n, n)`` and make it positive definite.

    Returns ``(P_repaired, repaired (B,) bool)``; ``repaired`` marks matrices
    that were not positive definite (their eigenvalues are clipped to ``floor``
    times their largest one). Symmetrising alone is not counted.
    """
    P = symmetrize(P)
    try:
        np.linalg.cholesky(P)
        return P, np.zeros(P.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(P)
    scale = np.maximum(np.abs(w).max(axis=-1, keepdims=True), 1e-300)
    bad = (w <= floor * scale).any(axis=-1)
    w = np.maximum(w, floor * scale)
    fixed = (V * w[..., None, :]) @ np.swapaxes(V, -1, -2)
    return np.where(bad[:, None, None], symmetrize(fixed), P), bad


def mask_missing(y: np.ndarray, S: np.ndarray, C: np.ndarray, observed: np.ndarray):
    """Condition on the observed channels only.

    ``y (B, m)`` innovation, ``S (B, m, m)`` innovation covariance, ``C (B, n, m)``
    cross covariance, ``observed (B, m)`` bool. Missing channels get zero
    innovation, zero cross covariance and a unit decoupled variance, so the gain
    ``C S^-1`` has exactly zero columns for them and the update equals the update
    on the observed channels alone. Returns ``(y, S, C)``.
    """
    if observed.all():
        return y, S, C
    obs = observed.astype(float)
    pair = obs[:, :, None] * obs[:, None, :]
    miss_eye = (1.0 - obs)[:, :, None] * np.eye(y.shape[-1])
    return np.where(observed, y, 0.0), S * pair + miss_eye, C * obs[:, None, :]


def solve_gain(y: np.ndarray, S: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gain ``K = C S^-1 (B, n, m)`` and NIS ``y' S^-1 y (B,)`` from ONE batched solve ``S [K^T, w] = [C^T, y]``.

    Raises ``numpy.linalg.LinAlgError`` for a singular ``S``.
    """
    n = C.shape[-2]
    X = np.linalg.solve(S, np.concatenate([T(C), y[..., None]], axis=-1))
    nis = np.einsum("bi,bi->b", y, X[..., n])
    return T(X[..., :n]), nis


def kalman_condition(x: np.ndarray, P: np.ndarray, y: np.ndarray, S: np.ndarray, C: np.ndarray,
                     observed: np.ndarray, accept: np.ndarray | None = None):
    """Gaussian update ``x + K y``, ``P - K S K^T`` with ``K = C S^-1`` on the observed channels.

    ``x (B, n)``, ``P (B, n, n)``, ``y (B, m)`` innovation, ``S (B, m, m)``, ``C (B, n, m)``,
    ``observed (B, m)`` bool; ``accept (B,)`` bool (optional): runs where the update is applied
    (elsewhere ``x, P`` stay and ``K = 0``; the NIS is still computed). Returns
    ``(x_post, P_post, nis (B,), K (B, n, m))``.
    """
    y, S, C = mask_missing(y, S, C, observed)
    K, nis = solve_gain(y, S, C)
    if accept is not None and not accept.all():
        K = K * accept[:, None, None]
    xn = x + np.einsum("bij,bj->bi", K, y)
    Pn = P - K @ S @ T(K)
    return xn, Pn, nis, K


def joseph_update(P: np.ndarray, K: np.ndarray, H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Joseph-form covariance update ``(I - K H) P (I - K H)^T + K R K^T`` (symmetrised), ``(B, n, n)``."""
    IKH = np.eye(P.shape[-1]) - K @ H
    return symmetrize(IKH @ P @ T(IKH) + K @ R @ T(K))


def quad_form(y: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``y' S^-1 y (B,)`` for ``y (B, m)``, ``S (B, m, m)``."""
    return np.einsum("bi,bi->b", y, np.linalg.solve(S, y[..., None])[..., 0])
