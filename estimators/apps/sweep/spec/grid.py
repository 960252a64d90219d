"""The grid's factors and its size: ``seeds``, ``profiles``, the ``[vary]`` axes; a run of ``duration`` and the
plan of every run must fit in this machine's memory."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

from estimators.core.limits import RequestTooLarge, check, plan_bytes, run_bytes, steps_of
from vehicle_env.models import DEFAULT_DT
from vehicle_env.profiles import BUILTIN_PROFILES, HIGHWAY_PREFIX, SCENARIOS, make_profile

from .keys import VARY_AXES
from .values import SpecError, fail, is_number, string_list


def check_duration(model: str, duration: float, estimate) -> None:
    """One run of ``duration`` must fit in this machine's memory (a batch of one: its recorded simulation and
    estimation; the estimators' own arrays are checked when their options are, see :func:`parse_options`)."""
    steps = steps_of(duration, DEFAULT_DT[model])
    try:
        check(run_bytes(model, steps, 1, len(estimate)), f"a run of {steps:.3g} steps")
    except RequestTooLarge as exc:
        raise SpecError(f"key 'duration' ({duration:g} s): {exc}") from None


def check_grid(data, ests) -> None:
    """Count the grid's runs from the sizes of its factors, before any of them is built (a million seeds, a
    billion drawn vehicles): the plan of every run must fit in this machine's memory. The key blamed is the
    largest factor. Values of the wrong type are left to the checks that follow (they count 1 here)."""
    def length(v):
        return len(v) if isinstance(v, list) else 1

    seeds = data.get("seeds", 1)
    factors = {"estimators": len(ests), "profiles": length(data.get("profiles"))}
    factors["seeds"] = seeds if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds > 0 \
        else length(seeds)
    ranges = data.get("vehicle_ranges")
    count = ranges.get("count", 0) if isinstance(ranges, Mapping) else 0
    count = count if isinstance(count, int) and not isinstance(count, bool) and count > 0 else 0
    named = data.get("vehicles", [])
    factors["vehicle_ranges.count" if count > length(named) else "vehicles"] = max(1, count + (
        len(named) if isinstance(named, list) else 0))
    vary = data.get("vary", {})
    if isinstance(vary, Mapping):
        for axis, vals in vary.items():
            factors[f"vary.{axis}"] = length(vals)
    runs = math.prod(factors.values())
    key = max(factors, key=factors.get)
    detail = " x ".join(f"{v} {k}" for k, v in factors.items() if v > 1) or "1"
    try:
        check(plan_bytes(runs), f"planning its runs", "make the grid smaller")
    except RequestTooLarge as exc:
        raise SpecError(f"key {key!r}: the grid has {runs:.3g} runs ({detail}); {exc}") from None


def parse_seeds(v) -> tuple:
    if isinstance(v, bool):
        fail("seeds", "must be a positive integer n (seeds 0..n-1) or a list of non-negative integers", v)
    if isinstance(v, int):
        if v < 1:
            fail("seeds", "must be at least 1: the sweep would have no runs", v)
        return tuple(range(v))
    if not isinstance(v, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        fail("seeds", "must be a positive integer n (seeds 0..n-1) or a list of non-negative integers", v)
    if not v:
        fail("seeds", "is empty: the sweep would have no runs", v)
    if len(set(v)) != len(v):
        fail("seeds", f"lists seed {sorted(s for s in v if v.count(s) > 1)[0]} twice", v)
    return tuple(int(s) for s in v)


def parse_profiles(data, model: str, base: Path) -> tuple[tuple, tuple]:
    names = string_list(data, "profiles", required=True)
    paths = []
    for n in names:
        if n in BUILTIN_PROFILES:
            paths.append(n)
        elif n.startswith(HIGHWAY_PREFIX):
            if n[len(HIGHWAY_PREFIX):] not in SCENARIOS:
                fail("profiles", f"unknown highway-env scenario {n!r}; valid scenarios are "
                                  f"{', '.join(HIGHWAY_PREFIX + s for s in SCENARIOS)}", show=False)
            paths.append(n)
        elif n.lower().endswith((".csv", ".npz")):
            p = Path(n).expanduser()
            p = p if p.is_absolute() else base / p
            if not p.is_file():
                fail("profiles", f"profile file {n!r} not found (looked for {str(p)!r})", show=False)
            try:
                make_profile(str(p), model)
            except (ValueError, OSError, KeyError) as exc:
                fail("profiles", f"profile file {n!r}: {str(exc).splitlines()[0]}", show=False)
            paths.append(str(p.resolve()))
        else:
            fail("profiles", f"unknown profile {n!r}; valid profiles are {', '.join(BUILTIN_PROFILES)}, "
                              "highway:<scenario> or a .csv/.npz file", show=False)
    return names, tuple(paths)


def parse_vary(data) -> tuple:
    vary = data.get("vary", {})
    if not isinstance(vary, Mapping):
        fail("vary", "must be a table of axes (axis = [values])", vary)
    for axis in vary:
        if axis not in VARY_AXES:
            fail("vary", f"unknown axis {axis!r}; valid axes are {', '.join(VARY_AXES)}", show=False)
    out = []
    for axis in VARY_AXES:
        if axis not in vary:
            continue
        vals = vary[axis]
        key = f"vary.{axis}"
        positive = axis in ("init_scale", "prior_std", "friction")
        if not isinstance(vals, list) or not all(is_number(x) for x in vals):
            fail(key, "must be a list of numbers", vals)
        if not vals:
            fail(key, "is empty: the sweep would have no runs", vals)
        if any((x <= 0) if positive else (x < 0) for x in vals):
            fail(key, "must hold positive numbers" if positive else "must hold numbers >= 0", vals)
        if len(set(float(x) for x in vals)) != len(vals):
            fail(key, "lists a value twice", vals)
        out.append((axis, tuple(float(x) for x in vals)))
    return tuple(out)

