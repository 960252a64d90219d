"""Shared machinery of the vehicle environments.

Three layers, so that no logic is written twice:

* :class:`VehicleSim` -- ``N`` vehicles in numpy arrays, stepped in ONE batched
  call: argument validation, hidden-parameter draws, RK4 step, process noise,
  validity checks (termination), measurement and measurement noise, info.
  Model-specific subclasses (:class:`~vehicle_env.envs.four_wheel.FourWheelSim`,
  :class:`~vehicle_env.envs.kinematic.KinematicSim`) only say how to advance the
  state and what "valid" means.
* :class:`VehicleEnv` -- a :class:`gymnasium.Env` that steps a batch of ONE
  vehicle through the same :class:`VehicleSim`.
* :class:`VehicleVectorEnv` -- a native :class:`gymnasium.vector.VectorEnv`
  that steps ``num_envs`` vehicles through the same :class:`VehicleSim`
  (next-step autoreset, the gymnasium 1.x default).

Randomness comes only from the environment's ``np_random`` (seeded by
``reset(seed=...)``). Per reset the draws happen in this order: hidden
parameters (in ``ALL_PARAM_NAMES`` order), then measurement noise of the first
observation. Per step: process noise, then measurement noise. A zero noise std
draws nothing.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np
import gymnasium as gym
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..models import make_model
from ..params import ALL_PARAM_NAMES, VehicleParams, derived_inertia

__all__ = ["VehicleSim", "VehicleEnv", "VehicleVectorEnv", "validate_param_ranges"]

RENDER_MODES = ["rgb_array"]


def validate_param_ranges(param_ranges: Mapping[str, Any] | None) -> dict[str, tuple[float, float]]:
    """Check ``{name: (low, high)}``; raise ``ValueError`` naming the offender.

    Valid names are :data:`~vehicle_env.params.ALL_PARAM_NAMES`; ``low`` and
    ``high`` must be finite, positive and ``low <= high`` (``low == high`` pins
    the parameter).
    """
    if param_ranges is None:
        return {}
    if not isinstance(param_ranges, Mapping):
        raise ValueError(f"param_ranges must be a mapping name -> (low, high), got {param_ranges!r}")
    out: dict[str, tuple[float, float]] = {}
    for name, rng in param_ranges.items():
        if name not in ALL_PARAM_NAMES:
            raise ValueError(
                f"unknown parameter name {name!r} in param_ranges; valid names are {list(ALL_PARAM_NAMES)}"
            )
        try:
            low, high = (float(v) for v in rng)
        except (TypeError, ValueError):
            raise ValueError(f"param_ranges[{name!r}] must be a pair (low, high) of numbers, got {rng!r}") from None
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValueError(f"param_ranges[{name!r}] must be finite, got {rng!r}")
        if low <= 0.0:
            raise ValueError(f"param_ranges[{name!r}] must be positive (parameters are positive), got {rng!r}")
        if low > high:
            raise ValueError(f"param_ranges[{name!r}] has low > high: {rng!r}")
        out[name] = (low, high)
    return out


def _per_channel(value: Any, names: Sequence[str], what: str) -> np.ndarray:
    """A non-negative finite std per channel from a scalar or a sequence."""
    n = len(names)
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != n):
        raise ValueError(f"{what} must be a scalar or a sequence of {n} values {list(names)}, got {value!r}")
    arr = np.broadcast_to(arr, (n,)).astype(float)
    for i, name in enumerate(names):
        if not (math.isfinite(arr[i]) and arr[i] >= 0.0):
            raise ValueError(f"{what} for channel {name!r} must be a finite number >= 0, got {arr[i]!r}")
    return arr


class VehicleSim:
    """``num`` vehicles of one model, as batched numpy arrays.

    Subclasses set the class attributes below and implement :meth:`_advance`
    (one noise-free step of the extended state) and may extend :meth:`_invalid`.

    Arrays (``N = num``): ``x (N, nxe)`` extended state (model state first,
    then any extra integrated quantities, e.g. the four-wheel pose);
    ``u (N, nu)`` last applied action; ``t (N,)``; ``steps (N,)``;
    ``p[name] (N,)`` true parameters by name (``J`` resolved); ``theta (N, ntheta)``.
    """

    model_name: str = ""
    action_low: np.ndarray
    action_high: np.ndarray
    #: sensor range per measurement channel, by sensor (observations saturate here)
    obs_high: dict[str, np.ndarray]
    #: validity range per state channel (leaving it terminates the episode)
    state_high: np.ndarray
    default_measurement_noise: dict[str, tuple[float, ...]]
    default_process_noise: tuple[float, ...]
    default_initial_state: tuple[float, ...]
    default_max_episode_steps: int
    #: title and ``((label, state index), ...)`` time traces of the rgb_array frame
    render_title: str = "vehicle"
    render_traces: tuple[tuple[str, int], ...] = ()

    def __init__(
        self,
        num: int = 1,
        params: VehicleParams | Mapping[str, Any] | None = None,
        param_ranges: Mapping[str, Any] | None = None,
        dt: float | None = None,
        substeps: int = 1,
        sensor: str = "full-state",
        measurement_noise: float | Sequence[float] | None = None,
        process_noise: float | Sequence[float] | None = None,
        initial_state: Sequence[float] | None = None,
        max_episode_steps: int | None = None,
    ) -> None:
        if int(num) != num or num < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num!r}")
        self.num = int(num)
        self.params = VehicleParams.from_any(params)
        self.param_ranges = validate_param_ranges(param_ranges)
        self.model = make_model(self.model_name, dt=dt, sensor=sensor, substeps=substeps,
                                CA=self.params.CA, J=self.params.J)
        self.dt = self.model.dt
        self.substeps = self.model.substeps
        self.sensor = sensor
        self.nx, self.nu, self.nz = self.model.nx, self.model.nu, self.model.nz
        self.state_names = self.model.state_names
        self.input_names = self.model.input_names
        self.measurement_names = self.model.measurement_names
        self.param_names = self.model.param_names
        if measurement_noise is None:
            measurement_noise = self.default_measurement_noise[sensor]
        if process_noise is None:
            process_noise = self.default_process_noise
        self.measurement_noise = _per_channel(measurement_noise, self.measurement_names, "measurement_noise")
        self.process_noise = _per_channel(process_noise, self.state_names, "process_noise")
        self._meas_noisy = bool(np.any(self.measurement_noise > 0))
        self._proc_noisy = bool(np.any(self.process_noise > 0))
        self.initial_state = self.check_state(
            self.default_initial_state if initial_state is None else initial_state, "initial_state")
        if max_episode_steps is not None and (int(max_episode_steps) != max_episode_steps or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {max_episode_steps!r}")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.obs_hi = self.obs_high[sensor]

        N = self.num
        self.x = np.zeros((N, self.nx + self.n_extra))
        self.u = np.zeros((N, self.nu))
        self.t = np.zeros(N)
        self.steps = np.zeros(N, dtype=np.int64)
        self.p = {name: np.full(N, float(value)) for name, value in self.params.as_dict().items()}
        self.theta = np.stack([self.p[n] for n in self.param_names], axis=-1)
        self.clipped = np.zeros(N, dtype=bool)
        self.reason = np.full(N, "", dtype=object)

    n_extra: int = 0  # extra integrated quantities appended to the state

    # --- validation ------------------------------------------------------
    def check_state(self, state: Any, what: str) -> np.ndarray:
        """Validate one initial state ``(nx,)``; ``ValueError`` naming channel and value."""
        arr = np.asarray(state, dtype=float)
        if arr.shape != (self.nx,):
            raise ValueError(f"{what} must have shape ({self.nx},) {list(self.state_names)}, got shape {arr.shape}")
        for i, name in enumerate(self.state_names):
            if not math.isfinite(arr[i]):
                raise ValueError(f"{what} channel {name!r} (index {i}) is not finite: {arr[i]!r}")
            if abs(arr[i]) > self.state_high[i]:
                raise ValueError(f"{what} channel {name!r} = {arr[i]!r} is outside the valid range "
                                 f"[-{self.state_high[i]:g}, {self.state_high[i]:g}]")
        return arr

    def check_action(self, action: Any, batched: bool) -> tuple[np.ndarray, np.ndarray]:
        """Validate and clip. Returns ``(clipped (N, nu), was_clipped (N,))``.

        Raises ``ValueError`` on a wrong shape (expected vs got) or a non-finite
        entry (naming env index, channel and value).
        """
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"action must be an array of numbers {list(self.input_names)}, got {action!r}") from None
        expected = (self.num, self.nu) if batched else (self.nu,)
        if a.shape != expected:
            raise ValueError(f"action must have shape {expected} {list(self.input_names)}, got shape {a.shape}")
        a = a.reshape(self.num, self.nu)
        finite = np.isfinite(a)
        if not finite.all():
            i, j = np.argwhere(~finite)[0]
            where = f"env {i}, " if batched else ""
            raise ValueError(f"action is not finite: {where}channel {self.input_names[j]!r} (index {j}) "
                             f"is {a[i, j]!r}")
        c = np.clip(a, self.action_low, self.action_high)
        return c, (c != a).any(axis=-1)

    # --- resets ----------------------------------------------------------
    def reset_rows(self, rows: np.ndarray | None, rng: np.random.Generator,
                   initial_state: np.ndarray | None = None) -> None:
        """Reset the rows ``rows`` (bool mask ``(N,)`` or ``None`` = all): draw params, set state."""
        idx = np.arange(self.num) if rows is None else np.flatnonzero(rows)
        k = idx.size
        if k == 0:
            return
        for name in ALL_PARAM_NAMES:
            if name in self.param_ranges:
                low, high = self.param_ranges[name]
                self.p[name][idx] = rng.uniform(low, high, size=k)
        if self.params.J is None and "J" not in self.param_ranges:
            self.p["J"][idx] = derived_inertia(self.p["lf"][idx], self.p["lr"][idx], self.p["m"][idx])
        for j, name in enumerate(self.param_names):
            self.theta[idx, j] = self.p[name][idx]
        x0 = self.initial_state if initial_state is None else initial_state
        self.x[idx, :self.nx] = x0
        self.x[idx, self.nx:] = 0.0
        self.u[idx] = 0.0
        self.t[idx] = 0.0
        self.steps[idx] = 0
        self.clipped[idx] = False
        self.reason[idx] = ""

    # --- dynamics ---------------------------------------------------------
    def _advance(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Noise-free step of the extended state ``(N, nxe)``."""
        raise NotImplementedError

    def _invalid(self, x_new: np.ndarray) -> tuple[np.ndarray, list]:
        """Rows whose new state is invalid, and a function building the reason of one row."""
        state = x_new[:, :self.nx]
        bad_finite = ~np.isfinite(x_new).all(axis=-1)
        bad_range = (np.abs(state) > self.state_high).any(axis=-1) & ~bad_finite
        return bad_finite | bad_range, [(bad_finite, self._reason_nonfinite), (bad_range, self._reason_range)]

    def _reason_nonfinite(self, i: int, x_old: np.ndarray, x_new: np.ndarray) -> str:
        return (f"non-finite state after the step ({dict(zip(self.state_names, x_new[:self.nx].tolist()))}); "
                "the returned state is the last valid one")

    def _reason_range(self, i: int, x_old: np.ndarray, x_new: np.ndarray) -> str:
        j = int(np.argmax(np.abs(x_new[:self.nx]) > self.state_high))
        return (f"state left the valid range: {self.state_names[j]}={x_new[j]:.6g} outside "
                f"[-{self.state_high[j]:g}, {self.state_high[j]:g}]; the returned state is the last valid one")

    def step(self, u: np.ndarray, clipped: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Advance all rows by one step with the (validated, clipped) action ``u (N, nu)``.

        Returns ``(terminated (N,), truncated (N,))``. Invalid rows keep their
        last valid state and time, and get a termination reason.
        """
        x_old = self.x
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            x_new = self._advance(x_old, u)
            if self._proc_noisy:
                x_new[:, :self.nx] += self.process_noise * rng.standard_normal((self.num, self.nx))
            bad, kinds = self._invalid(x_new)
        self.u = u
        self.clipped = clipped
        self.steps += 1
        if bad.any():
            self.reason = np.full(self.num, "", dtype=object)
            for mask, fn in kinds:
                for i in np.flatnonzero(mask):
                    if not self.reason[i]:
                        self.reason[i] = fn(int(i), x_old[i], x_new[i])
            x_new[bad] = x_old[bad]
            self.x = x_new
            self.t = np.where(bad, self.t, self.t + self.dt)
        else:
            if self.reason.any():
                self.reason = np.full(self.num, "", dtype=object)
            self.x = x_new
            self.t = self.t + self.dt
        if self.max_episode_steps is None:
            truncated = np.zeros(self.num, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps
        return bad, truncated

    # --- measurement and info -------------------------------------------
    def observe(self, rng: np.random.Generator) -> np.ndarray:
        """Noisy measurement ``(N, nz)`` of the current state (saturated to the sensor range)."""
        z = self.model._mod.measure(self.x[:, :self.nx], self.u, self.theta, self.sensor, **self._consts())
        if self._meas_noisy:
            z = z + self.measurement_noise * rng.standard_normal((self.num, self.nz))
        return np.clip(z, -self.obs_hi, self.obs_hi)

    def _consts(self) -> dict:
        return {}

    @property
    def pose(self) -> np.ndarray:
        """``(N, 3)`` planar pose ``[X, Y, psi]``."""
        raise NotImplementedError

    def info(self) -> dict[str, Any]:
        """Info of all rows as a dict of fresh arrays."""
        return {
            "state": self.x[:, :self.nx].copy(),
            "pose": self.pose.copy(),
            "params": {name: v.copy() for name, v in self.p.items()},
            "t": self.t.copy(),
            "action_clipped": self.clipped.copy(),
            "applied_action": self.u.copy(),
            "termination_reason": self.reason.copy(),
        }

    def params_row(self, i: int = 0) -> VehicleParams:
        """True parameters of row ``i`` as a :class:`VehicleParams` (``J=None`` if derived)."""
        d = {name: float(v[i]) for name, v in self.p.items()}
        if self.params.J is None and "J" not in self.param_ranges:
            d["J"] = None
        return VehicleParams(**d)

    def info_row(self, i: int = 0) -> dict[str, Any]:
        """Info of row ``i`` (scalars as Python floats/bools/str)."""
        return {
            "state": self.x[i, :self.nx].copy(),
            "pose": self.pose[i].copy(),
            "params": {name: float(v[i]) for name, v in self.p.items()},
            "t": float(self.t[i]),
            "action_clipped": bool(self.clipped[i]),
            "applied_action": self.u[i].copy(),
            "termination_reason": str(self.reason[i]),
        }


def _renderer(env):
    """The env's renderer (made on first use), or ``None`` with a warning when it has no render mode."""
    if env.render_mode is None:
        gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to the constructor")
        return None
    if env._renderer is None:
        from .rendering import VehicleRenderer  # matplotlib is imported only when rendering

        env._renderer = VehicleRenderer(env.sim, env.sim.render_title, env.sim.render_traces)
    return env._renderer


def _close_renderer(env) -> None:
    if env._renderer is not None:
        env._renderer.close()
        env._renderer = None


def _check_render_mode(render_mode: str | None) -> str | None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"unknown render_mode {render_mode!r}; valid render modes are {[None] + RENDER_MODES}")
    return render_mode


