"""Input noise as a latent input: the true input of each noisy channel is a state of the filter.

A car's input channels (slips, steering angle) are *measured*, with noise independent of the true input
(classical errors): ``u_measured = u_true + v``, ``v ~ N(0, diag(input_noise^2))``. Treating the measured input as
the true one plus independent noise (the Berkson model: ``u_true = u_measured - v``, noise through the sigma points
or ``G Sigma_u G^T`` in an EKF) regresses on a noisy regressor, and the estimates are biased (attenuation): on the
realistic world of the calibration that design left 34 % of the runs confidently wrong (beyond 3 std with health
clear), the latent input 4-6 % (the feasibility study of issue 21, 128 held-out vehicles). So here:

* each noisy channel ``j`` carries ``[u_j, du_j]`` in the augmented state, an integrated random walk
  (``u' = u + du``, ``du' = du + w``, ``w ~ N(0, q_j^2)`` per step, ``q`` = ``input_walk``): smooth inputs, which
  kept the whiteness test's false alarms at 0.8 % where a plain random walk raised 32-47 % (it lags fast steering);
* the measured input is a linear measurement of ``u_j`` with noise ``input_noise_j``, conditioned on first in every
  step; its innovation enters the marginal log-likelihood (the joint likelihood of readings and inputs: the one
  ``--latency auto`` must maximise, the readings-only one picked 0 ms in the study);
* the model steps and measures with the latent input; the channels without noise take the given input.

Both filter families use these rules: the joint filters put ``[u, du]`` in the augmented state (after the
parameters); the dual filters put it in the *state* filter's state (``[x, u, du]``, :class:`LatentStateModel` the
model that filter sees), and condition on the measured input with :func:`dual_input_update` (the two-stage form of
:func:`input_update`: the conditional state belief, its regression ``D`` on the parameters, and the parameters).

``input_walk`` default: 0.3 x ``input_noise`` per channel (the median ratio the study measured from the inputs'
second differences on its drives); :func:`input_walk_from` measures it from a recorded input sequence (by the
inputs' own marginal likelihood, window by window: the walk follows the drive).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..core.arguments import ArgumentError, per_name
from ..core.innovations import LOG_2PI

__all__ = ["Latent", "latent_setup", "input_update", "dual_input_update", "true_input", "latent_transition",
           "LatentStateModel", "latent_estimate", "input_walk_from", "DEFAULT_WALK_RATIO", "WALK_GRID"]

#: ``input_walk`` default relative to ``input_noise`` (see the module docstring)
DEFAULT_WALK_RATIO = 0.3


class Latent(NamedTuple):
    """The latent-input layout: noisy channels ``ch (nl,)``, their noise variance ``var (B, nl)``, the transition
    ``F (2nl, 2nl)`` and its noise ``Q (B, 2nl, 2nl)`` of ``[u (nl), du (nl)]``, the prior variances ``P0 (B, 2nl)``."""

    ch: np.ndarray
    var: np.ndarray
    F: np.ndarray
    Q: np.ndarray
    P0: np.ndarray

    @property
    def nl(self) -> int:
        return int(self.ch.size)


def latent_setup(model, batch: int, input_noise, input_walk=None) -> Latent | None:
    """The latent input of ``input_noise`` (std per input channel, the per-name forms; 0 = exact) and ``input_walk``
    (std per step of the latent rate's increment, per channel; default :data:`DEFAULT_WALK_RATIO` x noise); ``None``
    where no channel is noisy (today's filter exactly)."""
    if input_noise is None:
        return None
    names = model.input_names
    s = per_name(input_noise, batch, names, "input_noise", nonnegative=True)
    ch = np.flatnonzero((s > 0).any(axis=0))
    if not ch.size:
        return None
    if ((s[:, ch] > 0) != (s[:, ch] > 0)[:1]).any() or not (s[:, ch] > 0).all():
        raise ArgumentError("input_noise: every run must have the same noisy channels (a std > 0); got "
                            f"{s.tolist()!r}")
    q = per_name(DEFAULT_WALK_RATIO * s if input_walk is None else input_walk, batch, names, "input_walk",
                 nonnegative=True)[:, ch]
    nl = ch.size
    eye, zero = np.eye(nl), np.zeros((nl, nl))
    F = np.block([[eye, eye], [zero, eye]])
    q2 = q * q
    Q = np.zeros((batch, 2 * nl, 2 * nl))
    d = np.arange(nl)
    Q[:, d, d], Q[:, d, nl + d], Q[:, nl + d, d], Q[:, nl + d, nl + d] = q2 / 3, q2 / 2, q2 / 2, q2
    var = s[:, ch] ** 2
    # prior: the input unknown within 0.05 (rad or slip) or 10 noise stds, its rate within 10 walk stds
    P0 = np.concatenate([np.maximum(0.05**2, 100 * var), np.maximum(100 * q2, 1e-12)], axis=1)
    return Latent(ch, var, F, Q, P0)


def input_update(a: np.ndarray, Pa: np.ndarray, u_meas: np.ndarray, lat: Latent, i0: int):
    """Condition ``a (B, n)``, ``Pa (B, n, n)`` on the measured inputs of the noisy channels (the latent input sits at
    ``a[:, i0:i0 + nl]``). Returns ``(a, Pa, log-likelihood increment (B,))``."""
    nl = lat.nl
    sl = slice(i0, i0 + nl)
    y = u_meas[:, lat.ch] - a[:, sl]
    S = Pa[:, sl, sl] + lat.var[:, :, None] * np.eye(nl)
    L = np.linalg.cholesky(S)
    C = Pa[:, :, sl]                                                    # (B, n, nl)
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(C, 1, 2)), 1, 2)     # C S^-1
    a = a + (K @ y[..., None])[..., 0]
    Pa = Pa - K @ S @ np.swapaxes(K, 1, 2)
    Pa = 0.5 * (Pa + np.swapaxes(Pa, 1, 2))
    e = np.linalg.solve(L, y[..., None])[..., 0]
    ll = -0.5 * ((e * e).sum(-1) + 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(-1) + nl * LOG_2PI)
    return a, Pa, ll


