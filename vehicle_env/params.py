"""Vehicle parameters: one validated, immutable container.

``VehicleParams`` holds the parameters of the simulated vehicle under the names
used throughout the project (and by the paper), and those of its tyre-road
contact and its sensors:

=============  ==============================================  =======  ==================  ========
name           meaning                                         unit     default             sign
=============  ==============================================  =======  ==================  ========
``m``          vehicle mass                                    kg       1700                positive
``lf``         centre of gravity to front axle                 m        1.5                 positive
``lr``         centre of gravity to rear axle                  m        1.5                 positive
``Cx``         longitudinal tyre stiffness (per tyre)          N        150000              positive
``Cy``         cornering stiffness (per tyre)                  N/rad    50000               positive
``CA``         air-drag coefficient (force = CA * vx**2)       kg/m     0.5                 positive
``J``          yaw moment of inertia                           kg m^2   ((lf+lr)/2)**2 * m  positive
``mu``         tyre-road friction coefficient: peak force      -        1.0                 positive
               over wheel load (Magic-Formula tyres)
``b_r``        yaw-rate gyro bias                              rad/s    0.0                 signed
``b_ay``       lateral-accelerometer bias (``imu`` sensor)     m/s^2    0.0                 signed
``b_delta``    steering-angle sensor offset                    rad      0.0                 signed
=============  ==============================================  =======  ==================  ========

The defaults of the first seven are the "actual" values of the paper's Table III.
``J`` is derived from ``lf, lr, m`` unless it is given explicitly.

**Signs.** A *positive* parameter must be a positive finite number (a filter
estimates it in log space, :data:`PARAM_SPACE` ``"log"``); a *signed* one any
finite number (estimated as it is, ``"identity"``). The offsets follow one
convention: **measured = true + offset** (the gyro reads ``r + b_r``, the
accelerometer ``ay + b_ay``, the steering sensor ``delta + b_delta``), so a
model fed the *measured* steering uses ``delta = u_delta - b_delta``.

**Layouts.** :data:`PARAM_NAMES` (:data:`ALL_PARAM_NAMES`) are the seven of the
paper's model, its ``theta`` order (the *classic* layout of the four-wheel
model); :data:`EXTRA_PARAM_NAMES` (``mu`` and the offsets) are appended in the
*full* layout (:data:`FULL_PARAM_NAMES`, the models' ``layout="full"``). At
their defaults the extras change nothing: a linear-tyre full-layout model with
``mu = 1`` and zero offsets is the classic one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

from .errors import VehicleEstimationError

#: Names of the parameters an estimator may estimate, in the four-wheel model's classic theta order (``J``
#: NaN in a theta vector means "derived from ``lf, lr, m``").
PARAM_NAMES: tuple[str, ...] = ("lf", "lr", "m", "Cx", "Cy", "CA", "J")
#: The physical parameters of the paper's model, in the order of the hidden-parameter draws.
ALL_PARAM_NAMES: tuple[str, ...] = ("m", "lf", "lr", "Cx", "Cy", "CA", "J")
#: The friction coefficient and the sensor offsets: appended to :data:`PARAM_NAMES` in the full layout
#: (and drawn after :data:`ALL_PARAM_NAMES`, in this order).
EXTRA_PARAM_NAMES: tuple[str, ...] = ("mu", "b_r", "b_ay", "b_delta")
#: The four-wheel model's full theta order (``layout="full"``).
FULL_PARAM_NAMES: tuple[str, ...] = PARAM_NAMES + EXTRA_PARAM_NAMES
#: Every field of :class:`VehicleParams`, in the order of the hidden-parameter draws.
FIELD_NAMES: tuple[str, ...] = ALL_PARAM_NAMES + EXTRA_PARAM_NAMES
#: The parameters that may take any finite value (the sensor offsets); all others are positive.
SIGNED_PARAM_NAMES: tuple[str, ...] = ("b_r", "b_ay", "b_delta")
#: How a filter should carry each parameter: ``"log"`` (positive) or ``"identity"`` (signed).
PARAM_SPACE: dict[str, str] = {n: "identity" if n in SIGNED_PARAM_NAMES else "log" for n in FIELD_NAMES}
UNITS: dict[str, str] = {
    "m": "kg", "lf": "m", "lr": "m", "Cx": "N", "Cy": "N/rad", "CA": "kg/m", "J": "kg m^2",
    "mu": "-", "b_r": "rad/s", "b_ay": "m/s^2", "b_delta": "rad",
}
#: Defaults of the extras (at these the full layout equals the classic one).
EXTRA_DEFAULTS: dict[str, float] = {"mu": 1.0, "b_r": 0.0, "b_ay": 0.0, "b_delta": 0.0}
#: hidden-parameter ranges of passenger cars (compact to large SUV): the held-out vehicles of the calibration
#: Monte Carlo (:mod:`estimators.apps.experiments.calibration`), the RL tasks' default ``param_ranges``, and a
#: reasonable ``param_ranges`` for domain randomisation
PASSENGER_CAR_RANGES: dict[str, tuple[float, float]] = {
    "m": (1100.0, 2200.0), "lf": (1.0, 1.6), "lr": (1.2, 1.8), "Cx": (1.0e5, 2.0e5), "Cy": (3.0e4, 9.0e4)}


def check_real(value: Any, what: str) -> None:
    """Refuse complex numbers: numpy would drop their imaginary part with only a warning. ``value`` is a number,
    a sequence or an array (anything else is left to the caller's own conversion); ``ValueError`` naming
    ``what`` and the first complex value. One rule for every array the project takes (actions, states,
    measurements, parameters, noise levels, logs)."""
    if isinstance(value, (complex, np.complexfloating)):
        raise ValueError(f"{what} must be real, got the complex number {value!r}")
    if isinstance(value, np.ndarray):
        kind = value.dtype.kind
        if kind not in "cO":
            return
        arr = value
    elif isinstance(value, (list, tuple)):
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError):
            return                      # ragged: the caller's conversion says what is wrong
        if arr.dtype.kind not in "cO":
            return
    else:
        return
    flat = arr.ravel()
    if arr.dtype.kind == "O":
        hit = [v for v in flat.tolist() if isinstance(v, (complex, np.complexfloating))]
        if not hit:
            return
        v = hit[0]
    else:
        imag = np.flatnonzero(flat.imag)
        v = flat[imag[0]] if imag.size else (flat[0] if flat.size else 0j)
    raise ValueError(f"{what} must be real, got a complex value ({complex(v)!r})")


def per_run_column(value: Any, num: int, what: str, *, sign: str | None = "positive", nan_ok: bool = False,
                   per: str = "run", hint: str = "") -> np.ndarray:
    """``(num,)`` floats from a number (every run) or one value per run (``(num,)``): the one rule of "a scalar or one
    value per run" for every layer, the rows of a vector env (``per="row"``: its parameters) and the runs of an
    estimator (``per="run"``: a prior, a known value or its std); the message speaks the layer's word.

    ``sign``: ``"positive"`` (positive and finite), ``"finite"`` or ``None`` (any number: the caller checks);
    ``nan_ok``: NaN allowed too (a derived ``J``); ``hint`` is appended to the message of a bad value.
    ``ValueError`` naming ``what``, the run (row) and the value (or the shape)."""
    check_real(value, what)
    if sign == "positive":
        need = "positive and finite (or NaN: derived)" if nan_ok else "positive and finite"
        kind = "a positive finite number"
    else:
        need, kind = "finite", "a finite number"
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise VehicleEstimationError(f"{what} must be {kind}, got {value!r}" if per == "row" else
                         f"{what} must be a number or a ({num},) array of numbers, got {value!r}") from None
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (num,)):
        raise VehicleEstimationError(f"{what} must be a number or an array of shape ({num},) (one value per row), got shape "
                         f"{arr.shape}" if per == "row" else f"{what} must be a scalar or have shape ({num},) (one "
                         f"value per run), got shape {arr.shape}")
    col = np.array(np.broadcast_to(arr, (num,)), dtype=float)
    if sign is None:
        return col
    ok = np.isfinite(col) & (col > 0.0) if sign == "positive" else np.isfinite(col)
    if nan_ok:
        ok |= np.isnan(col)
    if not ok.all():
        i = int(np.argmax(~ok))
        if per == "row":
            raise ValueError(f"{what}{f' of row {i}' if arr.ndim == 1 else ''} must be {kind}, got {float(col[i])!r}")
        raise ValueError(f"{what}{f', run {i}' if num > 1 else ''} must be {need}, got {float(col[i])!r}{hint}")
    return col


def finite_number(value: Any, what: str, positive: bool = False) -> float:
    """``value`` as a finite float (``positive``: also ``> 0``), or ``ValueError`` naming ``what`` and the value: the
    one check of a scalar setting (a parameter, an environment's or an RL task's option)."""
    need = "a positive finite number" if positive else "a finite number"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {need}, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0.0):
        raise ValueError(f"{what} must be {need}, got {value!r}")
    return v


def _check_positive(name: str, value: Any) -> float:
    check_real(value, f"parameter {name!r}")
    return finite_number(value, f"parameter {name!r}", positive=True)


def _check_finite(name: str, value: Any) -> float:
    return finite_number(value, f"parameter {name!r}")


def check_param(name: str, value: Any) -> float:
    """One parameter value as a float: positive and finite, or (:data:`SIGNED_PARAM_NAMES`) finite;
    ``ValueError`` naming the parameter and the value."""
    return _check_finite(name, value) if name in SIGNED_PARAM_NAMES else _check_positive(name, value)


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle parameters (validated, immutable; the table of the module docstring).

    Raises ``ValueError`` naming the parameter and the value when a positive one is not a positive finite
    number or a signed one (an offset) is not finite. ``J=None`` means "derived": ``((lf + lr) / 2)**2 * m``.
    """

    m: float = 1700.0
    lf: float = 1.5
    lr: float = 1.5
    Cx: float = 150000.0
    Cy: float = 50000.0
    CA: float = 0.5
    J: float | None = None
    mu: float = 1.0
    b_r: float = 0.0
    b_ay: float = 0.0
    b_delta: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "J" and value is None:
                continue
            object.__setattr__(self, f.name, check_param(f.name, value))

    @property
    def inertia(self) -> float:
        """Yaw inertia in use: ``J`` if given, else ``((lf + lr) / 2)**2 * m``."""
        if self.J is not None:
            return self.J
        return derived_inertia(self.lf, self.lr, self.m)

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    @classmethod
    def from_any(cls, params: "VehicleParams | Mapping[str, Any] | None" = None, **overrides: Any) -> "VehicleParams":
        """Build from ``None`` (default vehicle), a mapping or a ``VehicleParams``.

        Names missing from a mapping take the default vehicle's values. An
        unknown name raises ``ValueError`` listing the valid ones. A
        ``VehicleParams`` without overrides is returned as it is (it is
        immutable and already valid).
        """
        if isinstance(params, VehicleParams) and not overrides:
            return params
        if params is None:
            data: dict[str, Any] = {}
        elif isinstance(params, VehicleParams):
            data = params.as_dict(include_derived=False)
        elif isinstance(params, Mapping):
            data = dict(params)
        else:
            raise TypeError(f"params must be a VehicleParams, a mapping or None, got {type(params).__name__}")
        data.update(overrides)
        unknown = sorted(set(data) - set(FIELD_NAMES))
        if unknown:
            raise ValueError(f"unknown parameter name(s) {unknown}; valid names are {list(FIELD_NAMES)}")
        return cls(**data)

    def replace(self, **changes: Any) -> "VehicleParams":
        return VehicleParams.from_any(self, **changes)

    @property
    def has_extras(self) -> bool:
        """Whether a friction coefficient or an offset differs from its default (:data:`EXTRA_DEFAULTS`)."""
        return any(getattr(self, n) != v for n, v in EXTRA_DEFAULTS.items())

    def as_dict(self, include_derived: bool = True, extras: bool | None = None) -> dict[str, float]:
        """Parameters by name. With ``include_derived`` ``J`` is the inertia in use. ``extras``: ``True``
        lists ``mu`` and the offsets, ``False`` leaves them out, ``None`` lists those that differ from their
        defaults (so the dict of a vehicle without them is the classic seven)."""
        d = {name: getattr(self, name) for name in ALL_PARAM_NAMES}
        for name, default in EXTRA_DEFAULTS.items():
            if extras or (extras is None and getattr(self, name) != default):
                d[name] = getattr(self, name)
        if include_derived:
            d["J"] = self.inertia
        elif d["J"] is None:
            del d["J"]
        return d

    def theta(self, names: tuple[str, ...] | list[str] = PARAM_NAMES) -> np.ndarray:
        """The parameters ``names`` as a float array (four-wheel theta order by default); a derived ``J`` is
        NaN (the models derive it from ``lf, lr, m`` per row)."""
        return np.array([np.nan if getattr(self, n) is None else getattr(self, n) for n in names], dtype=float)


def param_columns(params: "VehicleParams | Mapping[str, Any] | None", num: int,
                  per_row: bool = True) -> tuple[dict[str, np.ndarray], bool]:
    """One value per row for every parameter: ``({name: (num,) float array}, J_derived)``, the names of
    :data:`FIELD_NAMES` (the extras at their defaults unless given).

    ``params`` is ``None`` (default vehicle), a :class:`VehicleParams`, or a mapping ``name -> value`` whose
    values are scalars or, when ``per_row``, ``(num,)`` arrays (one vehicle per row); names missing from
    the mapping take the default vehicle's values. Every row is checked as a :class:`VehicleParams` would
    be (positive, or finite for the signed offsets): ``ValueError`` naming the parameter, the row and the value
    (or the shape). ``J`` may be ``None``
    (derived from ``lf, lr, m`` per row: ``J_derived`` is True and the ``J`` column holds the derived
    inertia).
    """
    if isinstance(params, Mapping) and not per_row:
        for name, value in params.items():
            if np.ndim(value) > 0:
                raise ValueError(f"parameter {name!r} must be one number for a single env (per-row values need "
                                 f"a vector env), got shape {np.shape(value)}")
    if params is None or isinstance(params, VehicleParams) or not per_row:
        p = VehicleParams.from_any(params)
        cols = {name: np.full(num, float(value)) for name, value in p.as_dict(extras=True).items()}
        return cols, p.J is None
    if not isinstance(params, Mapping):
        raise ValueError(f"params must be a VehicleParams, a mapping name -> value or None, got {params!r}")
    unknown = sorted(set(params) - set(FIELD_NAMES))
    if unknown:
        raise ValueError(f"unknown parameter name(s) {unknown}; valid names are {list(FIELD_NAMES)}")
    data = DEFAULT_PARAMS.as_dict(include_derived=False, extras=True)
    data.update(params)
    J_derived = data.get("J") is None
    cols: dict[str, np.ndarray] = {}
    for name in FIELD_NAMES:
        if name == "J" and J_derived:
            continue
        cols[name] = per_run_column(data[name], num, f"parameter {name!r}", per="row",
                                    sign="finite" if name in SIGNED_PARAM_NAMES else "positive")
    if J_derived:
        cols["J"] = derived_inertia(cols["lf"], cols["lr"], cols["m"])
    return {name: cols[name] for name in FIELD_NAMES}, J_derived


def derived_inertia(lf, lr, m):
    """Yaw inertia approximation ``((lf + lr) / 2)**2 * m`` (works on arrays)."""
    return ((lf + lr) / 2.0) ** 2 * m


def explicit_inertia(params: Mapping[str, Any]):
    """``J`` of a parameter record whose ``J`` is resolved (an env's ``info["params"]``, a simulation's
    ``params``: scalars or per-row arrays), with NaN where it equals the derived ``((lf + lr) / 2)**2 m``
    (to 1e-12 relative): "derived" for the models and the estimators. ``None`` if ``J`` is absent."""
    if params.get("J") is None:
        return None
    J = np.asarray(params["J"], dtype=float)
    d = np.asarray(params.get("lf", DEFAULT_PARAMS.lf), float), np.asarray(params.get("lr", DEFAULT_PARAMS.lr), float)
    Jd = derived_inertia(d[0], d[1], np.asarray(params.get("m", DEFAULT_PARAMS.m), float))
    out = np.where(np.isclose(J, Jd, rtol=1e-12, atol=0.0), np.nan, J)
    return float(out) if out.ndim == 0 else out


DEFAULT_PARAMS = VehicleParams()
