"""RL tasks: Gymnasium's checker without a warning, native vector env == SyncVectorEnv, rewards from facts."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import estimators
import vehicle_env  # noqa: F401
from estimators.apps.rl import BeliefObservation, BeliefObservationVector, TASK_IDS
from estimators.apps.rl.wrappers import belief_features, log_space_cov
from estimators.analysis.wrapper import EstimatorSubscription

# short episodes so that autoresets happen inside the compared window
SHORT = {"VehicleExcitation-v0": {"horizon": 0.4}, "KinematicExcitation-v0": {"horizon": 2.0},
         "VehicleTracking-v0": {"horizon": 0.4}}


@pytest.mark.parametrize("env_id", TASK_IDS)
def test_check_env_passes_with_warnings_as_errors(env_id):
    env = gym.make(env_id, **SHORT[env_id])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    assert env.observation_space.dtype == np.float32


def test_prefixed_id_and_layering():
    env = gym.make("estimators.apps.rl:VehicleExcitation-v0")
    assert env.unwrapped.core.estimator.name == "dukf"
    # vehicle_env must not import estimators
    code = "import sys, vehicle_env; sys.exit(any(m.split('.')[0] == 'estimators' for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def _actions(env_id, steps, N, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1, 1, (steps, N, 2)).astype(np.float32)
    if env_id == "VehicleExcitation-v0":
        a[:, 0, 1] = -1.0             # row 0 brakes from 4 m/s: terminates (vx < min_speed) and restarts
    if env_id == "VehicleTracking-v0":
        a[:, 0, 0] = 1.0              # row 0 steers out of the corridor: terminates and restarts
    return a


def _kwargs(env_id):
    kw = dict(SHORT[env_id])
    if env_id == "VehicleExcitation-v0":
        kw.update(initial_state=[4.0, 0.0, 0.0], max_longitudinal_acceleration=8.0)
    if env_id == "VehicleTracking-v0":
        kw.update(corridor=0.05)
    return kw


def _flat_info(info):
    """The info's arrays by key (nested dicts flattened), NaN for the single env's None."""
    out = {}
    for k, v in info.items():
        if k.startswith("_") or k in ("final_obs", "final_info"):
            continue
        if isinstance(v, dict):
            out.update({f"{k}.{n}": x for n, x in _flat_info(v).items()})
        else:
            out[k] = np.array([np.nan if x is None else x for x in v]) if v.dtype == object and k != \
                "termination_reason" else v
    return out


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("env_id", TASK_IDS)
def test_native_vector_env_equals_sync_vector_env(env_id, mode):
    # exactly: per-row generators and noise streams, a restarting row draws no process noise
    N, steps = 3, 70
    kw = _kwargs(env_id)
    native = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kw)
    sync = gym.make_vec(env_id, num_envs=N, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kw)
    o1, i1 = native.reset(seed=7)
    o2, i2 = sync.reset(seed=7)
    np.testing.assert_array_equal(o1, o2)
    ended = np.zeros(N, dtype=int)
    for k, a in enumerate(_actions(env_id, steps, N)):
        if k == 50:                                   # a reset without seed continues every row's streams
            o1, i1 = native.reset()
            o2, i2 = sync.reset()
            np.testing.assert_array_equal(o1, o2)
        o1, r1, te1, tr1, i1 = native.step(a)
        o2, r2, te2, tr2, i2 = sync.step(a)
        for what, x, y in (("obs", o1, o2), ("reward", r1, r2), ("terminated", te1, te2), ("truncated", tr1, tr2)):
            np.testing.assert_array_equal(x, y, err_msg=f"step {k}: {what}")
        f1, f2 = _flat_info(i1), _flat_info(i2)
        assert set(f1) == set(f2)
        for key in f1:
            np.testing.assert_array_equal(f1[key], f2[key], err_msg=f"step {k}: info[{key!r}]")
        if mode == AutoresetMode.SAME_STEP and (te1 | tr1).any():
            for j in np.flatnonzero(te1 | tr1):
                np.testing.assert_array_equal(i1["final_obs"][j], i2["final_obs"][j])
        ended += te1 | tr1
    assert (ended >= 1).all(), ended                       # every row went through an autoreset
    native.close()
    sync.close()


@pytest.mark.parametrize("env_id, plant_id", [("VehicleExcitation-v0", "FourWheelVehicle-v0"),
                                               ("KinematicExcitation-v0", "KinematicBicycle-v0")])
def test_plant_of_a_row_is_the_vehicle_env_with_the_same_seed(env_id, plant_id):
    # the task's plant draws like the vehicle env: row i of the task reset with s is the plain vehicle env reset
    # with s + i (same hidden parameters, same noise) fed the task's applied physical input
    N, s = 2, 21
    task = gym.make_vec(env_id, num_envs=N, vectorization_mode="vector_entry_point")
    core = task.unwrapped.core
    plant = gym.make(plant_id, param_ranges=core.param_ranges, initial_state=core.sim.initial_state,
                     max_episode_steps=None).unwrapped
    _, info = task.reset(seed=s)
    z = [plant.reset(seed=s + i)[0] for i in range(N)][-1]
    np.testing.assert_array_equal(info["measurement"][-1], z)
    for name in core.param_ranges:
        assert info["params"][name][-1] == plant.params.__getattribute__(name)
    rng = np.random.default_rng(1)
    for _ in range(40):
        _, _, _, _, info = task.step(rng.uniform(-1, 1, (N, 2)).astype(np.float32))
        z, *_ = plant.step(info["applied_action"][-1])
        np.testing.assert_array_equal(info["measurement"][-1], z)
        np.testing.assert_array_equal(info["state"][-1], plant.sim.x[0, :plant.sim.nx])


def test_rows_restart_with_their_own_parameter_draws_and_estimator():
    # two rows that end at different times: each new episode draws new hidden parameters, and the restarted
    # row's estimator starts at the prior again (relative error = prior / truth - 1)
    env = gym.make_vec("VehicleExcitation-v0", num_envs=2, vectorization_mode="vector_entry_point",
                       initial_state=[4.0, 0.0, 0.0], max_longitudinal_acceleration=8.0, horizon=5.0)
    _, info = env.reset(seed=3)
    m0 = info["params"]["m"].copy()
    a = np.array([[0.0, -1.0], [0.0, 1.0]], dtype=np.float32)
    for _ in range(200):
        _, _, term, trunc, info = env.step(a)
        if term[0]:
            break
    assert term[0] and not term[1]
    _, r, term, trunc, info = env.step(a)                  # NEXT_STEP: row 0 restarts here
    prior = env.unwrapped.core.prior
    assert r[0] == 0.0 and info["params"]["m"][0] != m0[0] and info["params"]["m"][1] == m0[1]
    assert info["rel_error"]["m"][0] == pytest.approx(prior["m"] / info["params"]["m"][0] - 1, rel=1e-12)
    assert info["t"][0] == 0.0 and info["t"][1] == pytest.approx(0.39)   # 3 m/s at 8 m/s^2, then one step
    assert info["rel_std"]["m"][1] < 0.25 < info["rel_std"]["m"][0]   # row 1 kept its narrowed belief


class _DelayedInput(gym.Wrapper):
    """The negative control: what the subscribed estimator is fed is the previous step's input (the measured one
    where the env reports it, as the subscription reads it, else the applied one)."""

    def reset(self, **kw):
        self._prev = None
        return self.env.reset(**kw)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        key = "measured_action" if "measured_action" in info else "applied_action"
        now = np.array(info[key])
        info = dict(info, **{key: now if self._prev is None else self._prev})
        self._prev = now
        return obs, r, term, trunc, info


def _reward_against_outside_estimator(delay: bool = False, steps: int = 150):
    """The task's reward and observation against a dukf subscribed from outside, with the same prior, fed only
    the applied input and the measurement, on the numpy reference (the task's own estimator runs the compiled
    kernel where numba is installed: another implementation of the filter, tested against it to 1e-9).
    Returns ``(rewards equal 0.5 (logdet P_prev - logdet P) at every step, features equal, total reward, the
    outside estimator's total)``."""
    env = gym.make("VehicleExcitation-v0", lateral_weight=0.0, speed_weight=0.0)
    core = env.unwrapped.core
    est = estimators.make("dukf", estimate=("m", "Cx", "Cy"), backend="numpy")
    sub = EstimatorSubscription(_DelayedInput(env) if delay else env, {"x": est},
                                {"x": {"theta0": core.prior, "theta_std0": 0.3}})
    _, info = sub.reset(seed=11)
    logdet0 = prev = np.linalg.slogdet(log_space_cov(info["estimates"]["x"]))[1][0]
    total, rewards_equal, features_equal = 0.0, True, True
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, r, term, trunc, info = sub.step(rng.uniform(-1, 1, 2).astype(np.float32))
        logdet = np.linalg.slogdet(log_space_cov(info["estimates"]["x"]))[1][0]
        rewards_equal &= bool(r == pytest.approx(0.5 * (prev - logdet), rel=1e-8, abs=1e-12))
        features_equal &= bool(np.allclose(obs[3:9], belief_features(info["estimates"]["x"], core.log_prior)[0],
                                           rtol=1e-5, atol=1e-5))
        prev = logdet
        total += r
    return rewards_equal, features_equal, total, 0.5 * (logdet0 - prev)


def test_information_reward_equals_an_independent_subscribed_estimator():
    # the task's internal estimator sees the applied input and the measurement only: a dukf subscribed from
    # outside (numpy reference) with the same prior gets the same covariance, hence the same reward
    # 0.5 (logdet P_prev - logdet P) at every step
    rewards_equal, features_equal, total, outside = _reward_against_outside_estimator()
    assert rewards_equal and features_equal
    assert total == pytest.approx(outside, rel=1e-9)
    assert total > 1.0                                      # 1.5 s of random driving is informative
    # negative control: the outside estimator fed its input one step late no longer agrees, so the equality above
    # is a statement about what the task's estimator is fed
    rewards_equal, features_equal, total, outside = _reward_against_outside_estimator(delay=True)
    assert not rewards_equal and not features_equal and total != pytest.approx(outside, rel=1e-6)


def test_action_map_holds_speed_and_scales_steering_to_the_lateral_limit():
    # noise-free neutral-steer car (lf = lr, equal axle stiffness): accel 0 holds the speed against the
    # drag (inverse tyre model), full steering settles at the steady-state lateral acceleration a_lat_max
    # (v^2 delta / L for a neutral-steer car) up to the speed lost to the front tyres' drag
    env = gym.make("VehicleExcitation-v0", measurement_noise=1e-3, process_noise=0.0,
                   params={"lf": 1.5, "lr": 1.5}, horizon=6.0)
    _, info = env.reset(seed=0)
    for _ in range(100):
        _, _, _, _, info = env.step(np.array([0.0, 0.0], dtype=np.float32))
    assert info["speed"] == pytest.approx(22.0, abs=2e-3)
    for _ in range(400):
        _, _, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert info["lateral_acceleration"] == pytest.approx(4.0, rel=0.02)
    v = info["speed"]
    delta = info["applied_action"][4]
    assert delta == pytest.approx(np.arctan(3.0 * 4.0 / v**2), rel=1e-3)   # v of the step before


def test_speed_penalty_and_identified_at():
    env = gym.make("VehicleExcitation-v0", speed_band=(15.0, 23.0), horizon=12.0)
    _, info = env.reset(seed=5)
    thr = env.unwrapped.core.identified_rel_std
    first = None
    k = 0
    while True:
        a = np.array([np.sin(2 * np.pi * 0.5 * k * 0.01), 1.0 if k < 150 else -0.07], dtype=np.float32)
        _, r, term, trunc, info = env.step(a)
        k += 1
        v = info["speed"]
        expected = 0.01 * 1.0 * max(0.0, 15.0 - v, v - 23.0) + 0.01 * 10.0 * max(
            0.0, abs(info["lateral_acceleration"]) - 4.0) / 4.0
        assert info["penalty"] == pytest.approx(expected, rel=1e-9, abs=1e-15)
        assert r == pytest.approx(info["information_gain"] - info["penalty"], rel=1e-12, abs=1e-15)
        if first is None and max(info["rel_std"].values()) < thr:
            first = info["t"]
        assert info["identified_at"] == (None if first is None else pytest.approx(first))
        if term or trunc:
            break
    assert trunc and info["t"] == pytest.approx(12.0)
    assert first is not None and 1.0 < first < 12.0          # accelerate, then coast: the drag reveals m


@pytest.mark.parametrize("bad, match", [
    ({"param_ranges": {"lf": (1.2, 1.6)}}, "not estimated"),
    ({"estimate": ("Iz",)}, "cannot be estimated"),
    ({"horizon": -1.0}, "horizon"),
    ({"speed_band": (20.0, 10.0)}, "speed_band"),
    ({"prior": {"lf": 1.4}}, "prior names"),
])
def test_bad_arguments_raise(bad, match):
    with pytest.raises(ValueError, match=match):
        gym.make("VehicleExcitation-v0", **bad)


def test_bad_actions_raise():
    env = gym.make("VehicleTracking-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="'accel'"):
        env.step(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    _, _, _, _, info = env.step(np.array([3.0, 0.0]))
    assert info["action_clipped"]


def test_belief_observation_single_and_vector():
    env = BeliefObservation(gym.make("VehicleTracking-v0", horizon=1.0))
    assert env.observation_space.shape == (12 + 6,)
    obs, info = env.reset(seed=2)
    assert env.observation_space.contains(obs)
    e = info["estimates"]["belief"]
    np.testing.assert_allclose(obs[12:15], 0.0, atol=1e-6)               # starts at the prior
    np.testing.assert_allclose(obs[15:], 0.5 * np.log(np.log1p(0.09)), rtol=1e-5)
    for _ in range(30):
        obs, *_, info = env.step(np.array([0.2, 0.1], dtype=np.float32))
    np.testing.assert_allclose(obs[:12], info["measurement"].tolist() + obs[3:12].tolist(), rtol=1e-6)
    np.testing.assert_allclose(obs[12:], belief_features(info["estimates"]["belief"], env.log_prior)[0], rtol=1e-5)
    assert env.observation_space.contains(obs)
    assert e.theta.shape == (1, 3)

    # vector version, SAME_STEP: the final observation carries the final belief, the restarted row the prior
    venv = BeliefObservationVector(gym.make_vec("VehicleTracking-v0", num_envs=2, vectorization_mode="vector_entry_point",
                                                autoreset_mode=AutoresetMode.SAME_STEP, horizon=0.3))
    obs, info = venv.reset(seed=0)
    assert obs.shape == (2, 18) and venv.single_observation_space.shape == (18,)
    for _ in range(30):
        obs, r, term, trunc, info = venv.step(np.full((2, 2), 0.1, dtype=np.float32))
    assert trunc.all() and info["estimates_restarted"].all()
    np.testing.assert_allclose(obs[:, 12:15], 0.0, atol=1e-6)
    assert np.abs(info["final_obs"][0][15:] - obs[0, 15:]).max() > 1e-3   # the last belief had narrowed
