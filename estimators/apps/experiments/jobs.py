"""The reproduction's unit of work: one estimator, with one setting, on one recorded data set.

A :class:`Job` is small and picklable, so :mod:`estimators.apps.experiments.reproduce` can hand jobs to a process
pool; :func:`run_job` returns plain arrays (final estimates, downsampled traces, state errors, health), never
the estimator. The settings:

* ``"paper"``: the paper's filter settings as :mod:`estimators.apps.experiments.paper` reads them;
* ``"project"``: the estimator's own defaults, told the sensor noise the simulation recorded
  (:attr:`runs.Simulation.measurement_noise`): the noise flows from the data to the filter, never the other way.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from estimators.analysis import metrics, runs
from estimators.apps.experiments import paper
from estimators.core.health import divergence_reasons


SETTINGS = ("paper", "project")
#: relative initial-guess offsets of the region-of-convergence sweep (all estimated parameters together)
ROC_OFFSETS = (-0.5, -0.3, -0.15, 0.15, 0.3, 0.6, 1.0)
#: runs per offset in the region-of-convergence sweep (the first ones of the data set)
ROC_SEEDS = 5


class Job(NamedTuple):
    data: str          #: the data set's key (see :data:`estimators.apps.experiments.reproduce.DATA`)
    estimator: str
    setting: str       #: "paper" | "project"
    roc: bool = False  #: the region-of-convergence sweep instead of the paper's initial guess


def settings(setting: str, sim: runs.Simulation) -> tuple[dict, dict]:
    """``(estimator kwargs, reset kwargs)`` of ``setting`` for the data ``sim``."""
    if setting == "paper":
        return paper.filter_settings(sim.model)
    if setting == "project":
        return {"measurement_noise": np.asarray(sim.measurement_noise)}, {}
    raise ValueError(f"unknown setting {setting!r}; valid settings are {list(SETTINGS)}")


def downsample(T: int, points: int = 600) -> np.ndarray:
    """Indices of at most ``points`` evenly spread steps of ``T`` (for the figures' traces)."""
    return np.unique(np.linspace(0, T - 1, min(points, T)).round().astype(int))


def run_job(job: Job, sim: runs.Simulation) -> dict:
    """Run one job on the recorded data ``sim``; returns small, picklable arrays (and any warning raised)."""
    start, cpu = time.perf_counter(), time.process_time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = _roc(job, sim) if job.roc else _experiment(job, sim)
    out.update(job=job, wall=time.perf_counter() - start, cpu=time.process_time() - cpu,
               warnings=sorted({f"{w.category.__name__}: {w.message}" for w in caught}))
    return out


def _experiment(job: Job, sim: runs.Simulation) -> dict:
    guess = paper.GUESS[sim.model]
    est_kw, reset_kw = settings(job.setting, sim)
    trace = runs.estimate(sim, job.estimator, init=guess, estimate_names=tuple(guess), reset_kwargs=reset_kw,
                          **est_kw)
    idx = downsample(sim.t.shape[0])
    return {
        "param_names": trace.param_names, "t": sim.t[idx],
        "true": np.array([np.broadcast_to(sim.params[n], (sim.u.shape[1],)) for n in trace.param_names]).T,
        "theta_final": trace.theta[-1], "theta_std_final": trace.theta_std[-1],
        "theta_trace": trace.theta[idx], "theta_std_trace": trace.theta_std[idx],
        "state_mae": metrics.state_mae(trace.x, sim.x), "state_abs_err_trace": np.abs(trace.x - sim.x)[idx],
        "diverged": trace.diverged, "why": divergence_words(trace),
    }


def _roc(job: Job, sim: runs.Simulation) -> dict:
    """Success rate (every parameter within ±2 % at the end) per initial-guess offset, offsets × seeds batched."""
    names = tuple(paper.GUESS[sim.model])
    true = np.array([sim.params[n] for n in names], float)
    sim = select(sim, min(ROC_SEEDS, sim.u.shape[1]))
    G, S = len(ROC_OFFSETS), sim.u.shape[1]
    starts = true[None, :] * (1.0 + np.asarray(ROC_OFFSETS))[:, None]        # (G, k)
    est_kw, reset_kw = settings(job.setting, sim)
    trace = runs.estimate(tile(sim, G), job.estimator, init=None, estimate_names=names,
                          reset_kwargs={**reset_kw, "theta0": np.repeat(starts, S, axis=0)}, **est_kw)
    final = trace.theta[-1].reshape(G, S, -1)
    return {"offsets": ROC_OFFSETS, "success": metrics.region_of_convergence(ROC_OFFSETS, final, true),
            "runs": S, "diverged": trace.diverged.reshape(G, S)}


def divergence_words(trace: runs.Trace) -> tuple[str, ...]:
    """Per run, why the estimator flagged it as diverged (``""`` for a healthy run), from its health."""
    code = getattr(trace.final.health, "divergence", np.zeros(len(trace.diverged), int))
    return tuple(", ".join(divergence_reasons(int(c))) for c in code)


def select(sim: runs.Simulation, n: int) -> runs.Simulation:
    """The first ``n`` runs of ``sim``."""
    return _rows(sim, np.arange(n))


def tile(sim: runs.Simulation, G: int) -> runs.Simulation:
    """The same recorded runs repeated ``G`` times along the batch axis."""
    return _rows(sim, np.tile(np.arange(sim.u.shape[1]), G))


def _rows(sim: runs.Simulation, idx: np.ndarray) -> runs.Simulation:
    B = sim.u.shape[1]

    def per_run(a, axis=0):
        if a is None or np.ndim(a) <= axis or np.shape(a)[axis] != B:
            return a
        return np.take(a, idx, axis=axis)

    return replace(sim, u=sim.u[:, idx], z=sim.z[:, idx], x=sim.x[:, idx], x0=sim.x0[idx], z0=per_run(sim.z0),
                   seeds=tuple(sim.seeds[i] for i in idx), terminated=sim.terminated[idx],
                   reason=tuple(sim.reason[i] for i in idx) if sim.reason else (),
                   params={n: per_run(v) for n, v in sim.params.items()},
                   measurement_noise=per_run(sim.measurement_noise) if np.ndim(sim.measurement_noise) == 2
                   else sim.measurement_noise,
                   process_noise=per_run(sim.process_noise) if np.ndim(sim.process_noise) == 2 else sim.process_noise,
                   clipped=None if sim.clipped is None else sim.clipped[:, idx],
                   steps=per_run(sim.steps))
