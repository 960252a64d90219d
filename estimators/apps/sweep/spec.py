"""The sweep spec: a TOML file, parsed and validated before anything runs.

:func:`load_spec` reads a file, :func:`parse_spec` a mapping (the parsed TOML);
both return a frozen :class:`SweepSpec` or raise :class:`SpecError`, whose
message names the offending key and its value (the CLI prints it as one line and
exits with status 2). Every key is documented in :data:`KEYS` (the README's
table is this table).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

import numpy as np

from estimators.core.arguments import ArgumentError, prior_names_arg
from estimators.core.registry import check_settings
from vehicle_env.errors import VehicleEstimationError
from vehicle_env.models import make_model

__all__ = ["SpecError", "SweepSpec", "Vehicle", "load_spec", "parse_spec", "KEYS", "VARY_AXES",
           "SIM_AXES", "DEFAULT_BATCH_SIZE"]

#: top-level keys: (type in words, meaning) -- the README's table
KEYS: dict[str, tuple[str, str]] = {
    "name": ("string", "name of the sweep (default: the file name without .toml)"),
    "description": ("string", "free text, kept in sweep.json"),
    "model": ("string", '"four-wheel" or "kinematic" (required)'),
    "estimators": ("list of strings", "estimator registry names, plugins included (required)"),
    "profiles": ("list of strings", 'built-in profile names, "highway:<scenario>" or .csv/.npz files '
                                    "(relative to the spec file) (required)"),
    "duration": ("number", "seconds per run (default: the model's default profile duration, "
                           "kinematic 100 s, four-wheel 60 s)"),
    "seeds": ("int or list of ints", "n: seeds 0..n-1, or the seeds themselves (default 1); a run's seed "
                                     "seeds its plant noise, its profile (multisine, highway-env) and its "
                                     "estimator's random stream, as in `vehicle-estimation run --seed`"),
    "estimate": ("list of strings", "parameters to estimate (default: the model's, m, Cx, Cy / lf, lr)"),
    "sensor": ("string", '"full-state" (default) or "imu" (four-wheel only)'),
    "tyre": ("string", 'the plant\'s tyres: "linear" (default, the estimators\' model) or "magic-formula" '
                       "(Pacejka tyres that saturate; four-wheel only)"),
    "friction": ("number", 'the plant\'s friction coefficient, > 0 (default 1.0, dry asphalt); only with '
                           'tyre = "magic-formula"; not with vary.friction'),
    "input_noise": ("number or list of numbers", "std of the plant's measured action, as `run --input-noise`: "
                                                 "a number (every input channel) or one per input channel "
                                                 "(four-wheel s_FL, s_FR, s_RL, s_RR, delta; kinematic delta, "
                                                 "a), each >= 0 (default 0, exact); the estimators get the "
                                                 "measured action"),
    "input_delay": ("number", "the plant's input delay in seconds (the vehicle moves under the action "
                              "given that long before; the estimators get the action as logged), >= 0, a multiple "
                              "of the step (default 0; four-wheel and kinematic)"),
    "offsets": ("table", "the plant's sensor offsets (four-wheel): b_r (gyro, rad/s), b_ay (lateral "
                         "accelerometer of the imu sensor, m/s^2), b_delta (steering-angle sensor, rad); measured = "
                         "true + offset (default 0; the estimators do not model them)"),
    "known": ("table", "what the estimators are told about model parameters they do not estimate, as `run "
                       "--known`: name = value (told exactly), name = [mean, std] or name = \"mean+-std\" "
                       "(told with an uncertainty: estimated with that prior, its columns follow the "
                       "estimated ones); names not given are told the plant's true value"),
    "init": ("table", "a fixed prior mean per estimated parameter, as `run --init` (default: the "
                      "estimator's default prior, the default vehicle); not with vary.init_scale"),
    "vehicles": ("array of tables", "named vehicles: name = \"...\" and any of m, lf, lr, Cx, Cy, CA, J "
                                    "(J: else derived); missing parameters take the default vehicle"),
    "vehicle_ranges": ("table", "count = n vehicles (named drawn-0000, ...) drawn uniformly from "
                                "name = [low, high] ranges, seed = s (default 0); vehicle i is the same "
                                "whatever count"),
    "vary": ("table", "axes, full factorial with everything above: " + ", ".join(
        ["init_scale", "measurement_noise_scale", "process_noise_scale", "prior_std", "friction"])),
    "estimator_options": ("table of tables", "[estimator_options.<name>] keyword arguments of that "
                                             "estimator (e.g. switch_off = true, nis_window = 200)"),
    "traces": ("bool", "also write decimated time series to DIR/traces (default false)"),
    "trace_dt": ("number", "seconds between trace samples (default 0.1, at least one step)"),
    "batch_size": ("int", "at most this many runs per batch (default 256); a batch is one task"),
}
#: the axes of [vary]: meaning
VARY_AXES: dict[str, str] = {
    "init_scale": "each estimated parameter's prior mean = scale x its true value",
    "measurement_noise_scale": "the plant's sensor noise x scale (the estimator is told the default noise)",
    "process_noise_scale": "the plant's process noise x scale (the estimator is told the default noise)",
    "prior_std": "relative std of the prior of every estimated parameter (the estimator's theta_std0; "
                 "default 0.3)",
    "friction": 'the plant\'s friction coefficient (needs tyre = "magic-formula"; not with the friction key)',
}
#: axes that change the simulated data (the others change only the estimation)
SIM_AXES = ("measurement_noise_scale", "process_noise_scale", "friction")
DEFAULT_BATCH_SIZE = 256
DEFAULT_TRACE_DT = 0.1
MAX_BATCH_SIZE = 100_000


class SpecError(VehicleEstimationError):
    """An invalid sweep spec: the message names the key and the value."""


@dataclass(frozen=True)
class Vehicle:
    """A named vehicle: parameters given explicitly (the rest take the default vehicle)."""

    name: str
    params: tuple   #: ((name, value), ...) in ALL_PARAM_NAMES order

    @property
    def values(self) -> dict:
        return dict(self.params)

    def vehicle_params(self):
        from vehicle_env.params import VehicleParams

        return VehicleParams.from_any(self.values)


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (see :data:`KEYS`)."""

    name: str
    model: str
    estimators: tuple
    profiles: tuple                  #: as written in the spec (the ``profile`` column)
    profile_paths: tuple             #: what make_profile is given (files resolved against the spec's folder)
    duration: float
    seeds: tuple
    estimate: tuple
    sensor: str
    vehicles: tuple                  #: Vehicle, named ones first, then the drawn ones
    vary: tuple                      #: ((axis, (values...)), ...) in VARY_AXES order
    init: tuple = ()                 #: ((name, value), ...)
    estimator_options: tuple = ()    #: ((estimator, ((key, value), ...)), ...)
    traces: bool = False
    trace_dt: float = DEFAULT_TRACE_DT
    batch_size: int = DEFAULT_BATCH_SIZE
    description: str = ""
    tyre: str = "linear"
    friction: float = 1.0            #: the plant's (vary.friction, when given, sets it per run instead)
    input_noise: Any = None          #: None (no noise), a float (every channel) or a tuple (one per channel)
    known: tuple = ()                #: ((name, value or (mean, std)), ...) in the model's parameter order
    input_delay: float = 0.0         #: the plant's input delay (s)
    offsets: tuple = ()              #: the plant's sensor offsets ((name, value), ...)
    source: dict = field(default_factory=dict, compare=False, hash=False)   #: the mapping as read

    @property
    def considered(self) -> tuple:
        """Known parameters told with an uncertainty: estimated with that prior after the estimated ones."""
        return considered(self.known)

    @property
    def axes(self) -> tuple:
        return tuple(a for a, _ in self.vary)

    @property
    def dt(self) -> float:
        from vehicle_env.models import DEFAULT_DT

        return float(DEFAULT_DT[self.model])

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    def options(self, estimator: str) -> dict:
        return dict(dict(self.estimator_options).get(estimator, ()))

    @property
    def run_count(self) -> int:
        n = len(self.profiles) * len(self.estimators) * len(self.vehicles) * len(self.seeds)
        for _, values in self.vary:
            n *= len(values)
        return n

    def to_dict(self) -> dict:
        """JSON-able, normalised (what ``sweep.json`` stores and ``--resume`` compares)."""
        return {
            "name": self.name, "description": self.description, "model": self.model,
            "estimators": list(self.estimators), "profiles": list(self.profiles), "duration": self.duration,
            "seeds": list(self.seeds), "estimate": list(self.estimate), "sensor": self.sensor,
            "init": dict(self.init),
            "vehicles": [{"name": v.name, **v.values} for v in self.vehicles],
            "vary": {a: list(v) for a, v in self.vary},
            "estimator_options": {e: dict(o) for e, o in self.estimator_options},
            "traces": self.traces, "trace_dt": self.trace_dt, "batch_size": self.batch_size,
            "tyre": self.tyre, "friction": self.friction,
            "input_noise": list(self.input_noise) if isinstance(self.input_noise, tuple) else self.input_noise,
            "known": {n: list(v) if isinstance(v, tuple) else v for n, v in self.known},
            **({"input_delay": self.input_delay} if self.input_delay else {}),
            **({"offsets": dict(self.offsets)} if self.offsets else {}),
        }


