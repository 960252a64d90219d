"""Joint EKF and joint UKF baselines (Wan & Nelson): one filter on the augmented state ``a = [x, phi]``.

``phi = log(theta)`` of the estimated parameters follows a random walk (variance ``q_p``, decaying by
``gamma`` per step, kept by the base class in ``self._qp``); the augmented transition is
``a' = [f(x, u, exp(phi)), phi]`` with process noise ``blockdiag(Q, diag(q_p))`` and the measurement
``h(x, u, exp(phi))``. The full augmented covariance (with the state-parameter cross terms) is kept.

* :class:`JointEKF`: ``F_a = [[F, (df/dtheta) diag(theta)], [0, I]]``, ``H_a = [H_x, (dh/dtheta) diag(theta)]``
  from the exact discrete Jacobians ``model.step_jac`` / ``model.measure_jac``; Joseph-form update.
* :class:`JointUKF`: sigma points of the augmented belief (``2 (nx + k) + 1`` points, one model call
  for all points of all runs), re-drawn after the prediction as in filterpy 2.0.

Where the parameter filter of a run is switched off its parameters are frozen: for that step the
cross covariance and the parameter block are replaced by zero / a negligible ``1e-30 I`` (so the
filter is the state filter with known parameters) and the stored parameter belief is put back.
"""

from __future__ import annotations

from importlib import import_module
from typing import ClassVar

import numpy as np

from ...core.innovations import Innovation
from ...kernels import layout as L
from ...kernels.backend import CompiledMixin
from ..gaussian import GaussianEstimator, cross_covariance, sigma_weights, unscented_transform
from ..linalg import T, joseph_update
from ..latent import input_update, latent_setup, latent_transition, true_input
from .options import JointEKFOptions, JointUKFOptions

#: variance standing in for a frozen (switched-off) parameter block
_FROZEN_VAR = 1e-30


