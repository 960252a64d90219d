"""Path and speed tracking with a hidden, randomised vehicle: the adaptation benchmark.

``VehicleTracking-v0`` (:class:`VehicleTrackingEnv`, its native vector env :class:`VehicleTrackingVectorEnv`):
the four-wheel vehicle follows a reference path at a reference speed; the paths are :class:`Path` objects
(synthetic per episode, or a polyline such as :func:`highway_path`). The env class's docstring has
Gymnasium's sections (Description, Action Space, Observation Space, Rewards, Starting State, Episode End,
Arguments, Version History).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from vehicle_env.params import PASSENGER_CAR_RANGES

from .core import TaskCore, TaskEnv, TaskVectorEnv, check_positive

# highway_env is imported in the function that needs its scenarios (its import time, and it registers its
# own environments).


__all__ = ["TrackingCore", "VehicleTrackingEnv", "VehicleTrackingVectorEnv", "highway_path", "Path"]

DS = 0.5                                  # path resolution (m)
PREVIEW = (0.0, 10.0, 20.0, 40.0)         # curvature preview distances (m)
WINDOW = (-4, 40)                         # nearest-point search window (path points around the last one)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class Path:
    """A reference on a regular arc-length grid: ``x, y, psi, kappa, v_ref`` each ``(S,)``."""

    def __init__(self, x, y, psi, kappa, v_ref) -> None:
        self.x, self.y, self.psi, self.kappa, self.v_ref = (np.asarray(a, dtype=float) for a in
                                                            (x, y, psi, kappa, v_ref))

    @classmethod
    def from_curvature(cls, kappa: np.ndarray, v_ref) -> "Path":
        """Integrate ``psi' = kappa``, ``x' = cos psi``, ``y' = sin psi`` from the origin (trapezoid rule)."""
        psi = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * DS)])
        x = np.concatenate([[0.0], np.cumsum(0.5 * (np.cos(psi[1:]) + np.cos(psi[:-1])) * DS)])
        y = np.concatenate([[0.0], np.cumsum(0.5 * (np.sin(psi[1:]) + np.sin(psi[:-1])) * DS)])
        return cls(x, y, psi, kappa, np.broadcast_to(v_ref, kappa.shape))

    @classmethod
    def from_polyline(cls, x, y, top_speed: float, lateral_acceleration: float) -> "Path":
        """Resample a polyline ``(x, y)`` at ``DS`` m, move it to start at the origin heading along +x,
        and give it the reference speed ``min(top_speed, sqrt(a_lat / |kappa|))``."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.size < 3 or not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise ValueError(f"path must be two equal-length 1-D arrays of >= 3 finite points, got shapes "
                             f"{x.shape}, {y.shape}")
        seg = np.hypot(np.diff(x), np.diff(y))
        s = np.concatenate([[0.0], np.cumsum(seg)])
        grid = np.arange(0.0, s[-1], DS)
        xs, ys = np.interp(grid, s, x), np.interp(grid, s, y)
        h0 = np.arctan2(ys[1] - ys[0], xs[1] - xs[0])
        c, sn = np.cos(-h0), np.sin(-h0)
        xs, ys = xs - xs[0], ys - ys[0]
        xs, ys = c * xs - sn * ys, sn * xs + c * ys
        psi = np.unwrap(np.arctan2(np.gradient(ys), np.gradient(xs)))
        kappa = np.gradient(psi) / DS
        kappa = np.convolve(kappa, np.ones(9) / 9, mode="same")      # 4 m smoothing of the polyline's corners
        v = np.minimum(top_speed, np.sqrt(lateral_acceleration / np.maximum(np.abs(kappa), 1e-9)))
        return cls(xs, ys, psi, kappa, v)


def highway_path(scenario: str = "racetrack-v0", lane: int = 0, laps: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The centreline ``(x, y)`` of a highway-env road: lane ``lane`` of every road segment in the order of
    the road network (a closed circuit such as ``racetrack-v0`` is repeated ``laps`` times)."""
    import highway_env  # noqa: F401  (registers the scenarios)

    env = gym.make(scenario)
    try:
        env.reset(seed=0)
        net = env.unwrapped.road.network
        pts = []
        for _ in range(laps):
            for a, ends in net.graph.items():
                for b, lanes in ends.items():
                    ln = lanes[min(lane, len(lanes) - 1)]
                    s = np.arange(0.0, ln.length, 1.0)
                    pts.extend(ln.position(si, 0.0) for si in s)
    finally:
        env.close()
    p = np.array(pts)
    return p[:, 0], p[:, 1]


