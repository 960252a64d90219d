"""Gymnasium environments: API conformance, reproducibility, noise statistics, bad input, termination, vector env."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.stats import chi2

import vehicle_env  # noqa: F401  (registers the ids)
from vehicle_env import make_model
from vehicle_env.envs import (FourWheelVehicleEnv, FourWheelVehicleVectorEnv, KinematicBicycleEnv,
                              KinematicBicycleVectorEnv)
from vehicle_env.params import VehicleParams

FW = "FourWheelVehicle-v0"
KIN = "KinematicBicycle-v0"
QUIET = dict(measurement_noise=0.0, process_noise=0.0)
# gymnasium's checker recommends a symmetric [-1, 1] action Box for RL; the kinematic env deliberately uses
# physical units with asymmetric acceleration bounds [-8, 5] m/s^2 (documented), so only that advice is accepted.
RL_ADVICE = "we recommend using a symmetric and normalized space"


# ---------------------------------------------------------------- API
@pytest.mark.parametrize("env_id,kwargs", [(FW, {}), (FW, {"sensor": "imu"}), (KIN, {}),
                                           (FW, {"param_ranges": {"m": (1500, 1900)}})])
def test_check_env_without_warnings(env_id, kwargs):
    env = gym.make(env_id, **kwargs).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    messages = [str(w.message) for w in caught]
    if env_id == KIN:
        messages = [m for m in messages if RL_ADVICE not in m]
    assert messages == []
    env.close()


def test_registration_and_time_limit():
    env = gym.make(FW)
    assert isinstance(env.unwrapped, FourWheelVehicleEnv)
    assert env.spec.max_episode_steps == 3000
    assert env.unwrapped.sim.max_episode_steps is None          # TimeLimit is the only limit under gym.make
    env = gym.make(KIN, max_episode_steps=4)
    assert isinstance(env.unwrapped, KinematicBicycleEnv)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2))[3] for _ in range(4)]
    assert flags == [False, False, False, True]
    assert gym.make("vehicle_env:KinematicBicycle-v0").spec.max_episode_steps == 1000
    vehicle_env.register_envs()                                  # idempotent


def test_one_table_of_model_defaults():
    """The documented numbers (kinematic 10 Hz, 1000 steps, 100 s profiles; four-wheel 100 Hz, 3000 steps,
    60 s profiles) come from vehicle_env.MODELS, and every consumer reads them there."""
    from vehicle_env.profiles import make_profile

    expected = {"kinematic": ("KinematicBicycle-v0", 0.1, 100.0, 1000),
                "four-wheel": ("FourWheelVehicle-v0", 0.01, 60.0, 3000)}
    assert {m: (i.env_id, i.dt, i.duration, i.max_episode_steps) for m, i in vehicle_env.MODELS.items()} == expected
    for model, (env_id, dt, duration, steps) in expected.items():
        assert vehicle_env.ENV_IDS[model] == env_id and gym.spec(env_id).max_episode_steps == steps
        assert make_model(model).dt == dt and gym.make(env_id).unwrapped.dt == dt
        assert make_profile("constant", model, duration=None).duration == pytest.approx(duration)
        assert vehicle_env.model_info(env_id) is vehicle_env.model_info(f"vehicle_env:{env_id}") \
            is vehicle_env.MODELS[model]
    with pytest.raises(ValueError, match="'bike'.*four-wheel"):
        vehicle_env.model_info("bike")


def test_internal_truncation_when_constructed_directly():
    env = KinematicBicycleEnv(max_episode_steps=3, **QUIET)
    env.reset(seed=0)
    assert [env.step(np.zeros(2))[3] for _ in range(3)] == [False, False, True]
    assert FourWheelVehicleEnv().sim.max_episode_steps == 3000


def test_spaces_and_defaults():
    env = FourWheelVehicleEnv()
    np.testing.assert_array_equal(env.action_space.high, [0.2, 0.2, 0.2, 0.2, 1.0])
    np.testing.assert_array_equal(env.measurement_noise, [0.1, 0.1, 0.01])
    np.testing.assert_array_equal(env.process_noise, [5e-4, 5e-4, 1e-4])
    np.testing.assert_array_equal(env.sim.initial_state, [20.0, 0.0, 0.0])
    assert env.dt == 0.01 and env.sim.min_speed == 1.0
    np.testing.assert_array_equal(FourWheelVehicleEnv(sensor="imu").measurement_noise, [0.1, 0.1, 0.01])
    kin = KinematicBicycleEnv()
    np.testing.assert_array_equal(kin.action_space.low, [-1.0, -8.0])
    np.testing.assert_array_equal(kin.measurement_noise, [0.5, 0.5, 0.01, 0.1])
    np.testing.assert_array_equal(kin.process_noise, [0.01, 0.01, 0.001, 0.01])
    np.testing.assert_array_equal(kin.sim.initial_state, [0.0, 0.0, 0.0, 10.0])
    assert kin.dt == 0.1


def test_info_contents():
    env = FourWheelVehicleEnv(params={"m": 1500.0})
    obs, info = env.reset(seed=0)
    assert set(info) == {"state", "pose", "params", "t", "action_clipped", "action_clipped_channels", "applied_action",
                         "measured_action",
                         "termination_reason"}
    assert info["params"]["m"] == 1500.0 and info["params"]["J"] == pytest.approx(2.25 * 1500.0)
    assert set(info["params"]) == {"m", "lf", "lr", "Cx", "Cy", "CA", "J"}
    obs, reward, term, trunc, info = env.step(np.zeros(5))
    assert reward == 0.0 and info["t"] == pytest.approx(0.01)
    assert info["state"].shape == (3,) and info["pose"].shape == (3,)
    # straight coasting: pose X advanced by ~vx dt
    assert info["pose"][0] == pytest.approx(0.2, rel=1e-3)


# ---------------------------------------------------------------- reproducibility
def _episode(env, seed, n, action):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for _ in range(n):
        out.append(env.step(action)[0])
    return np.array(out), info


@pytest.mark.parametrize("cls,action", [(FourWheelVehicleEnv, np.array([0.01, 0.01, 0, 0, 0.02])),
                                        (KinematicBicycleEnv, np.array([0.1, 0.5]))])
def test_seed_determinism(cls, action):
    env = cls(param_ranges={"lf": (1.2, 1.8), "lr": (1.2, 1.8)})
    a, ia = _episode(env, 7, 30, action)
    b, ib = _episode(env, 7, 30, action)
    c, ic = _episode(env, 8, 30, action)
    np.testing.assert_array_equal(a, b)
    assert ia["params"] == ib["params"]
    assert not np.allclose(a, c) and ia["params"] != ic["params"]


def test_param_ranges_draws():
    ranges = {"m": (1400.0, 2000.0), "Cy": (40000.0, 60000.0), "lf": (1.2, 1.6)}
    env = FourWheelVehicleEnv(param_ranges=ranges)
    draws = {k: [] for k in ranges}
    for seed in range(40):
        _, info = env.reset(seed=seed)
        for k in ranges:
            draws[k].append(info["params"][k])
        p = info["params"]
        assert p["J"] == pytest.approx(((p["lf"] + p["lr"]) / 2) ** 2 * p["m"], rel=1e-14)   # J follows
        assert p["lr"] == 1.5 and p["Cx"] == 150000.0                                         # others fixed
        np.testing.assert_array_equal(env.theta, [p["lf"], p["lr"], p["m"], p["Cx"], p["Cy"], p["CA"], np.nan])
    for k, (lo, hi) in ranges.items():
        d = np.array(draws[k])
        assert d.min() >= lo and d.max() <= hi
        assert len(np.unique(d)) == 40
        # 40 uniform draws: P(all in one half) = 2 * 2^-40 -- they spread over the range
        assert d.min() < (lo + hi) / 2 < d.max()
    assert env.params == VehicleParams.from_any({k: v for k, v in p.items() if k != "J"})
    # an explicit J stays fixed while m varies
    env = FourWheelVehicleEnv(params={"J": 3000.0}, param_ranges={"m": (1400, 2000)})
    assert env.reset(seed=1)[1]["params"]["J"] == 3000.0


@pytest.mark.parametrize("sensor", ["full-state", "imu"])
def test_noise_free_env_equals_model_step(sensor):
    params = {"lf": 1.3, "lr": 1.7, "m": 1600.0}
    env = FourWheelVehicleEnv(params=params, sensor=sensor, substeps=2, **QUIET)
    model = make_model("four-wheel", dt=0.01, sensor=sensor, substeps=2)
    theta = VehicleParams.from_any(params).theta()
    obs, info = env.reset(seed=3)
    x = np.array([20.0, 0.0, 0.0])
    np.testing.assert_array_equal(obs, model.measure(x, np.zeros(5), theta))
    for k in range(200):
        u = np.array([0.01, 0.01, 0.0, 0.0, 0.05 * np.sin(0.05 * k)])
        obs, _, term, _, info = env.step(u)
        x = model.step(x, u, theta)
        assert not term
        np.testing.assert_array_equal(info["state"], x)
        np.testing.assert_array_equal(obs, model.measure(x, u, theta))


def test_noise_free_kinematic_equals_model_step():
    env = KinematicBicycleEnv(params={"lf": 1.1, "lr": 1.9}, **QUIET)
    model = make_model("kinematic", dt=0.1)
    x = np.array([0.0, 0.0, 0.0, 10.0])
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, x)
    for k in range(100):
        u = np.array([0.3 * np.sin(0.1 * k), 0.2])
        obs, *_ = env.step(u)
        x = model.step(x, u, np.array([1.1, 1.9]))
        np.testing.assert_array_equal(obs, x)


def test_pose_integration_circle():
    # steady circle: the pose returns near its start after one revolution of psi = integral of r
    env = FourWheelVehicleEnv(**QUIET)
    env.reset(seed=0)
    u = np.array([0.0, 0.0, 0.0006, 0.0006, 0.05])
    poses, states = [], []
    for _ in range(3000):
        _, _, term, _, info = env.step(u)
        poses.append(info["pose"])
        states.append(info["state"])
    poses, states = np.array(poses), np.array(states)
    # psi is the integral of r (trapezoid check of the RK4-integrated heading, error ~ dt^2 r'' ~ 1e-6)
    psi_trap = np.concatenate([[0.0], np.cumsum(0.005 * (states[1:, 2] + states[:-1, 2]))]) + 0.005 * states[0, 2]
    np.testing.assert_allclose(poses[:, 2], psi_trap, atol=1e-4)
    # in steady state the path is a circle of radius R = V / r (V = speed of the CG)
    speed = np.hypot(states[-1, 0], states[-1, 1])
    R = speed / states[-1, 2]
    # (quasi-steady: drag slowly bleeds speed, 0.3 %/s here, so use a short final arc of 2 s / 0.5 rad)
    tail = poses[-200:, :2]
    a, b, c = tail[0], tail[100], tail[-1]            # circle through three points of the arc
    centre = np.linalg.solve(2 * np.array([b - a, c - a]), [b @ b - a @ a, c @ c - a @ a])
    np.testing.assert_allclose(np.linalg.norm(tail - centre, axis=1), R, rtol=2e-3)


# ---------------------------------------------------------------- noise statistics
def _chi2_bounds(n, p=1e-4):
    # n * s^2 / sigma^2 ~ chi2(n) for zero-mean Gaussian noise of std sigma (s^2 = mean of squares)
    return np.sqrt(chi2.ppf(p / 2, n) / n), np.sqrt(chi2.ppf(1 - p / 2, n) / n)


@pytest.mark.parametrize("sensor,std", [("full-state", [0.2, 0.05, 0.01]), ("imu", [0.1, 0.3, 0.02])])
def test_measurement_noise_statistics(sensor, std):
    N, T = 200, 20
    envs = FourWheelVehicleVectorEnv(num_envs=N, sensor=sensor, measurement_noise=std, process_noise=0.0)
    model = envs.model
    obs, info = envs.reset(seed=11)
    res = [obs - model.measure(info["state"], info["applied_action"], envs.sim.theta)]
    for k in range(T):
        obs, _, _, _, info = envs.step(np.tile([0.01, 0.01, 0, 0, 0.02], (N, 1)))
        res.append(obs - model.measure(info["state"], info["applied_action"], envs.sim.theta))
    res = np.concatenate(res)                        # (n, 3)
    n = res.shape[0]
    ratio = np.sqrt((res**2).mean(axis=0)) / np.array(std)
    lo, hi = _chi2_bounds(n)
    assert np.all((lo < ratio) & (ratio < hi)), (ratio, lo, hi)
    # channels independent: |sample correlation| < 4.5 / sqrt(n) (normal approximation, p ~ 1e-5)
    corr = np.corrcoef(res.T)
    assert np.abs(corr[np.triu_indices(3, 1)]).max() < 4.5 / np.sqrt(n)


def test_process_noise_statistics():
    std = np.array([0.01, 0.02, 0.005, 0.03])
    N = 300
    envs = KinematicBicycleVectorEnv(num_envs=N, measurement_noise=0.0, process_noise=std)
    x = envs.reset(seed=5)[1]["state"]
    res = []
    u = np.tile([0.05, 0.3], (N, 1))
    for _ in range(10):
        info = envs.step(u)[4]
        res.append(info["state"] - envs.model.step(x, u, envs.sim.theta))
        x = info["state"]
    res = np.concatenate(res)
    lo, hi = _chi2_bounds(res.shape[0])
    ratio = np.sqrt((res**2).mean(axis=0)) / std
    assert np.all((lo < ratio) & (ratio < hi)), ratio


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad,channel", [((0, np.nan), "s_FL"), ((4, np.inf), "delta"), ((2, -np.inf), "s_RL")])
def test_non_finite_action_raises(bad, channel):
    env = FourWheelVehicleEnv()
    env.reset(seed=0)
    a = np.zeros(5)
    a[bad[0]] = bad[1]
    with pytest.raises(ValueError, match=f"'{channel}'"):
        env.step(a)


def test_wrong_shape_action_raises():
    env = FourWheelVehicleEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(5,\).*got shape \(4,\)"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match=r"got shape \(1, 5\)"):
        env.step(np.zeros((1, 5)))
    kin = KinematicBicycleEnv()
    kin.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        kin.step(0.1)
    with pytest.raises(ValueError, match="array of numbers"):
        kin.step(["left", "fast"])


def test_out_of_bounds_action_clipped_and_flagged():
    env = FourWheelVehicleEnv(**QUIET)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, -0.3, 0.0, 0.0, 1.2]))
    assert info["action_clipped"] is True
    np.testing.assert_array_equal(info["action_clipped_channels"], [True, True, False, False, True])
    np.testing.assert_array_equal(info["applied_action"], [0.2, -0.2, 0.0, 0.0, 1.0])
    x = make_model("four-wheel").step([20.0, 0, 0], [0.2, -0.2, 0.0, 0.0, 1.0], VehicleParams().theta())
    np.testing.assert_array_equal(info["state"], x)
    _, _, _, _, info = env.step(np.array([0.05, 0.0, 0.0, 0.0, 0.1]))
    assert info["action_clipped"] is False and not info["action_clipped_channels"].any()
    kin = KinematicBicycleEnv()
    kin.reset(seed=0)
    info = kin.step(np.array([0.0, -20.0]))[4]
    assert info["action_clipped"] and info["applied_action"][1] == -8.0
    np.testing.assert_array_equal(info["action_clipped_channels"], [False, True])
    # vector env: per row and channel, against the action box itself
    envs = FourWheelVehicleVectorEnv(num_envs=3, **QUIET)
    envs.reset(seed=0)
    a = np.array([[0.0, 0.0, 0.0, 0.0, 0.0], [0.3, 0.0, 0.0, -0.25, 0.0], [0.0, 0.0, 0.0, 0.0, -3.0]])
    info = envs.step(a)[4]
    box = envs.single_action_space
    np.testing.assert_array_equal(info["action_clipped_channels"], (a < box.low) | (a > box.high))
    np.testing.assert_array_equal(info["action_clipped"], [False, True, True])


def test_step_after_terminated_warns_like_gymnasium():
    env = FourWheelVehicleEnv(initial_state=[1.5, 0.0, 0.0], **QUIET)
    env.reset(seed=0)
    brake = np.array([-0.1, -0.1, -0.1, -0.1, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # no warning while the episode runs
        while not env.step(brake)[2]:
            pass
    with pytest.warns(UserWarning, match="already returned terminated = True"):
        env.step(brake)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                  # once per episode, like CartPole; a reset clears it
        env.step(brake)
        env.reset(seed=0)
        env.step(brake)
    # truncation alone does not warn (gymnasium's habit: stepping on after a time limit is the caller's call)
    kin = KinematicBicycleEnv(max_episode_steps=1, **QUIET)
    kin.reset(seed=0)
    assert kin.step(np.zeros(2))[3]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kin.step(np.zeros(2))


@pytest.mark.parametrize("kwargs,match", [
    ({"params": {"m": -1.0}}, "'m'"),
    ({"params": {"Cy": float("nan")}}, "'Cy'"),
    ({"params": {"mass": 1.0}}, "mass"),
    ({"param_ranges": {"foo": (1, 2)}}, "foo"),
    ({"param_ranges": {"m": (2000, 1000)}}, "low > high"),
    ({"param_ranges": {"m": (-1, 1000)}}, "positive"),
    ({"param_ranges": {"lf": (0.0, 1.0)}}, "'lf'"),
    ({"param_ranges": {"Cx": (1.0, float("inf"))}}, "finite"),
    ({"param_ranges": {"Cx": 5.0}}, "pair"),
    ({"sensor": "gps"}, "gps"),
    ({"measurement_noise": [0.1, 0.1]}, "sequence of 3"),
    ({"measurement_noise": -0.1}, "'vx'"),
    ({"process_noise": [0, 0, np.nan]}, "'r'"),
    ({"initial_state": [20.0, 0.0]}, r"shape \(3,\)"),
    ({"initial_state": [0.5, 0.0, 0.0]}, "min_speed"),
    ({"initial_state": [20.0, np.nan, 0.0]}, "'vy'"),
    ({"dt": -0.01}, "dt"),
    ({"substeps": 0}, "substeps"),
    ({"min_speed": 0.0}, "min_speed"),
    ({"max_episode_steps": 0}, "max_episode_steps"),
    ({"render_mode": "human"}, "render_mode"),
])
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FourWheelVehicleEnv(**kwargs)


def test_bad_kinematic_arguments_and_reset_options():
    with pytest.raises(ValueError, match="imu"):
        KinematicBicycleEnv(sensor="imu")
    with pytest.raises(ValueError, match="'lr'"):
        KinematicBicycleEnv(params={"lr": 0})
    env = KinematicBicycleEnv()
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"x0": [0, 0, 0, 1]})
    obs, info = env.reset(seed=0, options={"initial_state": [1.0, 2.0, 0.5, 3.0]})
    np.testing.assert_array_equal(info["state"], [1.0, 2.0, 0.5, 3.0])


# ---------------------------------------------------------------- validity / termination
def test_low_speed_termination_under_braking():
    env = FourWheelVehicleEnv(initial_state=[1.5, 0.0, 0.0])
    env.reset(seed=0)
    brake = np.array([-0.1, -0.1, -0.1, -0.1, 0.0])   # ~35 m/s^2 of braking: ~0.35 m/s per step
    for k in range(10):
        obs, _, term, trunc, info = env.step(brake)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(info["state"]))
        if term:
            break
    assert term and not trunc and k == 1
    assert "min_speed" in info["termination_reason"]
    assert info["state"][0] >= 1.0                    # the last valid state is returned
    assert info["t"] == pytest.approx(0.01)           # ... with its time


@pytest.mark.parametrize("dt,x0,delta,reason", [
    (0.2, [3.0, 0.0, 0.0], 0.0, "min_speed"),        # vx 3 -> about -4 m/s within one step
    (0.5, [5.0, 0.3, 0.1], 0.3, "valid range"),      # crossing zero while steering: the RK4 stages explode
])
def test_zero_crossing_in_one_step_terminates_with_finite_output(dt, x0, delta, reason):
    env = FourWheelVehicleEnv(dt=dt, initial_state=x0, sensor="imu", **QUIET)
    env.reset(seed=0)
    obs, _, term, _, info = env.step(np.array([-0.1, -0.1, -0.1, -0.1, delta]))
    assert term
    assert reason in info["termination_reason"]
    assert np.all(np.isfinite(obs)) and obs in env.observation_space
    np.testing.assert_array_equal(info["state"], x0)  # the last valid state
    assert info["t"] == 0.0


def test_termination_reason_empty_while_running():
    env = FourWheelVehicleEnv()
    env.reset(seed=0)
    assert env.step(np.zeros(5))[4]["termination_reason"] == ""


# ---------------------------------------------------------------- vector env
def test_make_vec_gives_native_vector_env():
    envs = gym.make_vec(FW, num_envs=4, vectorization_mode="vector_entry_point", sensor="imu")
    assert isinstance(envs, FourWheelVehicleVectorEnv)
    assert envs.sim.max_episode_steps == 3000 and envs.sim.sensor == "imu"
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert envs.single_action_space.shape == (5,) and envs.action_space.shape == (4, 5)
    assert envs.single_observation_space.shape == (3,) and envs.observation_space.shape == (4, 3)
    kin = gym.make_vec(KIN, num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=7)
    assert isinstance(kin, KinematicBicycleVectorEnv) and kin.sim.max_episode_steps == 7
    obs, info = envs.reset(seed=0)
    assert obs in envs.observation_space
    assert info["state"].shape == (4, 3) and info["params"]["m"].shape == (4,) and info["t"].shape == (4,)


@pytest.mark.parametrize("vcls,scls,nu", [(FourWheelVehicleVectorEnv, FourWheelVehicleEnv, 5),
                                          (KinematicBicycleVectorEnv, KinematicBicycleEnv, 2)])
def test_vector_env_equals_single_envs_without_noise(vcls, scls, nu):
    N = 3
    rng = np.random.default_rng(0)
    envs = vcls(num_envs=N, **QUIET)
    singles = [scls(**QUIET) for _ in range(N)]
    obs, _ = envs.reset(seed=0)
    for i, (s, o) in enumerate(zip(singles, obs)):
        np.testing.assert_array_equal(s.reset(seed=i)[0], o)
    for _ in range(50):
        a = rng.uniform(envs.single_action_space.low, envs.single_action_space.high, size=(N, nu)) * 0.3
        obs, rew, term, trunc, info = envs.step(a)
        for i, s in enumerate(singles):
            o, r, te, tr, inf = s.step(a[i])
            np.testing.assert_array_equal(o, obs[i])
            np.testing.assert_array_equal(inf["state"], info["state"][i])
            assert te == term[i] and tr == trunc[i] and r == rew[i] == 0.0


def test_vector_env_param_draws_and_batched_model_consistency():
    N = 64
    envs = FourWheelVehicleVectorEnv(num_envs=N, param_ranges={"m": (1400, 2000), "Cy": (4e4, 6e4)}, **QUIET)
    obs, info = envs.reset(seed=2)
    m = info["params"]["m"]
    assert m.shape == (N,) and len(np.unique(m)) == N and m.min() >= 1400 and m.max() <= 2000
    theta = np.stack([info["params"][k] for k in ("lf", "lr", "m", "Cx", "Cy", "CA", "J")], axis=-1)
    model = make_model("four-wheel")
    x = info["state"]
    a = np.tile([0.01, 0.01, 0.0, 0.0, 0.03], (N, 1))
    for _ in range(20):
        obs, _, _, _, info = envs.step(a)
        x = model.step(x, a, theta)
        np.testing.assert_array_equal(info["state"], x)
        np.testing.assert_array_equal(obs, x)
    # different seed, different draws; same seed, same draws
    assert not np.array_equal(envs.reset(seed=3)[1]["params"]["m"], m)
    np.testing.assert_array_equal(envs.reset(seed=2)[1]["params"]["m"], m)


def test_vector_env_next_step_autoreset():
    N = 3
    envs = FourWheelVehicleVectorEnv(num_envs=N, max_episode_steps=100, param_ranges={"m": (1400, 2000)},
                                     initial_state=[3.0, 0.0, 0.0], **QUIET)
    envs.reset(seed=0)
    a = np.zeros((N, 5))
    a[0, :4] = -0.1                                   # env 0 brakes hard and terminates
    obs, rew, term, trunc, info = envs.step(a)
    obs, rew, term, trunc, info = envs.step(a)
    for _ in range(10):
        if term[0]:
            break
        obs, rew, term, trunc, info = envs.step(a)
    assert term[0] and not term[1:].any()
    assert "min_speed" in info["termination_reason"][0] and info["termination_reason"][1] == ""
    m_before = info["params"]["m"].copy()
    t_before = info["t"].copy()
    obs, rew, term, trunc, info = envs.step(a)        # env 0 is reset now, its action ignored
    assert not term.any() and not trunc.any() and rew[0] == 0.0
    np.testing.assert_array_equal(info["state"][0], [3.0, 0.0, 0.0])
    np.testing.assert_array_equal(obs[0], [3.0, 0.0, 0.0])
    assert info["t"][0] == 0.0 and info["t"][1] == pytest.approx(t_before[1] + 0.01)
    assert info["params"]["m"][0] != m_before[0] and info["params"]["m"][1] == m_before[1]
    np.testing.assert_array_equal(info["applied_action"][0], 0.0)


def test_vector_env_truncation_and_bad_actions():
    envs = KinematicBicycleVectorEnv(num_envs=2, max_episode_steps=2)
    envs.reset(seed=0)
    assert not envs.step(np.zeros((2, 2)))[3].any()
    assert envs.step(np.zeros((2, 2)))[3].all()
    assert not envs.step(np.zeros((2, 2)))[3].any()   # autoreset step
    with pytest.raises(ValueError, match=r"shape \(2, 2\).*got shape \(2,\)"):
        envs.step(np.zeros(2))
    a = np.zeros((2, 2))
    a[1, 1] = np.nan
    with pytest.raises(ValueError, match="env 1, channel 'a'"):
        envs.step(a)
    with pytest.raises(ValueError, match="num_envs"):
        KinematicBicycleVectorEnv(num_envs=0)
    # per-env initial states through reset options
    x0 = np.array([[0.0, 0.0, 0.0, 5.0], [1.0, 2.0, 0.3, 7.0]])
    np.testing.assert_array_equal(envs.reset(seed=0, options={"initial_state": x0})[1]["state"], x0)
    with pytest.raises(ValueError, match=r"\(2, 4\)"):
        envs.reset(options={"initial_state": np.zeros((3, 4))})


# ---------------------------------------------------------------- rendering
@pytest.mark.parametrize("cls,action", [(FourWheelVehicleEnv, np.array([0.01, 0.01, 0, 0, 0.05])),
                                        (KinematicBicycleEnv, np.array([0.2, 0.5]))])
def test_render_rgb_array(cls, action):
    env = cls(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(action)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[0] >= 200 and frame.shape[1] >= 200
    assert frame.std() > 10                           # not a blank image
    env.step(action)
    frame2 = env.render()                             # figure reused, same size, content moved
    assert frame2.shape == frame.shape and not np.array_equal(frame, frame2)
    env.close()
    with pytest.warns(UserWarning, match="render_mode"):
        assert cls().render() is None


def test_vector_render():
    envs = FourWheelVehicleVectorEnv(num_envs=3, render_mode="rgb_array", param_ranges={"lf": (1.2, 1.8)})
    envs.reset(seed=0)
    for _ in range(5):
        envs.step(np.tile([0.0, 0.0, 0.0, 0.0, 0.1], (3, 1)))
    (frame,) = envs.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    envs.close()


def test_native_vector_env_equals_gymnasium_sync_vector_env():
    # the benchmark baseline (SyncVectorEnv of gym.make envs, TimeLimit-truncated) simulates the same plant with
    # the same noise (tests/test_env_streams.py has the thorough comparison)
    kw = dict(max_episode_steps=5, param_ranges={"m": (1500, 1900)})
    native = gym.make_vec(FW, num_envs=2, vectorization_mode="vector_entry_point", **kw)
    sync = gym.make_vec(FW, num_envs=2, vectorization_mode="sync", **kw)
    a = np.array([[0.01, 0.01, 0.0, 0.0, 0.05], [-0.01, -0.01, 0.0, 0.0, -0.05]])
    np.testing.assert_array_equal(native.reset(seed=0)[0], sync.reset(seed=0)[0])
    for _ in range(7):                                # crosses the time limit and the autoreset step
        on, _, tn, trn, _ = native.step(a)
        os_, _, ts, trs, _ = sync.step(a)
        np.testing.assert_array_equal(on, os_)
        np.testing.assert_array_equal(trn, trs)
        np.testing.assert_array_equal(tn, ts)
    sync.close()


@pytest.mark.parametrize("env_id", [FW, KIN])
def test_one_vehicle_validity_check_on_floats_matches_the_array_check(env_id):
    # one vehicle checks its new state on Python floats; two vehicles take the array path: the same verdicts
    one = gym.make_vec(env_id, num_envs=1, vectorization_mode="vector_entry_point").unwrapped.sim
    two = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point").unwrapped.sim
    n = one.x.shape[1]
    high = np.asarray(one.state_high, float)
    base = np.array(one.x[0], float)
    cases = [base]
    for j in range(n):
        for v in (np.nan, np.inf, -np.inf):
            cases.append(base.copy()); cases[-1][j] = v
    for j in range(one.nx):
        for v in (high[j], -high[j], np.nextafter(high[j], np.inf), -np.nextafter(high[j], np.inf)):
            cases.append(base.copy()); cases[-1][j] = v
    if env_id == FW:
        for v in (one.min_speed, np.nextafter(one.min_speed, 0.0), 0.0, -1.0):
            cases.append(base.copy()); cases[-1][0] = v

    def verdicts(sim, row):
        bad, kinds = sim._invalid(row)
        return bad.tolist()[:1], [m.tolist()[:1] for m, _ in kinds]

    def rule(c, strict=False):   # the documented rule: finite, |state| <= state_high, four-wheel vx >= min_speed
        inside = np.abs(c[:one.nx]) < high if strict else np.abs(c[:one.nx]) <= high
        ok = np.isfinite(c).all() and inside.all()
        return not (ok and (env_id != FW or c[0] >= one.min_speed))

    for c in cases:
        fast = verdicts(one, c[None, :])
        bad_ref, kinds_ref = verdicts(two, np.stack([c, base]))
        assert fast[0] == bad_ref == [rule(c)], c
        if bad_ref[0]:           # the reasons are looked up only for bad rows: their masks must agree there
            assert fast[1] == kinds_ref, c
    # negative control: a check with the bound exclusive disagrees on the boundary cases
    assert any(rule(c, strict=True) != verdicts(one, c[None, :])[0][0] for c in cases)
