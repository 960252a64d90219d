"""The :class:`Profile` container: a sampled input sequence evaluated by zero-order hold.

A profile is what "plays the driver" of an environment: ``profile(t)`` returns
the action to apply at time ``t`` (s). Every profile of the project --
synthetic, highway-env scenario or recorded file -- is one :class:`Profile`:

* ``u (T, nu)``: inputs sampled at ``t_k = k * dt`` (``k = 0 .. T-1``); the
  value ``u[k]`` is held over ``[t_k, t_k + dt)`` (zero-order hold, which is
  also how the environments and the RK4 models apply an action over a step);
* ``initial_state (nx,)``: the state the environment should start in for the
  profile to make sense (e.g. the scenario's initial speed);
* ``signals``: optional extra sampled traces on the same grid (``"v_ref"``,
  ``"x_ref"``...), e.g. the speed the inputs were designed for;
* ``metadata``: a JSON-serialisable dict (source, seed, scenario, config,
  truncation reason, ...).

Evaluation is vectorised: ``profile(2.0) -> (nu,)``,
``profile(np.arange(T) * dt) -> (T, nu)``; times before 0 give ``u[0]``,
times after the end hold the last sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..envs.four_wheel import FourWheelSim
from ..envs.kinematic import KinematicSim
from ..models import four_wheel as _fw
from ..models import kinematic as _kin
from ..params import check_real

MODEL_INPUTS: dict[str, tuple[str, ...]] = {"kinematic": _kin.INPUT_NAMES, "four-wheel": _fw.INPUT_NAMES}
MODEL_STATES: dict[str, tuple[str, ...]] = {"kinematic": _kin.STATE_NAMES, "four-wheel": _fw.STATE_NAMES}


def action_bounds(model: str) -> tuple[np.ndarray, np.ndarray]:
    """The environment's action box ``(low (nu,), high (nu,))``: actions outside are clipped by the env."""
    check_model(model)
    Sim = KinematicSim if model == "kinematic" else FourWheelSim
    return np.array(Sim.action_low, dtype=float), np.array(Sim.action_high, dtype=float)


def check_model(model: str) -> str:
    if model not in MODEL_INPUTS:
        raise ValueError(f"unknown model {model!r}; valid models are {list(MODEL_INPUTS)}")
    return model


