"""One estimation run (or a batch of seeds run together): simulate, estimate, score.

:func:`simulate` drives the environment (native vector env: one vehicle per
seed) with a profile and records inputs, observations and the hidden truth;
:func:`estimate` feeds an estimator the applied inputs and the observations
step by step (B seeds in lockstep) and records its traces; :func:`run` does
both and scores the result with :mod:`estimators.metrics`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

import estimators
from estimators import metrics
from estimators.base import DEFAULT_ESTIMATE
from vehicle_env.defaults import INITIAL_STATE
from vehicle_env.defaults import measurement_noise as default_meas
from vehicle_env.defaults import process_noise as default_proc
from vehicle_env.models import DEFAULT_DT, ENV_IDS
from vehicle_env.params import DEFAULT_PARAMS, VehicleParams, explicit_inertia
from vehicle_env.streams import row_seeds



#: steps x runs per call of ``Estimator.filter`` in :func:`estimate`
_FILTER_CHUNK = 16384


@dataclass(frozen=True)
class Simulation:
    """Recorded data of ``B`` runs: ``t (T,)``, ``u (T, B, nu)`` applied inputs,
    ``z (T, B, nz)`` observations, ``x (T, B, nx)`` true states after each step,
    ``x0 (B, nx)`` initial true states, ``params`` true parameters by name; with the env's
    ``input_noise`` on, ``u_measured (T, B, nu)`` the inputs as the car measured them (what
    :func:`estimate` feeds the estimators)."""

    model: str
    sensor: str
    dt: float
    t: np.ndarray
    u: np.ndarray
    z: np.ndarray
    x: np.ndarray
    x0: np.ndarray
    params: dict
    seeds: tuple
    terminated: np.ndarray
    reason: tuple = ()
    z0: np.ndarray | None = None      #: (B, nz) observation returned by reset
    x_nominal: np.ndarray | None = None  #: (nx,) the nominal initial state (the profile's), known to the user
    measurement_noise: np.ndarray | None = None  #: (nz,) or (B, nz) sensor noise std the env used
    process_noise: np.ndarray | None = None      #: (nx,) or (B, nx) process noise std per step the env used
    clipped: np.ndarray | None = None  #: (T, B, nu) bool: the env clipped this input channel at this step
    steps: np.ndarray | None = None    #: (B,) steps each run lasted (T unless it terminated early)

    u_measured: np.ndarray | None = None  #: (T, B, nu) the inputs as measured (input noise); None: = u

    def valid_steps(self) -> np.ndarray:
        """``(B,)`` number of recorded steps of each run before it ended (``T`` for a run that did not end)."""
        T, B = self.u.shape[:2]
        return np.full(B, T) if self.steps is None else np.asarray(self.steps)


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


def select_runs(sim: Simulation, rows) -> Simulation:
    """The runs ``rows`` (indices, repeats allowed) of ``sim`` as a new :class:`Simulation` (arrays copied)."""
    idx = np.asarray(rows, dtype=np.int64).reshape(-1)
    B = sim.u.shape[1]

    def per_run(v):
        return v[idx] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == B else v

    def rows2d(v):     # (n,) shared or (B, n) per run
        return v[idx] if isinstance(v, np.ndarray) and v.ndim == 2 else v

    return replace(sim, u=sim.u[:, idx], z=sim.z[:, idx], x=sim.x[:, idx], x0=sim.x0[idx],
                   params={n: per_run(v) for n, v in sim.params.items()}, seeds=tuple(sim.seeds[i] for i in idx),
                   terminated=sim.terminated[idx], reason=tuple(sim.reason[i] for i in idx) if sim.reason else (),
                   z0=None if sim.z0 is None else sim.z0[idx], x_nominal=rows2d(sim.x_nominal),
                   measurement_noise=rows2d(sim.measurement_noise), process_noise=rows2d(sim.process_noise),
                   clipped=None if sim.clipped is None else sim.clipped[:, idx],
                   steps=None if sim.steps is None else sim.steps[idx],
                   u_measured=None if sim.u_measured is None else sim.u_measured[:, idx])


def _profile(profile, model: str, params: VehicleParams, duration: float | None, seed: int):
    from vehicle_env.profiles import make_profile

    if callable(profile) and not isinstance(profile, str):
        return profile
    return make_profile(profile, model, params=params, duration=duration, seed=seed)


def simulate(model: str, profile="sine-steer", true: Mapping | VehicleParams | None = None,
             seeds: int | Sequence[int] = 1, seed: int = 0, sensor: str = "full-state",
             duration: float | None = None, measurement_noise_scale=None, process_noise_scale=None,
             **env_kwargs) -> Simulation:
    """Drive ``B`` vehicles with ``profile`` in one native vector env and record everything.

    Runs:
        ``seeds`` is the number of runs ``B`` (the env is then reset with ``seed``: run ``i`` draws from the
        stream seeded ``seed + i``) or a sequence of ``B`` seeds (run ``b`` uses ``seeds[b]``); either way run
        ``b`` equals ``simulate(..., seeds=1, seed=<its seed>)`` whatever the batch it is part of.
    Per-run settings (one vehicle, one noise level per run):
        ``true``: a ``VehicleParams`` or a mapping whose values are scalars or ``(B,)`` arrays (missing names
        take the default vehicle). ``measurement_noise_scale`` / ``process_noise_scale``: scalar or ``(B,)``,
        multiply the plant's sensor / process noise (the env's default, or ``measurement_noise`` /
        ``process_noise`` given in ``env_kwargs``) per run.
    Profile:
        a name (built with :func:`vehicle_env.profiles.make_profile` for each run's vehicle, with the run's
        seed when ``seeds`` is a sequence and with ``seed`` otherwise; identical builds are made once), a
        profile (callable ``profile(t)``) shared by all runs, or a sequence of ``B`` profiles.
        ``duration`` defaults to the profile's (per-run profiles must then agree).
    ``env_kwargs`` go to the environment (``param_ranges``, noise levels, ``tyre``, ``input_noise``, ...).
    """
    if model not in ENV_IDS:
        raise ValueError(f"unknown model {model!r}; valid models are {list(ENV_IDS)}")
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        B = int(seeds)
        if B < 1:
            raise ValueError(f"need at least one run, got seeds={seeds!r}")
        run_seeds = row_seeds(int(seed), B, "seed")
        profile_seeds = [int(seed)] * B
        reset_seed = int(seed)
    else:
        seeds = list(seeds)
        if not seeds:
            raise ValueError(f"need at least one run, got seeds={seeds!r}")
        B = len(seeds)
        run_seeds = profile_seeds = row_seeds(seeds, B, "seeds")
        reset_seed = run_seeds[0] if B == 1 else run_seeds
    vehicles, true_arg = _true_rows(true, B)
    profs = _run_profiles(profile, model, vehicles, duration, profile_seeds)
    if duration is None:
        durs = {float(getattr(p, "duration")) for p in profs}
        if len(durs) > 1:
            raise ValueError(f"the runs' profiles have different durations {sorted(durs)}; give duration")
        dur = durs.pop()
    else:
        dur = float(duration)
    dt = float(env_kwargs.get("dt") or DEFAULT_DT[model])
    T = int(round(dur / dt))
    t = np.arange(1, T + 1) * dt
    if all(p is profs[0] for p in profs):
        actions = np.asarray(profs[0](t - dt), dtype=float)[:, None, :]       # input held over [t_k, t_k + dt)
    else:
        actions = np.stack([np.asarray(p(t - dt), dtype=float) for p in profs], axis=1)   # (T, B, nu)
    x_init = [np.asarray(p.initial_state, float) for p in profs if getattr(p, "initial_state", None) is not None]
    kwargs = dict(env_kwargs)
    initial_rows = None
    if "initial_state" not in kwargs and len(x_init) == B:
        if all(np.array_equal(x, x_init[0]) for x in x_init):
            kwargs["initial_state"] = x_init[0]
        else:
            initial_rows = np.stack(x_init)
    for key, scale, default in (("measurement_noise", measurement_noise_scale, lambda: default_meas(model, sensor)),
                                ("process_noise", process_noise_scale, lambda: default_proc(model))):
        if scale is not None:
            kwargs[key] = _scaled_noise(kwargs.get(key), scale, default, B, key)
    if initial_rows is not None:
        x_nom = initial_rows
    else:
        x_nom = np.asarray(kwargs.get("initial_state", INITIAL_STATE[model]), dtype=float)
    z0, x0, info, record, env_noise = _run_vector_env(model, B, true_arg, sensor, reset_seed, T, initial_rows,
                                                      kwargs)
    true_params = {n: np.asarray(v, float) for n, v in info["params"].items()}
    nu = actions.shape[-1]
    u = np.empty((T, B, nu))
    um = np.empty((T, B, nu))
    z = np.empty((T, B, z0.shape[1]))
    x = np.empty((T, B, x0.shape[1]))
    clipped = np.zeros((T, B, nu), dtype=bool)
    steps = np.full(B, T)
    terminated = np.zeros(B, dtype=bool)
    reasons = [""] * B
    noise = {key: _one_or_per_run(v) for key, v in env_noise.items() if key != "input_noise"}   # what the env used
    for k in range(T):
        ob, term, info = record(np.broadcast_to(actions[k], (B, nu)))
        u[k], z[k], x[k] = info["applied_action"], ob, info["state"]
        um[k] = info.get("measured_action", u[k])
        clipped[k] = info["action_clipped_channels"]
        new = np.asarray(term, bool) & ~terminated
        ended = terminated | new
        if ended.any():  # a run is over at the step that ended it: keep its last valid state, observe nothing
            last = x[k - 1, terminated] if k else x0[terminated]
            u[k, terminated], x[k, terminated] = u[k - 1, terminated], last
            um[k, terminated] = um[k - 1, terminated]
            z[k, ended], clipped[k, terminated] = np.nan, False
        for b in np.flatnonzero(new):
            reasons[b] = str(np.asarray(info.get("termination_reason", ["terminated"] * B))[b])
            steps[b] = k
        terminated |= new
    noisy_inputs = bool(np.any(env_noise.pop("input_noise") > 0))
    record(None)
    pdict = {n: (float(v[0]) if np.all(v == v[0]) else v) for n, v in true_params.items()}
    return Simulation(model, sensor, dt, t, u, z, x, x0, pdict, tuple(run_seeds), terminated, tuple(reasons),
                      np.asarray(z0, float), x_nom, noise["measurement_noise"], noise["process_noise"], clipped,
                      steps, um if noisy_inputs else None)


def _one_or_per_run(rows) -> np.ndarray:
    """``(B, n)`` per-run values as ``(n,)`` when every run has the same, else ``(B, n)``."""
    a = np.array(rows, dtype=float)
    return a[0].copy() if np.all(a == a[0]) else a


def _true_rows(true, B: int) -> tuple[list, Any]:
    """Per-run :class:`VehicleParams` (``B`` of them, validated) and the ``params`` argument for the env
    (a ``VehicleParams`` when all runs share the vehicle, else a mapping of scalars and ``(B,)`` arrays)."""
    if true is None or isinstance(true, VehicleParams):
        p = VehicleParams.from_any(true)
        return [p] * B, p
    if not isinstance(true, Mapping):
        raise ValueError(f"true must be a VehicleParams, a mapping or None, got {type(true).__name__}")
    cols = {}
    for name, v in true.items():
        arr = np.asarray(v, dtype=float) if v is not None else None
        if arr is not None and arr.ndim == 1 and arr.shape[0] == B:
            cols[name] = arr
        elif arr is None or arr.ndim == 0:
            cols[name] = None if arr is None else float(arr)
        else:
            raise ValueError(f"true[{name!r}] must be a scalar or one value per run ({B},), got shape {arr.shape}")
    if all(not isinstance(v, np.ndarray) for v in cols.values()):
        p = VehicleParams.from_any(cols)
        return [p] * B, p
    rows = []
    for b in range(B):
        try:
            rows.append(VehicleParams.from_any({n: (v[b] if isinstance(v, np.ndarray) else v)
                                                for n, v in cols.items()}))
        except ValueError as exc:
            raise ValueError(f"true, run {b}: {exc}") from None
    if len(set(rows)) == 1:
        return rows, rows[0]
    arg = {n: v for n, v in cols.items() if v is not None}
    return rows, arg


def _run_profiles(profile, model: str, vehicles: list, duration, profile_seeds: list) -> list:
    """One profile per run (the same object where the runs share it)."""
    B = len(vehicles)
    if isinstance(profile, (str, Path)):
        built: dict = {}
        out = []
        for b in range(B):
            key = (vehicles[b], profile_seeds[b])
            if key not in built:
                built[key] = _profile(str(profile), model, vehicles[b], duration, profile_seeds[b])
            out.append(built[key])
        return out
    if callable(profile):
        return [profile] * B
    profs = list(profile)
    if len(profs) != B or not all(callable(p) for p in profs):
        raise ValueError(f"profile must be a name, a profile or a sequence of {B} profiles (one per run)")
    return profs


def _scaled_noise(given, scale, default, B: int, what: str) -> np.ndarray:
    """Noise std per channel times a per-run scale: ``(n,)`` when every run has the same, else ``(B, n)``.

    The base is ``given`` (scalar, ``(n,)`` or ``(B, n)``) or the env's default ``(n,)``."""
    n = default().shape[0]
    base = np.asarray(default() if given is None else given, dtype=float)
    if base.ndim < 2:
        base = np.broadcast_to(base, (n,))
    s = np.asarray(scale, dtype=float)
    if s.ndim == 0:
        s = np.full(B, float(s))
    if s.shape != (B,) or not np.all(np.isfinite(s)) or np.any(s < 0):
        raise ValueError(f"{what}_scale must be a non-negative number or one per run ({B},), got {scale!r}")
    out = s[:, None] * base if base.ndim == 1 else base * s[:, None]
    return out[0].copy() if np.all(out == out[0]) else out


