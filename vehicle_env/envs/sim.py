"""The simulator core of the environments: ``N`` vehicles of one model in numpy arrays, stepped in one call.

:class:`VehicleSim` does what the single and the vector environments share:
it resolves and validates a :class:`~vehicle_env.envs.config.SimConfig` for
``N`` rows (per-row parameters and noise levels), draws hidden parameters,
advances all rows with the model's RK4 step, adds process noise, checks
validity (termination), measures with measurement noise, and builds the info.
Model-specific subclasses (:class:`~vehicle_env.envs.four_wheel.FourWheelSim`,
:class:`~vehicle_env.envs.kinematic.KinematicSim`) only say how to advance the
state and what "valid" means.

The simulator owns no randomness: the environments pass it one generator per
row for the hidden-parameter draws (uniform over ``param_ranges``, one number
per ranged parameter in ``ALL_PARAM_NAMES`` order, at every reset of the row)
and a :class:`~vehicle_env.streams.RowStreams` for the noise (per row: the
first observation's measurement noise at a reset; per step process noise, then
measurement noise; a row whose std is all zero draws nothing, and a row that is
being reset instead of stepped draws no process noise).

**Input delay.** With ``input_delay = d dt`` the vehicle moves under the action
given ``d`` steps before (the actions before the episode are 0, the reset's "last
action"): the simulator keeps the last ``d`` commands per row. ``u`` is the
action that acted during the last step (``info["applied_action"]``),
``u_measured`` the measurement of the action given to that step
(``info["measured_action"]``: the command, its sensor offset and its noise).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ..defaults import INITIAL_STATE, MEASUREMENT_NOISE, PROCESS_NOISE
from ..models import make_model
from ..models.spec import MODELS
from ..limits import check_memory
from ..params import ALL_PARAM_NAMES, EXTRA_DEFAULTS, EXTRA_PARAM_NAMES, VehicleParams, check_real, derived_inertia, param_columns
from ..streams import RowStreams
from .config import MODEL_DEFAULT, SimConfig, noise_table, validate_param_ranges

__all__ = ["VehicleSim"]


#: bytes per row of a vector env (its random streams, state, noise tables, parameters, the step's work arrays)
ROW_BYTES = 16384


def action_rows(action: Any, num: int, names: Sequence[str], batched: bool) -> np.ndarray:
    """The action as a ``(num, len(names))`` float array, from ``(len(names),)`` or, ``batched``, ``(num,
    len(names))``: ``ValueError`` for something that is not numbers, a wrong shape (expected vs got) or a non-finite
    entry (naming the env index, channel and value). The one check of an environment's and an RL task's action."""
    try:
        a = np.asarray(action, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"action must be an array of numbers {list(names)}, got {action!r}") from None
    expected = (num, len(names)) if batched else (len(names),)
    if a.shape != expected:
        raise ValueError(f"action must have shape {expected} {list(names)}, got shape {a.shape}")
    a = a.reshape(num, len(names))
    finite = np.isfinite(a)
    if not finite.all():
        i, j = np.argwhere(~finite)[0]
        where = f"env {i}, " if batched else ""
        raise ValueError(f"action is not finite: {where}channel {names[j]!r} (index {j}) is {a[i, j]!r}")
    return a


class VehicleSim:
    """``num`` vehicles of one model, as batched numpy arrays.

    Subclasses set the class attributes below and implement :meth:`_advance`
    (one noise-free step of the extended state) and may extend :meth:`_invalid`.

    ``per_row``: the configuration may hold per-row values (vector env); a
    single env passes ``False`` and gets the scalar / per-channel forms only.

    Arrays (``N = num``): ``x (N, nxe)`` extended state (model state first,
    then any extra integrated quantities, e.g. the four-wheel pose);
    ``u (N, nu)`` last applied action; ``t (N,)``; ``steps (N,)``;
    ``p[name] (N,)`` true parameters by name (``J`` resolved); ``theta (N, ntheta)`` the model's
    parameter vectors (four-wheel: ``CA`` and ``J`` per row, ``J`` NaN where it is derived);
    ``measurement_noise (N, nz)``, ``process_noise (N, nx)`` and ``input_noise (N, nu)`` the standard
    deviations in use (read-only); ``u_measured (N, nu)`` the last measured action (the command plus its
    offset and input noise); ``input_delay (N,)`` seconds and ``delay_steps (N,)`` (read-only).
    """

    model_name: str = ""
    action_low: np.ndarray
    action_high: np.ndarray
    #: sensor range per measurement channel, by sensor (observations saturate here)
    obs_high: dict[str, np.ndarray]
    #: validity range per state channel (leaving it terminates the episode)
    state_high: np.ndarray
    #: title and ``((label, state index), ...)`` time traces of the rgb_array frame
    render_title: str = "vehicle"
    render_traces: tuple[tuple[str, int], ...] = ()
    n_extra: int = 0  # extra integrated quantities appended to the state

    def __init__(self, num: int = 1, config: SimConfig | None = None, per_row: bool = True) -> None:
        if int(num) != num or num < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num!r}")
        cfg = SimConfig() if config is None else config
        check_memory(int(num) * ROW_BYTES, f"num_envs={int(num)}: a vector env of {int(num)} rows",
                     "choose a smaller num_envs")
        self.num = N = int(num)
        self._per_row = bool(per_row)
        self.p, self.J_derived = param_columns(cfg.params, N, per_row)
        self.param_ranges = validate_param_ranges(cfg.param_ranges)
        if "J" in self.param_ranges:
            self.J_derived = False
        # the model object: dt, substeps, sensor, tyre and layout (the rows' parameters, CA and J included, are
        # in self.theta)
        self.model = make_model(self.model_name, dt=cfg.dt, sensor=cfg.sensor, substeps=cfg.substeps,
                                **self._model_options(cfg))
        #: the names of info["extra_params"] (``mu`` and the offsets, where the plant has the full layout)
        self.extra_names = EXTRA_PARAM_NAMES if self.model.layout == "full" else ()
        self.dt = self.model.dt
        self.substeps = self.model.substeps
        self.sensor = cfg.sensor
        self.nx, self.nu, self.nz = self.model.nx, self.model.nu, self.model.nz
        self.state_names = self.model.state_names
        self.input_names = self.model.input_names
        self.measurement_names = self.model.measurement_names
        self.param_names = self.model.param_names
        meas = MEASUREMENT_NOISE[self.model_name][cfg.sensor] if cfg.measurement_noise is None \
            else cfg.measurement_noise
        proc = PROCESS_NOISE[self.model_name] if cfg.process_noise is None else cfg.process_noise
        self.measurement_noise = noise_table(meas, self.measurement_names, N, per_row, "measurement_noise")
        self.process_noise = noise_table(proc, self.state_names, N, per_row, "process_noise")
        self.input_noise = noise_table(0.0 if cfg.input_noise is None else cfg.input_noise, self.input_names, N,
                                       per_row, "input_noise")
        self._inp_rows = (self.input_noise > 0).any(axis=1)          # rows whose measured action is noisy
        self._meas_rows = (self.measurement_noise > 0).any(axis=1)   # rows that draw measurement noise
        self._proc_rows = (self.process_noise > 0).any(axis=1)       # rows that draw process noise
        # whether any row does (the masks are fixed: checked once, not at every step)
        self._any_inp, self._any_meas, self._any_proc = (bool(r.any()) for r in (self._inp_rows, self._meas_rows,
                                                                                 self._proc_rows))
        self._configure(cfg)
        self.input_delay, self.delay_steps = _delays(cfg.input_delay, self.dt, N, per_row)
        self._dmax = int(self.delay_steps.max())
        self._queue = np.zeros((N, self._dmax, self.nu))      # the last _dmax commands per row, oldest first
        self.initial_state = self.check_state(
            INITIAL_STATE[self.model_name] if cfg.initial_state is None else cfg.initial_state, "initial_state")
        steps = MODELS[self.model_name].max_episode_steps if cfg.max_episode_steps is MODEL_DEFAULT \
            else cfg.max_episode_steps
        if steps is not None and (isinstance(steps, bool) or int(steps) != steps or steps < 1):
            raise ValueError(f"max_episode_steps must be a positive integer or None, got {steps!r}")
        self.max_episode_steps = None if steps is None else int(steps)
        self.obs_hi = self.obs_high[cfg.sensor]
        self._obs_lo = -self.obs_hi

        self.x = np.zeros((N, self.nx + self.n_extra))
        self.u = np.zeros((N, self.nu))
        self.u_measured = np.zeros((N, self.nu))
        self.t = np.zeros(N)
        self.steps = np.zeros(N, dtype=np.int64)
        self.theta = np.stack([np.full(N, np.nan) if n == "J" and self.J_derived else self.p[n]
                               for n in self.param_names], axis=-1)
        self._plant_theta = self.theta
        self._input_offset = None
        self._params_changed()
        self.clipped = np.zeros((N, self.nu), dtype=bool)   # per channel: was the last action clipped there
        self.reason = np.full(N, "", dtype=object)

    def _model_options(self, cfg: SimConfig) -> dict:
        """Check the model-specific options of ``cfg`` that shape the model (before it is made; ``self.p`` and
        ``self.param_ranges`` are set) and return the keywords of :func:`~vehicle_env.models.make_model`."""
        if cfg.tyre != "linear":
            raise ValueError(f"tyre={cfg.tyre!r} applies to the four-wheel model only (the {self.model_name} "
                             "model has no tyres)")
        if cfg.friction is not None and not (isinstance(cfg.friction, (int, float)) and cfg.friction == 1.0):
            raise ValueError(f"friction={cfg.friction!r} applies to the four-wheel model only")
        for name in EXTRA_PARAM_NAMES:
            if name in self.param_ranges or not np.all(self.p[name] == EXTRA_DEFAULTS[name]):
                raise ValueError(f"parameter {name!r} applies to the four-wheel model only (the {self.model_name} "
                                 f"model has no tyre friction and no sensor offsets)")
        return {}

    def _configure(self, cfg: SimConfig) -> None:
        """Model-specific options of ``cfg`` (after the model is made, before the initial state is checked)."""

    def _params_changed(self) -> None:
        """Refresh what derives from ``theta`` after a reset drew parameters: ``_plant_theta`` (the theta the
        plant's dynamics and sensors use) and ``_input_offset`` (``(N, nu)`` offset of the measured action, or
        ``None``)."""
        self._plant_theta = self.theta

    # --- validation ------------------------------------------------------
    def check_state(self, state: Any, what: str) -> np.ndarray:
        """Validate one initial state ``(nx,)``; ``ValueError`` naming channel and value."""
        check_real(state, what)
        try:
            arr = np.asarray(state, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be numbers {list(self.state_names)}, got {state!r}") from None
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
        """Validate and clip. Returns ``(clipped action (N, nu), clipped channels (N, nu) bool)``.

        Raises ``ValueError`` on a wrong shape (expected vs got) or a non-finite
        entry (naming env index, channel and value).
        """
        check_real(action, "action")
        a = action_rows(action, self.num, self.input_names, batched)
        c = np.minimum(np.maximum(a, self.action_low), self.action_high)     # np.clip's numbers, two calls
        return c, c != a

    # --- resets ----------------------------------------------------------
    def reset_rows(self, rows: np.ndarray | None, generators: Sequence[np.random.Generator],
                   initial_state: np.ndarray | None = None) -> None:
        """Reset the rows ``rows`` (bool mask ``(N,)`` or ``None`` = all): draw params, set state.

        Row ``i`` draws its ``param_ranges`` from ``generators[i]`` (one generator per row, all ``N``),
        uniformly, one number per ranged parameter in ``ALL_PARAM_NAMES`` order.
        """
        idx = np.arange(self.num) if rows is None else np.flatnonzero(rows)
        if idx.size == 0:
            return
        if self.param_ranges:
            names = list(self.param_ranges)
            low, high = np.array(list(self.param_ranges.values())).T
            draws = np.array([generators[i].uniform(low, high) for i in idx])      # (k, n_ranged)
            for j, name in enumerate(names):
                self.p[name][idx] = draws[:, j]
        if self.J_derived:
            self.p["J"][idx] = derived_inertia(self.p["lf"][idx], self.p["lr"][idx], self.p["m"][idx])
        for j, name in enumerate(self.param_names):
            self.theta[idx, j] = np.nan if name == "J" and self.J_derived else self.p[name][idx]
        if self.param_ranges:
            self._params_changed()
        x0 = self.initial_state if initial_state is None else initial_state
        self.x[idx, :self.nx] = x0
        self.x[idx, self.nx:] = 0.0
        self.u[idx] = 0.0
        self.u_measured[idx] = 0.0
        self._queue[idx] = 0.0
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
        if self.num == 1 and self._row_valid(x_new[0].tolist()):     # one vehicle, the common step: on floats
            ok = np.zeros(1, dtype=bool)
            return ok, [(ok, self._reason_nonfinite), (ok, self._reason_range)]
        state = x_new[:, :self.nx]
        bad_finite = ~np.isfinite(x_new).all(axis=-1)
        bad_range = (np.abs(state) > self.state_high).any(axis=-1) & ~bad_finite
        return bad_finite | bad_range, [(bad_finite, self._reason_nonfinite), (bad_range, self._reason_range)]

    def _row_valid(self, row: list) -> bool:
        """Whether one row's new state (Python floats) is valid: what :meth:`_invalid` finds for it, on floats."""
        return all(map(math.isfinite, row)) and all(abs(v) <= h for v, h in zip(row, self.state_high.tolist()))

    def _reason_nonfinite(self, i: int, x_old: np.ndarray, x_new: np.ndarray) -> str:
        return (f"non-finite state after the step ({dict(zip(self.state_names, x_new[:self.nx].tolist()))}); "
                "the returned state is the last valid one")

    def _reason_range(self, i: int, x_old: np.ndarray, x_new: np.ndarray) -> str:
        j = int(np.argmax(np.abs(x_new[:self.nx]) > self.state_high))
        return (f"state left the valid range: {self.state_names[j]}={x_new[j]:.6g} outside "
                f"[-{self.state_high[j]:g}, {self.state_high[j]:g}]; the returned state is the last valid one")

    def step(self, u: np.ndarray, clipped: np.ndarray, streams: RowStreams,
             rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance the rows by one step with the (validated, clipped) action ``u (N, nu)``; ``clipped (N, nu)``
        says which channels were clipped. With an input delay the vehicle moves under the action given
        ``delay_steps`` steps before (see the module docstring).

        Process noise comes from each row's normal stream of ``streams``, only for the rows in ``rows``
        (bool ``(N,)``, ``None`` = all) whose process noise is not all zero; then, from the same stream, the
        input noise of the measured action for the rows in ``rows`` whose input noise is not all zero.
        Rows outside ``rows`` are about to be reset (vector-env autoreset): they draw nothing and get no
        termination.
        Returns ``(terminated (N,), truncated (N,))``. Invalid rows keep their
        last valid state and time, and get a termination reason.
        """
        x_old = self.x
        cmd = u
        if self._dmax:
            ext = np.concatenate([self._queue, cmd[:, None, :]], axis=1)            # (N, dmax + 1, nu)
            u = ext[np.arange(self.num), self._dmax - self.delay_steps]
            self._queue = ext[:, 1:].copy()
        noisy = self._proc_rows if rows is None else self._proc_rows & rows
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            x_new = self._advance(x_old, u)
            if self._any_proc if rows is None else noisy.any():
                x_new[:, :self.nx] += self.process_noise * streams.normal(self.nx, noisy)
            bad, kinds = self._invalid(x_new)
        inp = self._inp_rows if rows is None else self._inp_rows & rows
        meas = cmd if self._input_offset is None else cmd + self._input_offset
        self.u_measured = meas + self.input_noise * streams.normal(self.nu, inp) \
            if (self._any_inp if rows is None else inp.any()) else meas.copy()
        if rows is not None:
            bad &= rows
            kinds = [(mask & rows, fn) for mask, fn in kinds]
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
    def observe(self, streams: RowStreams, rows: np.ndarray | None = None) -> np.ndarray:
        """Noisy measurement ``(N, nz)`` of the current state (saturated to the sensor range); the noise
        comes from each row's normal stream, for the rows in ``rows`` (bool ``(N,)``, ``None`` = all) whose
        measurement noise is not all zero. The other rows draw nothing (their reading is noise-free: a
        caller that reads only some rows, e.g. restarting them, discards it)."""
        z = self._measure(self.x[:, :self.nx], self.u)
        noisy = self._meas_rows if rows is None else self._meas_rows & rows
        if self._any_meas if rows is None else noisy.any():
            z = z + self.measurement_noise * streams.normal(self.nz, noisy)
        return np.minimum(np.maximum(z, self._obs_lo), self.obs_hi)          # np.clip's numbers, two calls

    def _measure(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Noise-free measurement of the plant ``(N, nz)`` (``u`` the action that acts)."""
        return self.model.measure(x, u, self._plant_theta)

    @property
    def pose(self) -> np.ndarray:
        """``(N, 3)`` planar pose ``[X, Y, psi]``."""
        raise NotImplementedError

    def info(self) -> dict[str, Any]:
        """Info of all rows as a dict of fresh arrays."""
        return {
            "state": self.x[:, :self.nx].copy(),
            "pose": self.pose.copy(),
            "params": {name: self.p[name].copy() for name in ALL_PARAM_NAMES},
            "t": self.t.copy(),
            "action_clipped": self.clipped.any(axis=-1),
            "action_clipped_channels": self.clipped.copy(),
            "applied_action": self.u.copy(),
            "measured_action": self.u_measured.copy(),
            "termination_reason": self.reason.copy(),
            **({"extra_params": {name: self.p[name].copy() for name in self.extra_names}} if self.extra_names else {}),
        }

    def params_row(self, i: int = 0) -> VehicleParams:
        """True parameters of row ``i`` as a :class:`VehicleParams` (``J=None`` if derived)."""
        d = {name: float(v[i]) for name, v in self.p.items()}
        if self.J_derived:
            d["J"] = None
        return VehicleParams(**d)

    def info_row(self, i: int = 0) -> dict[str, Any]:
        """Info of row ``i`` (scalars as Python floats/bools/str)."""
        return {
            "state": self.x[i, :self.nx].copy(),
            "pose": self.pose[i].copy(),
            "params": {name: float(self.p[name][i]) for name in ALL_PARAM_NAMES},
            "t": float(self.t[i]),
            "action_clipped": bool(self.clipped[i].any()),
            "action_clipped_channels": self.clipped[i].copy(),
            "applied_action": self.u[i].copy(),
            "measured_action": self.u_measured[i].copy(),
            "termination_reason": str(self.reason[i]),
            **({"extra_params": {name: float(self.p[name][i]) for name in self.extra_names}} if self.extra_names
               else {}),
        }


def _delays(value: Any, dt: float, num: int, per_row: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(input_delay (num,) s, delay_steps (num,) int)`` from ``input_delay`` (``None``/0, a number or, per row,
    a ``(num,)`` array): finite, ``>= 0`` and a multiple of ``dt`` (to 1e-9 relative); ``ValueError`` naming the
    row and the value otherwise."""
    try:
        arr = np.asarray(0.0 if value is None else value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"input_delay must be a number of seconds >= 0, got {value!r}") from None
    if arr.ndim > 1 or (arr.ndim == 1 and (not per_row or arr.shape != (num,))):
        forms = f"a number or a ({num},) array (one per env)" if per_row else "a number"
        raise ValueError(f"input_delay must be {forms} of seconds, got shape {arr.shape}")
    d = np.array(np.broadcast_to(arr, (num,)))
    k = np.rint(d / dt) if np.all(np.isfinite(d)) else np.zeros(num)
    bad = ~np.isfinite(d) | (d < 0) | (np.abs(k * dt - d) > 1e-9 * np.maximum(dt, np.abs(d)))
    if bad.any():
        i = int(np.argmax(bad))
        row = f" of row {i}" if arr.ndim == 1 else ""
        raise ValueError(f"input_delay{row} must be a number of seconds >= 0 and a multiple of dt = {dt:g} s "
                         f"(0, {dt:g}, {2 * dt:g}, ...), got {float(d[i])!r}")
    d.setflags(write=False)
    steps = k.astype(np.int64)
    steps.setflags(write=False)
    return d, steps
