"""Environment configuration: one SimConfig for the four envs, per-row vehicles and noise levels in a vector env."""

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import chi2

import vehicle_env  # noqa: F401  (registers the ids)
from vehicle_env import make_model
from vehicle_env.envs import (MODEL_DEFAULT, FourWheelVehicleEnv, FourWheelVehicleVectorEnv, KinematicBicycleEnv,
                              KinematicBicycleVectorEnv, SimConfig, VehicleEnv, VehicleVectorEnv)

QUIET = dict(measurement_noise=0.0, process_noise=0.0)
FW_ACTION = np.array([0.01, 0.012, 0.0, 0.0, 0.03])


# ---------------------------------------------------------------- one configuration, one signature
def test_four_envs_share_one_constructor_and_config():
    for cls in (FourWheelVehicleEnv, KinematicBicycleEnv):
        assert cls.__init__ is VehicleEnv.__init__
    for cls in (FourWheelVehicleVectorEnv, KinematicBicycleVectorEnv):
        assert cls.__init__ is VehicleVectorEnv.__init__
    cfg = SimConfig(params={"m": 1500.0}, param_ranges={"Cy": (4e4, 6e4)}, sensor="imu", substeps=2,
                    max_episode_steps=50)
    a = FourWheelVehicleEnv(config=cfg, process_noise=0.0)         # keywords override the config's fields
    b = FourWheelVehicleEnv(params={"m": 1500.0}, param_ranges={"Cy": (4e4, 6e4)}, sensor="imu", substeps=2,
                            max_episode_steps=50, process_noise=0.0)
    oa, ia = a.reset(seed=4)
    ob, ib = b.reset(seed=4)
    np.testing.assert_array_equal(oa, ob)
    assert ia["params"] == ib["params"] and a.sim.max_episode_steps == 50 and a.sim.substeps == 2
    np.testing.assert_array_equal(a.process_noise, 0.0)
    assert cfg.process_noise is None                               # the config itself is unchanged (frozen)
    with pytest.raises(AttributeError):
        cfg.dt = 0.02
    assert SimConfig().max_episode_steps is MODEL_DEFAULT
    assert KinematicBicycleEnv().sim.max_episode_steps == 1000 and KinematicBicycleEnv(max_episode_steps=None) \
        .sim.max_episode_steps is None


def test_unknown_keyword_and_model_specific_option():
    with pytest.raises(TypeError, match=r"\['mass'\].*min_speed"):
        FourWheelVehicleVectorEnv(num_envs=2, mass=1500)
    with pytest.raises(TypeError, match="SimConfig"):
        KinematicBicycleEnv(config={"dt": 0.1})
    with pytest.raises(ValueError, match="min_speed applies to the four-wheel model only"):
        KinematicBicycleEnv(min_speed=2.0)
    assert FourWheelVehicleEnv(min_speed=2.5).sim.min_speed == 2.5


# ---------------------------------------------------------------- per-row vehicles
def test_per_row_params_equal_single_envs_of_those_vehicles():
    """Row i of a vector env with per-row params is the single env built with row i's values (noise off,
    both sensors' constants per row: CA enters the drag, J the yaw, m the imu's ay)."""
    rows = {"m": np.array([1500.0, 1700.0, 2100.0]), "lf": np.array([1.2, 1.5, 1.6]), "CA": [0.4, 0.5, 0.9],
            "J": np.array([2500.0, 3800.0, 5000.0]), "Cy": 4.5e4}
    envs = FourWheelVehicleVectorEnv(num_envs=3, params=rows, sensor="imu", **QUIET)
    singles = [FourWheelVehicleEnv(params={k: (np.asarray(v)[i] if np.ndim(v) else v) for k, v in rows.items()},
                                   sensor="imu", **QUIET) for i in range(3)]
    obs, info = envs.reset(seed=0)
    for i, s in enumerate(singles):
        o, inf = s.reset(seed=i)
        np.testing.assert_array_equal(o, obs[i])
        assert inf["params"] == {k: v[i] for k, v in info["params"].items()}
    assert info["params"]["Cy"].tolist() == [4.5e4] * 3 and info["params"]["CA"].tolist() == [0.4, 0.5, 0.9]
    for k in range(100):
        a = np.stack([FW_ACTION * (1 + 0.1 * i) * np.sin(0.05 * k + i) for i in range(3)])
        obs, _, _, _, info = envs.step(a)
        for i, s in enumerate(singles):
            o, _, _, _, inf = s.step(a[i])
            np.testing.assert_array_equal(o, obs[i])
            np.testing.assert_array_equal(inf["state"], info["state"][i])
    assert len({tuple(x) for x in info["state"].round(9)}) == 3          # the rows really differ


def test_per_row_params_with_param_ranges_and_derived_inertia():
    m = np.array([1400.0, 1600.0, 1800.0, 2000.0])
    envs = FourWheelVehicleVectorEnv(num_envs=4, params={"m": m}, param_ranges={"lf": (1.2, 1.8)}, **QUIET)
    _, info = envs.reset(seed=1)
    p = info["params"]
    np.testing.assert_array_equal(p["m"], m)                              # per-row values kept
    assert np.all((p["lf"] >= 1.2) & (p["lf"] <= 1.8)) and len(set(p["lf"])) == 4   # drawn per row
    np.testing.assert_allclose(p["J"], ((p["lf"] + p["lr"]) / 2) ** 2 * m, rtol=1e-15)
    np.testing.assert_array_equal(envs.sim.theta[:, 2], m)


