"""Dual unscented Kalman filter (the paper's Algorithm 2; Wan & van der Merwe's dual UKF).

Two UKFs run side by side, ``B`` independent runs in lockstep:

1. parameter prediction (random walk in log space): ``phi^- = phi``, ``Pphi^- = Pphi + diag(q_p)``,
   ``q_p`` decaying by ``gamma`` each step (the base class keeps it in ``self._qp``);
2. state UKF with the parameters fixed at ``theta = exp(phi^-)``: sigma points of ``(x, P)`` through
   ``model.step``, unscented transform ``+ Q``, sigma points re-drawn from the predicted
   ``(x^-, P^-)`` (Algorithm 2 and filterpy 2.0's ``UnscentedKalmanFilter.predict`` both re-draw),
   measurement ``model.measure`` of those points, update;
3. parameter UKF: sigma points of ``(phi^-, Pphi^-)``; each one pushes the *previous* state mean
   through the model and the sensor, ``z_i = h(f(x_{t-1}, u, theta_i), u, theta_i)``; its innovation
   ``z - z_hat_p`` updates ``phi``.

All state sigma points and all parameter sigma points of all ``B`` runs go through the model in one
call (one ``(B, S_x + S_p, nx)`` array) and through the sensor in a second one.

Departures from the paper's pseudo-code (typos and ambiguities):

* Algorithm 2 writes covariance sums for the predicted measurements ``z_hat_s`` and ``z_hat_p``; the
  weighted means ``sum Wm_i Z_i`` are meant, with ``S = sum Wc_i (Z_i - z_hat)(Z_i - z_hat)^T + noise``.
  It also mixes ``S_z, P_z, P_s`` for the innovation covariance; here the standard ``K = C S^-1``,
  ``P <- P - K S K^T`` is used for both filters.
* The noise term of the parameter filter's innovation covariance: Algorithm 2 adds the sensor noise
  ``Q_t`` only. The innovation ``z - h(f(x_{t-1}, theta))`` also carries the uncertainty of
  ``x_{t-1}`` and the process noise, which is exactly the state filter's innovation covariance
  ``S_x = H P^- H^T + R``; by default (``param_innovation="state"``) the parameter filter uses
  ``S_x``. ``param_innovation="measurement"`` gives the paper's ``R``.
* The sigma-point ``gamma`` of the paper's ``[alpha, beta, gamma]`` is filterpy's ``kappa``.
* Parameters live in log space (``theta = exp(phi)``, always positive; the random walk is relative).

Recurrent sensitivity and the state-parameter cross covariance (``recurrent=True``, default)
---------------------------------------------------------------------------------------------
The state filter runs *conditionally* on the parameters: ``(x, P)`` is the mean and covariance of
``x | phi`` at ``phi = phi_mean``, and ``D = d x / d phi`` (statistically linearised, Wan & Nelson's
recurrent derivative) is how that conditional mean moves with ``phi``. The parameter filter sees
``z_t`` through ``x^-(phi)``: ``z_i = h(f(x + D (phi_i - phi), u, theta_i), u, theta_i)``.

The classic dual filter stops there. But ``(x, D, P, phi, Pphi)`` *is* a factorisation of the joint
Gaussian, ``p(phi) p(x | phi)`` with ``E[x | phi] = x + D (phi - phi_mean)``: the cross covariance
is ``P_xphi = D Pphi`` and the marginal state covariance ``P + D Pphi D^T``. For the linearised model
the joint (augmented-state) filter factorises exactly into (Friedland's two-stage / bias-separated
Kalman filter; Hsieh & Chen 1999 for a random-walk bias):

* random walk: ``Pphi^- = Pphi + Q_p``; the regression of ``x`` on ``phi^-`` shrinks to
  ``D' = D Pphi (Pphi^-)^-1`` and ``P' = P + D' Q_p D^T`` (``= P + D (Pphi^-1 + Q_p^-1)^-1 D^T``);
* state filter on ``(x, P')`` with ``theta = exp(phi)``, gain ``K_x = C_x S_x^-1`` -> ``x_c, P^+``;
* ``D^- = d x^- / d phi`` and ``H_p = d z_hat / d phi`` from the parameter points,
  ``D^+ = D^- - K_x H_p`` (the derivative of the state update);
* parameter filter with the innovation covariance ``H_p Pphi^- H_p^T + S_x`` (the joint predictive
  covariance of ``z``) -> ``phi^+``;
* **the state is re-anchored at the new parameter mean: ``x^+ = x_c + D^+ (phi^+ - phi^-)``.**

The last step is what the classic dual filter misses, and it is the cause of its over-confidence on
integrating states: ``x_c`` was computed with the *old* parameters, so after a parameter step the next
innovations show the same discrepancy again and the parameter filter counts the same information
over and over (the position states of the kinematic model integrate, ``D`` grows to metres per unit
log-parameter, and dukf / dekf overshot and collapsed their covariance in half of the runs). With
the re-anchoring the dual EKF equals the joint EKF on ``[x, phi]`` to rounding (tested against
filterpy's EKF on the augmented state); the two filters stay separate (the parameter filter can be
switched off, its sigma points stay ``2k + 1``). The reported state covariance is the marginal
``P + D Pphi D^T``; where the parameter filter is switched off ``D Pphi D^T`` is absorbed into ``P``
and ``D`` is reset (the parameters are then known). ``cross_covariance=False`` gives the classic dual
filter (recurrent derivative, no re-anchoring, conditional ``P``); ``recurrent=False`` the paper's
one-step derivative (no cross covariance, exactly the filter of ``tests/test_baseline.py``).

With the cross covariance the reported NIS is that of the state filter's innovation ``z - z_hat``
against its joint predictive covariance ``S_x + H_p Pphi^- H_p^T`` (so the health check sees the
parameter uncertainty).

Defaults (tuned on the four-wheel and kinematic models with the project's default noise): see
:class:`DualUKF`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ...core.innovations import Innovation
from ...kernels import layout as L
from .base import _CompiledDual, DualFilterBase, joint_nis
from .options import PAPER_DUAL, DualUKFOptions
from ..gaussian import cross_covariance, sigma_weights, unscented_transform
from ..linalg import T as _T
from ..linalg import symmetrize


class DualUKF(_CompiledDual, DualFilterBase):
    """Dual UKF: a state UKF and a parameter UKF (Algorithm 2, corrected; see the module docstring).

    Options (:class:`~estimators.filters.dual.options.DualUKFOptions`, beyond those of
    :class:`estimators.core.base.Estimator`): the state and the parameter sigma points (flat keywords
    ``sigma_kind, alpha, beta, kappa`` and ``param_sigma_kind, param_alpha, param_beta, param_kappa``; default
    Merwe ``alpha=1, beta=2, kappa=0``, all covariance weights non-negative), ``redraw`` (re-draw the state sigma
    points after the prediction, default True, as filterpy) and the coupling (``recurrent``: the recurrent
    sensitivity ``D = dx/dphi``, default True, or the paper's one-step one; ``cross_covariance``: keep the
    state-parameter cross covariance ``D Pphi`` and re-anchor the state at the updated parameters, default the
    value of ``recurrent``, ``False`` with ``recurrent=True`` is the classic, over-confident on integrating states,
    dual filter; ``param_innovation``: ``"state"`` (default) or ``"measurement"``, see the module docstring).
    Defaults beyond the options: ``param_noise`` ``2e-3 * sqrt(dt)`` (0.2 % per sqrt-second: 2e-4 per step at
    dt 0.01 s, 6.3e-4 at 0.1 s); the decay ``gamma`` ``exp(-dt / 20 s)`` (the random walk fades out over ~20 s,
    as befits constant parameters).
    """

    name: ClassVar[str] = "dukf"
    compiled_kernels: ClassVar[tuple[str, ...]] = ("estimators.filters.dual.kernel:dukf_rows",)
    #: from B = 8 the kernel across runs (one thread, CPU per run-step: B = 4 15.7 against 15.3 us, B = 8 13 against
    #: 20 us, B = 1024 2.1 against 9.0 us; numpy 11 us at B = 1024, so no batch size keeps numpy on one thread)
    _soa_kernel: ClassVar[str | None] = "estimators.filters.dual.kernel_soa:dukf_soa_rows"
    _soa_min_batch: ClassVar[int] = 8

    options_class: ClassVar[type] = DualUKFOptions

    def __init__(self, model="four-wheel", estimate=None, known=None, **kwargs) -> None:
        super().__init__(model, estimate, known, **kwargs)
        o = self.options
        self.redraw = bool(o.redraw)
        self.wx = sigma_weights(self.state_model.nx, o.state_sigma)
        self.wp = sigma_weights(self.k, o.param_points)

    def _kernel_options(self, head):
        head[L.G_SCALE], head[L.G_NS] = self.wx.scale, self.wx.num
        head[L.G_SCALE2], head[L.G_NS2] = self.wp.scale, self.wp.num
        head[L.G_REDRAW] = float(self.redraw)
        return super()._kernel_options(head) + [("wm", self.wx.Wm), ("wc", self.wx.Wc), ("wm2", self.wp.Wm),
                                                ("wc2", self.wp.Wc)]

    # ------------------------------------------------------------------
    def _step(self, u, z, observed, param_on):
        m, B = self.state_model, self.B
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._dual_step(m, B, u, z, observed, param_on)

    def _dual_step(self, m, B, u, z, observed, param_on):
        wx, wp = self.wx, self.wp
        Sx = wx.num
        run_p = bool(param_on.any())
        # 1. parameter prediction (and the conditional state belief given the random-walked parameters); a latent
        # input conditioned on the measured one
        Pphi = self.Pphi
        P_prev, Dp, Pphi_pred = self._prepare(param_on)
        x_prev, P_prev, Dp, phi, Pphi_pred, ll_u = self._input_step(u, self.x, P_prev, Dp, self.phi, Pphi_pred)
        if run_p:
            sp, Pphi_pred, broken_p = self._sigma(phi, Pphi_pred, wp)               # (B, Sp, k)
        else:
            broken_p = np.zeros(B, dtype=bool)
        theta = self.full_theta(phi)                                                  # (B, ntheta)
        # 2. state sigma points; one model call for state points and parameter points
        sx, _, broken = self._sigma(x_prev, P_prev, wx)                              # (B, Sx, nx)
        ub = u[:, None, :]
        if run_p:
            th_p = self.full_theta(sp)                                                # (B, Sp, ntheta)
            dphi = sp - phi[:, None, :]                                               # (B, Sp, k)
            if self.recurrent:     # the previous state each parameter sigma point would have produced
                xs_p = x_prev[:, None, :] + dphi @ _T(Dp)
            else:                  # Algorithm 2: the previous state mean for every point
                xs_p = np.broadcast_to(x_prev[:, None, :], (B, wp.num, m.nx))
            X = np.concatenate([sx, xs_p], axis=1)
            TH = np.concatenate([np.broadcast_to(theta[:, None, :], (B, Sx, m.ntheta)), th_p], axis=1)
            Xn = m.step(X, ub, TH)
            sf, xp_p = Xn[:, :Sx], Xn[:, Sx:]
        else:
            sf = m.step(sx, ub, theta[:, None, :])
        x_pred, P_pred = unscented_transform(sf, wx, self._Qs)
        if self.redraw:
            sf, P_pred, b2 = self._sigma(x_pred, P_pred, wx)
            broken |= b2
        # measurements: state points (mean theta) and parameter points in one sensor call
        if run_p:
            Zall = m.measure(np.concatenate([sf, xp_p], axis=1), ub, TH)
            zs, zpp = Zall[:, :Sx], Zall[:, Sx:]
        else:
            zs = m.measure(sf, ub, theta[:, None, :])
        zhat, S = unscented_transform(zs, wx, self.R)
        C = cross_covariance(sf, x_pred, zs, zhat, wx)
        y = z - zhat
        x_new, P_new, nis, Ks, b3 = self._condition(x_pred, P_pred, y, S, C, observed)
        joint = run_p and self.cross and self.param_innovation == "state"
        S_nis = S
        if run_p:
            zhat_p, Spz = unscented_transform(zpp, wp, S if self.param_innovation == "state" else self.R)
            if joint:      # NIS against the joint predictive covariance S_x + H_p Pphi^- H_p^T
                nis = np.where(param_on, joint_nis(y, Spz, observed), nis)
                S_nis = np.where(param_on[:, None, None], Spz, S)
        # outlier gate: a rejected measurement is treated as missing (prediction only)
        dof = observed.sum(axis=1)
        accepted = self._gate(nis, dof)
        used = observed
        if not accepted.all():
            used = observed & accepted[:, None]
            x_new, P_new, _, Ks, b4 = self._condition(x_pred, P_pred, y, S, C, used)
            b3 = b3 | b4
        P_new = symmetrize(P_new)    # a non-PD P is repaired (and counted) at the next sigma-point draw
        broken |= b3
        # 3. parameter update
        if run_p:
            Cp = cross_covariance(sp, phi, zpp, zhat_p, wp)
            phi_new, Pphi_new, _, _, b5 = self._condition(phi, Pphi_pred, z - zhat_p, Spz, Cp, used)
            Pphi_new = symmetrize(Pphi_new)
            broken_p |= b5
            on = param_on & ~broken_p
            phi_new = np.where(on[:, None], self._clip_phi(phi_new), phi)
            if self.recurrent:
                # statistical linearisation of x^-(phi) and z_hat(phi) around the parameter points:
                # D^- = Cov(X, phi) Pphi^-1, D^+ = D^- - K_x Cov(Z, phi) Pphi^-1  (Wan & Nelson, dK/dphi ignored)
                # (the centre point has dphi = 0; subtracting it only reduces cancellation)
                Wd = dphi * wp.Wc[:, None]
                Cx_ = _T(xp_p - xp_p[:, :1]) @ Wd
                Cz_ = _T(zpp - zpp[:, :1]) @ Wd
                D = _T(np.linalg.solve(Pphi_pred, _T(Cx_ - Ks @ Cz_)))
                ok = on & np.isfinite(D).all((1, 2))
                D = np.where(ok[:, None, None], D, self.D)
                if self.cross:
                    # re-anchor the conditional state mean at the updated parameter mean
                    x_new = np.where(ok[:, None], x_new + ((phi_new - phi)[:, None, :] * D).sum(-1), x_new)
                self.D = D
            self.phi = phi_new
            self.Pphi = np.where(on[:, None, None], Pphi_new, Pphi)
            broken |= broken_p
        self.x, self.P = x_new, P_new
        self._marg = None
        self._latent_finish()
        if broken.any():     # hand non-finite runs to the base class: it restores them and flags divergence
            self.x = np.where(broken[:, None], np.nan, self.x)
        return nis, dof, np.full(B, np.nan), accepted, Innovation(y, S_nis, None, ll_u)


class PaperDualUKF(DualUKF):
    """The paper's Algorithm 2 with only its typos corrected (registered as ``"dukf-paper"``).

    Two UKFs that share nothing but the current means: the parameter filter pushes the *previous state
    mean* through the model once per parameter sigma point (the one-step derivative, no recurrent
    sensitivity), no state-parameter cross covariance, and the parameter innovation covariance of the
    paper, ``sum Wc (Z - z_hat)(Z - z_hat)^T + R`` (the measurement noise only). Equivalent to
    ``DualUKF(recurrent=False, cross_covariance=False, param_innovation="measurement")``; kept to
    reproduce the paper, not for use (it is over-confident: see ``vehicle-estimation reproduce``).
    """

    name: ClassVar[str] = "dukf-paper"
    default_options: ClassVar[DualUKFOptions] = DualUKFOptions(dual=PAPER_DUAL)
