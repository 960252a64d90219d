r"""Liu-West particle filter for the parameters + UKF for the state (the paper's Algorithm 3).

``B`` runs, each with ``M`` parameter particles, all in one array: log-parameters
``phi (B, M, k)`` (positivity for free), log-weights ``(B, M)``. Per step:

1. **State UKF** (:mod:`estimators.filters.gaussian`) with the particle-weighted mean of
   the log-parameters, ``theta_bar = exp(sum_i w_i phi_i)``: predict with ``u``,
   condition on ``z``. Its innovation covariance ``S`` (predicted state
   covariance mapped to the measurement, plus the measurement noise) and gain
   ``K`` are shared with the particles.
2. **Particle likelihoods.** Every particle carries its own state mean
   ``x_i (B, M, nx)``, filtered with *its* parameters and the shared gain:
   ``x_i^- = f(x_i, u, theta_i)``, ``y_i = z - h(x_i^-, u, theta_i)``,
   ``x_i = x_i^- + K y_i``; the weight is multiplied by ``N(y_i; 0, S)``.
   All ``B x M`` particles go through the model in one call. This is an
   approximate Rao-Blackwellised likelihood ``p(z_t | z_{1:t-1}, theta_i)``: a
   wrong parameter makes the particle's own state estimate lag, and the lag
   accumulates over the state filter's memory (about ``sqrt(R/Q)`` steps), so
   the likelihood sees the parameter error many times larger than a one-step
   prediction from a common state would (the paper's "nextState(mu_s, theta_i)").
   The shared ``S`` and ``K`` are exact when the state covariance does not depend
   on the parameters (full-state sensor) and an approximation otherwise.
3. **Resampling + Liu-West kernel** when the effective sample size drops below
   ``resample_threshold * M``: indices from batched resampling (``"systematic"``,
   default; ``"stratified"``, ``"residual"``, ``"multinomial"``), every run drawing
   its uniforms from its own stream (:mod:`vehicle_env.streams`), then each resampled particle moves to its shrunk kernel location
   ``m_i = a phi_i + (1 - a) phi_bar`` plus a draw from ``N(0, h^2 V)`` with
   ``V`` the weighted particle covariance, ``a = (3 delta - 1) / (2 delta)``,
   ``h^2 = 1 - a^2`` (Liu & West 2001): the kernel mixture keeps the mean and
   covariance of the particle cloud while refreshing the particles, so the cloud
   does not collapse onto a few values over thousands of steps.

Departures from the paper's Algorithm 3 (all deliberate):

* ``V = sum w theta - mu`` there is a typo for the weighted covariance
  ``sum w (theta - mu)(theta - mu)^T``; used here.
* ``w = gamma w`` there (a uniform scaling, which normalisation undoes) is dropped;
  the base class's ``param_noise`` (default 0) adds an optional extra random walk.
* Liu & West regenerate the particles from the kernel mixture at every step,
  with an auxiliary (look-ahead) first stage. Here the kernel move happens at each
  resampling event (ESS below the threshold), as in a regularised particle
  filter; ``resample_threshold=1.0`` resamples (and moves) at every step. The
  auxiliary first stage is not implemented.
* The likelihood uses a per-particle state mean (point 2 above) instead of one
  step from the common state mean.
* Parameters live in log space; the kernel is Gaussian in ``log theta``.

Switch-off (base :class:`~estimators.core.base.SwitchOff`): where the parameter filter
is off the particles and weights stay frozen (their states still follow the data).
"""

from __future__ import annotations

from typing import ClassVar, Mapping

import numpy as np

from ...core.base import Estimator
from ...core.innovations import LOG_2PI, Innovation
from ...kernels.backend import carray as _c
from ...kernels.backend import full_layout_note, resolve_backend, run_rows
from ...kernels.model import model_config
from . import kernel as pf
from ..dual.base import joint_nis
from ..gaussian import sigma_weights, ukf_innovation, ukf_predict
from ..linalg import kalman_condition, repair_covariance, symmetrize
from .options import PFUKFOptions
from .resampling import RESAMPLERS, liu_west_shrinkage, resample_indices, weighted_mean_cov  # noqa: F401

#: particles (B x M) from which the compiled particle loops run in chunks on numba's threads
PARALLEL_MIN_PARTICLES = 512