class _Joint(GaussianEstimator):
    """Augmented-state belief ``a (B, n)``, ``Pa (B, n, n)``, ``n = nx + k (+ 2 nl)``: the state, the filter-space
    parameters and, with ``input_noise``, the latent input ``[u (nl), du (nl)]`` of the noisy channels
    (:mod:`estimators.filters.latent`)."""

    supports_input_noise = True

    def __init__(self, model="four-wheel", estimate=None, known=None, **kwargs) -> None:
        super().__init__(model, estimate, known, **kwargs)
        self.latent = latent_setup(self.model, self.B, self._input_noise, self._input_walk)
        self.nl = 0 if self.latent is None else self.latent.nl
        self.n = self.model.nx + self.k + 2 * self.nl
        if self.latent is not None and not self._latent_compiled():
            self._fast = False           # no kernel of this filter and model has the latent input: the numpy reference
            self.backend_note = self.backend_note or f"backend: numpy reference (input_noise: the {self.name} " \
                f"kernels of the {self.model.name} model have no latent input)"
            self.backend = "numpy"

    def _latent_compiled(self) -> bool:
        """Whether a compiled kernel of this filter carries the latent input for this model (the full-layout
        kernel's, where the filter has one)."""
        return False

    @property
    def _pk(self) -> slice:
        return slice(self.model.nx, self.model.nx + self.k)

    def _init_belief(self, x, P, phi, Pphi, rows) -> None:
        super()._init_belief(x, P, phi, Pphi, rows)
        nx, pk = self.model.nx, self._pk
        Pa = np.zeros((self.B, self.n, self.n))
        Pa[:, :nx, :nx] = self.P
        Pa[:, pk, pk] = self.Pphi
        lat = np.zeros((self.B, 2 * self.nl))
        if self.latent is not None:
            j = np.arange(pk.stop, self.n)
            Pa[:, j, j] = self.latent.P0
        full = rows.all() or not hasattr(self, "Pa")
        self.Pa = Pa if full else np.where(rows[:, None, None], Pa, self.Pa)
        self.lat = lat if full else np.where(rows[:, None], lat, self.lat)

    def _sync(self) -> None:
        nx, pk = self.model.nx, self._pk
        self.P = self.Pa[:, :nx, :nx]
        self.Pphi = self.Pa[:, pk, pk]

    def _snapshot(self):
        return self.x, self.P, self.phi, self.Pphi, self.Pa, self.lat

    def _set_belief(self, x, P, phi, Pphi, Pa=None, lat=None, *, where) -> None:
        super()._set_belief(x, P, phi, Pphi, where=where)
        w = np.asarray(where, bool)
        if Pa is None:           # restore from blocks only: cross terms dropped
            nx, pk = self.model.nx, self._pk
            Pa = np.zeros_like(self.Pa)
            Pa[:, :nx, :nx], Pa[:, pk, pk] = P, Pphi
            Pa[:, pk.stop:, pk.stop:] = self.Pa[:, pk.stop:, pk.stop:]
        self.Pa = np.where(w[:, None, None], Pa, self.Pa)
        if lat is not None:
            self.lat = np.where(w[:, None], lat, self.lat)
        self._sync()

    def _augmented_prior(self, param_on, u):
        """``(a (B, n), Pa (B, n, n), Qa (B, n, n), input log-likelihood (B,) or None)`` for this step (frozen runs
        decoupled; a latent input conditioned on the measured input ``u`` first)."""
        nx, k, pk = self.model.nx, self.k, self._pk
        a = np.concatenate([self.x, self.phi, self.lat], axis=1) if self.nl else \
            np.concatenate([self.x, self.phi], axis=1)
        Pa = self.Pa
        off = ~param_on
        if off.any():
            Pa = Pa.copy()
            Pa[off, pk, :] = 0.0
            Pa[off, :, pk] = 0.0
            Pa[off, pk, pk] = _FROZEN_VAR * np.eye(k)
        Qa = np.zeros((self.B, self.n, self.n))
        Qa[:, :nx, :nx] = self.Q
        Qa[:, pk, pk] = np.where(param_on[:, None], self._qp, 0.0)[:, :, None] * np.eye(k)
        ll_u = None
        if self.nl:
            a, Pa, ll_u = input_update(a, Pa, u, self.latent, pk.stop)
        return a, Pa, Qa, ll_u

    def _model_input(self, u, a_or_sigmas):
        """The input the model steps with: ``u``, or with the latent input of ``a (B, [S,] n)``."""
        if not self.nl:
            return u if a_or_sigmas.ndim == 2 else u[:, None, :]
        i0 = self._pk.stop
        return true_input(u, a_or_sigmas[..., i0:i0 + self.nl], self.latent)

    def _finish(self, a, Pa, param_on, broken):
        nx, pk = self.model.nx, self._pk
        if self.nl:              # the latent input moves on to the next step (its value of this step reported)
            j = np.arange(pk.stop, pk.stop + self.nl)
            self._u_now = (a[:, j], np.sqrt(np.maximum(Pa[:, j, j], 0.0)))
            a, Pa = latent_transition(a, Pa, self.latent, pk.stop)
        Pa, b = self._repair(Pa)
        broken = broken | b
        phi = self._clip_phi(a[:, pk])
        off = ~param_on
        if off.any():   # frozen parameters: keep the stored parameter belief, no cross terms
            phi = np.where(off[:, None], self.phi, phi)
            Pa = Pa.copy()
            Pa[off, pk, :] = 0.0
            Pa[off, :, pk] = 0.0
            Pa[off, pk, pk] = self.Pphi[off]
        self.x, self.phi, self.Pa = a[:, :nx], phi, Pa
        self.lat = a[:, pk.stop:]
        self._sync()
        if broken.any():
            self.x = np.where(broken[:, None], np.nan, self.x)

    def _make_estimate(self, health):
        e = super()._make_estimate(health)
        if not self.nl:
            return e
        u = np.broadcast_to(np.asarray(getattr(self, "_u_last", np.zeros(self.model.nu)), float),
                            (self.B, self.model.nu)).copy()
        sd = np.zeros_like(u)
        now = getattr(self, "_u_now", None)
        if now is None or now[0].shape[0] != self.B:      # before the first step: the prior
            j = np.arange(self._pk.stop, self._pk.stop + self.nl)
            now = (self.lat[:, :self.nl], np.sqrt(self.Pa[:, j, j]))
        u[:, self.latent.ch], sd[:, self.latent.ch] = now
        return e._replace(u=u, u_std=sd)

    def _step(self, u, z, observed, param_on):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._joint_step(u, z, observed, param_on)


