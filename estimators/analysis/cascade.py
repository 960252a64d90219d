"""The paper's cascade: ``lf, lr`` from the kinematic model, then ``m, Cx, Cy`` from the four-wheel model.

::

    res = run_cascade(true_params={"lf": 1.2, "lr": 1.6}, estimator="dukf", batch_size=10, seed=0,
                      init={"lf": 1.6, "lr": 1.1, "m": 1500, "Cx": 1.8e5, "Cy": 4e4})
    res.params["m"]            # (B,) final estimates of all five parameters by name
    res.errors["lf"]           # (B,) relative errors against the truth
    res.kinematic.mean         # (T, B, 2) trace of the phase-1 estimate

Phase 1 drives ``B`` kinematic vehicles (one native vector env, ``B`` noise
realisations of the same true vehicle) with ``kinematic_profile`` and estimates
``lf, lr``. Phase 2 drives ``B`` four-wheel vehicles (same true vehicle) with
``four_wheel_profile`` and estimates ``m, Cx, Cy`` with ``lf, lr`` of run ``b``
fixed at run ``b``'s phase-1 estimate. Both phases go through the public
Gymnasium API and the subscription wrapper (:mod:`estimators.analysis.wrapper`): the
estimators see the applied action and the observation only. Any registered
estimator name works (plugins too), one for both phases or one per phase.

Per-run known parameters: phase 2 passes ``known={"lf": (B,), "lr": (B,)}``, run
``b``'s phase-1 estimates, which :class:`~estimators.core.base.Estimator` accepts as
per-run values (a plugin must accept the same ``known`` argument).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np

from vehicle_env.params import VehicleParams
from vehicle_env.profiles import make_profile

from ..core.registry import make
from .wrapper import EstimatorSubscriptionVector


KINEMATIC_PARAMS = ("lf", "lr")
FOUR_WHEEL_PARAMS = ("m", "Cx", "Cy")
#: the five parameters the cascade estimates
PARAM_NAMES = KINEMATIC_PARAMS + FOUR_WHEEL_PARAMS
from vehicle_env.models import ENV_IDS


@dataclass(frozen=True)
class PhaseResult:
    """One phase of the cascade. ``T`` recorded steps, ``B`` runs, ``k`` estimated parameters."""

    estimator: str                  #: estimator name
    model: str                      #: "kinematic" | "four-wheel"
    profile: str                    #: profile name
    param_names: tuple              #: the k estimated parameters
    t: np.ndarray                   #: (T,) time of each recorded estimate (s)
    mean: np.ndarray                #: (T, B, k) estimated parameters
    std: np.ndarray                 #: (T, B, k) their standard deviations
    estimate: Any                   #: the final :class:`~estimators.core.base.Estimate`
    valid: np.ndarray               #: (B,) bool, the run's episode lasted the whole profile
    known: dict                     #: parameters held fixed, name -> (B,) values
    prior: Any = None               #: the prior the estimator started from (``Estimator.prior_used``)

    @property
    def final(self) -> dict[str, np.ndarray]:
        """Final estimates by name, each ``(B,)``."""
        return {n: self.mean[-1, :, i].copy() for i, n in enumerate(self.param_names)}


@dataclass(frozen=True)
class CascadeResult:
    """Result of :func:`run_cascade`; every per-run array is ``(B,)``."""

    params: dict                    #: final estimates of lf, lr, m, Cx, Cy by name
    params_std: dict                #: their standard deviations
    truth: dict                     #: true values by name (float)
    errors: dict                    #: relative errors ``estimate / truth - 1`` by name
    kinematic: PhaseResult
    four_wheel: PhaseResult

    @property
    def median_abs_error(self) -> dict[str, float]:
        """Median over runs of ``|relative error|`` by name."""
        return {n: float(np.median(np.abs(e))) for n, e in self.errors.items()}

    @property
    def max_abs_error(self) -> dict[str, float]:
        """Worst run's ``|relative error|`` by name."""
        return {n: float(np.max(np.abs(e))) for n, e in self.errors.items()}


