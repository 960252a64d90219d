"""Active identification: drive so that an online estimator identifies the hidden parameters fast.

Two tasks, one core (:class:`ExcitationCore`, ``N`` rows in numpy arrays): ``VehicleExcitation-v0``
(:class:`VehicleExcitationEnv`, the four-wheel model, estimating ``m, Cx, Cy``) and ``KinematicExcitation-v0``
(:class:`KinematicExcitationEnv`, the kinematic bicycle, estimating ``lf, lr``), each with its native vector
env. The env classes' docstrings have Gymnasium's sections (Description, Action Space, Observation Space,
Rewards, Starting State, Episode End, Arguments, Version History).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

import estimators as _estimators
from estimators.analysis.wrapper import first_observation_defaults
from estimators.core.base import DEFAULT_ESTIMATE, DEFAULT_THETA_STD0
from vehicle_env.params import PASSENGER_CAR_RANGES

from .core import TaskCore, TaskEnv, TaskVectorEnv, check_band, check_positive
from .wrappers import BELIEF_HIGH, BELIEF_LOW, belief_features, log_space_cov

__all__ = ["ExcitationCore", "VehicleExcitationEnv", "VehicleExcitationVectorEnv",
           "KinematicExcitationEnv", "KinematicExcitationVectorEnv", "DEFAULTS"]

#: per-model defaults of the excitation task
DEFAULTS: dict[str, dict[str, Any]] = {
    "four-wheel": {"horizon": 20.0, "speed_band": (15.0, 29.0), "initial_state": (22.0, 0.0, 0.0)},
    "kinematic": {"horizon": 30.0, "speed_band": (8.0, 16.0), "initial_state": (0.0, 0.0, 0.0, 12.0)},
}


class ExcitationCore(TaskCore):
    """``N`` rows of the excitation task (the arguments: :class:`VehicleExcitationEnv`,
    :class:`KinematicExcitationEnv`)."""

    def __init__(self, num: int = 1, *, model: str = "four-wheel", estimator: str = "dukf", estimate=None,
                 estimator_kwargs: Mapping[str, Any] | None = None, prior: Mapping[str, float] | None = None,
                 prior_std: float = DEFAULT_THETA_STD0, param_ranges: Mapping[str, Any] | None = None,
                 horizon: float | None = None, speed_band=None, initial_state=None, lateral_weight: float = 10.0,
                 speed_weight: float = 1.0, identified_rel_std: float = 0.02, **kwargs: Any) -> None:
        if model not in DEFAULTS:
            raise ValueError(f"unknown model {model!r}; valid models are {sorted(DEFAULTS)}")
        d = DEFAULTS[model]
        names = tuple(DEFAULT_ESTIMATE[model] if estimate is None else
                      ((estimate,) if isinstance(estimate, str) else estimate))
        if param_ranges is None:
            param_ranges = {n: PASSENGER_CAR_RANGES[n] for n in names if n in PASSENGER_CAR_RANGES}
        self._estimator_name, self._estimate_names = estimator, names
        self._estimator_kwargs = dict(estimator_kwargs or {})
        self._prior_arg, self._prior_std = prior, check_positive(prior_std, "prior_std")
        self.speed_band = check_band(d["speed_band"] if speed_band is None else speed_band, "speed_band")
        self.w_lat = float(lateral_weight)
        self.w_speed = float(speed_weight)
        for what, w in (("lateral_weight", self.w_lat), ("speed_weight", self.w_speed)):
            if not (np.isfinite(w) and w >= 0):
                raise ValueError(f"{what} must be a finite number >= 0, got {w!r}")
        self.identified_rel_std = check_positive(identified_rel_std, "identified_rel_std")
        super().__init__(num, model=model, param_ranges=param_ranges,
                         horizon=d["horizon"] if horizon is None else horizon,
                         initial_state=d["initial_state"] if initial_state is None else initial_state, **kwargs)

    def _init_task(self) -> None:
        sim, names = self.sim, self._estimate_names
        bad = [n for n in names if n not in sim.param_names]
        if bad or not names:
            raise ValueError(f"estimate: {list(bad) or 'nothing'} cannot be estimated with the {self.model_name} "
                             f"model; its parameters are {list(sim.param_names)}")
        hidden = [n for n in self.param_ranges if n not in names]
        if hidden:
            raise ValueError(f"param_ranges randomises {hidden}, which are not estimated ({list(names)}): the "
                             "estimator would assume wrong values; estimate them or fix them in params")
        known = {n: getattr(self.params, n) for n in sim.param_names if n not in names}
        self.estimator = _estimators.make(self._estimator_name, model=self.model, estimate=names, known=known,
                                          batch_size=self.num, measurement_noise=sim.measurement_noise,
                                          process_noise=sim.process_noise, **self._estimator_kwargs)
        k = self.k = len(names)
        prior = {}
        for n in names:
            if self._prior_arg is not None and n in self._prior_arg:
                prior[n] = check_positive(self._prior_arg[n], f"prior[{n!r}]")
            elif n in self.param_ranges:
                lo, hi = self.param_ranges[n]
                prior[n] = float(np.sqrt(lo * hi))
            else:
                prior[n] = float(self.params.inertia if n == "J" else getattr(self.params, n))
        if self._prior_arg is not None:
            extra = sorted(set(self._prior_arg) - set(names))
            if extra:
                raise ValueError(f"prior names {extra} are not estimated parameters {list(names)}")
        self.prior = prior
        self.log_prior = np.log(np.array([prior[n] for n in names]))
        nz = sim.nz
        self.speed_obs_index = nz + 2 * k          #: where the filtered speed is in the observation
        self.obs_low = np.concatenate([-sim.obs_hi, np.full(k, BELIEF_LOW[0]), np.full(k, BELIEF_LOW[1]),
                                       [-1000.0, 0.0]])
        self.obs_high = np.concatenate([sim.obs_hi, np.full(k, BELIEF_HIGH[0]), np.full(k, BELIEF_HIGH[1]),
                                        [1000.0, 1.0]])
        N = self.num
        self.logdet = np.zeros(N)
        self.identified_at = np.full(N, np.nan)
        self.gain = np.zeros(N)
        self.penalty = np.zeros(N)
        self.a_lat = np.zeros(N)
        self.est = None
        self._nz = nz

    # ------------------------------------------------------------------
    def _restart_task(self, rows: np.ndarray, z: np.ndarray) -> None:
        idx = np.flatnonzero(rows)
        seeds = np.zeros(self.num, dtype=np.int64)
        for i in idx:
            seeds[i] = self.gens[i].integers(0, 2**31 - 1)
        kw = first_observation_defaults(self.estimator, z, {"theta0": self.prior, "theta_std0": self._prior_std})
        full = bool(rows.all())
        self.est = self.estimator.reset(**kw, seed=[int(s) for s in seeds], rows=None if full else rows)
        P = log_space_cov(self.est)
        self.logdet = np.where(rows, np.linalg.slogdet(P)[1], self.logdet)
        self.identified_at[idx] = np.nan
        self._check_identified(P)
        self.gain[idx] = 0.0
        self.penalty[idx] = 0.0
        self.a_lat[idx] = 0.0
        self._observe()

    def _check_identified(self, P: np.ndarray) -> None:
        rel = np.sqrt(np.diagonal(P, axis1=1, axis2=2))
        now = np.isnan(self.identified_at) & (rel < self.identified_rel_std).all(axis=1)
        self.identified_at = np.where(now, self.sim.t, self.identified_at)

    def _observe(self) -> None:
        est = self.est
        if self.model_name == "four-wheel":
            v_hat = np.hypot(est.x[:, 0], est.x[:, 1])
        else:
            v_hat = est.x[:, 3]
        t_frac = np.minimum(self.sim.steps / self.horizon_steps, 1.0)
        obs = np.concatenate([self.z, belief_features(est, self.log_prior), v_hat[:, None], t_frac[:, None]],
                             axis=1)
        self.obs = np.clip(obs, self.obs_low, self.obs_high).astype(np.float32)

    def _update(self, u, z, terminated, run, action):
        feed = run & ~terminated
        self.est = self.estimator.step(u, np.where(feed[:, None], z, np.nan))
        P = log_space_cov(self.est)
        logdet = np.linalg.slogdet(P)[1]
        self.gain = 0.5 * (self.logdet - logdet)
        self.logdet = logdet
        self._check_identified(P)
        self.a_lat = self.lateral_acceleration()
        v = self.speed
        lo, hi = self.speed_band
        e_lat = np.maximum(np.abs(self.a_lat) - self.a_lat_max, 0.0) / self.a_lat_max
        e_speed = np.maximum(np.maximum(lo - v, v - hi), 0.0)
        self.penalty = self.dt * (self.w_lat * e_lat + self.w_speed * e_speed)
        reward = self.gain - self.penalty
        truncated = self.sim.steps >= self.horizon_steps
        self._observe()
        return reward, terminated, truncated & ~terminated

    def info(self) -> dict[str, Any]:
        info = self.base_info()
        est, names = self.est, self._estimate_names
        sd = np.sqrt(np.maximum(np.diagonal(est.theta_cov, axis1=1, axis2=2), 0.0))
        truth = np.stack([self.sim.p[n] for n in names], axis=1)
        info.update(
            estimate={n: est.theta[:, j].copy() for j, n in enumerate(names)},
            estimate_std={n: sd[:, j].copy() for j, n in enumerate(names)},
            rel_error={n: est.theta[:, j] / truth[:, j] - 1.0 for j, n in enumerate(names)},
            rel_std={n: sd[:, j] / est.theta[:, j] for j, n in enumerate(names)},
            identified_at=self.identified_at.copy(),
            information_gain=self.gain.copy(),
            penalty=self.penalty.copy(),
            lateral_acceleration=self.a_lat.copy(),
            speed=self.speed.copy(),
            within_limits=(self.penalty == 0.0),
            diverged=np.asarray(est.health.diverged, dtype=bool).copy(),
        )
        return info


class _FourWheel:
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("model", "four-wheel")
        super().__init__(*args, **kwargs)


class _Kinematic:
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("model", "kinematic")
        super().__init__(*args, **kwargs)


class VehicleExcitationEnv(_FourWheel, TaskEnv):
    r"""Active identification on the four-wheel model: drive so that an online estimator identifies ``m, Cx, Cy`` fast.

    ## Description

    A vehicle with hidden parameters drawn per episode (``param_ranges``: domain randomisation, by default
    the passenger-car ranges of :data:`vehicle_env.params.PASSENGER_CAR_RANGES`, the
    calibration's held-out vehicles) is driven by the agent. An internal batched
    estimator (default ``dukf``; one filter per row, all rows in one call per step) runs on the measurements
    and the applied input, exactly as a subscribed estimator would. The agent is rewarded for the
    *information* the estimator gains about the parameters, and penalised for leaving the safety limits.
    ``VehicleExcitation-v0`` is the four-wheel model (estimating ``m, Cx, Cy``), ``KinematicExcitation-v0``
    the kinematic bicycle (estimating ``lf, lr``).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: ``[steer, accel]``, normalised (see :mod:`estimators.apps.rl.core`):
    ``steer = 1`` is the steering whose steady-state lateral acceleration at the current speed is
    ``max_lateral_acceleration`` (``delta_max(v) = min(max_steer, atan(L a_lat_max / v^2))``); ``accel = 1``
    is ``max_longitudinal_acceleration`` (default 2 m/s^2), realised on the four-wheel model by the inverse
    tyre model's slips (front-wheel drive; ``accel = 0`` holds the speed against the drag). Out-of-box
    actions are clipped (``info["action_clipped"]``); NaN/inf or a wrong shape raises ``ValueError``.

    ## Observation Space

    ``Box(float32)`` of ``nz + 2k + 2`` numbers (four-wheel 11, kinematic 10):

    | part | size | what |
    |---|---|---|
    | measurement | ``nz`` | the noisy sensor reading (four-wheel ``[vx, vy, r]``, kinematic ``[x, y, psi, v]``) |
    | belief mean | ``k`` | ``log(theta_hat / theta_prior)`` per estimated parameter, clipped to ±10 |
    | belief spread | ``k`` | ``log`` of the std of ``log theta`` (≈ log relative std), clipped to [-20, 5] |
    | speed | 1 | the estimator's filtered speed (m/s; ``hypot(vx, vy)`` or ``v``) |
    | time | 1 | ``t / horizon`` in [0, 1] |

    The belief part is what :class:`estimators.apps.rl.wrappers.BeliefObservation` appends (one function,
    :func:`estimators.apps.rl.wrappers.belief_features`).

    ## Rewards

    Per step, the information gained by the estimator minus the penalties:

    ``r = 0.5 (logdet P_prev - logdet P) - dt (w_lat e_lat + w_speed e_speed)``

    with ``P`` the ``(k, k)`` covariance of ``log theta`` (so the return of an episode is
    ``0.5 log(det P_0 / det P_T)`` minus the penalties: the total information gained, in nats),
    ``e_lat = max(0, |a_y| - a_lat_max) / a_lat_max`` (relative excess of the true lateral acceleration)
    and ``e_speed = max(0, v_lo - v, v - v_hi)`` (m/s outside the speed band). Defaults
    ``w_lat = 10`` per second, ``w_speed = 1`` per (m/s s): a second at 25 % above the lateral limit costs
    2.5 nats, a second 1 m/s outside the band 1 nat (the whole identification is worth about 10 nats).

    ## Starting State

    ``initial_state`` (default: straight ahead at the middle of the speed band: four-wheel ``[22, 0, 0]``,
    kinematic ``[0, 0, 0, 12]``); the estimator starts from the prior ``prior`` (default the geometric mean
    of each range) with relative std ``prior_std`` (0.3) and the first measurement as its state.

    ## Episode End

    1. Termination: the plant's own (four-wheel ``vx < min_speed``, a non-finite or out-of-range state;
       ``info["termination_reason"]``).
    2. Truncation: after ``horizon`` seconds (default 20 s four-wheel, 30 s kinematic).

    ## Info

    ``"t"``, ``"measurement"``, ``"applied_action"`` (physical input), ``"action_clipped"``, ``"state"``,
    ``"pose"``, ``"params"`` (truth), ``"termination_reason"``, and by estimated parameter name:
    ``"estimate"``, ``"estimate_std"``, ``"rel_error"`` (``theta_hat / theta - 1``), ``"rel_std"``; then
    ``"identified_at"`` (first time every relative std was below ``identified_rel_std``, default 0.02;
    ``None`` before), ``"information_gain"``, ``"penalty"``, ``"lateral_acceleration"``, ``"speed"`` (true),
    ``"within_limits"``, ``"diverged"`` (the estimator's health flag). The vector env gives ``(N,)`` arrays
    (``identified_at`` NaN where not yet).

    ## Arguments

    ```python
    gym.make("VehicleExcitation-v0", estimator="dukf", estimate=None, estimator_kwargs=None, prior=None,
             prior_std=0.3, param_ranges=PASSENGER_CAR_RANGES (m, Cx, Cy), params=None, horizon=20.0,
             max_lateral_acceleration=4.0, max_longitudinal_acceleration=2.0, speed_band=(15, 29),
             lateral_weight=10.0, speed_weight=1.0, identified_rel_std=0.02, dt=None, sensor="full-state",
             measurement_noise=None, process_noise=None, initial_state=None, max_steer=0.5)
    ```

    Every randomised parameter must be estimated (the estimator is told the others, which are fixed).
    ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` gives the native vector env
    (one estimator of ``batch_size=N``; an ending row gets its own estimator row reset).

    ## Version History

    * v0: the four-wheel task (estimating ``m, Cx, Cy`` with ``dukf`` by default), the information reward
      with the lateral-limit and speed-band penalties, ``identified_at``; domain randomisation over the
      passenger-car ranges; the lateral acceleration of the penalty from the plant's own tyres
      (Magic-Formula when ``tyre="magic-formula"``).
    """

    core_cls = ExcitationCore


class VehicleExcitationVectorEnv(_FourWheel, TaskVectorEnv):
    """``num_envs`` rows of :class:`VehicleExcitationEnv` in one batched call (one estimator of
    ``batch_size=num_envs``); row ``i`` after ``reset(seed=s)`` is the single env reset with ``s + i``."""

    core_cls = ExcitationCore


class KinematicExcitationEnv(_Kinematic, TaskEnv):
    r"""Active identification on the kinematic bicycle: drive so that an online estimator identifies ``lf, lr`` fast.

    ## Description

    The kinematic counterpart of :class:`VehicleExcitationEnv` (``KinematicExcitation-v0``): the same core,
    reward and limits on the kinematic bicycle of :mod:`vehicle_env.models.kinematic`, whose hidden
    ``lf, lr`` are drawn per episode from ``param_ranges`` (default the passenger-car ranges of ``lf, lr``)
    and estimated by the internal batched estimator (default ``dukf``).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: ``[steer, accel]``, normalised as in :class:`VehicleExcitationEnv`; the
    kinematic model takes the longitudinal acceleration ``accel * max_longitudinal_acceleration`` as its input
    ``a`` directly (no tyre model).

    ## Observation Space

    ``Box(float32)`` of 10 numbers: the measurement ``[x, y, psi, v]`` (4), ``log(theta_hat / theta_prior)`` of
    ``lf, lr`` (2, clipped to ±10), the log std of ``log theta`` (2, clipped to [-20, 5]), the filtered speed
    ``v`` (m/s) and ``t / horizon``.

    ## Rewards

    As :class:`VehicleExcitationEnv`: ``r = 0.5 (logdet P_prev - logdet P) - dt (w_lat e_lat + w_speed e_speed)``
    with ``P`` the ``(2, 2)`` covariance of ``log [lf, lr]`` and the lateral acceleration ``v^2 / R`` of the
    bicycle (``v psi_dot``).

    ## Starting State

    ``initial_state`` (default ``[0, 0, 0, 12]``: at the origin, heading east, 12 m/s, the middle of the default
    speed band 8-16 m/s); the estimator starts from the prior (default the geometric mean of each range, relative
    std ``prior_std`` 0.3) with the first measurement as its state.

    ## Episode End

    1. Termination: the plant's own (a non-finite or out-of-range state; ``info["termination_reason"]``).
    2. Truncation: after ``horizon`` seconds (default 30 s).

    ## Arguments

    ```python
    gym.make("KinematicExcitation-v0", estimator="dukf", estimate=None, estimator_kwargs=None, prior=None,
             prior_std=0.3, param_ranges=PASSENGER_CAR_RANGES (lf, lr), params=None, horizon=30.0,
             max_lateral_acceleration=4.0, max_longitudinal_acceleration=2.0, speed_band=(8, 16),
             lateral_weight=10.0, speed_weight=1.0, identified_rel_std=0.02, dt=None, sensor="full-state",
             measurement_noise=None, process_noise=None, initial_state=None, max_steer=0.5)
    ```

    ``info`` has the keys of :class:`VehicleExcitationEnv`'s.

    ## Version History

    * v0: the kinematic task (estimating ``lf, lr``), the same reward, limits and ``identified_at`` as
      ``VehicleExcitation-v0``.
    """

    core_cls = ExcitationCore


class KinematicExcitationVectorEnv(_Kinematic, TaskVectorEnv):
    """``num_envs`` rows of :class:`KinematicExcitationEnv` in one batched call."""

    core_cls = ExcitationCore
