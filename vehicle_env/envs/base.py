"""The Gymnasium side of the vehicle environments, on top of the simulator core.

Three layers, so that no logic is written twice:

* :class:`~vehicle_env.envs.sim.VehicleSim` -- ``N`` vehicles in numpy arrays,
  stepped in ONE batched call (:mod:`vehicle_env.envs.sim`), configured by a
  :class:`~vehicle_env.envs.config.SimConfig` (:mod:`vehicle_env.envs.config`).
* :class:`VehicleEnv` -- a :class:`gymnasium.Env` that steps a batch of ONE
  vehicle through the same simulator.
* :class:`VehicleVectorEnv` -- a native :class:`gymnasium.vector.VectorEnv`
  that steps ``num_envs`` vehicles through the same simulator
  (next-step autoreset, the gymnasium 1.x default).

Both take the keywords of :class:`~vehicle_env.envs.config.SimConfig` (or
``config=``), plus ``render_mode`` (and ``num_envs``).

Randomness comes only from the environment's ``np_random`` (seeded by
``reset(seed=...)``). Per reset the draws happen in this order: hidden
parameters (in ``ALL_PARAM_NAMES`` order), then measurement noise of the first
observation. Per step: process noise, then measurement noise. A zero noise std
draws nothing.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import gymnasium as gym
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..params import VehicleParams, check_real
from ..streams import RowStreams, row_seeds
from .config import SimConfig
from .rendering import VehicleRenderer
from .sim import VehicleSim

__all__ = ["VehicleEnv", "VehicleVectorEnv"]

RENDER_MODES = ["rgb_array"]


def _renderer(env):
    """The env's renderer (made on first use), or ``None`` with a warning when it has no render mode."""
    if env.render_mode is None:
        gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to the constructor")
        return None
    if env._renderer is None:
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
    check_real(x0, "options['initial_state']")
    try:
        arr = np.asarray(x0, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"options['initial_state'] must be numbers {list(sim.state_names)}, got {x0!r}") from None
    if batched and arr.ndim == 2:
        if arr.shape[0] != sim.num:
            raise ValueError(f"options['initial_state'] must have shape ({sim.nx},) or ({sim.num}, {sim.nx}), "
                             f"got shape {arr.shape}")
        return np.stack([sim.check_state(row, f"options['initial_state'][{i}]") for i, row in enumerate(arr)])
    return sim.check_state(arr, "options['initial_state']")


class VehicleEnv(gym.Env):
    """Base of the single-vehicle environments: a batch of one through :class:`VehicleSim`.

    Subclasses set :attr:`sim_cls` and the metadata. Reward is always ``0.0``.

    Randomness: the hidden parameters are drawn from ``self.np_random`` at every reset; all noise (the
    first observation's at reset, then per step process noise and measurement noise) comes from the
    streams of :class:`~vehicle_env.streams.RowStreams` on the spawned children of ``self.np_random``,
    re-derived whenever ``reset(seed=...)`` (or an assignment) replaced ``self.np_random``; a reset without
    seed continues them (as a sub-env of ``SyncVectorEnv`` does on autoreset).
    """

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10}
    sim_cls: type[VehicleSim] = VehicleSim

    def __init__(self, *, config: SimConfig | None = None, render_mode: str | None = None,
                 **keywords: Any) -> None:
        self.render_mode = _check_render_mode(render_mode)
        self.sim = self.sim_cls(1, SimConfig.build(config, **keywords), per_row=False)
        self.model = self.sim.model
        self.dt = self.sim.dt
        self.action_space = spaces.Box(self.sim.action_low, self.sim.action_high, dtype=np.float64)
        self.observation_space = spaces.Box(-self.sim.obs_hi, self.sim.obs_hi, dtype=np.float64)
        self._renderer = None
        self._history: list[tuple[float, np.ndarray, np.ndarray]] = []
        self._streams: RowStreams | None = None
        self._streams_of: np.random.Generator | None = None   # the generator the streams were derived from
        self._terminated = False          # the episode returned terminated=True and was not reset since
        self._warned_terminated = False

    # gymnasium API ---------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        x0 = _reset_options(self.sim, options, batched=False)   # check the options before any state changes
        super().reset(seed=seed)
        gen = self.np_random
        if gen is not self._streams_of:
            self._streams, self._streams_of = RowStreams([gen]), gen
        self.sim.reset_rows(None, [gen], x0)
        obs = self.sim.observe(self._streams)[0]
        self._history = []
        self._terminated = self._warned_terminated = False
        self._record()
        return obs, self.sim.info_row(0)

    def step(self, action):
        if self._streams is None:
            raise gym.error.ResetNeeded("step() called before reset(); call reset() first")
        if self._terminated and not self._warned_terminated:      # as gymnasium's own envs do, once
            gym.logger.warn("You are calling 'step()' even though this environment has already returned "
                            "terminated = True. You should always call 'reset()' once you receive "
                            "'terminated = True' -- any further steps are undefined behavior.")
            self._warned_terminated = True
        u, clipped = self.sim.check_action(action, batched=False)
        terminated, truncated = self.sim.step(u, clipped, self._streams)
        self._terminated |= bool(terminated[0])
        obs = self.sim.observe(self._streams)[0]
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
    def theta(self) -> np.ndarray:
        """True parameters in the model's theta order ``(ntheta,)`` (a copy; four-wheel ``J`` NaN when derived)."""
        return self.sim.theta[0].copy()

    @property
    def params(self) -> VehicleParams:
        """True parameters of the current episode (``J=None`` when it is derived from ``lf, lr, m``)."""
        return self.sim.params_row(0)

    @property
    def measurement_noise(self) -> np.ndarray:
        """Measurement noise std per channel ``(nz,)`` in use (read-only)."""
        return self.sim.measurement_noise[0]

    @property
    def process_noise(self) -> np.ndarray:
        """Process noise std per state channel and step ``(nx,)`` in use (read-only)."""
        return self.sim.process_noise[0]


