"""Vehicle parameters: one validated, immutable container.

``VehicleParams`` holds the physical parameters of the simulated vehicle under
the names used throughout the project (and by the paper):

========  ===========================================  =========  ===========
name      meaning                                      unit       default
========  ===========================================  =========  ===========
``m``     vehicle mass                                 kg         1700
``lf``    centre of gravity to front axle              m          1.5
``lr``    centre of gravity to rear axle               m          1.5
``Cx``    longitudinal tyre stiffness (per tyre)       N          150000
``Cy``    cornering stiffness (per tyre)               N/rad      50000
``CA``    air-drag coefficient (force = CA * vx**2)    kg/m       0.5
``J``     yaw moment of inertia                        kg m^2     ((lf+lr)/2)**2 * m
========  ===========================================  =========  ===========

The defaults are the "actual" values of the paper's Table III. ``J`` is derived
from ``lf, lr, m`` unless it is given explicitly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

#: Names of the parameters an estimator may estimate, in the four-wheel model's theta order (``J`` NaN in a
#: theta vector means "derived from ``lf, lr, m``").
PARAM_NAMES: tuple[str, ...] = ("lf", "lr", "m", "Cx", "Cy", "CA", "J")
#: Every field of :class:`VehicleParams`.
ALL_PARAM_NAMES: tuple[str, ...] = ("m", "lf", "lr", "Cx", "Cy", "CA", "J")
UNITS: dict[str, str] = {
    "m": "kg", "lf": "m", "lr": "m", "Cx": "N", "Cy": "N/rad", "CA": "kg/m", "J": "kg m^2",
}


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


def _check_positive(name: str, value: Any) -> float:
    check_real(value, f"parameter {name!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name!r} must be a positive finite number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"parameter {name!r} must be a positive finite number, got {value!r}")
    return v


@dataclass(frozen=True)
class VehicleParams:
    """Physical vehicle parameters (validated, immutable).

    Raises ``ValueError`` naming the parameter and the value when one is not a
    positive finite number. ``J=None`` means "derived": ``((lf + lr) / 2)**2 * m``.
    """

    m: float = 1700.0
    lf: float = 1.5
    lr: float = 1.5
    Cx: float = 150000.0
    Cy: float = 50000.0
    CA: float = 0.5
    J: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "J" and value is None:
                continue
            object.__setattr__(self, f.name, _check_positive(f.name, value))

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
        unknown = sorted(set(data) - set(ALL_PARAM_NAMES))
        if unknown:
            raise ValueError(f"unknown parameter name(s) {unknown}; valid names are {list(ALL_PARAM_NAMES)}")
        return cls(**data)

    def replace(self, **changes: Any) -> "VehicleParams":
        return VehicleParams.from_any(self, **changes)

    def as_dict(self, include_derived: bool = True) -> dict[str, float]:
        """Parameters by name. With ``include_derived`` ``J`` is the inertia in use."""
        d = {name: getattr(self, name) for name in ALL_PARAM_NAMES}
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
    """One value per row for every parameter: ``({name: (num,) float array}, J_derived)``.

    ``params`` is ``None`` (default vehicle), a :class:`VehicleParams`, or a mapping ``name -> value`` whose
    values are scalars or, when ``per_row``, ``(num,)`` arrays (one vehicle per row); names missing from
    the mapping take the default vehicle's values. Every row is checked as a :class:`VehicleParams` would
    be: ``ValueError`` naming the parameter, the row and the value (or the shape). ``J`` may be ``None``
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
        cols = {name: np.full(num, float(value)) for name, value in p.as_dict().items()}
        return cols, p.J is None
    if not isinstance(params, Mapping):
        raise ValueError(f"params must be a VehicleParams, a mapping name -> value or None, got {params!r}")
    unknown = sorted(set(params) - set(ALL_PARAM_NAMES))
    if unknown:
        raise ValueError(f"unknown parameter name(s) {unknown}; valid names are {list(ALL_PARAM_NAMES)}")
    data = DEFAULT_PARAMS.as_dict(include_derived=False)
    data.update(params)
    J_derived = data.get("J") is None
    cols: dict[str, np.ndarray] = {}
    for name in ALL_PARAM_NAMES:
        if name == "J" and J_derived:
            continue
        value = data[name]
        check_real(value, f"parameter {name!r}")
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"parameter {name!r} must be a positive finite number, got {value!r}") from None
        if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (num,)):
            raise ValueError(f"parameter {name!r} must be a number or an array of shape ({num},) (one value per "
                             f"row), got shape {arr.shape}")
        col = np.array(np.broadcast_to(arr, (num,)), dtype=float)
        bad = ~(np.isfinite(col) & (col > 0.0))
        if bad.any():
            i = int(np.argmax(bad))
            row = f" of row {i}" if arr.ndim == 1 else ""
            raise ValueError(f"parameter {name!r}{row} must be a positive finite number, got {float(col[i])!r}")
        cols[name] = col
    if J_derived:
        cols["J"] = derived_inertia(cols["lf"], cols["lr"], cols["m"])
    return {name: cols[name] for name in ALL_PARAM_NAMES}, J_derived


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
