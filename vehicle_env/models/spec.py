"""``VehicleModel``: one model, its discretisation and its sensor, as a small object.

Estimators and environments talk to the vehicle models only through this
interface, so a filter is written once for both models::

    model = make_model("four-wheel", dt=0.01, sensor="imu")
    x_next = model.step(x, u, theta)                 # (..., nx)
    x_next, F, G = model.step_jac(x, u, theta)       # (..., nx), (..., nx, nx), (..., nx, ntheta)
    z = model.measure(x, u, theta)                   # (..., nz)
    z, Hx, Hp = model.measure_jac(x, u, theta)       # (..., nz), (..., nz, nx), (..., nz, ntheta)

``theta`` always holds the model's *whole* parameter vector in
``model.param_names`` order (kinematic: ``lf, lr``; four-wheel:
``lf, lr, m, Cx, Cy, CA, J``, a NaN ``J`` meaning "derived from ``lf, lr, m``");
an estimator that estimates a subset fills the rest in. The air drag ``CA`` and
the yaw inertia ``J`` are parameters, not model constants: a ``VehicleModel``
holds only the time step, the substeps, the sensor, the tyre law and the layout
of ``theta``.

The four-wheel model's tyre (``tyre="linear"``, or ``"magic-formula"``: the
plant's saturating tyres) and layout (``layout="classic"``, the seven above, or
``"full"``: those, the friction coefficient ``mu`` and the sensor offsets
``b_r, b_ay, b_delta``; default: classic for linear tyres, full for
Magic-Formula ones) are chosen at :func:`make_model`. Input Jacobians for an
EKF's input noise::

    x_next, F, G, Gu = model.step_jac(x, u, theta, input_jac=True)      # Gu (..., nx, nu)
    z, Hx, Hp, Hu = model.measure_jac(x, u, theta, input_jac=True)      # Hu (..., nz, nu)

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
from ..params import VehicleParams


#: :meth:`VehicleModel.rollout` steps up to this many four-wheel vehicles one by one on Python floats (above it the
#: array path over all of them is faster)
_FLOAT_ROWS = 4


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


_REMOVED = ("CA", "J")


def _removed_constants(where: str, given) -> None:
    bad = [n for n in _REMOVED if n in given]
    if bad:
        raise TypeError(f"{where}: {', '.join(bad)} {'is' if len(bad) == 1 else 'are'} no longer a model "
                        f"constant; CA and J are parameters (theta[..., 5], theta[..., 6] of the four-wheel "
                        f"model; NaN J = derived from lf, lr, m): put them in theta, or pass "
                        f"known={{'CA': ..., 'J': ...}} to an estimator")
    if given:
        raise TypeError(f"{where}: unexpected keyword argument(s) {sorted(given)}")


@dataclass(frozen=True, init=False)
class VehicleModel:
    """A vehicle model bound to a time step, a number of RK4 substeps and a sensor."""

    name: str
    dt: float
    substeps: int = 1
    sensor: str = "full-state"
    tyre: str = "linear"
    layout: str = "classic"
    _mod: Any = field(default=None, init=False, repr=False, compare=False)
    _names: tuple = field(default=(), init=False, repr=False, compare=False)

    def __init__(self, name: str, dt: float, substeps: int = 1, sensor: str = "full-state", tyre: str = "linear",
                 layout: str | None = None, **removed) -> None:
        _removed_constants("VehicleModel", removed)
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "substeps", substeps)
        object.__setattr__(self, "sensor", sensor)
        object.__setattr__(self, "tyre", tyre)
        object.__setattr__(self, "layout", layout)
        self.__post_init__()

    def __post_init__(self) -> None:
        if self.name not in MODEL_NAMES:
            raise ValueError(f"unknown model {self.name!r}; valid models are {list(MODEL_NAMES)}")
        mod = kinematic if self.name == "kinematic" else four_wheel
        object.__setattr__(self, "_mod", mod)
        if mod is kinematic:
            if self.tyre != "linear" or self.layout not in (None, "classic"):
                raise ValueError(f"tyre={self.tyre!r}, layout={self.layout!r}: the kinematic model has no tyres "
                                 "and one layout (lf, lr); tyre and layout apply to the four-wheel model")
            object.__setattr__(self, "layout", "classic")
            object.__setattr__(self, "_names", kinematic.PARAM_ORDER)
        else:
            names = four_wheel.param_order(self.tyre, self.layout)
            object.__setattr__(self, "layout", "classic" if names == four_wheel.PARAM_ORDER else "full")
            object.__setattr__(self, "_names", names)
        if self.sensor not in mod.SENSORS:
            raise ValueError(
                f"unknown sensor {self.sensor!r} for the {self.name} model; valid sensors are {sorted(mod.SENSORS)}"
            )
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {self.dt!r}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")

    # --- names and sizes -------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return self._mod.STATE_NAMES

    @property
    def input_names(self) -> tuple[str, ...]:
        return self._mod.INPUT_NAMES

    @property
    def param_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def measurement_names(self) -> tuple[str, ...]:
        return self._mod.SENSORS[self.sensor]

    @property
    def state_high(self) -> np.ndarray:
        """``(nx,)`` the physical range of each state, ``|x_i| <= state_high[i]`` (beyond it: absurd)."""
        return np.array(self._mod.STATE_HIGH)

    @property
    def input_high(self) -> np.ndarray:
        """``(nu,)`` the physical range of each input, ``|u_i| <= input_high[i]`` (beyond it: absurd)."""
        return np.array(self._mod.INPUT_HIGH)

    nx = property(lambda self: len(self.state_names))
    nu = property(lambda self: len(self.input_names))
    ntheta = property(lambda self: len(self.param_names))
    nz = property(lambda self: len(self.measurement_names))

    # --- dynamics and measurement ---------------------------------------
    def _tyre(self) -> dict:
        return {} if self._mod is kinematic else {"tyre": self.tyre}

    def _check_theta(self, theta) -> None:
        if theta is None and self._mod is kinematic:
            return
        n = np.shape(theta)[-1] if np.ndim(theta) else 0
        if n != len(self._names):
            raise ValueError(f"theta must have {len(self._names)} columns {list(self._names)} for this model "
                             f"(tyre={self.tyre!r}, layout={self.layout!r}), got {n}")

    def ode(self, x, u, theta):
        self._check_theta(theta)
        return self._mod.ode(x, u, theta, **self._tyre())

    def frozen_ode(self, u, theta):
        """``x -> x_dot`` with the input and the parameters held fixed (the ODE a step integrates)."""
        self._check_theta(theta)
        if self._mod is kinematic:
            return lambda x: kinematic.ode(x, u, theta)
        return four_wheel.frozen_ode(u, theta, self.tyre)

    def step(self, x, u, theta):
        self._check_theta(theta)
        return self._mod.step(x, u, theta, self.dt, self.substeps, **self._tyre())

    def rollout(self, x0, u, theta):
        """The noise-free trajectory of a whole input sequence: ``(T, ..., nx)``, the state after each step
        ``x_k = step(x_{k-1}, u[k - 1], theta)`` from ``x0 (..., nx)`` with the inputs ``u (T, ..., nu)`` (held over
        their steps) and ``theta (..., ntheta)``; the same numbers as ``T`` calls of :meth:`step`."""
        self._check_theta(theta)
        u = np.asarray(u, dtype=float)
        x = np.asarray(x0, dtype=float)
        out = np.empty((u.shape[0],) + np.broadcast_shapes(x.shape, u.shape[1:-1] + x.shape[-1:]))
        rows = out[0, ..., 0].size
        if self._mod is four_wheel and self.tyre == "linear" and rows <= _FLOAT_ROWS and out.shape[0] > 1:
            # a few vehicles: each on Python floats (four_wheel.rollout), where numpy's per-call cost would dominate
            th = np.broadcast_to(np.asarray(theta, dtype=float), out.shape[1:-1] + (self.ntheta,))
            xb = np.broadcast_to(x, out.shape[1:])
            ub = np.broadcast_to(u, out.shape[:-1] + u.shape[-1:])
            for i in np.ndindex(out.shape[1:-1]):
                one = four_wheel.rollout(xb[i], ub[(slice(None),) + i], th[i], self.dt, self.substeps)
                if one is None:
                    break
                out[(slice(None),) + i] = one
            else:
                return out
        for k in range(u.shape[0]):
            x = out[k] = self._mod.step(x, u[k], theta, self.dt, self.substeps, **self._tyre())
        return out

    def step_jac(self, x, u, theta, input_jac: bool = False):
        """``(x_next, F, G)``; with ``input_jac`` also ``Gu = dx_next/du (..., nx, nu)``."""
        self._check_theta(theta)
        return self._mod.step_jac(x, u, theta, self.dt, self.substeps, input_jac=input_jac, **self._tyre())

    def measure(self, x, u, theta):
        self._check_theta(theta)
        return self._mod.measure(x, u, theta, self.sensor, **self._tyre())

    def measure_jac(self, x, u, theta, input_jac: bool = False):
        """``(z, Hx, Htheta)``; with ``input_jac`` also ``Hu = dz/du (..., nz, nu)``."""
        self._check_theta(theta)
        return self._mod.measure_jac(x, u, theta, self.sensor, input_jac=input_jac, **self._tyre())

    def theta_from(self, params) -> np.ndarray:
        """Full theta ``(ntheta,)`` from a :class:`~vehicle_env.params.VehicleParams` or mapping (NaN ``J``:
        derived)."""
        return VehicleParams.from_any(params).theta(self.param_names)


def make_model(name: str, dt: float | None = None, sensor: str = "full-state", substeps: int = 1,
               tyre: str = "linear", layout: str | None = None, **removed) -> VehicleModel:
    """Build a :class:`VehicleModel`.

    Args:
        name: ``"kinematic"`` or ``"four-wheel"``.
        dt: the step (s); default the model's (:data:`MODELS`: 0.1 s kinematic, 0.01 s four-wheel).
        sensor: ``"full-state"`` or (four-wheel) ``"imu"``.
        substeps: RK4 substeps per step.
        tyre: (four-wheel) ``"linear"`` or ``"magic-formula"``.
        layout: (four-wheel) ``"classic"`` (7 parameters) or ``"full"`` (11: ``+ mu, b_r, b_ay, b_delta``),
            default classic for linear tyres and full for Magic-Formula ones.

    Returns:
        VehicleModel: pure batched functions of ``x (..., nx)``, ``u (..., nu)``, ``theta (..., ntheta)``.

    Raises:
        ValueError: an unknown model name.
        TypeError: ``CA=`` / ``J=``: they are parameters now (in ``theta``).
    """
    _removed_constants("make_model", removed)
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; valid models are {list(MODEL_NAMES)}")
    return VehicleModel(name=name, dt=MODELS[name].dt if dt is None else float(dt), substeps=substeps,
                        sensor=sensor, tyre=tyre, layout=layout)
