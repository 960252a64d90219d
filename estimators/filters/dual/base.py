"""What the dual UKF and the dual EKF share: the conditional state belief and its regression on the parameters.

The state filter runs *conditionally* on the parameters: ``(x, P)`` is the mean and
covariance of ``x | phi`` at ``phi = phi_mean``, and ``D = d x / d phi`` (the
recurrent sensitivity, Wan & Nelson) is the regression of the state on the
log-parameters. With the cross covariance kept (``cross_covariance=True``) the
joint belief is Gaussian ``p(phi) p(x | phi)`` with ``E[x | phi] = x + D (phi -
phi_mean)``: the cross covariance is ``D Pphi`` and the marginal state covariance
``P + D Pphi D^T``. See :mod:`estimators.filters.dual.ukf` for the derivation (Friedland's
two-stage / bias-separated filter).

Both dual filters have a compiled backend (:class:`_CompiledDual`, :mod:`estimators.filters.dual.kernel`: a kernel
per filter, one driver); this module's numpy code and each filter's ``_dual_step`` are the reference it is
tested against.
"""

from __future__ import annotations

import numpy as np

from ...kernels import layout as L
from ...kernels.backend import CompiledMixin
from ..gaussian import GaussianEstimator
from ..latent import LatentStateModel, dual_input_update, latent_estimate, latent_setup
from ..linalg import T, mask_missing, symmetrize

__all__ = ["DualFilterBase", "random_walk_regression", "joint_nis"]


def random_walk_regression(D: np.ndarray, Pphi: np.ndarray, Pphi_pred: np.ndarray, qp: np.ndarray):
    """Conditional state belief given the *random-walked* parameters ``phi^- = phi + w``, ``w ~ N(0, diag(qp))``.

    With ``E[x | phi] = x + D (phi - phi_mean)`` and ``Cov(x | phi) = P``, the regression of ``x`` on
    ``phi^-`` is ``D' = D Pphi (Pphi^-)^-1`` and the conditional covariance grows by
    ``D' diag(qp) D^T``. ``D (B, nx, k)``, ``Pphi, Pphi_pred (B, k, k)``, ``qp (B, k)``.
    Returns ``(D' (B, nx, k), dP (B, nx, nx))``.
    """
    Dp = T(np.linalg.solve(Pphi_pred, Pphi @ T(D)))
    return Dp, symmetrize((Dp * qp[:, None, :]) @ T(D))