def considered(known: tuple) -> tuple:
    """The names of ``known`` ``((name, value), ...)`` told with an uncertainty (value ``(mean, std)``)."""
    return tuple(n for n, v in known if isinstance(v, tuple))


def input_noise_text(noise) -> str:
    """The ``input_noise`` column: ``"0.0"`` (none), ``"0.003"`` (every channel) or ``"0.003,0.003,0.0,..."``
    (one per channel), as `run --input-noise` takes it."""
    if noise is None:
        return repr(0.0)
    if isinstance(noise, tuple):
        return ",".join(repr(float(x)) for x in noise)
    return repr(float(noise))


# ------------------------------------------------------------------------------------------ parsing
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


def _fail(key: str, what: str, value: Any = None, show: bool = True) -> None:
    raise SpecError(f"key {key!r}: {what}" + (f", got {value!r}" if show else ""))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _string(data, key, default=None, required=False) -> str:
    if key not in data:
        if required:
            _fail(key, "is required", show=False)
        return default
    v = data[key]
    if not isinstance(v, str) or not v.strip():
        _fail(key, "must be a non-empty string", v)
    return v


def _string_list(data, key, required=False, default=None) -> tuple:
    if key not in data:
        if required:
            _fail(key, "is required (a list of strings)", show=False)
        return default
    v = data[key]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(s, str) and s.strip() for s in v):
        _fail(key, "must be a list of non-empty strings", v)
    if not v:
        _fail(key, "is empty: the sweep would have no runs", v)
    if len(set(v)) != len(v):
        dup = sorted({s for s in v if v.count(s) > 1})
        _fail(key, f"lists {dup[0]!r} twice", v)
    return tuple(v)