@pytest.mark.parametrize("params,match", [
    ({"m": [1500.0, -1.0, 1700.0]}, r"parameter 'm' of row 1 must be a positive finite number, got -1\.0"),
    ({"Cy": [4e4, 5e4, np.nan]}, r"parameter 'Cy' of row 2 .* got nan"),
    ({"m": [1500.0, 1600.0]}, r"parameter 'm' must be a number or an array of shape \(3,\).*got shape \(2,\)"),
    ({"lf": np.ones((3, 1))}, r"'lf'.*shape \(3, 1\)"),
    ({"mass": [1.0, 2.0, 3.0]}, "mass"),
    ({"m": ["heavy", 1.0, 2.0]}, "'m'"),
])
def test_bad_per_row_params_name_parameter_row_and_value(params, match):
    with pytest.raises(ValueError, match=match):
        FourWheelVehicleVectorEnv(num_envs=3, params=params)


def test_single_env_takes_one_value_per_parameter():
    with pytest.raises(ValueError, match="'m' must be one number for a single env"):
        FourWheelVehicleEnv(params={"m": [1500.0, 1600.0]})
    with pytest.raises(ValueError, match=r"'m'.*-5\.0"):
        FourWheelVehicleEnv(params={"m": -5.0})


# ---------------------------------------------------------------- per-row noise
def test_noise_forms_fixed_rule_and_recorded():
    # num_envs == nz: a 1-D value is still one value per channel, never one per row
    envs = FourWheelVehicleVectorEnv(num_envs=3, measurement_noise=[0.1, 0.2, 0.3], process_noise=1e-3)
    np.testing.assert_array_equal(envs.measurement_noise, [[0.1, 0.2, 0.3]] * 3)
    np.testing.assert_array_equal(envs.process_noise, np.full((3, 3), 1e-3))
    table = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [1.0, 0.5, 0.0]])
    envs = FourWheelVehicleVectorEnv(num_envs=3, measurement_noise=table)
    np.testing.assert_array_equal(envs.measurement_noise, table)
    np.testing.assert_array_equal(envs.process_noise, [[5e-4, 5e-4, 1e-4]] * 3)     # the documented default
    with pytest.raises(ValueError):
        envs.measurement_noise[0, 0] = 5.0                                    # read-only: the env's record
    kin = KinematicBicycleVectorEnv(num_envs=2)
    np.testing.assert_array_equal(kin.measurement_noise, [[0.5, 0.5, 0.01, 0.1]] * 2)
    single = FourWheelVehicleEnv(measurement_noise=0.2)
    np.testing.assert_array_equal(single.measurement_noise, [0.2, 0.2, 0.2])
    assert single.measurement_noise.shape == (3,) and single.process_noise.shape == (3,)


@pytest.mark.parametrize("kwargs,match", [
    ({"measurement_noise": np.zeros((2, 3))}, r"shape \(3, 3\) \(one row per env\), got shape \(2, 3\)"),
    ({"measurement_noise": np.zeros((3, 2))}, r"got shape \(3, 2\)"),
    ({"measurement_noise": [[0.1, 0.1, 0.1], [0.1, 0.1, 0.1], [0.1, -0.1, 0.1]]}, "channel 'vy' of row 2"),
    ({"process_noise": [[0, 0, 0], [0, 0, np.inf], [0, 0, 0]]}, "process_noise for channel 'r' of row 1"),
    ({"process_noise": np.zeros((3, 3, 1))}, r"got shape \(3, 3, 1\)"),
    ({"process_noise": "loud"}, "process_noise"),
])
def test_bad_noise_tables(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FourWheelVehicleVectorEnv(num_envs=3, **kwargs)


def test_single_env_rejects_a_per_row_table():
    with pytest.raises(ValueError, match="sequence of 3 values.*per-row values need a vector env"):
        FourWheelVehicleEnv(measurement_noise=np.zeros((1, 3)))


def _chi2_bounds(n, p=1e-4):
    return np.sqrt(chi2.ppf(p / 2, n) / n), np.sqrt(chi2.ppf(1 - p / 2, n) / n)


def test_per_row_noise_levels_are_applied_per_row():
    """Each row's measurement and process noise have that row's std per channel (chi-square bounds on the
    residuals against the noise-free model); a row with zero std is exactly the model."""
    meas = np.array([[0.2, 0.05, 0.01], [0.0, 0.0, 0.0], [1.0, 0.5, 0.1]])
    proc = np.array([[1e-3, 2e-3, 1e-4], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    N, T = 3, 1500
    envs = FourWheelVehicleVectorEnv(num_envs=N, measurement_noise=meas, process_noise=proc, max_episode_steps=None)
    model = envs.model
    obs, info = envs.reset(seed=3)
    a = np.tile(FW_ACTION, (N, 1))
    z_res, x_res = [], []
    x = info["state"]
    for _ in range(T):
        obs, _, _, _, info = envs.step(a)
        z_res.append(obs - model.measure(info["state"], a, envs.sim.theta))
        x_res.append(info["state"] - model.step(x, a, envs.sim.theta))
        x = info["state"]
    z_res, x_res = np.array(z_res), np.array(x_res)                    # (T, N, n)
    lo, hi = _chi2_bounds(T)
    for res, std in ((z_res, meas), (x_res, proc)):
        noisy = std > 0
        ratio = np.sqrt((res**2).mean(axis=0))[noisy] / std[noisy]
        assert np.all((lo < ratio) & (ratio < hi)), ratio
        # noise-free channels are exact: RK4 of the same state (round-off of the subtraction only)
        assert np.abs(res[:, ~noisy]).max() < 1e-12
