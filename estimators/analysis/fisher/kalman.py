"""The innovation-form Fisher information of a linear Gaussian state-space model (the core of
:mod:`estimators.analysis.fisher.model`): one Kalman-filter sensitivity recursion, batched."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["fisher_linear_gaussian", "kf_init", "kf_step", "mask_measurement", "swap"]

# ----------------------------------------------------------------------------- linear Gaussian core
class _KFState(NamedTuple):
    """Filter-sensitivity state after the update with ``z_{k-1}`` (or the prior for ``k = 0``)."""
    Pf: np.ndarray     # (B, nx, nx) filtered covariance
    dPf: np.ndarray    # (B, p, nx, nx) its derivatives
    md: np.ndarray     # (B, p, nx) mean of the filtered estimate's sensitivity d xhat_{k|k} / d theta
    Xi: np.ndarray     # (B, n, n) covariance of [e_k, xhat_{k|k}, D_{k|k,1..p}] (deviations, fluctuations)


def kf_init(P0, dP0, p) -> _KFState:
    B, nx = P0.shape[0], P0.shape[-1]
    n = nx * (2 + p)
    Xi = np.zeros((B, n, n))
    Xi[:, :nx, :nx] = P0
    return _KFState(P0.copy(), dP0.copy(), np.zeros((B, p, nx)), Xi)


def swap(a):
    """The last two axes swapped (a batched transpose)."""
    return a.swapaxes(-1, -2)


def innovation(P, C, R):
    """``(C^T, P C^T, S, S^-1)`` of the innovation covariance ``S = C P C^T + R``, ``S`` and its inverse
    symmetrised."""
    CT = swap(C)
    PCT = P @ CT
    S = C @ PCT + R
    S = 0.5 * (S + swap(S))
    Sinv = np.linalg.inv(S)
    return CT, PCT, S, 0.5 * (Sinv + swap(Sinv))


def kf_step(st: _KFState, A, dA, Q, dQ, C, dC, dy, R, dR) -> tuple[_KFState, np.ndarray]:
    """One predict + update of the innovation-form Fisher information; returns ``(state, dI (B, p, p))``.

    ``A (B, nx, nx)`` maps ``x_k`` to ``x_{k+1}``, ``C (B, nz, nx)`` measures ``x_{k+1}`` (``z_k``);
    ``dA (B, p, nx, nx)``, ``dC (B, p, nz, nx)``, ``dQ (B, p, nx, nx)``, ``dR (B, p, nz, nz)`` their
    derivatives; ``dy (B, nz, p)`` the derivative of the mean of ``z_k``.
    """
    Pf, dPf, md, Xi = st
    B, p, nx = md.shape
    nz = C.shape[-2]
    n = Xi.shape[-1]
    AT = swap(A)
    # --- predict
    P = A @ Pf @ AT + Q
    t1 = dA @ (Pf @ AT)[:, None]
    dP = t1 + swap(t1) + A[:, None] @ dPf @ AT[:, None] + dQ
    md_p = np.einsum("bij,bpj->bpi", A, md)
    Phi = np.zeros((B, n, n))
    Phi[:, :nx, :nx] = A
    Phi[:, nx:2 * nx, nx:2 * nx] = A
    for i in range(p):
        r = (2 + i) * nx
        Phi[:, r:r + nx, nx:2 * nx] = dA[:, i]
        Phi[:, r:r + nx, r:r + nx] = A
    Xi = Phi @ Xi @ swap(Phi)
    Xi[:, :nx, :nx] += Q
    # --- innovation
    CT, PCT, S, Sinv = innovation(P, C, R)
    t2 = dC @ PCT[:, None]
    dS = t2 + swap(t2) + C[:, None] @ dP @ CT[:, None] + dR
    K = PCT @ Sinv
    dK = (dP @ CT[:, None] + P[:, None] @ swap(dC) - K[:, None] @ dS) @ Sinv[:, None]
    mdnu = -np.swapaxes(dy, -1, -2) - np.einsum("bzj,bpj->bpz", C, md_p)             # (B, p, nz)
    mean_term = np.einsum("bpz,bzy,bqy->bpq", mdnu, Sinv, mdnu)
    M = np.zeros((B, p, nz, n))
    for i in range(p):
        r = (2 + i) * nx
        M[:, i, :, nx:2 * nx] = -dC[:, i]
        M[:, i, :, r:r + nx] = -C
    U = Sinv[:, None] @ M @ Xi[:, None]                                              # (B, p, nz, n)
    cov_term = np.einsum("bjam,biam->bij", U, M)
    V = Sinv[:, None] @ dS                                                           # (B, p, nz, nz)
    trace_term = 0.5 * np.einsum("biac,bjca->bij", V, V)
    dI = mean_term + cov_term + trace_term
    dI = 0.5 * (dI + swap(dI))
    # --- update
    KS = K @ S
    Pf = P - KS @ swap(K)
    Pf = 0.5 * (Pf + swap(Pf))
    t3 = dK @ swap(KS)[:, None]
    dPf = dP - t3 - swap(t3) - K[:, None] @ dS @ swap(K)[:, None]
    md = md_p + np.einsum("bxz,bpz->bpx", K, mdnu)
    KC = K @ C
    ImKC = np.eye(nx) - KC
    Phu = np.zeros((B, n, n))
    Phu[:, :nx, :nx] = np.eye(nx)
    Phu[:, nx:2 * nx, :nx] = KC
    Phu[:, nx:2 * nx, nx:2 * nx] = ImKC
    Gam = np.zeros((B, n, nz))
    Gam[:, nx:2 * nx] = K
    for i in range(p):
        r = (2 + i) * nx
        dKC = dK[:, i] @ C
        Phu[:, r:r + nx, :nx] = dKC
        Phu[:, r:r + nx, nx:2 * nx] = -dKC - K @ dC[:, i]
        Phu[:, r:r + nx, r:r + nx] = ImKC
        Gam[:, r:r + nx] = dK[:, i]
    Xi = Phu @ Xi @ swap(Phu) + Gam @ R @ swap(Gam)
    Xi = 0.5 * (Xi + swap(Xi))
    return _KFState(Pf, dPf, md, Xi), dI


def mask_measurement(C, dC, dy, R, dR, obs):
    """Make the unobserved channels (``obs (B, nz)`` False) independent unit-variance noise with no information."""
    if obs is None or obs.all():
        return C, dC, dy, R, dR
    o = obs.astype(float)
    C = C * o[:, :, None]
    dC = dC * o[:, None, :, None]
    dy = dy * o[:, :, None]
    both = o[:, :, None] * o[:, None, :]
    R = R * both + np.eye(R.shape[-1]) * (1.0 - o)[:, None, :]
    dR = dR * both[:, None]
    return C, dC, dy, R, dR


def fisher_linear_gaussian(A, C, dA, dC, dy, Q, R, *, dQ=None, dR=None, P0=None, dP0=None,
                           observed=None) -> np.ndarray:
    """Exact expected Fisher information ``(B, p, p)`` of a linear Gaussian state-space model.

    Model (time-varying, ``k = 0 .. T-1``; the deterministic parts of the mean are summarised by ``dy``)::

        x_{k+1} = A_k x_k + b_k + w_k,   w_k ~ N(0, Q_k)        x_0 ~ N(m_0, P0)
        z_k     = C_k x_{k+1} + d_k + v_k,   v_k ~ N(0, R_k)

    Arguments with leading ``(T, B)`` axes; an array with one axis fewer is ``(B, ...)`` (constant
    in time) and one with two fewer is shared by every run and step (sizes 1 broadcast):
    ``A (T, B, nx, nx)``, ``C (T, B, nz, nx)``, ``dA (T, B, p, nx, nx)`` and ``dC (T, B, p, nz, nx)``
    the derivatives with respect to the ``p`` parameters, ``dy (T, B, nz, p)`` the derivative of the
    mean ``E[z_k]``, ``Q (T, B, nx, nx)``, ``R (T, B, nz, nz)`` positive definite, optional
    ``dQ (T, B, p, nx, nx)``, ``dR (T, B, p, nz, nz)``, ``P0 (B, nx, nx)`` (default 0: known
    initial state), ``dP0 (B, p, nx, nx)``, ``observed (T, B)`` or ``(T, B, nz)`` bool (a False
    channel is missing). Computes ``sum_k E[dnu_k^T S_k^-1 dnu_k] + 0.5 tr(S_k^-1 dS_k S_k^-1 dS_k)``
    over the Kalman filter's innovations (see the module docstring).
    """
    A = np.asarray(A, float)
    if A.ndim not in (3, 4) or A.shape[-1] != A.shape[-2]:
        raise ValueError(f"A must have shape (T, B, nx, nx) or (B, nx, nx), got shape {A.shape}")
    nx = A.shape[-1]
    C = np.asarray(C, float)
    if C.ndim not in (3, 4) or C.shape[-1] != nx:
        raise ValueError(f"C must have shape (T, B, nz, {nx}) or (B, nz, {nx}), got shape {C.shape}")
    nz = C.shape[-2]
    dy = np.asarray(dy, float)
    if dy.ndim not in (3, 4) or dy.shape[-2] != nz:
        raise ValueError(f"dy must have shape (T, B, {nz}, p) or (B, {nz}, p), got shape {dy.shape}")
    p = dy.shape[-1]
    shapes = {"A": (nx, nx), "C": (nz, nx), "dA": (p, nx, nx), "dC": (p, nz, nx), "dy": (nz, p),
              "Q": (nx, nx), "R": (nz, nz), "dQ": (p, nx, nx), "dR": (p, nz, nz)}
    given = {"A": A, "C": C, "dA": dA, "dC": dC, "dy": dy, "Q": Q, "R": R, "dQ": dQ, "dR": dR}
    raw = {}
    for name, a in given.items():
        if a is None and name in ("dQ", "dR"):
            a = np.zeros(shapes[name])
        try:
            a = np.asarray(a, float)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be an array of numbers, got {a!r}") from None
        if a.ndim > len(shapes[name]) + 2 or a.shape[max(a.ndim - len(shapes[name]), 0):] != shapes[name]:
            raise ValueError(f"{name} must have shape (T, B) + {shapes[name]}, (B,) + {shapes[name]} or "
                             f"{shapes[name]}, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite")
        raw[name] = a
    timed = [a.shape[0] for n, a in raw.items() if a.ndim == len(shapes[n]) + 2]
    T = max(timed, default=1)
    B = max([a.shape[-len(shapes[n]) - 1] for n, a in raw.items() if a.ndim > len(shapes[n])], default=1)
    arrs = {}
    for name, a in raw.items():
        shape = shapes[name]
        try:
            if a.ndim == len(shape) + 2:
                if a.shape[0] not in (1, T):
                    raise ValueError
                arrs[name] = np.broadcast_to(a, (a.shape[0], B) + shape)
            else:
                arrs[name] = np.broadcast_to(a, (B,) + shape)[None]
        except ValueError:
            raise ValueError(f"{name} has shape {a.shape}, which does not fit T={T} time steps and B={B} runs") \
                from None
    P0 = np.zeros((B, nx, nx)) if P0 is None else np.broadcast_to(np.asarray(P0, float), (B, nx, nx))
    dP0 = np.zeros((B, p, nx, nx)) if dP0 is None else np.broadcast_to(np.asarray(dP0, float), (B, p, nx, nx))
    obs = None
    if observed is not None:
        obs = np.asarray(observed, bool)
        if obs.shape == (T, B):
            obs = np.repeat(obs[:, :, None], nz, axis=2)
        if obs.shape != (T, B, nz):
            raise ValueError(f"observed must have shape ({T}, {B}) or ({T}, {B}, {nz}), got shape {obs.shape}")

    def at(name, k):
        a = arrs[name]
        a = a[k] if a.shape[0] == T else a[0]
        return np.broadcast_to(a, (B,) + a.shape[1:])

    st = kf_init(P0, dP0, p)
    info = np.zeros((B, p, p))
    for k in range(T):
        Ck, dCk, dyk, Rk, dRk = mask_measurement(at("C", k), at("dC", k), at("dy", k), at("R", k), at("dR", k),
                                                  None if obs is None else obs[k])
        st, dI = kf_step(st, at("A", k), at("dA", k), at("Q", k), at("dQ", k), Ck, dCk, dyk, Rk, dRk)
        info += dI
    return 0.5 * (info + swap(info))
