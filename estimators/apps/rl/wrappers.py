"""``BeliefObservation``: the estimator's belief about the hidden parameters as part of the observation.

::

    env = BeliefObservation(gym.make("VehicleTracking-v0"), estimator="dukf")
    venv = BeliefObservationVector(gym.make_vec("VehicleTracking-v0", num_envs=64,
                                                vectorization_mode="vector_entry_point"), estimator="dukf")

The wrapped env's observation gets ``2k`` numbers appended (``k`` estimated parameters):
``log(theta_hat / theta_prior)`` (clipped to ±10) and the log of the std of ``log theta``
(≈ the log relative std; clipped to [-20, 5]), with a matching ``observation_space`` (same dtype as
the env's). This is the online-system-identification / rapid-motor-adaptation pattern: a policy that
sees the belief can adapt to the vehicle it drives.

The estimator is subscribed exactly as by :mod:`estimators.analysis.wrapper` (it sees the applied physical input
and the sensor reading, never the truth; the single wrapper is :class:`~estimators.analysis.wrapper.EstimatorSubscription`,
the vector one :class:`~estimators.analysis.wrapper.EstimatorSubscriptionVector`, where the estimator runs
batched with ``B = num_envs`` and **a row that ends gets its own estimator row reset** to the prior).
The estimator is built for the env's model, time step, sensor and the noise the env reports in use
(``env.measurement_noise``, ``env.process_noise``: ``estimators.make(estimator, model=env.model, ...)``); ``estimate`` (default the model's ``m, Cx, Cy`` / ``lf, lr``), ``prior``
(default the default vehicle) and ``prior_std`` (0.3) set its prior.

Domain randomisation is the envs' ``param_ranges`` (``{name: (low, high)}``, drawn per episode);
:data:`vehicle_env.params.PASSENGER_CAR_RANGES` has ranges for passenger cars.
"""

from __future__ import annotations

from typing import Any, Mapping

from gymnasium import spaces
import gymnasium as gym
from gymnasium.vector.utils import batch_space
import numpy as np

import estimators
from estimators.analysis.wrapper import EstimatorSubscription, EstimatorSubscriptionVector
from estimators.core.base import DEFAULT_THETA_STD0
from vehicle_env.params import DEFAULT_PARAMS


__all__ = ["BeliefObservation", "BeliefObservationVector", "belief_features", "log_space_cov", "BELIEF_LOW",
           "BELIEF_HIGH"]

#: bounds of the two belief parts: (log ratio, log std)
BELIEF_LOW = (-10.0, -20.0)
BELIEF_HIGH = (10.0, 5.0)


def log_space_cov(estimate) -> np.ndarray:
    """``(B, k, k)`` covariance of ``log theta`` of an :class:`~estimators.core.base.Estimate`.

    The estimate reports ``theta_cov = diag(theta) P diag(theta)`` (first order from the log-space
    ``P``), so ``P = theta_cov / (theta theta^T)``."""
    th = estimate.theta
    return estimate.theta_cov / (th[:, :, None] * th[:, None, :])


def belief_features(estimate, log_prior: np.ndarray) -> np.ndarray:
    """``(B, 2k)``: ``log(theta_hat / theta_prior)`` and ``log std(log theta)``, clipped to the bounds."""
    ratio = np.log(estimate.theta) - log_prior
    var = np.maximum(np.diagonal(log_space_cov(estimate), axis1=1, axis2=2), 1e-300)
    return np.concatenate([np.clip(ratio, BELIEF_LOW[0], BELIEF_HIGH[0]),
                           np.clip(0.5 * np.log(var), BELIEF_LOW[1], BELIEF_HIGH[1])], axis=1)


def _build(env, estimator: str, batch: int, estimate, prior, prior_std, estimator_kwargs):
    base = env.unwrapped
    model = getattr(base, "model", None)
    if model is None:
        raise ValueError("BeliefObservation needs an env with a .model (a vehicle_env env or an estimators.apps.rl "
                         f"task), got {env!r}")
    kw = dict(estimator_kwargs or {})
    for what in ("measurement_noise", "process_noise"):      # the noise in use, as the env reports it
        if getattr(base, what, None) is not None:
            kw.setdefault(what, getattr(base, what))
    est = estimators.make(estimator, model=model, estimate=estimate, batch_size=batch, **kw)
    names = est.param_names
    prior = dict(prior or {})
    extra = sorted(set(prior) - set(names))
    if extra:
        raise ValueError(f"prior names {extra} are not estimated parameters {list(names)}")
    theta0 = {n: float(prior.get(n, getattr(DEFAULT_PARAMS, n))) for n in names}
    log_prior = np.log(np.array([theta0[n] for n in names]))
    return est, {"theta0": theta0, "theta_std0": prior_std}, log_prior


