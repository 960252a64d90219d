"""Stable-Baselines3 ``VecEnv`` fed by a native Gymnasium vector env (optional: ``pip install ".[rl]"``).

::

    from stable_baselines3 import PPO
    from estimators.rl.sb3 import SB3VecEnv, make_sb3_vec_env

    venv = make_sb3_vec_env("VehicleExcitation-v0", num_envs=16, horizon=8.0)   # one batched estimator inside
    model = PPO("MlpPolicy", venv).learn(10_000)

SB3's ``VecEnv`` contract returns the *new* episode's first observation on the step that ends an episode
and the last one in ``infos[i]["terminal_observation"]`` (``infos[i]["TimeLimit.truncated"]`` for a
truncation): Gymnasium's ``SAME_STEP`` autoreset, which the task vector envs (and
:class:`~estimators.rl.wrappers.BeliefObservationVector` over them) provide, so :func:`make_sb3_vec_env`
builds them with ``autoreset_mode=SAME_STEP``. ``VecEnv.seed(s)`` seeds row ``i`` with ``s + i`` at the
next reset, as SB3's own ``DummyVecEnv`` does. The infos of ending rows also carry the task's episode
summary (``identified_at``, ``rel_error`` ... of the last step, as Python scalars).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("estimators.rl.sb3 needs stable-baselines3: pip install \".[rl]\"") from exc

__all__ = ["SB3VecEnv", "make_sb3_vec_env"]

_SUMMARY_KEYS = ("identified_at", "rel_error", "rel_std", "termination_reason", "lateral_error", "progress")


def _scalar(x):
    if isinstance(x, dict):
        return {k: _scalar(v) for k, v in x.items()}
    if isinstance(x, (np.floating, float)):
        return None if np.isnan(x) else float(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x.item() if isinstance(x, np.generic) else x


class SB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over a Gymnasium vector env with ``SAME_STEP`` autoreset (see the module docstring)."""

    def __init__(self, venv: gym.vector.VectorEnv) -> None:
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.SAME_STEP:
            raise ValueError(f"SB3VecEnv needs a vector env with autoreset_mode=SAME_STEP, got {mode!r}")
        self.venv = venv
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self):
        seed = self._seeds[0] if self._seeds and self._seeds[0] is not None else None
        obs, _ = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)

    def step_wait(self):
        obs, rew, term, trunc, info = self.venv.step(self._actions)
        dones = np.asarray(term, dtype=bool) | np.asarray(trunc, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final = info.get("final_info", {})
            for i in np.flatnonzero(dones):
                d = infos[i]
                d["terminal_observation"] = np.asarray(info["final_obs"][i])
                d["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
                for k in _SUMMARY_KEYS:
                    if k in final:
                        v = final[k]
                        d[k] = _scalar({n: a[i] for n, a in v.items()} if isinstance(v, dict) else v[i])
        return obs, np.asarray(rew, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv, attr_name, None)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError("SB3VecEnv runs one batched env: per-env attributes cannot be set")

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise AttributeError("SB3VecEnv runs one batched env: per-env methods cannot be called")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


def make_sb3_vec_env(env_id: str, num_envs: int, belief: str | None = None,
                     belief_kwargs: dict[str, Any] | None = None, **env_kwargs: Any) -> SB3VecEnv:
    """The native vector task ``env_id`` (``SAME_STEP`` autoreset) as an SB3 ``VecEnv``; ``belief="dukf"``
    wraps it in :class:`~estimators.rl.wrappers.BeliefObservationVector` first (the adaptation benchmark)."""
    import estimators  # noqa: F401  (registers the tasks)

    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
    if belief is not None:
        from .wrappers import BeliefObservationVector

        venv = BeliefObservationVector(venv, estimator=belief, **(belief_kwargs or {}))
    return SB3VecEnv(venv)

