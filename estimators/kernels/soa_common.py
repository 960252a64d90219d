"""What the structure-of-arrays kernels share: a chunk of runs in and out of the packed rows, its constants, inputs
and parameters across runs, the health step and the estimate outputs.

A kernel (:func:`estimators.filters.joint.kernel_soa.jukf_soa_rows`, :func:`estimators.filters.dual.kernel_soa.dukf_soa_rows`)
has the signature and the packed state of its per-run twin (:mod:`estimators.kernels.layout`, the ``g`` vector):
the Python driver (:class:`estimators.kernels.backend.CompiledMixin`) calls either. It takes the runs ``b0 .. b1 -
1`` in chunks of at most :data:`CHUNK` runs; a chunk's rows are copied into ``F (C, Lf)``, ``I (C, Li)``, ``CB (C,
Lc)`` (:func:`load_chunk`), its belief and constants are transposed into arrays whose last axis is the run
(``(..., C)``), the steps run across the chunk's runs, and the belief is transposed back (:func:`store_chunk`).
The health bookkeeping stays in the rows (one run at a time, :func:`estimators.kernels.health.health_step`):
it is a few scalars per run and step; so does the innovation's whitening for the log-likelihood and the whiteness
test (:func:`whiten_chunk`: the per-run kernels' :func:`estimators.kernels.innovations.whiten`, ``O(nz^3)`` per run
and step beside the sigma points' ``O(n^3)``).

A chunk moves in lockstep: where one of its runs meets a bad input or a step that needs the numpy reference,
the whole chunk stops at that step (its belief that of the step before), as the per-run kernel stops that run;
the driver then redoes the steps every run completed and hands the step to the reference, as it does for the
per-run kernel.
"""

from __future__ import annotations

import math

import numpy as np

from ._nb import njit, select
from .innovations import whiten
from .layout import ST_BAD_U, ST_INF_Z, ST_OK
from .soa_math import exp

#: runs per chunk: a multiple of the SIMD width (8 doubles with AVX-512) whose work arrays stay in the L2 cache
CHUNK = 64


@njit
def chunk_rows(sf, si, cst, C):
    """Work rows of a chunk: ``F (C, Lf)``, ``I (C, Li)``, ``CB (C, Lc)``."""
    return np.empty((C, sf.shape[1])), np.empty((C, si.shape[1]), dtype=np.int64), np.empty((C, cst.shape[1]))


@njit
def load_chunk(b, nc, sf, si, cst, F, I, CB):
    """Rows ``b .. b + nc - 1`` of ``sf, si, cst`` into ``F, I, CB`` (by index)."""
    for c in range(nc):
        for j in range(sf.shape[1]):
            F[c, j] = sf[b + c, j]
        for j in range(si.shape[1]):
            I[c, j] = si[b + c, j]
        for j in range(cst.shape[1]):
            CB[c, j] = cst[b + c, j]


@njit
def store_chunk(b, nc, F, I, sf, si):
    """``F, I`` back into rows ``b .. b + nc - 1`` of ``sf, si``."""
    for c in range(nc):
        for j in range(sf.shape[1]):
            sf[b + c, j] = F[c, j]
        for j in range(si.shape[1]):
            si[b + c, j] = I[c, j]


@njit
def to_soa(F, o, M, nc):
    """``M[i, j, c] = F[c, o + i * M.shape[1] + j]``: a row-major block of the rows into ``M (n, m, C)``."""
    n, m = M.shape[0], M.shape[1]
    for i in range(n):
        for j in range(m):
            for c in range(nc):
                M[i, j, c] = F[c, o + i * m + j]