def _positive(data, key, default=None, name=None) -> float:
    name = name or key
    if key not in data:
        return default
    v = data[key]
    if not _is_number(v) or v <= 0:
        _fail(name, "must be a positive number", v)
    return float(v)


def parse_spec(data: Mapping, base_dir=".", default_name: str = "sweep") -> SweepSpec:
    """Validate a parsed spec mapping (see :data:`KEYS`); :class:`SpecError` names the offending key."""
    import estimators
    from estimators.core.base import DEFAULT_ESTIMATE
    from vehicle_env.models import DEFAULT_DT, make_model

    if not isinstance(data, Mapping):
        raise SpecError(f"the spec must be a TOML table, got {type(data).__name__}")
    unknown = [k for k in data if k not in KEYS]
    if unknown:
        raise SpecError(f"unknown key {unknown[0]!r}; valid keys are {', '.join(KEYS)}")
    name = _string(data, "name", default_name)
    description = data.get("description", "")
    if not isinstance(description, str):
        _fail("description", "must be a string", description)
    model = _string(data, "model", required=True)
    if model not in DEFAULT_DT:
        _fail("model", f"unknown model; valid models are {', '.join(DEFAULT_DT)}", model)

    ests = _string_list(data, "estimators", required=True)
    available = estimators.available()
    for e in ests:
        if e not in available:
            _fail("estimators", f"unknown estimator {e!r}; available: {', '.join(available)}", show=False)

    sensor = _string(data, "sensor", "full-state")
    sensors = ("full-state", "imu") if model == "four-wheel" else ("full-state",)
    if sensor not in sensors:
        _fail("sensor", f"unknown sensor for the {model} model; valid sensors are {', '.join(sensors)}", sensor)
    mdl = make_model(model, sensor=sensor)
    tyre, friction = _tyre_friction(data, model)
    input_noise = _input_noise(data, model, mdl.input_names)
    input_delay, offsets = _input_delay(data, model), _offsets(data, model, sensor)

    estimate = _string_list(data, "estimate", default=DEFAULT_ESTIMATE[model])
    bad = [n for n in estimate if n not in mdl.param_names]
    if bad:
        _fail("estimate", f"{bad[0]!r} cannot be estimated with the {model} model; choose from "
                          f"{', '.join(mdl.param_names)}", show=False)

    duration = _positive(data, "duration", None)
    if duration is None:
        from vehicle_env.models import MODELS

        duration = float(MODELS[model].duration)
    if duration < DEFAULT_DT[model]:
        _fail("duration", f"must be at least one step ({DEFAULT_DT[model]:g} s)", duration)

    _check_duration(model, duration, estimate)
    _check_grid(data, ests)
    seeds = _seeds(data.get("seeds", 1))
    profiles, paths = _profiles(data, model, Path(base_dir))
    vehicles = _vehicles(data)
    vary = _vary(data)
    if any(a == "friction" for a, _ in vary):
        if tyre != "magic-formula":
            _fail("vary.friction", 'needs tyre = "magic-formula" (linear tyres never saturate: friction has '
                                   f"no effect), tyre is {tyre!r}", list(dict(vary)["friction"]))
        if "friction" in data:
            _fail("friction", "cannot be combined with vary.friction (both set the plant's friction)", show=False)
    init = _init(data, estimate, vary)
    _check_priors(estimate, init, vary, vehicles)
    known = _known(data, model, mdl.param_names, estimate)
    traces = data.get("traces", False)
    if not isinstance(traces, bool):
        _fail("traces", "must be true or false", traces)
    trace_dt = _positive(data, "trace_dt", DEFAULT_TRACE_DT)
    batch_size = data.get("batch_size", DEFAULT_BATCH_SIZE)
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or not 1 <= batch_size <= MAX_BATCH_SIZE:
        _fail("batch_size", f"must be an integer from 1 to {MAX_BATCH_SIZE}", batch_size)
    options = _options(data, ests, model, sensor, estimate)
    spec = SweepSpec(name=name, model=model, estimators=ests, profiles=profiles, profile_paths=paths,
                     duration=duration, seeds=seeds, estimate=tuple(estimate), sensor=sensor, vehicles=vehicles,
                     vary=vary, init=init, estimator_options=options, traces=traces, trace_dt=trace_dt,
                     batch_size=int(batch_size), description=description, tyre=tyre, friction=friction,
                     input_noise=input_noise, known=known, input_delay=input_delay, offsets=offsets,
                     source=dict(data))
    if spec.run_count == 0:  # pragma: no cover - every factor is checked non-empty above
        raise SpecError("the grid is empty: the sweep would have no runs")
    return spec