def _reset_options(sim: VehicleSim, options: Mapping[str, Any] | None, batched: bool) -> np.ndarray | None:
    """Parse ``reset(options=...)``: only ``"initial_state"`` (``(nx,)``, or ``(N, nx)`` for a vector env)."""
    if not options:
        return None
    unknown = sorted(set(options) - {"initial_state"})
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; valid options are ['initial_state']")
    x0 = options.get("initial_state")
    if x0 is None:
        return None
    arr = np.asarray(x0, dtype=float)
    if batched and arr.ndim == 2:
        if arr.shape[0] != sim.num:
            raise ValueError(f"options['initial_state'] must have shape ({sim.nx},) or ({sim.num}, {sim.nx}), "
                             f"got shape {arr.shape}")
        return np.stack([sim.check_state(row, f"options['initial_state'][{i}]") for i, row in enumerate(arr)])
    return sim.check_state(arr, "options['initial_state']")


class VehicleEnv(gym.Env):
    """Base of the single-vehicle environments: a batch of one through :class:`VehicleSim`.

    Subclasses set :attr:`sim_cls` and the metadata. Reward is always ``0.0``.
    """

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10}
    sim_cls: type[VehicleSim] = VehicleSim

    def __init__(self, render_mode: str | None = None, **sim_kwargs: Any) -> None:
        self.render_mode = _check_render_mode(render_mode)
        self.sim = self.sim_cls(num=1, **sim_kwargs)
        self.model = self.sim.model
        self.dt = self.sim.dt
        self.action_space = spaces.Box(self.sim.action_low, self.sim.action_high, dtype=np.float64)
        self.observation_space = spaces.Box(-self.sim.obs_hi, self.sim.obs_hi, dtype=np.float64)
        self._renderer = None
        self._history: list[tuple[float, np.ndarray, np.ndarray]] = []

    # gymnasium API ---------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        x0 = _reset_options(self.sim, options, batched=False)
        self.sim.reset_rows(None, self.np_random, x0)
        obs = self.sim.observe(self.np_random)[0]
        self._history = []
        self._record()
        return obs, self.sim.info_row(0)

    def step(self, action):
        u, clipped = self.sim.check_action(action, batched=False)
        terminated, truncated = self.sim.step(u, clipped, self.np_random)
        obs = self.sim.observe(self.np_random)[0]
        self._record()
        return obs, 0.0, bool(terminated[0]), bool(truncated[0]), self.sim.info_row(0)

    def render(self):
        renderer = _renderer(self)
        if renderer is None:
            return None
        t = np.array([h[0] for h in self._history])
        poses = np.array([h[1] for h in self._history])
        states = np.array([h[2] for h in self._history])
        return renderer.draw([poses], t, states)

    def close(self):
        _close_renderer(self)

    # helpers -------------------------------------------------------------
    def _record(self) -> None:
        if self.render_mode is not None:
            self._history.append((float(self.sim.t[0]), self.sim.pose[0].copy(), self.sim.x[0, :self.sim.nx].copy()))

    @property
    def state(self) -> np.ndarray:
        """True state ``(nx,)`` (a copy)."""
        return self.sim.x[0, :self.sim.nx].copy()

    @property
    def theta(self) -> np.ndarray:
        """True parameters in the model's theta order ``(ntheta,)`` (a copy)."""
        return self.sim.theta[0].copy()

    @property
    def params(self) -> VehicleParams:
        """True parameters of the current episode (``J=None`` when it is derived from ``lf, lr, m``)."""
        return self.sim.params_row(0)