def _pair(value, name: str):
    if isinstance(value, str) or value is None or isinstance(value, Mapping):
        return value, value
    if isinstance(value, Sequence) and len(value) == 2:
        return value[0], value[1]
    raise ValueError(f"{name} must be one value or a (kinematic, four-wheel) pair, got {value!r}")


def _phase_init(init, names: Sequence[str], what: str):
    if init is None:
        return None
    if not isinstance(init, Mapping):
        raise ValueError(f"{what} must be a dict by parameter name, got {init!r}")
    unknown = sorted(set(init) - set(PARAM_NAMES))
    if unknown:
        raise ValueError(f"{what} names {unknown} are not cascade parameters {list(PARAM_NAMES)}")
    sub = {n: init[n] for n in names if n in init}
    return sub or None


def _run_phase(model: str, est_name: str, names: tuple, truth: VehicleParams, profile, batch: int, seed: int,
               theta0, theta_std0, est_kwargs: Mapping, env_kwargs: Mapping, known: Mapping[str, np.ndarray],
               trace_every: int) -> PhaseResult:
    kw = dict(est_kwargs)
    if model == "four-wheel":
        # the known constants of the true vehicle (CA; J only if the vehicle has an explicit one), the sensor
        kw.setdefault("sensor", env_kwargs.get("sensor", "full-state"))
        consts = {"CA": truth.CA} if truth.J is None else {"CA": truth.CA, "J": truth.J}
        given = kw.get("known")
        kw["known"] = {**consts, **(dict(given) if given is not None else
                                    {n: np.asarray(v, dtype=float) for n, v in known.items()})}   # (B,) per run
    est = make(est_name, model=model, estimate=names, batch_size=batch, **kw)
    steps = int(round(float(profile.duration) / est.model.dt))
    venv = gym.make_vec(ENV_IDS[model], num_envs=batch, vectorization_mode="vector_entry_point",
                        params=truth, initial_state=profile.initial_state, max_episode_steps=None, **env_kwargs)
    reset_kw = {}
    if theta0 is not None:
        reset_kw["theta0"] = theta0
    if theta_std0 is not None:
        reset_kw["theta_std0"] = theta_std0
    env = EstimatorSubscriptionVector(venv, {est_name: est}, {est_name: reset_kw})
    try:
        _, info = env.reset(seed=seed)
        ts, means, stds = [0.0], [info["estimates"][est_name].theta], [_std(info["estimates"][est_name])]
        dt = est.model.dt
        # a row whose episode ended (and then autoreset: the wrapper restarts its estimator row and marks it
        # valid again) did not last the whole phase: that is sticky here
        valid = np.ones(batch, dtype=bool)
        for i in range(steps):
            action = np.broadcast_to(np.asarray(profile(i * dt), dtype=float), (batch, est.model.nu))
            _, _, terminated, truncated, info = env.step(action)
            valid &= ~(np.asarray(terminated, dtype=bool) | np.asarray(truncated, dtype=bool))
            if (i + 1) % trace_every == 0 or i + 1 == steps:
                e = info["estimates"][est_name]
                ts.append((i + 1) * dt)
                means.append(e.theta)
                stds.append(_std(e))
    finally:
        env.close()
    return PhaseResult(est_name, model, str(getattr(profile, "name", profile)), tuple(names), np.array(ts),
                       np.stack(means), np.stack(stds), info["estimates"][est_name], valid,
                       {n: np.asarray(v, dtype=float) for n, v in known.items()}, est.prior_used)


def _std(e) -> np.ndarray:
    return np.sqrt(np.maximum(np.diagonal(e.theta_cov, axis1=-2, axis2=-1), 0.0))


