r"""Profiles recorded from highway-env scenarios.

A scenario (``highway-v0``, ``merge-v0``, ``roundabout-v0``, ``intersection-v0``,
``racetrack-v0``, ``u-turn-v0``) is simulated, seeded, with its ego vehicle driven
by highway-env's own behaviour, and the ego's *applied* steering angle,
acceleration and kinematic state are recorded at every simulation step
(``frequency`` Hz, default 20). The recording is then converted to the inputs of
our models on the estimation environment's grid ``dt``.

Ego behaviours (``behaviour=``):

* ``"idm"`` (default): the ego is replaced by highway-env's ``IDMVehicle`` at the
  same state, route and target speed (IDM longitudinal control and MOBIL lane
  changes, lane-following steering controller). Works for every scenario,
  including ``racetrack-v0`` whose ego is a bare continuous-action ``Vehicle``.
* ``"planner"``: the scenario's own ``ControlledVehicle``/``MDPVehicle`` keeps
  driving on its low-level controllers (lane keeping at its target speed, action
  ``IDLE``). Not available for an ego that has no planner (racetrack).
* ``policy=callable``: any policy ``obs -> action`` of the scenario's Gymnasium
  action space (discrete or continuous) is applied through ``env.step``.

What is recorded. highway-env's ``Vehicle.step(dt)`` is a kinematic bicycle with
``lf = lr = LENGTH / 2`` (2.5 m) integrated by explicit Euler::

    beta = atan(tan(delta) / 2)
    position += speed [cos(heading + beta), sin(heading + beta)] dt
    heading  += speed sin(beta) / (LENGTH / 2) dt
    speed    += acceleration dt

i.e. exactly our kinematic model's equations with ``lf = lr = 2.5`` (same
``beta`` convention: the CG velocity direction is ``heading + beta``; highway-env's
``heading`` is the body heading, its ``position`` the body centre = CG here; note
that its ``Vehicle.velocity`` property ignores ``beta``, so we never use it), but
Euler instead of RK4. The action is recorded *after* the step (highway-env clips
it in place during the step: speed limits, crash override) and the state
*before* it, so sample ``i`` is ``(t_i, delta_i, a_i, x_i, y_i, psi_i, v_i)`` and
``u_i`` is held over ``[t_i, t_i + 1/frequency)``.

Conversion to model inputs: :func:`vehicle_env.profiles.conversion.convert`
(generic for any raw ``[delta, a]`` recording: steering of the same path
curvature for the simulated vehicle's ``lf, lr``, window averages onto the
model's ``dt``, and the four-wheel driver's slips; a scenario in which the ego
stops is truncated where the four-wheel model stops being valid).

Failure modes: an unknown scenario raises ``ValueError`` listing the valid ones;
a crash, the ego leaving the road, or the scenario ending (arrival, end of the
merge) truncates the profile and says why in ``metadata["truncated_reason"]``; an
ego whose applied steering/acceleration highway-env cannot provide (no
``action`` dict, a ``BicycleVehicle`` whose dynamics are not a kinematic bicycle,
a ``"planner"`` request for an ego without planner) raises
:class:`HighwayProfileError` instead of producing a wrong profile.

Reproducibility: highway-env's ``intersection-v0`` overwrites class attributes of
``IDMVehicle`` (``DISTANCE_WANTED``, ``COMFORT_ACC_MAX/MIN``) at every reset, so in
one process the result of a scenario would depend on whether intersection-v0 ran
before; :func:`simulate_scenario` restores the library defaults before and after
every simulation.

Caching: the raw recording (not the conversion, which is cheap and depends on the
vehicle) is stored as NPZ under the project's cache folder (:func:`vehicle_env.cache.cache_root`:
``$VEHICLE_ESTIMATION_CACHE``, else ``$XDG_CACHE_HOME/vehicle-estimation``, else
``~/.cache/vehicle-estimation``)/``highway/``, keyed by scenario, seed, duration,
frequency, behaviour and a hash of the config; a run is reproducible without
re-simulating. Recordings driven by a user policy are not cached.

Identifiability by scenario (measured, ``docs/scenarios.md``; kinematic ``theta = [lf, lr]``, four-wheel
``[m, Cx, Cy]`` with ``lf, lr`` known). All four-wheel forces are divided by ``m`` and ``J ~ m``, so the
dynamics see ``Cx/m``, ``Cy/m`` and the drag ``CA vx^2 / m``: ``m`` itself only through the drag.

* ``highway-v0``: 20-25 m/s, IDM speed changes: ``m`` (0.5 %, drag) and ``Cx``; ``Cy`` and the kinematic
  ``lf + lr`` only if MOBIL changes lane (seed 1: ~1 %). A straight cruise (seed 3: steering exactly 0)
  leaves ``lf, lr`` and ``Cy`` at their prior (the likelihood does not depend on them).
* ``merge-v0``: 30 m/s, braking and one lane change: ``m``, ``Cx``, ``Cy`` to ~1 %; kinematic wheelbase
  ~2 %, the ``lf/lr`` split not at all.
* ``roundabout-v0``, ``u-turn-v0``, ``intersection-v0``, ``racetrack-v0``: strong steering at 5-16 m/s
  (beyond the linear-tyre range on 2-4 % of the samples, reported): ``Cx/m``, ``Cy/m`` to < 1 % and the
  kinematic wheelbase to < 1 %; ``m`` only weakly (1.4-6.5 %, drag ~0.02-0.06 m/s^2), the ``lf/lr`` split
  weakly (2-13 %: side slip against 0.5 m position noise).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping

import gymnasium as gym
import numpy as np

from .base import Profile
from ..cache import cache_root
from .conversion import HIGHWAY_LENGTH, convert
from ..errors import VehicleEstimationError
from .recorded import load_profile, save_profile

# highway_env is imported in the functions that simulate a scenario (its import time, and it registers its
# own environments).


SCENARIOS: dict[str, str] = {
    "highway-v0": "multi-lane highway traffic at 20-30 m/s",
    "merge-v0": "highway merge with a slower merging vehicle, 30 m/s",
    "roundabout-v0": "roundabout entry, circulation and exit at 8-16 m/s",
    "intersection-v0": "unsignalised four-way intersection crossing/turning",
    "racetrack-v0": "closed race track with sustained curves at ~10 m/s",
    "u-turn-v0": "U-turn on a two-lane road with slower traffic",
}
BEHAVIOURS = ("idm", "planner")
DEFAULT_DURATION = 40.0
DEFAULT_FREQUENCY = 20
_CACHE_VERSION = 2


class HighwayProfileError(VehicleEstimationError):
    """highway-env cannot provide a value the profile needs (wrong ego type, missing action...)."""


def check_scenario(scenario: str) -> str:
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown highway-env scenario {scenario!r}; valid scenarios are {list(SCENARIOS)}")
    return scenario


def cache_dir() -> Path:
    """The subfolder ``highway`` of the project's cache folder (:func:`vehicle_env.cache.cache_root`:
    ``$VEHICLE_ESTIMATION_CACHE``, else ``$XDG_CACHE_HOME/vehicle-estimation``, else ``~/.cache/vehicle-estimation``)."""
    return cache_root() / "highway"


def cache_path(scenario: str, seed: int, duration: float, frequency: int, config: Mapping | None,
               behaviour: str, target_speed: float | None) -> Path:
    key = json.dumps({"scenario": scenario, "seed": int(seed), "duration": float(duration),
                      "frequency": int(frequency), "config": dict(config or {}), "behaviour": behaviour,
                      "target_speed": target_speed, "version": _CACHE_VERSION}, sort_keys=True, default=str)
    h = hashlib.sha256(key.encode()).hexdigest()[:12]
    return cache_dir() / f"{scenario}_seed{int(seed)}_{float(duration):g}s_{int(frequency)}Hz_{h}.npz"


# --- simulation ----------------------------------------------------------------------------------
def _make_env(scenario: str, frequency: int, policy_frequency: int, duration: float, config: Mapping | None,
              own_behaviour: bool = True):
    import highway_env  # noqa: F401  (registers the scenarios)

    cfg = {"simulation_frequency": int(frequency), "policy_frequency": int(policy_frequency),
           # the env's own time limit must not cut the recording: we stop ourselves
           "duration": float(duration) + 2.0 / policy_frequency}
    if own_behaviour:
        # nobody reads the observation when highway-env drives the ego; a cheap one that works with any ego
        # class (TimeToCollision needs an MDPVehicle, OccupancyGrid is slow)
        cfg["observation"] = {"type": "Kinematics"}
    cfg.update(dict(config or {}))
    cfg["simulation_frequency"] = int(frequency)
    return gym.make(scenario, render_mode=None, config=cfg)


#: highway-env's IDM class defaults (highway_env/vehicle/behavior.py); intersection-v0 overwrites them on the
#: class at every reset, which would leak into every later scenario of the process: we restore them.
_IDM_CLASS_DEFAULTS = {"COMFORT_ACC_MAX": 3.0, "COMFORT_ACC_MIN": -5.0, "DISTANCE_WANTED": 5.0 + 5.0}


def _restore_idm_class_defaults() -> None:
    from highway_env.vehicle.behavior import IDMVehicle

    for k, v in _IDM_CLASS_DEFAULTS.items():
        setattr(IDMVehicle, k, v)


def _idle_action(env):
    """A no-op action of the scenario's action space (the IDM ego ignores it)."""
    at = env.unwrapped.action_type
    if hasattr(at, "actions_indexes") and "IDLE" in at.actions_indexes:
        return at.actions_indexes["IDLE"]
    space = env.action_space
    if isinstance(space, gym.spaces.Box):
        return np.zeros(space.shape, dtype=space.dtype)
    if isinstance(space, gym.spaces.Discrete):
        return int(space.start)
    raise HighwayProfileError(f"cannot build a no-op action for the action space {space!r}")


