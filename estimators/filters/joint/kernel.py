"""Compiled joint UKF / joint EKF (:mod:`estimators.filters.joint.filters` is the reference): one run per call of a row
function, over ``T`` steps, fused with the outlier gate, the health monitor and the estimate outputs. Each
filter has its own entry point, :func:`jukf_rows` and :func:`jekf_rows` (a run compiles only the filter it
uses): the one driver :func:`joint_rows` (inlined) with the filter's predict-and-update, :func:`_ukf` or
:func:`_ekf`, and its work arrays.

Belief row: ``[a (n) | Pa (n*n)]``, ``a = [x, phi]``, ``n = nx + k``.
"""

from __future__ import annotations

import math

import numpy as np

from ...kernels import model as M
from ...kernels._nb import njit
from ...kernels.common import (all_finite1, est_index, full_theta, load_row, row_constants, row_work, sizes,
                               step_inputs, store_row, thetas, ukf_weights, write_estimate)
from ...kernels.health import gate_passes, health_step
from ...kernels.innovations import whiten
from ...kernels.layout import DI_PON, G_GAMMA, G_NREQ, G_NS, G_NU, G_OFF_MC, G_SWON, G_W, ST_FALLBACK
from ...kernels.linalg import (condition, condition_work, copy1, copy2, cross_covariance, is_pd, joseph, mm, mm_bt,
                               sandwich, sigma_points, symmetrize, unscented_transform)

FROZEN_VAR = 1e-30


@njit(inline="always")
def _prior(a, Pa, qp, Q, nx, k, on, Pa0, Qa):
    copy2(Pa0, Pa)
    if not on:
        for i in range(nx):
            for j in range(k):
                Pa0[i, nx + j] = 0.0
                Pa0[nx + j, i] = 0.0
        for i in range(k):
            for j in range(k):
                Pa0[nx + i, nx + j] = FROZEN_VAR if i == j else 0.0
    Qa[:, :] = 0.0
    for i in range(nx):
        for j in range(nx):
            Qa[i, j] = Q[i, j]
    for j in range(k):
        Qa[nx + j, nx + j] = qp[j] if on else 0.0


@njit(inline="always")
def ukf_work(g):
    """Scratch arrays of :func:`_ukf` of one run."""
    nx, nz, k, nth = sizes(g)
    n = nx + k
    S = int(g[G_NS])
    return (np.empty((S, n)), np.empty(nth), np.empty((S, n)), np.empty(n), np.empty(n), np.empty((n, n)),
            np.empty((S, nz)), np.empty(nz), np.empty(nz), np.empty((nz, nz)), np.empty((n, nz)), np.empty((n, nz)),
            np.empty((n, n)), np.empty((n, n)), np.empty(nz),
            (np.empty((S, nth)), np.empty((M.FW_POINT_ROWS, S))))


@njit(inline="always")
def _ukf(g, mc, idx, u, z, obs, a, Pa0, Qa, R, thk, nx, k, a_new, Pa_new, cw, uw):
    """Joint UKF predict + gated update of one run. Returns ``(ok, nis, accepted)``."""
    n = nx + k
    nz = z.shape[0]
    S, Wm, Wc, scale = ukf_weights(g)
    sa, th, sf, xo, a_pred, P_pred, zs, zo, zhat, Sz, C, K, A, L, y, (TH, pw) = uw
    if not sigma_points(a, Pa0, scale, sa, A, L):
        return False, 0.0, True
    thetas(thk, idx, sa, nx, TH)
    M.step_points(sa, u, TH, mc, sf, pw)        # all points through the model in one call (the states: the first nx)
    for i in range(S):
        for j in range(k):
            sf[i, nx + j] = sa[i, nx + j]
    unscented_transform(sf, Wm, Wc, a_pred, P_pred)
    for i in range(n):
        for j in range(n):
            P_pred[i, j] += Qa[i, j]
    if not sigma_points(a_pred, P_pred, scale, sf, A, L):
        return False, 0.0, True
    if M.measure_uses_theta(mc):
        thetas(thk, idx, sf, nx, TH)
    M.measure_points(sf, 0, u, TH, mc, zs)
    unscented_transform(zs, Wm, Wc, zhat, Sz)
    for i in range(nz):
        y[i] = z[i] - zhat[i]
        for j in range(nz):
            Sz[i, j] += R[i, j]
    cross_covariance(sf, a_pred, zs, zhat, Wc, C)
    return _gated(g, a_pred, P_pred, y, Sz, C, obs, a_new, Pa_new, K, cw)