def _run_vector_env(model: str, B: int, params, sensor: str, reset_seed, T: int, initial_rows, kwargs):
    """The one place that talks to the native vector env (per-run params, seeds, noise, initial states).

    Returns ``(z0, x0, info, record, noise)``; ``record(actions)`` steps and returns ``(obs, terminated,
    info)``, ``record(None)`` closes the env; ``noise`` the std the env uses (``measurement_noise``,
    ``process_noise``, per run).
    """
    import gymnasium as gym

    import vehicle_env  # noqa: F401  (registers the envs)

    kw = dict(params=params, **kwargs)
    if model == "four-wheel":
        kw["sensor"] = sensor
    kw["max_episode_steps"] = T + 1
    env = gym.make_vec(ENV_IDS[model], num_envs=B, vectorization_mode="vector_entry_point", **kw)
    options = None if initial_rows is None else {"initial_state": initial_rows}
    z0, info = env.reset(seed=reset_seed, options=options)

    def record(actions):
        if actions is None:
            env.close()
            return None
        ob, _, term, _, inf = env.step(actions)
        return ob, term, inf

    noise = {key: np.array(getattr(env.unwrapped, key), dtype=float) for key in ("measurement_noise", "process_noise")}
    noise["input_noise"] = np.array(env.unwrapped.sim.input_noise, dtype=float)
    return np.asarray(z0, float), np.array(info["state"], dtype=float), info, record, noise