def _check_duration(model: str, duration: float, estimate) -> None:
    """One run of ``duration`` must fit in this machine's memory (a batch of one: its recorded simulation and
    estimation; the estimators' own arrays are checked when their options are, see :func:`_options`)."""
    from estimators.core.limits import RequestTooLarge, check, run_bytes, steps_of
    from vehicle_env.models import DEFAULT_DT

    steps = steps_of(duration, DEFAULT_DT[model])
    try:
        check(run_bytes(model, steps, 1, len(estimate)), f"a run of {steps:.3g} steps")
    except RequestTooLarge as exc:
        raise SpecError(f"key 'duration' ({duration:g} s): {exc}") from None


def _check_grid(data, ests) -> None:
    """Count the grid's runs from the sizes of its factors, before any of them is built (a million seeds, a
    billion drawn vehicles): the plan of every run must fit in this machine's memory. The key blamed is the
    largest factor. Values of the wrong type are left to the checks that follow (they count 1 here)."""
    from estimators.core.limits import RequestTooLarge, check, plan_bytes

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


def _tyre_friction(data, model: str) -> tuple[str, float]:
    from vehicle_env.envs.four_wheel import TYRES

    tyre = _string(data, "tyre", "linear")
    if tyre not in TYRES:
        _fail("tyre", f"unknown tyre; valid tyres are {', '.join(TYRES)}", tyre)
    if tyre != "linear" and model != "four-wheel":
        _fail("tyre", f"applies to the four-wheel model only (the {model} model has no tyres)", tyre)
    friction = _positive(data, "friction", 1.0)
    if "friction" in data and tyre != "magic-formula":
        _fail("friction", 'needs tyre = "magic-formula" (four-wheel; linear tyres never saturate: friction has '
                          f"no effect), tyre is {tyre!r}", data["friction"])
    return tyre, friction


