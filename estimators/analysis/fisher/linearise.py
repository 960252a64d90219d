"""The linearisation of a vehicle model along a trajectory for :func:`estimators.analysis.fisher.model.fisher_information`:
the sensitivities and Jacobians (step by step, :class:`_StepLinearisation`, the reference; in blocks of steps,
:class:`_Linearisation`), the deterministic and stochastic information sums (for few runs the mean-only Kalman
recursion is vectorised along the steps of a block: :func:`kf_mean_block`, by prefix scans), the Schur complement
of the nuisance parameters."""

from __future__ import annotations

import numpy as np

from .kalman import innovation, kf_init, kf_step, mask_measurement, swap


def _finite_or_raise(x, k, what):
    ok = np.isfinite(x).reshape(x.shape[0], -1).all(axis=-1)
    if not ok.all():
        b = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"the {what} of run {b} is not finite at step {k}: the drive leaves the model's domain "
                         "(e.g. the four-wheel model at vx <= 0); shorten the drive or mark those steps unobserved")


def _schur(info, k, rcond):
    """Effective information ``I_tt - I_tx I_xx^+ I_xt`` of the first ``k`` of ``(B, k + n, k + n)``."""
    Itt, Itx, Ixx = info[:, :k, :k], info[:, :k, k:], info[:, k:, k:]
    d = np.diagonal(Ixx, axis1=-2, axis2=-1)
    pos = d > 0
    s = np.where(pos, 1.0 / np.sqrt(np.where(pos, d, 1.0)), 0.0)
    w, V = np.linalg.eigh(Ixx * s[:, :, None] * s[:, None, :])
    null = w <= rcond * np.maximum(w.max(axis=-1, keepdims=True), 1.0)
    inv_w = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
    pinv = (V * inv_w[:, None, :]) @ swap(V) * s[:, :, None] * s[:, None, :]
    out = Itt - Itx @ pinv @ swap(Itx)
    return 0.5 * (out + swap(out))


def _diag(v):
    out = np.zeros(v.shape + (v.shape[-1],))
    i = np.arange(v.shape[-1])
    out[..., i, i] = v
    return out


def _hold(active_k, new, old):
    return new if active_k.all() else np.where(active_k.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)


#: model points (steps x runs x finite-difference points) per block of steps (a few MB of work arrays)
_BLOCK_POINTS = 8192