def joint_nis(y: np.ndarray, S_joint: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """``y' S_joint^-1 y (B,)`` over the observed channels; ``inf`` where ``S_joint`` or ``y`` is not finite
    or ``S_joint`` is singular (such a run then fails any gate).

    ``y (B, m)`` the state filter's innovation, ``S_joint (B, m, m)`` its joint predictive covariance
    ``S_x + H_p Pphi^- H_p^T``.
    """
    ok = np.isfinite(S_joint).all((1, 2)) & np.isfinite(y).all(1)
    eye = np.eye(y.shape[1])
    ym, Sm, _ = mask_missing(np.where(ok[:, None], y, 0.0), np.where(ok[:, None, None], S_joint, eye),
                             np.zeros(y.shape + (1,)), observed)
    try:
        w = np.linalg.solve(Sm, ym[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.full(y.shape[0], np.inf)
    return np.where(ok, np.einsum("bi,bi->b", ym, w), np.inf)


class _CompiledDual(CompiledMixin):
    """Compiled backend of the dual filters (:mod:`estimators.filters.dual.kernel`, every option of :class:`DualUKF
    <estimators.filters.dual.ukf.DualUKF>` and :class:`DualEKF <estimators.filters.dual.ekf.DualEKF>` is compiled): the packing
    of the belief ``[x (nx) | P (nx*nx) | phi (k) | Pphi (k*k) | D (nx*k)]`` and the options both filters share.
    Each filter names its kernel (``compiled_kernels``) and adds its own options to :meth:`_kernel_options`."""

    _synced = ("x", "P", "phi", "Pphi", "D", "_marg", "_qp", "_t_run", "health_monitor")

    def _bel_pack(self):
        B = self.B
        return np.concatenate([self.x, self.P.reshape(B, -1), self.phi, self.Pphi.reshape(B, -1),
                               self.D.reshape(B, -1)], axis=1)

    def _bel_unpack(self, bel):
        B, nx, k = self.B, self.model.nx, self.k
        o = np.cumsum([nx, nx * nx, k, k * k])
        self.x = bel[:, :o[0]]
        self.P = bel[:, o[0]:o[1]].reshape(B, nx, nx)
        self.phi = bel[:, o[1]:o[2]]
        self.Pphi = bel[:, o[2]:o[3]].reshape(B, k, k)
        self.D = bel[:, o[3]:].reshape(B, nx, k)
        self._marg = None

    def _kernel_options(self, head) -> list:
        dual = self.options.dual
        head[L.G_RECURRENT], head[L.G_CROSS] = float(dual.recurrent), float(dual.cross)
        head[L.G_PINNOV_STATE] = float(dual.param_innovation == "state")
        return []


class DualFilterBase(GaussianEstimator):
    """Belief ``(x, P | phi)``, ``D = dx/dphi``, ``(phi, Pphi)`` shared by the dual UKF and dual EKF.

    ``_belief`` reports the marginal state covariance ``P + D Pphi D^T`` when the cross covariance is
    kept; restoring a run (``_set_belief``) puts back its conditional belief and its ``D``.

    With ``input_noise`` (a latent input, :mod:`estimators.filters.latent`) the state filter's state is
    ``[x, u, du]`` of the noisy channels (``self.x (B, nx + 2 nl)``, ``P``, ``D`` likewise; ``_belief`` reports the
    model's state block): it steps with :attr:`state_model` (:class:`~estimators.filters.latent.LatentStateModel`),
    conditions on the measured input first (:meth:`_input_step`) and moves the latent input on last
    (:meth:`_latent_finish`). The compiled kernels have no latent input: such a filter runs the numpy reference.
    """

    supports_input_noise = True

    def __init__(self, model="four-wheel", estimate=None, known=None, **kwargs) -> None:
        super().__init__(model, estimate, known, **kwargs)
        dual = self.options.dual           # the coupling (checked by DualOptions), read in the steps
        self.param_innovation = dual.param_innovation
        self.recurrent = bool(dual.recurrent)
        self.cross = dual.cross
        self.latent = latent_setup(self.model, self.B, self._input_noise, self._input_walk)
        self.nl = 0 if self.latent is None else self.latent.nl
        #: the model of the state filter (the model itself, or with the latent input in its state)
        self.state_model = self.model if self.latent is None else LatentStateModel(self.model, self.latent)
        if self.latent is not None:
            self._fast = False           # the kernels have no latent input: the numpy reference runs
            self.backend_note = self.backend_note or "backend: numpy reference (input_noise: the kernels have no " \
                "latent input)"
            self.backend = "numpy"

    def _init_belief(self, x, P, phi, Pphi, rows) -> None:
        if self.nl:               # the latent input's prior: 0, its variances P0 (latent_setup)
            nx, na = self.model.nx, self.state_model.nx
            x = np.concatenate([x, np.zeros((self.B, 2 * self.nl))], axis=1)
            Pa = np.zeros((self.B, na, na))
            Pa[:, :nx, :nx] = P
            j = np.arange(nx, na)
            Pa[:, j, j] = self.latent.P0
            P = Pa
        super()._init_belief(x, P, phi, Pphi, rows)
        zero = np.zeros((self.B, self.state_model.nx, self.k))
        self.D = zero if not hasattr(self, "D") or rows.all() else np.where(rows[:, None, None], zero, self.D)
        self._marg = None
        if self.nl and rows.all():
            self._u_now = None

    @property
    def _Qs(self) -> np.ndarray:
        """The state filter's process noise: ``Q``, with a latent input ``blockdiag(Q, 0)`` (its walk is added by
        :meth:`_latent_finish`)."""
        if not self.nl:
            return self.Q
        c = getattr(self, "_Qs_cache", None)
        if c is None or c[0] is not self.Q:
            nx, na = self.model.nx, self.state_model.nx
            Qa = np.zeros((self.B, na, na))
            Qa[:, :nx, :nx] = self.Q
            c = self._Qs_cache = (self.Q, Qa)
        return c[1]

    def _belief(self):
        nx = self.model.nx
        if not self.cross:
            x, P = self.x, self.P
        else:
            if self._marg is None or self._marg[0] is not self.P:
                self._marg = (self.P, symmetrize(self.P + self.D @ self.Pphi @ T(self.D)))
            x, P = self.x, self._marg[1]
        if self.nl:
            x, P = x[:, :nx], P[:, :nx, :nx]
        return x, P, self.phi, self.Pphi

    def _snapshot(self):
        return self.x, self.P, self.phi, self.Pphi, self.D

    def _belief_finite(self, nis) -> np.ndarray:
        return np.isfinite(self.x.sum(1) + self.P.sum((1, 2)) + self.phi.sum(1) + self.Pphi.sum((1, 2))
                           + self.D.sum((1, 2)) + nis)

    def _input_step(self, u, x, P, D, phi, Pphi):
        """Condition the step's prior (after :meth:`_prepare`) on the measured input ``u`` (a latent input; else
        unchanged). Returns ``(x, P, D, phi, Pphi, input log-likelihood (B,) or None)``."""
        if not self.nl:
            return x, P, D, phi, Pphi, None
        self._u_last = u
        return dual_input_update(x, P, D, phi, Pphi, u, self.latent, self.model.nx, self.cross)

    def _latent_finish(self) -> None:
        """End of a step: report the latent input of this step, then move it on (``[u, du] <- F [u, du]``, its walk
        added to the conditional covariance, the regression ``D`` moved with it)."""
        if not self.nl:
            return
        nx, nl, lat = self.model.nx, self.nl, self.latent
        j = np.arange(nx, nx + nl)
        var = self.P[:, j, j]
        if self.cross:
            Dj = self.D[:, j, :]
            var = var + np.einsum("bik,bkl,bil->bi", Dj, self.Pphi, Dj)
        self._u_now = (self.x[:, j], np.sqrt(np.maximum(var, 0.0)))
        sl = slice(nx, nx + 2 * nl)
        x = self.x.copy()
        x[:, sl] = x[:, sl] @ lat.F.T
        P = self.P.copy()
        P[:, sl, :] = lat.F @ P[:, sl, :]
        P[:, :, sl] = P[:, :, sl] @ lat.F.T
        P[:, sl, sl] += lat.Q
        D = self.D.copy()
        D[:, sl, :] = lat.F @ D[:, sl, :]
        self.x, self.P, self.D = x, P, D
        self._marg = None

    def _make_estimate(self, health):
        e = super()._make_estimate(health)
        if not self.nl:
            return e
        now = getattr(self, "_u_now", None)
        if now is None or now[0].shape[0] != self.B:      # before the first step: the prior
            j = np.arange(self.model.nx, self.model.nx + self.nl)
            now = (self.x[:, j], np.sqrt(self.P[:, j, j]))
        return latent_estimate(e, getattr(self, "_u_last", None), now, self.latent, self.model.nu)

    def _set_belief(self, x, P, phi, Pphi, D=None, *, where) -> None:
        super()._set_belief(x, P, phi, Pphi, where=where)
        w = np.asarray(where, bool)[:, None, None]
        self.D = np.where(w, 0.0 if D is None else D, self.D)
        self._marg = None

    def _prepare(self, param_on):
        """Start of a step: absorb ``D Pphi D^T`` into ``P`` where the parameter filter is off; the random walk.

        Returns ``(P', D', Pphi^-)``: the conditional state belief given ``phi^-`` and the predicted
        parameter covariance (``Pphi`` where the parameter filter is off).
        """
        off = ~param_on
        if self.cross and off.any() and np.any(self.D[off] != 0):
            marg = self.P + self.D @ self.Pphi @ T(self.D)
            self.P = np.where(off[:, None, None], symmetrize(marg), self.P)
            self.D = np.where(off[:, None, None], 0.0, self.D)
        qp = self._qp if not off.any() else np.where(param_on[:, None], self._qp, 0.0)
        Pphi_pred = self.Pphi + qp[:, :, None] * self._eye_k
        if not self.cross:
            return self.P, self.D, Pphi_pred
        Dp, dP = random_walk_regression(self.D, self.Pphi, Pphi_pred, qp)
        return self.P + dP, Dp, Pphi_pred

    @property
    def _eye_k(self) -> np.ndarray:
        e = getattr(self, "_eye_k_cache", None)
        if e is None:
            e = self._eye_k_cache = np.eye(self.k)
        return e
