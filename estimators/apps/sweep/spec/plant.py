"""The plant's keys: ``tyre`` and ``friction``, ``input_noise``, ``input_delay`` and the sensor ``offsets``."""

from __future__ import annotations

from typing import Any, Mapping

from vehicle_env.envs.four_wheel import TYRES
from vehicle_env.models import DEFAULT_DT

from .values import fail, is_number, positive, string


def parse_tyre_friction(data, model: str) -> tuple[str, float]:
    tyre = string(data, "tyre", "linear")
    if tyre not in TYRES:
        fail("tyre", f"unknown tyre; valid tyres are {', '.join(TYRES)}", tyre)
    if tyre != "linear" and model != "four-wheel":
        fail("tyre", f"applies to the four-wheel model only (the {model} model has no tyres)", tyre)
    friction = positive(data, "friction", 1.0)
    if "friction" in data and tyre != "magic-formula":
        fail("friction", 'needs tyre = "magic-formula" (four-wheel; linear tyres never saturate: friction has '
                          f"no effect), tyre is {tyre!r}", data["friction"])
    return tyre, friction


def parse_input_noise(data, model: str, channels) -> Any:
    if "input_noise" not in data:
        return None
    v = data["input_noise"]
    what = (f"must be a number >= 0 (every input channel) or a list of {len(channels)} numbers >= 0 (one per "
            f"input channel of the {model} model: {', '.join(channels)})")
    if is_number(v):
        if v < 0:
            fail("input_noise", what, v)
        return float(v)
    if not isinstance(v, list) or not all(is_number(x) for x in v):
        fail("input_noise", what, v)
    if len(v) != len(channels):
        fail("input_noise", f"{what}; {len(v)} given", v)
    if any(x < 0 for x in v):
        fail("input_noise", what, v)
    return tuple(float(x) for x in v)


def parse_input_delay(data, model: str) -> float:
    if "input_delay" not in data:
        return 0.0

    v = data["input_delay"]
    dt = float(DEFAULT_DT[model])
    what = f"must be a number of seconds >= 0, a multiple of the {model} model's step {dt:g} s"
    if not is_number(v) or v < 0 or abs(v / dt - round(v / dt)) > 1e-9:
        fail("input_delay", what, v)
    return float(v)


def parse_offsets(data, model: str, sensor: str) -> tuple:
    if "offsets" not in data:
        return ()
    v = data["offsets"]
    names = ("b_r", "b_ay", "b_delta")
    if model != "four-wheel":
        fail("offsets", "the sensor offsets are four-wheel parameters", v)
    if not isinstance(v, Mapping) or not all(n in names for n in v) or not all(is_number(x) for x in v.values()):
        fail("offsets", f"must be a table of numbers with names from {', '.join(names)}", v)
    if "b_ay" in v and sensor != "imu":
        fail("offsets.b_ay", 'the lateral-acceleration offset needs sensor = "imu" (the full-state sensor '
                              "measures no acceleration)", v["b_ay"])
    return tuple((n, float(v[n])) for n in names if n in v)


