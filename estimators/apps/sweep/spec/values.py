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


def _given(data, key, required: bool, what: str) -> bool:
    """Whether ``key`` is in ``data``; a :class:`SpecError` when it is not but ``required`` (``what``: as what)."""
    if key not in data and required:
        fail(key, f"is required{what}", show=False)
    return key in data


def string(data, key, default=None, required=False) -> str:
    if not _given(data, key, required, ""):
        return default
    v = data[key]
    if not isinstance(v, str) or not v.strip():
        fail(key, "must be a non-empty string", v)
    return v


def string_list(data, key, required=False, default=None) -> tuple:
    if not _given(data, key, required, " (a list of strings)"):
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
