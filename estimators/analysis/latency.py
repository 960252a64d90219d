"""Input latency of a log: shift the inputs by a known delay, or estimate the delay by the marginal likelihood.

The delay is the plant's ``input_delay`` (:mod:`vehicle_env.envs.config`): the vehicle at row ``k`` moved under
the input logged at row ``k - d`` (actuators and the logger's time stamps disagree by ``d`` steps).
:func:`shift_inputs` undoes a known delay of ``d`` steps: row ``k`` is given the input logged at ``k - d``; the
first ``d`` rows, which have no earlier input, get the first logged input (kept, not dropped: a log that starts
at a steady state loses nothing). :func:`latency_profile` runs the estimator for every delay of a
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

__all__ = ["shift_inputs", "latency_steps", "latency_profile", "LatencyProfile", "MAX_AUTO_LATENCY"]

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


def shift_inputs(u: np.ndarray, steps: int) -> np.ndarray:
    """``u (T, ...)`` realigned for a delay of ``steps`` rows: row ``k`` gets the input logged at row ``k - steps``
    (the first ``steps`` rows the first input)."""
    u = np.asarray(u, dtype=float)
    if steps <= 0:
        return u.copy()
    return np.concatenate([np.repeat(u[:1], steps, axis=0), u[:-steps]], axis=0)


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


def latency_profile(data, estimator: str = "dukf", init=None, known=None, estimate=None, theta_std0=None,
                    delays=None, seed: int = 0, initial_state=None, **est_kwargs) -> LatencyProfile:
    """The log-likelihood of the log ``data`` (:class:`estimators.analysis.logs.LogData`) at every delay of
    ``delays`` (s; default 0 to :data:`MAX_AUTO_LATENCY` in steps of ``dt``): one batch of ``len(delays)`` filters,
    each on the inputs shifted by its delay. ``initial_state(model, z0, R) -> (x0, x_std0)``: the filters' start
    from the log's first measurement (:func:`estimators.analysis.logs.estimate_log` passes its own, so the profile
    starts as its estimate; ``None``: the estimator's default start)."""
    import estimators

    if delays is None:
        delays = np.arange(int(round(MAX_AUTO_LATENCY / data.dt)) + 1) * data.dt
    delays = np.asarray(delays, dtype=float)
    steps = [latency_steps(float(d), data.dt) for d in delays]
    G = len(steps)
    est = estimators.make(estimator, model=data.model, sensor=data.sensor, dt=data.dt, estimate=estimate,
                          known=known, batch_size=G, **est_kwargs)
    x0, sd0 = (None, None) if initial_state is None else initial_state(est.model, data.z[0], est.R[0])
    est.reset(x0=x0, x_std0=sd0, theta0=init, theta_std0=theta_std0, seed=seed)
    u = np.stack([shift_inputs(data.u, s)[:-1] for s in steps], axis=1)          # (T - 1, G, nu)
    z = np.ascontiguousarray(np.broadcast_to(data.z[1:, None, :], (data.z.shape[0] - 1, G, data.z.shape[1])))
    seq = est.filter(u, z)
    h = seq.at(seq.t.shape[0] - 1).health
    return LatencyProfile(delays, np.asarray(h.log_likelihood, float), np.asarray(h.rejected))
