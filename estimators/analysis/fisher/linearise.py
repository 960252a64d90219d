"""The linearisation of a vehicle model along a trajectory for :func:`estimators.analysis.fisher.model.fisher_information`:
the sensitivities and Jacobians (step by step, :class:`_StepLinearisation`, the reference; in blocks of steps,
:class:`_Linearisation`), the deterministic and stochastic information sums, the Schur complement of the
nuisance parameters."""

from __future__ import annotations

import numpy as np

from .kalman import kf_init, kf_step, mask_measurement, swap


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


#: model points (steps x runs x finite-difference points) per block of :class:`_Linearisation` (a few MB of work arrays)
_BLOCK_POINTS = 8192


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
        self.block = int(max(1, min(self.T, _BLOCK_POINTS // (self.B * self.npts))))
        self._k0 = self._k1 = 0
        self._out = None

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
    for k in range(T_eff):
        _, _, _, _, H = lin.step(k)
        H = H * obs[k][:, :, None]                                              # (B, nz, p)
        info += np.einsum("bzi,bz,bzj->bij", H, w, H)
    return info


def _stochastic(lin, sig, Q, obs, T_eff):
    """Innovation-form information of the model linearised along the trajectory (B, p, p)."""
    B, nx, p = lin.B, lin.nx, lin.p
    nz = sig.shape[1]
    R = _diag(sig**2)
    zQ = np.zeros((B, p, nx, nx))
    zR = np.zeros((B, p, nz, nz))
    zA = np.zeros((B, p, nx, nx))
    zC = np.zeros((B, p, nz, nx))
    st = kf_init(np.zeros((B, nx, nx)), zQ, p)
    info = np.zeros((B, p, p))
    Pf, md = st.Pf, st.md
    for k in range(T_eff):
        F, dF, C, dC, dy = lin.step(k)
        o = obs[k] & lin.active[k][:, None]
        C, dC, dy, Rk, dRk = mask_measurement(C, zC if dC is None else dC, dy, R, zR, o)
        if lin.derivatives:
            st, dI = kf_step(st, F, zA if dF is None else dF, Q, zQ, C, dC, dy, Rk, dRk)
        else:
            Pf, md, dI = kf_step_mean(Pf, md, F, Q, C, dy, Rk)
        info += dI
    return info


def kf_step_mean(Pf, md, A, Q, C, dy, R):
    """:func:`kf_step` when every derivative of the linearisation is zero (``covariance_terms=False``): then
    ``dP = dS = dK = 0``, the sensitivity blocks of ``Xi`` stay zero and the information is the mean term alone, so
    only ``P`` and the mean sensitivity ``md`` are propagated, with :func:`kf_step`'s operations (the same numbers
    to the bit, a quarter of the work). Returns ``(Pf, md, dI)``."""
    AT = swap(A)
    P = A @ Pf @ AT + Q
    md_p = np.einsum("bij,bpj->bpi", A, md)
    CT = swap(C)
    PCT = P @ CT
    S = C @ PCT + R
    S = 0.5 * (S + swap(S))
    Sinv = np.linalg.inv(S)
    Sinv = 0.5 * (Sinv + swap(Sinv))
    K = PCT @ Sinv
    mdnu = -np.swapaxes(dy, -1, -2) - np.einsum("bzj,bpj->bpz", C, md_p)             # (B, p, nz)
    dI = np.einsum("bpz,bzy,bqy->bpq", mdnu, Sinv, mdnu)
    dI = 0.5 * (dI + swap(dI))
    KS = K @ S
    Pf = P - KS @ swap(K)
    Pf = 0.5 * (Pf + swap(Pf))
    md = md_p + np.einsum("bxz,bpz->bpx", K, mdnu)
    return Pf, md, dI