class _CompiledJoint(CompiledMixin):
    """Packing of the augmented belief for the compiled kernels: ``[a (n) | Pa (n*n)]`` for the classic kernel
    (:mod:`estimators.filters.joint.kernel`), ``[a (n) | Pa (n*n) | u_now (nl) | u_std (nl)]`` for the full-layout
    kernel (:mod:`estimators.filters.joint.kernel_full`: the full parameter layout, either tyre law, the latent
    input), ``a = [x, phi(, lat)]``."""

    _synced = ("x", "phi", "lat", "Pa", "P", "Pphi", "_qp", "_t_run", "health_monitor")
    #: the filter's full-layout kernel (``"module:function"``, the arguments of ``compiled_kernels[0]``), or ``None``
    _full_kernel: ClassVar[str | None] = None

    @property
    def _needs_full(self) -> bool:
        """Whether this estimator runs the full-layout kernel (a full-layout model or a latent input)."""
        return self.model.layout == "full" or getattr(self, "nl", 0) > 0

    def _compiled_supported(self) -> bool:
        if self._full_kernel is not None and self.model.name == "four-wheel":
            return True             # the classic kernel or the full-layout one
        return super()._compiled_supported()

    def _latent_compiled(self) -> bool:
        return self._full_kernel is not None and self.model.name == "four-wheel"

    #: the full-layout kernel across runs (no latent input: a latent input runs the per-run kernel at every B)
    _full_soa_kernel: ClassVar[str | None] = None

    def _use_soa(self) -> bool:
        if not self._needs_full:
            return super()._use_soa()
        return self._full_soa_kernel is not None and not getattr(self, "nl", 0) and self.B >= self._soa_min_batch

    def _rows_kernel(self):
        if not self._needs_full:
            return super()._rows_kernel()
        module, _, name = (self._full_soa_kernel if self._use_soa() else self._full_kernel).partition(":")
        return getattr(import_module(module), name)

    def _bel_pack(self):
        parts = [self.x, self.phi, self.Pa.reshape(self.B, -1)]
        if self._needs_full:
            now = getattr(self, "_u_now", None)
            if now is None or now[0].shape[0] != self.B:
                now = (np.zeros((self.B, self.nl)), np.zeros((self.B, self.nl)))
            parts = [self.x, self.phi, self.lat, self.Pa.reshape(self.B, -1), now[0], now[1]]
        return np.concatenate(parts, axis=1)

    def _bel_unpack(self, bel):
        nx, n, k, nl = self.model.nx, self.n, self.k, self.nl
        self.x, self.phi, self.lat = bel[:, :nx], bel[:, nx:nx + k], bel[:, nx + k:n]
        Pa = self.Pa = bel[:, n:n + n * n].reshape(self.B, n, n)
        self.P, self.Pphi = Pa[:, :nx, :nx], Pa[:, nx:nx + k, nx:nx + k]
        if nl:
            o = n + n * n
            self._u_now = (bel[:, o:o + nl].copy(), bel[:, o + nl:o + 2 * nl].copy())

    def _cst_extra(self) -> list:
        extra = super()._cst_extra()
        if not self._needs_full:
            return extra
        B, lat = self.B, self.latent
        head = np.array([L.tyre_id(self.model), self.nl], dtype=float)
        parts = [head, self.space.log.astype(float)]
        if lat is not None:
            parts += [lat.ch.astype(float)]
        glob = np.broadcast_to(np.concatenate(parts), (B, sum(p.size for p in parts)))
        extra = extra + [glob]
        if lat is not None:
            extra += [lat.var, lat.Q.reshape(B, -1)]
        return extra

    def _run_kernel(self, us, zs):
        done, state, outs = super()._run_kernel(us, zs)
        if done > 0 and self.nl:
            self._u_last = us[done - 1].copy()      # the input of the last step done (the estimate's noise-free channels)
        return done, state, outs

    def _estimate_from(self, outs, i, t):
        e = super()._estimate_from(outs, i, t)
        if not self.nl:
            return e
        # the latent input of the step (i is the last step done: its belief row holds it), _Joint._make_estimate
        bel = self._packed[0]
        o = self.n + self.n * self.n
        u = np.broadcast_to(np.asarray(self._u_last, float), (self.B, self.model.nu)).copy()
        sd = np.zeros_like(u)
        u[:, self.latent.ch], sd[:, self.latent.ch] = bel[:, o:o + self.nl], bel[:, o + self.nl:o + 2 * self.nl]
        return e._replace(u=u, u_std=sd)