def plant_known(sim: Simulation) -> dict:
    """The simulated vehicle's true parameters as an estimator's ``known`` (the default of :func:`estimate`):
    a resolved ``J`` equal to the derived one is "derived" (NaN: it follows the estimated ``m, lf, lr``)."""
    known = dict(sim.params)
    if "J" in known:
        known["J"] = explicit_inertia(known)
    return known


def estimate(sim: Simulation, estimator: str = "dukf", init: Mapping | None = None,
             estimate_names: Sequence[str] | None = None, known: Mapping | None = None,
             x0=None, reset_kwargs: Mapping | None = None, seed: int = 0, **est_kwargs) -> Trace:
    """Run ``estimator`` over the recorded data of ``sim``, all runs in lockstep.

    ``seed`` seeds the runs' random streams (particle filters), so a run is reproducible: an int ``s`` (run
    ``i`` uses ``s + i``) or a sequence of ``B`` seeds (run ``b`` uses ``seed[b]``). Per-run settings take the
    estimator API's per-run forms: ``init`` (the prior mean) ``{name: (B,) array}``, ``reset_kwargs``
    (e.g. ``theta_std0``), ``known`` ``{name: (B,) array}`` (default: the simulated truth) and ``est_kwargs``
    (e.g. ``measurement_noise`` ``(B, nz)``, the noise the estimator is told).
    ``known``: what the estimator is told (default :func:`plant_known`, the truth); the estimated names are
    dropped from it. With input noise the estimator gets ``sim.u_measured``.
    """
    T, B = sim.u.shape[:2]
    names = tuple(DEFAULT_ESTIMATE[sim.model] if estimate_names is None else estimate_names)
    known = plant_known(sim) if known is None else dict(known)
    est = estimators.make(estimator, model=sim.model, sensor=sim.sensor, dt=sim.dt, estimate=names,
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
                 e.health.switch_off_time.copy(), e.health.repairs.copy(), wall, e, incons, dof)


