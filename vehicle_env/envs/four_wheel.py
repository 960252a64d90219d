r"""Four-wheel planar vehicle (3 DOF) as a Gymnasium environment for state and parameter estimation
(:class:`FourWheelVehicleEnv`, registered as ``FourWheelVehicle-v0``, and its native vector version).

The class docstring has Gymnasium's sections (Description, Action Space, Observation Space, Rewards,
Starting State, Episode End, Arguments, Version History), as ``cartpole.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..defaults import MIN_SPEED
from ..models.four_wheel import PARAM_ORDER_FULL, STATE_HIGH, TYRES
from ..models import four_wheel
from ..models.integrate import rk4_step, rk4_step_floats
from ..params import check_real, finite_number
from .base import VehicleEnv, VehicleVectorEnv
from .config import SimConfig
from .sim import VehicleSim

__all__ = ["FourWheelSim", "FourWheelVehicleEnv", "FourWheelVehicleVectorEnv"]

MAX_SLIP = 0.2  # slip ratio, about the friction peak of a real tyre
MAX_STEER = 1.0  # rad, see the module docstring
_I_BDELTA = PARAM_ORDER_FULL.index("b_delta")


class FourWheelSim(VehicleSim):
    """Batched four-wheel simulator; the extended state is ``[vx, vy, r, X, Y, psi]``."""

    model_name = "four-wheel"
    n_extra = 3
    _float_stepper = None       #: :class:`~vehicle_env.models.four_wheel.FloatStepper` of the one vehicle (num 1)
    action_low = np.array([-MAX_SLIP] * 4 + [-MAX_STEER])
    action_high = -action_low
    obs_high = {"full-state": np.array([1000.0, 1000.0, 100.0]), "imu": np.array([1000.0, 1000.0, 100.0])}
    state_high = np.array(STATE_HIGH)
    render_title = "four-wheel vehicle"
    render_traces = (("vx [m/s]", 0), ("vy [m/s]", 1), ("r [rad/s]", 2))

    def _model_options(self, cfg: SimConfig) -> dict:
        if cfg.tyre not in TYRES:
            raise ValueError(f"unknown tyre {cfg.tyre!r}; valid tyres are {list(TYRES)}")
        self.tyre = cfg.tyre
        if cfg.friction is not None:
            check_real(cfg.friction, "friction")
            try:
                fr = np.asarray(cfg.friction, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"friction must be a number > 0, got {cfg.friction!r}") from None
            if fr.ndim > 1 or (fr.ndim == 1 and (not self._per_row or fr.shape != (self.num,))):
                forms = f"a number or a ({self.num},) array (one per env)" if self._per_row else "a number"
                raise ValueError(f"friction must be {forms}, got shape {fr.shape}")
            fr = np.array(np.broadcast_to(fr, (self.num,)))
            bad = ~(np.isfinite(fr) & (fr > 0))
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"friction{f' of row {i}' if np.ndim(cfg.friction) else ''} must be a "
                                 f"finite number > 0, got {float(fr[i])!r}")
            if "mu" in self.param_ranges or not np.all(self.p["mu"] == 1.0):
                raise ValueError(f"friction={cfg.friction!r} and the parameter 'mu' (params or param_ranges) both "
                                 "set the friction coefficient: give one of them")
            self.p["mu"] = fr
        if self.tyre == "linear" and ("mu" in self.param_ranges or not np.all(self.p["mu"] == 1.0)):
            what = f"friction={cfg.friction!r}" if cfg.friction is not None else "the parameter 'mu'"
            raise ValueError(f"{what} needs tyre='magic-formula' (linear tyres never saturate)")
        offsets = [n for n in ("b_r", "b_ay", "b_delta") if n in self.param_ranges or np.any(self.p[n] != 0.0)]
        full = self.tyre != "linear" or bool(offsets)
        return {"tyre": self.tyre, "layout": "full" if full else "classic"}

    def _configure(self, cfg: SimConfig) -> None:
        min_speed = MIN_SPEED if cfg.min_speed is None else cfg.min_speed
        self.min_speed = finite_number(min_speed, "min_speed", positive=True)

    def _params_changed(self) -> None:
        if self.model.layout == "classic":
            self._plant_theta, self._input_offset = self.theta, None
            return
        th = self.theta.copy()
        th[:, _I_BDELTA] = 0.0                    # the plant steers with the applied angle; its sensor adds b_delta
        self._plant_theta = th
        off = np.zeros((self.num, self.nu))
        off[:, 4] = self.p["b_delta"]
        self._input_offset = off

    @property
    def friction(self) -> np.ndarray:
        """The friction coefficient ``mu`` of every row ``(N,)`` (read-only; 1 for linear tyres)."""
        v = self.p["mu"].view()
        v.setflags(write=False)
        return v

    def check_state(self, state: Any, what: str) -> np.ndarray:
        arr = super().check_state(state, what)
        if arr[0] < self.min_speed:
            raise ValueError(f"{what} channel 'vx' = {arr[0]!r} is below min_speed = {self.min_speed!r} m/s")
        return arr

    def _advance(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self.num == 1 and self.tyre == "linear" and self._plant_theta.shape[1] == len(four_wheel.PARAM_ORDER):
            fs = self._float_stepper
            if fs is None or not fs.matches(self._plant_theta[0]):
                fs = self._float_stepper = four_wheel.FloatStepper(self._plant_theta[0])
            # one vehicle: on Python floats, the same numbers (numpy's per-call cost)
            return np.array([rk4_step_floats(_pose_ode(four_wheel.float_ode(fs.terms(u))), tuple(x[0].tolist()),
                                             self.dt, self.substeps)])
        ode = self.model.frozen_ode(u, self._plant_theta)   # the model's own step ODE (its tyre, theta per row)

        def f(xe, u_, th):
            dv = ode(xe[..., :3])
            vx, vy, r, psi = xe[..., 0], xe[..., 1], xe[..., 2], xe[..., 5]
            c, s = np.cos(psi), np.sin(psi)
            return np.concatenate([dv, np.stack([vx * c - vy * s, vx * s + vy * c, r], axis=-1)], axis=-1)

        return rk4_step(f, x, u, self.theta, self.dt, self.substeps)

    def _invalid(self, x_new: np.ndarray):
        if self.num == 1:
            row = x_new[0].tolist()
            if row[0] >= self.min_speed and self._row_valid(row):    # one vehicle, the common step: on floats
                ok = np.zeros(1, dtype=bool)
                return ok, [(ok, self._reason_nonfinite), (ok, self._reason_range), (ok, self._reason_slow)]
        bad, kinds = super()._invalid(x_new)
        slow = ~bad & ~(x_new[:, 0] >= self.min_speed)
        return bad | slow, kinds + [(slow, self._reason_slow)]

    def _reason_slow(self, i: int, x_old: np.ndarray, x_new: np.ndarray) -> str:
        return (f"speed below min_speed: vx fell from {x_old[0]:.6g} to {x_new[0]:.6g} m/s in one step "
                f"(min_speed = {self.min_speed:g} m/s; the model is singular at vx = 0); "
                "the returned state is the last valid one")

    @property
    def pose(self) -> np.ndarray:
        return self.x[:, 3:6]


def _pose_ode(ode):
    """The extended state's derivative ``(vx, vy, r, X, Y, psi) -> ...`` on floats (what ``_advance``'s array ``f``
    computes: the dynamics, then the pose rates in the ground frame, with numpy's ``cos``/``sin``)."""

    def f(vx, vy, r, X, Y, psi):
        dvx, dvy, dr = ode(vx, vy, r)
        c, s = float(np.cos(psi)), float(np.sin(psi))
        return dvx, dvy, dr, vx * c - vy * s, vx * s + vy * c, r

    return f