class JointEKF(_CompiledJoint, _Joint):
    """Joint EKF on ``[x, log theta]`` (Wan & Nelson's baseline). Same arguments as the base class
    (``param_noise`` default ``2e-3 sqrt(dt)``, ``param_noise_decay`` default ``exp(-dt / 20 s)``)."""

    name: ClassVar[str] = "jekf"
    options_class: ClassVar[type] = JointEKFOptions
    compiled_kernels: ClassVar[tuple[str, ...]] = ("estimators.filters.joint.kernel:jekf_rows",)
    _full_kernel: ClassVar[str | None] = "estimators.filters.joint.kernel_full:jekf_full_rows"
    #: the compiled EKF kernel still allocates its Jacobian work arrays per run and step: at B = 1024 it ran
    #: at a fifth of the numpy reference's throughput (``vehicle-estimation bench``), so large batches keep numpy
    _compiled_max_batch: ClassVar[int | None] = 64

    def _kernel_options(self, head):
        return []

    def _joint_step(self, u, z, observed, param_on):
        m, nx, idx, pk = self.model, self.model.nx, self._est_idx, self._pk
        self._u_last = u
        a, Pa, Qa, ll_u = self._augmented_prior(param_on, u)
        theta = self.full_theta(a[:, pk])
        th = self.space.jac(theta[:, idx])              # dtheta/dphi: theta (log) or 1 (identity)
        ut = self._model_input(u, a)
        x_pred, F, G, Gu = m.step_jac(a[:, :nx], ut, theta, input_jac=True) if self.nl else \
            m.step_jac(a[:, :nx], ut, theta) + (None,)
        Fa = np.zeros((self.B, self.n, self.n))
        Fa[:, :nx, :nx] = F
        Fa[:, :nx, pk] = G[:, :, idx] * th[:, None, :]
        Fa[:, pk.start:, pk.start:] = np.eye(self.n - nx)
        if self.nl:       # dx'/du of the latent input (the rate du enters through u's transition, later)
            Fa[:, :nx, pk.stop:pk.stop + self.nl] = Gu[:, :, self.latent.ch]
        a_pred = np.concatenate([x_pred, a[:, nx:]], axis=1)
        P_pred, broken = self._repair(Fa @ Pa @ T(Fa) + Qa)
        if self.nl:
            z_hat, Hx, Ht, Hu = m.measure_jac(x_pred, ut, theta, input_jac=True)
            H = np.concatenate([Hx, Ht[:, :, idx] * th[:, None, :], Hu[:, :, self.latent.ch],
                                np.zeros((self.B, m.nz, self.nl))], axis=2)
        else:
            z_hat, Hx, Ht = m.measure_jac(x_pred, ut, theta)
            H = np.concatenate([Hx, Ht[:, :, idx] * th[:, None, :]], axis=2)       # (B, nz, n)
        C = P_pred @ T(H)
        S = H @ C + self.R
        a_new, _, nis, K, b1, accepted, _ = self._gated_condition(a_pred, P_pred, z - z_hat, S, C, observed)
        self._finish(a_new, joseph_update(P_pred, K, H, self.R), param_on, broken | b1)
        return nis, observed.sum(axis=1), np.full(self.B, np.nan), accepted, Innovation(z - z_hat, S, None, ll_u)