def _belief_box(space: spaces.Box, k: int) -> spaces.Box:
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"BeliefObservation needs a flat Box observation space, got {space!r}")
    low = np.concatenate([space.low, np.full(k, BELIEF_LOW[0]), np.full(k, BELIEF_LOW[1])]).astype(space.dtype)
    high = np.concatenate([space.high, np.full(k, BELIEF_HIGH[0]), np.full(k, BELIEF_HIGH[1])]).astype(space.dtype)
    return spaces.Box(low, high, dtype=space.dtype)


class _Augmented:
    """``reset`` and ``step`` of a subscription wrapper whose observations are its ``_augment(obs)``."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return self._augment(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return self._augment(obs), reward, terminated, truncated, info


class BeliefObservation(_Augmented, EstimatorSubscription):
    """Single env: the observation plus the belief of the subscribed ``estimator`` (see the module docstring).

    Args:
        env: a vehicle env or task (its ``info`` carries ``"applied_action"``).
        estimator: registered estimator name (default ``"dukf"``), built with ``batch_size=1``.
        estimate: parameters to estimate (default the model's default split).
        prior: ``{name: value}`` prior mean (default the default vehicle); also the normaliser
            ``theta_prior`` of the appended ``log(theta_hat / theta_prior)``.
        prior_std: relative prior std (default 0.3).
        estimator_kwargs: more keywords for ``estimators.make``.
        name: subscriber name under which ``info["estimates"]`` holds the estimate.
    """

    def __init__(self, env: gym.Env, estimator: str = "dukf", estimate=None, prior: Mapping[str, float] | None = None,
                 prior_std: float = DEFAULT_THETA_STD0, estimator_kwargs: Mapping[str, Any] | None = None,
                 name: str = "belief") -> None:
        est, reset_kw, self.log_prior = _build(env, estimator, 1, estimate, prior, prior_std, estimator_kwargs)
        super().__init__(env, {name: est}, {name: reset_kw})
        self.belief_name = name
        self.observation_space = _belief_box(env.observation_space, est.k)

    def _augment(self, obs):
        feats = belief_features(self.estimates[self.belief_name], self.log_prior)[0]
        out = np.concatenate([np.asarray(obs, dtype=float), feats])
        return np.clip(out, self.observation_space.low, self.observation_space.high).astype(
            self.observation_space.dtype)


class BeliefObservationVector(_Augmented, EstimatorSubscriptionVector):
    """Vector env (e.g. a native vector env): the estimator runs batched (``B = num_envs``); a row that
    terminates or autoresets gets its own estimator row reset. Arguments as :class:`BeliefObservation`."""

    def __init__(self, env, estimator: str = "dukf", estimate=None, prior: Mapping[str, float] | None = None,
                 prior_std: float = DEFAULT_THETA_STD0, estimator_kwargs: Mapping[str, Any] | None = None,
                 name: str = "belief") -> None:
        est, reset_kw, self.log_prior = _build(env, estimator, int(env.num_envs), estimate, prior, prior_std,
                                               estimator_kwargs)
        super().__init__(env, {name: est}, {name: reset_kw})
        self.belief_name = name
        self.single_observation_space = _belief_box(env.single_observation_space, est.k)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)

    def _augment(self, obs):
        space = self.single_observation_space
        feats = belief_features(self.estimates[self.belief_name], self.log_prior)
        out = np.concatenate([np.asarray(obs, dtype=float), feats], axis=1)
        return np.clip(out, space.low, space.high).astype(space.dtype)

    def _on_final(self, info, done) -> None:
        # SAME_STEP: the rows' last observations, augmented with the belief before the rows restart
        feats = belief_features(self.estimates[self.belief_name], self.log_prior)
        space = self.single_observation_space
        final = np.array(info["final_obs"], dtype=object, copy=True)
        for i in np.flatnonzero(done):
            out = np.concatenate([np.asarray(final[i], dtype=float), feats[i]])
            final[i] = np.clip(out, space.low, space.high).astype(space.dtype)
        info["final_obs"] = final