class LiuWestPFUKF(Estimator):
    """Liu-West particle filter (log-parameters) + UKF (state); registered as ``"pf-ukf"``.

    Options (:class:`~estimators.filters.pf_ukf.options.PFUKFOptions`, beside those of
    :class:`~estimators.core.base.Estimator`): ``num_particles``, ``delta`` (the Liu-West discount),
    ``resample_threshold``, ``resampler``, ``min_rel_spread`` and the state UKF's sigma points (``sigma``; flat
    keywords ``alpha, beta, kappa, sigma_kind``).
    """

    name: ClassVar[str] = "pf-ukf"
    compiled_kernels: ClassVar[tuple[str, ...]] = tuple(
        f"estimators.filters.pf_ukf.kernel:{k}" for k in ("state_ukf", "particles_predict", "particles_update", "particles_move"))
    #: the kernel moves the particles; a decaying random walk on top only for the kinematic model, where the
    #: early, strongly nonlinear phase otherwise leaves the lf/lr split over-confident (as in the Gaussian filters)
    param_rate: ClassVar[Mapping[str, float]] = {"kinematic": 2e-2, "four-wheel": 0.0}
    decay_time: ClassVar[Mapping[str, float] | None] = {"kinematic": 50.0, "four-wheel": 50.0}

    options_class: ClassVar[type] = PFUKFOptions

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        o = self.options
        self.M = o.num_particles
        self.delta = float(o.delta)
        self.a, self.h2 = liu_west_shrinkage(self.delta)
        self.resample_threshold = float(o.resample_threshold)
        self.resampler = o.resampler
        self.min_rel_spread = float(o.min_rel_spread)
        self.sw = sigma_weights(self.model.nx, o.sigma)

    # ------------------------------------------------------------------ belief
    def _init_belief(self, x, P, phi, Pphi, rows) -> None:
        B, M, k, nx = self.B, self.M, self.k, self.model.nx
        L = np.linalg.cholesky(Pphi)
        draws = self.streams.normal(M * k, rows).reshape(B, M, k)
        particles = phi[:, None, :] + draws @ np.swapaxes(L, 1, 2)
        logw = np.full((B, M), -np.log(M))
        xs = np.broadcast_to(x[:, None, :], (B, M, nx))
        if rows.all() or not hasattr(self, "particles"):
            self.x, self.P, self.particles, self.logw, self.xs = x.copy(), P.copy(), particles, logw, xs.copy()
        else:
            self._set_belief(x, P, particles, logw, xs, where=rows)
        self._cache = None

    @property
    def weights(self) -> np.ndarray:
        """Normalised particle weights ``(B, M)``."""
        return np.exp(self.logw)

    def _ess(self) -> np.ndarray:
        w = self.weights
        return 1.0 / np.sum(w * w, axis=1)

    def _belief(self):
        """The mixture over the particles: state mean ``sum w_i x_i`` and covariance ``P + Cov_w(x_i)`` (the
        state filter's covariance plus the spread the parameter uncertainty causes), parameter mean and
        covariance of the cloud."""
        if self._cache is None:
            w = self.weights
            xm, Px = weighted_mean_cov(self.xs, w)
            self._cache = (xm, symmetrize(self.P + Px)) + weighted_mean_cov(self.particles, w)
        return self._cache

    def _snapshot(self):
        return self.x, self.P, self.particles, self.logw, self.xs

    def _belief_finite(self, nis) -> np.ndarray:
        return np.isfinite(self.x.sum(1) + self.P.sum((1, 2)) + self.particles.sum((1, 2)) + self.logw.sum(1)
                           + self.xs.sum((1, 2)) + nis)

    def _set_belief(self, x, P, particles, logw, xs, *, where) -> None:
        w1, w2 = where[:, None], where[:, None, None]
        self.x = np.where(w1, x, self.x)
        self.P = np.where(w2, P, self.P)
        self.particles = np.where(w2, particles, self.particles)
        self.logw = np.where(w1, logw, self.logw)
        self.xs = np.where(w2, xs, self.xs)
        self._cache = None

    # ------------------------------------------------------------------ backend
    def _init_backend(self, backend) -> None:
        """``"numba"``: the state UKF and the per-particle loops run compiled (:mod:`estimators.filters.pf_ukf.kernel`);
        the rest of the step is this class's numpy code in both backends."""
        self.backend = resolve_backend(backend)
        self.backend_note = None
        if self.backend == "numba" and getattr(self.model, "layout", "classic") != "classic":
            self.backend, self.backend_note = "numpy", full_layout_note(self.model)
        self._kernels = self.backend == "numba" and self.model.name in ("kinematic", "four-wheel")
        self._mc = None

    def _particle_rows(self, rows, *args) -> None:
        run_rows(rows, self.B * self.M, *args, parallel=self.B * self.M >= PARALLEL_MIN_PARTICLES)

    def _predict(self, u, th_bar):
        """State UKF prediction and innovation moments at ``th_bar (B, ntheta)``, and every particle's own state
        prediction and measurement: ``(xp, Pp, zp, S, C, xs_pred (B, M, nx), zs_pred (B, M, nz))``."""
        m = self.model
        if self._kernels:
            if self._mc is None:
                self._mc = model_config(m)
            B, nx, nz = self.B, m.nx, m.nz
            xp, Pp, zp = np.empty((B, nx)), np.empty((B, nx, nx)), np.empty((B, nz))
            S, C = np.empty((B, nz, nz)), np.empty((B, nx, nz))
            uc = _c(u)
            if pf.state_ukf(_c(self.x), _c(self.P), uc, _c(th_bar), _c(self.Q), _c(self.R), self.sw.Wm, self.sw.Wc,
                            self.sw.scale, self._mc, xp, Pp, zp, S, C):
                xs_pred, zs_pred = np.empty(self.xs.shape), np.empty((B, self.M, nz))
                self._particle_rows(pf.particles_predict, _c(self.xs),
                                    _c(self.particles), uc, _c(self._theta_known), self._est_idx, self._mc,
                                    xs_pred, zs_pred)
                return xp, Pp, zp, S, C, xs_pred, zs_pred
            # a Cholesky failed: the reference's prediction below (which raises, as it always did)
        fx = lambda s: m.step(s, u[:, None, :], th_bar[:, None, :])        # noqa: E731
        hx = lambda s: m.measure(s, u[:, None, :], th_bar[:, None, :])     # noqa: E731
        xp, Pp, sig = ukf_predict(self.x, self.P, fx, self.Q, self.sw)
        zp, S, C = ukf_innovation(xp, sig, hx, self.R, self.sw)
        th = self.full_theta(self.particles)                               # (B, M, ntheta)
        ub = u[:, None, :]
        xs_pred = m.step(self.xs, ub, th)
        return xp, Pp, zp, S, C, xs_pred, m.measure(xs_pred, ub, th)

    # ------------------------------------------------------------------ one step
    def _step(self, u, z, observed, param_on):
        m, B, M = self.model, self.B, self.M
        self._cache = None
        w_prev = self.weights
        phi_bar = (w_prev[:, None, :] @ self.particles)[:, 0, :]
        th_bar = self.full_theta(phi_bar)                                  # (B, ntheta)

        # 1. state UKF with the particle-weighted parameter mean, and the particles' own predictions (one model
        # call for B x M): the predictive distribution of z is the mixture of N(h(x_i^-), S) over the particles,
        # covariance S + Cov_w(h(x_i^-)); NIS and gate use it
        xp, Pp, zp, S, C, xs_pred, zs_pred = self._predict(u, th_bar)
        zbar = (w_prev[:, None, :] @ zs_pred)[:, 0, :]
        dz = zs_pred - zbar[:, None, :]
        S_mix = S + np.swapaxes(dz * w_prev[:, :, None], 1, 2) @ dz
        nis = joint_nis(z - zbar, S_mix, observed)
        dof = observed.sum(axis=1)
        accepted = self._gate(nis, dof)
        used = observed if accepted.all() else observed & accepted[:, None]   # a rejected measurement: missing
        x_new, P_new, _, K = kalman_condition(xp, Pp, z - zp, S, C, used)
        self.x = x_new
        P_new, rep = repair_covariance(P_new)
        self.P = P_new
        self._count_repairs(rep)

        # 2. particle likelihoods through per-particle state means, filtered with the shared gain
        obs = used.astype(float)
        Sm = S * (obs[:, :, None] * obs[:, None, :]) + (1.0 - obs)[:, :, None] * np.eye(m.nz)
        if self._kernels:
            quad, xs = np.empty((B, M)), np.empty(xs_pred.shape)
            self._particle_rows(pf.particles_update, _c(xs_pred), _c(zs_pred), _c(z), _c(used),
                                _c(np.linalg.inv(Sm)), _c(K), xs, quad)
            self.xs = xs
        else:
            y = np.where(used[:, None, :], z[:, None, :] - zs_pred, 0.0)
            quad = np.sum((y @ np.linalg.inv(Sm)) * y, axis=-1)
            self.xs = xs_pred + y @ np.swapaxes(K, 1, 2)

        on = param_on[:, None]
        # the particle filter's estimate of p(z_t | z_1..t-1): sum_i w_i N(y_i; 0, S) on the used channels
        ll = (np.logaddexp.reduce(self.logw - 0.5 * quad, axis=1)
              - 0.5 * (np.linalg.slogdet(Sm)[1] + used.sum(axis=1) * LOG_2PI))
        logw = self.logw - 0.5 * quad
        logw = np.where(on, logw - np.logaddexp.reduce(logw, axis=1, keepdims=True), self.logw)   # frozen: as is
        self.logw = logw
        w = np.exp(logw)
        ess = 1.0 / np.sum(w * w, axis=1)

        # optional artificial evolution (base param_noise, default 0)
        if np.any(self._qp > 0):
            rows = param_on & (self._qp > 0).any(axis=1)
            jit = np.sqrt(self._qp)[:, None, :] * self.streams.normal(M * self.k, rows).reshape(self.particles.shape)
            self.particles = np.where(rows[:, None, None], self.particles + jit, self.particles)

        # 3. resampling + Liu-West kernel move (finite runs only: a broken run is restored by the base class)
        need = param_on & (ess < self.resample_threshold * M) & np.isfinite(ess)
        if need.any():
            self._resample_move(need, w)
        self._cache = None
        return nis, dof, ess, accepted, Innovation(z - zbar, S_mix, ll)

    def _resample_move(self, need: np.ndarray, w: np.ndarray) -> None:
        B, M, k = self.B, self.M, self.k
        mean, V = weighted_mean_cov(self.particles, w, unbiased=True)
        V = V + (self.min_rel_spread**2) * np.eye(k)
        V, _ = repair_covariance(np.where(need[:, None, None], V, np.eye(k)))
        L = np.linalg.cholesky(V)
        # regression of the particles' states on their parameters, D = Cov(xs, phi) Cov(phi)^-1 (B, nx, k):
        # a particle moved by the kernel takes the state its new parameters would have produced
        xbar = (w[:, None, :] @ self.xs)[:, 0, :]
        Cxp = np.swapaxes((self.xs - xbar[:, None, :]) * w[:, :, None], 1, 2) @ (self.particles - mean[:, None, :])
        D = np.swapaxes(np.linalg.solve(V, np.swapaxes(Cxp, 1, 2)), 1, 2) / np.maximum(
            1.0 - np.sum(w * w, axis=1), 1e-12)[:, None, None]
        n_unif = 1 if self.resampler == "systematic" else M
        uniforms = self.streams.uniform(n_unif, need)
        idx = resample_indices(np.where(need[:, None], w, 1.0 / M), self.resampler, uniforms)     # (B, M)
        draws = self.streams.normal(M * k, need).reshape(B, M, k)
        if self._kernels:
            new, xs = np.empty(self.particles.shape), np.empty(self.xs.shape)
            self._particle_rows(pf.particles_move, _c(need), _c(idx), _c(self.particles),
                                _c(self.xs), _c(mean), _c(L), _c(D), _c(draws), self.a,
                                float(np.sqrt(self.h2)), new, xs)
            self.particles, self.xs = new, xs
        else:
            parents = np.take_along_axis(self.particles, idx[:, :, None], axis=1)
            loc = self.a * parents + (1.0 - self.a) * mean[:, None, :]
            new = loc + np.sqrt(self.h2) * (draws @ np.swapaxes(L, 1, 2))
            xs = np.take_along_axis(self.xs, idx[:, :, None], axis=1) + (new - parents) @ np.swapaxes(D, 1, 2)
            sel = need[:, None, None]
            self.particles = np.where(sel, new, self.particles)
            self.xs = np.where(sel, xs, self.xs)
        self.logw = np.where(need[:, None], -np.log(M), self.logw)