class VehicleVectorEnv(VectorEnv):
    """Base of the native vector environments: ``num_envs`` vehicles in one batched :class:`VehicleSim`.

    Autoreset: :attr:`gymnasium.vector.AutoresetMode.NEXT_STEP` -- the step
    after a sub-env terminated or truncated resets it (its action is ignored,
    reward 0, terminated/truncated False, ``applied_action`` 0) and returns its
    first observation of the new episode. Info is a dict of arrays with leading
    dim ``num_envs``.
    """

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10,
                                "autoreset_mode": AutoresetMode.NEXT_STEP}
    sim_cls: type[VehicleSim] = VehicleSim
    #: at most this many vehicles are drawn by :meth:`render`
    render_max_vehicles: int = 16

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **sim_kwargs: Any) -> None:
        self.render_mode = _check_render_mode(render_mode)
        self.sim = self.sim_cls(num=num_envs, **sim_kwargs)
        self.num_envs = self.sim.num
        self.model = self.sim.model
        self.dt = self.sim.dt
        self.single_action_space = spaces.Box(self.sim.action_low, self.sim.action_high, dtype=np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = spaces.Box(-self.sim.obs_hi, self.sim.obs_hi, dtype=np.float64)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        self._renderer = None
        self._history: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._start = np.zeros(self.num_envs, dtype=np.int64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        x0 = _reset_options(self.sim, options, batched=True)
        if x0 is not None and x0.ndim == 2:
            self.sim.reset_rows(None, self.np_random, self.sim.initial_state)
            self.sim.x[:, :self.sim.nx] = x0
        else:
            self.sim.reset_rows(None, self.np_random, x0)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        obs = self.sim.observe(self.np_random)
        self._history = []
        self._start[:] = 0
        self._record()
        return obs, self.sim.info()

    def step(self, actions):
        sim = self.sim
        u, clipped = sim.check_action(actions, batched=True)
        done = self._prev_done
        terminated, truncated = sim.step(u, clipped, self.np_random)
        if done.any():
            sim.reset_rows(done, self.np_random)
            terminated[done] = False
            truncated[done] = False
            if self.render_mode is not None:
                self._start[done] = len(self._history)
        self._prev_done = terminated | truncated
        obs = sim.observe(self.np_random)
        self._record()
        return obs, np.zeros(self.num_envs), terminated, truncated, sim.info()

    def render(self):
        """One overview frame ``(H, W, 3) uint8`` of the first :attr:`render_max_vehicles` vehicles, as a 1-tuple."""
        renderer = _renderer(self)
        if renderer is None:
            return None
        k = min(self.num_envs, self.render_max_vehicles)
        poses = np.array([h[1][:k] for h in self._history])   # (T, k, 3)
        paths = [poses[self._start[i]:, i] for i in range(k)]
        t = np.array([h[0][0] for h in self._history])[self._start[0]:]
        states = np.array([h[2][0] for h in self._history])[self._start[0]:]
        return (renderer.draw(paths, t, states),)

    def close_extras(self, **kwargs: Any) -> None:
        _close_renderer(self)

    def _record(self) -> None:
        if self.render_mode is not None:
            k = min(self.num_envs, self.render_max_vehicles)
            self._history.append((self.sim.t[:k].copy(), self.sim.pose[:k].copy(), self.sim.x[:k, :self.sim.nx].copy()))
