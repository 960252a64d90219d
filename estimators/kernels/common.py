"""Pieces every compiled filter shares: reading a run's constants, full theta, inputs, the estimate outputs."""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit
from .layout import (DI_PON, G_K, G_NS, G_NTH, G_NX, G_NZ, G_OFF_IDX, G_OFF_WC, G_OFF_WM, G_SCALE, ST_BAD_U, ST_INF_Z,
                     ST_OK)


@njit
def sizes(g):
    return int(g[G_NX]), int(g[G_NZ]), int(g[G_K]), int(g[G_NTH])


@njit
def row_constants(g, cst_row):
    """Views of one run's constants: ``Q (nx, nx)``, ``R (nz, nz)``, ``theta_known (ntheta,)``, ``phi_lo``,
    ``phi_hi (k,)``."""
    nx, nz, k, nth = sizes(g)
    o = 0
    Q = cst_row[o:o + nx * nx].reshape((nx, nx))
    o += nx * nx
    R = cst_row[o:o + nz * nz].reshape((nz, nz))
    o += nz * nz
    thk = cst_row[o:o + nth]
    o += nth
    lo = cst_row[o:o + k]
    hi = cst_row[o + k:o + 2 * k]
    return Q, R, thk, lo, hi


@njit
def est_index(g):
    k = int(g[G_K])
    o = int(g[G_OFF_IDX])
    idx = np.empty(k, dtype=np.int64)
    for j in range(k):
        idx[j] = int(g[o + j])
    return idx


@njit
def full_theta(thk, idx, phi, out):
    """``out = theta_known`` with ``exp(phi)`` at the estimated indices."""
    for i in range(thk.shape[0]):
        out[i] = thk[i]
    for j in range(idx.shape[0]):
        out[idx[j]] = np.exp(phi[j])


@njit
def thetas(thk, idx, A, off, TH):
    """``TH[i]`` = :func:`full_theta` of the log-parameters ``A[i, off:off + k]`` of every row of ``A (S, .)``
    (indices, no views: see :func:`estimators.kernels.model.fw_params_row`)."""
    for i in range(A.shape[0]):
        for j in range(thk.shape[0]):
            TH[i, j] = thk[j]
        for j in range(idx.shape[0]):
            TH[i, idx[j]] = np.exp(A[i, off + j])


@njit
def check_inputs(u, z):
    """``(code, channel)``: ``ST_BAD_U`` for a non-finite input, ``ST_INF_Z`` for an infinite observation."""
    for j in range(u.shape[0]):
        if not math.isfinite(u[j]):
            return ST_BAD_U, j
    for j in range(z.shape[0]):
        if math.isinf(z[j]):
            return ST_INF_Z, j
    return ST_OK, 0


@njit
def row_work(sf, si, cst):
    """One run's copies of its float state row, int state row and constant row (reused over the runs of a chunk)."""
    return np.empty(sf.shape[1]), np.empty(si.shape[1], dtype=np.int64), np.empty(cst.shape[1])


@njit
def load_row(b, sf, si, cst, rw):
    """Copy run ``b``'s rows of ``sf (B, .)``, ``si (B, .)``, ``cst (B, .)`` into the work rows ``rw`` (by index, see
    :func:`step_inputs`; no allocation per run) and return them."""
    f, i, c = rw
    for j in range(f.shape[0]):
        f[j] = sf[b, j]
    for j in range(i.shape[0]):
        i[j] = si[b, j]
    for j in range(c.shape[0]):
        c[j] = cst[b, j]
    return f, i, c


@njit
def store_row(b, f, i, sf, si):
    """The work rows ``f``, ``i`` of run ``b`` back into ``sf``, ``si`` (by index)."""
    for j in range(f.shape[0]):
        sf[b, j] = f[j]
    for j in range(i.shape[0]):
        si[b, j] = i[j]


@njit
def step_inputs(us, zs, t, b, u, z, obs, zz):
    """Step ``t`` of run ``b`` of the inputs ``us (T, B, nu)`` and observations ``zs (T, B, nz)`` into ``u``, ``z``,
    checked (:func:`check_inputs`) and masked (:func:`mask_missing` into ``obs``, ``zz``). Returns ``(code,
    channel, number of missing channels)``; ``code`` not ``ST_OK``: a bad input, nothing masked.

    Copies by index: a row view of these arrays, which every thread of a parallel kernel shares, costs two
    atomic updates of one reference count, and threads updating the same count wait for each other."""
    for j in range(u.shape[0]):
        u[j] = us[t, b, j]
    for j in range(z.shape[0]):
        z[j] = zs[t, b, j]
    code, ch = check_inputs(u, z)
    if code != ST_OK:
        return code, ch, 0
    return code, ch, mask_missing(z, obs, zz)


@njit(inline="always")
def run_inputs(us, zs, t, b, u, z, obs, zz, di):
    """:func:`step_inputs`, and whether the run's parameter filter is on (``di``: its integer row): ``(code,
    channel, number of missing channels, on)``."""
    code, ch, nmiss = step_inputs(us, zs, t, b, u, z, obs, zz)
    return code, ch, nmiss, di[DI_PON] != 0


@njit(inline="always")
def ukf_weights(g):
    """A one-filter UKF kernel's sigma points: ``(S, Wm, Wc, scale)``, the count, the mean and covariance weights
    (views of ``g``) and the scale of the square root."""
    S = int(g[G_NS])
    return S, g[int(g[G_OFF_WM]):int(g[G_OFF_WM]) + S], g[int(g[G_OFF_WC]):int(g[G_OFF_WC]) + S], g[G_SCALE]


@njit
def write_estimate(x, P, phi, Pphi, t, b, xo, Po, pho, Ppho):
    """The belief of step ``t`` of run ``b`` (by index, see :func:`step_inputs`): ``x (nx,)``, ``P (nx, nx)``,
    ``phi (k,)``, ``Pphi (k, k)`` into ``xo (T, B, nx)``, ``Po (T, B, nx, nx)``, ``pho (T, B, k)``, ``Ppho (T, B,
    k, k)``. The driver turns the log-parameters into ``theta`` and ``theta_cov`` with numpy
    (:func:`estimators.kernels.backend.theta_outputs`), so that a compiled estimate is the function of its
    belief a numpy one is (``np.exp`` and the C library's ``exp`` differ in the last bit now and then)."""
    nx, k = x.shape[0], phi.shape[0]
    for i in range(nx):
        xo[t, b, i] = x[i]
        for j in range(nx):
            Po[t, b, i, j] = P[i, j]
    for i in range(k):
        pho[t, b, i] = phi[i]
        for j in range(k):
            Ppho[t, b, i, j] = Pphi[i, j]


@njit
def all_finite2(A):
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            if not math.isfinite(A[i, j]):
                return False
    return True


@njit
def all_finite1(a):
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@njit
def mask_missing(z, obs, zz):
    """A measurement with NaN channels missing: ``obs[j]`` whether channel ``j`` is observed, ``zz`` ``z``
    with the missing channels 0; returns the number missing."""
    nmiss = 0
    for j in range(z.shape[0]):
        obs[j] = not math.isnan(z[j])
        zz[j] = z[j] if obs[j] else 0.0
        nmiss += 0 if obs[j] else 1
    return nmiss
