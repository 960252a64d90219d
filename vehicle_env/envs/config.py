"""The configuration of a simulated batch of vehicles: one :class:`SimConfig` for all four environments.

``FourWheelVehicleEnv``, ``FourWheelVehicleVectorEnv``, ``KinematicBicycleEnv``
and ``KinematicBicycleVectorEnv`` take the same keywords, the fields of
:class:`SimConfig` (plus ``render_mode``, and ``num_envs`` for the vector
envs), or a ready ``config=SimConfig(...)`` with keywords overriding some of
its fields::

    cfg = SimConfig(param_ranges={"m": (1400, 2000)}, process_noise=0.0)
    envs = FourWheelVehicleVectorEnv(num_envs=256, config=cfg, sensor="imu")

A :class:`SimConfig` holds the values as given; the simulator
(:class:`~vehicle_env.envs.sim.VehicleSim`) validates and resolves them for its
model and number of rows, with the checks of this module: every bad value
raises ``ValueError`` naming the argument, the channel or parameter, the row
(vector env) and the value.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..params import FIELD_NAMES, SIGNED_PARAM_NAMES, check_real

__all__ = ["SimConfig", "MODEL_DEFAULT", "validate_param_ranges", "noise_table"]


class _ModelDefault:
    """Sentinel: "the model's default" where ``None`` already means something (``max_episode_steps=None``:
    no limit)."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "MODEL_DEFAULT"

    def __reduce__(self):
        return (_ModelDefault, ())


#: ``max_episode_steps=MODEL_DEFAULT``: the model's default episode length (:data:`vehicle_env.models.MODELS`)
MODEL_DEFAULT = _ModelDefault()


@dataclass(frozen=True, eq=False)
class SimConfig:
    """What the environments simulate; every field is a keyword of the four environment classes.

    Attributes:
        params: the true vehicle parameters: a :class:`~vehicle_env.params.VehicleParams` or a mapping
            ``name -> value`` (missing names take the default vehicle). Vector envs also take per-row
            values: ``name -> (num_envs,)`` array (one vehicle per row).
        param_ranges: ``{name: (low, high)}``: those parameters are drawn uniformly at every (auto)reset
            (domain randomisation), over ``params``.
        dt: time step (s); ``None``: the model's (0.1 kinematic, 0.01 four-wheel).
        substeps: RK4 substeps per step.
        sensor: ``"full-state"`` (both models) or ``"imu"`` (four-wheel).
        measurement_noise: std per measured channel: a scalar (every channel), a 1-D sequence (one value
            per channel) or, for a vector env, a 2-D ``(num_envs, nz)`` array (one row per env);
            ``None``: :mod:`vehicle_env.defaults`.
        process_noise: std per state channel and step, the same forms with ``nx`` channels; ``0.0`` gives
            a deterministic plant.
        initial_state: ``(nx,)``; ``None``: the model's default.
        max_episode_steps: truncation after that many steps; ``None``: no internal limit;
            :data:`MODEL_DEFAULT`: the model's (1000 kinematic, 3000 four-wheel).
        min_speed: four-wheel only: below this ``vx`` (m/s) the episode terminates; ``None``: 1.0.
        tyre: four-wheel only: ``"linear"`` (the estimators' model, default) or ``"magic-formula"``
            (Pacejka tyres that saturate, :mod:`vehicle_env.models.magic_formula`): a plant that differs
            from the estimators' model.
        friction: four-wheel ``"magic-formula"`` only: the friction coefficient (peak force / wheel load),
            a number ``> 0`` or, for a vector env, a ``(num_envs,)`` array; ``None``: the parameter ``mu``
            of ``params`` / ``param_ranges`` (default 1.0, dry asphalt). The same as ``params={"mu": ...}``:
            give one of the two.
        input_noise: std of the *measured* action per action channel (scalar, per channel, or
            ``(num_envs, nu)`` as the other noises): the plant receives the commanded (clipped) action,
            ``info["measured_action"]`` carries it plus this noise, as a real car measures its slips and
            steering. ``None`` or 0: the measured action is the applied one (plus the steering sensor's
            offset ``b_delta``, a parameter: measured = true + offset).
        input_delay: seconds (``>= 0``, a multiple of ``dt``; per row a ``(num_envs,)`` array): the vehicle
            moves under the action given that long before (0 before the episode); ``info["applied_action"]``
            is the action that acted in the step, ``info["measured_action"]`` the measurement of the action
            given to it. Default 0.

    The sensor offsets are parameters (``params`` / ``param_ranges`` names ``b_r``, ``b_ay``, ``b_delta``,
    :mod:`vehicle_env.params`; four-wheel only): the gyro reads ``r + b_r``, the imu's accelerometer
    ``ay + b_ay``, ``info["measured_action"]`` carries ``delta + b_delta``.
    """

    params: Any = None
    param_ranges: Mapping[str, tuple[float, float]] | None = None
    dt: float | None = None
    substeps: int = 1
    sensor: str = "full-state"
    measurement_noise: Any = None
    process_noise: Any = None
    initial_state: Sequence[float] | None = None
    max_episode_steps: Any = MODEL_DEFAULT
    min_speed: float | None = None
    tyre: str = "linear"
    friction: Any = None
    input_noise: Any = None
    input_delay: Any = 0.0

    @classmethod
    def build(cls, config: "SimConfig | None" = None, **keywords: Any) -> "SimConfig":
        """``config`` with ``keywords`` replacing its fields (a new config from the keywords if ``None``).

        An unknown keyword raises ``TypeError`` listing the valid ones, as for any Python function.
        """
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(keywords) - set(names))
        if unknown:
            raise TypeError(f"unknown keyword argument(s) {unknown}; valid ones are {names} and render_mode")
        if config is None:
            return cls(**keywords)
        if not isinstance(config, SimConfig):
            raise TypeError(f"config must be a SimConfig, got {type(config).__name__}")
        return dataclasses.replace(config, **keywords)


