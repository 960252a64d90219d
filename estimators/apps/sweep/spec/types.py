"""The validated sweep spec: :class:`SweepSpec` and its named :class:`Vehicle`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vehicle_env.models import DEFAULT_DT
from vehicle_env.params import VehicleParams

from .keys import DEFAULT_BATCH_SIZE, DEFAULT_TRACE_DT


@dataclass(frozen=True)
class Vehicle:
    """A named vehicle: parameters given explicitly (the rest take the default vehicle)."""

    name: str
    params: tuple   #: ((name, value), ...) in ALL_PARAM_NAMES order

    @property
    def values(self) -> dict:
        return dict(self.params)

    def vehicle_params(self):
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

