"""Input latency of a log: shift the inputs by a known delay, or estimate the delay by the marginal likelihood.

The delay is the plant's ``input_delay`` (:mod:`vehicle_env.envs.config`): the vehicle at row ``k`` moved under
the input logged at row ``k - d`` (actuators and the logger's time stamps disagree by ``d`` steps).
:func:`shift_inputs` undoes a known delay of ``d`` steps: row ``k`` is given the input logged at ``k - d``; the
first ``d`` rows, which have no earlier input, get the first logged input (kept, not dropped: a log that starts
at a steady state loses nothing). :func:`estimators.analysis.logs.latency_profile` runs the estimator for every delay of a
grid (0-200 ms in steps of the log's ``dt`` by default) as ONE batch of filters on the shifted inputs and
compares their marginal log-likelihoods (:attr:`Estimate.log_likelihood
<estimators.core.types.Estimate.log_likelihood>`): the delay the data prefer is the argmax, and the delays with
``2 (LL_max - LL) <= chi2_1(0.95) = 3.84`` form the profile-likelihood interval (on the grid). A delay whose
filter rejected measurements the others used (``rejected``) is not comparable: the output says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.chi2 import chi2_ppf

__all__ = ["shift_inputs", "latency_steps", "latency_grid", "LatencyProfile", "MAX_AUTO_LATENCY"]

#: the largest delay of the ``--latency auto`` grid (s)
MAX_AUTO_LATENCY = 0.2
PROFILE_LEVEL = 0.95


def latency_steps(latency: float, dt: float) -> int:
    """``latency`` seconds as a whole number of steps of ``dt`` (ValueError naming it otherwise)."""
    if not (np.isfinite(latency) and latency >= 0):
        raise ValueError(f"latency must be a number of seconds >= 0, got {latency!r}")
    d = latency / dt
    if abs(d - round(d)) > 1e-6:
        raise ValueError(f"latency {latency!r} s is not a multiple of the log's step dt = {dt:g} s")
    return int(round(d))


def shift_inputs(u: np.ndarray, steps) -> np.ndarray:
    """``u (T, ...)`` realigned for a delay of ``steps`` rows: row ``k`` gets the input logged at row ``k - steps``
    (the first ``steps`` rows the first input). ``steps`` may also be one delay per run, ``(B,)`` for
    ``u (T, B, ...)``."""
    u = np.asarray(u, dtype=float)
    if np.ndim(steps):             # a delay per run: row k of run b is row max(k - steps[b], 0)
        lat = np.asarray(steps, dtype=int)
        if u.ndim < 2 or lat.shape != (u.shape[1],):
            raise ValueError(f"latency_steps: one per run ({u.shape[1] if u.ndim > 1 else 1}) or one for all, "
                             f"got shape {lat.shape}")
        rows = np.maximum(np.arange(u.shape[0])[:, None] - lat[None, :], 0)
        return u[rows, np.arange(lat.size)[None, :]]
    if steps <= 0:
        return u.copy()
    return np.concatenate([np.repeat(u[:1], steps, axis=0), u[:-steps]], axis=0)


def latency_grid(dt: float, max_latency: float = MAX_AUTO_LATENCY) -> np.ndarray:
    """The delays of ``--latency auto``: 0 to ``max_latency`` in steps of ``dt`` (s)."""
    return np.arange(int(round(max_latency / dt)) + 1) * dt


@dataclass(frozen=True)
class LatencyProfile:
    """The marginal log-likelihood of the log at every delay of the grid."""

    delays: np.ndarray          #: (G,) s
    log_likelihood: np.ndarray  #: (G,)
    rejected: np.ndarray        #: (G,) measurements the gate rejected at each delay

    @property
    def best(self) -> float:
        return float(self.delays[int(np.nanargmax(self.log_likelihood))])

    @property
    def interval(self) -> tuple[float, float]:
        """The grid's delays with ``2 (LL_max - LL) <= chi2_1(0.95)``: ``(lowest, highest)``."""
        ll = self.log_likelihood
        inside = 2.0 * (np.nanmax(ll) - ll) <= chi2_ppf(PROFILE_LEVEL, 1)
        return float(self.delays[inside].min()), float(self.delays[inside].max())

    @property
    def comparable(self) -> bool:
        """Every delay's filter rejected the same number of measurements (their likelihoods cover the same data)."""
        return bool(np.all(self.rejected == self.rejected[0]))

    def summary(self) -> dict:
        lo, hi = self.interval
        return {"latency_s": self.best, "latency_interval_s": [lo, hi], "latency_comparable": self.comparable,
                "latency_grid_s": [float(d) for d in self.delays],
                "latency_log_likelihood": [float(v) for v in self.log_likelihood]}
