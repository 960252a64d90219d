"""Reference policies for the excitation task and their evaluation on held-out episodes.

A policy here is a callable ``policy(obs (N, no), t (N,)) -> actions (N, 2)`` in the task's normalised
action space; ``t`` is each row's episode time (``info["t"]``), so open-loop excitations are policies too.

* :class:`ConstantPolicy` -- one fixed action (default ``[0.5, 0]``: half the lateral limit, speed held);
* :class:`RandomPolicy` -- uniform random actions (seeded);
* :class:`ProfilePolicy` -- a built-in input profile (``sine-steer``, ``multisine``, ...) replayed open
  loop: its steering divided by the task's ``delta_max`` at the profile's planned speed, its planned
  acceleration divided by ``max_longitudinal_acceleration`` (the profile's speed cycle, steering at the
  lateral limit: exactly what the profile drives, through the task's action map);
* :class:`~estimators.apps.rl.cma_policy.SpeedBandPolicy`, :class:`~estimators.apps.rl.cma_policy.MultisinePolicy` --
  the CMA-ES-optimised parametric excitations.

:func:`evaluate` runs one episode per row of the native vector task (``reset(seed=s)``: row ``i`` is the
vehicle and noise of seed ``s + i``, the same for every policy) and returns an :class:`Evaluation`.
"""

from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import gymnasium as gym
import numpy as np

from vehicle_env.profiles import make_profile


__all__ = ["ConstantPolicy", "RandomPolicy", "ProfilePolicy", "Evaluation", "evaluate", "median_time",
           "reference_policies", "HELD_OUT_SEED_BASE"]

#: held-out evaluation seeds are ``>= HELD_OUT_SEED_BASE`` (``rl-bench``: ``HELD_OUT_SEED_BASE + 1000 seed + i``);
#: training never uses them
HELD_OUT_SEED_BASE = 1_000_000

Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]


class ConstantPolicy:
    """The same normalised action every step."""

    def __init__(self, action=(0.5, 0.0)) -> None:
        self.action = np.clip(np.asarray(action, dtype=np.float32), -1, 1)
        if self.action.shape != (2,):
            raise ValueError(f"action must be [steer, accel], got {action!r}")

    def __call__(self, obs, t):
        return np.broadcast_to(self.action, (len(t), 2)).copy()