def validate_param_ranges(param_ranges: Mapping[str, Any] | None) -> dict[str, tuple[float, float]]:
    """Check ``{name: (low, high)}``; raise ``ValueError`` naming the offender.

    Valid names are :data:`~vehicle_env.params.FIELD_NAMES`; ``low`` and
    ``high`` must be finite, ``low <= high`` (``low == high`` pins the parameter)
    and positive except for the signed offsets
    (:data:`~vehicle_env.params.SIGNED_PARAM_NAMES`). Returned in ``FIELD_NAMES``
    order (the order of the draws).
    """
    if param_ranges is None:
        return {}
    if not isinstance(param_ranges, Mapping):
        raise ValueError(f"param_ranges must be a mapping name -> (low, high), got {param_ranges!r}")
    out: dict[str, tuple[float, float]] = {}
    for name, rng in param_ranges.items():
        if name not in FIELD_NAMES:
            raise ValueError(
                f"unknown parameter name {name!r} in param_ranges; valid names are {list(FIELD_NAMES)}"
            )
        check_real(rng, f"param_ranges[{name!r}]")
        try:
            low, high = (float(v) for v in rng)
        except (TypeError, ValueError):
            raise ValueError(f"param_ranges[{name!r}] must be a pair (low, high) of numbers, got {rng!r}") from None
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError(f"param_ranges[{name!r}] must be finite, got {rng!r}")
        if low <= 0.0 and name not in SIGNED_PARAM_NAMES:
            raise ValueError(f"param_ranges[{name!r}] must be positive (parameters are positive), got {rng!r}")
        if low > high:
            raise ValueError(f"param_ranges[{name!r}] has low > high: {rng!r}")
        out[name] = (low, high)
    return {name: out[name] for name in FIELD_NAMES if name in out}


def noise_table(value: Any, names: Sequence[str], num: int, per_row: bool, what: str) -> np.ndarray:
    """Standard deviations ``(num, len(names))`` from a scalar, a 1-D sequence (always one value per
    channel) or, when ``per_row``, a 2-D ``(num, len(names))`` array (always one row per env).

    Every entry must be finite and ``>= 0``; ``ValueError`` names ``what``, the channel, the row (2-D form)
    and the value, or the expected and the given shape.
    """
    n = len(names)
    check_real(value, what)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number or an array of numbers, got {value!r}") from None
    forms = (f"a scalar, a sequence of {n} values {list(names)} or an array of shape ({num}, {n}) "
             "(one row per env)" if per_row else f"a scalar or a sequence of {n} values {list(names)}")
    if arr.ndim > 2 or (arr.ndim == 2 and not per_row) or (arr.ndim == 1 and arr.shape[0] != n) \
            or (arr.ndim == 2 and arr.shape != (num, n)):
        extra = "" if per_row or arr.ndim != 2 else " (per-row values need a vector env)"
        raise ValueError(f"{what} must be {forms}, got shape {arr.shape}{extra}")
    table = np.array(np.broadcast_to(arr, (num, n)), dtype=float)
    bad = ~(np.isfinite(table) & (table >= 0.0))
    if bad.any():
        i, j = (int(k) for k in np.argwhere(bad)[0])
        row = f" of row {i}" if arr.ndim == 2 else ""
        raise ValueError(f"{what} for channel {names[j]!r}{row} must be a finite number >= 0, got {float(table[i, j])!r}")
    table.setflags(write=False)
    return table
