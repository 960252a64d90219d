"""What the innovations of a filter say beyond the NIS: the marginal log-likelihood and their whiteness.

Every built-in filter reports, per step, its innovation ``y = z - z_hat (B, nz)`` and the covariance ``S
(B, nz, nz)`` that its NIS is computed against (:class:`Innovation`; for the dual filters with the
state-parameter cross covariance the joint predictive covariance ``S_x + H_p Pphi^- H_p^T``, for the
particle filter the particle mixture's). From them, on the channels the filter used (observed and not
rejected by the outlier gate):

* the **whitened innovation** ``e = L^-1 y`` with ``L`` the lower Cholesky factor of ``S`` (restricted to the
  used channels; the channels not used are 0): for a filter whose model is the plant, ``e`` is white
  standard normal (component ``i`` is the innovation of channel ``i`` given channels ``< i``, in units of
  its std), independent across channels and steps;
* the **log-likelihood increment** ``log N(y; 0, S) = -(e'e + log det S + dof log 2 pi) / 2``; the cumulative
  sum is the marginal log-likelihood ``log p(z_1..z_t)`` of the data under the filter's model (exact for a
  linear-Gaussian model, the filter's Gaussian approximation otherwise; the particle filter reports its own
  estimate, ``log sum_i w_i N(y_i; 0, S)``). A missing channel contributes nothing (the likelihood is that of
  the observed channels); a measurement the gate rejected contributes nothing either (the filter did not
  condition on it: compare the likelihoods of two models only where neither rejected anything, see
  ``Health.rejected``);
* the **Ljung-Box statistic** of each channel's whitened innovations over the health window (``n = W``
  steps, ``h`` lags, zero mean: a constant offset in a channel is a correlation too)::

      Q = n (n + 2) sum_{k=1..h} r_k^2 / (n - k),   r_k = sum_t e_t e_{t-k} / sum_t e_t^2

  chi-square with ``h`` dof for white innovations; a channel whose ``Q`` exceeds the ``1 - alpha / nz``
  quantile (Bonferroni over the channels) flags the run as *correlated*: its model is not the plant even where
  the NIS is in its bounds (a linear tyre fit to a saturating one, a delayed input, a sensor offset).

Where ``S`` is not positive definite its eigenvalue repair (:func:`estimators.filters.linalg.repair_covariance`'s
rule) is used for these terms.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Innovation", "LOG_2PI", "EMPTY_ENERGY", "whitened", "ljung_box", "chronological", "step_terms",
           "innovation_fields"]

LOG_2PI = float(np.log(2.0 * np.pi))
#: a channel whose whitened innovations' mean square over the window is below this carries no evidence (``Q = 0``):
#: nothing observed, or only the rounding residue of the health monitor's running lag sums once the observations
#: stopped (a run that ended early: the residue's ratios made ``Q`` of a window of zeros 1e2-1e6)
EMPTY_ENERGY = 1e-6


class Innovation(NamedTuple):
    """One step's innovation of ``B`` filters, returned by a filter's ``_step`` beside its NIS."""

    y: np.ndarray               #: (B, nz) innovation z - z_hat (missing channels: anything finite)
    S: np.ndarray               #: (B, nz, nz) the covariance the NIS is computed against
    log_likelihood: np.ndarray | None = None  #: (B,) the filter's own increment (particle filter); None: Gaussian
    #: (B,) the measured inputs' own increment (a latent-input filter: the joint likelihood of readings and inputs)
    input_log_likelihood: np.ndarray | None = None


def _masked(y: np.ndarray, S: np.ndarray, used: np.ndarray):
    obs = used.astype(float)
    eye = np.eye(y.shape[-1])
    Sm = np.where(used[:, :, None] & used[:, None, :], S, 0.0) + (1.0 - obs)[:, :, None] * eye
    return np.where(used, y, 0.0), Sm


def _cholesky(S: np.ndarray) -> np.ndarray:
    ok = np.isfinite(S).all(axis=(1, 2))
    S = np.where(ok[:, None, None], S, np.eye(S.shape[-1]))
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
    scale = np.maximum(np.abs(w).max(axis=-1, keepdims=True), 1e-300)
    w = np.maximum(w, 1e-12 * scale)
    return np.linalg.cholesky((V * w[..., None, :]) @ np.swapaxes(V, -1, -2))


def whitened(y: np.ndarray, S: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(e (B, nz), log det S (B,))`` on the channels ``used (B, nz)`` (others: ``e = 0``, no determinant)."""
    ym, Sm = _masked(y, S, used)
    L = _cholesky(Sm)
    e = np.linalg.solve(L, ym[..., None])[..., 0]
    logdet = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
    return np.where(used, e, 0.0), logdet


