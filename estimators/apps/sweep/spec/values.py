""":class:`SpecError` and the checks of one spec value (a string, a list of strings, a positive number):
the message names the key and the value."""

from __future__ import annotations

import math
from typing import Any

from vehicle_env.errors import VehicleEstimationError


class SpecError(VehicleEstimationError):
    """An invalid sweep spec: the message names the key and the value."""



def fail(key: str, what: str, value: Any = None, show: bool = True) -> None:
    raise SpecError(f"key {key!r}: {what}" + (f", got {value!r}" if show else ""))


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def string(data, key, default=None, required=False) -> str:
    if key not in data:
        if required:
            fail(key, "is required", show=False)
        return default
    v = data[key]
    if not isinstance(v, str) or not v.strip():
        fail(key, "must be a non-empty string", v)
    return v


def string_list(data, key, required=False, default=None) -> tuple:
    if key not in data:
        if required:
            fail(key, "is required (a list of strings)", show=False)
        return default
    v = data[key]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(s, str) and s.strip() for s in v):
        fail(key, "must be a list of non-empty strings", v)
    if not v:
        fail(key, "is empty: the sweep would have no runs", v)
    if len(set(v)) != len(v):
        dup = sorted({s for s in v if v.count(s) > 1})
        fail(key, f"lists {dup[0]!r} twice", v)
    return tuple(v)


def positive(data, key, default=None, name=None) -> float:
    name = name or key
    if key not in data:
        return default
    v = data[key]
    if not is_number(v) or v <= 0:
        fail(name, "must be a positive number", v)
    return float(v)
