"""Gymnasium registration of the vehicle environments.

``import vehicle_env`` calls :func:`register_envs`, after which::

    env = gym.make("FourWheelVehicle-v0", sensor="imu")
    envs = gym.make_vec("FourWheelVehicle-v0", num_envs=1024, vectorization_mode="vector_entry_point")

work (``gym.make("vehicle_env:FourWheelVehicle-v0")`` imports the package itself).

Truncation: the specs carry ``max_episode_steps`` (the models' table
:data:`~vehicle_env.models.spec.MODELS`: 3000 four-wheel, 1000 kinematic), so ``gym.make`` adds gymnasium's ``TimeLimit`` (overridable with
``gym.make(id, max_episode_steps=...)``); the single-env entry points are small
factories that build the env with ``max_episode_steps=None`` (no internal
limit) so that only one limit applies. ``gym.make_vec`` in
``"vector_entry_point"`` mode passes the limit to the native vector env.

Note: gymnasium >= 1.0 no longer loads ``gymnasium.envs`` entry-point plugins
(``load_plugin_envs`` was removed), so the entry point declared in
``pyproject.toml`` is inert there; :func:`register_envs` still takes no
arguments, so it is harmless.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from .envs.four_wheel import FourWheelVehicleEnv
from .envs.kinematic import KinematicBicycleEnv
from .models.spec import ENV_IDS, MODELS

__all__ = ["register_envs", "make_four_wheel_env", "make_kinematic_env"]


def make_four_wheel_env(**kwargs: Any) -> FourWheelVehicleEnv:
    """``gym.make`` entry point: the env without internal truncation (``TimeLimit`` does it)."""
    kwargs.setdefault("max_episode_steps", None)
    return FourWheelVehicleEnv(**kwargs)


def make_kinematic_env(**kwargs: Any) -> KinematicBicycleEnv:
    """``gym.make`` entry point: the env without internal truncation (``TimeLimit`` does it)."""
    kwargs.setdefault("max_episode_steps", None)
    return KinematicBicycleEnv(**kwargs)


make_four_wheel_env.metadata = FourWheelVehicleEnv.metadata  # type: ignore[attr-defined]
make_kinematic_env.metadata = KinematicBicycleEnv.metadata  # type: ignore[attr-defined]

#: model name -> (entry point, vector entry point)
_ENTRY_POINTS = {
    "four-wheel": ("vehicle_env.registration:make_four_wheel_env",
                   "vehicle_env.envs.four_wheel:FourWheelVehicleVectorEnv"),
    "kinematic": ("vehicle_env.registration:make_kinematic_env",
                  "vehicle_env.envs.kinematic:KinematicBicycleVectorEnv"),
}


def register_envs(*_: Any, **__: Any) -> None:
    """Register the ids of :data:`~vehicle_env.models.spec.ENV_IDS` with gymnasium, each with its model's
    ``max_episode_steps`` (idempotent: already registered ids are skipped)."""
    for model, (entry, vector_entry) in _ENTRY_POINTS.items():
        env_id = ENV_IDS[model]
        if env_id in gym.envs.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=entry,
            vector_entry_point=vector_entry,
            max_episode_steps=MODELS[model].max_episode_steps,
        )
