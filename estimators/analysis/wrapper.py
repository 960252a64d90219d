"""Estimators subscribed to an environment: the Gymnasium wrapper and its vector-env counterpart.

::

    env = EstimatorSubscription(gym.make("FourWheelVehicle-v0"), {"dukf": est1, "pf": est2})
    obs, info = env.reset(seed=0)                 # every estimator is reset too
    obs, r, term, trunc, info = env.step(action)
    info["estimates"]["pf"].params["m"]           # each subscriber's current Estimate

    venv = subscribe(gym.make_vec("FourWheelVehicle-v0", num_envs=64, vectorization_mode="vector_entry_point"),
                     "pf", estimators.make("pf-ukf", batch_size=64))

On every step each subscriber receives exactly two things: the action as the car
measures it (``info["measured_action"]``: the **applied** action, i.e. after the env
clipped it, plus the env's ``input_noise`` when it has one; an env without
``"measured_action"`` gives ``info["applied_action"]``) and the sensor reading: the
observation, or ``info["measurement"]`` when the env reports it apart (the RL tasks
of :mod:`estimators.apps.rl`, whose observation holds more). It never sees the hidden
truth (``info["state"]``, ``info["params"]``, and with input noise not the applied
action either).

Reset: ``env.reset()`` resets every estimator with its reset keywords
(:meth:`Estimator.reset`: ``x0, P0, theta0, theta_std0, seed``) given per name in
``estimator_reset_kwargs`` -- a dict, or a callable ``(name, obs) -> dict`` that
sees only the first observation. Defaults filled in when not given:

* ``x0``: the first observation when the sensor measures the state directly
  (``measurement_names == state_names``, e.g. the full-state sensors), with
  ``x_std0`` the measurement noise std; otherwise the estimator's own default;
* ``seed``: ``seed + i`` for the ``i``-th subscriber when ``reset(seed=seed)`` is given.

Episode ends. Single env: on a terminated step the estimators are not stepped
(the env returns the last valid observation again); ``info["estimates"]`` keeps
the last estimate; the next ``reset()`` restarts them. Vector env: a row that
terminates is fed an all-NaN observation on that step (all channels missing:
prediction only) and ``info["estimates_valid"]`` ``(num_envs,)`` is False for it;
when a row **starts a new episode** (autoreset) only that row of every estimator
is restarted (``est.reset(rows=...)``, the same defaults as above from the row's
first observation; reset keywords for all rows, used for the restarted ones),
and ``info["estimates_restarted"]`` marks it. Both Gymnasium autoreset modes
are handled: ``NEXT_STEP`` (the step after the end returns the new episode's
first observation; the action of that step is not fed to the estimators) and
``SAME_STEP`` (the end step returns the new first observation and puts the last
one in ``info["final_obs"]``, the last info in ``info["final_info"]``: the
estimators are stepped with the final observation and applied action, then
restarted). Seeds of row restarts come from a generator seeded at ``reset(seed)``
(reproducible; fresh entropy when ``reset`` got no seed).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from ..core.base import Estimator

ResetKwargs = Mapping[str, Any] | Callable[[str, np.ndarray], Mapping[str, Any]]


def _applied_action(info) -> np.ndarray:
    """The action as measured (``info["measured_action"]``: applied plus input noise), else the action the
    vehicle received (after clipping), from the env's ``info``."""
    if "measured_action" in info:
        return np.asarray(info["measured_action"], dtype=float)
    if "applied_action" not in info:
        raise ValueError("the wrapped env's info has no 'applied_action'; estimators need the action the "
                         "vehicle received")
    return np.asarray(info["applied_action"], dtype=float)


def _measurement(obs, info) -> np.ndarray:
    """What the sensor read: ``info["measurement"]`` when the env reports it apart (a task whose observation
    holds more than the sensor reading), else the observation itself."""
    return np.asarray(info["measurement"] if "measurement" in info else obs, dtype=float)


def first_observation_defaults(est, obs: np.ndarray, kw: Mapping[str, Any]) -> dict[str, Any]:
    """Reset keywords ``kw`` completed from the first observations ``obs (B, nz)`` (see the module docstring).

    When the estimator's sensor measures its state (``measurement_names == state_names``) and ``kw`` has no
    ``x0``, the observation is the initial state mean and the measurement noise std its spread.
    """
    kw = dict(kw)
    model = getattr(est, "model", None)
    if "x0" not in kw and model is not None and tuple(model.measurement_names) == tuple(model.state_names):
        if np.all(np.isfinite(obs)):
            kw["x0"] = obs
            R = getattr(est, "R", None)
            if "P0" not in kw and "x_std0" not in kw and R is not None:
                kw["x_std0"] = np.sqrt(np.diagonal(R, axis1=-2, axis2=-1))
    return kw


