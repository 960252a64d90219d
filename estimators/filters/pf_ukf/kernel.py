"""Compiled hot path of the Liu-West particle filter + UKF (:class:`estimators.filters.pf_ukf.filter.LiuWestPFUKF` is the
reference and the driver).

The particle filter's step is a handful of batched operations over ``B x M`` particles, cheap to keep in
numpy except where every particle goes through the model. Compiled here:

* :func:`state_ukf`: the state UKF's prediction and innovation moments (sigma points through the RK4 step
  and the sensor, unscented transforms, cross covariance), one run after the other;
* :func:`particles_predict`: every particle's own state prediction ``x_i^- = f(x_i, u, theta_i)`` and
  measurement ``h(x_i^-, u, theta_i)``;
* :func:`particles_update`: the particles' innovations against the shared gain, their quadratic forms and
  filtered states;
* :func:`particles_move`: the Liu-West kernel move after resampling (parents gathered, shrunk towards the
  mean, jittered, their states moved along the state-on-parameter regression).

The particle kernels work on the flattened particle index ``f = b M + i`` from ``i0`` to ``i1`` (GIL
released) so that :func:`estimators.kernels.backend.run_rows` can give each thread a chunk, also within
one run. Everything else (means, resampling indices, the random draws from the runs' own streams, the
outlier gate, health) stays in the reference's numpy code, so the two backends differ only by the rounding
of these kernels (1e-12, tested to 1e-9). A failed Cholesky in :func:`state_ukf` is reported; the driver
then runs the reference's prediction, which raises as before.
"""

from __future__ import annotations

import numpy as np

from ...kernels import model as K
from ...kernels._nb import njit
from ...kernels.linalg import cross_covariance, sigma_points, unscented_transform

#: particles of one run that go through the model together (:func:`estimators.kernels.model.step_points`)
PARTICLE_BLOCK = 64


@njit(entry=True)
def state_ukf(x, P, u, theta, Q, R, Wm, Wc, scale, mc, xp, Pp, zp, S, C):
    """State UKF of ``B`` runs: ``x (B, nx)``, ``P (B, nx, nx)`` the posterior, ``u (B, nu)``, ``theta (B, ntheta)``,
    ``Q (B, nx, nx)``, ``R (B, nz, nz)``; writes ``xp, Pp`` (prediction, ``+ Q``), ``zp, S`` (predicted measurement,
    ``+ R``) and ``C (B, nx, nz)`` from sigma points re-drawn after the prediction (``ukf_predict``,
    ``ukf_innovation``). Returns False (the outputs then incomplete) where a Cholesky fails."""
    B, nx = x.shape
    nz = R.shape[1]
    Sn = Wm.shape[0]
    sx, sf, zs = np.empty((Sn, nx)), np.empty((Sn, nx)), np.empty((Sn, nz))
    A, L = np.empty((nx, nx)), np.empty((nx, nx))
    TH, wk = np.empty((Sn, theta.shape[1])), np.empty((K.FW_POINT_ROWS, Sn))
    for b in range(B):
        if not sigma_points(x[b], P[b], scale, sx, A, L):
            return False
        for i in range(Sn):
            for j in range(TH.shape[1]):
                TH[i, j] = theta[b, j]
        K.step_points(sx, u[b], TH, mc, sf, wk)
        unscented_transform(sf, Wm, Wc, xp[b], Pp[b])
        for i in range(nx):
            for j in range(nx):
                Pp[b, i, j] += Q[b, i, j]
        if not sigma_points(xp[b], Pp[b], scale, sf, A, L):
            return False
        K.measure_points(sf, 0, u[b], TH, mc, zs)
        unscented_transform(zs, Wm, Wc, zp[b], S[b])
        for i in range(nz):
            for j in range(nz):
                S[b, i, j] += R[b, i, j]
        cross_covariance(sf, xp[b], zs, zp[b], Wc, C[b])
    return True