class JointUKF(_CompiledJoint, _Joint):
    """Joint UKF on ``[x, log theta]``.

    Options (:class:`~estimators.filters.joint.options.JointUKFOptions`, beyond the base class's): the
    augmented sigma points ``sigma`` (flat keywords ``sigma_kind`` (``"merwe"``/``"julier"``), ``alpha=1, beta=2,
    kappa=0``); ``param_noise`` default ``2e-3 sqrt(dt)``, ``param_noise_decay`` default ``exp(-dt / 20 s)``.
    """

    name: ClassVar[str] = "jukf"
    compiled_kernels: ClassVar[tuple[str, ...]] = ("estimators.filters.joint.kernel:jukf_rows",)
    _full_kernel: ClassVar[str | None] = "estimators.filters.joint.kernel_full:jukf_full_rows"
    _full_soa_kernel: ClassVar[str | None] = "estimators.filters.joint.kernel_soa_full:jukf_full_soa_rows"
    #: from B = 4 the kernel across runs (one thread, CPU per run-step: B = 2 34 against 33 us, B = 4 21 against
    #: 24 us, B = 1024 2.0 against 6.7 us; numpy 9.2 us at B = 1024, so no batch size keeps numpy on one thread)
    _soa_kernel: ClassVar[str | None] = "estimators.filters.joint.kernel_soa:jukf_soa_rows"
    _soa_min_batch: ClassVar[int] = 4
    options_class: ClassVar[type] = JointUKFOptions

    def __init__(self, model="four-wheel", estimate=None, known=None, **kwargs) -> None:
        super().__init__(model, estimate, known, **kwargs)
        self.w = sigma_weights(self.n, self.options.sigma)

    def _kernel_options(self, head):
        head[L.G_SCALE], head[L.G_NS] = self.w.scale, self.w.num
        return [("wm", self.w.Wm), ("wc", self.w.Wc)]

    def _joint_step(self, u, z, observed, param_on):
        m, nx, pk = self.model, self.model.nx, self._pk
        self._u_last = u
        a, Pa, Qa, ll_u = self._augmented_prior(param_on, u)
        sa, Pa, broken = self._sigma(a, Pa, self.w)                                  # (B, S, n)
        th = self.full_theta(sa[:, :, pk])
        sf = np.concatenate([m.step(sa[:, :, :nx], self._model_input(u, sa), th), sa[:, :, nx:]], axis=2)
        a_pred, P_pred = unscented_transform(sf, self.w, Qa)
        sf, P_pred, b0 = self._sigma(a_pred, P_pred, self.w)
        zs = m.measure(sf[:, :, :nx], self._model_input(u, sf), self.full_theta(sf[:, :, pk]))
        zhat, S = unscented_transform(zs, self.w, self.R)
        C = cross_covariance(sf, a_pred, zs, zhat, self.w)
        a_new, Pa_new, nis, _, b1, accepted, _ = self._gated_condition(a_pred, P_pred, z - zhat, S, C, observed)
        self._finish(a_new, Pa_new, param_on, broken | b0 | b1)
        return nis, observed.sum(axis=1), np.full(self.B, np.nan), accepted, Innovation(z - zhat, S, None, ll_u)
