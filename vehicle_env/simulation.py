"""Recorded simulations: drive ``B`` vehicles with a profile in one native vector env and keep everything.

:func:`simulate` drives the environment (one vehicle per seed) with a profile and records inputs,
observations and the hidden truth in a :class:`Simulation`; :func:`select_runs` picks runs of one;
:func:`plant_known` is the simulated vehicle as an estimator's ``known``. The estimators' side
(:mod:`estimators.analysis.runs`) feeds a :class:`Simulation` to an estimator and scores it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np

from .defaults import INITIAL_STATE
from .defaults import measurement_noise as default_meas
from .defaults import process_noise as default_proc
from .models import DEFAULT_DT, ENV_IDS
from .params import VehicleParams, explicit_inertia
from .profiles import make_profile
from .streams import row_seeds

__all__ = ["Recording", "Simulation", "simulate", "select_runs", "plant_known"]


@dataclass(frozen=True)
class Recording:
    """What every recorded drive holds, simulated or logged: the ``model`` and ``sensor`` names, the step ``dt``, the
    time grid ``t (T,)``, the inputs ``u`` and the measurements ``z`` (``(T, nu)`` and ``(T, nz)`` for one drive,
    ``(T, B, ...)`` for ``B`` runs)."""

    model: str
    sensor: str
    dt: float
    t: np.ndarray
    u: np.ndarray
    z: np.ndarray


@dataclass(frozen=True)
class Simulation(Recording):
    """Recorded data of ``B`` runs: ``t (T,)``, ``u (T, B, nu)`` applied inputs,
    ``z (T, B, nz)`` observations, ``x (T, B, nx)`` true states after each step,
    ``x0 (B, nx)`` initial true states, ``params`` true parameters by name; with the env's
    ``input_noise`` on, ``u_measured (T, B, nu)`` the inputs as the car measured them (what
    :func:`estimate` feeds the estimators)."""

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
    #: the full layout's true extras (``mu`` and the offsets, scalars or ``(B,)``; a Magic-Formula plant), else empty
    extra_params: dict = field(default_factory=dict)

    @property
    def all_params(self) -> dict:
        """``params`` and ``extra_params`` together: every true parameter by name."""
        return {**self.params, **self.extra_params}

    def valid_steps(self) -> np.ndarray:
        """``(B,)`` number of recorded steps of each run before it ended (``T`` for a run that did not end)."""
        T, B = self.u.shape[:2]
        return np.full(B, T) if self.steps is None else np.asarray(self.steps)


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
                   u_measured=None if sim.u_measured is None else sim.u_measured[:, idx],
                   extra_params={n: per_run(v) for n, v in sim.extra_params.items()})


def _profile(profile, model: str, params: VehicleParams, duration: float | None, seed: int):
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

    Returns:
        Simulation: ``t (T,)``, ``u (T, B, nu)``, ``z (T, B, nz)``, ``x (T, B, nx)``, ``x0 (B, nx)``, the true
            ``params`` by name, and (with input noise or delay) ``u_measured (T, B, nu)``.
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
    extra = {n: np.asarray(v, float) for n, v in info.get("extra_params", {}).items()}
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
    actions = np.broadcast_to(actions, (T, B, nu))
    any_ended = False
    for k in range(T):
        ob, term, info = record(actions[k])
        u[k], z[k], x[k] = info["applied_action"], ob, info["state"]
        um[k] = info.get("measured_action", u[k])
        clipped[k] = info["action_clipped_channels"]
        if not any_ended and not term.any():   # the common step: no run over (the bookkeeping below is a no-op)
            continue
        any_ended = True
        new = np.asarray(term, bool) & ~terminated
        ended = terminated | new
        if ended.any():  # a run is over at the step that ended it: keep its last valid state, observe nothing
            last = x[k - 1, terminated] if k else x0[terminated]
            u[k, terminated], x[k, terminated] = u[k - 1, terminated], last
            um[k, terminated] = um[k - 1, terminated]
            z[k, ended], clipped[k, terminated] = np.nan, False
        if new.any():
            for b in np.flatnonzero(new):
                reasons[b] = str(np.asarray(info.get("termination_reason", ["terminated"] * B))[b])
                steps[b] = k
            terminated |= new
    # the measured inputs differ from the applied ones with input noise, an input delay or a steering offset
    noisy_inputs = bool(np.any(env_noise.pop("input_noise") > 0)) or not np.array_equal(um, u)
    record(None)
    pdict, edict = ({n: (float(v.reshape(-1)[0]) if np.all(v == v.reshape(-1)[0]) else v) for n, v in d.items()}
                    for d in (true_params, extra))
    return Simulation(model, sensor, dt, t, u, z, x, x0, pdict, tuple(run_seeds), terminated, tuple(reasons),
                      np.asarray(z0, float), x_nom, noise["measurement_noise"], noise["process_noise"], clipped,
                      steps, um if noisy_inputs else None, edict)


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