@njit(inline="always")
def _gated(g, a_pred, P_pred, y, Sz, C, obs, a_new, Pa_new, K, cw):
    """Condition, gate, and condition on nothing when rejected (``GaussianEstimator._gated_condition``).
    Returns ``(ok, nis, accepted)``; ``K`` the gain used. The innovation and its covariance are copied to ``cw[2]``,
    ``cw[3]`` (for the log-likelihood and the whiteness test)."""
    nz = y.shape[0]
    copy1(cw[2], y)
    copy2(cw[3], Sz)
    dof = 0
    for j in range(nz):
        dof += 1 if obs[j] else 0
    use = cw[0]
    nis = 0.0
    accepted = True
    for attempt in range(2):
        ok, q = condition(a_pred, P_pred, y, Sz, C, obs if attempt == 0 else use, a_new, Pa_new, K, cw[1])
        if not ok:
            return False, 0.0, True
        if attempt == 0:
            nis = q
            accepted = gate_passes(g, nis, dof)
            if accepted:
                break
            use[:] = False     # rejected: condition on nothing
    return True, nis, accepted


@njit(inline="always")
def _ekf(g, mc, idx, u, z, obs, a, Pa0, Qa, R, thk, nx, k, a_new, Pa_new, cw, ew):
    """Joint EKF predict + gated update (Joseph form) of one run (``ew``: :func:`ekf_work`, unused: the step allocates
    its arrays). Returns ``(ok, nis, accepted)``."""
    n = nx + k
    nz = z.shape[0]
    nth = thk.shape[0]
    th = np.empty(nth)
    full_theta(thk, idx, a[nx:], th)
    x_pred = np.empty(nx)
    F = np.empty((nx, nx))
    G = np.empty((nx, nth))
    M.step_jac(a[:nx], u, th, mc, x_pred, F, G)
    Fa = np.zeros((n, n))
    for i in range(nx):
        for j in range(nx):
            Fa[i, j] = F[i, j]
    for j in range(k):
        for i in range(nx):
            Fa[i, nx + j] = G[i, idx[j]] * th[idx[j]]
        Fa[nx + j, nx + j] = 1.0
    a_pred = np.empty(n)
    for i in range(nx):
        a_pred[i] = x_pred[i]
    for j in range(k):
        a_pred[nx + j] = a[nx + j]
    P_pred = np.empty((n, n))
    sandwich(Fa, Pa0, P_pred)
    for i in range(n):
        for j in range(n):
            P_pred[i, j] += Qa[i, j]
    symmetrize(P_pred)
    if not all_finite1(P_pred.ravel()) or not is_pd(P_pred, np.empty((n, n))):
        return False, 0.0, True
    zh = np.empty(nz)
    Hx = np.empty((nz, nx))
    Ht = np.empty((nz, nth))
    M.measure_jac(x_pred, u, th, mc, zh, Hx, Ht)
    H = np.empty((nz, n))
    for i in range(nz):
        for j in range(nx):
            H[i, j] = Hx[i, j]
    for j in range(k):
        for i in range(nz):
            H[i, nx + j] = Ht[i, idx[j]] * th[idx[j]]
    C = np.empty((n, nz))
    mm_bt(P_pred, H, C)
    Sz = np.empty((nz, nz))
    mm(H, C, Sz)
    for i in range(nz):
        for j in range(nz):
            Sz[i, j] += R[i, j]
    K = np.empty((n, nz))
    ok, nis, accepted = _gated(g, a_pred, P_pred, z - zh, Sz, C, obs, a_new, Pa_new, K, cw)
    if not ok:
        return False, 0.0, True
    joseph(P_pred, K, H, R, Pa_new)
    return True, nis, accepted


@njit(inline="always")
def ekf_work(g):
    """Scratch arrays of :func:`_ekf` of one run: none (it allocates its own)."""
    return ()


@njit(inline="always")
def joint_work(g):
    """Scratch arrays of one run that both filters use (reused over the runs of a chunk)."""
    nx, nz, k, nth = sizes(g)
    n = nx + k
    return (np.empty(n), np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty((n, n)),
            np.empty(nz, dtype=np.bool_), np.empty(nz), np.empty((n, n)),
            (np.empty(nz, dtype=np.bool_), condition_work(n, nz), np.empty(nz), np.empty((nz, nz))),
            (np.empty(nz), np.empty((nz, nz))))


@njit(entry=True)
def jukf_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st):
    """The joint UKF's kernel: :func:`joint_rows` with :func:`_ukf`."""
    joint_rows(_ukf, ukf_work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo,
               hio, hbo, st)


@njit(entry=True)
def jekf_rows(b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st):
    """The joint EKF's kernel: :func:`joint_rows` with :func:`_ekf`."""
    joint_rows(_ekf, ekf_work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo,
               hio, hbo, st)


