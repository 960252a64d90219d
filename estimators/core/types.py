"""The estimators' outputs: the belief after a step (:class:`Estimate`) and after every step of a sequence
(:class:`EstimateSequence`), batch-first (``B`` filters), never changed after they were returned."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .health import Health

__all__ = ["Estimate", "EstimateSequence", "Prior", "estimate_outputs"]


class Prior(NamedTuple):
    """The parameter prior an estimator started from (:attr:`Estimator.prior_used
    <estimators.core.base.Estimator.prior_used>`): per run, in physical units, by name (the estimated
    parameters, then those known with an uncertainty, whose prior is the known mean and std)."""

    names: tuple                #: the k parameter names
    theta0: np.ndarray          #: (B, k) prior means
    theta_std0: np.ndarray      #: (B, k) prior stds: relative (positive parameters), absolute (signed offsets)

    def means(self, run: int = 0) -> dict[str, float]:
        """The prior means of run ``run`` by name."""
        return {n: float(self.theta0[run, i]) for i, n in enumerate(self.names)}


class Estimate(NamedTuple):
    """Belief after a step. Arrays are batched: ``B`` filters. Never changed after it was returned."""

    t: float                    #: time of the estimate (s)
    x: np.ndarray               #: (B, nx) state mean
    P: np.ndarray               #: (B, nx, nx) state covariance
    theta: np.ndarray           #: (B, k) estimated parameters, physical units
    theta_cov: np.ndarray       #: (B, k, k) their covariance
    param_names: tuple          #: names of the k estimated parameters
    state_names: tuple          #: names of the nx states
    health: Health
    #: ``(B, nu)`` the filter's estimate of the true input of this step where it models input noise (``input_noise=``:
    #: the latent input; the channels without noise are the given input), else ``None``
    u: np.ndarray | None = None
    u_std: np.ndarray | None = None   #: ``(B, nu)`` its std (0 on the channels without noise), else ``None``

    @property
    def params(self) -> dict[str, np.ndarray]:
        """Estimated parameters by name, each ``(B,)``."""
        return {n: self.theta[:, i] for i, n in enumerate(self.param_names)}

    @property
    def params_std(self) -> dict[str, np.ndarray]:
        """Standard deviations of the estimated parameters by name, each ``(B,)``."""
        sd = np.sqrt(np.maximum(np.diagonal(self.theta_cov, axis1=-2, axis2=-1), 0.0))
        return {n: sd[:, i] for i, n in enumerate(self.param_names)}

    @property
    def log_likelihood(self) -> np.ndarray:
        """``(B,)`` cumulative marginal log-likelihood of the data since the reset, ``sum_t log N(y_t; 0, S_t)`` over
        the observed, accepted channels (:mod:`estimators.core.innovations`); the same as ``health.log_likelihood``."""
        return self.health.log_likelihood

    @property
    def x_std(self) -> np.ndarray:
        """``(B, nx)`` state standard deviations."""
        return np.sqrt(np.maximum(np.diagonal(self.P, axis1=-2, axis2=-1), 0.0))

    @property
    def batch_size(self) -> int:
        return self.x.shape[0]


class EstimateSequence(NamedTuple):
    """Beliefs after every step of a recorded sequence (:meth:`Estimator.filter`): the fields of
    :class:`Estimate` with a leading time axis ``T``; ``health`` is a :class:`Health` of ``(T, B)`` arrays."""

    t: np.ndarray               #: (T,) time of each estimate (s)
    x: np.ndarray               #: (T, B, nx)
    P: np.ndarray               #: (T, B, nx, nx)
    theta: np.ndarray           #: (T, B, k)
    theta_cov: np.ndarray       #: (T, B, k, k)
    param_names: tuple
    state_names: tuple
    health: Health

    @property
    def params(self) -> dict[str, np.ndarray]:
        """Estimated parameters by name, each ``(T, B)``."""
        return {n: self.theta[..., i] for i, n in enumerate(self.param_names)}

    @property
    def params_std(self) -> dict[str, np.ndarray]:
        sd = np.sqrt(np.maximum(np.diagonal(self.theta_cov, axis1=-2, axis2=-1), 0.0))
        return {n: sd[..., i] for i, n in enumerate(self.param_names)}

    @property
    def log_likelihood(self) -> np.ndarray:
        """``(T, B)`` cumulative marginal log-likelihood after each step."""
        return self.health.log_likelihood

    @property
    def x_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diagonal(self.P, axis1=-2, axis2=-1), 0.0))

    def at(self, i: int) -> Estimate:
        """The :class:`Estimate` after step ``i``."""
        h = Health(*[a[i] if isinstance(a, np.ndarray) else a for a in self.health])
        return Estimate(float(self.t[i]), self.x[i], self.P[i], self.theta[i], self.theta_cov[i], self.param_names,
                        self.state_names, h)

    @staticmethod
    def from_chunks(chunks, param_names, state_names, window: int) -> "EstimateSequence":
        """From ``[(t (n,), (x, P, theta, theta_cov, hf (n, 9, B), hi (n, 5, B), hb (n, 6, B))), ...]``."""
        t = np.concatenate([c[0] for c in chunks])
        cat = [np.concatenate([c[1][j] for c in chunks]) for j in range(7)]
        hf, hi, hb = (np.moveaxis(a, 1, 0) for a in cat[4:])
        h = Health(hf[0], hi[0], hf[1], hf[2], hf[3], hb[0], hb[1], hb[2], hb[3], hi[1], hi[2], hi[3], hi[4], hb[4],
                   hf[4], hf[5], hf[6], hf[7], hb[5], hf[8], window)
        return EstimateSequence(t, cat[0], cat[1], cat[2], cat[3], tuple(param_names), tuple(state_names), h)


def estimate_outputs(e: Estimate) -> tuple:
    """One step of :meth:`EstimateSequence.from_chunks`'s outputs from an :class:`Estimate`."""
    h = e.health
    hf = np.stack([h.nis, h.nis_mean, h.nis_low, h.nis_high, h.switch_off_time, h.ess, h.whiteness, h.whiteness_high,
                   h.log_likelihood])[None]
    hi = np.stack([h.dof, h.divergence, h.repairs, h.missing, h.rejected]).astype(np.int64)[None]
    hb = np.stack([h.inconsistent, h.overconfident, h.underconfident, h.diverged, h.param_filter_on, h.correlated])[None]
    return (e.x[None], e.P[None], e.theta[None], e.theta_cov[None], hf, hi, hb)
