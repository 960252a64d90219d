"""One estimation run (or a batch of seeds run together): simulate, estimate, score.

:func:`simulate` (and :class:`Simulation`, :func:`select_runs`, :func:`plant_known`) live in
:mod:`vehicle_env.simulation` and are the first step of the pipeline, named here too; :func:`estimate`
feeds an estimator the applied inputs and the observations of a :class:`Simulation` step by step (B
seeds in lockstep) and records its traces (:class:`Trace`); :func:`summarize` scores a run with :mod:`estimators.analysis.metrics` (the object
``vehicle-estimation run --json`` prints); :func:`crlb_std` is the Cramér-Rao bound of its drive.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace
from typing import Any, Mapping, Sequence

import numpy as np

from vehicle_env.models import make_model
from vehicle_env.params import DEFAULT_PARAMS, EXTRA_DEFAULTS
from vehicle_env.simulation import Simulation, plant_known, select_runs, simulate  # step one of the pipeline

from ..core.base import DEFAULT_ESTIMATE
from ..core.registry import make
from ..core.innovations import innovation_fields
from . import metrics
from .latency import latency_grid, latency_steps as to_steps, shift_inputs
from .fisher.model import crlb_for_simulation, crlb_from_info

__all__ = ["Simulation", "simulate", "select_runs", "plant_known", "Trace", "estimate", "latency_profile", "summarize",
           "crlb_std"]

#: steps x runs per call of ``Estimator.filter`` in :func:`estimate`
_FILTER_CHUNK = 16384


@dataclass(frozen=True)
class Trace:
    """Estimator traces over time: means and standard deviations, ``(T, B, ...)``."""

    estimator: str
    param_names: tuple
    x: np.ndarray            #: (T, B, nx) state means
    x_std: np.ndarray        #: (T, B, nx)
    theta: np.ndarray        #: (T, B, k)
    theta_std: np.ndarray    #: (T, B, k)
    nis: np.ndarray          #: (T, B)
    nees: np.ndarray         #: (T, B) against the true state
    diverged: np.ndarray     #: (B,)
    switch_off_time: np.ndarray  #: (B,)
    repairs: np.ndarray      #: (B,)
    wall_time_s: float
    final: Any = field(default=None, repr=False)   #: the last Estimate
    inconsistent_steps: np.ndarray | None = None   #: (B,) steps the health monitor flagged inconsistent
    dof: np.ndarray | None = None  #: (T, B) measurement channels used at each step (0: none observed / rejected)
    prior: Any = None        #: the prior the estimator started from (:attr:`Estimator.prior_used`, a ``Prior``)
    backend: str | None = None  #: the backend that ran (``"numpy"`` for a full-layout model whatever was asked)


def estimate(sim: Simulation, estimator: str = "dukf", init: Mapping | None = None,
             estimate_names: Sequence[str] | None = None, known: Mapping | None = None,
             x0=None, reset_kwargs: Mapping | None = None, seed: int = 0, latency_steps: int = 0,
             **est_kwargs) -> Trace:
    """Run ``estimator`` over the recorded data of ``sim``, all runs in lockstep.

    ``seed`` seeds the runs' random streams (particle filters), so a run is reproducible: an int ``s`` (run
    ``i`` uses ``s + i``) or a sequence of ``B`` seeds (run ``b`` uses ``seed[b]``). Per-run settings take the
    estimator API's per-run forms: ``init`` (the prior mean) ``{name: (B,) array}``, ``reset_kwargs``
    (e.g. ``theta_std0``), ``known`` ``{name: (B,) array}`` (default: the simulated truth) and ``est_kwargs``
    (e.g. ``measurement_noise`` ``(B, nz)``, the noise the estimator is told).
    ``known``: what the estimator is told (default :func:`plant_known`, the truth); the estimated names are
    dropped from it. With input noise the estimator gets ``sim.u_measured``. ``latency_steps``: a known delay of the
    logged inputs (steps; one for all runs or ``(B,)`` one per run), realigned
    (:func:`estimators.analysis.latency.shift_inputs`) before the estimator gets them.
    """
    T, B = sim.u.shape[:2]
    names = tuple(DEFAULT_ESTIMATE[sim.model] if estimate_names is None else estimate_names)
    if known is None:     # the truth, as far as the estimator's model has the parameter (mu, offsets: full layout)
        names_m = make_model(sim.model, tyre=est_kwargs.get("tyre") or "linear",
                             layout=est_kwargs.get("layout")).param_names
        known = {n: v for n, v in {**plant_known(sim), **sim.extra_params}.items() if n in names_m}
    else:
        known = dict(known)
    est = make(estimator, model=sim.model, sensor=sim.sensor, dt=sim.dt, estimate=names,
                          known={k_: v for k_, v in known.items() if k_ not in names}, batch_size=B, **est_kwargs)
    # initial state belief (never the hidden truth): the first observation where the sensor measures the
    # state directly (P0 = its noise), else the nominal initial state of the profile with the default P0
    rk = dict(reset_kwargs or {})
    rk.setdefault("theta0", init)
    rk.setdefault("seed", seed)
    if x0 is None and est.model.measurement_names == est.model.state_names and sim.z0 is not None:
        x0 = sim.z0
        rk.setdefault("x_std0", np.sqrt(np.diagonal(est.R, axis1=1, axis2=2)))
    elif x0 is None:
        x0 = sim.x_nominal
    est.reset(x0=x0, **rk)
    names = est.param_names          # the requested ones, then any known with an uncertainty
    k = len(names)
    nx = sim.x.shape[2]
    xs, xsd = np.empty((T, B, nx)), np.empty((T, B, nx))
    th, thsd = np.empty((T, B, k)), np.empty((T, B, k))
    nis, nees = np.empty((T, B)), np.empty((T, B))
    dof = np.empty((T, B), dtype=np.int64)
    start = time.perf_counter()
    incons = np.zeros(B, dtype=np.int64)
    u_in = sim.u if sim.u_measured is None else sim.u_measured     # what the car measured
    if np.any(np.asarray(latency_steps) != 0):      # one delay, or one per run
        lat = np.asarray(latency_steps)
        u_in = shift_inputs(u_in, int(lat) if lat.ndim == 0 else lat)
    # the recorded sequence through est.filter (the same as T calls of est.step; a compiled estimator runs each
    # chunk in one kernel call), in chunks of steps that bound the memory of the per-step covariances
    chunk = max(1, _FILTER_CHUNK // B)
    for i0 in range(0, T, chunk):
        i1 = min(T, i0 + chunk)
        seq = est.filter(u_in[i0:i1], sim.z[i0:i1])
        h = seq.health
        incons += h.inconsistent.sum(axis=0)
        xs[i0:i1], xsd[i0:i1] = seq.x, np.sqrt(np.diagonal(seq.P, axis1=2, axis2=3))
        th[i0:i1], thsd[i0:i1] = seq.theta, np.sqrt(np.diagonal(seq.theta_cov, axis1=2, axis2=3))
        nis[i0:i1], dof[i0:i1] = h.nis, h.dof
        nees[i0:i1] = metrics.nees(seq.x, seq.P, sim.x[i0:i1])
    e = est.estimate
    wall = time.perf_counter() - start
    return Trace(estimator, names, xs, xsd, th, thsd, nis, nees, e.health.diverged.copy(),
                 e.health.switch_off_time.copy(), e.health.repairs.copy(), wall, e, incons, dof, est.prior_used,
                 est.backend)


def latency_profile(sim: Simulation, estimator: str = "dukf", init: Mapping | None = None,
                    estimate_names: Sequence[str] | None = None, known: Mapping | None = None,
                    reset_kwargs: Mapping | None = None, seed: int = 0, delays=None, window: float | None = None,
                    **est_kwargs):
    """``--latency auto``'s machinery per run of a simulation: the marginal log-likelihood of every run at every
    delay of ``delays`` (s; default the 0-200 ms grid in steps of ``dt``,
    :func:`estimators.analysis.latency.latency_grid`) as ONE batch of ``G x B`` filters, each run's logged inputs
    shifted by each delay, started as :func:`estimate` starts them (the same ``init``, ``known``, ``reset_kwargs``
    and per-run ``est_kwargs``); over the first ``window`` seconds of the drive (default: all of it).

    Returns ``(delays (G,) s, log_likelihood (G, B), rejected (G, B))``: the delay a run's data prefer is
    ``delays[argmax over G]`` (:class:`estimators.analysis.latency.LatencyProfile` for one run)."""
    T, B = sim.u.shape[:2]
    delays = latency_grid(sim.dt) if delays is None else np.asarray(delays, dtype=float)
    steps = np.array([to_steps(float(d), sim.dt) for d in delays])
    G = steps.size
    sub = select_runs(sim, np.tile(np.arange(B), G))                  # row g B + b: run b at delay g
    n = T if window is None else max(1, min(T, int(round(window / sim.dt))))
    if n < T:
        cut = {f: getattr(sub, f)[:n] for f in ("t", "u", "z", "x", "clipped", "u_measured")
               if getattr(sub, f) is not None}
        sub = replace(sub, **cut, steps=None if sub.steps is None else np.minimum(sub.steps, n))

    def tile(v):         # a per-run array (B, ...) repeated for each delay; the rest (lists, scalars) shared
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == B:
            return np.concatenate([v] * G, axis=0)
        return v

    init_t = None if init is None else {k: tile(v) for k, v in init.items()}
    known_t = None if known is None else {k: tile(v) for k, v in known.items()}
    kw = {k: tile(v) for k, v in est_kwargs.items()}
    tr = estimate(sub, estimator, init=init_t, estimate_names=estimate_names, known=known_t,
                  reset_kwargs=reset_kwargs, seed=seed, latency_steps=np.repeat(steps, B), **kw)
    h = tr.final.health
    return (delays, np.asarray(h.log_likelihood, float).reshape(G, B),
            np.asarray(h.rejected).reshape(G, B))


def summarize(sim: Simulation, trace: Trace, init: Mapping | None = None, tol: float = metrics.CONVERGENCE_TOL,
              run: int = 0) -> dict:
    """The JSON-able summary of run ``run`` of a batch (the ``vehicle-estimation run --json`` object).

    A run that ended early (``sim.terminated``) is scored on the steps it lasted: its final estimate is the
    one after its last valid observation, and the state errors and convergence time cover those steps only.
    ``initial``: the prior the estimator used (``trace.prior``); ``init`` (else the default vehicle) only for a
    trace that does not carry it.
    """
    names = trace.param_names
    B = sim.u.shape[1]
    n = int(sim.valid_steps()[run])
    last = max(n, 1) - 1                      # a run that ended at its first step keeps the first estimate
    every = {**EXTRA_DEFAULTS, **sim.all_params}     # a plant without the full layout: no offsets (0)
    true = {n_: float(np.broadcast_to(every[n_], (B,))[run]) for n_ in names}
    if trace.prior is not None:
        initial = trace.prior.means(run)
    else:
        initial = {n_: float((init or {}).get(n_, getattr(DEFAULT_PARAMS, n_))) for n_ in names}
    final = {n_: float(trace.theta[last, run, i]) for i, n_ in enumerate(names)}
    final_std = {n_: float(trace.theta_std[last, run, i]) for i, n_ in enumerate(names)}
    err = {n_: float(metrics.error_pct(final[n_], true[n_])) for n_ in names}
    conv = {}
    for i, n_ in enumerate(names):
        ct = float(metrics.convergence_time(sim.t[:last + 1], trace.theta[:last + 1, run, i], true[n_], tol))
        conv[n_] = None if np.isnan(ct) else round(ct, 6)
    rmse = metrics.state_rmse(trace.x[:last + 1, run], sim.x[:last + 1, run])
    clipped = np.zeros((0, sim.u.shape[2]), bool) if sim.clipped is None else sim.clipped[:n, run]
    inputs = _input_names(sim.model)
    return {
        "steps": n, "duration_s": round(n * sim.dt, 9),
        "true": true, "initial": initial, "final": final, "final_std": final_std, "error_pct": err,
        "convergence_time_s": conv,
        "state_rmse": {s: float(v) for s, v in zip(_state_names(sim.model), rmse)},
        "diverged": bool(trace.diverged[run]),
        "terminated_early": bool(sim.terminated[run]),
        "termination_reason": (sim.reason[run] or "terminated") if sim.terminated[run] else None,
        "clipped_steps": int(clipped.any(axis=-1).sum()),
        "clipped_channels": {inputs[j]: int(c) for j, c in enumerate(clipped.sum(axis=0)) if c},
        **({} if trace.final is None else innovation_fields(trace.final.health, run)),
    }


def _input_names(model: str) -> tuple:
    return make_model(model).input_names


def _state_names(model: str) -> tuple:
    return make_model(model).state_names


def crlb_std(sim: Simulation, names: Sequence[str], priors: Mapping[str, float] | None = None, run: int = 0,
             measurement_noise=None, process_noise=None, model=None) -> dict:
    """Cramér-Rao bound on the std of each of ``names`` for run ``run`` of ``sim`` (by name, in the
    parameter's units; ``None`` where unidentifiable), from :func:`estimators.analysis.fisher.model.crlb_for_simulation`
    with the process noise (the noise the env used, ``sim.measurement_noise`` / ``sim.process_noise``,
    unless given), its mean part only
    (``covariance_terms=False``: on the default drives the covariance terms move the bound by 1e-6
    relative, and they cost several times the time).

    ``priors``: ``{name: std}`` of parameters known with an uncertainty (``known={n: (mean, std)}``): their
    prior information ``1 / std^2`` is added (the Bayesian bound), so that a parameter the data do not
    inform is bounded by its prior instead of being unidentifiable. The bound is that of the estimators'
    model at the true parameters; on a plant that differs (Magic-Formula tyres, input noise) it is the
    bound the data would allow if the model were right. ``model``: the estimator's model (default the classic
    layout of ``sim``'s; a full-layout one, e.g. Magic-Formula tyres with ``mu`` and the offsets: its bound, in
    the parameters' units, absolute for the offsets as the estimators report them).
    """
    names = tuple(names)
    one = dataclasses.replace(sim, u=sim.u[:, run:run + 1], z=sim.z[:, run:run + 1], x=sim.x[:, run:run + 1],
                              x0=sim.x0[run:run + 1], terminated=sim.terminated[run:run + 1],
                              params={n: np.broadcast_to(v, (sim.u.shape[1],))[run] if np.ndim(v) else v
                                      for n, v in sim.params.items()},
                              steps=None if sim.steps is None else sim.steps[run:run + 1])

    def row(v):
        return None if v is None else (np.asarray(v)[run] if np.ndim(v) == 2 else v)

    if measurement_noise is None:
        measurement_noise = row(sim.measurement_noise)        # what the env used (None: the defaults)
    if process_noise is None:
        process_noise = row(sim.process_noise)
    res = crlb_for_simulation(one, names, process_noise=True, measurement_noise=measurement_noise,
                              process_noise_std=process_noise, covariance_terms=False, model=model)
    info = np.array(res.info)
    for n, sd in (priors or {}).items():
        if n in names:
            i = names.index(n)
            info[:, i, i] += 1.0 / float(np.asarray(sd).reshape(-1)[run if np.ndim(sd) else 0]) ** 2
    cov, ident = crlb_from_info(info)
    std = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))[0]
    return {n: (float(std[i]) if ident[0, i] and np.isfinite(std[i]) else None) for i, n in enumerate(names)}
