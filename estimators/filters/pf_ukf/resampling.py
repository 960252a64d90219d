"""Batched resampling, the weighted particle moments and the Liu-West kernel shrinkage of the particle filter
(:class:`~estimators.filters.pf_ukf.filter.LiuWestPFUKF`): every function on ``(B, M)`` weights, no loop, each
resampler equal to filterpy's per row (the tests' oracle)."""

from __future__ import annotations

import numpy as np

from ...core.arguments import ArgumentError
from ..linalg import symmetrize

__all__ = ["RESAMPLERS", "liu_west_shrinkage", "systematic_resample", "stratified_resample", "multinomial_resample",
           "residual_resample", "resample_indices", "weighted_mean_cov"]

RESAMPLERS = ("systematic", "stratified", "residual", "multinomial")


def liu_west_shrinkage(delta: float) -> tuple[float, float]:
    """Liu & West's kernel shrinkage ``a = (3 delta - 1) / (2 delta)`` and ``h^2 = 1 - a^2`` for discount ``delta``."""
    if not (1.0 / 3.0 < delta <= 1.0):
        raise ArgumentError(f"Liu-West discount factor delta must be in (1/3, 1], got {delta!r}")
    a = (3.0 * delta - 1.0) / (2.0 * delta)
    return a, 1.0 - a * a


def _count_below(c: np.ndarray, pos: np.ndarray, strict: bool) -> np.ndarray:
    """Per row, for each of the ascending ``pos (B, M)``: the number of entries of the ascending ``c (B, N)``
    that are ``<= pos`` (``strict=False``) or ``< pos`` (``strict=True``). One stable merge sort, no loop."""
    B, N = c.shape
    M = pos.shape[1]
    # stable sort: on ties the first block comes first; c first counts c <= pos, pos first counts c < pos
    merged = np.concatenate([pos, c], axis=1) if strict else np.concatenate([c, pos], axis=1)
    order = np.argsort(merged, axis=1, kind="stable")
    is_c = order >= M if strict else order < N
    n_c_before = np.cumsum(is_c, axis=1)
    return n_c_before[~is_c].reshape(B, M)


def systematic_resample(weights: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Batched systematic resampling, identical to filterpy's ``systematic_resample`` per row.

    ``weights (B, M)`` normalised, ``offsets (B,)`` uniforms in ``[0, 1)`` (filterpy's single ``random()``).
    Returns ``(B, M)`` indices: ``idx[b, i]`` is the first ``j`` with ``cumsum(w[b])[j] > (U_b + i) / M``.
    """
    w = np.asarray(weights, dtype=float)
    B, M = w.shape
    pos = (np.asarray(offsets, dtype=float).reshape(B, 1) + np.arange(M)) / M
    return np.minimum(_count_below(np.cumsum(w, axis=1), pos, strict=False), M - 1)


def stratified_resample(weights: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Batched stratified resampling, identical to filterpy's ``stratified_resample`` per row given its
    ``random(M)`` draws ``uniforms (B, M)``: ``idx[b, i]`` = first ``j`` with ``cumsum(w[b])[j] > (U_bi + i) / M``."""
    w = np.asarray(weights, dtype=float)
    B, M = w.shape
    pos = (np.asarray(uniforms, dtype=float) + np.arange(M)) / M
    return np.minimum(_count_below(np.cumsum(w, axis=1), pos, strict=False), M - 1)


def multinomial_resample(weights: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Batched multinomial resampling, identical to filterpy's ``multinomial_resample`` per row given its
    ``random(M)`` draws ``uniforms (B, M)`` (``searchsorted(cumsum(w), u)`` with the last sum set to 1)."""
    w = np.asarray(weights, dtype=float)
    B, M = w.shape
    c = np.cumsum(w, axis=1)
    c[:, -1] = 1.0
    u = np.asarray(uniforms, dtype=float)
    order = np.argsort(u, axis=1, kind="stable")
    us = np.take_along_axis(u, order, axis=1)
    idx_sorted = _count_below(c, us, strict=True)          # searchsorted side="left": number of c < u
    idx = np.empty_like(idx_sorted)
    np.put_along_axis(idx, order, idx_sorted, axis=1)
    return np.minimum(idx, M - 1)


def residual_resample(weights: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Batched residual resampling (Liu & Chen 1998): ``floor(M w_i)`` copies of each particle, the remaining
    ``R = M - sum floor(M w)`` drawn multinomially from the residuals ``M w - floor(M w)``.

    ``uniforms (B, M)``: the first ``R_b`` of row ``b`` are used. Note: filterpy's ``residual_resample``
    computes the residuals as ``w - floor(M w)`` (filterpy issue #290), which is wrong whenever a weight
    exceeds ``1/M``; this is the textbook form.
    """
    w = np.asarray(weights, dtype=float)
    B, M = w.shape
    copies = np.floor(M * w).astype(np.int64)
    n_det = copies.sum(axis=1)                                   # (B,) deterministic part
    # deterministic part: particle j repeated copies[j] times, in order
    ends = np.cumsum(copies, axis=1)
    slot = np.arange(M)
    det_idx = _count_below(ends.astype(float), slot[None, :].astype(float) + np.zeros((B, 1)), strict=False)
    resid = M * w - copies
    tot = resid.sum(axis=1, keepdims=True)
    resid = np.where(tot > 0, resid / np.where(tot > 0, tot, 1.0), 1.0 / M)
    rnd_idx = multinomial_resample(resid, uniforms)
    # slots beyond the deterministic copies take the random draws (the first R_b uniforms of each row)
    k = slot[None, :] - n_det[:, None]
    take = np.take_along_axis(rnd_idx, np.clip(k, 0, M - 1), axis=1)
    return np.where(slot[None, :] < n_det[:, None], np.minimum(det_idx, M - 1), take)


def resample_indices(weights: np.ndarray, method: str, uniforms: np.ndarray) -> np.ndarray:
    """Resampling indices ``(B, M)`` for normalised ``weights (B, M)`` with ``method`` in :data:`RESAMPLERS`;
    ``uniforms (B, M)`` are the runs' own draws (``"systematic"`` uses the first of each row)."""
    if method == "systematic":
        return systematic_resample(weights, uniforms[:, 0])
    if method == "stratified":
        return stratified_resample(weights, uniforms)
    if method == "multinomial":
        return multinomial_resample(weights, uniforms)
    if method == "residual":
        return residual_resample(weights, uniforms)
    raise ArgumentError(f"unknown resampling method {method!r}; valid methods are {list(RESAMPLERS)}")


def weighted_mean_cov(phi: np.ndarray, w: np.ndarray, unbiased: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean ``(B, k)`` and covariance ``(B, k, k)`` of particles ``phi (B, M, k)``, weights ``w (B, M)``.

    ``unbiased``: divide by ``1 - sum w^2`` (the weighted analogue of Bessel's correction; the plain weighted
    covariance underestimates by that factor, which compounds over repeated resampling into a collapse of
    the cloud in weakly identified directions).
    """
    mean = (w[:, None, :] @ phi)[:, 0, :]
    d = phi - mean[:, None, :]
    V = symmetrize(np.swapaxes(d * w[:, :, None], 1, 2) @ d)
    if unbiased:
        V = V / np.maximum(1.0 - np.sum(w * w, axis=1), 1e-12)[:, None, None]
    return mean, V
