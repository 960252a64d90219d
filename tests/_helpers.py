"""Helpers several test modules share."""

from __future__ import annotations

import json
from typing import Any, Mapping


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def spec_toml(spec: Mapping[str, Any] | None = None, **keys: Any) -> str:
    """A sweep spec (a dict, and/or keywords) as TOML text: its flat keys first, then a table for each dict value
    (``known``, ``vary``, ``vehicle_ranges``, ...) and an array of tables for ``vehicles``."""
    lines, tables = [], []
    for k, v in {**(spec or {}), **keys}.items():
        if isinstance(v, Mapping):
            tables += [f"[{k}]"] + [f"{n} = {_toml_value(x)}" for n, x in v.items()]
        elif k == "vehicles":
            for vehicle in v:
                tables += ["[[vehicles]]"] + [f"{n} = {_toml_value(x)}" for n, x in vehicle.items()]
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines + tables) + "\n"
