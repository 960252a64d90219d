"""The vehicles of a sweep: the named ``[[vehicles]]`` and the ones drawn from ``vehicle_ranges``."""

from __future__ import annotations

from typing import Mapping

import numpy as np

from vehicle_env.params import ALL_PARAM_NAMES, PARAM_NAMES, VehicleParams

from .types import Vehicle
from .values import SpecError, fail, is_number


def param_value(key: str, name: str, v) -> float:
    if name in ALL_PARAM_NAMES and name not in PARAM_NAMES:
        fail(key, f"{name!r} cannot vary: the estimators take {name} as a model constant (CA 0.5 kg/m, J derived "
                   f"from m, lf, lr), so a vehicle with another {name} would be estimated with the wrong model; "
                   f"valid names are {', '.join(PARAM_NAMES)}", show=False)
    if name not in PARAM_NAMES:
        fail(key, f"unknown parameter {name!r}; valid names are {', '.join(PARAM_NAMES)}", show=False)
    if not is_number(v) or v <= 0:
        fail(f"{key}.{name}", "must be a positive number", v)
    return float(v)


def parse_vehicles(data) -> tuple:
    out = []
    named = data.get("vehicles", [])
    if not isinstance(named, list) or not all(isinstance(v, Mapping) for v in named):
        fail("vehicles", "must be an array of tables ([[vehicles]] with name = ... and parameters)", named)
    for i, v in enumerate(named):
        key = f"vehicles[{i}]"
        if "name" not in v:
            fail(key, "needs a name = \"...\"", dict(v))
        vname = v["name"]
        if not isinstance(vname, str) or not vname.strip():
            fail(f"{key}.name", "must be a non-empty string", vname)
        params = {n: param_value(key, n, x) for n, x in v.items() if n != "name"}
        check_vehicle(key, params)
        out.append(Vehicle(vname, tuple((n, params[n]) for n in ALL_PARAM_NAMES if n in params)))
    ranges = data.get("vehicle_ranges")
    if ranges is not None:
        out += drawn_vehicles(ranges)
    if not out:
        out = [Vehicle("default", ())]
    names = [v.name for v in out]
    for n in names:
        if names.count(n) > 1:
            fail("vehicles", f"vehicle name {n!r} is used twice", show=False)
    return tuple(out)


def check_vehicle(key: str, params: dict) -> None:
    try:
        VehicleParams.from_any(params)
    except ValueError as exc:
        raise SpecError(f"key {key!r}: {exc}") from None


def drawn_vehicles(ranges) -> list:
    key = "vehicle_ranges"
    if not isinstance(ranges, Mapping):
        fail(key, "must be a table: count = n and name = [low, high]", ranges)
    if "count" not in ranges:
        fail(f"{key}.count", "is required (the number of vehicles to draw)", show=False)
    count = ranges["count"]
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        fail(f"{key}.count", "must be a positive integer (an empty grid otherwise)", count)
    seed = ranges.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        fail(f"{key}.seed", "must be a non-negative integer", seed)
    bounds = {}
    for n, r in ranges.items():
        if n in ("count", "seed"):
            continue
        param_value(key, n, 1.0)     # the name check of the vehicles
        if (not isinstance(r, list) or len(r) != 2 or not all(is_number(x) for x in r)
                or not 0 < r[0] <= r[1]):
            fail(f"{key}.{n}", "must be [low, high] with 0 < low <= high", r)
        bounds[n] = (float(r[0]), float(r[1]))
    if not bounds:
        fail(key, "gives no parameter range (e.g. m = [1000.0, 2200.0])", show=False)
    out = []
    for i in range(count):
        # vehicle i draws from its own stream, in ALL_PARAM_NAMES order: the same whatever count is
        rng = np.random.default_rng([seed, i])
        vals = {n: float(rng.uniform(*bounds[n])) for n in ALL_PARAM_NAMES if n in bounds}
        check_vehicle(f"{key} (vehicle {i})", vals)
        out.append(Vehicle(f"drawn-{i:04d}", tuple(vals.items())))   # a name independent of count
    return out

