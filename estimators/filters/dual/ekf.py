"""Dual extended Kalman filter (the paper's Algorithm 1; Wan & Nelson's dual EKF).

Two EKFs, ``B`` independent runs in lockstep, with the exact discrete Jacobians of the
RK4 step (``model.step_jac``) and of the sensor (``model.measure_jac``; the ``"imu"``
sensor's ``H`` depends on ``x``, ``u`` and ``theta``):

1. parameter prediction (log-space random walk): ``phi^- = phi``, ``Pphi^- = Pphi + diag(q_p)``,
   ``q_p <- gamma q_p`` each step (the base class keeps it in ``self._qp``);
2. state EKF at ``theta = exp(phi^-)``: ``x^- = f(x, u, theta)``, ``F = df/dx`` at the previous
   posterior ``x``, ``P^- = F P F^T + Q``; ``z_hat = h(x^-, u, theta)``, ``H_x = dh/dx`` at ``x^-``,
   Joseph-form update with the innovation ``y = z - z_hat``;
3. parameter EKF with the same innovation ``y`` and the parameter Jacobian
   ``H_p = d z_hat / d phi = H_x D^- + (dh/dtheta) diag(theta)`` (chain rule into log space:
   ``d/dphi = d/dtheta * theta``), with the recurrent state sensitivity
   ``D^- = d x^- / d phi = F D^+ + (df/dtheta) diag(theta)`` and ``D^+ = D^- - K_x H_p``
   (Wan & Nelson's total derivative; ``dK/dphi`` is neglected as usual).

Departures from Algorithm 1 (the paper's pseudo-code is ambiguous or wrong here):

* ``H_p = H_s df/dtheta`` in the paper is evaluated at the *predicted* state; the derivative of
  ``x^- = f(x_{t-1}, theta)`` with respect to theta belongs at the previous posterior ``x_{t-1}``
  (``step_jac(x_{t-1})`` gives ``F`` and ``df/dtheta`` at the right point together).
* The paper's ``H_p`` is the one-step ("static") derivative. The predicted state depends on theta
  through the whole filtered history; with the small state gains of a 100 Hz filter the one-step
  derivative underestimates the innovation's sensitivity by roughly ``1 / K`` (a factor ~100), so
  the parameter covariance hardly shrinks and the estimate stays noisy. The recurrent derivative
  (``recurrent=True``, the default) fixes this; ``recurrent=False`` gives the paper's version.
* The innovation ``z_t - H_s mu_hat`` of the paper is the linear-sensor form of ``z - h(x^-)``.
* The parameter filter's innovation covariance is ``H_p Pphi^- H_p^T + S_x`` with the state filter's
  ``S_x = H_x P^- H_x^T + R`` (``param_innovation="state"``, default): the innovation also carries
  the state uncertainty. ``param_innovation="measurement"`` uses the paper's ``R`` (its ``Q_t``).
* The paper's ``R_p <- gamma R_p`` is the base class's ``param_noise_decay``.

State-parameter cross covariance (``cross_covariance``, default on with ``recurrent``): as in the dual
UKF (see :mod:`estimators.filters.dual.ukf`), ``(x, P)`` is the state belief *conditional* on ``phi``, ``D`` the
regression of ``x`` on ``phi`` (cross covariance ``D Pphi``). The random walk shrinks the regression,
``D' = D Pphi (Pphi^-)^-1``, and widens the conditional covariance by ``D' Q_p D^T``; then
``D^- = F D' + (df/dtheta) diag(theta)``, ``P^- = F P' F^T + Q``, and after both updates the state is
re-anchored at the new parameter mean, ``x^+ = x_c + D^+ (phi^+ - phi)``. This is the exact two-filter
factorisation of the joint EKF on ``[x, phi]`` (tested against filterpy's EKF on the augmented state);
without the re-anchoring (the classic dual EKF, ``cross_covariance=False``) the parameter filter
re-uses information the state filter already absorbed and becomes over-confident on integrating states
(kinematic positions).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ...core.innovations import Innovation
from .base import _CompiledDual, DualFilterBase, joint_nis
from .options import PAPER_DUAL, DualEKFOptions
from ..gaussian import ekf_predict
from ..linalg import T, joseph_update, symmetrize


class DualEKF(_CompiledDual, DualFilterBase):
    """Dual EKF: a state EKF and a parameter EKF sharing the innovation (Algorithm 1, corrected).

    Options (:class:`~estimators.filters.dual.options.DualEKFOptions`, beyond those of
    :class:`estimators.core.base.Estimator`): the coupling, ``recurrent`` (the recurrent, total, derivative
    ``d x^- / d phi``, default True), ``param_innovation`` (``"state"``, default, or ``"measurement"``, see the
    module docstring), ``cross_covariance`` (keep the state-parameter cross covariance ``D Pphi``, default:
    ``recurrent``). Defaults beyond the options: ``param_noise`` ``2e-3 * sqrt(dt)``, the decay ``gamma``
    ``exp(-dt / 20 s)``.
    """

    #: on one thread the compiled step is faster than numpy up to about B = 256 (measured online, ``est.step``:
    #: B = 256 122 000 against 102 000 run-steps/s, B = 512 121 000 against 134 000, B = 1024 122 000 against
    #: 163 000; dekf-paper B = 256 129 000 against 126 000); with more threads it runs on chunks of runs (two
    #: threads, B = 1024: 224 000 against 151 000, so no limit there)
    _single_thread_max_batch: ClassVar[int | None] = 256

    name: ClassVar[str] = "dekf"
    compiled_kernels: ClassVar[tuple[str, ...]] = ("estimators.filters.dual.kernel:dekf_rows",)

    options_class: ClassVar[type] = DualEKFOptions

    def _step(self, u, z, observed, param_on):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._dual_step(u, z, observed, param_on)

    def _dual_step(self, u, z, observed, param_on):
        m, B, idx = self.state_model, self.B, self._est_idx
        run_p = bool(param_on.any())
        Pphi = self.Pphi
        P_prev, Dp, Pphi_pred = self._prepare(param_on)
        x_prev, P_prev, Dp, phi, Pphi_pred, ll_u = self._input_step(u, self.x, P_prev, Dp, self.phi, Pphi_pred)
        theta = self.full_theta(phi)
        th_est = self.space.jac(theta[:, idx])          # (B, k) dtheta/dphi: theta (log) or 1 (identity)
        # 2. state EKF
        x_pred, F, G = m.step_jac(x_prev, u, theta)
        x_pred, P_pred = ekf_predict(x_pred, P_prev, F, self._Qs)
        P_pred, broken = self._repair(P_pred)
        z_hat, Hx, Ht = m.measure_jac(x_pred, u, theta)
        Ht_phi = Ht[:, :, idx] * th_est[:, None, :]                                 # (B, nz, k)
        Gphi = G[:, :, idx] * th_est[:, None, :]                                    # (B, nx, k)
        D_pred = F @ Dp + Gphi if self.recurrent else Gphi
        Hp = Hx @ D_pred + Ht_phi                                                   # d z_hat / d phi
        C = P_pred @ T(Hx)
        S = Hx @ C + self.R
        y = z - z_hat
        noise = S if self.param_innovation == "state" else self.R
        if run_p:
            Cp = Pphi_pred @ T(Hp)
            Sp = Hp @ Cp + noise
        x_new, _, nis, K, b1 = self._condition(x_pred, P_pred, y, S, C, observed)
        joint = run_p and self.cross and self.param_innovation == "state"
        S_nis = S
        if joint:   # NIS against the joint predictive covariance (Sp = S + H_p Pphi^- H_p^T)
            nis = np.where(param_on, joint_nis(y, Sp, observed), nis)
            S_nis = np.where(param_on[:, None, None], Sp, S)
        dof = observed.sum(axis=1)
        accepted = self._gate(nis, dof)
        used = observed
        if not accepted.all():   # a rejected measurement is treated as missing (prediction only)
            used = observed & accepted[:, None]
            x_new, _, _, K, b1b = self._condition(x_pred, P_pred, y, S, C, used)
            b1 = b1 | b1b
        P_new, b2 = self._repair(joseph_update(P_pred, K, Hx, self.R))
        broken |= b1 | b2
        D_new = D_pred - K @ Hp
        # 3. parameter EKF on the same innovation
        if run_p:
            phi_new, _, _, Kp, b3 = self._condition(phi, Pphi_pred, y, Sp, Cp, used)
            Pphi_new, b4 = self._repair(joseph_update(Pphi_pred, Kp, Hp, noise))
            on = param_on & ~(b3 | b4)
            phi_new = np.where(on[:, None], self._clip_phi(phi_new), phi)
            if self.cross:
                # re-anchor the conditional state mean at the updated parameter mean
                x_new = x_new + ((phi_new - phi)[:, None, :] * D_new).sum(-1)
            self.phi = phi_new
            self.Pphi = np.where(on[:, None, None], symmetrize(Pphi_new), Pphi)
            broken |= b3 | b4
        if self.recurrent:
            self.D = D_new if not self.cross else np.where(param_on[:, None, None], D_new, 0.0)
        self.x, self.P = x_new, P_new
        self._marg = None
        self._latent_finish()
        if broken.any():
            self.x = np.where(broken[:, None], np.nan, self.x)
        return nis, dof, np.full(B, np.nan), accepted, Innovation(y, S_nis, None, ll_u)


class PaperDualEKF(DualEKF):
    """The paper's Algorithm 1 with only its typos corrected (registered as ``"dekf-paper"``).

    The parameter Jacobian is the one-step derivative ``H_p = H_x (df/dtheta) diag(theta)`` (no recurrent
    sensitivity), there is no state-parameter cross covariance, and the parameter innovation covariance is
    ``H_p Pphi H_p^T + R`` (the paper's ``Q_t``, the measurement noise). Equivalent to
    ``DualEKF(recurrent=False, cross_covariance=False, param_innovation="measurement")``.
    """

    name: ClassVar[str] = "dekf-paper"
    default_options: ClassVar[DualEKFOptions] = DualEKFOptions(dual=PAPER_DUAL)
