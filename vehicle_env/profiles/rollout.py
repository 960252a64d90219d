"""Drive an environment with a profile: :func:`rollout`.

The environment is used only through the public Gymnasium API (``gym.make``,
``reset``, ``step``) and its documented info keys (``info["state"]``,
``info["params"]``, ``info["t"]``, ``info["applied_action"]``,
``info["pose"]``, ``info["termination_reason"]``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from ..models.spec import model_info
from .base import MODEL_INPUTS


class Rollout(NamedTuple):
    """One episode of an environment driven by a profile.

    Arrays are aligned on the ``T`` steps: step ``k`` applied ``u[k]`` over
    ``[t[k] - dt, t[k]]`` and produced the observation ``z[k]`` of the true state
    ``x[k]`` *after* the step (so an estimator predicts with ``u[k]`` and then
    updates with ``z[k]``).

    Attributes: ``t (T,)`` time after each step (s); ``u (T, nu)`` applied
    (clipped) actions; ``z (T, nz)`` observations; ``x (T, nx)`` true states;
    ``pose (T, 3)`` planar pose ``[X, Y, psi]``; ``x0 (nx,)`` initial true state;
    ``z0 (nz,)`` the observation returned by ``reset``; ``params`` the true
    parameters (dict name -> float); ``terminated``, ``truncated`` (bool) and
    ``reason`` (str, empty if the episode ran to the end of the profile);
    ``profile_name``; ``dt``.
    """

    t: np.ndarray
    u: np.ndarray
    z: np.ndarray
    x: np.ndarray
    pose: np.ndarray
    x0: np.ndarray
    z0: np.ndarray
    params: dict
    terminated: bool
    truncated: bool
    reason: str
    profile_name: str
    dt: float

    @property
    def n_steps(self) -> int:
        return int(self.t.shape[0])


def rollout(env_or_id: Any, profile, seed: int | None = 0, steps: int | None = None, initial_state=None,
            **env_kwargs: Any) -> Rollout:
    """Run ``profile`` through an environment and collect the episode.

    Args:
        env_or_id: an env id (``"FourWheelVehicle-v0"``, ``"KinematicBicycle-v0"``), built with
            ``gym.make(env_or_id, **env_kwargs)`` (``max_episode_steps`` defaults to the number of steps, so
            the profile is not cut by the registered limit; without ``steps`` the id must be one of
            :data:`~vehicle_env.models.spec.ENV_IDS`, whose model's ``dt`` sets the number of steps), or a
            ``gymnasium.Env`` instance (``env_kwargs`` must then be empty; it is not closed).
        profile: callable ``t -> action`` with ``initial_state`` (e.g. a :class:`Profile`).
        seed: ``reset(seed=seed)``.
        steps: number of steps; default ``round(profile.duration / env.dt)``.
        initial_state: ``(nx,)``; default ``profile.initial_state`` (passed as
            ``reset(options={"initial_state": ...})``).
        **env_kwargs: keywords of ``gym.make`` when ``env_or_id`` is an id.

    Returns:
        Rollout: the episode's arrays.
    """
    own = isinstance(env_or_id, str)
    if own:
        if steps is None:
            dt = env_kwargs.get("dt") or model_info(env_or_id).dt
            steps = int(round(float(profile.duration) / float(dt)))
        env_kwargs.setdefault("max_episode_steps", int(steps) + 1)  # finishing the profile is not a truncation
        env = gym.make(env_or_id, **env_kwargs)
    else:
        if env_kwargs:
            raise ValueError(f"env_kwargs {sorted(env_kwargs)} given with an env instance; configure the env instead")
        env = env_or_id
    try:
        nu = int(np.prod(env.action_space.shape))
        pmodel = getattr(profile, "model", None)
        if pmodel in MODEL_INPUTS and len(MODEL_INPUTS[pmodel]) != nu:
            raise ValueError(f"profile {getattr(profile, 'name', profile)!r} is a {pmodel} profile "
                             f"({len(MODEL_INPUTS[pmodel])} inputs) but the environment takes {nu} inputs")
        dt = float(getattr(env.unwrapped, "dt"))
        if steps is None:
            steps = int(round(float(profile.duration) / dt))
        steps = int(steps)
        if steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        x0 = profile.initial_state if initial_state is None else initial_state
        options = None if x0 is None else {"initial_state": np.asarray(x0, dtype=float)}
        z0, info = env.reset(seed=seed, options=options)
        x_init = np.asarray(info["state"], dtype=float).copy()
        params = dict(info["params"])
        t, u, z, x, pose = [], [], [], [], []
        terminated = truncated = False
        reason = ""
        t_now = float(info["t"])
        for _ in range(steps):
            action = np.asarray(profile(t_now), dtype=float)
            obs, _, terminated, truncated, info = env.step(action)
            t_now = float(info["t"])
            t.append(t_now)
            u.append(np.asarray(info["applied_action"], dtype=float))
            z.append(np.asarray(obs, dtype=float))
            x.append(np.asarray(info["state"], dtype=float))
            pose.append(np.asarray(info.get("pose", np.full(3, np.nan)), dtype=float))
            if terminated or truncated:
                reason = str(info.get("termination_reason", "")) or ("truncated by the time limit" if truncated
                                                                     else "terminated")
                break
    finally:
        if own:
            env.close()
    return Rollout(np.array(t), np.array(u), np.array(z), np.array(x), np.array(pose), x_init,
                   np.asarray(z0, dtype=float), params, bool(terminated), bool(truncated), reason,
                   str(getattr(profile, "name", "")), dt)
