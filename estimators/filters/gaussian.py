"""Batched Gaussian filter building blocks: sigma points, unscented transform, UKF and EKF steps.

Small pure functions in the style of dynamax: a ``*_predict`` and a
``*_condition_on`` per filter, all on batch-first arrays. ``B`` filters run in
lockstep; the model is called once per step for all sigma points of all
filters (arrays ``(B, S, n)``, ``S = 2n + 1``).

Conventions (filterpy's, so filterpy is the oracle of the tests):

* ``Q`` is the *process* noise covariance and ``R`` the *measurement* noise
  covariance (the paper, like Thrun, writes them the other way round).
* Sigma points are those of :class:`filterpy.kalman.MerweScaledSigmaPoints`
  (default) or :class:`filterpy.kalman.JulierSigmaPoints`: the weights are filterpy's
  (its formulas, tested equal to its classes to the bit; importing ``filterpy.kalman`` imports
  ``scipy.stats``, a second of every run's start); the points ``x, x + L[:, i], x - L[:, i]`` with the lower
  Cholesky factor ``L`` of ``c P`` (``c = lambda + n`` resp. ``n + kappa``) are
  made here with a batched Cholesky. filterpy uses the upper factor
  ``U = L^T`` and its rows, i.e. the same points.
* :func:`ukf_predict` re-draws the sigma points from the predicted mean and
  covariance (process noise included) before the update, as filterpy 2.0's
  ``UnscentedKalmanFilter.predict`` does and as the paper's Algorithm 2 does.
* :func:`ekf_condition_on` uses the Joseph form ``(I - K H) P (I - K H)^T + K R K^T``
  as filterpy's ``ExtendedKalmanFilter.update`` does; :func:`ukf_condition_on`
  uses ``P - K S K^T`` as filterpy's UKF does.

Missing measurement channels: every ``*_condition_on`` takes ``observed (B, nz)``
(bool) and conditions on the observed channels only (:func:`estimators.filters.linalg.mask_missing`).
The returned ``nis (B,)`` is ``y' S^-1 y`` over the observed channels. The linear algebra of the
updates (gain, Joseph form, repairs) lives in :mod:`estimators.filters.linalg`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar, NamedTuple

import numpy as np

from ..core.arguments import ArgumentError
from ..core.base import Estimator
from ..core.options import Options
from .linalg import T, joseph_update, kalman_condition, mask_missing, repair_covariance, sane, solve_gain, symmetrize

SIGMA_KINDS = ("merwe", "julier")


class SigmaWeights(NamedTuple):
    """Sigma-point weights of one filter dimension.

    ``Wm, Wc (S,)`` mean and covariance weights (from filterpy), ``scale`` the factor
    ``c`` with sigma points ``x +- columns of chol(c P)``, ``n`` the dimension.
    """

    Wm: np.ndarray
    Wc: np.ndarray
    scale: float
    n: int

    @property
    def num(self) -> int:
        return 2 * self.n + 1


@dataclass(frozen=True)
class SigmaPoints(Options):
    """The options of one set of sigma points: ``kind`` ``"merwe"`` (filterpy's
    :class:`~filterpy.kalman.MerweScaledSigmaPoints`, ``alpha, beta, kappa``) or ``"julier"``
    (:class:`~filterpy.kalman.JulierSigmaPoints`, ``kappa``; ``alpha, beta`` unused); ``kind=None`` (the dual
    UKF's parameter points) takes the kind of the filter's other points. The checks that need the dimension
    ``n`` are :func:`sigma_weights`'s."""

    kind: str | None = "merwe"
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self) -> None:
        if self.kind is not None and self.kind not in SIGMA_KINDS:
            raise ArgumentError(f"unknown sigma-point kind {self.kind!r}; valid kinds are {list(SIGMA_KINDS)}")
        for name in ("alpha", "beta", "kappa"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ArgumentError(f"sigma-point {name} must be a number, got {v!r}")
        if self.kind == "merwe" and not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ArgumentError(f"sigma-point alpha must be positive, got {self.alpha!r}")


def sigma_weights(n: int, kind: "str | SigmaPoints" = "merwe", alpha: float = 1.0, beta: float = 2.0,
                  kappa: float = 0.0) -> SigmaWeights:
    """Weights for ``n``-dimensional sigma points, filterpy's: ``kind`` a :class:`SigmaPoints`, or its fields.

    ``kind="merwe"``: those of :class:`~filterpy.kalman.MerweScaledSigmaPoints` ``(n, alpha, beta, kappa)``;
    ``kind="julier"``: those of :class:`~filterpy.kalman.JulierSigmaPoints` ``(n, kappa)`` (alpha, beta unused).
    Computed with filterpy's own expressions in its order (``tests/test_gaussian.py`` compares them with its
    classes, to the bit) rather than by importing ``filterpy.kalman``, which imports ``scipy.stats``.
    """
    points = kind if isinstance(kind, SigmaPoints) else SigmaPoints(kind, alpha, beta, kappa)
    if points.kind is None:
        raise ArgumentError("sigma_weights needs a sigma-point kind, got None")
    kind, alpha, beta, kappa = points.kind, points.alpha, points.beta, points.kappa
    if int(n) != n or n < 1:
        raise ArgumentError(f"sigma-point dimension must be a positive integer, got {n!r}")
    n = int(n)
    if kind == "merwe":
        if not (alpha**2 * (n + kappa) > 0):
            raise ArgumentError(f"sigma-point scale alpha^2 (n + kappa) must be positive, got alpha={alpha!r}, "
                                f"kappa={kappa!r}, n={n}")
        lambda_ = alpha**2 * (n + kappa) - n        # MerweScaledSigmaPoints._compute_weights
        c = .5 / (n + lambda_)
        Wc = np.full(2 * n + 1, c)
        Wm = np.full(2 * n + 1, c)
        Wc[0] = lambda_ / (n + lambda_) + (1 - alpha**2 + beta)
        Wm[0] = lambda_ / (n + lambda_)
        scale = alpha**2 * (n + kappa)          # lambda + n
    else:
        if not (n + kappa > 0):
            raise ArgumentError(f"Julier sigma points need n + kappa > 0, got kappa={kappa!r}, n={n}")
        Wm = np.full(2 * n + 1, .5 / (n + kappa))    # JulierSigmaPoints._compute_weights
        Wm[0] = kappa / (n + kappa)
        Wc = Wm
        scale = n + kappa
    return SigmaWeights(np.array(Wm, dtype=float), np.array(Wc, dtype=float), float(scale), n)


def sigma_points(x: np.ndarray, P: np.ndarray, w: SigmaWeights) -> np.ndarray:
    """Sigma points ``(B, 2n+1, n)`` of ``x (B, n)``, ``P (B, n, n)``.

    Order as filterpy: ``[x, x + L_0, ..., x + L_{n-1}, x - L_0, ..., x - L_{n-1}]``
    with ``L_i`` the ``i``-th column of the lower Cholesky factor of ``w.scale * P``.
    Raises ``numpy.linalg.LinAlgError`` if some ``P`` is not positive definite.
    """
    L = np.linalg.cholesky(w.scale * P)                      # (B, n, n)
    Lt = np.swapaxes(L, -1, -2)                              # rows = columns of L
    return np.concatenate([x[:, None, :], x[:, None, :] + Lt, x[:, None, :] - Lt], axis=1)


def unscented_transform(sigmas: np.ndarray, w: SigmaWeights, noise: np.ndarray | None = None):
    """Mean ``(B, m)`` and covariance ``(B, m, m)`` of transformed sigma points ``(B, S, m)`` (+ ``noise``)."""
    mean = w.Wm @ sigmas                                     # (B, m)
    d = sigmas - mean[:, None, :]
    cov = np.swapaxes(d * w.Wc[:, None], -1, -2) @ d
    if noise is not None:
        cov = cov + noise
    return mean, cov


def cross_covariance(sx: np.ndarray, mx: np.ndarray, sz: np.ndarray, mz: np.ndarray, w: SigmaWeights) -> np.ndarray:
    """``sum_i Wc_i (sx_i - mx)(sz_i - mz)^T``: ``(B, n, m)`` from ``sx (B, S, n)``, ``sz (B, S, m)``."""
    return np.swapaxes((sx - mx[:, None, :]) * w.Wc[:, None], -1, -2) @ (sz - mz[:, None, :])


# --------------------------------------------------------------------------- UKF
def ukf_predict(x: np.ndarray, P: np.ndarray, fx: Callable[[np.ndarray], np.ndarray], Q: np.ndarray,
                w: SigmaWeights, redraw: bool = True):
    """UKF prediction.

    Args:
        x: ``(B, n)`` posterior mean; P: ``(B, n, n)`` posterior covariance.
        fx: batched transition, ``(B, S, n) -> (B, S, n)`` (one call for all points).
        Q: ``(B, n, n)`` process noise covariance.
        redraw: re-draw the sigma points from the predicted ``(x, P)`` (filterpy 2.0, Algorithm 2);
            otherwise return the propagated points.

    Returns:
        ``(x_pred (B, n), P_pred (B, n, n), sigmas (B, S, n))`` -- the points to condition on.
    """
    sf = fx(sigma_points(x, P, w))
    xp, Pp = unscented_transform(sf, w, Q)
    if redraw:
        sf = sigma_points(xp, Pp, w)
    return xp, Pp, sf


def ukf_innovation(x: np.ndarray, sigmas: np.ndarray, hx: Callable[[np.ndarray], np.ndarray], R: np.ndarray,
                   w: SigmaWeights):
    """Predicted measurement ``z_hat (B, m)``, innovation covariance ``S (B, m, m)`` and cross covariance ``C (B, n, m)``.

    ``hx`` maps the points ``(B, S, n) -> (B, S, m)`` in one call; ``R (B, m, m)`` is added to ``S``.
    """
    sz = hx(sigmas)
    zp, S = unscented_transform(sz, w, R)
    return zp, S, cross_covariance(sigmas, x, sz, zp, w)


def ukf_condition_on(x: np.ndarray, P: np.ndarray, sigmas: np.ndarray, hx: Callable[[np.ndarray], np.ndarray],
                     z: np.ndarray, R: np.ndarray, observed: np.ndarray, w: SigmaWeights):
    """UKF update on ``z (B, m)`` (missing channels: ``observed`` False).

    Returns ``(x_post (B, n), P_post (B, n, n), nis (B,), S (B, m, m))``; ``S`` is the innovation
    covariance over all channels (before masking).
    """
    zp, S, C = ukf_innovation(x, sigmas, hx, R, w)
    xn, Pn, nis, _ = kalman_condition(x, P, z - zp, S, C, observed)
    return xn, Pn, nis, S


# --------------------------------------------------------------------------- EKF
def ekf_predict(x_next: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray):
    """EKF prediction ``(x_next (B, n), F P F^T + Q (B, n, n))``; ``x_next = f(x)``, ``F = df/dx`` from the caller."""
    return x_next, F @ P @ np.swapaxes(F, -1, -2) + Q


def ekf_condition_on(x: np.ndarray, P: np.ndarray, z: np.ndarray, z_hat: np.ndarray, H: np.ndarray, R: np.ndarray,
                     observed: np.ndarray):
    """EKF update with the Joseph form (filterpy's ``ExtendedKalmanFilter.update``).

    ``x (B, n)``, ``P (B, n, n)``, ``z, z_hat (B, m)``, ``H (B, m, n)`` Jacobian at ``x``,
    ``R (B, m, m)``, ``observed (B, m)``. Returns ``(x_post, P_post, nis (B,), K (B, n, m), S (B, m, m))``.
    """
    Ht = np.swapaxes(H, -1, -2)
    C = P @ Ht
    S = H @ C + R
    y, Sm, Cm = mask_missing(z - z_hat, S, C, observed)
    K, nis = solve_gain(y, Sm, Cm)
    xn = x + (K @ y[..., None])[..., 0]
    return xn, joseph_update(P, K, H, R), nis, K, S


# --------------------------------------------------------------------------- shared estimator plumbing
class GaussianEstimator(Estimator):
    """Belief storage and robustness shared by the dual / joint EKF and UKF estimators.

    Holds ``x (B, nx)``, ``P (B, nx, nx)``, ``phi (B, k)``, ``Pphi (B, k, k)``
    (filter-space parameters). Subclasses implement ``_step``. Log-parameters are
    clipped to ``phi0 +- log(max_param_ratio)`` (a factor 1e4 around the prior by
    default), signed ones to ``phi0 +- max_param_ratio`` prior stds: a guard against absurd data, never active in normal operation (the
    health monitor flags a parameter long before, see :mod:`estimators.core.health`).
    """

    max_param_ratio: ClassVar[float] = 1e4

    def _init_belief(self, x, P, phi, Pphi, rows) -> None:
        lo, hi = self.space.clip_limits(phi, Pphi, self.max_param_ratio)
        if rows.all() or not hasattr(self, "x"):
            self.x, self.P, self.phi, self.Pphi = x.copy(), symmetrize(P), phi.copy(), symmetrize(Pphi)
            self._phi_lo, self._phi_hi = lo, hi
            return
        r1, r2 = rows[:, None], rows[:, None, None]
        self.x = np.where(r1, x, self.x)
        self.P = np.where(r2, symmetrize(P), self.P)
        self.phi = np.where(r1, phi, self.phi)
        self.Pphi = np.where(r2, symmetrize(Pphi), self.Pphi)
        self._phi_lo = np.where(r1, lo, self._phi_lo)
        self._phi_hi = np.where(r1, hi, self._phi_hi)

    def _belief(self):
        return self.x, self.P, self.phi, self.Pphi

    def _set_belief(self, x, P, phi, Pphi, *, where) -> None:
        w = np.asarray(where, dtype=bool)
        self.x = np.where(w[:, None], x, self.x)
        self.P = np.where(w[:, None, None], P, self.P)
        self.phi = np.where(w[:, None], phi, self.phi)
        self.Pphi = np.where(w[:, None, None], Pphi, self.Pphi)

    # -- helpers for subclasses -------------------------------------------------
    def _repair(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Make ``P`` finite-symmetric-PD for a Cholesky; counts repairs; ``broken (B,)`` marks non-finite input."""
        P, broken = sane(P)
        P, repaired = repair_covariance(P)
        self._count_repairs(repaired & ~broken)
        return P, broken

    def _clip_phi(self, phi: np.ndarray) -> np.ndarray:
        return np.clip(phi, self._phi_lo, self._phi_hi)

    def _sigma(self, x, P, w: SigmaWeights):
        """Sigma points, repairing ``P`` first if its Cholesky fails. Returns ``(sigmas, P, broken)``."""
        try:
            return sigma_points(x, P, w), P, np.zeros(self.B, dtype=bool)
        except np.linalg.LinAlgError:
            P, broken = self._repair(P)
            x = np.where(broken[:, None], 0.0, np.nan_to_num(x))
            return sigma_points(x, P, w), P, broken

    def _condition(self, x, P, y, S, C, observed):
        """``kalman_condition`` that survives a non-PD ``S`` (repaired and counted).

        Returns ``(x_post, P_post, nis, K, broken)``."""
        try:
            return kalman_condition(x, P, y, S, C, observed) + (np.zeros(self.B, dtype=bool),)
        except np.linalg.LinAlgError:
            S, broken = self._repair(S)
            y = np.nan_to_num(y)
            C = np.nan_to_num(C)
            try:
                return kalman_condition(x, P, y, S, C, observed) + (broken,)
            except np.linalg.LinAlgError:
                # beyond repair (numbers so large that the repaired S is still singular in float64): those runs
                # take no update and a NaN NIS, so that their step is non-finite (the last finite belief is
                # kept and the run flagged); the others are conditioned as usual
                with np.errstate(all="ignore"):
                    sing = ~(np.linalg.cond(S) < 1.0 / np.finfo(float).eps)
                eye = np.eye(S.shape[-1])
                xp, Pp, nis, K = kalman_condition(x, P, y, np.where(sing[:, None, None], eye, S), C, observed)
                return (np.where(sing[:, None], x, xp), np.where(sing[:, None, None], P, Pp),
                        np.where(sing, np.nan, nis), np.where(sing[:, None, None], 0.0, K), broken | sing)

    def _gated_condition(self, x, P, y, S, C, observed):
        """:meth:`_condition` with the outlier gate: a run whose NIS fails the gate is conditioned on nothing
        (prediction only). Returns ``(x_post, P_post, nis, K, broken, accepted, observed_used)``; ``nis`` is
        that of the measurement, rejected or not."""
        xn, Pn, nis, K, broken = self._condition(x, P, y, S, C, observed)
        dof = observed.sum(axis=1)
        accepted = self._gate(nis, dof)
        if accepted.all():
            return xn, Pn, nis, K, broken, accepted, observed
        used = observed & accepted[:, None]
        xn, Pn, _, K, b2 = self._condition(x, P, y, S, C, used)
        return xn, Pn, nis, K, broken | b2, accepted, used
