"""Reading a spec: :func:`load_spec` (a TOML file) and :func:`parse_spec` (a mapping, the parsed TOML), each key
checked by the module of its concept (:mod:`.grid`, :mod:`.plant`, :mod:`.vehicles`, :mod:`.estimation`)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import estimators
from estimators.core.base import DEFAULT_ESTIMATE
from vehicle_env.models import DEFAULT_DT, MODELS, make_model

from .estimation import check_priors, parse_init, parse_known, parse_options
from .grid import check_duration, check_grid, parse_profiles, parse_seeds, parse_vary
from .keys import DEFAULT_BATCH_SIZE, DEFAULT_TRACE_DT, KEYS, MAX_BATCH_SIZE
from .estimation import check_estimate
from .plant import parse_input_delay, parse_input_noise, parse_offsets, parse_tyre_friction
from .types import SweepSpec
from .values import SpecError, fail, positive, string, string_list
from .vehicles import parse_vehicles


def load_spec(path) -> SweepSpec:
    """Read and validate a TOML spec file (relative profile files are resolved against its folder)."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"sweep spec {str(path)!r}: no such file")
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"sweep spec {str(path)!r}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"sweep spec {str(path)!r}: cannot be read: {exc}") from None
    try:
        return parse_spec(data, base_dir=p.parent, default_name=p.stem)
    except SpecError as exc:
        raise SpecError(f"sweep spec {str(path)}: {exc}") from None


def parse_spec(data: Mapping, base_dir=".", default_name: str = "sweep") -> SweepSpec:
    """Validate a parsed spec mapping (see :data:`KEYS`); :class:`SpecError` names the offending key."""
    if not isinstance(data, Mapping):
        raise SpecError(f"the spec must be a TOML table, got {type(data).__name__}")
    unknown = [k for k in data if k not in KEYS]
    if unknown:
        raise SpecError(f"unknown key {unknown[0]!r}; valid keys are {', '.join(KEYS)}")
    name = string(data, "name", default_name)
    description = data.get("description", "")
    if not isinstance(description, str):
        fail("description", "must be a string", description)
    model = string(data, "model", required=True)
    if model not in DEFAULT_DT:
        fail("model", f"unknown model; valid models are {', '.join(DEFAULT_DT)}", model)

    ests = string_list(data, "estimators", required=True)
    available = estimators.available()
    for e in ests:
        if e not in available:
            fail("estimators", f"unknown estimator {e!r}; available: {', '.join(available)}", show=False)

    sensor = string(data, "sensor", "full-state")
    sensors = ("full-state", "imu") if model == "four-wheel" else ("full-state",)
    if sensor not in sensors:
        fail("sensor", f"unknown sensor for the {model} model; valid sensors are {', '.join(sensors)}", sensor)
    mdl = make_model(model, sensor=sensor)
    tyre, friction = parse_tyre_friction(data, model)
    input_noise = parse_input_noise(data, model, mdl.input_names)
    input_delay, offsets = parse_input_delay(data, model), parse_offsets(data, model, sensor)

    estimate = string_list(data, "estimate", default=DEFAULT_ESTIMATE[model])
    check_estimate(data, ests, model, sensor, estimate, tyre)

    duration = positive(data, "duration", None)
    if duration is None:
        duration = float(MODELS[model].duration)
    if duration < DEFAULT_DT[model]:
        fail("duration", f"must be at least one step ({DEFAULT_DT[model]:g} s)", duration)

    check_duration(model, duration, estimate)
    check_grid(data, ests)
    seeds = parse_seeds(data.get("seeds", 1))
    profiles, paths = parse_profiles(data, model, Path(base_dir))
    vehicles = parse_vehicles(data)
    vary = parse_vary(data)
    if any(a == "friction" for a, _ in vary):
        if tyre != "magic-formula":
            fail("vary.friction", 'needs tyre = "magic-formula" (linear tyres never saturate: friction has '
                                   f"no effect), tyre is {tyre!r}", list(dict(vary)["friction"]))
        if "friction" in data:
            fail("friction", "cannot be combined with vary.friction (both set the plant's friction)", show=False)
    init = parse_init(data, estimate, vary)
    check_priors(estimate, init, vary, vehicles)
    known = parse_known(data, model, mdl.param_names, estimate)
    traces = data.get("traces", False)
    if not isinstance(traces, bool):
        fail("traces", "must be true or false", traces)
    trace_dt = positive(data, "trace_dt", DEFAULT_TRACE_DT)
    batch_size = data.get("batch_size", DEFAULT_BATCH_SIZE)
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or not 1 <= batch_size <= MAX_BATCH_SIZE:
        fail("batch_size", f"must be an integer from 1 to {MAX_BATCH_SIZE}", batch_size)
    options = parse_options(data, ests, model, sensor, estimate)
    spec = SweepSpec(name=name, model=model, estimators=ests, profiles=profiles, profile_paths=paths,
                     duration=duration, seeds=seeds, estimate=tuple(estimate), sensor=sensor, vehicles=vehicles,
                     vary=vary, init=init, estimator_options=options, traces=traces, trace_dt=trace_dt,
                     batch_size=int(batch_size), description=description, tyre=tyre, friction=friction,
                     input_noise=input_noise, known=known, input_delay=input_delay, offsets=offsets,
                     source=dict(data))
    if spec.run_count == 0:  # pragma: no cover - every factor is checked non-empty above
        raise SpecError("the grid is empty: the sweep would have no runs")
    return spec

