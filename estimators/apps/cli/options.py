"""Options shared by ``run`` and ``estimate``: known constants with an uncertainty, plant options."""

from __future__ import annotations

import math

from estimators.core.known import KnownError, parse_known as parse
from vehicle_env.envs import FourWheelVehicleEnv, KinematicBicycleEnv
from vehicle_env.errors import VehicleEstimationError
from vehicle_env.models import make_model
from vehicle_env.params import FIELD_NAMES


class OptionError(VehicleEstimationError):
    """An invalid option value: the commands turn it into exit status 2 and one line on stderr."""


def parse_known(text: str, option: str = "--known") -> dict:
    """``"CA=0.55+-0.055,lf=1.5"`` -> ``{"CA": (0.55, 0.055), "lf": 1.5}``: ``NAME=VALUE`` (exactly known)
    or ``NAME=MEAN+-STD`` (known with an uncertainty, see :class:`estimators.core.base.Uncertain`); the parser
    is :func:`estimators.core.known.parse_known` (the sweep spec's ``known`` uses it too)."""
    try:
        return parse(text, FIELD_NAMES)     # every parameter; the command checks them against its model
    except KnownError as exc:
        raise OptionError(f"{option}: {exc}") from None


def parse_channels(text: str | None, option: str, names) -> list[float] | float | None:
    """``"0.003"`` (every channel) or ``"0.003,0.003,0,0,0"`` (one per channel of ``names``), each >= 0."""
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    vals = []
    for p in parts:
        try:
            v = float(p)
        except ValueError:
            raise OptionError(f"{option}: {p!r} is not a number") from None
        if not math.isfinite(v) or v < 0:
            raise OptionError(f"{option}: values must be finite and >= 0, got {p!r}")
        vals.append(v)
    if len(vals) == 1:
        return vals[0]
    if len(vals) != len(names):
        raise OptionError(f"{option}: give one value or {len(names)} ({', '.join(names)}), got {len(vals)}")
    return vals


def plant_kwargs(args, model: str) -> dict:
    """Env keywords of the plant options; ``OptionError`` on a bad value (checked by building one env)."""
    kw = {}
    if args.tyre != "linear":
        kw["tyre"] = args.tyre
    if args.friction is not None:
        kw["friction"] = args.friction
    noise = parse_channels(args.input_noise, "--input-noise", make_model(model).input_names)
    if noise is not None:
        kw["input_noise"] = noise
    if kw:
        cls = FourWheelVehicleEnv if model == "four-wheel" else KinematicBicycleEnv
        try:
            cls(**kw)
        except ValueError as exc:
            msg = str(exc)
            opt = "--friction" if msg.startswith("friction") else "--tyre" if "tyre" in msg else "--input-noise"
            raise OptionError(f"{opt}: {exc}") from None
    return kw