class _StepLinearisation:
    """Walks the trajectory one step at a time (the reference of :class:`_Linearisation`, which computes the
    same in blocks of steps): sensitivities ``S_k = dx_k/dphi`` of ``phi = (theta[idx], [x0])`` and,
    if ``derivatives``, the total derivatives of ``F_k`` and ``Hx_k`` along ``phi`` by central
    differences at the ``1 + 2p`` points ``(x_k +- h_i S_k e_i, phi +- h_i e_i)``, in one model call."""

    def __init__(self, model, u, x0, theta, idx, x0_unknown, x_given, active, derivatives, fd_step, signed=None):
        B, nx = x0.shape
        self.model, self.u, self.theta, self.idx = model, u, theta, idx
        self.x_given, self.active, self.derivatives = x_given, active, derivatives
        k = idx.size
        self.p = p = k + (nx if x0_unknown else 0)
        self.nx, self.B = nx, B
        self.x = x0
        self.S = np.zeros((B, nx, p))
        if x0_unknown:
            self.S[:, :, k:] = np.eye(nx)
        self.eye = np.eye(nx)
        self.npts = 1 + 2 * p if derivatives else 1
        h = np.empty((B, p))
        h[:, :k] = fd_step * theta[:, idx]
        if signed is not None and np.any(signed):     # a signed offset (maybe 0): a step of its scale, at least 1 unit
            h[:, :k] = np.where(signed, fd_step * np.maximum(np.abs(theta[:, idx]), 1.0), h[:, :k])
        if x0_unknown:
            h[:, k:] = fd_step * np.maximum(np.abs(x0), 1.0)
        self.h = h
        dth = np.zeros((self.npts, B, theta.shape[1]))
        if derivatives:
            for i in range(k):
                dth[1 + 2 * i, :, idx[i]] = h[:, i]
                dth[2 + 2 * i, :, idx[i]] = -h[:, i]
        self.TH = theta[None] + dth if derivatives else theta
        self.zG = np.zeros((B, nx, p - k))
        self.zH = np.zeros((B, model.nz, p - k))
        self.block = int(max(1, min(u.shape[0], _BLOCK_POINTS // (B * self.npts))))

    def blocks(self, T_eff):
        """The outputs of :meth:`step` for ``k = 0 .. T_eff - 1`` in blocks of ``self.block`` steps: yields
        ``(k0, F, dF, Hx, dHx, dy)`` with the steps ``k0 .. k0 + n - 1`` as a leading axis ``n`` (``dF, dHx``
        ``None`` without derivatives); the same blocks as :meth:`_Linearisation.blocks`."""
        for k0 in range(0, T_eff, self.block):
            outs = [self.step(k) for k in range(k0, min(T_eff, k0 + self.block))]
            yield (k0,) + tuple(None if o[0] is None else np.stack(o) for o in zip(*outs))

    def _points(self, xc, S):
        if not self.derivatives:
            return xc
        X = np.empty((self.npts, self.B, self.nx))
        X[0] = xc
        dx = np.moveaxis(S * self.h[:, None, :], -1, 0)                          # (p, B, nx)
        X[1::2] = xc[None] + dx
        X[2::2] = xc[None] - dx
        return X

    def _central(self, J):                                                       # (npts, B, a, b) -> (B, p, a, b)
        d = (J[1::2] - J[2::2]) / (2.0 * self.h.T[:, :, None, None])
        return np.moveaxis(d, 0, 1)

    def step(self, k):
        """Advance over step ``k``: returns ``(F, dF or None, Hx, dHx or None, dy (B, nz, p))``."""
        a = self.active[k]
        u = self.u[k] if not self.derivatives else np.broadcast_to(self.u[k], (self.npts,) + self.u[k].shape)
        x_all, F_all, G_all = self.model.step_jac(self._points(self.x, self.S), u, self.TH)
        c = (lambda arr: arr[0]) if self.derivatives else (lambda arr: arr)
        x_next = c(x_all) if self.x_given is None else self.x_given[k]
        x_next = _hold(a, x_next, self.x)
        _finite_or_raise(x_next, k, "state")
        F = _hold(a, c(F_all), self.eye)
        G = np.concatenate([c(G_all)[..., self.idx], self.zG], axis=-1)
        G = _hold(a, G, 0.0)
        S_next = F @ self.S + G
        _, Hx_all, Hp_all = self.model.measure_jac(self._points(x_next, S_next), u, self.TH)
        Hx = c(Hx_all)
        dy = Hx @ S_next + np.concatenate([c(Hp_all)[..., self.idx], self.zH], axis=-1)
        dF = dHx = None
        if self.derivatives:
            dF = _hold(a, self._central(F_all), 0.0)
            dHx = self._central(Hx_all)
            _finite_or_raise(dF, k, "linearisation")
        self.x, self.S = x_next, S_next
        return F, dF, Hx, dHx, dy


class _Linearisation(_StepLinearisation):
    """:class:`_StepLinearisation` batched along the trajectory: the states of a block of steps are known first
    (the given trajectory, or the noise-free one from ``model.rollout``), so the model Jacobians of the whole
    block go through ``step_jac`` and ``measure_jac`` in one call each, with the steps as a leading batch axis
    (one call of 6000 steps instead of 6000 calls of one: numpy's per-call cost dominates at few runs); only the
    sensitivity recursion ``S_{k+1} = F_k S_k + G_k`` runs step by step. The finite-difference points of the
    derivatives need ``S_k``, so they are a second call per block. ``step(k)`` returns what
    :meth:`_StepLinearisation.step` returns (tested equal to rounding), for ``k = 0, 1, 2, ...`` in order."""

    def __init__(self, model, u, x0, theta, idx, x0_unknown, x_given, active, derivatives, fd_step, signed=None):
        super().__init__(model, u, x0, theta, idx, x0_unknown, x_given, active, derivatives, fd_step, signed)
        self.T = u.shape[0]
        self._k0 = self._k1 = 0
        self._out = None

    def blocks(self, T_eff):
        for k0 in range(0, T_eff, self.block):
            if k0 != self._k1:
                raise RuntimeError(f"_Linearisation.blocks: steps are taken in order (next {self._k1})")
            self._advance(k0)
            n = min(T_eff, self._k1) - k0
            yield (k0,) + tuple(None if a is None else a[:n] for a in self._out)

    def step(self, k):
        if k == self._k1:
            self._advance(k)
        elif not self._k0 <= k < self._k1:
            raise RuntimeError(f"_Linearisation.step({k}): steps are taken in order (next {self._k1})")
        j = k - self._k0
        F, dF, Hx, dHx, dy = self._out
        return F[j], None if dF is None else dF[j], Hx[j], None if dHx is None else dHx[j], dy[j]

    def _trajectory(self, k0, k1):
        """``(n + 1, B, nx)``: the state before step ``k0`` and after each step ``k0 .. k1 - 1`` (held after a
        run's last active step, as :meth:`_StepLinearisation.step` holds it)."""
        n = k1 - k0
        X = np.empty((n + 1, self.B, self.nx))
        X[0] = self.x
        if self.x_given is not None:
            X[1:] = self.x_given[k0:k1]
        else:
            X[1:] = self.model.rollout(self.x, self.u[k0:k1], self.theta)
        act = self.active[k0:k1]
        if not act.all():      # a run's states after its last active step are that step's (active is a prefix)
            pos = np.cumsum(act, axis=0)                                       # (n, B) in 0 .. n
            X[1:] = np.take_along_axis(X, pos[:, :, None], axis=0)
        return X

    def _advance(self, k0):
        k1 = min(self.T, k0 + self.block)
        n, B, nx, p, k = k1 - k0, self.B, self.nx, self.p, self.idx.size
        X = self._trajectory(k0, k1)
        act = self.active[k0:k1]
        U = self.u[k0:k1]
        TH = np.broadcast_to(self.theta, (n,) + self.theta.shape)
        _, F, G_all = self.model.step_jac(X[:-1], U, TH)
        G = np.zeros((n, B, nx, p))
        G[..., :k] = G_all[..., self.idx]
        if not act.all():
            F = np.where(act[:, :, None, None], F, self.eye)
            G = np.where(act[:, :, None, None], G, 0.0)
        S = np.empty((n + 1, B, nx, p))
        S[0] = self.S
        for j in range(n):
            S[j + 1] = F[j] @ S[j] + G[j]
        Xn, Sn = X[1:], S[1:]
        dF = dHx = None
        if self.derivatives:
            d = self.npts
            Ud = np.broadcast_to(U, (d,) + U.shape)
            THd = np.broadcast_to(self.TH[:, None], (d, n) + self.theta.shape)
            _, F_pts, _ = self.model.step_jac(self._block_points(X[:-1], S[:-1]), Ud, THd)
            _, Hx_pts, Hp_pts = self.model.measure_jac(self._block_points(Xn, Sn), Ud, THd)
            Hx, Hp = Hx_pts[0], Hp_pts[0]
            dF = self._block_central(F_pts)
            if not act.all():
                dF = np.where(act[:, :, None, None, None], dF, 0.0)
            dHx = self._block_central(Hx_pts)
        else:
            _, Hx, Hp = self.model.measure_jac(Xn, U, TH)
        dy = Hx @ Sn
        dy[..., :k] += Hp[..., self.idx]
        bad_x = _first_nonfinite(Xn)
        bad_f = _first_nonfinite(dF) if dF is not None else None
        if bad_x is not None and (bad_f is None or bad_x[0] <= bad_f[0]):
            _finite_or_raise(Xn[bad_x[0]], k0 + bad_x[0], "state")
        if bad_f is not None:
            _finite_or_raise(dF[bad_f[0]], k0 + bad_f[0], "linearisation")
        self.x, self.S = X[-1], S[-1]
        self._k0, self._k1 = k0, k1
        self._out = (F, dF, Hx, dHx, dy)

    def _block_points(self, xc, S):                     # (n, B, nx), (n, B, nx, p) -> (npts, n, B, nx)
        X = np.empty((self.npts,) + xc.shape)
        X[0] = xc
        dx = np.moveaxis(S * self.h[:, None, :], -1, 0)                          # (p, n, B, nx)
        X[1::2] = xc[None] + dx
        X[2::2] = xc[None] - dx
        return X

    def _block_central(self, J):                        # (npts, n, B, a, b) -> (n, B, p, a, b)
        d = (J[1::2] - J[2::2]) / (2.0 * self.h.T[:, None, :, None, None])
        return np.moveaxis(d, 0, 2)


def _first_nonfinite(a):
    """``(step,)`` of the first step of ``a (n, ...)`` with a non-finite entry, or ``None``."""
    ok = np.isfinite(a).reshape(a.shape[0], -1).all(axis=-1)
    return None if ok.all() else (int(np.argmin(ok)),)


def _deterministic(lin, sig, obs, T_eff):
    """Sensitivity propagation ``S_{k+1} = F_k S_k + G_k``, ``I = sum H_k^T R^-1 H_k`` (B, p, p)."""
    w = 1.0 / sig**2                                                            # (B, nz)
    info = np.zeros((lin.B, lin.p, lin.p))
    for k0, _, _, _, _, H in lin.blocks(T_eff):
        H = H * obs[k0:k0 + H.shape[0], :, :, None]                              # (n, B, nz, p)
        info += np.einsum("nbzi,bz,nbzj->bij", H, w, H)
    return info


def _stochastic(lin, sig, Q, obs, T_eff):
    """Innovation-form information of the model linearised along the trajectory (B, p, p): with the derivatives
    of the linearisation :func:`kf_step` step by step; without them :func:`kf_step_mean` step by step, or for at most
    :data:`SCAN_MAX_RUNS` runs :func:`kf_mean_block` (the same to rounding, vectorised along the steps)."""
    B, nx, p = lin.B, lin.nx, lin.p
    nz = sig.shape[1]
    R = _diag(sig**2)
    zQ = np.zeros((B, p, nx, nx))
    zR = np.zeros((B, p, nz, nz))
    zC = np.zeros((B, p, nz, nx))
    st = kf_init(np.zeros((B, nx, nx)), zQ, p)
    info = np.zeros((B, p, p))
    Pf, md = st.Pf, st.md
    scan = not lin.derivatives and B <= SCAN_MAX_RUNS
    for k0, F, dF, C, dC, dy in lin.blocks(T_eff):
        n = F.shape[0]
        o = obs[k0:k0 + n] & lin.active[k0:k0 + n, :, None]                       # (n, B, nz)
        if scan:
            C, dy, Rk = mask_block(C, dy, R, o)
            Pf, Mt, dI = kf_mean_block(Pf, swap(md), F, Q, C, dy, Rk)
            md = swap(Mt)
            info += dI
            continue
        for j in range(n):
            Cj, dCj, dyj, Rj, dRj = mask_measurement(C[j], zC if dC is None else dC[j], dy[j], R, zR, o[j])
            if lin.derivatives:
                st, dI = kf_step(st, F[j], dF[j], Q, zQ, Cj, dCj, dyj, Rj, dRj)
            else:
                Pf, md, dI = kf_step_mean(Pf, md, F[j], Q, Cj, dyj, Rj)
            info += dI
    return info


def mask_block(C, dy, R, o):
    """:func:`mask_measurement` (without derivatives) for a block of steps: ``C (n, B, nz, nx)``, ``dy (n, B, nz, p)``,
    ``R (B, nz, nz)``, ``o (n, B, nz)`` bool; returns ``R`` as given when every channel is observed, else per step."""
    if o.all():
        return C, dy, R
    w = o.astype(float)
    both = w[..., :, None] * w[..., None, :]
    return C * w[..., None], dy * w[..., None], R * both + np.eye(R.shape[-1]) * (1.0 - w)[..., None, :]


def prefix_scan(combine, elems):
    """The inclusive prefixes ``e_0, e_0 . e_1, e_0 . e_1 . e_2, ...`` of an associative ``combine(earlier, later)``
    over ``elems`` (a tuple of arrays with the steps as a leading axis ``n``), by the work-efficient odd-even scan:
    about ``2 n`` combinations in ``2 log2(n)`` vectorised calls of ``combine``, no Python loop over the steps."""
    n = elems[0].shape[0]
    if n == 1:
        return elems
    m = n // 2
    pairs = prefix_scan(combine, combine(tuple(e[0:2 * m:2] for e in elems), tuple(e[1:2 * m:2] for e in elems)))
    out = tuple(np.empty_like(e) for e in elems)
    for o, e, q in zip(out, elems, pairs):
        o[0], o[1:2 * m:2] = e[0], q                                          # prefixes ending at 0, 1, 3, 5, ...
    if n > 2:                                                                 # ... and at 2, 4, ...
        rest = combine(tuple(q[:(n - 1) // 2] for q in pairs), tuple(e[2:n:2] for e in elems))
        for o, r in zip(out, rest):
            o[2:n:2] = r
    return out


def _riccati_combine(a, b):
    """Särkkä & García-Fernández's (2021, "Temporal parallelization of Bayesian smoothers") filtering elements
    ``(A, C, J)`` of the covariance, ``a`` before ``b``."""
    Ai, Ci, Ji = a
    Aj, Cj, Jj = b
    M = np.linalg.inv(np.eye(Ai.shape[-1]) + Ci @ Jj)
    AjM = Aj @ M
    C = AjM @ Ci @ swap(Aj) + Cj
    J = (swap(Ai) @ swap(M)) @ Jj @ Ai + Ji
    return AjM @ Ai, 0.5 * (C + swap(C)), 0.5 * (J + swap(J))


def _affine_combine(a, b):
    """``x -> Phi x + g``, ``a`` applied before ``b``."""
    return b[0] @ a[0], b[0] @ a[1] + b[1]


def riccati_scan(Pf, A, Q, C, R):
    """The filtered covariances ``(n, B, nx, nx)`` after each of ``n`` steps of ``P = A Pf A^T + Q``,
    ``Pf' = P - P C^T (C P C^T + R)^-1 C P`` from ``Pf (B, nx, nx)`` (``A (n, B, nx, nx)``, ``C (n, B, nz, nx)``,
    ``Q (B, nx, nx)``, ``R (B, nz, nz)`` or ``(n, B, nz, nz)``), as a prefix scan of the filtering elements
    (equal to the recursion to rounding, ~1e-14 relative over 6000 steps: tested)."""
    Pk = np.broadcast_to(Q, A.shape).copy()                                   # the elements' prior: zero covariance
    Pk[0] = A[0] @ Pf @ swap(A[0]) + Q                                        # ... but the first step's
    CT = swap(C)
    S = C @ Pk @ CT + R
    ImKC = np.eye(A.shape[-1]) - Pk @ CT @ np.linalg.solve(S, C)
    EA = ImKC @ A
    EA[0] = 0.0
    EC = ImKC @ Pk
    CA = C @ A
    EJ = swap(CA) @ np.linalg.solve(S, CA)
    EJ[0] = 0.0
    return prefix_scan(_riccati_combine, (EA, 0.5 * (EC + swap(EC)), 0.5 * (EJ + swap(EJ))))[1]


#: at most this many runs, :func:`_stochastic` scans along the steps (:func:`kf_mean_block`: numpy's per-call cost
#: dominates a step loop of few runs); with more, the step loop's calls are full of work, and the scan's extra work
#: (about 3x) would cost more than the calls it saves
SCAN_MAX_RUNS = 4


def kf_mean_block(Pf, Mt, A, Q, C, dy, R):
    """:func:`kf_step_mean` over a block of ``n`` steps, vectorised along them (``A (n, B, nx, nx)``,
    ``C (n, B, nz, nx)``, ``dy (n, B, nz, p)``, ``R (B, nz, nz)`` or ``(n, B, nz, nz)``; ``Mt (B, nx, p)`` the
    transposed mean sensitivity ``md``): the filtered covariances by :func:`riccati_scan`, then the gains, the mean
    sensitivity's affine recursion ``Mt' = (I - K C) A Mt - K dy`` (a prefix scan too) and the innovations'
    information for all steps at once. Returns ``(Pf, Mt, dI (B, p, p))``; equal to :func:`kf_step_mean` step by
    step to rounding (tested)."""
    Pfs = riccati_scan(Pf, A, Q, C, R)
    P = A @ np.concatenate([Pf[None], Pfs[:-1]]) @ swap(A) + Q                    # (n, B, nx, nx) predicted
    PCT = P @ swap(C)
    S = C @ PCT + R
    S = 0.5 * (S + swap(S))
    Sinv = np.linalg.inv(S)
    Sinv = 0.5 * (Sinv + swap(Sinv))
    K = PCT @ Sinv                                                                # (n, B, nx, nz)
    CA = C @ A
    Phi, g = prefix_scan(_affine_combine, (A - K @ CA, -(K @ dy)))              # steps 0 .. j composed
    Ms = np.concatenate([Mt[None], Phi[:-1] @ Mt + g[:-1]])                      # Mt before each step
    nu = -dy - CA @ Ms                                                            # (n, B, nz, p)
    dI = np.einsum("nbzp,nbzy,nbyq->bpq", nu, Sinv, nu, optimize=True)
    return Pfs[-1], Phi[-1] @ Mt + g[-1], 0.5 * (dI + swap(dI))


def kf_step_mean(Pf, md, A, Q, C, dy, R):
    """:func:`kf_step` when every derivative of the linearisation is zero (``covariance_terms=False``): then
    ``dP = dS = dK = 0``, the sensitivity blocks of ``Xi`` stay zero and the information is the mean term alone, so
    only ``P`` and the mean sensitivity ``md`` are propagated, with :func:`kf_step`'s operations (the same numbers
    to the bit, a quarter of the work). Returns ``(Pf, md, dI)``."""
    AT = swap(A)
    P = A @ Pf @ AT + Q
    md_p = np.einsum("bij,bpj->bpi", A, md)
    _, PCT, S, Sinv = innovation(P, C, R)
    K = PCT @ Sinv
    mdnu = -np.swapaxes(dy, -1, -2) - np.einsum("bzj,bpj->bpz", C, md_p)             # (B, p, nz)
    dI = np.einsum("bpz,bzy,bqy->bpq", mdnu, Sinv, mdnu)
    dI = 0.5 * (dI + swap(dI))
    KS = K @ S
    Pf = P - KS @ swap(K)
    Pf = 0.5 * (Pf + swap(Pf))
    md = md_p + np.einsum("bxz,bpz->bpx", K, mdnu)
    return Pf, md, dI