class FourWheelVehicleEnv(VehicleEnv):
    r"""Four-wheel planar vehicle (3 DOF) as a Gymnasium environment for state and parameter estimation.

    ## Description

    A road vehicle driven open loop by its tyre slips and steering angle, simulated
    with the four-wheel planar model of :mod:`vehicle_env.models.four_wheel`
    (paper eq. 6-10, linear tyres, air drag ``CA vx^2``) and RK4 integration. The
    physical parameters ``[lf, lr, m, Cx, Cy, CA, J]`` are *hidden*: the
    agent (an estimator) sees only noisy sensor readings; the truth is in ``info``.
    This is an estimation environment: there is no task and the reward is always
    ``0.0`` (a later issue adds tasks).

    ## Action Space

    ``Box(shape=(5,), dtype=float64)``: the model input ``u``.

    | Num | Action  | Unit | Min  | Max |
    |-----|---------|------|------|-----|
    | 0   | s_FL    | -    | -0.2 | 0.2 |
    | 1   | s_FR    | -    | -0.2 | 0.2 |
    | 2   | s_RL    | -    | -0.2 | 0.2 |
    | 3   | s_RR    | -    | -0.2 | 0.2 |
    | 4   | delta   | rad  | -1.0 | 1.0 |

    Slip ratio 0.2 is about where a real tyre on dry asphalt passes its friction
    peak; the linear tyre model is accurate only up to ~0.1
    (:data:`~vehicle_env.models.tyre.LINEAR_SLIP_RATIO_LIMIT`) and overstates the
    force beyond. A passenger car's road-wheel angle stays below ~0.7 rad; the
    1 rad bound lets the highway-env scenarios (which clip at pi/3, and reach
    0.71 rad in ``roundabout-v0`` at low speed) replay unclipped, and keeps the Box
    inside gymnasium's recommended ``[-1, 1]``. Out-of-bounds actions are
    clipped (``info["action_clipped"]``, ``info["action_clipped_channels"]``,
    ``info["applied_action"]``); a NaN/inf or a wrong shape raises ``ValueError``.

    ## Observation Space

    ``Box(shape=(3,), dtype=float64)``, the noisy measurement ``z = h(x) + v``,
    ``v ~ N(0, diag(measurement_noise**2))``. ``sensor="full-state"`` (the paper's):

    | Num | Observation | Unit  | Min   | Max  |
    |-----|-------------|-------|-------|------|
    | 0   | vx          | m/s   | -1000 | 1000 |
    | 1   | vy          | m/s   | -1000 | 1000 |
    | 2   | r           | rad/s | -100  | 100  |

    ``sensor="imu"``: ``[vx, ay, r]`` with the lateral acceleration at the CG
    ``ay = Y / m`` in m/s^2 (range ±1000). The bounds are the (generous) sensor
    ranges: readings saturate there, and a state outside them ends the episode.

    ## Rewards

    Always ``0.0``.

    ## Starting State

    ``initial_state`` (default ``[20, 0, 0]``: 20 m/s straight ahead), pose
    ``[X, Y, psi] = [0, 0, 0]``, last action 0 (which the imu's first ``ay`` uses).
    Hidden parameters: ``params`` with the names of ``param_ranges`` drawn uniformly
    from ``self.np_random`` at every reset (in ``ALL_PARAM_NAMES`` order); the noise
    comes from streams on the children of ``self.np_random`` (see
    :class:`~vehicle_env.envs.base.VehicleEnv`). ``reset(options={"initial_state": x0})``
    overrides the initial state for one episode.

    ## Episode End

    1. Termination: ``vx < min_speed`` (the model is singular at ``vx = 0``), a
       non-finite state (e.g. ``vx`` crossing zero within one large step) or a state
       outside the sensor range. ``info["termination_reason"]`` says which (``""``
       otherwise). The returned observation and ``info["state"]`` are those of the
       **last valid state** (the state before the failing step; ``info["t"]`` is its
       time), so they are always finite and ``vx >= min_speed``. Stepping on after
       ``terminated=True`` without a reset warns (``gymnasium.logger.warn``), as
       gymnasium's own environments do.
    2. Truncation: ``max_episode_steps`` steps (default 3000 = 30 s at 0.01 s).

    ## Info

    ``"state"`` true ``[vx, vy, r]``; ``"pose"`` ``[X, Y, psi]`` integrated from the
    body velocities (``X_dot = vx cos psi - vy sin psi``, ``Y_dot = vx sin psi + vy
    cos psi``, ``psi_dot = r``) in the same RK4 step; ``"params"`` true parameters
    by name (``m, lf, lr, Cx, Cy, CA, J``, ``J`` as in use); where the plant has the
    full layout (Magic-Formula tyres or a sensor offset) ``"extra_params"``
    (``mu, b_r, b_ay, b_delta``: with ``"params"`` the truth of ``env.theta``);
    ``"t"``; ``"action_clipped"`` (bool); ``"action_clipped_channels"`` (bool per
    action channel); ``"applied_action"`` (what acted in the step: the action given
    ``input_delay`` before); ``"measured_action"`` (the action given to the step plus
    the steering offset ``b_delta`` plus ``input_noise``: what an estimator should be
    given); ``"termination_reason"``.

    ## Arguments

    The fields of :class:`~vehicle_env.envs.config.SimConfig` (the same for all four
    environments), or ``config=SimConfig(...)`` with keywords overriding its fields:

    ```python
    gym.make("FourWheelVehicle-v0", params=None, param_ranges=None, dt=None, substeps=1,
             sensor="full-state", measurement_noise=None, process_noise=None,
             initial_state=None, max_episode_steps=MODEL_DEFAULT, min_speed=None,
             config=None, render_mode=None)
    ```

    * ``params``: dict or :class:`~vehicle_env.params.VehicleParams`; missing names
      take the default vehicle (paper Table III "actual": m 1700, lf = lr = 1.5,
      Cx 150000, Cy 50000, CA 0.5).
    * ``param_ranges``: ``{name: (low, high)}``, drawn uniformly per reset.
    * ``dt`` (``None``: 0.01 s, a 100 Hz automotive CAN/IMU rate), ``substeps`` (RK4 substeps per step).
    * ``measurement_noise``: std per channel (scalar or sequence). Default
      ``[0.1, 0.1, 0.01]`` for both sensors: 0.1 m/s on speeds (wheel-speed/GNSS
      velocity grade), 0.1 m/s^2 on ``ay`` (automotive MEMS accelerometer noise
      over a 100 Hz bandwidth), 0.01 rad/s (0.57 deg/s) on the yaw-rate gyro.
    * ``process_noise``: std per state per step, added after each RK4 step (default
      ``[5e-4, 5e-4, 1e-4]``: unmodelled road/wind disturbances, small against the
      sensor noise; ``0.0`` gives a deterministic plant).
    * ``initial_state``, ``min_speed`` (``None``: 1.0 m/s), ``max_episode_steps``
      (default 3000; ``None`` = no internal limit; ``gym.make`` truncates with its
      ``TimeLimit`` instead, so ``gym.make(id, max_episode_steps=...)`` works),
      ``render_mode`` (``None`` | ``"rgb_array"``: top-down path with the car as an
      oriented rectangle, and ``vx, vy, r`` traces).

    * ``tyre``: ``"linear"`` (default; the estimators' model) or ``"magic-formula"``
      (Pacejka tyres that saturate at ``friction`` times the static wheel load, slope
      ``Cx`` / ``Cy`` at zero slip: :mod:`vehicle_env.models.magic_formula`; the same
      functions as ``make_model("four-wheel", tyre="magic-formula")``);
      ``friction`` (default: the parameter ``mu``, 1.0; per row in the vector env;
      ``params={"mu": ...}`` or ``param_ranges={"mu": ...}`` do the same).
    * ``input_noise``: std of the measured action per channel; the vehicle gets the
      commanded (clipped) action and ``info["measured_action"]`` is that plus the
      noise (what an estimator should be given).
    * sensor offsets: the parameters ``b_r`` (gyro, rad/s), ``b_ay`` (accelerometer,
      m/s^2, imu) and ``b_delta`` (steering sensor, rad) in ``params`` /
      ``param_ranges`` (signed; measured = true + offset): the observation carries
      ``r + b_r`` and ``ay + b_ay``, ``info["measured_action"]`` ``delta + b_delta``;
      the vehicle is unaffected.
    * ``input_delay``: seconds, a multiple of ``dt`` (per row in the vector env): the
      vehicle moves under the action given that long before (0 before the episode).

    With any of these the plant is ``make_model("four-wheel", tyre=..., layout="full")``
    stepped with ``env.theta`` (11 parameters): fed ``info["measured_action"]`` without
    noise (and the actions delayed), the model's step and sensor are the env's.

    The noise in use is on the env: ``env.measurement_noise`` ``(3,)`` and
    ``env.process_noise`` ``(3,)`` (standard deviations).

    :class:`FourWheelVehicleVectorEnv` takes the same arguments plus ``num_envs``
    and steps all vehicles in one batched numpy call (``gym.make_vec(id, num_envs=N,
    vectorization_mode="vector_entry_point")``); there ``params`` may hold per-row
    values (``{"m": (N,) array, ...}``), the noise may be ``(N, 3)`` tables (one row
    per env; a 1-D value is always per channel), and ``measurement_noise`` /
    ``process_noise`` are ``(N, 3)``. Row ``i`` of a vector env reset with ``seed=s``
    equals this env reset with ``seed=s + i``.

    ## Version History

    * v0: the four-wheel planar model of the paper (linear tyres, air drag), the ``full-state`` and ``imu``
      sensors; per-run random streams (row ``i`` of the vector env equals the single env seeded ``s + i``);
      the plant keywords ``tyre``, ``friction``, ``input_noise``, ``input_delay`` and the sensor offsets
      ``b_r``, ``b_ay``, ``b_delta`` (default off: the estimators' own model).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}
    sim_cls = FourWheelSim


class FourWheelVehicleVectorEnv(VehicleVectorEnv):
    """``num_envs`` four-wheel vehicles stepped in one batched call (see :class:`FourWheelVehicleEnv`).

    Keywords: those of :class:`FourWheelVehicleEnv` (per-row ``params`` values and per-row
    ``(num_envs, nz)`` / ``(num_envs, nx)`` noise tables allowed), plus ``num_envs``. Each sub-env draws
    its own hidden parameters from ``param_ranges`` at its resets. Info: ``"state" (N, 3)``,
    ``"pose" (N, 3)``, ``"params"`` dict of ``(N,)`` arrays, ``"t" (N,)``, ``"action_clipped" (N,)``,
    ``"applied_action" (N, 5)``, ``"termination_reason" (N,)`` object array of str.
    """

    metadata = {**VehicleVectorEnv.metadata, "render_fps": 100}
    sim_cls = FourWheelSim
