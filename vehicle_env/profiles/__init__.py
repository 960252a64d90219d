"""Input profiles: who drives the simulated vehicle.

A profile is a callable ``profile(t) -> action`` (vectorised over ``t``) with
attributes ``name``, ``model``, ``duration``, ``initial_state`` and ``metadata``;
every profile here is a :class:`Profile` (sampled inputs, zero-order hold).
Build one by name with :func:`make_profile`::

    from vehicle_env.profiles import make_profile, rollout
    prof = make_profile("double-lane-change", "kinematic")          # built-in
    prof = make_profile("highway:roundabout-v0", "four-wheel")       # highway-env scenario (cached)
    prof = make_profile("my_drive.csv", "kinematic")                 # recorded file
    ro = rollout("FourWheelVehicle-v0", make_profile("chirp", "four-wheel"), seed=0)

Names: the built-ins of :mod:`~vehicle_env.profiles.synthetic`, ``highway:<scenario>``
for the scenarios of :mod:`~vehicle_env.profiles.highway`, or a path to a ``.csv`` /
``.npz`` file (:mod:`~vehicle_env.profiles.recorded`). :func:`list_profiles` lists them.
"""

from __future__ import annotations

import math
from pathlib import Path

from .base import MODEL_INPUTS, Profile, window_average
from .conversion import ConversionError, convert
from .driver import four_wheel_inputs
from .highway import SCENARIOS, HighwayProfileError, cache_dir, highway_profile, record_scenario, simulate_scenario
from ..limits import check_memory
from ..models import DEFAULT_DT, MODELS
from .recorded import load_profile, save_profile
from .rollout import Rollout, rollout
from .synthetic import DESCRIPTIONS as BUILTIN_PROFILES, make_synthetic


__all__ = ["Profile", "make_profile", "list_profiles", "profile_names", "rollout", "Rollout", "load_profile",
           "save_profile", "make_synthetic", "highway_profile", "record_scenario", "simulate_scenario", "convert",
           "four_wheel_inputs", "window_average", "HighwayProfileError", "ConversionError", "SCENARIOS", "BUILTIN_PROFILES",
           "cache_dir", "MODEL_INPUTS"]

HIGHWAY_PREFIX = "highway:"


def profile_names() -> list[str]:
    """Built-in and highway-env profile names (files are named by their path)."""
    return list(BUILTIN_PROFILES) + [HIGHWAY_PREFIX + s for s in SCENARIOS]


def list_profiles() -> dict[str, str]:
    """``{name: one-line description}`` of the built-in and highway-env profiles (and the file form)."""
    out = dict(BUILTIN_PROFILES)
    out.update({HIGHWAY_PREFIX + s: f"highway-env scenario: {d}" for s, d in SCENARIOS.items()})
    out["<path>.csv | <path>.npz"] = "a recorded profile file (see vehicle_env.profiles.recorded)"
    return out


#: bytes per sample of a profile (its inputs and signals, the arrays of its construction)
SAMPLE_BYTES = 512


def _check_size(model: str, duration, dt) -> None:
    """A profile of ``duration`` seconds at ``dt`` must fit in this machine's memory (before it is built)."""
    what = "duration"
    if duration is None:
        if dt is None:
            return
        duration, what = MODELS[model].duration, "dt"     # the builders' default (a recording may be shorter)
    try:
        samples = float(duration) / float(DEFAULT_DT[model] if dt is None else dt)
    except (TypeError, ValueError, ZeroDivisionError):
        return                  # the builders say what is wrong with the value
    if math.isfinite(samples) or samples == math.inf:
        if what == "dt":
            check_memory(samples * SAMPLE_BYTES, f"dt={float(dt):g} s: a profile of {samples:.3g} samples",
                         "choose a larger dt")
        else:
            check_memory(samples * SAMPLE_BYTES, f"duration={float(duration):g} s: a profile of {samples:.3g} "
                         "samples", "choose a shorter duration")


def make_profile(name: str, model: str, params=None, duration: float | None = None, seed: int = 0,
                 dt: float | None = None, **kw) -> Profile:
    """Build the profile ``name`` for ``model``.

    A file is loaded as is when its model matches, or converted when it is a ``[delta, a]`` recording with
    a speed signal and ``model="four-wheel"``; ``duration`` then truncates it.

    Args:
        name: a built-in profile (``"sine-steer"``, ``"multisine"``, ``"chirp"``, ``"double-lane-change"``,
            ...), ``"highway:<scenario>"`` or a ``.csv`` / ``.npz`` file.
        model: ``"kinematic"`` or ``"four-wheel"``.
        params: the simulated vehicle's true parameters (the profile plays a driver who knows the car;
            default vehicle if None).
        duration: seconds (default the profile's own).
        seed: the profile's random draws (multisine phases, highway-env scenario).
        dt: sample period (default the model's env dt).
        **kw: to :func:`~vehicle_env.profiles.synthetic.make_synthetic` or
            :func:`~vehicle_env.profiles.highway.highway_profile` (e.g. ``speed=``, ``amplitude=``,
            ``frequency=``, ``config=``, ``drive=``).

    Returns:
        Profile: ``u (T, nu)`` sampled every ``dt``, callable as ``profile(t)`` (zero-order hold), with its
            ``initial_state (nx,)`` and ``metadata``.
    """
    if model not in MODEL_INPUTS:
        raise ValueError(f"unknown model {model!r}; valid models are {list(MODEL_INPUTS)}")
    if not isinstance(name, (str, Path)):
        raise ValueError(f"profile name must be a string, got {name!r}")
    sname = str(name)
    _check_size(model, duration, dt)
    if sname in BUILTIN_PROFILES:
        return make_synthetic(sname, model, params=params, duration=duration, seed=seed, dt=dt, **kw)
    if sname.startswith(HIGHWAY_PREFIX):
        return highway_profile(sname[len(HIGHWAY_PREFIX):], model, params=params, duration=duration, seed=seed,
                               dt=dt, **kw)
    if sname.lower().endswith((".csv", ".npz")):
        prof = load_profile(sname)
        if prof.metadata.get("raw_recording"):  # a highway-env recording: convert for the model
            prof = convert(prof, model, params=params, dt=dt, **kw)
        elif prof.model != model:
            if prof.model == "kinematic" and model == "four-wheel":
                prof = convert(prof, model, params=params, dt=dt, **kw)
            else:
                raise ValueError(f"profile file {sname!r} holds {prof.model} inputs and cannot drive the {model} "
                                 "model")
        elif kw:
            raise ValueError(f"options {sorted(kw)} do not apply to a recorded {model} profile file")
        if duration is not None:
            n = int(round(float(duration) / prof.dt))
            if n < prof.n_samples:
                prof = prof.truncated(max(n, 1), f"duration {float(duration):g} s requested")
        return prof
    raise ValueError(f"unknown profile {sname!r}; valid profiles are {profile_names()} or a path to a .csv/.npz "
                     "file")