def _input_noise(data, model: str, channels) -> Any:
    if "input_noise" not in data:
        return None
    v = data["input_noise"]
    what = (f"must be a number >= 0 (every input channel) or a list of {len(channels)} numbers >= 0 (one per "
            f"input channel of the {model} model: {', '.join(channels)})")
    if _is_number(v):
        if v < 0:
            _fail("input_noise", what, v)
        return float(v)
    if not isinstance(v, list) or not all(_is_number(x) for x in v):
        _fail("input_noise", what, v)
    if len(v) != len(channels):
        _fail("input_noise", f"{what}; {len(v)} given", v)
    if any(x < 0 for x in v):
        _fail("input_noise", what, v)
    return tuple(float(x) for x in v)


def _input_delay(data, model: str) -> float:
    if "input_delay" not in data:
        return 0.0
    from vehicle_env.models import DEFAULT_DT

    v = data["input_delay"]
    dt = float(DEFAULT_DT[model])
    what = f"must be a number of seconds >= 0, a multiple of the {model} model's step {dt:g} s"
    if not _is_number(v) or v < 0 or abs(v / dt - round(v / dt)) > 1e-9:
        _fail("input_delay", what, v)
    return float(v)


def _offsets(data, model: str, sensor: str) -> tuple:
    if "offsets" not in data:
        return ()
    v = data["offsets"]
    names = ("b_r", "b_ay", "b_delta")
    if model != "four-wheel":
        _fail("offsets", "the sensor offsets are four-wheel parameters", v)
    if not isinstance(v, Mapping) or not all(n in names for n in v) or not all(_is_number(x) for x in v.values()):
        _fail("offsets", f"must be a table of numbers with names from {', '.join(names)}", v)
    if "b_ay" in v and sensor != "imu":
        _fail("offsets.b_ay", 'the lateral-acceleration offset needs sensor = "imu" (the full-state sensor '
                              "measures no acceleration)", v["b_ay"])
    return tuple((n, float(v[n])) for n in names if n in v)