def _install_ego(env, behaviour: str, target_speed: float | None, scenario: str):
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.controller import ControlledVehicle
    from highway_env.vehicle.dynamics import BicycleVehicle

    u = env.unwrapped
    ego = u.vehicle
    if isinstance(ego, BicycleVehicle):
        raise HighwayProfileError(
            f"{scenario}: the ego is a highway-env BicycleVehicle (dynamical model); its steering and acceleration "
            "do not drive a kinematic bicycle, so no kinematic profile can be recorded (use dynamical=False)")
    if behaviour == "planner":
        if not isinstance(ego, ControlledVehicle):
            raise HighwayProfileError(
                f"{scenario}: the ego is a {type(ego).__name__} driven by a continuous action; it has no planner. "
                "Use behaviour='idm' or pass a policy")
        if target_speed is not None:
            ego.target_speed = float(target_speed)
        return ego
    lane = getattr(ego, "target_lane_index", None) or ego.lane_index
    idm = IDMVehicle(u.road, np.array(ego.position, dtype=float), heading=float(ego.heading),
                     speed=float(ego.speed), target_lane_index=lane,
                     target_speed=float(target_speed) if target_speed is not None
                     else getattr(ego, "target_speed", None) or float(ego.speed),
                     route=getattr(ego, "route", None))
    if hasattr(ego, "target_speeds"):  # some observations (TimeToCollision) read the ego's speed grid
        idm.target_speeds = ego.target_speeds
    u.road.vehicles[u.road.vehicles.index(ego)] = idm
    u.controlled_vehicles[u.controlled_vehicles.index(ego)] = idm
    if hasattr(u.action_type, "controlled_vehicle"):
        u.action_type.controlled_vehicle = idm
    return idm