def chronological(buf: np.ndarray, newest: int) -> np.ndarray:
    """A ring buffer ``(B, W, ...)`` whose newest slot is ``newest`` in time order (oldest first)."""
    W = buf.shape[1]
    return buf[:, (newest + 1 + np.arange(W)) % W]


def ljung_box(E: np.ndarray, lags: int) -> np.ndarray:
    """Zero-mean Ljung-Box ``Q (B, nz)`` of the series ``E (B, n, nz)`` (time order) over ``lags`` lags; 0 for a
    channel with no energy (mean square below :data:`EMPTY_ENERGY`: nothing observed)."""
    n = E.shape[1]
    c0 = np.einsum("btc,btc->bc", E, E)
    acc = np.zeros(c0.shape)
    for k in range(1, lags + 1):       # lags (10), not runs or points
        ck = np.einsum("btc,btc->bc", E[:, k:], E[:, :n - k])
        acc = acc + ck * ck / (n - k)
    some = c0 > EMPTY_ENERGY * n
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(some, n * (n + 2.0) * acc / np.where(some, c0 * c0, 1.0), 0.0)


def step_terms(innovation: Innovation | None, observed: np.ndarray, accepted: np.ndarray, nonfinite: np.ndarray,
               nis: np.ndarray):
    """``(white (B, nz), log-likelihood increment (B,))`` of one step for the health monitor from a filter's
    :class:`Innovation` (``None``: ``(None, None)``, not reported). The channels used: ``observed`` of the runs whose
    measurement the gate ``accepted`` and whose step stayed finite."""
    if innovation is None:
        return None, None
    used = observed & (accepted & ~nonfinite)[:, None]
    with np.errstate(all="ignore"):
        e, logdet = whitened(innovation.y, innovation.S, used)
        dof = used.sum(axis=1)
        if innovation.log_likelihood is not None:
            ll = innovation.log_likelihood
        else:
            ll = -0.5 * (np.einsum("bi,bi->b", e, e) + logdet + dof * LOG_2PI)
    run = used.any(axis=1)
    ll = np.where(run, ll, 0.0)
    if innovation.input_log_likelihood is not None:
        ll = ll + np.where(nonfinite, 0.0, innovation.input_log_likelihood)
    return e, ll


def innovation_fields(health, run: int = 0) -> dict:
    """The innovations' verdict of run ``run`` at the end, for every output (``run --json``, ``estimate --json``, the
    sweep's columns): ``log_likelihood`` (cumulative marginal log-likelihood), ``whiteness`` (the largest Ljung-Box
    statistic over the channels in the last window; ``None`` before it is full), ``whiteness_high`` (its bound) and
    ``correlated`` (the whiteness test flags the run: its model is not the plant); see
    :mod:`estimators.core.innovations`."""
    def num(v):
        v = float(v)
        return v if np.isfinite(v) else None

    return {"log_likelihood": num(health.log_likelihood[run]), "whiteness": num(health.whiteness[run]),
            "whiteness_high": float(health.whiteness_high[run]), "correlated": bool(health.correlated[run])}