def true_input(u: np.ndarray, lat_u: np.ndarray, lat: Latent) -> np.ndarray:
    """The input the model gets: ``u (B, nu)`` with the noisy channels replaced by ``lat_u (B, ..., nl)``
    (``(B, ..., nu)``)."""
    shape = lat_u.shape[:-1] + (u.shape[-1],)
    out = np.empty(shape)
    out[...] = u.reshape((u.shape[0],) + (1,) * (len(shape) - 2) + (u.shape[-1],))
    out[..., lat.ch] = lat_u
    return out


def latent_transition(a: np.ndarray, Pa: np.ndarray, lat: Latent, i0: int):
    """The latent input moves on to the next step: ``[u, du] <- F [u, du]``, covariance ``F P F^T + Q``."""
    n = a.shape[1]
    Fa = np.eye(n)
    sl = slice(i0, i0 + 2 * lat.nl)
    Fa[sl, sl] = lat.F
    a = a @ Fa.T
    Pa = Fa @ Pa @ Fa.T
    Pa[:, sl, sl] += lat.Q
    return a, Pa


def dual_input_update(x, P, D, phi, Pphi, u_meas, lat: Latent, i0: int, cross: bool):
    """Condition a dual filter's belief on the measured inputs of the noisy channels (the latent input at
    ``x[:, i0:i0 + nl]``): the two-stage (Friedland) form of :func:`input_update` on the joint Gaussian
    ``p(phi) p(x | phi)``, ``E[x | phi] = x + D (phi - phi_mean)``, ``Cov(x | phi) = P``.

    With ``H`` the selection of the latent input, ``y = u_meas - H x``, ``H_p = H D``, ``S_x = H P H^T + R_u``:
    ``K_x = P H^T S_x^-1``, ``x_c = x + K_x y``, ``P^+ = P - K_x S_x K_x^T``, ``D^+ = D - K_x H_p``; with the cross
    covariance (``cross``) also the parameters, ``S = S_x + H_p Pphi H_p^T``, ``K_p = Pphi H_p^T S^-1``,
    ``phi^+ = phi + K_p y``, ``Pphi^+ = Pphi - K_p S K_p^T``, and the state re-anchored at the new parameter mean,
    ``x^+ = x_c + D^+ (phi^+ - phi)`` (exactly the joint filter's linear update; without ``cross`` the parameters are
    untouched and ``D`` is the recurrent sensitivity of the classic dual filter). The log-likelihood increment is
    that of ``y`` under ``S`` (``S_x`` without ``cross``).

    ``x (B, n)``, ``P (B, n, n)``, ``D (B, n, k)``, ``phi (B, k)``, ``Pphi (B, k, k)``, ``u_meas (B, nu)``.
    Returns ``(x, P, D, phi, Pphi, log-likelihood increment (B,))``."""
    nl = lat.nl
    sl = slice(i0, i0 + nl)
    eye = np.eye(nl)
    y = u_meas[:, lat.ch] - x[:, sl]
    Sx = P[:, sl, sl] + lat.var[:, :, None] * eye
    Kx = np.swapaxes(np.linalg.solve(Sx, np.swapaxes(P[:, :, sl], 1, 2)), 1, 2)      # P H^T S_x^-1 (B, n, nl)
    x_c = x + (Kx @ y[..., None])[..., 0]
    P = P - Kx @ Sx @ np.swapaxes(Kx, 1, 2)
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    Hp = D[:, sl, :]                                                                   # (B, nl, k)
    D = D - Kx @ Hp
    S = Sx
    if cross:
        Cp = Pphi @ np.swapaxes(Hp, 1, 2)                                              # (B, k, nl)
        S = Sx + Hp @ Cp
        Kp = np.swapaxes(np.linalg.solve(S, np.swapaxes(Cp, 1, 2)), 1, 2)
        dphi = (Kp @ y[..., None])[..., 0]
        phi = phi + dphi
        Pphi = Pphi - Kp @ S @ np.swapaxes(Kp, 1, 2)
        Pphi = 0.5 * (Pphi + np.swapaxes(Pphi, 1, 2))
        x_c = x_c + (D @ dphi[..., None])[..., 0]
    L = np.linalg.cholesky(S)
    e = np.linalg.solve(L, y[..., None])[..., 0]
    ll = -0.5 * ((e * e).sum(-1) + 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(-1) + nl * LOG_2PI)
    return x_c, P, D, phi, Pphi, ll