class TrackingCore(TaskCore):
    """``N`` rows of the tracking task (the arguments: :class:`VehicleTrackingEnv`)."""

    def __init__(self, num: int = 1, *, path: Any = "synthetic", speed=(15.0, 25.0), horizon: float = 30.0,
                 corridor: float = 2.0, weights: Sequence[float] = (1.0, 10.0, 0.1, 0.1),
                 path_lateral_acceleration: float = 2.0, param_ranges=None, initial_state=None, **kwargs: Any) -> None:
        if initial_state is not None:
            raise ValueError("the tracking task starts on its path at the reference speed; initial_state is not "
                             "an argument here")
        kwargs.pop("model", None)
        if param_ranges is None:
            param_ranges = {n: PASSENGER_CAR_RANGES[n] for n in ("m", "Cx", "Cy")}
        self.corridor = check_positive(corridor, "corridor")
        w = np.asarray(weights, dtype=float)
        if w.shape != (4,) or not (np.isfinite(w).all() and (w >= 0).all()):
            raise ValueError(f"weights must be 4 finite numbers >= 0 (lateral, heading, speed, effort), got {weights!r}")
        self.weights = w
        self.path_a_lat = check_positive(path_lateral_acceleration, "path_lateral_acceleration")
        if np.ndim(speed) == 0:
            speed = (check_positive(speed, "speed"),) * 2
        lo, hi = (float(v) for v in speed)
        if not (0 < lo <= hi and np.isfinite(hi)):
            raise ValueError(f"speed must be a positive number or a range (low, high), got {speed!r}")
        self.speed_range = (lo, hi)
        if isinstance(path, str):
            if path != "synthetic":
                raise ValueError(f"path must be 'synthetic' or a polyline (x, y), got {path!r}")
            self.fixed_path = None
        else:
            try:
                px, py = path
            except (TypeError, ValueError):
                raise ValueError(f"path must be 'synthetic' or a polyline (x, y), got {path!r}") from None
            self.fixed_path = Path.from_polyline(px, py, hi, self.path_a_lat)
        self._path_steps = int(np.ceil(hi * float(horizon) * 1.2 / DS)) + int(PREVIEW[-1] / DS) + WINDOW[1] + 2
        super().__init__(num, model="four-wheel", param_ranges=param_ranges, horizon=horizon, **kwargs)

    def _init_task(self) -> None:
        N = self.num
        S = self._path_steps if self.fixed_path is None else self.fixed_path.x.size
        self.S = S
        self.px, self.py, self.ppsi, self.pkappa, self.pv = (np.zeros((N, S)) for _ in range(5))
        self.idx = np.zeros(N, dtype=np.int64)
        self.err = np.zeros((N, 3))
        self.v_ref_now = np.zeros(N)
        hi = self.sim.obs_hi
        self.obs_low = np.concatenate([-hi, [-100.0, -np.pi, -100.0, 0.0], [-100.0] * len(PREVIEW), [0.0]])
        self.obs_high = np.concatenate([hi, [100.0, np.pi, 100.0, 100.0], [100.0] * len(PREVIEW), [1.0]])

    def _synthetic(self, g: np.random.Generator) -> Path:
        lo, hi = self.speed_range
        v = g.uniform(lo, hi) if hi > lo else lo
        s = np.arange(self._path_steps) * DS
        lam = g.uniform(80.0, 400.0, size=3)
        phase = g.uniform(0.0, 2 * np.pi, size=3)
        amp = g.uniform(-1.0, 1.0, size=3)
        shape = (amp[None, :] * np.sin(2 * np.pi * s[:, None] / lam[None, :] + phase[None, :])).sum(axis=1)
        kappa_max = self.path_a_lat / v**2
        kappa = shape / max(np.abs(shape).max(), 1e-12) * kappa_max
        return Path.from_curvature(kappa, v)

    def _start_rows(self, rows: np.ndarray) -> None:
        sim = self.sim
        for i in np.flatnonzero(rows):
            path = self.fixed_path if self.fixed_path is not None else self._synthetic(self.gens[i])
            self.px[i], self.py[i], self.ppsi[i], self.pkappa[i], self.pv[i] = (
                path.x, path.y, path.psi, path.kappa, path.v_ref)
            sim.x[i, :3] = [path.v_ref[0], 0.0, 0.0]
        self.idx[rows] = 0

    def _restart_task(self, rows: np.ndarray, z: np.ndarray) -> None:
        self._errors(np.zeros((self.num, 2)))

    def _errors(self, action) -> None:
        sim, N = self.sim, self.num
        X, Y, psi = sim.x[:, 3], sim.x[:, 4], sim.x[:, 5]
        cand = np.clip(self.idx[:, None] + np.arange(WINDOW[0], WINDOW[1] + 1)[None, :], 0, self.S - 1)
        rows = np.arange(N)[:, None]
        d2 = (self.px[rows, cand] - X[:, None]) ** 2 + (self.py[rows, cand] - Y[:, None]) ** 2
        self.idx = cand[np.arange(N), np.argmin(d2, axis=1)]
        j = self.idx
        r = np.arange(N)
        psi_ref = self.ppsi[r, j]
        e_y = -(X - self.px[r, j]) * np.sin(psi_ref) + (Y - self.py[r, j]) * np.cos(psi_ref)
        e_psi = _wrap(psi - psi_ref)
        self.v_ref_now = self.pv[r, j]
        e_v = self.speed - self.v_ref_now
        self.err = np.stack([e_y, e_psi, e_v], axis=1)
        prev = np.stack([self.pkappa[r, np.minimum(j + int(d / DS), self.S - 1)] for d in PREVIEW], axis=1)
        t_frac = np.minimum(sim.steps / self.horizon_steps, 1.0)
        obs = np.concatenate([self.z, self.err, self.v_ref_now[:, None], 100.0 * prev, t_frac[:, None]], axis=1)
        self.obs = np.clip(obs, self.obs_low, self.obs_high).astype(np.float32)
        self._action = action

    def _update(self, u, z, terminated, run, action):
        self._errors(action)
        w = self.weights
        e = self.err
        cost = w[0] * e[:, 0] ** 2 + w[1] * e[:, 1] ** 2 + w[2] * e[:, 2] ** 2 + w[3] * (action**2).sum(axis=1)
        reward = -self.dt * cost
        off = np.abs(e[:, 0]) > self.corridor
        reason = self.sim.reason
        for i in np.flatnonzero(off & ~terminated & run):
            if not reason[i]:
                reason[i] = f"left the road corridor: lateral error {e[i, 0]:.3g} m beyond ±{self.corridor:g} m"
        terminated = terminated | (off & run)
        end = self.idx >= self.S - int(PREVIEW[-1] / DS) - WINDOW[1] - 1
        truncated = ((self.sim.steps >= self.horizon_steps) | end) & ~terminated
        return reward, terminated, truncated

    def info(self) -> dict[str, Any]:
        info = self.base_info()
        info.update(lateral_error=self.err[:, 0].copy(), heading_error=self.err[:, 1].copy(),
                    speed_error=self.err[:, 2].copy(), v_ref=self.v_ref_now.copy(), progress=self.idx * DS)
        return info


