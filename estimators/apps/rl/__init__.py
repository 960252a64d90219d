"""RL tasks on the vehicle environments: active identification and path tracking with hidden parameters.

``import estimators.apps.rl`` registers the task ids with Gymnasium (:func:`register_tasks`)::

    env = gym.make("VehicleExcitation-v0")            # four-wheel, estimator inside, information reward
    env = gym.make("KinematicExcitation-v0")          # kinematic bicycle, the same task
    env = gym.make("VehicleTracking-v0")              # follow a path and speed with a randomised vehicle
    venv = gym.make_vec("VehicleExcitation-v0", num_envs=256, vectorization_mode="vector_entry_point")

(``gym.make("estimators.apps.rl:VehicleExcitation-v0")`` imports the package itself.) ``import estimators``
(the filters) does not: the tasks are an application of the library. The ``gymnasium.envs`` entry point in
``pyproject.toml`` names :func:`register_tasks` for the tools that read it; Gymnasium >= 1.0 no longer loads
those entry points itself (as for :func:`vehicle_env.registration.register_envs`). The tasks live on the
estimators' side of the layering because the excitation task holds an estimator; ``vehicle_env`` knows
nothing of them. :mod:`.wrappers` has ``BeliefObservation`` (the estimator's belief in the observation: the
adaptation benchmark), :mod:`.baselines` the reference policies and their evaluation, :mod:`.cma_policy` a
CMA-ES-optimised excitation, :mod:`.sb3` the Stable-Baselines3 ``VecEnv`` adapter.

Each task's episode length is its ``horizon`` argument (internal truncation), so the specs carry no
``max_episode_steps`` (``gym.make(id, max_episode_steps=...)`` still adds a ``TimeLimit``).
"""

from __future__ import annotations

from importlib import import_module as _import_module

import gymnasium as gym

__all__ = ["register_tasks", "TASK_IDS", "BeliefObservation", "BeliefObservationVector", "belief_features"]

#: names of :mod:`.wrappers`, imported on first access (registering the ids needs only gymnasium)
_WRAPPERS = ("BeliefObservation", "BeliefObservationVector", "belief_features")


def __getattr__(name: str):
    if name in _WRAPPERS:
        value = getattr(_import_module(f"{__name__}.wrappers"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

#: id -> (single entry point, vector entry point)
_SPECS = {
    "VehicleExcitation-v0": ("estimators.apps.rl.excitation:VehicleExcitationEnv",
                             "estimators.apps.rl.excitation:VehicleExcitationVectorEnv"),
    "KinematicExcitation-v0": ("estimators.apps.rl.excitation:KinematicExcitationEnv",
                               "estimators.apps.rl.excitation:KinematicExcitationVectorEnv"),
    "VehicleTracking-v0": ("estimators.apps.rl.tracking:VehicleTrackingEnv",
                           "estimators.apps.rl.tracking:VehicleTrackingVectorEnv"),
}
TASK_IDS = tuple(_SPECS)


def register_tasks(*_, **__) -> None:
    """Register :data:`TASK_IDS` with Gymnasium (idempotent; an entry point's loader may pass arguments)."""
    for env_id, (entry, vector_entry) in _SPECS.items():
        if env_id not in gym.envs.registry:
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry)


register_tasks()
