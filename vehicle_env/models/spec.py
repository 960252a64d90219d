"""``VehicleModel``: one model, its discretisation and its sensor, as a small object.

Estimators and environments talk to the vehicle models only through this
interface, so a filter is written once for both models::

    model = make_model("four-wheel", dt=0.01, sensor="imu")
    x_next = model.step(x, u, theta)                 # (..., nx)
    x_next, F, G = model.step_jac(x, u, theta)       # (..., nx), (..., nx, nx), (..., nx, ntheta)
    z = model.measure(x, u, theta)                   # (..., nz)
    z, Hx, Hp = model.measure_jac(x, u, theta)       # (..., nz), (..., nz, nx), (..., nz, ntheta)

``theta`` always holds the model's *full* parameter vector in
``model.param_names`` order (kinematic: ``lf, lr``; four-wheel:
``lf, lr, m, Cx, Cy``); an estimator that estimates a subset fills the rest in.

:data:`MODELS` is the one table of what each model's simulation defaults to:
its time step, the default duration of a built-in input profile, the
environments' default episode length and the Gymnasium id of its environment
(:class:`ModelInfo`; :data:`ENV_IDS` and :data:`DEFAULT_DT` are views of it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import four_wheel, kinematic



@dataclass(frozen=True)
class ModelInfo:
    """Defaults of one model's simulation (one row of :data:`MODELS`)."""

    name: str                 #: model name (``"kinematic"``, ``"four-wheel"``)
    env_id: str               #: Gymnasium id of its environment
    dt: float                 #: time step (s) of the model, its environment and its profiles
    duration: float           #: default duration (s) of a built-in input profile
    max_episode_steps: int    #: default episode length (steps) of its environment


#: the models and their defaults: kinematic at 10 Hz (a GNSS rate; the paper's 1000 iterations = 100 s),
#: four-wheel at 100 Hz (an automotive CAN/IMU rate), 30 s episodes
MODELS: dict[str, ModelInfo] = {
    "kinematic": ModelInfo("kinematic", "KinematicBicycle-v0", dt=0.1, duration=100.0, max_episode_steps=1000),
    "four-wheel": ModelInfo("four-wheel", "FourWheelVehicle-v0", dt=0.01, duration=60.0, max_episode_steps=3000),
}
MODEL_NAMES = tuple(MODELS)
#: model name -> Gymnasium env id
ENV_IDS: dict[str, str] = {name: info.env_id for name, info in MODELS.items()}
#: model name -> default time step (s)
DEFAULT_DT: dict[str, float] = {name: info.dt for name, info in MODELS.items()}


def model_info(model: str) -> ModelInfo:
    """The :class:`ModelInfo` of ``model``, or of the model whose env id is ``model``
    (``"FourWheelVehicle-v0"``, also with a ``"module:"`` prefix); ``ValueError`` listing the valid names."""
    if model in MODELS:
        return MODELS[model]
    env_id = model.rpartition(":")[2] if isinstance(model, str) else model
    for info in MODELS.values():
        if info.env_id == env_id:
            return info
    raise ValueError(f"unknown model {model!r}; valid models are {list(MODELS)} (or their env ids "
                     f"{list(ENV_IDS.values())})")


@dataclass(frozen=True)
class VehicleModel:
    """A vehicle model bound to a time step, a number of RK4 substeps and a sensor."""

    name: str
    dt: float
    substeps: int = 1
    sensor: str = "full-state"
    CA: float = 0.5
    J: float | None = None
    _mod: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.name not in MODEL_NAMES:
            raise ValueError(f"unknown model {self.name!r}; valid models are {list(MODEL_NAMES)}")
        mod = kinematic if self.name == "kinematic" else four_wheel
        object.__setattr__(self, "_mod", mod)
        if self.sensor not in mod.SENSORS:
            raise ValueError(
                f"unknown sensor {self.sensor!r} for the {self.name} model; valid sensors are {sorted(mod.SENSORS)}"
            )
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {self.dt!r}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        if not (np.isfinite(self.CA) and self.CA > 0):
            raise ValueError(f"parameter 'CA' must be a positive finite number, got {self.CA!r}")
        if self.J is not None and not (np.isfinite(self.J) and self.J > 0):
            raise ValueError(f"parameter 'J' must be a positive finite number, got {self.J!r}")

    # --- names and sizes -------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return self._mod.STATE_NAMES

    @property
    def input_names(self) -> tuple[str, ...]:
        return self._mod.INPUT_NAMES

    @property
    def param_names(self) -> tuple[str, ...]:
        return self._mod.PARAM_ORDER

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return self._mod.SENSORS[self.sensor]

    nx = property(lambda self: len(self.state_names))
    nu = property(lambda self: len(self.input_names))
    ntheta = property(lambda self: len(self.param_names))
    nz = property(lambda self: len(self.measurement_names))

    def _consts(self) -> dict:
        return {"CA": self.CA, "J": self.J} if self.name == "four-wheel" else {}

    # --- dynamics and measurement ---------------------------------------
    def ode(self, x, u, theta):
        return self._mod.ode(x, u, theta, **self._consts())

    def step(self, x, u, theta):
        return self._mod.step(x, u, theta, self.dt, self.substeps, **self._consts())

    def step_jac(self, x, u, theta):
        return self._mod.step_jac(x, u, theta, self.dt, self.substeps, **self._consts())

    def measure(self, x, u, theta):
        return self._mod.measure(x, u, theta, self.sensor, **self._consts())

    def measure_jac(self, x, u, theta):
        return self._mod.measure_jac(x, u, theta, self.sensor, **self._consts())

    def theta_from(self, params) -> np.ndarray:
        """Full theta ``(ntheta,)`` from a :class:`~vehicle_env.params.VehicleParams` or mapping."""
        from ..params import VehicleParams

        return VehicleParams.from_any(params).theta(self.param_names)


def make_model(name: str, dt: float | None = None, sensor: str = "full-state", substeps: int = 1,
               CA: float = 0.5, J: float | None = None) -> VehicleModel:
    """Build a :class:`VehicleModel`; ``dt`` defaults to the model's (:data:`MODELS`: 0.1 s kinematic, 0.01 s
    four-wheel)."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; valid models are {list(MODEL_NAMES)}")
    return VehicleModel(name=name, dt=MODELS[name].dt if dt is None else float(dt), substeps=substeps,
                        sensor=sensor, CA=CA, J=J)