def _jsonable(obj: Any) -> Any:
    """Recursively turn numpy scalars/arrays and tuples into JSON-friendly objects."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return repr(obj)
    return obj


@dataclass(frozen=True)
class Profile:
    """A sampled, zero-order-hold input profile (see the module docstring).

    Attributes:
        name: profile name (``"sine-steer"``, ``"highway:roundabout-v0"``, a file path, ...).
        model: ``"kinematic"`` (``u = [delta, a]``) or ``"four-wheel"`` (``u = [s_FL, s_FR, s_RL, s_RR, delta]``).
        u: ``(T, nu)`` the inputs, ``u[k]`` held over ``[k dt, (k+1) dt)``.
        dt: sample period (s).
        initial_state: ``(nx,)`` suggested initial state of the environment.
        metadata: JSON-serialisable description of how the profile was made.
        signals: extra traces ``{name: (T,)}`` sampled on the same grid.
    """

    name: str
    model: str
    u: np.ndarray
    dt: float
    initial_state: np.ndarray
    metadata: Mapping[str, Any] = field(default_factory=dict)
    signals: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_model(self.model)
        nu = len(MODEL_INPUTS[self.model])
        nx = len(MODEL_STATES[self.model])
        check_real(self.u, f"profile {self.name!r}: u")
        check_real(self.initial_state, f"profile {self.name!r}: initial_state")
        u = np.array(self.u, dtype=float)
        if u.ndim != 2 or u.shape[1] != nu or u.shape[0] < 1:
            raise ValueError(f"profile {self.name!r}: u must have shape (T>=1, {nu}) for the {self.model} model, "
                             f"got {u.shape}")
        if not np.all(np.isfinite(u)):
            bad = int(np.argwhere(~np.isfinite(u))[0, 0])
            raise ValueError(f"profile {self.name!r}: u has a non-finite value at sample {bad}")
        dt = float(self.dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"profile {self.name!r}: dt must be a positive finite number, got {self.dt!r}")
        x0 = np.array(self.initial_state, dtype=float).reshape(-1)
        if x0.shape != (nx,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"profile {self.name!r}: initial_state must be {nx} finite numbers for the "
                             f"{self.model} model, got {self.initial_state!r}")
        sig = {}
        for k, v in dict(self.signals).items():
            check_real(v, f"profile {self.name!r}: signal {k!r}")
            a = np.array(v, dtype=float).reshape(-1)
            if a.shape != (u.shape[0],):
                raise ValueError(f"profile {self.name!r}: signal {k!r} must have shape ({u.shape[0]},), got {a.shape}")
            a.setflags(write=False)
            sig[str(k)] = a
        u.setflags(write=False)
        x0.setflags(write=False)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "initial_state", x0)
        object.__setattr__(self, "signals", sig)
        object.__setattr__(self, "metadata", _jsonable(dict(self.metadata)))

    # --- sizes and grid ----------------------------------------------------
    @property
    def nu(self) -> int:
        return self.u.shape[1]

    @property
    def n_samples(self) -> int:
        return self.u.shape[0]

    @property
    def t(self) -> np.ndarray:
        """Sample times ``(T,)``: ``k * dt``."""
        return np.arange(self.n_samples) * self.dt

    @property
    def duration(self) -> float:
        """``T * dt`` (s): the last sample is held until then."""
        return self.n_samples * self.dt

    @property
    def input_names(self) -> tuple[str, ...]:
        return MODEL_INPUTS[self.model]

    @property
    def state_names(self) -> tuple[str, ...]:
        return MODEL_STATES[self.model]

    # --- evaluation --------------------------------------------------------
    def index(self, t) -> np.ndarray:
        """Sample index held at time(s) ``t`` (same shape as ``t``, ints in ``[0, T-1]``)."""
        t = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError(f"profile {self.name!r}: time must be finite, got {t!r}")
        # the 1e-9 guard makes k * dt (computed as a float sum or product) land on sample k
        k = np.floor(t / self.dt + 1e-9).astype(np.int64)
        return np.clip(k, 0, self.n_samples - 1)

    def __call__(self, t) -> np.ndarray:
        """Action(s) at time(s) ``t``: float -> ``(nu,)``, ``(T,)`` -> ``(T, nu)``."""
        return self.u[self.index(t)].copy()

    def signal(self, name: str, t) -> np.ndarray:
        """Zero-order-hold value of the extra trace ``name`` at ``t``."""
        if name not in self.signals:
            raise ValueError(f"profile {self.name!r} has no signal {name!r}; it has {sorted(self.signals)}")
        return self.signals[name][self.index(t)].copy()

    def truncated(self, n: int, reason: str) -> "Profile":
        """The first ``n`` samples, with ``metadata["truncated_reason"]`` set."""
        n = int(n)
        if not 1 <= n <= self.n_samples:
            raise ValueError(f"profile {self.name!r}: cannot truncate to {n} samples (has {self.n_samples})")
        md = dict(self.metadata)
        md["truncated_reason"] = reason
        md["truncated_at"] = n * self.dt
        return Profile(self.name, self.model, self.u[:n], self.dt, self.initial_state, md,
                       {k: v[:n] for k, v in self.signals.items()})

    def __repr__(self) -> str:
        return (f"Profile(name={self.name!r}, model={self.model!r}, duration={self.duration:g} s, dt={self.dt:g}, "
                f"T={self.n_samples})")


def window_average(values: np.ndarray, dt_in: float, dt_out: float, n_out: int) -> np.ndarray:
    """Resample a zero-order-hold signal by averaging it over each output window.

    ``values (N, ...)`` is held over ``[i dt_in, (i+1) dt_in)``; the result
    ``(n_out, ...)`` holds the mean of the signal over ``[k dt_out, (k+1) dt_out)``.
    Integrals are preserved exactly (so a resampled acceleration changes the speed
    by the same amount over each output window); if ``dt_out`` is a multiple of
    ``dt_in`` or vice versa the result is exact zero-order hold / block mean.
    Beyond the end the last value is held.
    """
    values = np.asarray(values, dtype=float)
    n_in = values.shape[0]
    edges_in = np.arange(n_in + 1) * dt_in
    cum = np.concatenate([np.zeros((1,) + values.shape[1:]), np.cumsum(values * dt_in, axis=0)], axis=0)
    edges_out = np.arange(n_out + 1) * dt_out

    def cumulative(tq):
        flat = cum.reshape(n_in + 1, -1)
        inside = np.stack([np.interp(tq, edges_in, flat[:, j]) for j in range(flat.shape[1])], axis=-1)
        over = np.clip(tq - edges_in[-1], 0.0, None)[:, None] * values[-1].reshape(1, -1)
        return (inside + over).reshape((len(tq),) + values.shape[1:])

    c = cumulative(edges_out)
    return (c[1:] - c[:-1]) / dt_out