class LatentStateModel:
    """The model a dual filter's *state* filter sees with a latent input: the state ``[x (nx), u (nl), du (nl)]``,
    the model stepping and measuring with the latent input of the noisy channels (held over the step: the latent
    transition is applied after the update, :func:`latent_transition`), the latent input unchanged by the step.
    The same call signatures as the model's (``step``, ``measure``, ``step_jac``, ``measure_jac``; ``x (B, [S,]
    nx + 2 nl)``, ``u`` broadcastable to ``(B, [S,] nu)``); the Jacobians are the model's exact ones with
    ``dx'/du`` and ``dz/du`` of the noisy channels in the latent columns."""

    def __init__(self, model, lat: Latent) -> None:
        self.base, self.lat = model, lat
        self.nx0, self.nl = int(model.nx), lat.nl
        self.nx = self.nx0 + 2 * self.nl
        self.nz, self.nu, self.ntheta = model.nz, model.nu, model.ntheta

    def _input(self, X, u):
        ut = np.array(np.broadcast_to(u, X.shape[:-1] + (self.nu,)))
        ut[..., self.lat.ch] = X[..., self.nx0:self.nx0 + self.nl]
        return ut

    def step(self, X, u, theta):
        xn = self.base.step(X[..., :self.nx0], self._input(X, u), theta)
        return np.concatenate([xn, np.broadcast_to(X[..., self.nx0:], xn.shape[:-1] + (2 * self.nl,))], axis=-1)

    def measure(self, X, u, theta):
        return self.base.measure(X[..., :self.nx0], self._input(X, u), theta)

    def step_jac(self, X, u, theta):
        nx0, nl = self.nx0, self.nl
        xn, F, G, Gu = self.base.step_jac(X[..., :nx0], self._input(X, u), theta, input_jac=True)
        batch = F.shape[:-2]
        Fa = np.zeros(batch + (self.nx, self.nx))
        Fa[..., :nx0, :nx0] = F
        Fa[..., :nx0, nx0:nx0 + nl] = Gu[..., self.lat.ch]
        j = np.arange(nx0, self.nx)
        Fa[..., j, j] = 1.0
        Ga = np.zeros(batch + (self.nx, G.shape[-1]))
        Ga[..., :nx0, :] = G
        x_next = np.concatenate([xn, np.broadcast_to(X[..., nx0:], xn.shape[:-1] + (2 * nl,))], axis=-1)
        return x_next, Fa, Ga

    def measure_jac(self, X, u, theta):
        nx0, nl = self.nx0, self.nl
        z, Hx, Ht, Hu = self.base.measure_jac(X[..., :nx0], self._input(X, u), theta, input_jac=True)
        Ha = np.zeros(Hx.shape[:-1] + (self.nx,))
        Ha[..., :nx0] = Hx
        Ha[..., nx0:nx0 + nl] = Hu[..., self.lat.ch]
        return z, Ha, Ht


