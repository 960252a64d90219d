"""Stable-Baselines3 ``VecEnv`` fed by a native Gymnasium vector env (optional: ``pip install ".[rl]"``).

::

    from stable_baselines3 import PPO
    from estimators.apps.rl.sb3 import SB3VecEnv, make_sb3_vec_env

    venv = make_sb3_vec_env("VehicleExcitation-v0", num_envs=16, horizon=8.0)   # one batched estimator inside
    model = PPO("MlpPolicy", venv).learn(10_000)

SB3's ``VecEnv`` contract returns the *new* episode's first observation on the step that ends an episode
and the last one in ``infos[i]["terminal_observation"]`` (``infos[i]["TimeLimit.truncated"]`` for a
truncation): Gymnasium's ``SAME_STEP`` autoreset, which the task vector envs (and
:class:`~estimators.apps.rl.wrappers.BeliefObservationVector` over them) provide, so :func:`make_sb3_vec_env`
builds them with ``autoreset_mode=SAME_STEP``. ``VecEnv.seed(s)`` seeds row ``i`` with ``s + i`` at the
next reset, as SB3's own ``DummyVecEnv`` does. The infos of ending rows also carry the task's episode
summary (``identified_at``, ``rel_error`` ... of the last step, as Python scalars).

:class:`LearningCurve` is an SB3 callback that evaluates the policy (deterministic,
:func:`deterministic_policy`) on fixed held-out episodes at checkpoints during ``model.learn``::

    curve = LearningCurve(every=50_000, episodes=32, seed=HELD_OUT_SEED_BASE, horizon=20.0)
    model.learn(1_000_000, callback=curve)
    curve.rows      # one record per checkpoint: timesteps, mean_return, identified_fraction, ...
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable

import gymnasium as gym
from gymnasium.vector import AutoresetMode
import numpy as np

from .baselines import evaluate
from .wrappers import BeliefObservationVector


try:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("estimators.apps.rl.sb3 needs stable-baselines3: pip install \".[rl]\"") from exc

__all__ = ["SB3VecEnv", "make_sb3_vec_env", "deterministic_policy", "LearningCurve"]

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
    wraps it in :class:`~estimators.apps.rl.wrappers.BeliefObservationVector` first (the adaptation benchmark)."""
    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
    if belief is not None:
        venv = BeliefObservationVector(venv, estimator=belief, **(belief_kwargs or {}))
    return SB3VecEnv(venv)



def deterministic_policy(model) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """An SB3 model as a policy of :func:`~estimators.apps.rl.baselines.evaluate`: ``model.predict(obs,
    deterministic=True)`` (the action distribution's mode; no exploration noise, no random numbers drawn)."""

    def policy(obs, t):
        return model.predict(obs, deterministic=True)[0]

    return policy


class LearningCurve(BaseCallback):
    """Evaluate the policy being trained on the same held-out episodes at checkpoints of ``model.learn``.

    The checkpoints are the start of training (0 steps), the start of the first rollout at or after every
    multiple of ``every`` environment steps, and the end of training. SB3's on-policy algorithms change
    the policy only between rollouts, so the policy evaluated at a checkpoint is exactly the one trained
    on ``timesteps`` steps (a multiple of ``n_steps * n_envs``; the rows record it). The evaluation is
    :func:`~estimators.apps.rl.baselines.evaluate` of :func:`deterministic_policy` on ``episodes`` rows of a
    separate native vector task reset with ``seed`` (row ``i``: seed ``seed + i``); it draws no random
    numbers of the training, so training with or without the callback gives the same model.

    Args:
        every: environment steps between checkpoints; ``0`` evaluates only at the start and the end.
        episodes: held-out episodes per evaluation.
        seed: the held-out set's first seed (use seeds ``>= HELD_OUT_SEED_BASE``).
        env_id: the task; ``env_kwargs`` its keywords (the same as training's, e.g. ``horizon``).
        progress: called with one line per checkpoint (e.g. ``print``).

    Attributes:
        rows: one dict per checkpoint: ``timesteps``, the :meth:`~estimators.apps.rl.baselines.Evaluation.summary`
            fields (``mean_return``, ``identified_fraction``, ``median_identified_at_s``,
            ``outside_limits_fraction`` ...), ``train_wall_s`` / ``train_cpu_s`` (training time so far,
            evaluations excluded; CPU time of the whole process, i.e. of all of torch's threads),
            ``eval_cpu_s`` and ``loadavg_1min``.
        evaluations: the :class:`~estimators.apps.rl.baselines.Evaluation` of every checkpoint.
    """

    def __init__(self, every: int, episodes: int, seed: int, env_id: str = "VehicleExcitation-v0",
                 progress: Callable[[str], None] | None = None, **env_kwargs: Any) -> None:
        super().__init__(verbose=0)
        if int(every) < 0:
            raise ValueError(f"every must be >= 0 environment steps, got {every!r}")
        if int(episodes) < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes!r}")
        self.every, self.episodes, self.seed = int(every), int(episodes), int(seed)
        self.env_id, self.env_kwargs, self.progress = env_id, env_kwargs, progress
        self.rows: list[dict[str, Any]] = []
        self.evaluations: list = []
        self._env = None
        self._next = 0
        self._eval_wall = self._eval_cpu = 0.0
        self._wall0 = self._cpu0 = 0.0
        self._total = 0

    def _on_training_start(self) -> None:
        self._env = gym.make_vec(self.env_id, num_envs=self.episodes, vectorization_mode="vector_entry_point",
                                 **self.env_kwargs)
        self._total = int(self.locals.get("total_timesteps", 0))
        self._wall0, self._cpu0 = time.perf_counter(), time.process_time()
        self._eval_wall = self._eval_cpu = 0.0
        self._next = self.num_timesteps
        self._checkpoint()

    def _on_rollout_start(self) -> None:
        if self.num_timesteps >= self._next:
            self._checkpoint()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        try:
            if not self.rows or self.rows[-1]["timesteps"] != self.num_timesteps:
                self._checkpoint()
        finally:
            self._env.close()
            self._env = None

    def _checkpoint(self) -> None:
        w0, c0 = time.perf_counter(), time.process_time()
        ev = evaluate(deterministic_policy(self.model), self.episodes, self.seed, env=self._env)
        w1, c1 = time.perf_counter(), time.process_time()
        row = {"timesteps": int(self.num_timesteps),
               "train_wall_s": w0 - self._wall0 - self._eval_wall,
               "train_cpu_s": c0 - self._cpu0 - self._eval_cpu}
        row.update(ev.summary("ppo"))
        row["eval_cpu_s"] = c1 - c0
        row["loadavg_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        self._eval_wall += w1 - w0
        self._eval_cpu += c1 - c0
        self.rows.append(row)
        self.evaluations.append(ev)
        if self.every > 0:
            while self._next <= self.num_timesteps:
                self._next += self.every
        else:
            self._next = np.iinfo(np.int64).max
        if self.progress is not None:
            t = row["median_identified_at_s"]
            total = f" / {self._total}" if self._total else ""
            self.progress(f"  {row['timesteps']:>8}{total} steps ({row['train_wall_s']:.0f} s wall, "
                          f"{row['train_cpu_s']:.0f} CPU s training): return {row['mean_return']:7.2f}, "
                          f"identified {row['identified_fraction']:4.0%}, median "
                          f"{'never' if t is None else f'{t:.2f} s'}, outside limits "
                          f"{row['outside_limits_fraction']:.1%}")
