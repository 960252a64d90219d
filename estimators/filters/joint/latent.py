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

``input_walk`` default: 0.3 x ``input_noise`` per channel (the median ratio the study measured from the inputs'
second differences on its drives); :func:`input_walk_from` measures it from a recorded input sequence (by the
inputs' own marginal likelihood, window by window: the walk follows the drive).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ...core.arguments import ArgumentError, per_name
from ...core.innovations import LOG_2PI

__all__ = ["Latent", "latent_setup", "input_update", "true_input", "latent_transition", "input_walk_from",
           "DEFAULT_WALK_RATIO", "WALK_GRID"]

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