class RandomPolicy:
    """Uniform random actions in ``[-1, 1]^2``, from ``numpy.random.default_rng(seed)``."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs, t):
        return self.rng.uniform(-1.0, 1.0, (len(t), 2)).astype(np.float32)


class ProfilePolicy:
    """A built-in profile (:func:`vehicle_env.profiles.make_profile`) as an open-loop policy of the task.

    Args:
        name: profile name (``"sine-steer"``, ``"multisine"``, ...).
        core: the task's core (``env.unwrapped.core``): model, ``dt``, horizon, the action map's limits.
        seed: the profile's seed (multisine phases).
    """

    def __init__(self, name: str, core, seed: int = 0) -> None:
        prof = make_profile(name, core.model_name, params=core.params, duration=core.horizon, seed=seed,
                            dt=core.dt, lateral_accel=core.a_lat_max)
        self.name = name
        self.dt = core.dt
        delta = prof.u[:, -1] if core.model_name == "four-wheel" else prof.u[:, 0]
        v = np.maximum(prof.signals["v_ref"], 1.0)
        L = core.params.lf + core.params.lr
        delta_max = np.minimum(core.max_steer, np.arctan(L * core.a_lat_max / v**2))
        a = prof.signals["a_ref"] if "a_ref" in prof.signals else prof.u[:, 1]
        self.actions = np.clip(np.stack([delta / delta_max, a / core.a_long_max], axis=1), -1, 1).astype(np.float32)

    def __call__(self, obs, t):
        k = np.clip(np.floor(np.asarray(t) / self.dt + 1e-9).astype(np.int64), 0, len(self.actions) - 1)
        return self.actions[k]


def reference_policies(core, seed: int = 0) -> dict[str, Policy]:
    """The baselines of ``rl-bench`` by name: ``constant``, ``random`` (seeded ``seed``), ``sine-steer``
    and ``multisine`` (phases seeded ``seed``) for the task whose core is ``core`` (``env.unwrapped.core``)."""
    return {"constant": ConstantPolicy(), "random": RandomPolicy(seed),
            "sine-steer": ProfilePolicy("sine-steer", core), "multisine": ProfilePolicy("multisine", core, seed=seed)}


class Evaluation(NamedTuple):
    """One episode per row: ``returns (N,)``, ``identified_at (N,)`` (s; NaN = not within the horizon),
    ``final_rel_error (N, k)``, ``final_rel_std (N, k)``, ``outside_limits (N,)`` (fraction of the steps with
    a penalty), ``terminated (N,)``, ``wall_s``."""

    returns: np.ndarray
    identified_at: np.ndarray
    final_rel_error: np.ndarray
    final_rel_std: np.ndarray
    outside_limits: np.ndarray
    terminated: np.ndarray
    wall_s: float

    def summary(self, policy: str) -> dict[str, Any]:
        """The record ``rl-bench`` prints for one policy."""
        med = median_time(self.identified_at)
        err = np.abs(self.final_rel_error)
        return {
            "policy": policy,
            "episodes": int(self.returns.size),
            "mean_return": float(self.returns.mean()),
            "std_return": float(self.returns.std()),
            "median_identified_at_s": med,
            "identified_fraction": float(np.mean(np.isfinite(self.identified_at))),
            "median_final_abs_rel_error": float(np.median(err.max(axis=1))),
            "final_within_2std": float(np.mean(err <= 2 * self.final_rel_std)),
            "outside_limits_fraction": float(self.outside_limits.mean()),
            "terminated_fraction": float(self.terminated.mean()),
            "eval_wall_s": self.wall_s,
        }


def median_time(times: np.ndarray) -> float | None:
    """Median of times where NaN (never) counts as +inf; ``None`` when the median is never."""
    t = np.where(np.isnan(times), np.inf, np.asarray(times, dtype=float))
    m = float(np.median(t))
    return None if not np.isfinite(m) else m


def evaluate(policy: Policy, episodes: int, seed: int, env_id: str = "VehicleExcitation-v0",
             env: Any = None, **env_kwargs: Any) -> Evaluation:
    """Run ``policy`` for one episode in each of ``episodes`` rows of the native vector task seeded ``seed``.

    Pass ``env`` (a native vector env with ``num_envs == episodes``) to reuse one; otherwise it is made
    with ``env_kwargs`` and closed afterwards.
    """
    own = env is None
    if own:
        env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point", **env_kwargs)
    if env.num_envs != episodes:
        raise ValueError(f"env has num_envs={env.num_envs}, expected {episodes}")
    start = time.perf_counter()
    try:
        obs, info = env.reset(seed=seed)
        N = episodes
        ret = np.zeros(N)
        outside = np.zeros(N)
        steps = np.zeros(N)
        active = np.ones(N, dtype=bool)
        names = list(info["rel_error"])
        ida = np.full(N, np.nan)
        err = np.zeros((N, len(names)))
        sd = np.zeros((N, len(names)))
        term = np.zeros(N, dtype=bool)
        t = info["t"]
        while active.any():
            obs, r, te, tr, info = env.step(policy(obs, t))
            t = info["t"]
            ret += np.where(active, r, 0.0)
            outside += active & (info["penalty"] > 0)
            steps += active
            done = active & (te | tr)
            if done.any():
                ida[done] = info["identified_at"][done]
                err[done] = np.stack([info["rel_error"][n][done] for n in names], axis=1)
                sd[done] = np.stack([info["rel_std"][n][done] for n in names], axis=1)
                term[done] = te[done]
                active &= ~done
    finally:
        if own:
            env.close()
    return Evaluation(ret, ida, err, sd, outside / np.maximum(steps, 1), term, time.perf_counter() - start)