@njit(entry=True)
def particles_predict(i0, i1, xs, phi, u, thk, idx, mc, xs_pred, zs_pred):
    """Particles ``i0 .. i1 - 1`` of the flattened cloud: ``xs_pred = f(xs, u, theta)``, ``zs_pred =
    h(xs_pred, u, theta)`` with ``theta`` the run's known parameters and ``exp(phi)`` at ``idx``.
    ``xs (B, M, nx)``, ``phi (B, M, k)``, ``u (B, nu)``, ``thk (B, ntheta)``."""
    M, nx, k = xs.shape[1], xs.shape[2], phi.shape[2]
    nz, nth = zs_pred.shape[2], thk.shape[1]
    f = i0
    while f < i1:       # blocks of particles of one run through the model side by side
        b, i = f // M, f % M
        n = min(PARTICLE_BLOCK, i1 - f, M - i)
        X, TH, XO, Z = np.empty((n, nx)), np.empty((n, nth)), np.empty((n, nx)), np.empty((n, nz))
        ub = u[b]
        for j in range(n):
            for a in range(nx):
                X[j, a] = xs[b, i + j, a]
            for a in range(nth):
                TH[j, a] = thk[b, a]
            for a in range(k):
                TH[j, idx[a]] = np.exp(phi[b, i + j, a])
        K.step_points(X, ub, TH, mc, XO, np.empty((K.FW_POINT_ROWS, n)))
        K.measure_points(XO, 0, ub, TH, mc, Z)
        for j in range(n):
            for a in range(nx):
                xs_pred[b, i + j, a] = XO[j, a]
            for a in range(nz):
                zs_pred[b, i + j, a] = Z[j, a]
        f += n


@njit(entry=True)
def particles_update(i0, i1, xs_pred, zs_pred, z, used, Sinv, Kg, xs_out, quad):
    """Particles ``i0 .. i1 - 1``: innovation ``y = z - zs_pred`` on the ``used (B, nz)`` channels (0 elsewhere),
    ``quad = y^T Sinv y`` with ``Sinv (B, nz, nz)`` the inverse of the run's masked innovation covariance, and
    ``xs_out = xs_pred + Kg y`` with the shared gain ``Kg (B, nx, nz)``."""
    M, nx = xs_pred.shape[1], xs_pred.shape[2]
    nz = z.shape[1]
    y = np.empty(nz)
    for f in range(i0, i1):
        b, i = f // M, f % M
        for j in range(nz):
            y[j] = z[b, j] - zs_pred[b, i, j] if used[b, j] else 0.0
        q = 0.0
        for c in range(nz):
            acc = 0.0
            for j in range(nz):
                acc += y[j] * Sinv[b, j, c]
            q += acc * y[c]
        quad[b, i] = q
        for a in range(nx):
            acc = 0.0
            for j in range(nz):
                acc += y[j] * Kg[b, a, j]
            xs_out[b, i, a] = xs_pred[b, i, a] + acc


@njit(entry=True)
def particles_move(i0, i1, need, idx, particles, xs, mean, L, D, draws, a, h, new_p, new_xs):
    """Liu-West move of particles ``i0 .. i1 - 1`` of the runs that resample (``need (B,)``; the others are
    copied): parent ``p = particles[b, idx[b, i]]``, ``new = a p + (1 - a) mean + h L draw`` (``L (B, k, k)`` the
    Cholesky factor of the cloud's covariance, ``draws (B, M, k)`` standard normal, ``h = sqrt(h^2)``), and its
    state ``xs[b, idx[b, i]] + D (new - p)`` with ``D (B, nx, k)`` the regression of the states on the
    parameters."""
    M, k = particles.shape[1], particles.shape[2]
    nx = xs.shape[2]
    d = np.empty(k)
    for f in range(i0, i1):
        b, i = f // M, f % M
        if not need[b]:
            for r in range(k):
                new_p[b, i, r] = particles[b, i, r]
            for s in range(nx):
                new_xs[b, i, s] = xs[b, i, s]
            continue
        p = idx[b, i]
        for r in range(k):
            acc = 0.0
            for c in range(k):
                acc += draws[b, i, c] * L[b, r, c]
            v = a * particles[b, p, r] + (1.0 - a) * mean[b, r] + h * acc
            new_p[b, i, r] = v
            d[r] = v - particles[b, p, r]
        for s in range(nx):
            acc = 0.0
            for r in range(k):
                acc += d[r] * D[b, s, r]
            new_xs[b, i, s] = xs[b, p, s] + acc
