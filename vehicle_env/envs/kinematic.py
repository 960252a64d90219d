r"""Kinematic bicycle as a Gymnasium environment for state and parameter estimation
(:class:`KinematicBicycleEnv`, registered as ``KinematicBicycle-v0``, and its native vector version).

The class docstring has Gymnasium's sections (Description, Action Space, Observation Space, Rewards,
Starting State, Episode End, Arguments, Version History), as ``cartpole.py``.
"""

from __future__ import annotations

import numpy as np

from ..models import kinematic
from .base import VehicleEnv, VehicleVectorEnv
from .config import SimConfig
from .sim import VehicleSim

__all__ = ["KinematicSim", "KinematicBicycleEnv", "KinematicBicycleVectorEnv"]



class KinematicSim(VehicleSim):
    """Batched kinematic-bicycle simulator; the state ``[x, y, psi, v]`` carries the pose."""

    model_name = "kinematic"
    action_low = np.array([-1.0, -8.0])
    action_high = np.array([1.0, 5.0])
    obs_high = {"full-state": np.array([1e7, 1e7, 1e6, 1000.0])}
    state_high = np.array(kinematic.STATE_HIGH)
    render_title = "kinematic bicycle"
    render_traces = (("v [m/s]", 3), ("psi [rad]", 2))

    def _configure(self, cfg: SimConfig) -> None:
        super()._configure(cfg)                         # no tyre / friction on this model
        if cfg.min_speed is not None:
            raise ValueError(f"min_speed applies to the four-wheel model only (the kinematic bicycle is valid at "
                             f"any speed, reversing included), got min_speed={cfg.min_speed!r}")

    def _advance(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return kinematic.step(x, u, self.theta, self.dt, self.substeps)

    @property
    def pose(self) -> np.ndarray:
        return self.x[:, :3]


class KinematicBicycleEnv(VehicleEnv):
    r"""Kinematic bicycle as a Gymnasium environment for state and parameter estimation.

    ## Description

    The kinematic bicycle of :mod:`vehicle_env.models.kinematic` (paper eq. 1-5:
    no tyre forces, the velocity of the CG points along ``psi + beta`` with
    ``beta = atan(lr / (lf + lr) tan(delta))``), integrated with RK4. The axle
    distances ``lf, lr`` are *hidden*; the agent (an estimator) sees only noisy
    position/heading/speed readings; the truth is in ``info``. This is an
    estimation environment: the reward is always ``0.0`` (a later issue adds tasks).

    ## Action Space

    ``Box(shape=(2,), dtype=float64)``: the model input ``u``.

    | Num | Action | Unit  | Min  | Max |
    |-----|--------|-------|------|-----|
    | 0   | delta  | rad   | -1.0 | 1.0 |
    | 1   | a      | m/s^2 | -8   | 5   |

    A passenger car's road-wheel angle stays below ~0.7 rad; the 1 rad bound (as
    in the four-wheel env) lets highway-env scenarios (clipped at pi/3 there) replay unclipped;
    -8 m/s^2 is emergency braking on dry asphalt (~0.8 g), +5 m/s^2 a strong
    acceleration. The bounds are physical, hence not the symmetric ``[-1, 1]``
    gymnasium's checker recommends for RL (it warns about that for ``a``).
    Out-of-bounds actions are clipped (``info["action_clipped"]``,
    ``info["action_clipped_channels"]``, ``info["applied_action"]``); NaN/inf or a
    wrong shape raises ``ValueError``.

    ## Observation Space

    ``Box(shape=(4,), dtype=float64)``: ``z = [x, y, psi, v] + v``,
    ``v ~ N(0, diag(measurement_noise**2))`` (sensor ``"full-state"``).

    | Num | Observation | Unit | Min   | Max  |
    |-----|-------------|------|-------|------|
    | 0   | x           | m    | -1e7  | 1e7  |
    | 1   | y           | m    | -1e7  | 1e7  |
    | 2   | psi         | rad  | -1e6  | 1e6  |
    | 3   | v           | m/s  | -1000 | 1000 |

    ``psi`` is not wrapped (continuous, so estimators need no angle arithmetic).
    Readings saturate at the bounds and a state outside them ends the episode.

    ## Rewards

    Always ``0.0``.

    ## Starting State

    ``initial_state`` (default ``[0, 0, 0, 10]``: at the origin heading along x at
    10 m/s). Hidden parameters: ``params``, with the names of ``param_ranges``
    drawn uniformly from ``self.np_random`` at every reset (the noise comes from
    streams on its children, as in the four-wheel env).
    ``reset(options={"initial_state": x0})`` overrides the state for one episode.

    ## Episode End

    1. Termination: a non-finite state or a state outside the sensor range
       (``info["termination_reason"]``; the returned state is the last valid one).
       Negative speed is allowed (reversing). Stepping on after ``terminated=True``
       warns, as in the four-wheel env.
    2. Truncation: ``max_episode_steps`` steps (default 1000 = 100 s at 0.1 s).

    ## Info

    ``"state"`` true ``[x, y, psi, v]``; ``"pose"`` ``[x, y, psi]``; ``"params"``
    true parameters by name (``lf, lr`` are used; ``m, Cx, Cy, CA, J`` listed for
    uniformity); ``"t"``; ``"action_clipped"``; ``"action_clipped_channels"``;
    ``"applied_action"``; ``"termination_reason"``.

    ## Arguments

    The fields of :class:`~vehicle_env.envs.config.SimConfig`, as for the four-wheel env
    (``min_speed`` does not apply here and must stay ``None``):

    ```python
    gym.make("KinematicBicycle-v0", params=None, param_ranges=None, dt=None, substeps=1,
             sensor="full-state", measurement_noise=None, process_noise=None, initial_state=None,
             max_episode_steps=MODEL_DEFAULT, config=None, render_mode=None)
    ```

    * ``params`` / ``param_ranges``: as in the four-wheel env (default lf = lr = 1.5 m).
    * ``dt`` (``None``: 0.1 s, 10 Hz, a typical GNSS position rate).
    * ``measurement_noise`` default ``[0.5, 0.5, 0.01, 0.1]``: 0.5 m position
      (automotive GNSS with SBAS), 0.01 rad (0.6 deg) heading (dual-antenna GNSS or
      fused INS), 0.1 m/s speed (wheel odometry).
    * ``process_noise`` default ``[0.01, 0.01, 0.001, 0.01]`` per step (unmodelled
      disturbances, ~10x below the sensor noise); ``0.0`` = deterministic.
    * ``initial_state``, ``max_episode_steps`` (default 1000; ``None`` = no internal
      limit), ``render_mode`` (``None`` | ``"rgb_array"``: top-down path and car, ``v``
      and ``psi`` traces). ``sensor`` must be ``"full-state"``.

    The noise in use: ``env.measurement_noise`` ``(4,)``, ``env.process_noise`` ``(4,)``.
    :class:`KinematicBicycleVectorEnv` takes the same arguments plus ``num_envs``, with
    per-row ``params`` values and ``(N, 4)`` noise tables, like the four-wheel vector env.

    ## Version History

    * v0: the kinematic bicycle of the paper (eq. 1-5, with its ``beta`` typo corrected), full pose and speed
      sensor; per-run random streams (row ``i`` of the vector env equals the single env seeded ``s + i``);
      the plant keywords ``input_noise`` and ``input_delay`` (default off).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    sim_cls = KinematicSim


class KinematicBicycleVectorEnv(VehicleVectorEnv):
    """``num_envs`` kinematic bicycles stepped in one batched call (see :class:`KinematicBicycleEnv`).

    Keywords: those of :class:`KinematicBicycleEnv` (per-row values allowed, as in the four-wheel vector
    env), plus ``num_envs``. Info: ``"state" (N, 4)``, ``"pose" (N, 3)``, ``"params"`` dict of ``(N,)``
    arrays, ``"t" (N,)``, ``"action_clipped" (N,)``, ``"applied_action" (N, 2)``,
    ``"termination_reason" (N,)``.
    """

    metadata = {**VehicleVectorEnv.metadata, "render_fps": 10}
    sim_cls = KinematicSim