def latent_estimate(e, u_last, now, lat: Latent, nu: int):
    """``Estimate`` ``e`` with ``u (B, nu)``, ``u_std (B, nu)``: the measured input ``u_last`` with the noisy
    channels replaced by the latent input of the step ``now = (mean (B, nl), std (B, nl))``."""
    B = e.x.shape[0]
    u = np.broadcast_to(np.asarray(np.zeros(nu) if u_last is None else u_last, float), (B, nu)).copy()
    sd = np.zeros_like(u)
    u[:, lat.ch], sd[:, lat.ch] = now
    return e._replace(u=u, u_std=sd)


#: the walks :func:`input_walk_from` considers, relative to the input noise std
WALK_GRID = np.geomspace(1e-3, 10.0, 41)


def _irw_log_likelihood(u: np.ndarray, s: np.ndarray, q: np.ndarray, window: int) -> np.ndarray:
    """Log-likelihood of the measured inputs ``u (T, *S)`` under the latent model (an integrated random walk of
    walk ``q``, seen with white noise ``s``; both broadcast to ``S``), summed per window of ``window`` steps
    ``(n_windows, *S)`` (the scalar two-state Kalman filter, elementwise; the first 10 steps are its start)."""
    T = u.shape[0]
    shape = np.broadcast_shapes(u.shape[1:], np.shape(s), np.shape(q))
    q2, r = np.broadcast_to(q * q, shape), np.broadcast_to(s * s, shape)
    x0, x1 = np.broadcast_to(u[0], shape).copy(), np.zeros(shape)
    p00, p01, p11 = r.copy(), np.zeros(shape), np.broadcast_to(100.0 * r, shape).copy()
    out = np.zeros((max(T // window, 1),) + shape)
    for t in range(1, T):                  # steps of one recorded sequence (all runs, channels, walks at once)
        x0 = x0 + x1
        p00, p01, p11 = p00 + 2.0 * p01 + p11 + q2 / 3.0, p01 + p11 + q2 / 2.0, p11 + q2
        S = p00 + r
        y = u[t] - x0
        k0, k1 = p00 / S, p01 / S
        x0, x1 = x0 + k0 * y, x1 + k1 * y
        p00, p01, p11 = p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01
        if t >= 10:
            out[min(t // window, out.shape[0] - 1)] -= 0.5 * (y * y / S + np.log(S))
    return out


def input_walk_from(u_measured: np.ndarray, input_noise, window: int = 1000) -> np.ndarray:
    """``input_walk (..., nu)`` per run measured from a recorded input sequence ``u_measured (T, ..., nu)`` and its
    noise std ``input_noise`` (scalar or ``(nu,)``): per window of ``window`` steps (default 10 s of the four-wheel
    model's 100 Hz, the whiteness test's window) the walk of :data:`WALK_GRID` x noise that maximises the marginal
    likelihood of the measured inputs under the latent model, and of those the largest (the walk the most
    demanding stretch of the drive needs: a chirp's last seconds, a slip's jump where the drive switches between
    accelerating and coasting). A walk from the inputs' second differences cannot see the input: at 100 Hz their
    variance is ``6 s^2`` of noise and a 1 Hz steering adds less than 1 % of it; that estimate left a chirp's
    latent steering lagging and its readings correlated."""
    u = np.asarray(u_measured, float)
    s = np.broadcast_to(np.asarray(input_noise, float), (u.shape[-1],))
    g = WALK_GRID.reshape((-1,) + (1,) * (u.ndim - 1))
    q = g * np.where(s > 0, s, 1.0)                                    # (G, 1.., nu)
    ll = _irw_log_likelihood(u[:, None], np.where(s > 0, s, 1.0), q, int(window))     # (n_w, G, ..., nu)
    best = np.take_along_axis(np.broadcast_to(q, ll.shape[1:]), ll.argmax(axis=1), axis=0)   # (n_w, ..., nu)
    return np.where(s > 0, best.max(axis=0), 0.0)