def _known(data, model: str, names, estimate) -> tuple:
    from estimators.core.known import KnownError, check_known_names, known_value

    known = data.get("known")
    if known is None:
        return ()
    if not isinstance(known, Mapping):
        _fail("known", 'must be a table: name = value, name = [mean, std] or name = "mean+-std"', known)
    try:
        check_known_names(known, model, names, estimate)
    except KnownError as exc:
        raise SpecError(f"key 'known': {exc}") from None
    out = {}
    for n, v in known.items():
        try:
            out[n] = known_value(n, v)
        except KnownError as exc:
            raise SpecError(f"key 'known.{n}': {exc}") from None
    return tuple((n, out[n]) for n in names if n in out)


def _seeds(v) -> tuple:
    if isinstance(v, bool):
        _fail("seeds", "must be a positive integer n (seeds 0..n-1) or a list of non-negative integers", v)
    if isinstance(v, int):
        if v < 1:
            _fail("seeds", "must be at least 1: the sweep would have no runs", v)
        return tuple(range(v))
    if not isinstance(v, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in v):
        _fail("seeds", "must be a positive integer n (seeds 0..n-1) or a list of non-negative integers", v)
    if not v:
        _fail("seeds", "is empty: the sweep would have no runs", v)
    if len(set(v)) != len(v):
        _fail("seeds", f"lists seed {sorted(s for s in v if v.count(s) > 1)[0]} twice", v)
    return tuple(int(s) for s in v)


def _profiles(data, model: str, base: Path) -> tuple[tuple, tuple]:
    from vehicle_env.profiles import BUILTIN_PROFILES, SCENARIOS, make_profile
    from vehicle_env.profiles import HIGHWAY_PREFIX

    names = _string_list(data, "profiles", required=True)
    paths = []
    for n in names:
        if n in BUILTIN_PROFILES:
            paths.append(n)
        elif n.startswith(HIGHWAY_PREFIX):
            if n[len(HIGHWAY_PREFIX):] not in SCENARIOS:
                _fail("profiles", f"unknown highway-env scenario {n!r}; valid scenarios are "
                                  f"{', '.join(HIGHWAY_PREFIX + s for s in SCENARIOS)}", show=False)
            paths.append(n)
        elif n.lower().endswith((".csv", ".npz")):
            p = Path(n).expanduser()
            p = p if p.is_absolute() else base / p
            if not p.is_file():
                _fail("profiles", f"profile file {n!r} not found (looked for {str(p)!r})", show=False)
            try:
                make_profile(str(p), model)
            except (ValueError, OSError, KeyError) as exc:
                _fail("profiles", f"profile file {n!r}: {str(exc).splitlines()[0]}", show=False)
            paths.append(str(p.resolve()))
        else:
            _fail("profiles", f"unknown profile {n!r}; valid profiles are {', '.join(BUILTIN_PROFILES)}, "
                              "highway:<scenario> or a .csv/.npz file", show=False)
    return names, tuple(paths)


def _param_value(key: str, name: str, v) -> float:
    from vehicle_env.params import ALL_PARAM_NAMES, PARAM_NAMES

    if name in ALL_PARAM_NAMES and name not in PARAM_NAMES:
        _fail(key, f"{name!r} cannot vary: the estimators take {name} as a model constant (CA 0.5 kg/m, J derived "
                   f"from m, lf, lr), so a vehicle with another {name} would be estimated with the wrong model; "
                   f"valid names are {', '.join(PARAM_NAMES)}", show=False)
    if name not in PARAM_NAMES:
        _fail(key, f"unknown parameter {name!r}; valid names are {', '.join(PARAM_NAMES)}", show=False)
    if not _is_number(v) or v <= 0:
        _fail(f"{key}.{name}", "must be a positive number", v)
    return float(v)