@njit
def from_soa(M, F, o, nc):
    """The inverse of :func:`to_soa`."""
    m = M.shape[1]
    for c in range(nc):
        for ij in range(M.shape[0] * m):
            F[c, o + ij] = M[ij // m, ij % m, c]


@njit
def vec_to_soa(F, o, v, nc):
    """``v[i, c] = F[c, o + i]``."""
    for i in range(v.shape[0]):
        for c in range(nc):
            v[i, c] = F[c, o + i]


@njit
def vec_from_soa(v, F, o, nc):
    for c in range(nc):
        for i in range(v.shape[0]):
            F[c, o + i] = v[i, c]


@njit
def chunk_constants(CB, nx, nz, nth, k, Q, R, thk, lo, hi, nc):
    """The constant rows (``[Q (nx*nx) | R (nz*nz) | theta_known (ntheta) | phi_lo (k) | phi_hi (k)]``,
    :func:`estimators.kernels.common.row_constants`) across runs: ``Q (nx, nx, C)``, ``R (nz, nz, C)``, ``thk
    (ntheta, C)``, ``lo, hi (k, C)``."""
    o = 0
    to_soa(CB, o, Q, nc)
    o += nx * nx
    to_soa(CB, o, R, nc)
    o += nz * nz
    vec_to_soa(CB, o, thk, nc)
    o += nth
    vec_to_soa(CB, o, lo, nc)
    vec_to_soa(CB, o + k, hi, nc)


@njit
def chunk_inputs(us, zs, t, b, nc, U, Z, OBS, nmiss):
    """Step ``t`` of the chunk's inputs ``us (T, B, nu)`` and observations ``zs (T, B, nz)`` into ``U (nu, C)``, ``Z
    (nz, C)`` (missing channels 0), ``OBS (nz, C)`` (1.0 observed, 0.0 missing) and ``nmiss (C,)``
    (:func:`estimators.kernels.common.step_inputs`). Returns ``(code, run, channel)``: ``ST_BAD_U`` for a
    non-finite input, ``ST_INF_Z`` for an infinite observation (of the first such run), else ``ST_OK``."""
    nu, nz = U.shape[0], Z.shape[0]
    for c in range(nc):
        for j in range(nu):
            v = us[t, b + c, j]
            if not math.isfinite(v):
                return ST_BAD_U, c, j
            U[j, c] = v
        miss = 0
        for j in range(nz):
            v = zs[t, b + c, j]
            if math.isinf(v):
                return ST_INF_Z, c, j
            o = not math.isnan(v)
            OBS[j, c] = 1.0 if o else 0.0
            Z[j, c] = v if o else 0.0
            miss += 0 if o else 1
        nmiss[c] = miss
    return ST_OK, 0, 0


@njit
def thetas(thk, idx, A, off, TH, S, nc):
    """``TH[i, :, c]`` = the known parameters of run ``c`` with ``exp`` of the log-parameters ``A[i, off:off + k,
    c]`` at the estimated indices, for the points ``i < S`` (the branch-free :func:`~.soa_math.exp`)."""
    nth = thk.shape[0]
    k = idx.shape[0]
    for i in range(S):
        for j in range(nth):
            for c in range(nc):
                TH[i, j, c] = thk[j, c]
        for j in range(k):
            col = idx[j]
            for c in range(nc):
                TH[i, col, c] = exp(A[i, off + j, c])


@njit
def write_outputs(x, P, xr, phi, Pphi, pr, t, b, nc, xo, Po, tho, thco):
    """The belief of step ``t`` of the chunk's runs ``b ..`` into the estimate's arrays: the state ``x[xr + i]``,
    ``P[xr + i, xr + j]`` (``nx`` of ``xo (T, B, nx)``) and the log-parameters ``phi[pr + i]``, ``Pphi[pr + i,
    pr + j]`` (``k`` of ``tho (T, B, k)``); the driver turns them into ``theta`` (see
    :func:`estimators.kernels.common.write_estimate`)."""
    nx, k = xo.shape[2], tho.shape[2]
    for c in range(nc):
        for i in range(nx):
            xo[t, b + c, i] = x[xr + i, c]
            for j in range(nx):
                Po[t, b + c, i, j] = P[xr + i, xr + j, c]
        for i in range(k):
            tho[t, b + c, i] = phi[pr + i, c]
            for j in range(k):
                thco[t, b + c, i, j] = Pphi[pr + i, pr + j, c]


@njit
def set_status(st, b, nc, stop, code, run, ch):
    """``st[b + c] = (steps done, code, channel)`` of the chunk's runs: the run that stopped the chunk gets its
    code and channel, the others ``ST_OK`` (they stopped with it)."""
    for c in range(nc):
        st[b + c, 0] = stop
        st[b + c, 1] = code if c == run else ST_OK
        st[b + c, 2] = ch if c == run else 0


@njit
def whiten_work(nz, C):
    """The work arrays of :func:`whiten_chunk`: ``yv (nz,)``, ``Sv (nz, nz)``, ``ob (nz,)`` bool, ``Lz (nz, nz)``,
    ``EV (C, nz)``, ``LD (C,)``."""
    return (np.empty(nz), np.empty((nz, nz)), np.empty(nz, dtype=np.bool_), np.empty((nz, nz)), np.zeros((C, nz)),
            np.zeros(C))


@njit
def whiten_chunk(Y, S, S2, use2, OBS, acc, bad, nc, ww):
    """The innovation ``Y (nz, C)`` of each run of the chunk whitened against its covariance, ``S (nz, nz, C)``, or
    ``S2`` where ``use2[c] != 0`` (the dual filters' joint predictive covariance, where the NIS uses it), on the
    channels used (``OBS (nz, C)`` 1.0 observed, ``acc (C,)`` 1.0 accepted by the gate): the per-run kernels'
    :func:`estimators.kernels.innovations.whiten`, run by run. Into ``EV[c]``, ``LD[c]`` (of ``ww``,
    :func:`whiten_work`): the whitened innovation and the log-determinant; ``bad[c] = 1`` where the covariance
    restricted to the used channels is not positive definite or not finite (the reference does that step)."""
    yv, Sv, ob, Lz, EV, LD = ww
    nz = Y.shape[0]
    for c in range(nc):
        T = S2 if use2[c] != 0.0 else S
        for i in range(nz):
            yv[i] = Y[i, c]
            ob[i] = OBS[i, c] != 0.0
            for j in range(nz):
                Sv[i, j] = T[i, j, c]
        ok, ld, _d = whiten(yv, Sv, ob, acc[c] != 0.0, Lz, EV[c])
        LD[c] = ld
        bad[c] = select(ok, bad[c], 1.0)