def run_cascade(true_params=None, estimator="dukf", *, kinematic_profile="sine-steer",
                four_wheel_profile="multisine", kinematic_duration: float | None = None,
                four_wheel_duration: float | None = None, seed: int = 0, batch_size: int = 10,
                init: Mapping[str, float] | None = None, init_std=None, sensor: str = "full-state",
                estimator_kwargs=None, profile_kwargs=None, env_kwargs=None,
                trace_every: int = 1) -> CascadeResult:
    """Run the two-phase cascade on ``batch_size`` noise realisations of one true vehicle.

    Args:
        true_params: the simulated vehicle (dict / VehicleParams; default vehicle when None).
        estimator: a registered estimator name for both phases, or a ``(kinematic, four_wheel)`` pair.
        kinematic_profile, four_wheel_profile: profile names (:func:`vehicle_env.profiles.make_profile`)
            or profile objects; built with the true vehicle (the driver knows the car).
        kinematic_duration, four_wheel_duration: profile durations (s); default the profiles' own.
        seed: seeds the envs (``reset(seed)``), the estimators (``seed``) and the profiles.
        batch_size: ``B`` runs per phase (independent noise realisations, one vector env).
        init: initial guesses by parameter name (any of lf, lr, m, Cx, Cy); default the estimators'.
        init_std: relative prior std, scalar (both phases) or a (kinematic, four-wheel) pair.
        sensor: four-wheel sensor (``"full-state"`` | ``"imu"``); the kinematic model measures its state.
        estimator_kwargs, profile_kwargs, env_kwargs: keyword dicts for the estimators / profiles / envs,
            each one dict for both phases or a ``(kinematic, four_wheel)`` pair.
        trace_every: record the estimate every this many steps (and at the end).

    Returns:
        :class:`CascadeResult`.
    """
    truth = VehicleParams.from_any(true_params)
    if int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    if int(trace_every) != trace_every or trace_every < 1:
        raise ValueError(f"trace_every must be a positive integer, got {trace_every!r}")
    if sensor not in ("full-state", "imu"):
        raise ValueError(f"unknown sensor {sensor!r}; valid sensors are ['full-state', 'imu']")
    est_k, est_f = _pair(estimator, "estimator")
    for e in (est_k, est_f):
        if not isinstance(e, str):
            raise ValueError(f"estimator must be a registered estimator name, got {e!r}")
    ekw_k, ekw_f = _pair(estimator_kwargs, "estimator_kwargs")
    pkw_k, pkw_f = _pair(profile_kwargs, "profile_kwargs")
    vkw_k, vkw_f = _pair(env_kwargs, "env_kwargs")
    std_k, std_f = _pair(init_std, "init_std") if not np.isscalar(init_std) else (init_std, init_std)

    def profile(spec, model, duration, kw):
        if isinstance(spec, str):
            return make_profile(spec, model, params=truth, duration=duration, seed=seed, **dict(kw or {}))
        if not callable(spec) or getattr(spec, "model", model) != model:
            raise ValueError(f"{model} profile must be a profile name or a {model} profile, got {spec!r}")
        return spec

    kin = _run_phase("kinematic", est_k, KINEMATIC_PARAMS, truth,
                     profile(kinematic_profile, "kinematic", kinematic_duration, pkw_k), int(batch_size), seed,
                     _phase_init(init, KINEMATIC_PARAMS, "init"), std_k, ekw_k or {}, vkw_k or {}, {},
                     int(trace_every))
    known = kin.final
    fw = _run_phase("four-wheel", est_f, FOUR_WHEEL_PARAMS, truth,
                    profile(four_wheel_profile, "four-wheel", four_wheel_duration, pkw_f), int(batch_size),
                    seed, _phase_init(init, FOUR_WHEEL_PARAMS, "init"), std_f, ekw_f or {},
                    {"sensor": sensor, **dict(vkw_f or {})}, known, int(trace_every))
    params = {**kin.final, **fw.final}
    params_std = {n: kin.std[-1, :, i] for i, n in enumerate(kin.param_names)}
    params_std.update({n: fw.std[-1, :, i] for i, n in enumerate(fw.param_names)})
    truth_d = {n: float(getattr(truth, n)) for n in PARAM_NAMES}
    errors = {n: params[n] / truth_d[n] - 1.0 for n in PARAM_NAMES}
    return CascadeResult({n: params[n] for n in PARAM_NAMES}, {n: params_std[n] for n in PARAM_NAMES}, truth_d,
                         errors, kin, fw)