def _vehicles(data) -> tuple:
    from vehicle_env.params import ALL_PARAM_NAMES

    out = []
    named = data.get("vehicles", [])
    if not isinstance(named, list) or not all(isinstance(v, Mapping) for v in named):
        _fail("vehicles", "must be an array of tables ([[vehicles]] with name = ... and parameters)", named)
    for i, v in enumerate(named):
        key = f"vehicles[{i}]"
        if "name" not in v:
            _fail(key, "needs a name = \"...\"", dict(v))
        vname = v["name"]
        if not isinstance(vname, str) or not vname.strip():
            _fail(f"{key}.name", "must be a non-empty string", vname)
        params = {n: _param_value(key, n, x) for n, x in v.items() if n != "name"}
        _check_vehicle(key, params)
        out.append(Vehicle(vname, tuple((n, params[n]) for n in ALL_PARAM_NAMES if n in params)))
    ranges = data.get("vehicle_ranges")
    if ranges is not None:
        out += _drawn_vehicles(ranges)
    if not out:
        out = [Vehicle("default", ())]
    names = [v.name for v in out]
    for n in names:
        if names.count(n) > 1:
            _fail("vehicles", f"vehicle name {n!r} is used twice", show=False)
    return tuple(out)


def _check_vehicle(key: str, params: dict) -> None:
    from vehicle_env.params import VehicleParams

    try:
        VehicleParams.from_any(params)
    except ValueError as exc:
        raise SpecError(f"key {key!r}: {exc}") from None


def _drawn_vehicles(ranges) -> list:
    from vehicle_env.params import ALL_PARAM_NAMES

    key = "vehicle_ranges"
    if not isinstance(ranges, Mapping):
        _fail(key, "must be a table: count = n and name = [low, high]", ranges)
    if "count" not in ranges:
        _fail(f"{key}.count", "is required (the number of vehicles to draw)", show=False)
    count = ranges["count"]
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        _fail(f"{key}.count", "must be a positive integer (an empty grid otherwise)", count)
    seed = ranges.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        _fail(f"{key}.seed", "must be a non-negative integer", seed)
    bounds = {}
    for n, r in ranges.items():
        if n in ("count", "seed"):
            continue
        _param_value(key, n, 1.0)     # the name check of the vehicles
        if (not isinstance(r, list) or len(r) != 2 or not all(_is_number(x) for x in r)
                or not 0 < r[0] <= r[1]):
            _fail(f"{key}.{n}", "must be [low, high] with 0 < low <= high", r)
        bounds[n] = (float(r[0]), float(r[1]))
    if not bounds:
        _fail(key, "gives no parameter range (e.g. m = [1000.0, 2200.0])", show=False)
    out = []
    for i in range(count):
        # vehicle i draws from its own stream, in ALL_PARAM_NAMES order: the same whatever count is
        rng = np.random.default_rng([seed, i])
        vals = {n: float(rng.uniform(*bounds[n])) for n in ALL_PARAM_NAMES if n in bounds}
        _check_vehicle(f"{key} (vehicle {i})", vals)
        out.append(Vehicle(f"drawn-{i:04d}", tuple(vals.items())))   # a name independent of count
    return out


def _vary(data) -> tuple:
    vary = data.get("vary", {})
    if not isinstance(vary, Mapping):
        _fail("vary", "must be a table of axes (axis = [values])", vary)
    for axis in vary:
        if axis not in VARY_AXES:
            _fail("vary", f"unknown axis {axis!r}; valid axes are {', '.join(VARY_AXES)}", show=False)
    out = []
    for axis in VARY_AXES:
        if axis not in vary:
            continue
        vals = vary[axis]
        key = f"vary.{axis}"
        positive = axis in ("init_scale", "prior_std", "friction")
        if not isinstance(vals, list) or not all(_is_number(x) for x in vals):
            _fail(key, "must be a list of numbers", vals)
        if not vals:
            _fail(key, "is empty: the sweep would have no runs", vals)
        if any((x <= 0) if positive else (x < 0) for x in vals):
            _fail(key, "must hold positive numbers" if positive else "must hold numbers >= 0", vals)
        if len(set(float(x) for x in vals)) != len(vals):
            _fail(key, "lists a value twice", vals)
        out.append((axis, tuple(float(x) for x in vals)))
    return tuple(out)