# inlined into each filter's entry point (numba IR), which then compiles the one step it passes
@njit(inline="always")
def joint_rows(step, work, b0, b1, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio,
               hbo, st):
    """Runs ``b0 .. b1 - 1`` of the joint filter whose predict-and-update is ``step`` (scratch from ``work(g)``; one
    workspace for all the runs), called over all runs or on chunks of runs in threads
    (``CompiledMixin._run_kernel``)."""
    wk = joint_work(g)
    sw = work(g)
    idx = est_index(g)
    rw = row_work(sf_in, si_in, cst)
    for b in range(b0, b1):
        joint_row(step, b, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo,
                  st, wk, sw, idx, rw)


@njit(inline="always")
def joint_row(step, b, T, us, zs, sf_in, sf_out, si_in, si_out, cst, g, pos0, xo, Po, tho, thco, hfo, hio, hbo, st,
              wk, sw, idx, rw):
    nx, nz, k, nth = sizes(g)
    n = nx + k
    Lb = n + n * n
    W = int(g[G_W])
    mc = g[int(g[G_OFF_MC]):int(g[G_OFF_MC]) + M.MC_LEN]
    gamma = g[G_GAMMA]
    dt = mc[2]
    row, di, cb = load_row(b, sf_in, si_in, cst, rw)
    Q, R, thk, lo, hi = row_constants(g, cb)
    a, Pa, Pa0, Qa, a_new, Pa_new, obs, zz, Lw, cw, (ev, Lz) = wk
    for i in range(n):
        a[i] = row[i]
        for j in range(n):
            Pa[i, j] = row[n + i * n + j]
    df = row[Lb:]
    u, z = np.empty(int(g[G_NU])), np.empty(nz)
    stop, stop_code, stop_ch = T, 0, 0
    for t in range(T):
        code, ch, nmiss = step_inputs(us, zs, t, b, u, z, obs, zz)
        if code != 0:
            stop, stop_code, stop_ch = t, code, ch
            break
        on = di[DI_PON] != 0
        _prior(a, Pa, df[:k], Q, nx, k, on, Pa0, Qa)
        ok, nis, accepted = step(g, mc, idx, u, zz, obs, a, Pa0, Qa, R, thk, nx, k, a_new, Pa_new, cw, sw)
        logdet = 0.0
        if ok:     # the innovation's whitening (a non-PD covariance: the reference's repair)
            ok, logdet, _d = whiten(cw[2], cw[3], obs, accepted, Lz, ev)
        if ok:     # JointUKF._finish: repair (here: only check), clip, frozen parameters put back
            symmetrize(Pa_new)
            ok = all_finite1(Pa_new.ravel()) and is_pd(Pa_new, Lw)
        if ok:
            for j in range(k):
                v = a_new[nx + j]
                a_new[nx + j] = min(max(v, lo[j]), hi[j])
            if not on:
                for j in range(k):
                    a_new[nx + j] = a[nx + j]
                for i in range(nx):
                    for j in range(k):
                        Pa_new[i, nx + j] = 0.0
                        Pa_new[nx + j, i] = 0.0
                for i in range(k):
                    for j in range(k):
                        Pa_new[nx + i, nx + j] = Pa[nx + i, nx + j]
            # Estimator._belief_finite: a sum is finite iff all its terms are
            tot = nis
            for i in range(nx):
                tot += a_new[i]
            for i in range(nx):
                for j in range(nx):
                    tot += Pa_new[i, j]
            for i in range(k):
                tot += a_new[nx + i]
                for j in range(k):
                    tot += Pa_new[nx + i, nx + j]
            ok = math.isfinite(tot)
        if not ok:
            stop, stop_code, stop_ch = t, ST_FALLBACK, 0
            break
        copy1(a, a_new)
        copy2(Pa, Pa_new)
        for j in range(k):
            df[j] = df[j] * gamma
        rel_max = 0.0
        if g[G_SWON] != 0.0:     # over the requested parameters (the considered ones never shrink)
            for j in range(int(g[G_NREQ])):
                rel_max = max(rel_max, math.sqrt(Pa[nx + j, nx + j]))
        dof = nz - nmiss
        health_step(g, df, di, (pos0 + t) % W, nis, dof, accepted, nmiss, a[nx:], rel_max, dt, hfo, hio, hbo, t, b,
                    ev, logdet)
        write_estimate(a[:nx], Pa[:nx, :nx], a[nx:], Pa[nx:, nx:], t, b, xo, Po, tho, thco)
    for i in range(n):
        row[i] = a[i]
        for j in range(n):
            row[n + i * n + j] = Pa[i, j]
    store_row(b, row, di, sf_out, si_out)
    st[b, 0], st[b, 1], st[b, 2] = stop, stop_code, stop_ch