def simulate_scenario(scenario: str, seed: int = 0, duration: float = DEFAULT_DURATION,
                      frequency: int = DEFAULT_FREQUENCY, config: Mapping | None = None,
                      behaviour: str = "idm", policy: Callable | None = None,
                      target_speed: float | None = None) -> Profile:
    """Run ``scenario`` and record the ego (no cache). Returns the raw recording.

    The raw recording is a kinematic :class:`Profile` with ``dt = 1/frequency``,
    ``u = [delta, a]`` as applied by highway-env, ``initial_state = [x0, y0,
    heading0, speed0]`` and signals ``x, y, psi, v`` (state at each ``t_i``
    before the step) plus ``x_end`` etc. in the metadata. A crash, the ego
    leaving the road or the scenario ending truncate it
    (``metadata["truncated_reason"]``).
    """
    check_scenario(scenario)
    if behaviour not in BEHAVIOURS:
        raise ValueError(f"unknown behaviour {behaviour!r}; valid behaviours are {list(BEHAVIOURS)} "
                         "(or pass policy=)")
    if int(frequency) != frequency or frequency < 1:
        raise ValueError(f"frequency must be a positive integer number of Hz, got {frequency!r}")
    frequency = int(frequency)
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if policy is not None and not callable(policy):
        raise ValueError(f"policy must be a callable obs -> action, got {policy!r}")
    n_target = int(round(duration * frequency))
    pf = 1
    if policy is not None:
        from highway_env.envs.common.abstract import AbstractEnv  # noqa: F401

        pf = int((config or {}).get("policy_frequency", 5 if frequency % 5 == 0 else 1))
    if frequency % pf:
        raise ValueError(f"policy_frequency {pf} must divide the simulation frequency {frequency}")
    _restore_idm_class_defaults()
    env = _make_env(scenario, frequency, pf, duration, config, own_behaviour=policy is None)
    try:
        obs, _ = env.reset(seed=int(seed))
        ego = env.unwrapped.vehicle if policy is not None else _install_ego(env, behaviour, target_speed, scenario)
        if policy is not None and type(ego).__name__ == "BicycleVehicle":
            raise HighwayProfileError(f"{scenario}: the ego is a BicycleVehicle; not a kinematic bicycle")
        if not isinstance(getattr(ego, "action", None), dict):
            raise HighwayProfileError(f"{scenario}: the ego {type(ego).__name__} has no action dict; highway-env "
                                      "cannot provide its applied steering and acceleration")
        rec: list[tuple] = []
        stop: dict[str, Any] = {}
        x_end = [None]
        orig_step = ego.step

        def hook(dt):
            if stop or len(rec) >= n_target:
                orig_step(dt)
                return
            if ego.crashed:
                stop["reason"] = f"ego crashed at t={len(rec) / frequency:.2f} s"
                orig_step(dt)
                return
            if not ego.on_road:
                stop["reason"] = f"ego left the road at t={len(rec) / frequency:.2f} s"
                orig_step(dt)
                return
            pre = (float(ego.position[0]), float(ego.position[1]), float(ego.heading), float(ego.speed))
            orig_step(dt)
            act = ego.action
            try:
                d, a = float(act["steering"]), float(act["acceleration"])
            except (KeyError, TypeError, ValueError):
                raise HighwayProfileError(
                    f"{scenario}: the ego's action {act!r} has no numeric 'steering' and 'acceleration'; "
                    "highway-env cannot provide the applied inputs") from None
            if not (np.isfinite(d) and np.isfinite(a)):
                raise HighwayProfileError(f"{scenario}: non-finite applied action {act!r} at t={len(rec) / frequency:.2f} s")
            if ego.crashed:  # crashed during this step: its impact displaced the ego, drop the sample
                stop["reason"] = f"ego crashed at t={len(rec) / frequency:.2f} s"
                return
            rec.append((d, a) + pre)
            x_end[0] = (float(ego.position[0]), float(ego.position[1]), float(ego.heading), float(ego.speed))

        ego.step = hook
        noop = _idle_action(env) if policy is None else None
        while len(rec) < n_target and not stop:
            action = noop if policy is None else policy(obs)
            obs, _, terminated, truncated, _ = env.unwrapped.step(action)
            if (terminated or truncated) and len(rec) < n_target and not stop:
                why = "terminated" if terminated else "truncated"
                stop["reason"] = (f"scenario ended ({why} by highway-env) at t={len(rec) / frequency:.2f} s")
        config_used = {k: env.unwrapped.config[k] for k in ("simulation_frequency", "policy_frequency", "duration")}
        ego_type = type(ego).__name__
        action_type = type(env.unwrapped.action_type).__name__
    finally:
        env.close()
        _restore_idm_class_defaults()
    if not rec:
        raise HighwayProfileError(f"{scenario} (seed {seed}): no sample could be recorded "
                                  f"({stop.get('reason', 'unknown reason')})")
    arr = np.array(rec, dtype=float)
    md = {"source": "highway-env", "raw_recording": True, "scenario": scenario, "seed": int(seed), "frequency": frequency,
          "requested_duration": float(duration), "duration": len(rec) / frequency, "config": dict(config or {}),
          "config_used": config_used, "behaviour": "policy" if policy is not None else behaviour,
          "policy": repr(policy) if policy is not None else None, "target_speed": target_speed,
          "ego_type": ego_type, "action_type": action_type, "x_end": list(x_end[0]),
          "highway_length": HIGHWAY_LENGTH, "truncated_reason": stop.get("reason")}
    if stop:
        md["truncated_at"] = len(rec) / frequency
    import highway_env

    md["highway_env_version"] = getattr(highway_env, "__version__", "unknown")
    signals = {"x": arr[:, 2], "y": arr[:, 3], "psi": arr[:, 4], "v": arr[:, 5]}
    return Profile(f"highway:{scenario}", "kinematic", arr[:, :2], 1.0 / frequency, arr[0, 2:6], md, signals)