class VehicleTrackingEnv(TaskEnv):
    r"""Path and speed tracking with a hidden, randomised vehicle: the adaptation benchmark.

    ## Description

    The four-wheel vehicle (hidden ``m, Cx, Cy`` drawn per episode from ``param_ranges``, by default the
    passenger-car ranges of :data:`vehicle_env.params.PASSENGER_CAR_RANGES`) must follow a reference path at
    a reference speed. The path is a synthetic curvature profile drawn per episode (``path="synthetic"``: a sum
    of three sines in arc length, wavelengths 80-400 m, scaled so that the reference speed needs at most
    ``path_lateral_acceleration`` = 2 m/s^2) or a fixed polyline ``path=(x, y)`` such as a highway-env road
    (:func:`highway_path`, e.g. the ``racetrack-v0`` circuit), whose reference speed is
    ``min(speed, sqrt(path_lateral_acceleration / |kappa|))``. The task holds no estimator: wrapped in
    :class:`estimators.apps.rl.wrappers.BeliefObservation` the policy sees the online estimator's belief
    about the car, and the same task becomes the adaptation benchmark (does the belief help across cars?).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: ``[steer, accel]``, normalised as in :mod:`estimators.apps.rl.core` (steering
    scaled to ``max_lateral_acceleration`` at the current speed, default 4 m/s^2; ``accel = 1`` is
    ``max_longitudinal_acceleration``, 2 m/s^2, through the inverse tyre model).

    ## Observation Space

    ``Box(float32)`` of 12 numbers: the measurement ``[vx, vy, r]``; the tracking errors ``e_y`` (m, left of
    the path positive), ``e_psi`` (rad, wrapped), ``e_v = speed - v_ref`` (m/s); the reference speed ``v_ref``;
    the path curvature times 100 m at 0, 10, 20 and 40 m ahead; ``t / horizon``. The errors come from the
    true pose (a perfect localisation, noise-free); the vehicle parameters are never observed.

    ## Rewards

    ``r = -dt (w_y e_y^2 + w_psi e_psi^2 + w_v e_v^2 + w_u |a|^2)`` per step, ``a`` the normalised action;
    defaults ``w_y = 1 /m^2``, ``w_psi = 10 /rad^2``, ``w_v = 0.1 /(m/s)^2``, ``w_u = 0.1`` (per second).
    A perfect follower collects 0.

    ## Starting State

    On the path's start, heading along it, at the reference speed (``[v_ref, 0, 0]``, pose 0).

    ## Episode End

    1. Termination: ``|e_y| > corridor`` (default 2 m: the car left the road corridor), or the plant's own
       termination (``info["termination_reason"]`` says which).
    2. Truncation: ``horizon`` seconds (default 30 s) or the end of the path.

    ## Info

    The plant's (``"state"``, ``"pose"``, ``"params"``, ``"applied_action"``, ``"measurement"``, ...) plus
    ``"lateral_error"``, ``"heading_error"``, ``"speed_error"``, ``"v_ref"``, ``"progress"`` (m along the path).

    ## Arguments

    ```python
    gym.make("VehicleTracking-v0", path="synthetic", speed=(15.0, 25.0), horizon=30.0, corridor=2.0,
             weights=(1.0, 10.0, 0.1, 0.1), path_lateral_acceleration=2.0, param_ranges=PASSENGER_CAR_RANGES
             (m, Cx, Cy), params=None, max_lateral_acceleration=4.0, max_longitudinal_acceleration=2.0,
             dt=None, sensor="full-state", measurement_noise=None, process_noise=None, max_steer=0.5)
    ```

    ``speed``: the synthetic path's reference speed is drawn per episode from this range (a number: fixed);
    for a fixed polyline, the top speed.

    ## Version History

    * v0: the tracking task on the four-wheel model (hidden ``m, Cx, Cy`` drawn per episode), synthetic paths
      or a fixed polyline, the quadratic tracking reward and the road corridor; no estimator inside (wrap it in
      :class:`~estimators.apps.rl.wrappers.BeliefObservation`).
    """

    core_cls = TrackingCore


class VehicleTrackingVectorEnv(TaskVectorEnv):
    """``num_envs`` rows of :class:`VehicleTrackingEnv` in one batched call; row ``i`` after ``reset(seed=s)``
    is the single env reset with ``s + i``."""

    core_cls = TrackingCore