def summarize(sim: Simulation, trace: Trace, init: Mapping | None = None, tol: float = metrics.CONVERGENCE_TOL,
              run: int = 0) -> dict:
    """The JSON-able summary of run ``run`` of a batch (the ``vehicle-estimation run --json`` object).

    A run that ended early (``sim.terminated``) is scored on the steps it lasted: its final estimate is the
    one after its last valid observation, and the state errors and convergence time cover those steps only.
    """
    names = trace.param_names
    B = sim.u.shape[1]
    n = int(sim.valid_steps()[run])
    last = max(n, 1) - 1                      # a run that ended at its first step keeps the first estimate
    true = {n_: float(np.broadcast_to(sim.params[n_], (B,))[run]) for n_ in names}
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
    }


def _input_names(model: str) -> tuple:
    from vehicle_env.models import make_model

    return make_model(model).input_names


def _state_names(model: str) -> tuple:
    from vehicle_env.models import make_model

    return make_model(model).state_names


def crlb_std(sim: Simulation, names: Sequence[str], priors: Mapping[str, float] | None = None, run: int = 0,
             measurement_noise=None, process_noise=None) -> dict:
    """Cramér-Rao bound on the std of each of ``names`` for run ``run`` of ``sim`` (by name, in the
    parameter's units; ``None`` where unidentifiable), from :func:`estimators.fisher.crlb_for_simulation`
    with the process noise (the noise the env used, ``sim.measurement_noise`` / ``sim.process_noise``,
    unless given), its mean part only
    (``covariance_terms=False``: on the default drives the covariance terms move the bound by 1e-6
    relative, and they cost 5x the time).

    ``priors``: ``{name: std}`` of parameters known with an uncertainty (``known={n: (mean, std)}``): their
    prior information ``1 / std^2`` is added (the Bayesian bound), so that a parameter the data do not
    inform is bounded by its prior instead of being unidentifiable. The bound is that of the estimators'
    model at the true parameters; on a plant that differs (Magic-Formula tyres, input noise) it is the
    bound the data would allow if the model were right.
    """
    from estimators.fisher import crlb_from_info, crlb_for_simulation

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
                              process_noise_std=process_noise, covariance_terms=False)
    info = np.array(res.info)
    for n, sd in (priors or {}).items():
        if n in names:
            i = names.index(n)
            info[:, i, i] += 1.0 / float(np.asarray(sd).reshape(-1)[run if np.ndim(sd) else 0]) ** 2
    cov, ident = crlb_from_info(info)
    std = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))[0]
    return {n: (float(std[i]) if ident[0, i] and np.isfinite(std[i]) else None) for i, n in enumerate(names)}