def record_scenario(scenario: str, seed: int = 0, duration: float | None = None,
                    frequency: int = DEFAULT_FREQUENCY, config: Mapping | None = None, behaviour: str = "idm",
                    policy: Callable | None = None, target_speed: float | None = None,
                    cache: bool = True) -> Profile:
    """The raw recording of :func:`simulate_scenario`, read from / written to the disk cache."""
    check_scenario(scenario)
    duration = DEFAULT_DURATION if duration is None else float(duration)
    if policy is not None or not cache:
        return simulate_scenario(scenario, seed, duration, frequency, config, behaviour, policy, target_speed)
    path = cache_path(scenario, seed, duration, frequency, config, behaviour, target_speed)
    if path.exists():
        return load_profile(path)
    prof = simulate_scenario(scenario, seed, duration, frequency, config, behaviour, None, target_speed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    save_profile(prof, tmp)
    os.replace(tmp, path)
    return prof


def highway_profile(scenario: str, model: str, params=None, duration: float | None = None, seed: int = 0,
                    dt: float | None = None, frequency: int = DEFAULT_FREQUENCY, config: Mapping | None = None,
                    behaviour: str = "idm", policy: Callable | None = None, target_speed: float | None = None,
                    drive: str = "front", conversion: str = "tracking", steering: str = "path",
                    nonlinear: str = "warn", cache: bool = True) -> Profile:
    """``make_profile("highway:<scenario>", model, ...)``: record (or load from cache) and convert."""
    raw = record_scenario(scenario, seed, duration, frequency, config, behaviour, policy, target_speed, cache)
    return convert(raw, model, params, dt, drive=drive, conversion=conversion, steering=steering,
                   nonlinear=nonlinear)
