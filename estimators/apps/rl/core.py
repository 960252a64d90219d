"""Machinery shared by the RL tasks: ``N`` rows of one task in numpy arrays, and the two env shells.

Three layers, as in :mod:`vehicle_env.envs.base`, so that nothing is written twice:

* :class:`TaskCore` -- ``N`` runs of one task: a :class:`~vehicle_env.envs.sim.VehicleSim` of ``N``
  vehicles (the plant, configured by a :class:`~vehicle_env.envs.config.SimConfig`), one random generator
  per row with the envs' per-row noise streams (:class:`vehicle_env.streams.RowStreams`), the
  normalised-action mapping, and the hooks a task fills in (:meth:`TaskCore._restart_task`,
  :meth:`TaskCore._update`). A row restarts on its own (:meth:`TaskCore.restart`), drawing only from its
  own generator and streams.
* :class:`TaskEnv` -- a :class:`gymnasium.Env`: a core of ONE row whose generator is the env's
  ``np_random``.
* :class:`TaskVectorEnv` -- a native :class:`gymnasium.vector.VectorEnv` of ``num_envs`` rows stepped
  in one batched call; ``reset(seed=s)`` gives row ``i`` the generator of ``seed s + i``, so row ``i``
  is the single env reset with ``s + i`` (what :class:`gymnasium.vector.SyncVectorEnv` does), whatever
  the other rows do. Autoreset ``NEXT_STEP`` (default) or ``SAME_STEP`` (``autoreset_mode=``; needed
  by Stable-Baselines3's ``VecEnv`` interface, see :mod:`estimators.apps.rl.sb3`).

Randomness of a row is that of the vehicle envs (:class:`vehicle_env.envs.base.VehicleEnv`): its generator
``G`` (the single env's ``np_random``, ``default_rng(s + i)`` in the vector env) draws the plant's hidden
parameters at every restart (``param_ranges``, in ``ALL_PARAM_NAMES`` order), then the task draws what it
needs (e.g. an estimator seed, a reference path) from ``G``; all noise comes from the row's streams on the
two children of ``G`` (``G.spawn(2)``, derived once when ``G`` is set and continued across restarts, as a
sub-env of ``SyncVectorEnv`` continues them on autoreset): the first reading's measurement noise at a
restart, process then measurement noise per step. A row that restarts instead of stepping (``NEXT_STEP``)
draws no process noise. So the plant of row ``i`` in its first episode is the vehicle env reset with
``s + i`` and fed the same physical inputs.

Normalised actions ``a = [steer, accel]`` in ``[-1, 1]`` (float32 Box) become the plant's physical
input as the profiles' driver does it (:mod:`vehicle_env.profiles.driver`):

* steering ``delta = steer * delta_max(v)``, ``delta_max(v) = min(max_steer, atan(L a_lat_max / v^2))``
  with the true wheelbase ``L = lf + lr`` and speed ``v``: full steering is the steady-state lateral
  acceleration ``max_lateral_acceleration`` at the current speed, so the agent stays inside the
  lateral limit up to transients;
* longitudinal acceleration ``a = accel * max_longitudinal_acceleration``: the kinematic model takes
  it as is; the four-wheel model gets the slips of the inverse longitudinal tyre model
  ``s = (m a + CA vx^2) / (n_driven Cx)`` (:func:`vehicle_env.models.tyre.slips_for_acceleration`,
  front-wheel drive, the true ``m, Cx, CA``: the low-level controller knows its car; ``accel = 0``
  holds the speed against the drag).

``info["action_clipped"]`` / ``info["action_clipped_channels"]`` refer to the normalised action
(``[steer, accel]``). The estimators, like the wrappers' subscribers, see only the *applied* physical
input (``info["applied_action"]``) and the measurement (``info["measurement"]``), never the truth.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from vehicle_env.envs.config import SimConfig
from vehicle_env.envs.four_wheel import FourWheelSim
from vehicle_env.envs.sim import action_rows
from vehicle_env.envs.kinematic import KinematicSim
from vehicle_env.models import four_wheel, kinematic, magic_formula
from vehicle_env.models.tyre import slips_for_acceleration
from vehicle_env.params import finite_number
from vehicle_env.streams import RowStreams, row_seeds

__all__ = ["TaskCore", "TaskEnv", "TaskVectorEnv", "SIMS", "check_positive", "check_band"]

#: plant simulator per model
SIMS = {"four-wheel": FourWheelSim, "kinematic": KinematicSim}
#: names of the normalised action channels
ACTION_NAMES = ("steer", "accel")
#: the plant keywords of a task: the fields of SimConfig but max_episode_steps (the task's horizon ends it)
PLANT_KEYWORDS = tuple(f.name for f in dataclasses.fields(SimConfig) if f.name != "max_episode_steps")


def check_positive(value: Any, what: str) -> float:
    """A finite number ``> 0``, or ``ValueError`` naming ``what`` and the value (the plants' rule)."""
    return finite_number(value, what, positive=True)


def check_band(value: Any, what: str) -> tuple[float, float]:
    """A pair ``0 < low < high`` of finite numbers, or ``ValueError``."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a pair (low, high) of numbers, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"{what} must satisfy 0 < low < high (finite), got {value!r}")
    return lo, hi


class TaskCore:
    """``N`` rows of one task (see the module docstring). Subclasses set :attr:`obs_low`/:attr:`obs_high`
    (in :meth:`_init_task`) and implement :meth:`_restart_task` and :meth:`_update`.

    Args (shared by every task):
        num: number of rows ``N``.
        model: ``"four-wheel"`` or ``"kinematic"``.
        config, params, param_ranges, dt, substeps, sensor, measurement_noise, process_noise, initial_state,
            min_speed: the plant, as the single vehicle env takes them (the fields of
            :class:`~vehicle_env.envs.config.SimConfig`, scalar or per-channel forms in the vector task
            too; the task's own ``horizon`` ends the episode, so ``max_episode_steps`` is not one of
            them); ``param_ranges`` is domain randomisation.
        horizon: episode length (s); the episode is truncated after ``round(horizon / dt)`` steps.
        max_lateral_acceleration: ``a_lat_max`` (m/s^2) of the steering map.
        max_longitudinal_acceleration: ``a`` at ``accel = 1`` (m/s^2).
        max_steer: steering bound of the map (rad).
    """

    n_action = len(ACTION_NAMES)

    def __init__(self, num: int = 1, *, model: str = "four-wheel", config: SimConfig | None = None,
                 horizon: float = 20.0, max_lateral_acceleration: float = 4.0,
                 max_longitudinal_acceleration: float = 2.0, max_steer: float = 0.5, **plant: Any) -> None:
        if model not in SIMS:
            raise ValueError(f"unknown model {model!r}; valid models are {sorted(SIMS)}")
        unknown = sorted(set(plant) - set(PLANT_KEYWORDS))
        if unknown:
            raise TypeError(f"unknown keyword argument(s) {unknown}; the plant takes {list(PLANT_KEYWORDS)} "
                            "(the task's horizon ends the episode: no max_episode_steps)")
        cfg = SimConfig.build(config, **plant, max_episode_steps=None)
        self.model_name = model
        # per_row=False: the single and the vector task take the same (scalar / per-channel) forms, so that the
        # vector task is SyncVectorEnv of the single one
        self.sim = SIMS[model](num, cfg, per_row=False)
        self.num = self.sim.num
        self.model = self.sim.model
        self.dt = self.sim.dt
        self.params = self.sim.params_row(0)            # the vehicle before any param_ranges draw
        self.param_ranges = self.sim.param_ranges
        self.horizon = check_positive(horizon, "horizon")
        self.horizon_steps = max(1, int(round(self.horizon / self.dt)))
        self.a_lat_max = check_positive(max_lateral_acceleration, "max_lateral_acceleration")
        self.a_long_max = check_positive(max_longitudinal_acceleration, "max_longitudinal_acceleration")
        self.max_steer = check_positive(max_steer, "max_steer")
        if self.max_steer > float(self.sim.action_high[-1 if model == "four-wheel" else 0]):
            raise ValueError(f"max_steer must be at most the plant's steering bound, got {max_steer!r}")
        self.gens: list[np.random.Generator] | None = None       # G_i, one per row (set_generators)
        self.streams: RowStreams | None = None
        self.clipped = np.zeros((self.num, self.n_action), dtype=bool)
        self.z = np.zeros((self.num, self.sim.nz))
        self.obs = np.zeros((self.num, 0), dtype=np.float32)
        self._init_task()
        self.obs_low = np.asarray(self.obs_low, dtype=np.float32)
        self.obs_high = np.asarray(self.obs_high, dtype=np.float32)
        self.obs = np.zeros((self.num, self.obs_low.size), dtype=np.float32)

    # ------------------------------------------------------------------ hooks
    obs_low: np.ndarray
    obs_high: np.ndarray

    def _init_task(self) -> None:  # pragma: no cover - abstract
        """Build the task's arrays and set ``obs_low``, ``obs_high``."""
        raise NotImplementedError

    def _start_rows(self, rows: np.ndarray) -> None:
        """Before the first reading of restarted rows (plant reset): e.g. set a task's initial state."""

    def _restart_task(self, rows: np.ndarray, z: np.ndarray) -> None:  # pragma: no cover - abstract
        """Task part of a restart of ``rows (N,)`` bool (plant already reset; ``z`` their first reading)."""
        raise NotImplementedError

    def _update(self, u: np.ndarray, z: np.ndarray, terminated: np.ndarray, run: np.ndarray,
                action: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
        """After the plant step: ``(reward (N,), terminated (N,), truncated (N,))``; updates ``self.obs``.
        ``run`` marks the rows that really stepped (the others restart right after)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ actions
    @property
    def speed(self) -> np.ndarray:
        """True speed ``(N,)``: ``hypot(vx, vy)`` (four-wheel) or ``v`` (kinematic)."""
        x = self.sim.x
        return np.hypot(x[:, 0], x[:, 1]) if self.model_name == "four-wheel" else x[:, 3]

    def check_action(self, action: Any, batched: bool) -> tuple[np.ndarray, np.ndarray]:
        """Validate a normalised action (``(2,)`` or ``(N, 2)``), clip it to ``[-1, 1]``; ``ValueError`` on
        a wrong shape or a non-finite entry (naming env, channel and value). Returns ``(action (N, 2),
        clipped channels (N, 2) bool)``."""
        a = action_rows(action, self.num, ACTION_NAMES, batched)
        c = np.clip(a, -1.0, 1.0)
        return c, c != a

    def physical_input(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plant input ``(N, nu)`` of the normalised actions ``a (N, 2)`` (see the module docstring), and
        which of its channels hit the plant's action bounds ``(N, nu)``."""
        sim, p = self.sim, self.sim.p
        v = np.maximum(np.abs(self.speed), 1.0)
        delta_max = np.minimum(self.max_steer, np.arctan((p["lf"] + p["lr"]) * self.a_lat_max / v**2))
        delta = a[:, 0] * delta_max
        acc = a[:, 1] * self.a_long_max
        if self.model_name == "kinematic":
            u = np.stack([delta, acc], axis=-1)
        else:
            slips = slips_for_acceleration(acc, sim.x[:, 0], p["m"], p["Cx"], p["CA"], "front")
            u = np.concatenate([slips, delta[:, None]], axis=-1)
        c = np.clip(u, sim.action_low, sim.action_high)
        return c, c != u

    def lateral_acceleration(self) -> np.ndarray:
        """True lateral acceleration ``(N,)`` after the last step: ``vy' + vx r`` (four-wheel, the imu's
        ``ay``) or the centripetal ``v psi'`` (kinematic)."""
        sim = self.sim
        x = sim.x[:, :sim.nx]
        if self.model_name == "four-wheel":
            if getattr(sim, "tyre", "linear") == "linear":
                return four_wheel.measure(x, sim.u, sim.theta, "imu")[:, 1]
            return magic_formula.measure(x, sim.u, sim.theta, "imu", sim.friction)[:, 1]   # the plant's tyres
        return x[:, 3] * kinematic.ode(x, sim.u, sim.theta)[:, 2]

    # ------------------------------------------------------------------ rows
    def set_generators(self, rows: np.ndarray, generators: Sequence[np.random.Generator]) -> None:
        """Give the rows ``rows (N,)`` bool new generators (one per selected row) and the noise streams on
        their children; the other rows keep theirs (and continue their streams)."""
        idx = np.flatnonzero(rows)
        gens = list(generators)
        if self.gens is None:
            if idx.size != self.num:
                raise ValueError("the first set_generators call must give every row a generator")
            self.gens = gens
            self.streams = RowStreams(gens, int(np.clip(2**21 // self.num, 64, 1024)))
            return
        for i, g in zip(idx, gens):
            self.gens[i] = g
        self.streams.reseed(rows, gens)

    def restart(self, rows: np.ndarray) -> None:
        """Start a new episode in the rows ``rows (N,)`` bool, each from its own generator and streams."""
        idx = np.flatnonzero(rows)
        if idx.size == 0:
            return
        self.sim.reset_rows(rows, self.gens)
        self.clipped[idx] = False
        self._start_rows(rows)
        z = self.sim.observe(self.streams, rows)
        self.z[idx] = z[idx]
        self._restart_task(rows, self.z)

    def step(self, action: np.ndarray, clipped: np.ndarray, restart: np.ndarray):
        """One step of every row; rows in ``restart`` start a new episode instead (their action is ignored,
        they draw no process noise).

        Returns ``(reward, terminated, truncated)`` (``(N,)`` each; 0 / False for the restarted rows)."""
        run = ~restart
        u, u_clipped = self.physical_input(action)
        terminated, _ = self.sim.step(u, u_clipped, self.streams, run)
        z = self.sim.observe(self.streams, run)
        self.z = np.where(run[:, None], z, self.z)
        self.clipped = clipped & run[:, None]
        reward, terminated, truncated = self._update(self.sim.u, self.z, terminated & run, run, action)
        if restart.any():
            self.restart(restart)
            reward = np.where(restart, 0.0, reward)
            terminated = terminated & run
            truncated = truncated & run
        return reward, terminated, truncated

    # ------------------------------------------------------------------ info
    def base_info(self) -> dict[str, Any]:
        """Info of all rows (arrays): the plant's, with the clipping of the normalised action, plus the
        measurement."""
        info = self.sim.info()
        info["action_clipped"] = self.clipped.any(axis=-1)
        info["action_clipped_channels"] = self.clipped.copy()
        info["measurement"] = self.z.copy()
        return info


def _row(info: Mapping[str, Any], i: int) -> dict[str, Any]:
    """Row ``i`` of a dict of ``(N, ...)`` arrays (nested dicts too), scalars as Python types."""
    out: dict[str, Any] = {}
    for k, v in info.items():
        if isinstance(v, Mapping):
            out[k] = _row(v, i)
        else:
            x = v[i]
            if isinstance(x, np.ndarray):
                out[k] = x.copy()
            elif isinstance(x, (np.bool_, bool)):
                out[k] = bool(x)
            elif isinstance(x, (np.floating, float)):
                out[k] = None if math.isnan(x) else float(x)
            elif isinstance(x, (np.integer, int)):
                out[k] = int(x)
            else:
                out[k] = x if not isinstance(x, np.str_) else str(x)
    return out


class TaskEnv(gym.Env):
    """A task env of one row (see the module docstring); subclasses set :attr:`core_cls`.

    ``info`` holds Python scalars; a NaN of the batched info (e.g. ``identified_at`` not reached) is
    ``None`` here. Randomness as :class:`vehicle_env.envs.base.VehicleEnv`: everything from ``np_random``
    (the noise from streams on its children, re-derived when ``reset(seed=...)`` replaced it, continued by a
    reset without seed)."""

    metadata: dict[str, Any] = {"render_modes": []}
    core_cls: type[TaskCore] = TaskCore

    def __init__(self, **kwargs: Any) -> None:
        self.core = self.core_cls(num=1, **kwargs)
        self.model = self.core.model
        self.dt = self.core.dt
        self.action_space = spaces.Box(-1.0, 1.0, (TaskCore.n_action,), dtype=np.float32)
        self.observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.render_mode = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; this task takes none")
        super().reset(seed=seed)
        core, gen = self.core, self.np_random
        if core.gens is None or core.gens[0] is not gen:
            core.set_generators(np.ones(1, dtype=bool), [gen])
        core.restart(np.ones(1, dtype=bool))
        return core.obs[0].copy(), _row(core.info(), 0)

    def step(self, action):
        if self.core.gens is None:
            raise gym.error.ResetNeeded("step() called before reset(); call reset() first")
        a, clipped = self.core.check_action(action, batched=False)
        reward, terminated, truncated = self.core.step(a, clipped, np.zeros(1, dtype=bool))
        return (self.core.obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]),
                _row(self.core.info(), 0))

    @property
    def measurement_noise(self) -> np.ndarray:
        """Measurement noise std per channel ``(nz,)`` of the plant (read-only)."""
        return self.core.sim.measurement_noise[0]

    @property
    def process_noise(self) -> np.ndarray:
        """Process noise std per state channel and step ``(nx,)`` of the plant (read-only)."""
        return self.core.sim.process_noise[0]


class TaskVectorEnv(VectorEnv):
    """``num_envs`` rows of a task stepped in one batched call (see the module docstring).

    Seeds as :class:`vehicle_env.envs.base.VehicleVectorEnv` (and ``SyncVectorEnv``): ``reset(seed=s)``
    gives row ``i`` the generator ``default_rng(s + i)``, a list gives row ``i`` its own seed (``None``: keep
    its generator), ``seed=None`` keeps every row's generator (fresh entropy on the first reset).
    Info is a dict of ``(num_envs, ...)`` arrays (NaN where the single env says ``None``). With
    ``autoreset_mode=AutoresetMode.SAME_STEP`` the step that ends a row returns that row's new first
    observation, and its last one in ``info["final_obs"]`` (object array, mask ``info["_final_obs"]``)
    and ``info["final_info"]`` (the info of all rows before the restart, mask ``info["_final_info"]``),
    as :class:`gymnasium.vector.SyncVectorEnv` does.
    """

    core_cls: type[TaskCore] = TaskCore

    def __init__(self, num_envs: int = 1, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 **kwargs: Any) -> None:
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}") from None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
        self.core = self.core_cls(num=num_envs, **kwargs)
        self.num_envs = self.core.num
        self.model = self.core.model
        self.dt = self.core.dt
        self.metadata = {"render_modes": [], "autoreset_mode": mode}
        self.render_mode = None
        self.single_action_space = spaces.Box(-1.0, 1.0, (TaskCore.n_action,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.single_observation_space = spaces.Box(self.core.obs_low, self.core.obs_high, dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None):
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; this task takes none")
        N, core = self.num_envs, self.core
        seeds = row_seeds(seed, N, "seed")
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        fresh = np.ones(N, dtype=bool) if core.gens is None else np.array([s is not None for s in seeds])
        core.set_generators(fresh, [np.random.default_rng(s) for s, f in zip(seeds, fresh) if f])
        core.restart(np.ones(N, dtype=bool))
        self._prev_done = np.zeros(N, dtype=bool)
        return core.obs.copy(), core.info()

    def step(self, actions):
        core = self.core
        if core.gens is None:
            raise gym.error.ResetNeeded("step() called before reset(); call reset() first")
        a, clipped = core.check_action(actions, batched=True)
        if self.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP:
            reward, terminated, truncated = core.step(a, clipped, self._prev_done)
            self._prev_done = terminated | truncated
            return core.obs.copy(), reward, terminated, truncated, core.info()
        reward, terminated, truncated = core.step(a, clipped, np.zeros(self.num_envs, dtype=bool))
        done = terminated | truncated
        if not done.any():
            return core.obs.copy(), reward, terminated, truncated, core.info()
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done):
            final_obs[i] = core.obs[i].copy()
        final_info = core.info()
        core.restart(done)
        info = core.info()
        info.update(final_obs=final_obs, _final_obs=done.copy(), final_info=final_info, _final_info=done.copy())
        return core.obs.copy(), reward, terminated, truncated, info

    @property
    def measurement_noise(self) -> np.ndarray:
        """Measurement noise std ``(num_envs, nz)`` of the plant, one row per env (read-only)."""
        return self.core.sim.measurement_noise

    @property
    def process_noise(self) -> np.ndarray:
        """Process noise std per step ``(num_envs, nx)`` of the plant, one row per env (read-only)."""
        return self.core.sim.process_noise