def _init(data, estimate, vary) -> tuple:
    init = data.get("init")
    if init is None:
        return ()
    if not isinstance(init, Mapping):
        _fail("init", "must be a table name = value", init)
    if any(a == "init_scale" for a, _ in vary):
        _fail("init", "cannot be combined with vary.init_scale (both set the prior mean)", show=False)
    try:
        prior_names_arg(init, estimate)
    except ArgumentError as exc:
        _fail("init", str(exc), show=False)
    out = [(n, _param_value("init", n, v)) for n, v in init.items()]
    return tuple(sorted(out, key=lambda nv: estimate.index(nv[0])))


def _check_priors(estimate, init: tuple, vary: tuple, vehicles: tuple) -> None:
    """Every run's prior must be one float64 can hold (:func:`estimators.core.arguments.representable_prior`, the
    rule the estimators apply at their reset): checked at the extremes of the prior means (``init``, or
    ``vary.init_scale`` x each vehicle's true value, else the default vehicle) and of ``vary.prior_std``."""
    from estimators.core.arguments import representable_prior
    from estimators.core.base import DEFAULT_THETA_STD0, default_theta

    axes = dict(vary)
    stds = axes.get("prior_std", (DEFAULT_THETA_STD0,))
    scales = axes.get("init_scale")
    fixed = dict(init)
    defaults = dict(zip(estimate, default_theta(estimate)))
    for n in estimate:
        if n in fixed or scales is None:
            means, key = (fixed.get(n, defaults[n]),), "init"
        else:
            truth = [float(v.values.get(n, defaults[n])) for v in vehicles]
            means, key = (min(scales) * min(truth), max(scales) * max(truth)), "vary.init_scale"
        for mean in means:
            for std in (min(stds), max(stds)):
                try:
                    representable_prior(np.array([[mean]]), np.array([[std]]), (n,), "the prior mean",
                                        "vary.prior_std")
                except ValueError as exc:
                    which = "vary.prior_std" if str(exc).startswith("vary.prior_std") else key
                    raise SpecError(f"key {which!r}: {exc}") from None


def _option_value(key, v):
    if isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, list) and all(isinstance(x, (bool, int, float, str)) for x in v):
        return tuple(v)
    if isinstance(v, Mapping) and all(isinstance(x, (bool, int, float, str)) for x in v.values()):
        return tuple(sorted(v.items()))
    _fail(key, "must be a number, string, bool, list or table of those", v)


def _options(data, ests, model, sensor, estimate) -> tuple:
    opts = data.get("estimator_options", {})
    if not isinstance(opts, Mapping) or not all(isinstance(o, Mapping) for o in opts.values()):
        _fail("estimator_options", "must be a table of tables ([estimator_options.<estimator>])", opts)
    out = []
    for est, o in opts.items():
        if est not in ests:
            _fail("estimator_options", f"{est!r} is not one of the sweep's estimators ({', '.join(ests)})",
                  show=False)
        items = tuple((k, _option_value(f"estimator_options.{est}.{k}", v)) for k, v in sorted(o.items()))
        try:   # an unknown option or a bad value fails here, before any run (the estimator's own rules)
            check_settings(est, option_kwargs(items), make_model(model, sensor=sensor), tuple(estimate))
        except (TypeError, ValueError) as exc:
            raise SpecError(f"key 'estimator_options.{est}': {str(exc).splitlines()[0]}") from None
        out.append((est, items))
    return tuple(out)


def option_kwargs(items) -> dict:
    """Keyword arguments from the normalised ``((key, value), ...)`` of an estimator's options."""
    out = {}
    for k, v in items:
        if isinstance(v, tuple) and v and all(isinstance(x, tuple) and len(x) == 2 for x in v):
            v = dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out