class _Subscriptions:
    """Subscriber bookkeeping shared by the single and the vector wrapper."""

    _batch: int = 1

    def _init_subs(self, estimators, estimator_reset_kwargs) -> None:
        self.estimators: dict[str, Estimator] = {}
        self.estimator_reset_kwargs: dict[str, ResetKwargs] = {}
        self._last_obs: np.ndarray | None = None
        self._last_seed: int | None = None
        self._seed_rng = np.random.default_rng()
        self._estimates: dict[str, Any] = {}
        kw = dict(estimator_reset_kwargs or {})
        for name, est in dict(estimators or {}).items():
            self.subscribe(name, est, kw.pop(name, None))
        if kw:
            raise ValueError(f"estimator_reset_kwargs names {sorted(kw)} are not subscribed estimators")

    def subscribe(self, name: str, estimator: Estimator, reset_kwargs: ResetKwargs | None = None):
        """Add ``estimator`` under ``name``; if the env was reset already, the estimator is reset now."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"subscriber name must be a non-empty string, got {name!r}")
        if name in self.estimators:
            raise ValueError(f"an estimator named {name!r} is already subscribed")
        for attr in ("reset", "step"):
            if not callable(getattr(estimator, attr, None)):
                raise ValueError(f"subscriber {name!r} has no {attr}() method: {estimator!r}")
        B = getattr(estimator, "B", None)
        if B is not None and B != self._batch:
            raise ValueError(f"estimator {name!r} runs batch_size={B} filters but the env has {self._batch} "
                             f"vehicle(s); build it with batch_size={self._batch}")
        self.estimators[name] = estimator
        if reset_kwargs is not None:
            self.estimator_reset_kwargs[name] = reset_kwargs
        if self._last_obs is not None:
            self._reset_one(len(self.estimators) - 1, name, estimator, self._last_obs, self._last_seed)
        return self

    def unsubscribe(self, name: str) -> Estimator:
        """Remove and return the estimator ``name``."""
        if name not in self.estimators:
            raise ValueError(f"no estimator named {name!r} is subscribed; subscribed are {list(self.estimators)}")
        self._estimates.pop(name, None)
        self.estimator_reset_kwargs.pop(name, None)
        return self.estimators.pop(name)

    # ------------------------------------------------------------------ internals
    def _reset_one(self, i: int, name: str, est, obs: np.ndarray, seed, rows=None) -> None:
        spec = self.estimator_reset_kwargs.get(name, {})
        kw = dict(spec(name, np.array(obs, copy=True)) if callable(spec) else spec)
        kw = first_observation_defaults(est, np.asarray(obs, dtype=float).reshape(self._batch, -1), kw)
        if "seed" not in kw and seed is not None:
            kw["seed"] = seed + i if isinstance(seed, (int, np.integer)) else seed
        if rows is not None:
            kw["rows"] = rows
        self._estimates[name] = est.reset(**kw)

    def _reset_all(self, obs, seed) -> None:
        self._last_obs = np.array(obs, dtype=float, copy=True)
        self._last_seed = seed
        self._seed_rng = np.random.default_rng(seed)
        for i, (name, est) in enumerate(self.estimators.items()):
            self._reset_one(i, name, est, obs, seed)

    def _reset_rows(self, obs, rows: np.ndarray) -> None:
        """Restart the rows ``rows`` (bool ``(B,)``) of every estimator from the first observations ``obs``."""
        for i, (name, est) in enumerate(self.estimators.items()):
            seeds = [int(s) for s in self._seed_rng.integers(0, 2**31 - 1, size=self._batch)]
            self._reset_one(i, name, est, obs, seeds, rows=rows)

    def _step_all(self, u, z) -> None:
        for name, est in self.estimators.items():
            self._estimates[name] = est.step(u, z)

    @property
    def estimates(self) -> dict[str, Any]:
        """Current estimate of every subscriber by name."""
        return dict(self._estimates)


class EstimatorSubscription(_Subscriptions, gym.Wrapper):
    """Single-env wrapper; every subscribed estimator has ``batch_size=1``.

    Args:
        env: a single-vehicle env whose ``info`` carries ``"applied_action"``.
        estimators: ``{name: estimator}`` to subscribe.
        estimator_reset_kwargs: ``{name: dict | callable(name, obs) -> dict}`` (see module docstring).
    """

    def __init__(self, env: gym.Env, estimators: Mapping[str, Estimator] | None = None,
                 estimator_reset_kwargs: Mapping[str, ResetKwargs] | None = None) -> None:
        if isinstance(env, VectorEnv):
            raise ValueError("EstimatorSubscription wraps a single env; use EstimatorSubscriptionVector "
                             "(or subscribe()) for a vector env")
        gym.Wrapper.__init__(self, env)
        self._batch = 1
        self._init_subs(estimators, estimator_reset_kwargs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_all(_measurement(obs, info)[None], seed)
        info = dict(info)
        info["estimates"] = self.estimates
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if not terminated:
            self._step_all(_applied_action(info)[None], _measurement(obs, info)[None])
        info = dict(info)
        info["estimates"] = self.estimates
        return obs, reward, terminated, truncated, info


class EstimatorSubscriptionVector(_Subscriptions, VectorWrapper):
    """Vector-env wrapper (e.g. the native vector envs); every estimator has ``batch_size=num_envs``."""

    def __init__(self, env: VectorEnv, estimators: Mapping[str, Estimator] | None = None,
                 estimator_reset_kwargs: Mapping[str, ResetKwargs] | None = None) -> None:
        if not isinstance(env, VectorEnv):
            raise ValueError("EstimatorSubscriptionVector wraps a vector env; use EstimatorSubscription for a "
                             "single env")
        VectorWrapper.__init__(self, env)
        self._batch = int(env.num_envs)
        mode = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"EstimatorSubscriptionVector supports the NEXT_STEP and SAME_STEP autoreset modes, "
                             f"the env has {mode!r}")
        self._same_step = mode == AutoresetMode.SAME_STEP
        self._valid = np.ones(self._batch, dtype=bool)
        self._prev_done = np.zeros(self._batch, dtype=bool)
        self._init_subs(estimators, estimator_reset_kwargs)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._valid = np.ones(self._batch, dtype=bool)
        self._prev_done = np.zeros(self._batch, dtype=bool)
        self._reset_all(_measurement(obs, info), seed)
        return obs, self._info(info, np.zeros(self._batch, dtype=bool))

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        terminated = np.asarray(terminated, dtype=bool)
        done = terminated | np.asarray(truncated, dtype=bool)
        u, z = _applied_action(info), _measurement(obs, info)
        if self._same_step:
            # the rows that ended now: their last step is in final_obs / final_info, obs is the new episode's
            restarted = done
            z_new = z
            if done.any():
                final = info["final_info"]
                idx = np.flatnonzero(done)
                u, z = u.copy(), z.copy()
                u[idx] = _applied_action(final)[idx]
                if "measurement" in final:
                    z[idx] = np.asarray(final["measurement"], dtype=float)[idx]
                else:
                    z[idx] = np.stack([np.asarray(info["final_obs"][i], dtype=float) for i in idx])
            feed = ~terminated
        else:
            # NEXT_STEP: rows that ended at the previous step start their new episode now (their action is ignored)
            restarted = self._prev_done
            z_new = z
            feed = ~terminated & ~restarted
        self._step_all(u, np.where(feed[:, None], z, np.nan))
        self._valid = ~terminated | restarted
        if self._same_step and done.any():
            info = dict(info)
            self._on_final(info, done)
        if restarted.any():
            self._reset_rows(z_new, restarted)
        self._prev_done = done
        return obs, reward, terminated, truncated, self._info(info, restarted)

    def _on_final(self, info: dict, done: np.ndarray) -> None:
        """SAME_STEP hook: called with the step's info (a copy) after the ending rows' last estimator step and
        before their restart (subclasses may rewrite ``info["final_obs"]``)."""

    def _info(self, info, restarted) -> dict:
        info = dict(info)
        info["estimates"] = self.estimates
        info["estimates_valid"] = self._valid.copy()
        info["estimates_restarted"] = np.array(restarted, dtype=bool, copy=True)
        return info


def subscribe(env, name: str, estimator: Estimator, reset_kwargs: ResetKwargs | None = None):
    """Subscribe ``estimator`` as ``name`` to ``env`` and return the subscription wrapper.

    An env that is already a subscription wrapper gets the new subscriber; any other
    env is wrapped (:class:`EstimatorSubscriptionVector` for a vector env,
    :class:`EstimatorSubscription` otherwise).
    """
    if isinstance(env, _Subscriptions):
        return env.subscribe(name, estimator, reset_kwargs)
    cls = EstimatorSubscriptionVector if isinstance(env, VectorEnv) else EstimatorSubscription
    return cls(env, {name: estimator}, None if reset_kwargs is None else {name: reset_kwargs})