class VehicleVectorEnv(VectorEnv):
    """Base of the native vector environments: ``num_envs`` vehicles in one batched :class:`VehicleSim`.

    Autoreset: :attr:`gymnasium.vector.AutoresetMode.NEXT_STEP` -- the step
    after a sub-env terminated or truncated resets it instead of stepping it (its
    action is ignored and it draws no process noise; reward 0, terminated/truncated
    False, ``applied_action`` 0) and returns its first observation of the new
    episode. Info is a dict of arrays with leading dim ``num_envs``.

    Per-run random streams (Gymnasium's ``SyncVectorEnv`` convention): row ``i``
    has its own generator ``G_i``; ``reset(seed=s)`` makes it
    ``gymnasium.utils.seeding.np_random(s + i)[0]`` (``= numpy.random.default_rng(s + i)``),
    ``reset(seed=[s_0, s_1, ...])`` gives row ``i`` the seed ``s_i`` (``None``: keep its generator),
    ``seed=None`` keeps every row's generator (fresh entropy per row on the first reset). Row ``i``
    draws its hidden parameters from ``G_i`` and its noise from the children of ``G_i``
    (:class:`~vehicle_env.streams.RowStreams`), exactly as a single env reset with seed ``s + i`` does,
    so row ``i`` equals that single env whatever the other rows and the batch size.
    """

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES, "render_fps": 10,
                                "autoreset_mode": AutoresetMode.NEXT_STEP}
    sim_cls: type[VehicleSim] = VehicleSim
    #: at most this many vehicles are drawn by :meth:`render`
    render_max_vehicles: int = 16

    def __init__(self, num_envs: int = 1, *, config: SimConfig | None = None, render_mode: str | None = None,
                 **keywords: Any) -> None:
        self.render_mode = _check_render_mode(render_mode)
        self.sim = self.sim_cls(num_envs, SimConfig.build(config, **keywords))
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
        self._generators: list[np.random.Generator] | None = None   # G_i, one per row
        self._streams: RowStreams | None = None
        # refill block per row: up to 1024 numbers, at most 2**21 numbers (16 MB) per stream for the whole batch
        self._block = int(np.clip(2**21 // self.num_envs, 64, 1024))

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        seeds = row_seeds(seed, self.num_envs, "seed")
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        x0 = _reset_options(self.sim, options, batched=True)    # check the options before any state changes
        if self._generators is None:
            self._generators = [np.random.default_rng(s) for s in seeds]
            self._streams = RowStreams(self._generators, self._block)
        else:
            fresh = np.array([s is not None for s in seeds])
            gens = [np.random.default_rng(s) for s in seeds if s is not None]
            for i, g in zip(np.flatnonzero(fresh), gens):
                self._generators[i] = g
            self._streams.reseed(fresh, gens)
        if x0 is not None and x0.ndim == 2:
            self.sim.reset_rows(None, self._generators, self.sim.initial_state)
            self.sim.x[:, :self.sim.nx] = x0
        else:
            self.sim.reset_rows(None, self._generators, x0)
        self._prev_done = np.zeros(self.num_envs, dtype=bool)
        obs = self.sim.observe(self._streams)
        self._history = []
        self._start[:] = 0
        self._record()
        return obs, self.sim.info()

    def step(self, actions):
        if self._streams is None:
            raise gym.error.ResetNeeded("step() called before reset(); call reset() first")
        sim = self.sim
        u, clipped = sim.check_action(actions, batched=True)
        done = self._prev_done
        if done.any():                      # those rows are reset, not stepped (no process noise drawn)
            terminated, truncated = sim.step(u, clipped, self._streams, ~done)
            sim.reset_rows(done, self._generators)
            terminated[done] = False
            truncated[done] = False
            if self.render_mode is not None:
                self._start[done] = len(self._history)
        else:
            terminated, truncated = sim.step(u, clipped, self._streams)
        self._prev_done = terminated | truncated
        obs = sim.observe(self._streams)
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

    @property
    def measurement_noise(self) -> np.ndarray:
        """Measurement noise std ``(num_envs, nz)`` in use, one row per env (read-only)."""
        return self.sim.measurement_noise

    @property
    def process_noise(self) -> np.ndarray:
        """Process noise std per step ``(num_envs, nx)`` in use, one row per env (read-only)."""
        return self.sim.process_noise

    def close_extras(self, **kwargs: Any) -> None:
        _close_renderer(self)

    def _record(self) -> None:
        if self.render_mode is not None:
            k = min(self.num_envs, self.render_max_vehicles)
            self._history.append((self.sim.t[:k].copy(), self.sim.pose[:k].copy(), self.sim.x[:k, :self.sim.nx].copy()))
