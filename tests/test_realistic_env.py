"""The plant in a realistic world: sensor offsets as parameters, the friction coefficient as a parameter, and a
delayed input.

Facts from outside the code: the definitions (a delayed plant is the undelayed plant fed the shifted actions;
an offset shifts a reading and nothing else), the model's own step and sensors (the estimators' model must be
the plant), gymnasium's SyncVectorEnv for the vector env's rows, and a normal bound on a sample mean.
"""

import gymnasium as gym
import numpy as np
import pytest

from vehicle_env import FourWheelVehicleEnv, FourWheelVehicleVectorEnv, KinematicBicycleEnv
from vehicle_env.models import make_model
from vehicle_env.params import VehicleParams

OFFSETS = {"b_r": 0.005, "b_ay": -0.05, "b_delta": 0.0017}
QUIET = dict(process_noise=0.0, measurement_noise=0.0)


def _actions(n, seed=0):
    rng = np.random.default_rng(seed)
    a = np.zeros((n, 5))
    a[:, :2] = 0.01 + 0.005 * np.sin(np.arange(n) / 15.0)[:, None]
    a[:, 4] = 0.05 * np.sin(np.arange(n) / 25.0) + rng.normal(0, 0.002, n)
    return a


@pytest.mark.parametrize("tyre", ["linear", "magic-formula"])
def test_offsets_shift_the_readings_and_nothing_else(tyre):
    kw = dict(sensor="imu", tyre=tyre, input_noise=[0.002, 0.002, 0.0, 0.0, 0.0017])
    plain = FourWheelVehicleEnv(params={"m": 1500.0}, **kw)
    off = FourWheelVehicleEnv(params={"m": 1500.0, **OFFSETS}, **kw)
    o1, i1 = plain.reset(seed=4)
    o2, i2 = off.reset(seed=4)
    assert set(i2["params"]) == {"m", "lf", "lr", "Cx", "Cy", "CA", "J"}             # the vehicle, as before
    assert i2["extra_params"] == {"mu": 1.0, **OFFSETS}                           # the full layout's extras
    assert ("extra_params" in i1) == (tyre == "magic-formula")
    for a in _actions(300):
        o1, _, _, _, i1 = plain.step(a)
        o2, _, _, _, i2 = off.step(a)
        np.testing.assert_array_equal(i2["state"], i1["state"])                # the vehicle is the same
        np.testing.assert_allclose(o2 - o1, [0.0, OFFSETS["b_ay"], OFFSETS["b_r"]], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(i2["measured_action"] - i1["measured_action"], [0, 0, 0, 0, OFFSETS["b_delta"]],
                                   rtol=0, atol=1e-15)
        np.testing.assert_array_equal(i2["applied_action"], a)


def test_gyro_bias_is_the_mean_reading_error():
    """Sample mean of (reading - true yaw rate) over 2000 steps lands on b_r within 4 standard errors; the same
    check against the unbiased gyro fails (negative control)."""
    env = FourWheelVehicleEnv(params={"b_r": 0.005}, process_noise=0.0)
    env.reset(seed=1)
    err = []
    for a in _actions(2000):
        obs, _, _, _, info = env.step(a)
        err.append(obs[2] - info["state"][2])
    se = env.measurement_noise[2] / np.sqrt(len(err))
    assert abs(np.mean(err) - 0.005) < 4 * se
    assert abs(np.mean(err) - 0.0) > 4 * se                   # the bias is visible at this sample size


@pytest.mark.parametrize("tyre,sensor", [("magic-formula", "imu"), ("linear", "full-state")])
def test_model_step_is_the_plant_step(tyre, sensor):
    """The estimators' model fed the measured (noise-free) action and ``env.theta`` reproduces the plant's states
    and readings: the same parameters, friction and offsets, the model's sign convention."""
    friction = 0.55 if tyre == "magic-formula" else None
    env = FourWheelVehicleEnv(params={"m": 1450.0, "Cy": 42000.0, **OFFSETS}, tyre=tyre, friction=friction,
                              sensor=sensor, **QUIET)
    model = make_model("four-wheel", tyre=tyre, layout="full", sensor=sensor)
    assert env.model == model and env.sim.model.param_names == model.param_names
    obs, info = env.reset(seed=0)
    th = env.theta
    assert th[model.param_names.index("mu")] == (0.55 if friction else 1.0)
    x = info["state"]
    for a in _actions(200) * [1, 1, 1, 1, 4]:                    # up to 0.2 rad: into the saturation
        obs, _, _, _, info = env.step(a)
        u = info["measured_action"]
        np.testing.assert_allclose(model.step(x, u, th), info["state"], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(model.measure(info["state"], u, th), obs, rtol=1e-12, atol=1e-12)
        x = info["state"]


def test_input_delay_is_the_plant_fed_the_shifted_actions():
    d = 3
    kw = dict(sensor="imu", input_noise=[0.002, 0.002, 0.0, 0.0, 0.0017], tyre="magic-formula", friction=0.7)
    late = FourWheelVehicleEnv(input_delay=d * 0.01, **kw)
    now = FourWheelVehicleEnv(**kw)
    o1, _ = late.reset(seed=9)
    o2, _ = now.reset(seed=9)
    acts = _actions(250)
    shifted = np.concatenate([np.zeros((d, 5)), acts[:-d]])     # the actions before the episode are 0
    for k in range(len(acts)):
        o1, _, _, _, i1 = late.step(acts[k])
        o2, _, _, _, i2 = now.step(shifted[k])
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(i1["state"], i2["state"])
        np.testing.assert_array_equal(i1["applied_action"], shifted[k])
        # the measurement is of the action given now (same noise draws as the undelayed env's)
        np.testing.assert_allclose(i1["measured_action"] - acts[k], i2["measured_action"] - shifted[k], rtol=0,
                                   atol=1e-17)
    assert late.sim.delay_steps.tolist() == [3] and late.sim.input_delay.tolist() == [0.03]
    # a reset empties the queue: the first steps act with 0 again
    late.reset(seed=9)
    _, _, _, _, info = late.step(acts[0])
    np.testing.assert_array_equal(info["applied_action"], np.zeros(5))


def test_delay_catches_a_wrong_shift():
    """Negative control: the delayed plant is not the plant fed actions shifted by one step less."""
    late = FourWheelVehicleEnv(input_delay=0.02, **QUIET)
    now = FourWheelVehicleEnv(**QUIET)
    late.reset(seed=0)
    now.reset(seed=0)
    acts = _actions(60)
    shifted = np.concatenate([np.zeros((1, 5)), acts[:-1]])
    diff = 0.0
    for k in range(len(acts)):
        diff = max(diff, np.abs(late.step(acts[k])[4]["state"] - now.step(shifted[k])[4]["state"]).max())
    assert diff > 1e-4


def test_vector_env_per_row_delays_offsets_and_friction_equal_single_envs():
    N = 3
    delays = np.array([0.0, 0.02, 0.05])
    venv = FourWheelVehicleVectorEnv(num_envs=N, input_delay=delays, tyre="magic-formula", sensor="imu",
                                     params={"b_r": np.array([0.0, 0.004, -0.003]), "mu": np.array([1.0, 0.6, 0.8])},
                                     param_ranges={"m": (1400.0, 1900.0), "b_ay": (-0.08, 0.08)},
                                     input_noise=[0.002, 0.002, 0.0, 0.0, 0.0017], max_episode_steps=50)
    singles = [FourWheelVehicleEnv(input_delay=float(delays[i]), tyre="magic-formula", sensor="imu",
                                   params={"b_r": [0.0, 0.004, -0.003][i], "mu": [1.0, 0.6, 0.8][i]},
                                   param_ranges={"m": (1400.0, 1900.0), "b_ay": (-0.08, 0.08)},
                                   input_noise=[0.002, 0.002, 0.0, 0.0, 0.0017], max_episode_steps=50)
               for i in range(N)]
    sync = gym.vector.SyncVectorEnv([lambda e=e: e for e in singles])
    o1, i1 = venv.reset(seed=3)
    o2, i2 = sync.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert np.all(np.abs(i1["extra_params"]["b_ay"]) <= 0.08) and len(set(i1["extra_params"]["b_ay"].tolist())) == N
    np.testing.assert_array_equal(venv.sim.friction, [1.0, 0.6, 0.8])
    acts = _actions(120)
    for k in range(120):                                        # through two autoresets
        a = np.tile(acts[k], (N, 1))
        o1, _, t1, tr1, i1 = venv.step(a)
        o2, _, t2, tr2, i2 = sync.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(i1["applied_action"], i2["applied_action"])
        np.testing.assert_array_equal(i1["measured_action"], i2["measured_action"])
        np.testing.assert_array_equal(i1["extra_params"]["b_ay"], i2["extra_params"]["b_ay"])
        np.testing.assert_array_equal(tr1, tr2)


def test_ranged_friction_is_drawn_per_reset_and_seeded():
    env = FourWheelVehicleVectorEnv(num_envs=4, tyre="magic-formula", param_ranges={"mu": (0.5, 1.0)})
    _, info = env.reset(seed=0)
    mu = info["extra_params"]["mu"]
    assert np.all((mu >= 0.5) & (mu <= 1.0)) and len(set(mu.tolist())) == 4
    np.testing.assert_array_equal(env.sim.friction, mu)
    np.testing.assert_array_equal(env.sim.theta[:, 7], mu)
    # the draws come after the classic parameters' (which are unchanged by a ranged extra)
    ref = FourWheelVehicleVectorEnv(num_envs=4, tyre="magic-formula", param_ranges={"m": (1400.0, 2000.0)})
    both = FourWheelVehicleVectorEnv(num_envs=4, tyre="magic-formula",
                                     param_ranges={"m": (1400.0, 2000.0), "mu": (0.5, 1.0)})
    np.testing.assert_array_equal(ref.reset(seed=2)[1]["params"]["m"], both.reset(seed=2)[1]["params"]["m"])


@pytest.mark.parametrize("kw,match", [
    (dict(input_delay=0.015), r"input_delay must be a number of seconds >= 0 and a multiple of dt = 0.01 s"),
    (dict(input_delay=-0.01), r"input_delay must be .*got -0.01"),
    (dict(input_delay=float("nan")), r"input_delay must be .*got nan"),
    (dict(input_delay="late"), r"input_delay must be a number of seconds >= 0, got 'late'"),
    (dict(input_delay=[0.0, 0.01]), r"input_delay must be a number of seconds, got shape \(2,\)"),
    (dict(params={"mu": 0.7}), r"the parameter 'mu' needs tyre='magic-formula'"),
    (dict(param_ranges={"mu": (0.5, 1.0)}), r"the parameter 'mu' needs tyre='magic-formula'"),
    (dict(tyre="magic-formula", friction=0.7, params={"mu": 0.8}), r"both set the friction coefficient"),
    (dict(params={"b_r": float("nan")}), r"parameter 'b_r' must be a finite number, got nan"),
    (dict(params={"mu": -1.0}, tyre="magic-formula"), r"parameter 'mu' must be a positive finite number"),
    (dict(param_ranges={"m": (-1.0, 2.0)}), r"param_ranges\['m'\] must be positive"),
])
def test_bad_realistic_settings_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        FourWheelVehicleEnv(**kw)


def test_vector_delay_rows_and_kinematic_offsets_validated():
    with pytest.raises(ValueError, match=r"input_delay of row 1 must be .*got 0.005"):
        FourWheelVehicleVectorEnv(num_envs=2, input_delay=np.array([0.01, 0.005]))
    with pytest.raises(ValueError, match=r"parameter 'b_r' applies to the four-wheel model only"):
        KinematicBicycleEnv(params={"b_r": 0.01})
    env = KinematicBicycleEnv(input_delay=0.2, process_noise=0.0, measurement_noise=0.0)   # 2 steps of 0.1 s
    env.reset(seed=0)
    applied = [env.step(np.array([0.1 * k, 0.5]))[4]["applied_action"][0] for k in range(1, 5)]
    assert applied == [0.0, 0.0, 0.1, 0.2]


def test_signed_parameters_in_vehicle_params_and_ranges():
    p = VehicleParams(b_r=-0.01, b_ay=0.0, b_delta=-0.002, mu=0.5)
    assert p.b_r == -0.01 and p.has_extras
    assert p.as_dict(extras=None)["b_delta"] == -0.002 and "b_ay" not in p.as_dict()
    assert set(VehicleParams().as_dict()) == {"m", "lf", "lr", "Cx", "Cy", "CA", "J"}
    assert len(VehicleParams().as_dict(extras=True)) == 11
    for name, bad in (("b_ay", float("inf")), ("b_delta", "left"), ("mu", 0.0)):
        with pytest.raises(ValueError, match=repr(name)):
            VehicleParams(**{name: bad})
    env = FourWheelVehicleEnv(param_ranges={"b_delta": (-0.01, 0.01)}, **QUIET)
    _, info = env.reset(seed=5)
    assert -0.01 <= info["extra_params"]["b_delta"] <= 0.01 and info["extra_params"]["b_delta"] != 0.0
    assert env.params.b_delta == info["extra_params"]["b_delta"]
    # a plant without extras keeps the classic layout and info
    env = FourWheelVehicleEnv(params={"b_r": 0.0})
    _, info = env.reset(seed=0)
    assert env.model.layout == "classic" and len(info["params"]) == 7 and "extra_params" not in info
